//! microrender: a physically based renderer whose photon-mapping final gather runs as
//! microrendering (tiny importance-warped renders of a point hierarchy), on the CPU or in OpenCL.
//!
//! Modules follow one concept each; see `../shared/design/ARCHITECTURE.md` for the data flow.

// `!(x > 0.0)` is how this crate says "not positive, or NaN": input checks must refuse NaN, and
// `partial_cmp` spelled out would hide that in noise.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

/// Status lines on standard error that cannot panic (this shadows `std`'s, for every module
/// below): after a hangup (SIGHUP, a closed terminal) writing to stderr fails, and `std`'s
/// `eprintln!` would panic a render that the hangup only asked to stop, losing its image.
macro_rules! eprintln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

pub mod accel;
pub mod bench;
pub mod cachefile;
pub mod camera;
pub mod cl;
pub mod compare;
pub mod error;
pub mod film;
pub mod gather;
pub mod hash;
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
