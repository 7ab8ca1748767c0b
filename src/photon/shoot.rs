//! Photon shooting. Photon path `i` of a pass takes its light, origin and direction from a
//! digit-scrambled Halton point (dimensions 0–5) of index `i`, and its scattering
//! decisions from a PCG stream seeded by `i`, so every photon is the same whatever the thread
//! count; chunks of paths run in parallel and are concatenated in order.
//!
//! Lights are picked in proportion to [`Light::power`](crate::light::Light::power) (the
//! integrators' `light_dist`); a photon carries `flux / (pick probability · paths emitted)`.
//! Scattering samples the whole BSDF; Russian roulette survives with `q = max(Φ·w) / max(Φ)`
//! (capped at 1), so a surviving photon's flux keeps its brightest channel: photon powers stay
//! near-equal, which is what keeps density estimates low in variance.
//!
//! A photon is *caustic* while every bounce since the light was specular or glossy. The diffuse
//! pass stores non-caustic photons at every hit on a surface with a diffuse component (first hit
//! included, flagged direct); caustic photons go there too when there is no caustic map, so the
//! diffuse map then holds all the light. The caustic pass stores only caustic photons landing on
//! diffuse surfaces.

use super::map::{PHOTON_DIRECT, Photon};
use super::radiance_map::{CANDIDATE_FRACTION, Candidate};
use crate::accel::SurfaceHit;
use crate::integrator::{Interaction, SceneContext, passes_through};
use crate::material::LobeKind;
use crate::math::{Ray, Rgb, Vec2};
use crate::render::{Progress, cancelled};
use crate::sampling::{Pcg32, hash_u64, sample_seed};
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pass {
    Diffuse,
    Caustic,
}

#[derive(Clone, Copy, Debug)]
pub struct ShootSettings {
    pub pass: Pass,
    /// Photon paths to emit.
    pub paths: u64,
    /// Scattering events after the first hit.
    pub max_bounces: u32,
    /// Diffuse pass: whether a caustic map exists (then caustic photons are not stored here).
    pub caustic_map: bool,
    /// Diffuse pass: record radiance-map candidates.
    pub candidates: bool,
    pub seed: u64,
}

#[derive(Default)]
pub struct ShootResult {
    pub photons: Vec<Photon>,
    /// Radiance-map candidates (diffuse pass), in photon order.
    pub candidates: Vec<Candidate>,
    pub paths: u64,
}

const CHUNK: u64 = 4096;
/// Null/masked surfaces a photon may pass before it is dropped.
const MAX_PASS_THROUGH: u32 = 256;

const PRIMES: [u64; DIMS] = [2, 3, 5, 7, 11, 13];
const DIMS: usize = 6;

/// Halton points with random digit permutations (one permutation per base and digit position, as
/// YafaRay's `scrHalton` and pbrt's permuted radical inverse): plain Halton's higher bases (7, 11,
/// 13) are correlated in pairs and leave stripes in the photon distribution; the permutations
/// remove them while keeping each dimension stratified.
pub struct ScrambledHalton {
    /// `perms[d][j]`: the permutation of base `PRIMES[d]`'s digits at position `j`.
    perms: Vec<Vec<Vec<u8>>>,
}

impl ScrambledHalton {
    pub fn new(seed: u64) -> Self {
        let mut rng = Pcg32::new(seed, 0x5348);
        let perms = PRIMES
            .iter()
            .map(|&b| {
                // Enough digits to resolve 2⁻²⁴ (a float's mantissa).
                let n = (24.0 / (b as f64).log2()).ceil() as usize;
                (0..n)
                    .map(|_| {
                        let mut p: Vec<u8> = (0..b as u8).collect();
                        for k in (1..p.len()).rev() {
                            let j = (rng.next_u32() as usize) % (k + 1);
                            p.swap(k, j);
                        }
                        p
                    })
                    .collect()
            })
            .collect();
        ScrambledHalton { perms }
    }

    /// Dimension `dim` of point `i`, in [0, 1).
    #[inline]
    pub fn sample(&self, dim: usize, mut i: u64) -> f32 {
        let b = PRIMES[dim];
        let inv = 1.0 / b as f64;
        let mut f = inv;
        let mut x = 0.0f64;
        for perm in &self.perms[dim] {
            x += perm[(i % b) as usize] as f64 * f;
            i /= b;
            f *= inv;
        }
        (x as f32).min(1.0 - f32::EPSILON)
    }
}

pub fn shoot(sc: &SceneContext, s: &ShootSettings, progress: &Progress) -> ShootResult {
    let pass_tag = match s.pass {
        Pass::Diffuse => 0x6469_6666u64,
        Pass::Caustic => 0x6361_7573u64,
    };
    let base = hash_u64(s.seed ^ pass_tag);
    let qmc = ScrambledHalton::new(base);
    let sphere = sc.scene.bounding_sphere();
    let n_chunks = s.paths.div_ceil(CHUNK);
    let parts: Vec<(Vec<Photon>, Vec<Candidate>)> = (0..n_chunks)
        .into_par_iter()
        .map(|c| {
            let mut ph = vec![];
            let mut cand = vec![];
            if cancelled() {
                return (ph, cand);
            }
            let end = ((c + 1) * CHUNK).min(s.paths);
            for i in c * CHUNK..end {
                trace_photon(sc, s, sphere, base, &qmc, i, &mut ph, &mut cand);
            }
            progress.inc(end - c * CHUNK);
            (ph, cand)
        })
        .collect();
    let mut out = ShootResult {
        paths: s.paths,
        ..Default::default()
    };
    for (p, c) in parts {
        out.photons.extend(p);
        out.candidates.extend(c);
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn trace_photon(
    sc: &SceneContext,
    s: &ShootSettings,
    sphere: (crate::math::Vec3, f32),
    base: u64,
    qmc: &ScrambledHalton,
    i: u64,
    photons: &mut Vec<Photon>,
    cands: &mut Vec<Candidate>,
) {
    let scene = sc.scene;
    if scene.lights.is_empty() || sc.light_dist.integral <= 0.0 {
        return;
    }
    let (li, pick, _) = sc.light_dist.sample_discrete(qmc.sample(0, i));
    if pick <= 0.0 {
        return;
    }
    let u_pos = Vec2::new(qmc.sample(1, i), qmc.sample(2, i));
    let u_dir = Vec2::new(qmc.sample(3, i), qmc.sample(4, i));
    let Some(es) =
        scene.lights[li].sample_emission_in(scene, sphere, u_pos, u_dir, qmc.sample(5, i))
    else {
        return;
    };
    let mut flux = es.flux / (pick * s.paths as f32);
    if !(flux.is_finite() && flux.max_element() > 0.0) {
        return;
    }
    let mut ray = if es.normal != crate::math::Vec3::ZERO {
        Ray::spawn(es.origin, es.normal, es.dir)
    } else {
        Ray::new(es.origin, es.dir)
    };
    let mut rng = sample_seed(base, i);
    let mut caustic = false;
    let mut bounce = 0u32;
    let mut hops = 0u32;
    loop {
        let Some(h) = sc.accel.intersect(&ray) else {
            return;
        };
        let hit = SurfaceHit::new(scene, &ray, &h);
        if passes_through(scene, &hit, &mut rng) {
            hops += 1;
            if hops > MAX_PASS_THROUGH {
                return;
            }
            ray = Ray::spawn(hit.p, hit.ng, ray.d);
            continue;
        }
        let it = Interaction::new(scene, &ray, hit);
        let mat = it.material(scene);
        let rho = mat.diffuse_reflectance(&it.ctx);
        // A diffuse part that this side of the surface shows (one-sided materials reflect nothing
        // from the back, so light arriving there is never seen).
        let diffuse = rho.max_element() > 0.0 && (mat.two_sided || it.wo.z > 0.0);
        if diffuse {
            let wi = -ray.d;
            let n = if hit.ng.dot(wi) >= 0.0 {
                hit.ns_mesh
            } else {
                -hit.ns_mesh
            };
            let store = match s.pass {
                Pass::Diffuse => !caustic || !s.caustic_map,
                Pass::Caustic => caustic,
            };
            if store {
                photons.push(Photon {
                    p: hit.p,
                    wi,
                    flux,
                    n,
                    flags: if bounce == 0 { PHOTON_DIRECT } else { 0 },
                });
                if s.candidates {
                    let hsh = hash_u64(base ^ hash_u64(i).wrapping_add(bounce as u64));
                    if ((hsh >> 40) as f32) < CANDIDATE_FRACTION * (1u64 << 24) as f32 {
                        cands.push(Candidate { p: hit.p, n, rho });
                    }
                }
            }
        }
        if bounce >= s.max_bounces {
            return;
        }
        let u_lobe = rng.next_f32();
        let u = rng.next_2d();
        let Some(bs) = mat.sample(&it.ctx, it.wo, u_lobe, u) else {
            return;
        };
        let wi = it.frame.to_world(bs.wi);
        let transmit = bs.wi.z * it.wo.z < 0.0;
        if ((wi.dot(hit.ng) * (-ray.d).dot(hit.ng)) < 0.0) != transmit {
            return;
        }
        let nonspecular = bs.kind == LobeKind::Diffuse;
        caustic = if bounce == 0 {
            !nonspecular
        } else {
            caustic && !nonspecular
        };
        if s.pass == Pass::Caustic && !caustic {
            return;
        }
        let next: Rgb = flux * bs.weight;
        let q = (next.max_element() / flux.max_element()).min(1.0);
        if q.is_nan() || q <= 0.0 || rng.next_f32() >= q {
            return;
        }
        flux = next / q;
        bounce += 1;
        ray = Ray::spawn(hit.p, hit.ng, wi);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    /// Each dimension stays a (0, 1)-sequence in its base: the first b^2 points fall one per
    /// interval of width 1/b^2.
    #[test]
    fn scrambled_halton_is_stratified() {
        let h = ScrambledHalton::new(42);
        for (d, &b) in PRIMES.iter().enumerate() {
            let n = (b * b) as usize;
            let mut seen = vec![false; n];
            for i in 0..n as u64 {
                let x = h.sample(d, i);
                assert!((0.0..1.0).contains(&x));
                let k = (x * n as f32) as usize;
                assert!(!seen[k], "dim {d}: two points in cell {k}");
                seen[k] = true;
            }
        }
        assert_ne!(h.sample(3, 5), ScrambledHalton::new(43).sample(3, 5));
    }
}
