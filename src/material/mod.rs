//! Materials: a closed enum of BSDF models, each split into *lobes*.
//!
//! Conventions (as Mitsuba): directions are in the local shading frame (z = shading normal), `wo`
//! points towards the viewer / previous vertex, `wi` towards the light / next vertex, and
//! `eval` returns `f(wo, wi) · |cos θi|`.
//!
//! Every non-delta part of a BSDF is a [`lobe`](Material::lobe_count): the sum of the lobes' `eval`
//! is the BSDF's non-delta `eval`; each lobe samples its own pdf from a pair `(u1, u2)` — `u1`
//! radial, `u2` angular, as a micro-buffer pixel's concentric polar coordinates give them — and
//! has an analytic inverse `direction → (u1, u2)`, which the microrenderer uses to splat.
//! Delta parts (mirror reflection, smooth refraction) are not lobes; the integrators follow them
//! by recursion.

mod coat;
mod conductor;
mod dielectric;
pub mod fresnel;
pub mod gpu;
mod lambert;
pub mod microfacet;
mod mirror;
pub mod normal_detail;
pub mod oren_nayar;
pub mod plastic;
mod thin_dielectric;
pub use normal_detail::NormalDetail;

use crate::math::{PI, Rgb, Vec2, Vec3, avg};
use crate::sampling::polar_to_cosine_hemisphere;
use crate::texture::{Image, Tex};
use microfacet::Distribution;

/// Texture lookups need the images and the hit's UV.
#[derive(Clone, Copy)]
pub struct BsdfCtx<'a> {
    pub images: &'a [std::sync::Arc<Image>],
    pub uv: Vec2,
}

/// GGX (Trowbridge–Reitz) or Beckmann microfacet distribution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Microfacet {
    Ggx,
    Beckmann,
}

/// How a plastic's coat and base share the light ([`plastic`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Coating {
    /// Mitsuba's: the base under a dielectric interface, with its internal reflections.
    Interface,
    /// The metallic–roughness dielectric of glTF (and MTL): the base scaled by what the
    /// coat lets through at both directions, so a white base loses nothing (always rough).
    AlbedoScaled,
    /// Mitsuba's `principled`: Burley's diffuse (with its retro-reflection at this roughness)
    /// beside the coat, neither dimming the other (always rough).
    Disney { roughness: f32 },
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Bsdf {
    /// Lambertian reflection.
    Diffuse { reflectance: Tex },
    /// Oren–Nayar rough diffuse; `sigma` is the facet slope standard deviation in radians.
    OrenNayar { reflectance: Tex, sigma: f32 },
    /// Metal: complex IOR `eta + i k` (relative to the exterior), or Schlick's Fresnel from
    /// `schlick_f0` where given (then `eta`, `k` are unused); `alpha = 0` for a smooth mirror.
    Conductor {
        eta: Rgb,
        k: Rgb,
        specular: Rgb,
        alpha: f32,
        distribution: Microfacet,
        schlick_f0: Option<Rgb>,
        /// The light that single-scattering microfacets lose restored, with Schlick's F0 only
        /// ([`conductor::multiscatter_factor`]; glTF's metal, as Cycles renders it).
        multiscatter: bool,
    },
    /// Perfect mirror with a constant colour (YafaRay `mirror`, Mitsuba `conductor material=none`).
    Mirror { color: Rgb },
    /// Diffuse base under a dielectric coating (Mitsuba `plastic`/`roughplastic`, glTF's
    /// dielectric); `alpha = 0`: smooth (only [`Coating::Interface`]).
    Plastic {
        diffuse: Tex,
        specular: Rgb,
        eta: f32,
        alpha: f32,
        nonlinear: bool,
        distribution: Microfacet,
        coating: Coating,
    },
    /// Glass: `eta` = interior / exterior IOR, `alpha = 0`: smooth.
    Dielectric {
        eta: f32,
        alpha: f32,
        reflect: Rgb,
        transmit: Rgb,
        distribution: Microfacet,
    },
    /// Thin sheet of glass (no refraction offset).
    ThinDielectric {
        eta: f32,
        reflect: Rgb,
        transmit: Rgb,
    },
    /// Invisible surface: rays pass straight through.
    Null,
    /// Stochastic mix `(1 − w)·a + w·b` (YafaRay `blend_mat`).
    Blend {
        a: Box<Bsdf>,
        b: Box<Bsdf>,
        weight: Tex,
    },
    /// A clear coat over `base` ([`coat`]): a GGX reflection of IOR `eta` and roughness
    /// `alpha` (> 0) with weight `weight` in [0, 1], the base dimmed by what it reflects.
    Coated {
        base: Box<Bsdf>,
        weight: f32,
        eta: f32,
        alpha: f32,
    },
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Material {
    pub name: String,
    pub bsdf: Bsdf,
    /// Mitsuba `twosided`: the back side behaves as the front (directions mirrored through the surface).
    pub two_sided: bool,
    /// Mitsuba `mask`: probability that a ray hitting the surface interacts with it (else passes).
    pub opacity: Option<Tex>,
    /// Shading-normal detail from a normal or height map.
    pub normal_detail: Option<NormalDetail>,
}

/// What kind of scattering a sample took.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LobeKind {
    Diffuse,
    Glossy,
    /// A delta lobe (mirror / smooth refraction / pass-through).
    Specular,
}

#[derive(Clone, Copy, Debug)]
pub struct BsdfSample {
    pub wi: Vec3,
    /// `f · |cos θi| / pdf` (for delta lobes: the lobe's throughput).
    pub weight: Rgb,
    /// Solid-angle pdf of the whole BSDF's non-delta part, or the discrete probability for delta lobes.
    pub pdf: f32,
    pub kind: LobeKind,
    pub delta: bool,
    /// Relative IOR crossed (1 for reflection): Russian roulette uses throughput · eta².
    pub eta: f32,
}

/// Why `c` is not a colour a surface or light can have: NaN, infinite or negative.
pub(crate) fn bad_colour(what: &str, c: Rgb) -> Option<String> {
    (!c.is_finite() || c.min_element() < 0.0).then(|| {
        format!(
            "{what} ({}, {}, {}) must be finite and not negative",
            c.x, c.y, c.z
        )
    })
}

/// A constant weight or opacity above 1 (a fraction: it used to be clamped in silence).
pub(crate) fn fraction_above_one(what: &str, t: &Tex) -> Option<String> {
    match t {
        Tex::Const(c) if c.max_element() > 1.0 => Some(format!(
            "{what} ({}, {}, {}) must not exceed 1",
            c.x, c.y, c.z
        )),
        _ => None,
    }
}

pub(crate) fn bad_tex(what: &str, t: &Tex) -> Option<String> {
    match t {
        Tex::Const(c) => bad_colour(what, *c),
        Tex::Image { scale, .. } => bad_colour(&format!("{what} scale"), *scale),
        Tex::Alpha { .. } => None,
    }
}

fn bad_number(what: &str, x: f32, positive: bool) -> Option<String> {
    let ok = x.is_finite() && if positive { x > 0.0 } else { x >= 0.0 };
    (!ok).then(|| {
        format!(
            "{what} {x} must be finite and {}",
            if positive { "positive" } else { "not negative" }
        )
    })
}

/// The IOR of a clear coat whose format gives none: glTF's KHR_materials_clearcoat and MTL's
/// `Pc` both fix it at 1.5.
pub const CLEAR_COAT_IOR: f32 = 1.5;

impl Bsdf {
    /// This BSDF under a clear coat of `(weight, alpha)` and IOR [`CLEAR_COAT_IOR`] (as glTF and
    /// MTL define one); unchanged for `None`.
    pub fn with_clear_coat(self, coat: Option<(f32, f32)>) -> Bsdf {
        match coat {
            Some((weight, alpha)) => Bsdf::Coated {
                base: Box::new(self),
                weight,
                eta: CLEAR_COAT_IOR,
                alpha,
            },
            None => self,
        }
    }

    /// The first value that no surface can have (a negative reflectance, a NaN roughness, a zero
    /// IOR): loaders pass numbers through, and such a value renders black or NaN silently.
    pub fn invalid_value(&self) -> Option<String> {
        match self {
            Bsdf::Diffuse { reflectance } => bad_tex("reflectance", reflectance),
            Bsdf::OrenNayar { reflectance, sigma } => bad_tex("reflectance", reflectance)
                .or_else(|| bad_number("roughness sigma", *sigma, false)),
            Bsdf::Conductor {
                eta,
                k,
                specular,
                alpha,
                schlick_f0,
                multiscatter,
                ..
            } => bad_colour("eta", *eta)
                .or_else(|| bad_colour("k", *k))
                .or_else(|| schlick_f0.and_then(|f0| bad_colour("F0", f0)))
                .or_else(|| {
                    // The multiple-scattering term's F̄ reaches 1 at F0 = 1 and divides past it.
                    schlick_f0
                        .filter(|f0| *multiscatter && f0.max_element() > 1.0)
                        .map(|f0| format!("F0 {f0} above 1 (multiple scattering)"))
                })
                .or_else(|| bad_colour("specular reflectance", *specular))
                .or_else(|| bad_number("roughness alpha", *alpha, false)),
            Bsdf::Mirror { color } => bad_colour("mirror colour", *color),
            Bsdf::Plastic {
                diffuse,
                specular,
                eta,
                alpha,
                coating,
                ..
            } => bad_tex("diffuse reflectance", diffuse)
                .or_else(|| bad_colour("specular reflectance", *specular))
                .or_else(|| bad_number("IOR", *eta, true))
                .or_else(|| bad_number("roughness alpha", *alpha, *coating != Coating::Interface))
                .or_else(|| {
                    // The albedo-scaled base keeps 1 − s·E: a coat weight above 1 makes it negative.
                    (*coating == Coating::AlbedoScaled && specular.max_element() > 1.0)
                        .then(|| format!("coat weight {specular} above 1 (albedo-scaled coat)"))
                }),
            Bsdf::Dielectric {
                eta,
                alpha,
                reflect,
                transmit,
                ..
            } => bad_number("IOR", *eta, true)
                .or_else(|| bad_number("roughness alpha", *alpha, false))
                .or_else(|| bad_colour("specular reflectance", *reflect))
                .or_else(|| bad_colour("specular transmittance", *transmit)),
            Bsdf::ThinDielectric {
                eta,
                reflect,
                transmit,
            } => bad_number("IOR", *eta, true)
                .or_else(|| bad_colour("specular reflectance", *reflect))
                .or_else(|| bad_colour("specular transmittance", *transmit)),
            Bsdf::Null => None,
            Bsdf::Blend { a, b, weight } => a
                .invalid_value()
                .or_else(|| b.invalid_value())
                .or_else(|| bad_tex("blend weight", weight))
                .or_else(|| fraction_above_one("blend weight", weight)),
            Bsdf::Coated {
                base,
                weight,
                eta,
                alpha,
            } => base
                .invalid_value()
                .or_else(|| bad_number("coat IOR", *eta, true))
                .or_else(|| bad_number("coat roughness alpha", *alpha, true))
                .or_else(|| bad_number("coat weight", *weight, false))
                .or_else(|| (*weight > 1.0).then(|| format!("coat weight {weight} above 1"))),
        }
    }
}

/// A constant colour above 1 where the BSDF reflects or transmits by it (see
/// [`Bsdf::energy_gain`]).
fn above_one(what: &str, c: Rgb) -> Option<String> {
    (c.max_element() > 1.0).then(|| {
        format!(
            "{what} ({}, {}, {}) exceeds 1: the surface gives back more light than it receives",
            c.x, c.y, c.z
        )
    })
}

fn tex_above_one(what: &str, t: &Tex) -> Option<String> {
    match t {
        Tex::Const(c) => above_one(what, *c),
        _ => None,
    }
}

impl Bsdf {
    /// The first constant reflectance or transmittance above 1: valid numbers, but a surface that
    /// creates light (a typo for 0.2, or 0–255 colours), which slows convergence and brightens
    /// every bounce. Loaders warn of it.
    pub fn energy_gain(&self) -> Option<String> {
        match self {
            Bsdf::Diffuse { reflectance } | Bsdf::OrenNayar { reflectance, .. } => {
                tex_above_one("reflectance", reflectance)
            }
            Bsdf::Conductor { specular, .. } => above_one("specular reflectance", *specular),
            Bsdf::Mirror { color } => above_one("mirror colour", *color),
            Bsdf::Plastic { diffuse, .. } => tex_above_one("diffuse reflectance", diffuse),
            Bsdf::Dielectric {
                reflect, transmit, ..
            }
            | Bsdf::ThinDielectric {
                reflect, transmit, ..
            } => above_one("specular reflectance", *reflect)
                .or_else(|| above_one("specular transmittance", *transmit)),
            Bsdf::Null => None,
            Bsdf::Blend { a, b, .. } => a.energy_gain().or_else(|| b.energy_gain()),
            Bsdf::Coated { base, .. } => base.energy_gain(),
        }
    }
}

impl Material {
    pub fn diffuse(name: &str, reflectance: Rgb) -> Self {
        Material {
            name: name.into(),
            bsdf: Bsdf::Diffuse {
                reflectance: Tex::Const(reflectance),
            },
            two_sided: false,
            opacity: None,
            normal_detail: None,
        }
    }

    /// Maps (wo, wi) to the side the BSDF is defined on: two-sided materials see their back side
    /// as the front.
    #[inline]
    fn orient(&self, wo: Vec3, wi: Vec3) -> (Vec3, Vec3, bool) {
        if self.two_sided && wo.z < 0.0 {
            (
                Vec3::new(wo.x, wo.y, -wo.z),
                Vec3::new(wi.x, wi.y, -wi.z),
                true,
            )
        } else {
            (wo, wi, false)
        }
    }

    pub fn eval(&self, ctx: &BsdfCtx, wo: Vec3, wi: Vec3) -> Rgb {
        let (wo, wi, _) = self.orient(wo, wi);
        self.bsdf.eval(ctx, wo, wi)
    }

    pub fn pdf(&self, ctx: &BsdfCtx, wo: Vec3, wi: Vec3) -> f32 {
        let (wo, wi, _) = self.orient(wo, wi);
        self.bsdf.pdf(ctx, wo, wi)
    }

    /// Samples the whole BSDF (lobes and delta parts): `u_lobe` picks a component.
    pub fn sample(&self, ctx: &BsdfCtx, wo: Vec3, u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        let (wo2, _, flipped) = self.orient(wo, Vec3::Z);
        let mut s = self.bsdf.sample(ctx, wo2, u_lobe, u)?;
        if flipped {
            s.wi.z = -s.wi.z;
        }
        (s.weight.is_finite() && s.pdf > 0.0).then_some(s)
    }

    /// Diffuse albedo ρ as photon density estimation needs it (`L = ρ/π · E`).
    pub fn diffuse_reflectance(&self, ctx: &BsdfCtx) -> Rgb {
        self.bsdf.diffuse_reflectance(ctx)
    }

    /// Number of non-delta lobes (0 for purely specular materials).
    pub fn lobe_count(&self) -> usize {
        self.bsdf.lobe_count()
    }
    pub fn lobe_transmits(&self, lobe: usize) -> bool {
        self.bsdf.lobe_transmits(lobe)
    }
    /// Whether lobe `lobe` is a cosine lobe: its pdf depends on the directions' heights (z) only.
    pub fn lobe_is_cosine(&self, lobe: usize) -> bool {
        self.bsdf.lobe_is_cosine(lobe)
    }
    /// [`Material::lobe_pdf`] of a cosine lobe ([`Material::lobe_is_cosine`]) without the model
    /// dispatch: the micro traversal asks it of nearly every node it visits.
    #[inline]
    pub fn cosine_lobe_pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        let (wo, wi, _) = self.orient(wo, wi);
        lambert::pdf(wo, wi)
    }
    /// [`Material::lobe_inverse_square`] of a cosine lobe, without the model dispatch.
    #[inline]
    pub fn cosine_lobe_inverse_square(&self, wo: Vec3, wi: Vec3) -> Option<Vec2> {
        let (wo, wi, _) = self.orient(wo, wi);
        lambert::inverse_square(wo, wi)
    }
    /// Samples lobe `lobe` from polar parameters `(u1 radial, u2 angular)`: `(wi, f·cos/pdf, pdf)`.
    pub fn lobe_sample(
        &self,
        ctx: &BsdfCtx,
        lobe: usize,
        wo: Vec3,
        u: Vec2,
    ) -> Option<(Vec3, Rgb, f32)> {
        let (wo2, _, flipped) = self.orient(wo, Vec3::Z);
        let (mut wi, w, p) = self.bsdf.lobe_sample(ctx, lobe, wo2, u)?;
        if flipped {
            wi.z = -wi.z;
        }
        Some((wi, w, p))
    }
    pub fn lobe_eval(&self, ctx: &BsdfCtx, lobe: usize, wo: Vec3, wi: Vec3) -> Rgb {
        let (wo, wi, _) = self.orient(wo, wi);
        self.bsdf.lobe_eval(ctx, lobe, wo, wi)
    }
    pub fn lobe_pdf(&self, ctx: &BsdfCtx, lobe: usize, wo: Vec3, wi: Vec3) -> f32 {
        let (wo, wi, _) = self.orient(wo, wi);
        self.bsdf.lobe_pdf(ctx, lobe, wo, wi)
    }
    /// Inverse of [`lobe_sample`](Self::lobe_sample): the `(u1, u2)` that sample `wi`, if any does.
    pub fn lobe_inverse(&self, ctx: &BsdfCtx, lobe: usize, wo: Vec3, wi: Vec3) -> Option<Vec2> {
        let (wo, wi, _) = self.orient(wo, wi);
        self.bsdf.lobe_inverse(ctx, lobe, wo, wi)
    }

    /// [`Material::lobe_inverse`] carried on to the unit square of the micro-buffer's pixels.
    pub fn lobe_inverse_square(
        &self,
        ctx: &BsdfCtx,
        lobe: usize,
        wo: Vec3,
        wi: Vec3,
    ) -> Option<Vec2> {
        let (wo, wi, _) = self.orient(wo, wi);
        self.bsdf.lobe_inverse_square(ctx, lobe, wo, wi)
    }

    /// True when the material has no non-delta component (mirror, smooth glass, null).
    pub fn is_delta(&self) -> bool {
        self.lobe_count() == 0
    }

    /// Opacity at the hit (1 when the material has no mask).
    pub fn opacity(&self, images: &[std::sync::Arc<Image>], uv: Vec2) -> f32 {
        self.opacity
            .as_ref()
            .map(|t| crate::math::avg(t.eval(images, uv)).clamp(0.0, 1.0))
            .unwrap_or(1.0)
    }
}

impl Bsdf {
    fn distribution(kind: Microfacet, alpha: f32) -> Distribution {
        Distribution::new(kind, alpha)
    }

    /// Blend weight `w` of component `b` at the hit.
    fn blend_weight(ctx: &BsdfCtx, weight: &Tex) -> f32 {
        avg(weight.eval(ctx.images, ctx.uv)).clamp(0.0, 1.0)
    }

    /// Probability of sampling a rough plastic's coat from `wo`: Mitsuba's rule, with the
    /// coat's reflectance seen from `wo` (`1 − t(θo)`; albedo-scaled: its weight times `E(θo)`).
    fn coat_probability(
        ssw: f32,
        specular: Rgb,
        eta: f32,
        alpha: f32,
        distribution: Microfacet,
        coating: Coating,
        wo: Vec3,
    ) -> f32 {
        let t = plastic::tables(distribution, alpha, eta);
        let r = match coating {
            Coating::Interface => 1.0 - t.transmittance(wo.z),
            Coating::AlbedoScaled | Coating::Disney { .. } => {
                (avg(specular) * t.coat_albedo_at(wo.z)).clamp(0.0, 1.0)
            }
        };
        plastic::prob_specular(ssw, r)
    }

    /// Mitsuba's specular sampling weight, with the diffuse texture's value at the hit standing
    /// in for its mean (this only steers sampling; the estimate's expectation is unchanged).
    fn specular_sampling_weight(rho: Rgb, specular: Rgb) -> f32 {
        let (d, s) = (avg(rho).max(0.0), avg(specular).max(0.0));
        if d + s > 0.0 { s / (d + s) } else { 0.5 }
    }

    pub fn eval(&self, ctx: &BsdfCtx, wo: Vec3, wi: Vec3) -> Rgb {
        match self {
            Bsdf::Blend { a, b, weight } => {
                let w = Self::blend_weight(ctx, weight);
                a.eval(ctx, wo, wi) * (1.0 - w) + b.eval(ctx, wo, wi) * w
            }
            _ => (0..self.lobe_count())
                .map(|l| self.lobe_eval(ctx, l, wo, wi))
                .sum(),
        }
    }

    /// Density of [`sample`](Self::sample) producing `wi` through a non-delta component.
    pub fn pdf(&self, ctx: &BsdfCtx, wo: Vec3, wi: Vec3) -> f32 {
        match self {
            Bsdf::Diffuse { .. } | Bsdf::OrenNayar { .. } => lambert::pdf(wo, wi),
            &Bsdf::Conductor {
                alpha,
                distribution,
                ..
            } if alpha > 0.0 => {
                if wo.z <= 0.0 || wi.z <= 0.0 {
                    return 0.0;
                }
                let d = Self::distribution(distribution, alpha);
                let h = (wo + wi).normalize();
                d.pdf_m(wo, h) / (4.0 * wi.dot(h))
            }
            Bsdf::Plastic {
                diffuse,
                specular,
                eta,
                alpha,
                distribution,
                coating,
                ..
            } => {
                if wo.z <= 0.0 || wi.z <= 0.0 {
                    return 0.0;
                }
                let rho = diffuse.eval(ctx.images, ctx.uv);
                let ssw = Self::specular_sampling_weight(rho, *specular);
                if *alpha > 0.0 {
                    let ps = Self::coat_probability(
                        ssw,
                        *specular,
                        *eta,
                        *alpha,
                        *distribution,
                        *coating,
                        wo,
                    );
                    let d = Self::distribution(*distribution, *alpha);
                    let h = (wo + wi).normalize();
                    ps * d.pdf_m(wo, h) / (4.0 * wi.dot(h)) + (1.0 - ps) * lambert::pdf(wo, wi)
                } else {
                    let ps = plastic::prob_specular(ssw, fresnel::dielectric(wo.z, *eta).0);
                    (1.0 - ps) * lambert::pdf(wo, wi)
                }
            }
            &Bsdf::Dielectric {
                eta,
                alpha,
                distribution,
                ..
            } if alpha > 0.0 => {
                dielectric::rough_pdf(&Self::distribution(distribution, alpha), eta, wo, wi)
            }
            Bsdf::Blend { a, b, weight } => {
                let w = Self::blend_weight(ctx, weight);
                a.pdf(ctx, wo, wi) * (1.0 - w) + b.pdf(ctx, wo, wi) * w
            }
            Bsdf::Coated { base, .. } => {
                let pc = self.coat_pick(ctx, wo);
                pc * self.lobe_pdf(ctx, 0, wo, wi) + (1.0 - pc) * base.pdf(ctx, wo, wi)
            }
            _ => 0.0,
        }
    }

    /// A non-delta sample in direction `wi`: weight `eval / pdf` with the whole BSDF's pdf.
    fn continuous_sample(
        &self,
        ctx: &BsdfCtx,
        wo: Vec3,
        wi: Vec3,
        kind: LobeKind,
    ) -> Option<BsdfSample> {
        let pdf = self.pdf(ctx, wo, wi);
        if !(pdf > 0.0) || !wi.is_finite() {
            return None;
        }
        let eta = match self {
            Bsdf::Dielectric { eta, .. } if wo.z * wi.z < 0.0 => {
                if wo.z > 0.0 {
                    *eta
                } else {
                    1.0 / *eta
                }
            }
            _ => 1.0,
        };
        Some(BsdfSample {
            wi,
            weight: self.eval(ctx, wo, wi) / pdf,
            pdf,
            kind,
            delta: false,
            eta,
        })
    }

    pub fn sample(&self, ctx: &BsdfCtx, wo: Vec3, u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        match self {
            Bsdf::Diffuse { reflectance } => {
                let (wi, w, pdf) = lambert::sample(reflectance.eval(ctx.images, ctx.uv), wo, u)?;
                Some(BsdfSample {
                    wi,
                    weight: w,
                    pdf,
                    kind: LobeKind::Diffuse,
                    delta: false,
                    eta: 1.0,
                })
            }
            Bsdf::OrenNayar { .. } => {
                if wo.z <= 0.0 {
                    return None;
                }
                let wi = polar_to_cosine_hemisphere(u);
                self.continuous_sample(ctx, wo, wi, LobeKind::Diffuse)
            }
            &Bsdf::Conductor {
                eta,
                k,
                specular,
                alpha,
                distribution,
                schlick_f0,
                ..
            } => {
                if wo.z <= 0.0 {
                    return None;
                }
                if alpha > 0.0 {
                    let d = Self::distribution(distribution, alpha);
                    let h = d.sample_m(wo, u);
                    let wi = fresnel::reflect(wo, h);
                    if wi.z <= 0.0 || wo.dot(h) <= 0.0 {
                        return None;
                    }
                    self.continuous_sample(ctx, wo, wi, LobeKind::Glossy)
                } else {
                    Some(mirror::delta_reflection(
                        wo,
                        conductor::smooth_weight(eta, k, schlick_f0, specular, wo),
                        1.0,
                    ))
                }
            }
            &Bsdf::Mirror { color } => mirror::sample(color, wo),
            Bsdf::Plastic {
                diffuse,
                specular,
                eta,
                alpha,
                nonlinear: _,
                distribution,
                coating,
            } => {
                if wo.z <= 0.0 {
                    return None;
                }
                let rho = diffuse.eval(ctx.images, ctx.uv);
                let ssw = Self::specular_sampling_weight(rho, *specular);
                if *alpha > 0.0 {
                    let ps = Self::coat_probability(
                        ssw,
                        *specular,
                        *eta,
                        *alpha,
                        *distribution,
                        *coating,
                        wo,
                    );
                    let (wi, kind) = if u_lobe < ps {
                        let d = Self::distribution(*distribution, *alpha);
                        let h = d.sample_m(wo, u);
                        if wo.dot(h) <= 0.0 {
                            return None;
                        }
                        (fresnel::reflect(wo, h), LobeKind::Glossy)
                    } else {
                        (polar_to_cosine_hemisphere(u), LobeKind::Diffuse)
                    };
                    if wi.z <= 0.0 {
                        return None;
                    }
                    self.continuous_sample(ctx, wo, wi, kind)
                } else {
                    let f = fresnel::dielectric(wo.z, *eta).0;
                    let ps = plastic::prob_specular(ssw, f);
                    if u_lobe < ps {
                        Some(mirror::delta_reflection(wo, *specular * (f / ps), ps))
                    } else {
                        let wi = polar_to_cosine_hemisphere(u);
                        self.continuous_sample(ctx, wo, wi, LobeKind::Diffuse)
                    }
                }
            }
            &Bsdf::Dielectric {
                eta,
                alpha,
                reflect,
                transmit,
                distribution,
            } => {
                if alpha > 0.0 {
                    let d = Self::distribution(distribution, alpha);
                    let (wi, _) = dielectric::rough_sample(&d, eta, wo, u_lobe, u)?;
                    self.continuous_sample(ctx, wo, wi, LobeKind::Glossy)
                } else {
                    dielectric::smooth_sample(eta, reflect, transmit, wo, u_lobe)
                }
            }
            &Bsdf::ThinDielectric {
                eta,
                reflect,
                transmit,
            } => thin_dielectric::sample(eta, reflect, transmit, wo, u_lobe),
            Bsdf::Null => Some(BsdfSample {
                wi: -wo,
                weight: Rgb::ONE,
                pdf: 1.0,
                kind: LobeKind::Specular,
                delta: true,
                eta: 1.0,
            }),
            Bsdf::Blend { a, b, weight } => {
                let w = Self::blend_weight(ctx, weight);
                // Pick a component with probability equal to its blend weight, reusing u_lobe.
                let (child, p, ul) = if u_lobe < w {
                    (b, w, u_lobe / w)
                } else {
                    (a, 1.0 - w, (u_lobe - w) / (1.0 - w))
                };
                let s = child.sample(ctx, wo, ul.min(1.0 - f32::EPSILON), u)?;
                if s.delta {
                    // weight = (p · f_delta) / (p · pdf_delta): unchanged.
                    Some(BsdfSample {
                        pdf: s.pdf * p,
                        ..s
                    })
                } else {
                    let mut r = self.continuous_sample(ctx, wo, s.wi, s.kind)?;
                    r.eta = s.eta;
                    Some(r)
                }
            }
            Bsdf::Coated { base, .. } => {
                let pc = self.coat_pick(ctx, wo);
                if u_lobe < pc {
                    let (wi, _) = self.lobe_direction(ctx, 0, wo, u)?;
                    return self.continuous_sample(ctx, wo, wi, LobeKind::Glossy);
                }
                let ul = ((u_lobe - pc) / (1.0 - pc)).min(1.0 - f32::EPSILON);
                let s = base.sample(ctx, wo, ul, u)?;
                if s.delta {
                    let (t, weight) = self.coat_tables().expect("a coat");
                    let g = coat::base_factor(t, weight, coat::BaseLobe::Narrow, wo, s.wi);
                    Some(BsdfSample {
                        weight: s.weight * (g / (1.0 - pc)),
                        pdf: s.pdf * (1.0 - pc),
                        ..s
                    })
                } else {
                    let mut r = self.continuous_sample(ctx, wo, s.wi, s.kind)?;
                    r.eta = s.eta;
                    Some(r)
                }
            }
        }
    }

    /// A coat's tables and weight (`None` for other models).
    fn coat_tables(&self) -> Option<(&'static plastic::CoatingTables, f32)> {
        match *self {
            Bsdf::Coated {
                weight, eta, alpha, ..
            } => Some((plastic::tables(Microfacet::Ggx, alpha, eta), weight)),
            _ => None,
        }
    }

    /// For a coat: the probability of sampling it rather than its base from `wo`.
    fn coat_pick(&self, ctx: &BsdfCtx, wo: Vec3) -> f32 {
        match (self, self.coat_tables()) {
            (Bsdf::Coated { base, .. }, Some((t, weight))) => {
                coat::pick_probability(t, weight, base.sampling_albedo(ctx), wo)
            }
            _ => 0.0,
        }
    }

    /// A rough guess of how much the BSDF reflects, to share samples between a coat and its base.
    fn sampling_albedo(&self, ctx: &BsdfCtx) -> f32 {
        match self {
            Bsdf::Diffuse { reflectance } | Bsdf::OrenNayar { reflectance, .. } => {
                avg(reflectance.eval(ctx.images, ctx.uv))
            }
            Bsdf::Conductor {
                specular,
                schlick_f0,
                ..
            } => avg(schlick_f0.unwrap_or(Rgb::ONE) * *specular),
            Bsdf::Mirror { color } => avg(*color),
            Bsdf::Plastic {
                diffuse, specular, ..
            } => avg(diffuse.eval(ctx.images, ctx.uv)) + 0.04 * avg(*specular),
            Bsdf::Dielectric { .. } | Bsdf::ThinDielectric { .. } | Bsdf::Null => 1.0,
            Bsdf::Blend { a, b, weight } => {
                let w = Self::blend_weight(ctx, weight);
                a.sampling_albedo(ctx) * (1.0 - w) + b.sampling_albedo(ctx) * w
            }
            Bsdf::Coated { base, .. } => base.sampling_albedo(ctx),
        }
    }

    /// For a coat: the factor on its lobe `lobe` (the coat's own is 0; see [`coat`]).
    fn coat_factor(&self, lobe: usize, wo: Vec3, wi: Vec3) -> f32 {
        match (self, self.coat_tables()) {
            (Bsdf::Coated { base, .. }, Some((t, weight))) => {
                coat::base_factor(t, weight, base.coat_lobe_kind(t, weight, lobe - 1), wo, wi)
            }
            _ => 1.0,
        }
    }

    /// How this base's lobe `lobe` meets a coat of tables `t` and weight `weight`: a cosine lobe
    /// with its normaliser (the albedo-scaled plastic's from its own table), or a narrow one.
    pub(crate) fn coat_lobe_kind(
        &self,
        t: &'static plastic::CoatingTables,
        weight: f32,
        lobe: usize,
    ) -> coat::BaseLobe {
        let (leaf, l) = self.lobe_leaf(lobe);
        if !leaf.lobe_is_cosine(l) {
            return coat::BaseLobe::Narrow;
        }
        let norm = match *leaf {
            Bsdf::Plastic {
                specular,
                eta,
                alpha,
                distribution,
                coating: Coating::AlbedoScaled,
                ..
            } => {
                let base = plastic::tables(distribution, alpha, eta);
                coat::albedo_scaled_norm(t, weight, base, avg(specular))
            }
            _ => coat::lambert_norm(t, weight),
        };
        coat::BaseLobe::Cosine { norm }
    }

    /// For a coat: the normalisers of its base's cosine lobes, in lobe order.
    pub(crate) fn coat_cosine_norms(&self) -> Vec<f32> {
        match (self, self.coat_tables()) {
            (Bsdf::Coated { base, .. }, Some((t, weight))) => (0..base.lobe_count())
                .filter_map(|l| match base.coat_lobe_kind(t, weight, l) {
                    coat::BaseLobe::Cosine { norm } => Some(norm),
                    coat::BaseLobe::Narrow => None,
                })
                .collect(),
            _ => vec![],
        }
    }

    /// The model holding lobe `lobe` through blends, and its index there.
    fn lobe_leaf(&self, lobe: usize) -> (&Bsdf, usize) {
        match self {
            Bsdf::Blend { a, b, .. } => {
                let (c, l) = Self::blend_lobe(a, b, lobe);
                c.lobe_leaf(l)
            }
            _ => (self, lobe),
        }
    }

    /// Diffuse albedo for photon density estimation: `π · f_diffuse(n, n)` of the diffuse
    /// lobes (Lambert and Oren–Nayar report `ρ`), 0 for purely glossy / specular models.
    pub fn diffuse_reflectance(&self, ctx: &BsdfCtx) -> Rgb {
        match self {
            Bsdf::Diffuse { reflectance } | Bsdf::OrenNayar { reflectance, .. } => {
                reflectance.eval(ctx.images, ctx.uv)
            }
            Bsdf::Plastic { .. } => {
                let l = self.lobe_count() - 1;
                self.lobe_eval(ctx, l, Vec3::Z, Vec3::Z) * PI
            }
            Bsdf::Blend { a, b, weight } => {
                let w = Self::blend_weight(ctx, weight);
                a.diffuse_reflectance(ctx) * (1.0 - w) + b.diffuse_reflectance(ctx) * w
            }
            Bsdf::Coated { base, .. } => match self.coat_tables() {
                Some((t, weight)) => {
                    let norm = coat::lambert_norm(t, weight);
                    base.diffuse_reflectance(ctx)
                        * coat::base_factor(
                            t,
                            weight,
                            coat::BaseLobe::Cosine { norm },
                            Vec3::Z,
                            Vec3::Z,
                        )
                }
                None => Rgb::ZERO,
            },
            _ => Rgb::ZERO,
        }
    }

    pub fn lobe_is_cosine(&self, lobe: usize) -> bool {
        match self {
            Bsdf::Blend { a, b, .. } => {
                let (c, l) = Self::blend_lobe(a, b, lobe);
                c.lobe_is_cosine(l)
            }
            Bsdf::Coated { base, .. } => lobe > 0 && base.lobe_is_cosine(lobe - 1),
            _ => matches!(self.lobe_model(lobe), Some(LobeModel::Cosine)),
        }
    }

    pub fn lobe_count(&self) -> usize {
        match self {
            Bsdf::Diffuse { .. } | Bsdf::OrenNayar { .. } => 1,
            Bsdf::Conductor { alpha, .. } => (*alpha > 0.0) as usize,
            Bsdf::Plastic { alpha, .. } => 1 + (*alpha > 0.0) as usize,
            Bsdf::Dielectric { alpha, .. } => 2 * (*alpha > 0.0) as usize,
            Bsdf::Mirror { .. } | Bsdf::ThinDielectric { .. } | Bsdf::Null => 0,
            Bsdf::Blend { a, b, .. } => a.lobe_count() + b.lobe_count(),
            Bsdf::Coated { base, .. } => 1 + base.lobe_count(),
        }
    }

    /// For a blend: the component holding `lobe`, its index there and its blend factor.
    fn blend_child<'s>(
        ctx: &BsdfCtx,
        a: &'s Bsdf,
        b: &'s Bsdf,
        weight: &Tex,
        lobe: usize,
    ) -> (&'s Bsdf, usize, f32) {
        let w = Self::blend_weight(ctx, weight);
        let (c, l) = Self::blend_lobe(a, b, lobe);
        (c, l, if lobe < a.lobe_count() { 1.0 - w } else { w })
    }

    /// For a blend: the component holding `lobe` and its index there.
    fn blend_lobe<'s>(a: &'s Bsdf, b: &'s Bsdf, lobe: usize) -> (&'s Bsdf, usize) {
        let na = a.lobe_count();
        if lobe < na { (a, lobe) } else { (b, lobe - na) }
    }

    pub fn lobe_transmits(&self, lobe: usize) -> bool {
        match self {
            Bsdf::Dielectric { .. } => lobe == 1,
            Bsdf::Blend { a, b, .. } => {
                let (c, l) = Self::blend_lobe(a, b, lobe);
                c.lobe_transmits(l)
            }
            Bsdf::Coated { base, .. } => lobe > 0 && base.lobe_transmits(lobe - 1),
            _ => false,
        }
    }

    /// What kind of scattering lobe `lobe` is (diffuse cosine lobe or glossy microfacet lobe).
    pub fn lobe_kind(&self, lobe: usize) -> LobeKind {
        match self {
            Bsdf::Diffuse { .. } | Bsdf::OrenNayar { .. } => LobeKind::Diffuse,
            Bsdf::Plastic { .. } if lobe + 1 == self.lobe_count() => LobeKind::Diffuse,
            Bsdf::Blend { a, b, .. } => {
                let na = a.lobe_count();
                if lobe < na {
                    a.lobe_kind(lobe)
                } else {
                    b.lobe_kind(lobe - na)
                }
            }
            Bsdf::Coated { base, .. } if lobe > 0 => base.lobe_kind(lobe - 1),
            _ => LobeKind::Glossy,
        }
    }

    /// The lobe's sampling map: `(wi, pdf)`.
    fn lobe_direction(&self, ctx: &BsdfCtx, lobe: usize, wo: Vec3, u: Vec2) -> Option<(Vec3, f32)> {
        match self {
            Bsdf::Blend { a, b, weight } => {
                let (c, l, _) = Self::blend_child(ctx, a, b, weight, lobe);
                c.lobe_direction(ctx, l, wo, u)
            }
            Bsdf::Coated { base, .. } if lobe > 0 => base.lobe_direction(ctx, lobe - 1, wo, u),
            _ => match self.lobe_model(lobe)? {
                LobeModel::Cosine => {
                    if wo.z <= 0.0 {
                        return None;
                    }
                    let wi = polar_to_cosine_hemisphere(u);
                    let p = lambert::pdf(wo, wi);
                    (p > 0.0).then_some((wi, p))
                }
                LobeModel::Reflect(d, one_sided) => {
                    if one_sided && wo.z <= 0.0 {
                        return None;
                    }
                    dielectric::reflect_lobe_sample(&d, wo, u)
                }
                LobeModel::Transmit(d, eta) => dielectric::transmit_lobe_sample(&d, eta, wo, u),
            },
        }
    }

    /// The sampling map behind a (non-blend) lobe.
    fn lobe_model(&self, lobe: usize) -> Option<LobeModel> {
        Some(match *self {
            Bsdf::Diffuse { .. } | Bsdf::OrenNayar { .. } if lobe == 0 => LobeModel::Cosine,
            Bsdf::Conductor {
                alpha,
                distribution,
                ..
            } if alpha > 0.0 && lobe == 0 => {
                LobeModel::Reflect(Self::distribution(distribution, alpha), true)
            }
            Bsdf::Plastic {
                alpha,
                distribution,
                ..
            } => {
                if alpha > 0.0 && lobe == 0 {
                    LobeModel::Reflect(Self::distribution(distribution, alpha), true)
                } else if lobe + 1 == self.lobe_count() {
                    LobeModel::Cosine
                } else {
                    return None;
                }
            }
            Bsdf::Coated { alpha, .. } if lobe == 0 => {
                LobeModel::Reflect(Self::distribution(Microfacet::Ggx, alpha), true)
            }
            Bsdf::Dielectric {
                eta,
                alpha,
                distribution,
                ..
            } if alpha > 0.0 && lobe < 2 => {
                let d = Self::distribution(distribution, alpha);
                if lobe == 0 {
                    LobeModel::Reflect(d, false)
                } else {
                    LobeModel::Transmit(d, eta)
                }
            }
            _ => return None,
        })
    }

    pub fn lobe_sample(
        &self,
        ctx: &BsdfCtx,
        lobe: usize,
        wo: Vec3,
        u: Vec2,
    ) -> Option<(Vec3, Rgb, f32)> {
        if let Bsdf::Diffuse { reflectance } = self {
            return lambert::sample(reflectance.eval(ctx.images, ctx.uv), wo, u);
        }
        let (wi, p) = self.lobe_direction(ctx, lobe, wo, u)?;
        let w = self.lobe_eval(ctx, lobe, wo, wi) / p;
        (w.is_finite() && wi.is_finite()).then_some((wi, w, p))
    }

    pub fn lobe_eval(&self, ctx: &BsdfCtx, lobe: usize, wo: Vec3, wi: Vec3) -> Rgb {
        match self {
            Bsdf::Diffuse { reflectance } if lobe == 0 => {
                lambert::eval(reflectance.eval(ctx.images, ctx.uv), wo, wi)
            }
            Bsdf::OrenNayar { reflectance, sigma } if lobe == 0 => {
                oren_nayar::eval(reflectance.eval(ctx.images, ctx.uv), *sigma, wo, wi)
            }
            &Bsdf::Conductor {
                eta,
                k,
                specular,
                alpha,
                distribution,
                schlick_f0,
                multiscatter,
            } if alpha > 0.0 && lobe == 0 => {
                let f = conductor::rough_eval(
                    &Self::distribution(distribution, alpha),
                    eta,
                    k,
                    schlick_f0,
                    specular,
                    wo,
                    wi,
                );
                match schlick_f0 {
                    Some(f0) if multiscatter && f != Rgb::ZERO => {
                        let t = plastic::tables(distribution, alpha, 1.5);
                        f * conductor::multiscatter_factor(t, f0, wo.z)
                    }
                    _ => f,
                }
            }
            Bsdf::Plastic {
                diffuse,
                specular,
                eta,
                alpha,
                nonlinear,
                distribution,
                coating,
            } => {
                let rough = *alpha > 0.0;
                if rough && lobe == 0 {
                    let d = Self::distribution(*distribution, *alpha);
                    *specular * plastic::coating_eval(&d, *eta, wo, wi)
                } else if lobe + 1 == self.lobe_count() {
                    let rho = diffuse.eval(ctx.images, ctx.uv);
                    if *coating == Coating::AlbedoScaled {
                        let t = plastic::tables(*distribution, *alpha, *eta);
                        plastic::albedo_scaled_base_eval(t, rho, *specular, wo, wi)
                    } else if let Coating::Disney { roughness } = *coating {
                        plastic::disney_base_eval(rho, roughness, wo, wi)
                    } else if rough {
                        let t = plastic::tables(*distribution, *alpha, *eta);
                        plastic::rough_diffuse_eval(t, rho, *eta, *nonlinear, wo, wi)
                    } else {
                        plastic::smooth_diffuse_eval(rho, *eta, *nonlinear, wo, wi)
                    }
                } else {
                    Rgb::ZERO
                }
            }
            &Bsdf::Dielectric {
                eta,
                alpha,
                reflect,
                transmit,
                distribution,
            } if alpha > 0.0 => {
                let d = Self::distribution(distribution, alpha);
                match lobe {
                    0 => reflect * dielectric::rough_eval_r(&d, eta, wo, wi),
                    1 => transmit * dielectric::rough_eval_t(&d, eta, wo, wi),
                    _ => Rgb::ZERO,
                }
            }
            Bsdf::Blend { a, b, weight } => {
                let (c, l, s) = Self::blend_child(ctx, a, b, weight, lobe);
                c.lobe_eval(ctx, l, wo, wi) * s
            }
            &Bsdf::Coated {
                ref base,
                weight,
                eta,
                alpha,
            } => {
                if lobe == 0 {
                    let d = Self::distribution(Microfacet::Ggx, alpha);
                    Rgb::splat(weight * plastic::coating_eval(&d, eta, wo, wi))
                } else {
                    base.lobe_eval(ctx, lobe - 1, wo, wi) * self.coat_factor(lobe, wo, wi)
                }
            }
            _ => Rgb::ZERO,
        }
    }

    pub fn lobe_pdf(&self, ctx: &BsdfCtx, lobe: usize, wo: Vec3, wi: Vec3) -> f32 {
        match self {
            Bsdf::Blend { a, b, weight } => {
                let (c, l, _) = Self::blend_child(ctx, a, b, weight, lobe);
                c.lobe_pdf(ctx, l, wo, wi)
            }
            Bsdf::Coated { base, .. } if lobe > 0 => base.lobe_pdf(ctx, lobe - 1, wo, wi),
            _ => match self.lobe_model(lobe) {
                Some(LobeModel::Cosine) => lambert::pdf(wo, wi),
                Some(LobeModel::Reflect(d, one_sided)) => {
                    if one_sided && wo.z <= 0.0 {
                        0.0
                    } else {
                        dielectric::reflect_lobe_pdf(&d, wo, wi)
                    }
                }
                Some(LobeModel::Transmit(d, eta)) => dielectric::transmit_lobe_pdf(&d, eta, wo, wi),
                None => 0.0,
            },
        }
    }

    pub fn lobe_inverse(&self, ctx: &BsdfCtx, lobe: usize, wo: Vec3, wi: Vec3) -> Option<Vec2> {
        match self {
            Bsdf::Blend { a, b, weight } => {
                let (c, l, _) = Self::blend_child(ctx, a, b, weight, lobe);
                c.lobe_inverse(ctx, l, wo, wi)
            }
            Bsdf::Coated { base, .. } if lobe > 0 => base.lobe_inverse(ctx, lobe - 1, wo, wi),
            _ => match self.lobe_model(lobe)? {
                LobeModel::Cosine => lambert::inverse(wo, wi),
                LobeModel::Reflect(d, one_sided) => {
                    if one_sided && wo.z <= 0.0 {
                        None
                    } else {
                        dielectric::reflect_lobe_inverse(&d, wo, wi)
                    }
                }
                LobeModel::Transmit(d, eta) => dielectric::transmit_lobe_inverse(&d, eta, wo, wi),
            },
        }
    }

    /// The unit-square point whose sample is `wi`. For the cosine lobe that is the concentric
    /// map's inverse at `wi`'s projection on the disc, which the polar parameters would only
    /// reach through an `atan2` and a `sin`/`cos` pair (the micro traversal calls this per splat).
    pub fn lobe_inverse_square(
        &self,
        ctx: &BsdfCtx,
        lobe: usize,
        wo: Vec3,
        wi: Vec3,
    ) -> Option<Vec2> {
        match self {
            Bsdf::Blend { a, b, weight } => {
                let (c, l, _) = Self::blend_child(ctx, a, b, weight, lobe);
                c.lobe_inverse_square(ctx, l, wo, wi)
            }
            Bsdf::Coated { base, .. } if lobe > 0 => {
                base.lobe_inverse_square(ctx, lobe - 1, wo, wi)
            }
            _ => match self.lobe_model(lobe)? {
                LobeModel::Cosine => lambert::inverse_square(wo, wi),
                _ => self
                    .lobe_inverse(ctx, lobe, wo, wi)
                    .map(crate::sampling::polar_params_to_square),
            },
        }
    }
}

/// The sampling map of one lobe.
enum LobeModel {
    /// Cosine-weighted hemisphere (Nusselt), centred on the normal.
    Cosine,
    /// Microfacet reflection by the `D cos` half-vector map; `true`: front side only.
    Reflect(Distribution, bool),
    /// Microfacet refraction (rough dielectric) with relative IOR `eta`.
    Transmit(Distribution, f32),
}
