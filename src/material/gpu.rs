//! What the OpenCL microrenderer needs of a material: a Pod parameter block, and the OpenCL C
//! snippet of its lobes (`sample`, `pdf`, `inverse`), kept in a `.cl` file beside the Rust model.
//! The program is assembled from the snippets of the materials present, with a switch on the tag.
//!
//! Every lobed model has a snippet (Lambert, Oren–Nayar, rough conductor, smooth and rough
//! plastic, rough dielectric) and so do the lobe-less ones (one shared `delta` snippet that
//! samples nothing: a gather point on them never makes a task). A blend and a clear coat are
//! *composites*: the block names the blocks of the children (a blend's two, a coat's base),
//! appended after the scene's materials by [`gpu_materials`], and the snippet calls the leaf
//! dispatch on them. Refused (no snippet, so the OpenCL strategy refuses the scene naming the
//! material): a blend whose weight is a texture (the factor would have to travel with each
//! task), and a composite inside a composite (OpenCL C has no recursion) but for a blend of
//! leaves under a coat, whose snippet calls the blend's lobes itself.

use super::microfacet::Distribution;
use super::{Bsdf, BsdfCtx, Coating, Material, Microfacet, fresnel, plastic};
use crate::cl_layout;
use crate::math::{Rgb, avg};
use crate::texture::Tex;

/// Material tags shared with OpenCL (`MAT_*` defines). 0: no snippet.
pub const MAT_DIFFUSE: u32 = 1;
pub const MAT_OREN_NAYAR: u32 = 2;
pub const MAT_CONDUCTOR: u32 = 3;
pub const MAT_PLASTIC: u32 = 4;
pub const MAT_DIELECTRIC: u32 = 5;
pub const MAT_BLEND: u32 = 6;
pub const MAT_DELTA: u32 = 7;
pub const MAT_COATED: u32 = 8;

/// Scalars of [`GpuMaterial::params`] (the rough conductor needs 13).
pub const GPU_PARAMS: usize = 16;

/// Declares the slots of `GpuMaterial::params` per model, once: Rust packs by these constants
/// and the kernels read by the `P_<NAME>` defines generated from [`PARAM_SLOTS`] (a vector
/// slot's three floats start there).
macro_rules! param_slots {
    ($($name:ident = $slot:expr),* $(,)?) => {
        pub mod slot {
            $(pub const $name: usize = $slot;)*
        }
        /// Every slot as (name, index), for the OpenCL defines.
        pub const PARAM_SLOTS: &[(&str, usize)] = &[$((stringify!($name), $slot)),*];
    };
}

param_slots! {
    OREN_NAYAR_SIGMA = 0,
    CONDUCTOR_ETA = 0,
    CONDUCTOR_K = 3,
    CONDUCTOR_SPECULAR = 6,
    CONDUCTOR_ALPHA = 9,
    CONDUCTOR_DISTRIBUTION = 10,
    CONDUCTOR_SCHLICK = 11,
    CONDUCTOR_MULTISCATTER_AVERAGE = 12,
    PLASTIC_SPECULAR = 0,
    PLASTIC_ETA = 3,
    PLASTIC_ALPHA = 4,
    PLASTIC_DISTRIBUTION = 5,
    PLASTIC_NONLINEAR = 6,
    PLASTIC_INT_REFLECTANCE = 7,
    PLASTIC_COATING = 8,
    PLASTIC_COAT_ALBEDO_AVERAGE = 9,
    PLASTIC_DISNEY_ROUGHNESS = 10,
    DIELECTRIC_ETA = 0,
    DIELECTRIC_ALPHA = 1,
    DIELECTRIC_DISTRIBUTION = 2,
    DIELECTRIC_REFLECT = 3,
    DIELECTRIC_TRANSMIT = 6,
    BLEND_WEIGHT = 0,
    BLEND_A_OFFSET = 1,
    BLEND_B_OFFSET = 2,
    BLEND_A_LOBES = 3,
    COATED_WEIGHT = 0,
    COATED_ETA = 1,
    COATED_ALPHA = 2,
    COATED_COSINE_NORM = 3,
    COATED_BASE_OFFSET = 4,
    COATED_BASE_COSINE = 5,
}

/// Writes a colour's three floats from `slot` on.
fn put3(p: &mut [f32; GPU_PARAMS], slot: usize, c: Rgb) {
    p[slot..slot + 3].copy_from_slice(&c.to_array());
}

/// `#define P_<NAME> <slot>` for every slot.
pub fn param_slot_defines() -> String {
    PARAM_SLOTS
        .iter()
        .map(|(name, slot)| format!("#define P_{name} {slot}u\n"))
        .collect()
}

/// Per-material parameters on the device. Spatially varying colours (textures) are evaluated on
/// the host at each gather point and passed with the task as `albedo` (see
/// [`Material::lobe_albedo`]). The layout of `params` per tag is documented at each packer below
/// and read by the accessors at the top of the tag's `.cl` file.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuMaterial {
    pub tag: u32,
    pub lobes: u32,
    pub two_sided: u32,
    pub pad: u32,
    pub params: [f32; GPU_PARAMS],
    /// A per-direction lookup table: rough plastic's transmittance `t(cos θ)`, which its diffuse
    /// lobe interpolates for each direction exactly as the host does.
    pub table: [f32; plastic::TABLE_RES],
}

impl Default for GpuMaterial {
    fn default() -> Self {
        bytemuck::Zeroable::zeroed()
    }
}

cl_layout!(GpuMaterial, "GpuMaterial", { tag: "uint", lobes: "uint", two_sided: "uint", pad: "uint", params: "float[16]", table: "float[64]" });
const _: () = assert!(
    GPU_PARAMS == 16 && plastic::TABLE_RES == 64,
    "keep the cl_layout! types in step"
);

/// One OpenCL source file: a material model's snippet (its tag, and the prefix of its
/// `*_lobe_{sample,pdf,inverse}` entry points) or a helper (`tag` 0, no entry points). `deps`
/// are included before it, each file once per program.
#[derive(Clone, Copy, Debug)]
pub struct ClSnippet {
    pub tag: u32,
    pub prefix: &'static str,
    pub file: &'static str,
    pub source: &'static str,
    pub deps: &'static [ClSnippet],
    /// Calls the leaf dispatch (`mat_leaf_lobe_*`) on child blocks, so it is included after it.
    pub composite: bool,
}

const fn helper(file: &'static str, source: &'static str, deps: &'static [ClSnippet]) -> ClSnippet {
    ClSnippet {
        tag: 0,
        prefix: "",
        file,
        source,
        deps,
        composite: false,
    }
}

const fn model(
    tag: u32,
    prefix: &'static str,
    file: &'static str,
    source: &'static str,
    deps: &'static [ClSnippet],
) -> ClSnippet {
    ClSnippet {
        tag,
        prefix,
        file,
        source,
        deps,
        composite: false,
    }
}

const FRESNEL: ClSnippet = helper("src/material/fresnel.cl", include_str!("fresnel.cl"), &[]);
const MICROFACET: ClSnippet = helper(
    "src/material/microfacet.cl",
    include_str!("microfacet.cl"),
    &[],
);
const LAMBERT: ClSnippet = model(
    MAT_DIFFUSE,
    "diffuse",
    "src/material/lambert.cl",
    include_str!("lambert.cl"),
    &[],
);
const OREN_NAYAR: ClSnippet = model(
    MAT_OREN_NAYAR,
    "oren_nayar",
    "src/material/oren_nayar.cl",
    include_str!("oren_nayar.cl"),
    &[LAMBERT],
);
const DIELECTRIC: ClSnippet = model(
    MAT_DIELECTRIC,
    "dielectric",
    "src/material/dielectric.cl",
    include_str!("dielectric.cl"),
    &[FRESNEL, MICROFACET],
);
const CONDUCTOR: ClSnippet = model(
    MAT_CONDUCTOR,
    "conductor",
    "src/material/conductor.cl",
    include_str!("conductor.cl"),
    &[DIELECTRIC],
);
const PLASTIC: ClSnippet = model(
    MAT_PLASTIC,
    "plastic",
    "src/material/plastic.cl",
    include_str!("plastic.cl"),
    &[LAMBERT, DIELECTRIC],
);
const DELTA: ClSnippet = model(
    MAT_DELTA,
    "delta",
    "src/material/delta.cl",
    include_str!("delta.cl"),
    &[],
);
const BLEND: ClSnippet = ClSnippet {
    tag: MAT_BLEND,
    prefix: "blend",
    file: "src/material/blend.cl",
    source: include_str!("blend.cl"),
    deps: &[],
    composite: true,
};
const COATED: ClSnippet = ClSnippet {
    tag: MAT_COATED,
    prefix: "coated",
    file: "src/material/coated.cl",
    source: include_str!("coated.cl"),
    deps: &[PLASTIC, BLEND],
    composite: true,
};

fn distribution_flag(kind: Microfacet) -> f32 {
    match kind {
        Microfacet::Ggx => 0.0,
        Microfacet::Beckmann => 1.0,
    }
}

/// The blend factor of component `b` when the weight is a constant (as `Bsdf::blend_weight`).
fn const_blend_weight(weight: &Tex) -> Option<f32> {
    match weight {
        Tex::Const(c) => Some(avg(*c).clamp(0.0, 1.0)),
        _ => None,
    }
}

impl Bsdf {
    /// The snippet of this (non-composite or composite) model, `None` if the device cannot run it.
    fn opencl_source(&self) -> Option<ClSnippet> {
        Some(match self {
            Bsdf::Diffuse { .. } => LAMBERT,
            Bsdf::OrenNayar { .. } => OREN_NAYAR,
            Bsdf::Blend { a, b, weight } => {
                const_blend_weight(weight)?;
                for c in [a, b] {
                    let s = c.opencl_source()?;
                    if s.composite {
                        return None;
                    }
                }
                BLEND
            }
            Bsdf::Coated { base, .. } => {
                // The base is a leaf or a blend of leaves (coated.cl calls the blend's lobes);
                // the factor's cosine-lobe flags are bits of one float's pattern, and its
                // cosine lobes share one normaliser.
                let inner = base.opencl_source()?;
                if (inner.composite && inner.tag != MAT_BLEND) || base.lobe_count() > 31 {
                    return None;
                }
                let norms: Vec<f32> = self.coat_cosine_norms();
                if norms.windows(2).any(|w| (w[0] - w[1]).abs() > 1e-6) {
                    return None;
                }
                COATED
            }
            _ if self.lobe_count() == 0 => DELTA,
            Bsdf::Conductor { .. } => CONDUCTOR,
            Bsdf::Plastic { .. } => PLASTIC,
            Bsdf::Dielectric { .. } => DIELECTRIC,
            Bsdf::Mirror { .. } | Bsdf::ThinDielectric { .. } | Bsdf::Null => DELTA,
        })
    }

    /// The parameter block of a non-composite model (its layout: the [`slot`]s of its model).
    fn leaf_block(&self, tag: u32) -> ([f32; GPU_PARAMS], [f32; plastic::TABLE_RES]) {
        let mut p = [0.0f32; GPU_PARAMS];
        let mut table = [0.0f32; plastic::TABLE_RES];
        match *self {
            Bsdf::OrenNayar { sigma, .. } => p[slot::OREN_NAYAR_SIGMA] = sigma,
            Bsdf::Conductor {
                eta,
                k,
                specular,
                alpha,
                distribution,
                schlick_f0,
                multiscatter,
            } if tag == MAT_CONDUCTOR => {
                // A Schlick metal: its F0 in the eta slots, and the flag.
                put3(&mut p, slot::CONDUCTOR_ETA, schlick_f0.unwrap_or(eta));
                put3(&mut p, slot::CONDUCTOR_K, k);
                put3(&mut p, slot::CONDUCTOR_SPECULAR, specular);
                p[slot::CONDUCTOR_ALPHA] = Distribution::new(distribution, alpha).alpha;
                p[slot::CONDUCTOR_DISTRIBUTION] = distribution_flag(distribution);
                p[slot::CONDUCTOR_SCHLICK] = schlick_f0.is_some() as u32 as f32;
                // Multiple scattering: the white lobe's albedo in the table, its mean (0: off).
                if multiscatter && schlick_f0.is_some() && alpha > 0.0 {
                    let t = plastic::tables(distribution, alpha, 1.5);
                    p[slot::CONDUCTOR_MULTISCATTER_AVERAGE] = t.white_albedo_average;
                    table = t.white_albedo;
                }
            }
            // Alpha 0: smooth. The internal reflectance is Fdr_int (rough: the coating's); the
            // table holds t(cos θ).
            Bsdf::Plastic {
                ref specular,
                eta,
                alpha,
                nonlinear,
                distribution,
                coating,
                ..
            } => {
                put3(&mut p, slot::PLASTIC_SPECULAR, *specular);
                p[slot::PLASTIC_ETA] = eta;
                p[slot::PLASTIC_DISTRIBUTION] = distribution_flag(distribution);
                p[slot::PLASTIC_NONLINEAR] = nonlinear as u32 as f32;
                // The coating model, as plastic.cl's PLASTIC_COATING_* numbers it.
                p[slot::PLASTIC_COATING] = match coating {
                    Coating::Interface => 0.0,
                    Coating::AlbedoScaled => 1.0,
                    Coating::Disney { roughness } => {
                        p[slot::PLASTIC_DISNEY_ROUGHNESS] = roughness;
                        2.0
                    }
                };
                if alpha > 0.0 {
                    p[slot::PLASTIC_ALPHA] = Distribution::new(distribution, alpha).alpha;
                    let t = plastic::tables(distribution, alpha, eta);
                    p[slot::PLASTIC_INT_REFLECTANCE] = t.int_reflectance;
                    p[slot::PLASTIC_COAT_ALBEDO_AVERAGE] = t.coat_albedo_average;
                    // The albedo-scaled base reads the coat's albedo instead of t.
                    table = if coating == Coating::AlbedoScaled {
                        t.coat_albedo
                    } else {
                        t.ext_transmittance
                    };
                } else {
                    p[slot::PLASTIC_INT_REFLECTANCE] = fresnel::diffuse_reflectance(1.0 / eta);
                }
            }
            Bsdf::Dielectric {
                eta,
                alpha,
                reflect,
                transmit,
                distribution,
            } if tag == MAT_DIELECTRIC => {
                p[slot::DIELECTRIC_ETA] = eta;
                p[slot::DIELECTRIC_ALPHA] = Distribution::new(distribution, alpha).alpha;
                p[slot::DIELECTRIC_DISTRIBUTION] = distribution_flag(distribution);
                put3(&mut p, slot::DIELECTRIC_REFLECT, reflect);
                put3(&mut p, slot::DIELECTRIC_TRANSMIT, transmit);
            }
            // The base's offset is gpu_materials's to set.
            Bsdf::Coated {
                ref base,
                weight,
                eta,
                alpha,
            } => {
                let t = plastic::tables(Microfacet::Ggx, alpha, eta);
                p[slot::COATED_WEIGHT] = weight;
                p[slot::COATED_ETA] = eta;
                p[slot::COATED_ALPHA] = Distribution::new(Microfacet::Ggx, alpha).alpha;
                let cosine = (0..base.lobe_count().min(31))
                    .filter(|&l| base.lobe_is_cosine(l))
                    .fold(0u32, |bits, l| bits | 1 << l);
                // The cosine lobes' one normaliser (opencl_source refuses a base with two).
                p[slot::COATED_COSINE_NORM] =
                    self.coat_cosine_norms().first().copied().unwrap_or(1.0);
                p[slot::COATED_BASE_COSINE] = f32::from_bits(cosine);
                table = t.coat_albedo;
            }
            _ => {}
        }
        (p, table)
    }
}

impl Material {
    /// The OpenCL snippet of this material's lobes, or `None` when the device cannot run it (the
    /// OpenCL strategy then refuses the scene, naming the material).
    pub fn opencl_source(&self) -> Option<ClSnippet> {
        self.bsdf.opencl_source()
    }

    /// Every model snippet the material's blocks use (a blend's children, then itself).
    pub fn opencl_snippets(&self) -> Option<Vec<ClSnippet>> {
        let own = self.opencl_source()?;
        let mut v = vec![];
        match &self.bsdf {
            Bsdf::Blend { a, b, .. } => {
                v.push(a.opencl_source()?);
                v.push(b.opencl_source()?);
            }
            Bsdf::Coated { base, .. } => {
                if let Bsdf::Blend { a, b, .. } = &**base {
                    v.push(a.opencl_source()?);
                    v.push(b.opencl_source()?);
                }
                v.push(base.opencl_source()?);
            }
            _ => {}
        }
        v.push(own);
        Some(v)
    }

    /// The device parameter block of a non-composite material (only meaningful when
    /// [`opencl_source`](Self::opencl_source) is `Some`); blends need [`gpu_materials`].
    pub fn gpu(&self) -> GpuMaterial {
        let tag = self.opencl_source().map(|s| s.tag).unwrap_or(0);
        let (params, table) = self.bsdf.leaf_block(tag);
        GpuMaterial {
            tag,
            lobes: self.lobe_count() as u32,
            two_sided: self.two_sided as u32,
            pad: 0,
            params,
            table,
        }
    }

    /// The colour that lobe `lobe`'s snippet takes as `albedo` at the hit: the reflectance of the
    /// diffuse models (Lambert, Oren–Nayar, plastic's base), unused (zero) by the others; a
    /// blend passes its component's. Textures are evaluated here, on the host.
    pub fn lobe_albedo(&self, ctx: &BsdfCtx, lobe: usize) -> Rgb {
        fn leaf(b: &Bsdf, ctx: &BsdfCtx, lobe: usize) -> Rgb {
            match b {
                Bsdf::Diffuse { reflectance } | Bsdf::OrenNayar { reflectance, .. } => {
                    reflectance.eval(ctx.images, ctx.uv)
                }
                Bsdf::Plastic { diffuse, .. } => diffuse.eval(ctx.images, ctx.uv),
                Bsdf::Blend { a, b, .. } => {
                    let na = a.lobe_count();
                    if lobe < na {
                        leaf(a, ctx, lobe)
                    } else {
                        leaf(b, ctx, lobe - na)
                    }
                }
                Bsdf::Coated { base, .. } if lobe > 0 => leaf(base, ctx, lobe - 1),
                _ => Rgb::ZERO,
            }
        }
        leaf(&self.bsdf, ctx, lobe)
    }
}

/// The device blocks of `materials`, in order (a task's `material` indexes them), followed by
/// the child blocks of composites. A blend's block holds ([0]) the constant factor `w` of
/// component `b`, ([1], [2]) the offsets from itself to its children's blocks and ([3]) the lobe
/// count of `a`; a coat's the offset to its base's block in its `COATED_BASE_OFFSET` slot; the
/// integers as their bit patterns.
pub fn gpu_materials(materials: &[Material]) -> Vec<GpuMaterial> {
    let mut out: Vec<GpuMaterial> = materials.iter().map(|m| m.gpu()).collect();
    for (i, m) in materials.iter().enumerate() {
        link_children(&mut out, i, &m.bsdf);
    }
    out
}

/// Appends `c`'s block (and its children's, for a blend under a coat); its index.
fn append_block(out: &mut Vec<GpuMaterial>, c: &Bsdf) -> usize {
    let tag = c.opencl_source().map(|s| s.tag).unwrap_or(0);
    let (params, table) = c.leaf_block(tag);
    out.push(GpuMaterial {
        tag,
        lobes: c.lobe_count() as u32,
        // Orientation is the top composite's, applied once by the top-level dispatch.
        two_sided: 0,
        pad: 0,
        params,
        table,
    });
    let i = out.len() - 1;
    link_children(out, i, c);
    i
}

/// Appends the children of composite block `i` (model `c`) and writes their offsets into it.
fn link_children(out: &mut Vec<GpuMaterial>, i: usize, c: &Bsdf) {
    let offset = |j: usize| f32::from_bits((j - i) as u32);
    match (c, out[i].tag) {
        (Bsdf::Coated { base, .. }, MAT_COATED) => {
            let j = append_block(out, base);
            out[i].params[slot::COATED_BASE_OFFSET] = offset(j);
        }
        (Bsdf::Blend { a, b, weight }, MAT_BLEND) => {
            let (ja, jb) = (append_block(out, a), append_block(out, b));
            let p = &mut out[i].params;
            p[slot::BLEND_WEIGHT] = const_blend_weight(weight).unwrap_or(0.0);
            p[slot::BLEND_A_OFFSET] = offset(ja);
            p[slot::BLEND_B_OFFSET] = offset(jb);
            p[slot::BLEND_A_LOBES] = f32::from_bits(a.lobe_count() as u32);
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::Microfacet;

    /// Each model's slots hold what Rust packs there, none overlapping another of its model's
    /// values: distinct values in, read back by the slot names the kernels use.
    #[test]
    fn parameter_slots_hold_their_values() {
        let c = Bsdf::Conductor {
            eta: Rgb::new(1.0, 2.0, 3.0),
            k: Rgb::new(4.0, 5.0, 6.0),
            specular: Rgb::new(0.7, 0.8, 0.9),
            alpha: 0.3,
            distribution: Microfacet::Ggx,
            schlick_f0: None,
            multiscatter: false,
        };
        let (p, _) = c.leaf_block(MAT_CONDUCTOR);
        let v3 = |p: &[f32; GPU_PARAMS], s: usize| Rgb::new(p[s], p[s + 1], p[s + 2]);
        assert_eq!(v3(&p, slot::CONDUCTOR_ETA), Rgb::new(1.0, 2.0, 3.0));
        assert_eq!(v3(&p, slot::CONDUCTOR_K), Rgb::new(4.0, 5.0, 6.0));
        assert_eq!(v3(&p, slot::CONDUCTOR_SPECULAR), Rgb::new(0.7, 0.8, 0.9));
        assert!(p[slot::CONDUCTOR_ALPHA] > 0.0);
        assert_eq!(
            p[slot::CONDUCTOR_DISTRIBUTION],
            distribution_flag(Microfacet::Ggx)
        );
        let d = Bsdf::Dielectric {
            eta: 1.5,
            alpha: 0.2,
            reflect: Rgb::new(0.1, 0.2, 0.3),
            transmit: Rgb::new(0.4, 0.5, 0.6),
            distribution: Microfacet::Beckmann,
        };
        let (p, _) = d.leaf_block(MAT_DIELECTRIC);
        assert_eq!(p[slot::DIELECTRIC_ETA], 1.5);
        assert_eq!(v3(&p, slot::DIELECTRIC_REFLECT), Rgb::new(0.1, 0.2, 0.3));
        assert_eq!(v3(&p, slot::DIELECTRIC_TRANSMIT), Rgb::new(0.4, 0.5, 0.6));
        assert_eq!(
            p[slot::DIELECTRIC_DISTRIBUTION],
            distribution_flag(Microfacet::Beckmann)
        );
        let pl = Bsdf::Plastic {
            diffuse: Tex::Const(Rgb::splat(0.5)),
            specular: Rgb::new(0.11, 0.12, 0.13),
            eta: 1.4,
            alpha: 0.25,
            nonlinear: true,
            distribution: Microfacet::Ggx,
            coating: Coating::Interface,
        };
        let (p, _) = pl.leaf_block(MAT_PLASTIC);
        assert_eq!(v3(&p, slot::PLASTIC_SPECULAR), Rgb::new(0.11, 0.12, 0.13));
        assert_eq!(p[slot::PLASTIC_ETA], 1.4);
        assert_eq!(p[slot::PLASTIC_NONLINEAR], 1.0);
        assert!(p[slot::PLASTIC_ALPHA] > 0.0 && p[slot::PLASTIC_INT_REFLECTANCE] > 0.0);
        // Every slot (a vector's three floats) fits the block, and each has its define.
        let defines = param_slot_defines();
        for &(name, s) in PARAM_SLOTS {
            assert!(s < GPU_PARAMS, "{name}");
            assert!(
                defines.contains(&format!("#define P_{name} {s}u")),
                "{name}"
            );
        }
    }

    /// Every host↔device struct declares the OpenCL types of its Rust fields (checked on the
    /// host; the device probe checks the offsets).
    #[test]
    fn declared_opencl_types_match_the_rust_fields() {
        use crate::cl::layout::check_types;
        assert_eq!(check_types::<GpuMaterial>(), vec![]);
        assert_eq!(check_types::<crate::micro::hierarchy::Node>(), vec![]);
        assert_eq!(check_types::<crate::micro::task::LobeTask>(), vec![]);
    }
}
