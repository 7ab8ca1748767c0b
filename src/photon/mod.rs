//! Photon mapping data: shooting ([`shoot`]), photon maps in kd-trees ([`map`]), the pre-gathered
//! radiance map ([`radiance_map`]) and their on-disk cache ([`cache`]). [`PhotonMaps`] is what the
//! photon integrator and the final-gather strategies read; its density-estimate API is also what
//! the microrenderer uses to light its discs.

pub mod cache;
pub mod map;
pub mod radiance_map;
pub mod shoot;

use crate::error::{Error, Result};
use crate::integrator::SceneContext;
use crate::math::{INV_PI, Rgb, Vec3};
use crate::params::Params;
use crate::render::Progress;
use crate::scene::Scene;
pub use map::{Photon, PhotonMap};
pub use radiance_map::{RadianceMap, RadiancePoint};
use std::time::Instant;

/// Final-gather strategy (`final_gather_method`, CLI `--gather`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GatherMethod {
    RayTrace,
    Micro,
}

/// The photon integrator's parameters, parsed from [`crate::params::PHOTON`].
#[derive(Clone, Debug, PartialEq)]
pub struct PhotonSettings {
    pub diffuse: bool,
    pub diffuse_photons: u64,
    pub diffuse_radius: f32,
    pub diffuse_search: usize,
    pub caustics: bool,
    pub caustic_photons: u64,
    pub caustic_radius: f32,
    pub caustic_mix: usize,
    pub bounces: u32,
    pub caustic_depth: u32,
    pub final_gather: bool,
    pub final_gather_method: GatherMethod,
    pub fg_samples: u32,
    pub fg_bounces: u32,
    pub fg_min_pathlen: f32,
    pub show_map: bool,
    pub raydepth: u32,
    pub shadow_depth: u32,
    pub transparent_shadows: bool,
    /// Microrendering parameters (used when `final_gather_method = micro`).
    pub micro: crate::gather::micro::MicroSettings,
}

impl Default for PhotonSettings {
    fn default() -> Self {
        Self::from_params(&Params::defaults("photon").expect("photon table")).expect("defaults")
    }
}

/// Refuses photon counts whose maps cannot fit the memory the process can still get: at 10⁹
/// paths the shooting ran until an allocation failed and the process aborted. Counted at one
/// stored photon per diffuse path, what a closed scene stores at least (Sponza stores 1.8; an
/// open one, whose photons escape, may store fewer); caustic paths mostly store none and are
/// left out. `available`: [`crate::film::available_memory`].
pub fn check_photon_budget(s: &PhotonSettings, available: Option<u64>) -> Result<()> {
    let paths = if s.diffuse { s.diffuse_photons } else { 0 };
    let need = paths * std::mem::size_of::<map::Photon>() as u64;
    if let Some(avail) = available
        && need > avail
    {
        return Err(Error::Other(format!(
            "diffuse_photons {}: the diffuse map needs at least {:.1} GiB (a {}-byte photon \
             per path), and {:.1} GiB of memory is available; lower it",
            s.diffuse_photons,
            need as f64 / (1u64 << 30) as f64,
            std::mem::size_of::<map::Photon>(),
            avail as f64 / (1u64 << 30) as f64
        )));
    }
    Ok(())
}

impl PhotonSettings {
    pub fn from_params(p: &Params) -> Result<Self> {
        if p.integrator != "photon" {
            return Err(Error::Param(format!(
                "expected photon parameters, got {}",
                p.integrator
            )));
        }
        let method = match p.get_str("final_gather_method") {
            "micro" => GatherMethod::Micro,
            _ => GatherMethod::RayTrace,
        };
        for (radius, map) in [
            ("diffuse_radius", "diffuse"),
            ("caustic_radius", "caustics"),
        ] {
            // A zero radius finds no photon: the map's light vanished without a word.
            if p.get_bool(map) && p.get_f32(radius) <= 0.0 {
                return Err(Error::Param(format!(
                    "{radius} must be above 0 while {map} is on (turn {map} off instead)"
                )));
            }
        }
        Ok(PhotonSettings {
            diffuse: p.get_bool("diffuse"),
            diffuse_photons: p.get_i64("diffuse_photons") as u64,
            diffuse_radius: p.get_f32("diffuse_radius"),
            diffuse_search: p.get_i64("diffuse_search") as usize,
            caustics: p.get_bool("caustics"),
            caustic_photons: p.get_i64("caustic_photons") as u64,
            caustic_radius: p.get_f32("caustic_radius"),
            caustic_mix: p.get_i64("caustic_mix") as usize,
            bounces: p.get_i64("bounces") as u32,
            caustic_depth: p.get_i64("caustic_depth") as u32,
            final_gather: p.get_bool("final_gather"),
            final_gather_method: method,
            fg_samples: p.get_i64("fg_samples") as u32,
            fg_bounces: p.get_i64("fg_bounces") as u32,
            fg_min_pathlen: p.get_f32("fg_min_pathlen"),
            show_map: p.get_bool("show_map"),
            raydepth: p.get_i64("raydepth") as u32,
            shadow_depth: p.get_i64("shadow_depth") as u32,
            transparent_shadows: p.get_bool("transparent_shadows"),
            micro: crate::gather::micro::MicroSettings::from_params(p)?,
        })
    }

    /// Defaults, then `scene` pairs (origin named in messages), then `cli` pairs.
    pub fn resolve(
        scene: &[(String, String)],
        scene_origin: &str,
        cli: &[(String, String)],
    ) -> Result<(Self, Params)> {
        let mut p = Self::layered(scene, scene_origin, cli)?;
        let s = Self::from_params(&p)?;
        p.warnings.extend(s.warnings());
        Ok((s, p))
    }

    /// Settings that are legal but leave a map on without photons: its light is silently missing.
    pub fn warnings(&self) -> Vec<String> {
        let mut w = vec![];
        if self.diffuse && self.diffuse_photons == 0 {
            w.push(
                "diffuse_photons=0 leaves the diffuse map empty: no indirect diffuse light \
                 (set diffuse=false to say so)"
                    .to_string(),
            );
        }
        if self.caustics && self.caustic_photons == 0 {
            w.push(
                "caustic_photons=0 leaves the caustic map empty: no caustics \
                 (set caustics=false to say so)"
                    .to_string(),
            );
        }
        w
    }

    fn layered(
        scene: &[(String, String)],
        scene_origin: &str,
        cli: &[(String, String)],
    ) -> Result<Params> {
        let mut p = Params::defaults("photon")?;
        p.set_all(scene, scene_origin)?;
        p.set_all(cli, "--param")?;
        Ok(p)
    }

    /// [`resolve`](Self::resolve) for rendering `scene`: defaults, the scene file's parameters
    /// (`scene_params`: none when the file asks for another integrator), the command line's, and
    /// then, unless the format defines its own units
    /// ([`IntegratorSettings::absolute_lengths`](crate::scene::IntegratorSettings)), the lengths
    /// left at their defaults scaled to the scene ([`scaled_lengths`]).
    pub fn resolve_for(
        scene: &Scene,
        scene_params: &[(String, String)],
        scene_origin: &str,
        cli: &[(String, String)],
    ) -> Result<(Self, Params)> {
        let mut p = Self::layered(scene_params, scene_origin, cli)?;
        if !scene.integrator.absolute_lengths {
            for (name, value) in scaled_lengths(scene, &p) {
                // Four significant digits: what a user would type, and a stable cache key.
                let digits = (3 - value.log10().floor() as i32).max(0) as usize;
                p.set(name, &format!("{value:.digits$}"), SCALED_ORIGIN)?;
            }
        }
        let s = Self::from_params(&p)?;
        p.warnings.extend(s.warnings());
        Ok((s, p))
    }

    /// Whether the radiance map is needed.
    pub fn wants_radiance_map(&self) -> bool {
        self.diffuse && (self.final_gather || self.show_map)
    }
}

/// Wall-clock seconds and counts of building the maps.
#[derive(Clone, Debug, Default)]
pub struct BuildStats {
    pub shoot_s: f64,
    pub tree_s: f64,
    pub thin_s: f64,
    pub pregather_s: f64,
    pub diffuse_paths: u64,
    pub caustic_paths: u64,
    pub candidates: usize,
    /// True when the maps came from a cache file.
    pub from_cache: bool,
}

/// The photon maps of a scene and the estimates the renderer reads from them.
pub struct PhotonMaps {
    pub diffuse: PhotonMap,
    pub caustic: PhotonMap,
    pub radiance: RadianceMap,
    pub diffuse_radius: f32,
    pub diffuse_search: usize,
    pub caustic_radius: f32,
    pub caustic_mix: usize,
    pub stats: BuildStats,
}

impl PhotonMaps {
    /// Shoots the passes `s` asks for, builds the kd-trees and the radiance map.
    pub fn build(sc: &SceneContext, s: &PhotonSettings, seed: u64, quiet: bool) -> Self {
        let mut stats = BuildStats::default();
        let t = Instant::now();
        let total = if s.diffuse { s.diffuse_photons } else { 0 }
            + if s.caustics { s.caustic_photons } else { 0 };
        let progress = Progress::new("photons", total, quiet);
        let mut diffuse = if s.diffuse && s.diffuse_photons > 0 {
            shoot::shoot(
                sc,
                &shoot::ShootSettings {
                    pass: shoot::Pass::Diffuse,
                    paths: s.diffuse_photons,
                    max_bounces: s.bounces,
                    caustic_map: s.caustics,
                    candidates: s.wants_radiance_map(),
                    seed,
                },
                &progress,
            )
        } else {
            Default::default()
        };
        let mut caustic = if s.caustics && s.caustic_photons > 0 {
            shoot::shoot(
                sc,
                &shoot::ShootSettings {
                    pass: shoot::Pass::Caustic,
                    paths: s.caustic_photons,
                    max_bounces: s.caustic_depth,
                    caustic_map: true,
                    candidates: false,
                    seed,
                },
                &progress,
            )
        } else {
            Default::default()
        };
        progress.finish();
        stats.shoot_s = t.elapsed().as_secs_f64();
        if crate::render::cancelled() {
            // Interrupted: the caller renders and caches nothing from these maps, so the
            // kd-trees and the pre-gather of a part-shot pass (minutes for 10⁹ photons) are
            // not worth waiting for.
            for pass in [&mut diffuse, &mut caustic] {
                *pass = shoot::ShootResult {
                    paths: pass.paths,
                    ..Default::default()
                };
            }
        }
        stats.diffuse_paths = diffuse.paths;
        stats.caustic_paths = caustic.paths;
        stats.candidates = diffuse.candidates.len();

        let t = Instant::now();
        let progress = Progress::new("kd-trees", 2, quiet);
        let (dmap, cmap) = rayon::join(
            || {
                let m = PhotonMap::new(diffuse.photons, diffuse.paths);
                progress.inc(1);
                m
            },
            || {
                let m = PhotonMap::new(caustic.photons, caustic.paths);
                progress.inc(1);
                m
            },
        );
        progress.finish();
        stats.tree_s = t.elapsed().as_secs_f64();

        let mut maps = PhotonMaps {
            diffuse: dmap,
            caustic: cmap,
            radiance: RadianceMap::empty(2.0 * s.diffuse_radius),
            diffuse_radius: s.diffuse_radius,
            diffuse_search: s.diffuse_search,
            caustic_radius: s.caustic_radius,
            caustic_mix: s.caustic_mix,
            stats,
        };
        if s.wants_radiance_map() {
            let t = Instant::now();
            let kept = radiance_map::thin(
                &diffuse.candidates,
                radiance_map::THIN_FRACTION * s.diffuse_radius,
            );
            maps.stats.thin_s = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let progress = Progress::new("pre-gather", kept.len() as u64, quiet);
            let rm =
                RadianceMap::pregather(&kept, 2.0 * s.diffuse_radius, &progress, |p, n, rho| {
                    maps.diffuse_radiance(p, n, rho)
                });
            progress.finish();
            maps.radiance = rm;
            maps.stats.pregather_s = t.elapsed().as_secs_f64();
        }
        maps
    }

    /// Irradiance from the diffuse map at `p` (face-forward normal `n`).
    pub fn diffuse_irradiance(&self, p: Vec3, n: Vec3) -> Rgb {
        self.diffuse
            .irradiance(p, n, self.diffuse_search, self.diffuse_radius, false)
    }

    /// Irradiance from the caustic map at `p`.
    pub fn caustic_irradiance(&self, p: Vec3, n: Vec3) -> Rgb {
        self.caustic
            .irradiance(p, n, self.caustic_mix, self.caustic_radius, false)
    }

    /// Outgoing diffuse radiance `ρ/π · E` at a surface point with face-forward normal `n` and
    /// diffuse reflectance `rho`, from both maps (all light the photons carry: direct, indirect and
    /// caustic). This is what the radiance map pre-gathers and what microrendering stores in its
    /// discs.
    pub fn diffuse_radiance(&self, p: Vec3, n: Vec3, rho: Rgb) -> Rgb {
        if rho == Rgb::ZERO {
            return Rgb::ZERO;
        }
        rho * (INV_PI * (self.diffuse_irradiance(p, n) + self.caustic_irradiance(p, n)))
    }

    /// `ρ/π · E` from the diffuse map without its first-hit photons: the indirect diffuse light
    /// (plus caustics when there is no caustic map), for rendering without final gathering.
    pub fn indirect_radiance(&self, p: Vec3, n: Vec3, rho: Rgb) -> Rgb {
        rho * (INV_PI
            * self
                .diffuse
                .irradiance(p, n, self.diffuse_search, self.diffuse_radius, true))
    }

    /// `ρ/π · E_caustic`.
    pub fn caustic_radiance(&self, p: Vec3, n: Vec3, rho: Rgb) -> Rgb {
        if self.caustic.is_empty() {
            return Rgb::ZERO;
        }
        rho * (INV_PI * self.caustic_irradiance(p, n))
    }

    /// The radiance map's nearest pre-gathered point with a normal compatible with `n`.
    pub fn radiance_lookup(&self, p: Vec3, n: Vec3) -> Option<Rgb> {
        self.radiance.nearest(p, n)
    }

    /// What a final gather sees at a diffuse surface point: the radiance map's nearest entry, or
    /// the density estimate where the map has none. Both gathers read this one function (the
    /// ray-traced one at its rays' hits, microrendering in its leaves), so that they render the
    /// same image within noise.
    pub fn gathered_radiance(&self, p: Vec3, n: Vec3, rho: Rgb) -> Rgb {
        self.radiance_lookup(p, n)
            .unwrap_or_else(|| self.diffuse_radiance(p, n, rho))
    }
}

/// Where [`scaled_lengths`] values come from, in [`Params::changed`].
pub const SCALED_ORIGIN: &str = "scaled to the scene";

/// YafaRay's length defaults (`diffuse_radius` 0.1, `caustic_radius` 0.25, `fg_min_pathlen` 0.2)
/// assume its scenes' units, a room a few units across. Files of other formats never set them
/// and come in any unit: in Mitsuba's Cornell box (556 units wide) a 0.1 radius finds about one
/// photon, and since the radiance map is estimated at photon positions, that photon is always
/// found: the image came out 18 % bright and blotchy. For such files, the lengths still at their
/// defaults follow the scene: the diffuse radius that would hold `diffuse_search` photons if the
/// `diffuse_photons` paths each left one photon spread evenly over the surface
/// (`√(k·A / (π·N))`; paths leave more than one, so real estimates find their k photons
/// inside it), and the other two in YafaRay's proportions to it (or to the diffuse radius the
/// file or command line gives).
pub fn scaled_lengths(scene: &Scene, p: &Params) -> Vec<(&'static str, f32)> {
    let area = crate::micro::points::surface_area(scene);
    let paths = p.get_i64("diffuse_photons").max(1) as f64;
    let k = p.get_i64("diffuse_search") as f64;
    let radius = if p.is_default("diffuse_radius") {
        (k * area / (std::f64::consts::PI * paths)).sqrt() as f32
    } else {
        p.get_f32("diffuse_radius")
    };
    if !(radius.is_finite() && radius > 0.0) {
        return vec![];
    }
    [
        ("diffuse_radius", 1.0),
        ("caustic_radius", 2.5),
        ("fg_min_pathlen", 2.0),
    ]
    .into_iter()
    .filter(|(name, _)| p.is_default(name))
    .map(|(name, ratio)| (name, radius * ratio))
    .collect()
}
