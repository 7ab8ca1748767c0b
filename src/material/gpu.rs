//! What the OpenCL microrenderer needs of a material: a Pod parameter block, and the OpenCL C
//! snippet of its lobes (`sample`, `pdf`, `inverse`), kept in a `.cl` file beside the Rust model.
//! The program is assembled from the snippets of the materials present, with a switch on the tag.

use super::{Bsdf, Material};
use crate::cl_layout;

/// Material tags shared with OpenCL (`MAT_*` defines).
pub const MAT_DIFFUSE: u32 = 1;

/// Per-material parameters on the device. Spatially varying colours (textures) are evaluated on
/// the host at each gather point and passed with the task as `albedo`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuMaterial {
    pub tag: u32,
    pub lobes: u32,
    pub two_sided: u32,
    pub pad: u32,
    pub params: [f32; 12],
}

cl_layout!(GpuMaterial, "GpuMaterial", { tag: "uint", lobes: "uint", two_sided: "uint", pad: "uint", params: "float[12]" });

/// One material model's OpenCL snippet: its tag, the prefix of its `*_lobe_{sample,pdf,inverse}`
/// entry points, and the source file (for mapping build errors back to it).
#[derive(Clone, Copy, Debug)]
pub struct ClSnippet {
    pub tag: u32,
    pub prefix: &'static str,
    pub file: &'static str,
    pub source: &'static str,
}

const LAMBERT: ClSnippet = ClSnippet {
    tag: MAT_DIFFUSE,
    prefix: "diffuse",
    file: "src/material/lambert.cl",
    source: include_str!("lambert.cl"),
};

impl Material {
    /// The OpenCL snippet of this material's lobes, or `None` when it has none yet (the OpenCL
    /// strategy then refuses the scene, naming the material).
    pub fn opencl_source(&self) -> Option<ClSnippet> {
        match &self.bsdf {
            Bsdf::Diffuse { .. } => Some(LAMBERT),
            _ => None,
        }
    }

    /// The device parameter block (only meaningful when [`opencl_source`](Self::opencl_source) is `Some`).
    pub fn gpu(&self) -> GpuMaterial {
        let tag = self.opencl_source().map(|s| s.tag).unwrap_or(0);
        GpuMaterial {
            tag,
            lobes: self.lobe_count() as u32,
            two_sided: self.two_sided as u32,
            pad: 0,
            params: [0.0; 12],
        }
    }
}
