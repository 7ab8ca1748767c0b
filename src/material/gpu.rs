//! What the OpenCL microrenderer needs of a material: a Pod parameter block, and the OpenCL C
//! snippet of its lobes (`sample`, `pdf`, `inverse`), kept in a `.cl` file beside the Rust model.
//! The program is assembled from the snippets of the materials present, with a switch on the tag.
//!
//! Every lobed model has a snippet (Lambert, Oren–Nayar, rough conductor, smooth and rough
//! plastic, rough dielectric) and so do the lobe-less ones (one shared `delta` snippet that
//! samples nothing: a gather point on them never makes a task). A blend is a *composite*: its
//! block names the blocks of its two children, appended after the scene's materials by
//! [`gpu_materials`], and its snippet calls the leaf dispatch on them. Refused (no snippet, so the
//! OpenCL strategy refuses the scene naming the material): a blend whose weight is a texture
//! (the factor would have to travel with each task) and a blend nested in a blend (OpenCL C has
//! no recursion).

use super::microfacet::Distribution;
use super::{Bsdf, BsdfCtx, Material, Microfacet, fresnel, plastic};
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

/// Scalars of [`GpuMaterial::params`] (the rough conductor needs 11).
pub const GPU_PARAMS: usize = 12;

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

cl_layout!(GpuMaterial, "GpuMaterial", { tag: "uint", lobes: "uint", two_sided: "uint", pad: "uint", params: "float[12]", table: "float[64]" });
const _: () = assert!(
    GPU_PARAMS == 12 && plastic::TABLE_RES == 64,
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
            _ if self.lobe_count() == 0 => DELTA,
            Bsdf::Conductor { .. } => CONDUCTOR,
            Bsdf::Plastic { .. } => PLASTIC,
            Bsdf::Dielectric { .. } => DIELECTRIC,
            Bsdf::Mirror { .. } | Bsdf::ThinDielectric { .. } | Bsdf::Null => DELTA,
        })
    }

    /// The parameter block of a non-composite model (`params` layout per tag documented inline).
    fn leaf_block(&self, tag: u32) -> ([f32; GPU_PARAMS], [f32; plastic::TABLE_RES]) {
        let mut p = [0.0f32; GPU_PARAMS];
        let mut table = [0.0f32; plastic::TABLE_RES];
        match *self {
            // [0] sigma
            Bsdf::OrenNayar { sigma, .. } => p[0] = sigma,
            // [0..3] eta, [3..6] k, [6..9] specular, [9] alpha, [10] distribution
            Bsdf::Conductor {
                eta,
                k,
                specular,
                alpha,
                distribution,
            } if tag == MAT_CONDUCTOR => {
                p[0..3].copy_from_slice(&eta.to_array());
                p[3..6].copy_from_slice(&k.to_array());
                p[6..9].copy_from_slice(&specular.to_array());
                p[9] = Distribution::new(distribution, alpha).alpha;
                p[10] = distribution_flag(distribution);
            }
            // [0..3] specular, [3] eta, [4] alpha (0: smooth), [5] distribution, [6] nonlinear,
            // [7] internal reflectance (Fdr_int; rough: the coating's); table: t(cos θ)
            Bsdf::Plastic {
                ref specular,
                eta,
                alpha,
                nonlinear,
                distribution,
                ..
            } => {
                p[0..3].copy_from_slice(&specular.to_array());
                p[3] = eta;
                p[5] = distribution_flag(distribution);
                p[6] = nonlinear as u32 as f32;
                if alpha > 0.0 {
                    p[4] = Distribution::new(distribution, alpha).alpha;
                    let t = plastic::tables(distribution, alpha, eta);
                    p[7] = t.int_reflectance;
                    table = t.ext_transmittance;
                } else {
                    p[7] = fresnel::diffuse_reflectance(1.0 / eta);
                }
            }
            // [0] eta, [1] alpha, [2] distribution, [3..6] reflect, [6..9] transmit
            Bsdf::Dielectric {
                eta,
                alpha,
                reflect,
                transmit,
                distribution,
            } if tag == MAT_DIELECTRIC => {
                p[0] = eta;
                p[1] = Distribution::new(distribution, alpha).alpha;
                p[2] = distribution_flag(distribution);
                p[3..6].copy_from_slice(&reflect.to_array());
                p[6..9].copy_from_slice(&transmit.to_array());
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
        if let Bsdf::Blend { a, b, .. } = &self.bsdf {
            v.push(a.opencl_source()?);
            v.push(b.opencl_source()?);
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
                _ => Rgb::ZERO,
            }
        }
        leaf(&self.bsdf, ctx, lobe)
    }
}

/// The device blocks of `materials`, in order (a task's `material` indexes them), followed by
/// the child blocks of blends. A blend's block holds ([0]) the constant factor `w` of component
/// `b`, ([1], [2]) the offsets from itself to its children's blocks and ([3]) the lobe count of
/// `a`, the integers as their bit patterns.
pub fn gpu_materials(materials: &[Material]) -> Vec<GpuMaterial> {
    let mut out: Vec<GpuMaterial> = materials.iter().map(|m| m.gpu()).collect();
    for (i, m) in materials.iter().enumerate() {
        let Bsdf::Blend { a, b, weight } = &m.bsdf else {
            continue;
        };
        if out[i].tag != MAT_BLEND {
            continue;
        }
        let mut child = |c: &Bsdf| {
            let tag = c.opencl_source().map(|s| s.tag).unwrap_or(0);
            let (params, table) = c.leaf_block(tag);
            out.push(GpuMaterial {
                tag,
                lobes: c.lobe_count() as u32,
                // Orientation is the blend's, applied once by the top-level dispatch.
                two_sided: 0,
                pad: 0,
                params,
                table,
            });
            f32::from_bits((out.len() - 1 - i) as u32)
        };
        let (oa, ob) = (child(a), child(b));
        let p = &mut out[i].params;
        p[0] = const_blend_weight(weight).unwrap_or(0.0);
        p[1] = oa;
        p[2] = ob;
        p[3] = f32::from_bits(a.lobe_count() as u32);
    }
    out
}
