//! Program assembly (struct typedefs generated from the Rust layouts, warps, the snippets of the
//! materials present with a switch on their tags, the micro kernel), the build with a per-device
//! binary cache, and build logs whose line numbers are mapped back to the snippet files.

use super::layout::{ClLayout, cl_typedef};
use super::{ClDevice, ClError, ClResult, api};
use crate::material::Material;
use crate::material::gpu::{ClSnippet, GpuMaterial};
use crate::micro::buffer::{
    DEPTH_TIE, EDGE_ON_OWN_PLANE, MAX_POST, MAX_STACK, NO_NODE, OVERHANG_FACING, OVERHANG_RADII,
};
use crate::micro::cover::{MASK_SIDE, VIEW_LINES};
use crate::micro::hierarchy::{BOX_STEPS, FLAT_CONE_COS, NODE_CLIPPED, NODE_TWO_SIDED, Node};
use crate::micro::task::LobeTask;
use opencl3::program::Program;
use std::path::PathBuf;

/// Assembled source with a map from its line ranges to the files they came from.
#[derive(Clone, Debug)]
pub struct ProgramSource {
    pub text: String,
    /// (first line of the part in `text`, 1-based; file name)
    parts: Vec<(usize, String)>,
}

impl ProgramSource {
    fn new() -> Self {
        ProgramSource {
            text: String::new(),
            parts: vec![],
        }
    }
    fn push(&mut self, file: &str, src: &str) {
        let line = self.text.lines().count() + 1;
        self.parts.push((line, file.to_string()));
        self.text.push_str(src);
        if !src.ends_with('\n') {
            self.text.push('\n');
        }
    }
    /// `file:line` of line `line` (1-based) of the assembled text.
    pub fn locate(&self, line: usize) -> String {
        match self.parts.iter().rev().find(|(start, _)| *start <= line) {
            Some((start, f)) => format!("{f}:{}", line - start + 1),
            None => format!("<program>:{line}"),
        }
    }
    /// Rewrites the `<source>:LINE:COL:` location of each build-log line (PoCL and NVIDIA both
    /// use that shape, with different source names) into `file:line:COL:`.
    pub fn map_log(&self, log: &str) -> String {
        log.lines()
            .map(|l| self.map_line(l))
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn map_line(&self, l: &str) -> String {
        let b = l.as_bytes();
        let mut i = 0;
        while i < b.len() {
            if b[i] == b':' {
                let digits = |mut j: usize| {
                    let s = j;
                    while j < b.len() && b[j].is_ascii_digit() {
                        j += 1;
                    }
                    (j > s).then_some(j)
                };
                if let Some(j) = digits(i + 1).filter(|&j| j < b.len() && b[j] == b':')
                    && digits(j + 1).is_some_and(|k| k < b.len() && b[k] == b':')
                {
                    let line: usize = l[i + 1..j].parse().unwrap_or(0);
                    // Start of the source name: after the last space before it.
                    let name_start = l[..i].rfind(' ').map(|p| p + 1).unwrap_or(0);
                    return format!("{}{}{}", &l[..name_start], self.locate(line), &l[j..]);
                }
            }
            i += 1;
        }
        l.to_string()
    }
}

/// The micro-gather program for `materials` at buffer resolution `res`; `inject` appends extra
/// source (tests use it to force a build failure).
pub fn micro_program(
    materials: &[Material],
    res: u32,
    inject: Option<&str>,
) -> ClResult<ProgramSource> {
    // The models present (one dispatch case per tag), a blend's children included.
    let mut snippets: Vec<ClSnippet> = vec![];
    for m in materials {
        let ss = m
            .opencl_snippets()
            .ok_or_else(|| ClError::Unsupported(m.name.clone()))?;
        for s in ss {
            if !snippets.iter().any(|x| x.tag == s.tag) {
                snippets.push(s);
            }
        }
    }
    let mut p = ProgramSource::new();
    p.push(
        "<defines>",
        &format!(
            "#define RES {res}\n#define MAX_POST {MAX_POST}\n#define MAX_STACK {MAX_STACK}\n#define FLAT_CONE_COS {FLAT_CONE_COS:.7}f\n#define NODE_TWO_SIDED {NODE_TWO_SIDED}u\n#define NODE_CLIPPED {NODE_CLIPPED}u\n#define BOX_STEPS {BOX_STEPS}u\n#define NO_NODE {NO_NODE}u\n#define DEPTH_TIE {DEPTH_TIE:.9}f\n#define OVERHANG_RADII {OVERHANG_RADII:.3}f\n#define OVERHANG_FACING {OVERHANG_FACING:.3}f\n#define EDGE_ON_OWN_PLANE {EDGE_ON_OWN_PLANE:.4}f\n#define VIEW_LINES {VIEW_LINES}u\n#define MASK_SIDE {MASK_SIDE}u\n{}{}",
            crate::micro::cover::view_frames_cl(),
            crate::material::gpu::param_slot_defines()
        ),
    );
    let mut typedefs = String::new();
    typedefs.push_str(&cl_typedef::<Node>());
    typedefs.push_str(&cl_typedef::<GpuMaterial>());
    typedefs.push_str(&cl_typedef::<LobeTask>());
    typedefs.push_str(
        "static inline float3 mat_param3(__global const GpuMaterial* m, uint i) { return (float3)(m->params[i], m->params[i + 1], m->params[i + 2]); }\n\
         // The block's table at cos θ = x, interpolated as plastic.rs lerp_table does.\n\
         static inline float mat_table(__global const GpuMaterial* m, float x) {\n\
             x = clamp(x, 0.0f, 1.0f) * 63.0f;\n\
             uint i = min((uint)x, 62u);\n\
             float w1 = x - (float)i;\n\
             return (1.0f - w1) * m->table[i] + w1 * m->table[i + 1];\n\
         }\n",
    );
    p.push("<generated structs>", &typedefs);
    p.push("src/sampling/warp.cl", include_str!("../sampling/warp.cl"));
    p.push(
        "src/sampling/pattern.cl",
        include_str!("../sampling/pattern.cl"),
    );
    // Leaf models (with their helpers, each file once), the leaf dispatch, then the composites
    // that call it, then the top-level dispatch over all of them.
    let mut files: Vec<&'static str> = vec![];
    let (leaves, composites): (Vec<ClSnippet>, Vec<ClSnippet>) =
        snippets.iter().partition(|s| !s.composite);
    for s in &leaves {
        include(&mut p, &mut files, s);
    }
    p.push(
        "<leaf material dispatch>",
        &dispatch(&leaves, "mat_leaf_lobe", false),
    );
    for s in &composites {
        include(&mut p, &mut files, s);
    }
    p.push(
        "<material dispatch>",
        &dispatch(&snippets, "mat_lobe", true),
    );
    p.push("src/micro/micro.cl", include_str!("../micro/micro.cl"));
    if let Some(extra) = inject {
        p.push("<injected>", extra);
    }
    Ok(p)
}

/// Includes `s` after its dependencies, each file once; a model gets its `MAT_<PREFIX>` define.
fn include(p: &mut ProgramSource, files: &mut Vec<&'static str>, s: &ClSnippet) {
    if files.contains(&s.file) {
        return;
    }
    for d in s.deps {
        include(p, files, d);
    }
    files.push(s.file);
    let define = if s.tag != 0 {
        format!("#define MAT_{} {}u\n", s.prefix.to_uppercase(), s.tag)
    } else {
        String::new()
    };
    p.push(s.file, &format!("{define}{}", s.source));
}

/// `NAME_{sample,pdf,inverse}`: a switch on the material tag, after the two-sided orientation
/// when `orient` (the top level; a blend's children share its orientation).
fn dispatch(snippets: &[ClSnippet], name: &str, orient: bool) -> String {
    let cases = |call: &str| {
        snippets
            .iter()
            .map(|s| {
                format!(
                    "        case {}u: {};\n",
                    s.tag,
                    call.replace("PFX", s.prefix)
                )
            })
            .collect::<String>()
    };
    let (flip_s, unflip_s, flip_pw) = if orient {
        (
            "    int flip = m->two_sided && wo.z < 0.0f;\n    if (flip) wo.z = -wo.z;\n",
            "    if (ok && flip) (*wi).z = -(*wi).z;\n",
            "    if (m->two_sided && wo.z < 0.0f) { wo.z = -wo.z; wi.z = -wi.z; }\n",
        )
    } else {
        ("", "", "")
    };
    format!(
        r#"static inline int {name}_sample(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float2 u,
                           float3* wi, float3* w, float* pdf) {{
{flip_s}    int ok = 0;
    switch (m->tag) {{
{}        default: ok = 0;
    }}
{unflip_s}    return ok;
}}
static inline float {name}_pdf(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi) {{
{flip_pw}    switch (m->tag) {{
{}        default: return 0.0f;
    }}
}}
static inline int {name}_inverse(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi, float2* u) {{
{flip_pw}    switch (m->tag) {{
{}        default: return 0;
    }}
}}
"#,
        cases("ok = PFX_lobe_sample(m, albedo, lobe, wo, u, wi, w, pdf); break"),
        cases("return PFX_lobe_pdf(m, albedo, lobe, wo, wi)"),
        cases("return PFX_lobe_inverse(m, albedo, lobe, wo, wi, u)")
    )
}

fn cache_dir() -> Option<PathBuf> {
    if let Ok(d) = std::env::var("MICRORENDER_CL_CACHE") {
        return (!d.is_empty()).then(|| PathBuf::from(d));
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
    Some(base.join("microrender").join("cl"))
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100000001b3)
    })
}

const BUILD_OPTIONS: &str = "-cl-std=CL1.2 -cl-mad-enable";

/// The kernels' build options: [`BUILD_OPTIONS`], or `MICRORENDER_CL_OPTIONS` in their place
/// (a diagnostic: e.g. `-cl-std=CL1.2 -cl-fp32-correctly-rounded-divide-sqrt` to see how far a
/// device's rounding moves the gather from the CPU's).
fn build_options() -> String {
    std::env::var("MICRORENDER_CL_OPTIONS").unwrap_or_else(|_| BUILD_OPTIONS.to_string())
}

/// Builds `src` for `dev`, reusing a cached binary for the same device, driver and source hash.
pub fn build(dev: &ClDevice, src: &ProgramSource) -> ClResult<Program> {
    let _guard = super::BUILD_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let options = build_options();
    let key = fnv(format!(
        "{}|{}|{}|{}|{}",
        dev.info.name, dev.info.driver, dev.info.version, options, src.text
    )
    .as_bytes());
    let path = cache_dir().map(|d| d.join(format!("{key:016x}.bin")));
    if let Some(p) = &path
        && let Ok(bin) = std::fs::read(p)
    {
        let bins = [bin.as_slice()];
        if let Ok(prog) = Program::create_and_build_from_binary(&dev.context, &bins, &options) {
            return Ok(prog);
        }
    }
    let mut prog = api(
        "clCreateProgramWithSource",
        Program::create_from_source(&dev.context, &src.text),
    )?;
    if prog.build(&[dev.info.id], &options).is_err() {
        let log = prog.get_build_log(dev.info.id).unwrap_or_default();
        return Err(ClError::Build {
            device: dev.info.name.clone(),
            log: src.map_log(&log),
        });
    }
    if let (Some(p), Ok(bins)) = (&path, prog.get_binaries())
        && let Some(b) = bins.first().filter(|b| !b.is_empty())
    {
        if let Some(dir) = p.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        let _ = std::fs::write(p, b);
    }
    Ok(prog)
}

/// Source of a kernel reporting the device layout of `T` (see [`super::layout`]).
pub fn layout_probe_source<T: ClLayout>() -> String {
    format!(
        "{}{}",
        cl_typedef::<T>(),
        super::layout::cl_layout_probe::<T>()
    )
}
