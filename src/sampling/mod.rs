//! Random numbers, low-discrepancy sequences, multi-jittered sample patterns, warps between the
//! unit square and directions (each with its analytic inverse, which the microrenderer needs to
//! splat), and discrete distributions.

mod distribution;
mod pattern;
mod rng;
mod warp;

pub use distribution::{Distribution1D, Distribution2D};
pub use pattern::{multi_jittered, permute};
pub use rng::{Pcg32, hash_u64, radical_inverse, sample_seed};
pub use warp::*;
