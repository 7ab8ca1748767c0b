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

pub mod gpu;
mod lambert;

use crate::math::{Rgb, Vec2, Vec3};
use crate::texture::{Image, Tex};

/// Texture lookups need the images and the hit's UV.
#[derive(Clone, Copy)]
pub struct BsdfCtx<'a> {
    pub images: &'a [Image],
    pub uv: Vec2,
}

/// GGX (Trowbridge–Reitz) or Beckmann microfacet distribution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Microfacet {
    Ggx,
    Beckmann,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Bsdf {
    /// Lambertian reflection.
    Diffuse { reflectance: Tex },
    /// Oren–Nayar rough diffuse; `sigma` is the facet slope standard deviation in radians.
    OrenNayar { reflectance: Tex, sigma: f32 },
    /// Metal: complex IOR `eta + i k` (relative to the exterior), `alpha = 0` for a smooth mirror.
    Conductor {
        eta: Rgb,
        k: Rgb,
        specular: Rgb,
        alpha: f32,
        distribution: Microfacet,
    },
    /// Perfect mirror with a constant colour (YafaRay `mirror`, Mitsuba `conductor material=none`).
    Mirror { color: Rgb },
    /// Diffuse base under a dielectric coating (Mitsuba `plastic`/`roughplastic`); `alpha = 0`: smooth.
    Plastic {
        diffuse: Tex,
        specular: Rgb,
        eta: f32,
        alpha: f32,
        nonlinear: bool,
        distribution: Microfacet,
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
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Material {
    pub name: String,
    pub bsdf: Bsdf,
    /// Mitsuba `twosided`: the back side behaves as the front (directions mirrored through the surface).
    pub two_sided: bool,
    /// Mitsuba `mask`: probability that a ray hitting the surface interacts with it (else passes).
    pub opacity: Option<Tex>,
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

impl Material {
    pub fn diffuse(name: &str, reflectance: Rgb) -> Self {
        Material {
            name: name.into(),
            bsdf: Bsdf::Diffuse {
                reflectance: Tex::Const(reflectance),
            },
            two_sided: false,
            opacity: None,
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

    /// True when the material has no non-delta component (mirror, smooth glass, null).
    pub fn is_delta(&self) -> bool {
        self.lobe_count() == 0
    }

    /// Opacity at the hit (1 when the material has no mask).
    pub fn opacity(&self, images: &[Image], uv: Vec2) -> f32 {
        self.opacity
            .as_ref()
            .map(|t| crate::math::avg(t.eval(images, uv)).clamp(0.0, 1.0))
            .unwrap_or(1.0)
    }
}

impl Bsdf {
    pub fn eval(&self, ctx: &BsdfCtx, wo: Vec3, wi: Vec3) -> Rgb {
        match self {
            Bsdf::Diffuse { reflectance } => {
                lambert::eval(reflectance.eval(ctx.images, ctx.uv), wo, wi)
            }
            _ => (0..self.lobe_count())
                .map(|l| self.lobe_eval(ctx, l, wo, wi))
                .sum(),
        }
    }

    pub fn pdf(&self, ctx: &BsdfCtx, wo: Vec3, wi: Vec3) -> f32 {
        match self {
            Bsdf::Diffuse { .. } => lambert::pdf(wo, wi),
            _ => 0.0,
        }
    }

    pub fn sample(&self, ctx: &BsdfCtx, wo: Vec3, _u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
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
            _ => None,
        }
    }

    pub fn diffuse_reflectance(&self, ctx: &BsdfCtx) -> Rgb {
        match self {
            Bsdf::Diffuse { reflectance } => reflectance.eval(ctx.images, ctx.uv),
            _ => Rgb::ZERO,
        }
    }

    pub fn lobe_count(&self) -> usize {
        match self {
            Bsdf::Diffuse { .. } => 1,
            _ => 0,
        }
    }

    pub fn lobe_transmits(&self, _lobe: usize) -> bool {
        false
    }

    pub fn lobe_sample(
        &self,
        ctx: &BsdfCtx,
        _lobe: usize,
        wo: Vec3,
        u: Vec2,
    ) -> Option<(Vec3, Rgb, f32)> {
        match self {
            Bsdf::Diffuse { reflectance } => {
                lambert::sample(reflectance.eval(ctx.images, ctx.uv), wo, u)
            }
            _ => None,
        }
    }

    pub fn lobe_eval(&self, ctx: &BsdfCtx, _lobe: usize, wo: Vec3, wi: Vec3) -> Rgb {
        match self {
            Bsdf::Diffuse { reflectance } => {
                lambert::eval(reflectance.eval(ctx.images, ctx.uv), wo, wi)
            }
            _ => Rgb::ZERO,
        }
    }

    pub fn lobe_pdf(&self, _ctx: &BsdfCtx, _lobe: usize, wo: Vec3, wi: Vec3) -> f32 {
        match self {
            Bsdf::Diffuse { .. } => lambert::pdf(wo, wi),
            _ => 0.0,
        }
    }

    pub fn lobe_inverse(&self, _ctx: &BsdfCtx, _lobe: usize, wo: Vec3, wi: Vec3) -> Option<Vec2> {
        match self {
            Bsdf::Diffuse { .. } => lambert::inverse(wo, wi),
            _ => None,
        }
    }
}
