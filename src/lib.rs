//! microrender: a physically based renderer whose photon-mapping final gather runs as
//! microrendering (tiny importance-warped renders of a point hierarchy), on the CPU or in OpenCL.
//!
//! Modules follow one concept each; see `../shared/design/ARCHITECTURE.md` for the data flow.

pub mod accel;
pub mod bench;
pub mod cachefile;
pub mod camera;
pub mod cl;
pub mod compare;
pub mod error;
pub mod film;
pub mod gather;
pub mod integrator;
pub mod light;
pub mod material;
pub mod math;
pub mod micro;
pub mod params;
pub mod photon;
pub mod render;
pub mod sampling;
pub mod scene;
pub mod texture;

pub use error::{Error, Result};
pub use math::Rgb;
