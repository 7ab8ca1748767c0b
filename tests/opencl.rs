//! OpenCL micro gather on whatever OpenCL device is present (PoCL in CI): struct layouts on the
//! device, CPU-vs-OpenCL differential on the same lobe tasks, and the documented fallbacks.
//! Without a device these tests skip, unless MICRORENDER_REQUIRE_OPENCL=1 makes that a failure.

use microrender::accel::{Accel, SurfaceHit};
use microrender::cl::layout::{ClLayout, host_layout};
use microrender::cl::micro::{Mapping, MicroGatherCl};
use microrender::cl::{ClDevice, ClError, DeviceChoice, DeviceInfo, program, select};
use microrender::material::gpu::{GpuMaterial, gpu_materials};
use microrender::material::{Bsdf, BsdfCtx, Coating, Material, Microfacet};
use microrender::math::{Frame, Rgb, Vec2, Vec3};
use microrender::micro::hierarchy::{Hierarchy, LeafShade, Node};
use microrender::micro::points::PointParams;
use microrender::micro::task::{LobeTask, make_tasks};
use microrender::micro::{MicroParams, MicroQuery, build_hierarchy, gather_tasks};
use microrender::sampling::{Pcg32, square_to_uniform_sphere};
use microrender::scene::Scene;
use microrender::texture::Tex;

fn device() -> Option<DeviceInfo> {
    match select(DeviceChoice::Auto, None) {
        Ok(mut v) => Some(v.remove(0)),
        Err(e) => {
            if std::env::var("MICRORENDER_REQUIRE_OPENCL").is_ok_and(|v| v == "1") {
                panic!("MICRORENDER_REQUIRE_OPENCL=1 but no OpenCL device: {e}");
            }
            eprintln!("skipping: no OpenCL device ({e})");
            None
        }
    }
}

/// The scene's photon settings for a micro gather with `over` on top.
fn micro_settings(scene: &Scene, over: &[(&str, &str)]) -> microrender::photon::PhotonSettings {
    let over: Vec<(String, String)> = [("final_gather_method", "micro")]
        .iter()
        .chain(over)
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    microrender::photon::PhotonSettings::resolve(&scene.integrator.params, "scene", &over)
        .unwrap()
        .0
}

fn probe<T: ClLayout>(dev: &DeviceInfo) -> Vec<u32> {
    use opencl3::command_queue::CommandQueue;
    use opencl3::kernel::{ExecuteKernel, Kernel};
    use opencl3::memory::{Buffer, CL_MEM_WRITE_ONLY};
    use opencl3::program::Program;
    let d = ClDevice::open(dev.clone()).unwrap();
    let src = program::layout_probe_source::<T>();
    let _guard = microrender::cl::BUILD_LOCK
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let prog =
        Program::create_and_build_from_source(&d.context, &src, "").expect("layout probe builds");
    drop(_guard);
    let k = Kernel::create(&prog, &format!("layout_{}", T::CL_NAME)).unwrap();
    #[allow(deprecated)]
    let q = CommandQueue::create_default(&d.context, 0).unwrap();
    let n = T::cl_fields().len() + 1;
    let out = unsafe {
        Buffer::<u32>::create(&d.context, CL_MEM_WRITE_ONLY, n, std::ptr::null_mut()).unwrap()
    };
    let ev = unsafe {
        ExecuteKernel::new(&k)
            .set_arg(&out)
            .set_global_work_size(1)
            .enqueue_nd_range(&q)
            .unwrap()
    };
    ev.wait().unwrap();
    let mut v = vec![0u32; n];
    unsafe {
        q.enqueue_read_buffer(&out, opencl3::types::CL_BLOCKING, 0, &mut v, &[])
            .unwrap()
    };
    v
}

#[test]
fn device_struct_layouts_match_the_host() {
    let Some(dev) = device() else { return };
    assert_eq!(probe::<Node>(&dev), host_layout::<Node>(), "Node");
    assert_eq!(
        probe::<GpuMaterial>(&dev),
        host_layout::<GpuMaterial>(),
        "GpuMaterial"
    );
    assert_eq!(
        probe::<LobeTask>(&dev),
        host_layout::<LobeTask>(),
        "LobeTask"
    );
}

fn field(p: Vec3) -> Rgb {
    Rgb::new(0.2 + p.x / 556.0, 0.2 + p.y / 548.8, 0.3 + p.z / 559.2)
}

fn queries(scene: &Scene, n: usize) -> Vec<MicroQuery> {
    let accel = Accel::build(scene);
    let mut rng = Pcg32::new(17, 1);
    let mut out = vec![];
    while out.len() < n {
        let ray = scene
            .camera
            .generate_ray(rng.next_2d() * 256.0, 256, 256, Vec2::ZERO);
        let Some(h) = accel.intersect(&ray) else {
            continue;
        };
        let hit = SurfaceHit::new(scene, &ray, &h);
        let wo = Frame::from_normal(hit.ns).to_local(-ray.d);
        out.push(MicroQuery {
            p: hit.p,
            ng: hit.ng,
            ns: hit.ns,
            wo,
            material: scene.triangles[hit.tri as usize].material,
            uv: hit.uv,
            seed: out.len() as u64,
        });
    }
    out
}

/// CPU and OpenCL gathers of the same lobe tasks of `scene`, at resolution, mapping and
/// threshold: at most 0.5 % of the tasks may differ by more than 1e-3 (relative to the task's
/// largest channel, floored at 1e-3), and the totals agree to 1e-3; most tasks must gather
/// something. Returns each run's number of tasks above 1e-3.
fn differential(
    dev: &DeviceInfo,
    scene: &Scene,
    label: &str,
    runs: &[(u32, Mapping, f32)],
) -> Vec<usize> {
    let mut offs = vec![];
    for &(res, mapping, threshold) in runs {
        let params = MicroParams {
            points: PointParams {
                points: 40_000,
                ..Default::default()
            },
            resolution: res,
            threshold,
        };
        let h = build_hierarchy(scene, &params.points, |p| LeafShade {
            front: field(p.p),
            back: Rgb::splat(0.05),
            two_sided: false,
        });
        let tasks: Vec<LobeTask> = make_tasks(scene, &queries(scene, 400));
        let (cpu, _) = gather_tasks(&h, scene, &tasks, &params, &|_| Rgb::ZERO);
        let mut cl = MicroGatherCl::new(
            vec![dev.clone()],
            &scene.materials,
            &h,
            &params,
            mapping,
            None,
        )
        .expect("OpenCL gather");
        let gpu = cl.gather_tasks(&tasks).expect("gather");
        let mut worst = 0.0f32;
        let mut off = 0;
        for (a, b) in cpu.iter().zip(&gpu) {
            let rel = (*a - *b).abs().max_element() / a.max_element().max(1e-3);
            worst = worst.max(rel);
            if rel > 1e-3 {
                off += 1;
            }
        }
        let nonzero = cpu.iter().filter(|c| c.max_element() > 0.0).count();
        eprintln!(
            "{label} R={res} {mapping:?} threshold {threshold}: worst relative difference {worst:.2e}, {off} of {} tasks above 1e-3 ({nonzero} nonzero)",
            tasks.len()
        );
        // A test that compares zeros proves nothing.
        assert!(
            nonzero * 2 > tasks.len(),
            "{label}: most tasks gather nothing"
        );
        // Rounding may still decide single pixels: a ray through the boundary between two
        // nodes' shares, a refracted direction computed a little differently. Measured (PoCL)
        // since an occlusion tile of one sample no longer reads as empty: the worst task differs
        // by 2e-7…6e-4 in every run, the rough dielectric's by 6e-7 / 1.5e-6 (before: one task
        // of 652 by 7.3e-3 at R = 8, one by 1.4e-3 at R = 16, the CPU's occlusion test having
        // culled the node a lone pixel of a grazing reflection lobe shows).
        assert!(
            off * 200 <= tasks.len(),
            "{label}: {off} tasks differ by more than 1e-3"
        );
        let (sa, sb): (f32, f32) = (
            cpu.iter().map(|c| c.element_sum()).sum(),
            gpu.iter().map(|c| c.element_sum()).sum(),
        );
        assert!((sa / sb - 1.0).abs() < 1e-3, "{label}: totals {sa} vs {sb}");
        offs.push(off);
    }
    offs
}

#[test]
fn opencl_gather_matches_cpu_gather_on_the_same_tasks() {
    let Some(dev) = device() else { return };
    let scene = microrender::scene::cornell::cornell_box();
    differential(
        &dev,
        &scene,
        "diffuse",
        &[
            (8u32, Mapping::WorkItem, 1.0),
            (16, Mapping::WorkItem, 1.0),
            (16, Mapping::LocalMemory, 1.0),
            // Coarse nodes spread over several pixels: their boxes and coverage discs.
            (8, Mapping::WorkItem, 16.0),
            (16, Mapping::LocalMemory, 16.0),
        ],
    );
}

fn conductor(alpha: f32, distribution: Microfacet) -> Bsdf {
    Bsdf::Conductor {
        eta: Rgb::new(0.2, 0.92, 1.1),
        k: Rgb::new(3.9, 2.45, 2.14),
        specular: Rgb::new(1.0, 0.9, 0.8),
        alpha,
        distribution,
        schlick_f0: None,
        multiscatter: false,
    }
}

fn plastic(alpha: f32, distribution: Microfacet, nonlinear: bool) -> Bsdf {
    Bsdf::Plastic {
        diffuse: Tex::Const(Rgb::new(0.6, 0.3, 0.2)),
        specular: Rgb::splat(0.9),
        eta: 1.49,
        alpha,
        nonlinear,
        distribution,
        coating: Coating::Interface,
    }
}

/// glTF's dielectric: the albedo-scaled plastic.
fn mix_plastic(alpha: f32) -> Bsdf {
    with_coating(
        plastic(alpha, Microfacet::Ggx, false),
        Coating::AlbedoScaled,
    )
}

/// Mitsuba's `principled` dielectric: Burley's diffuse beside the coat.
fn disney_plastic(alpha: f32) -> Bsdf {
    let roughness = alpha.sqrt();
    with_coating(
        plastic(alpha, Microfacet::Ggx, false),
        Coating::Disney { roughness },
    )
}

fn with_coating(mut b: Bsdf, c: Coating) -> Bsdf {
    if let Bsdf::Plastic { coating, .. } = &mut b {
        *coating = c;
    }
    b
}

fn dielectric(eta: f32, alpha: f32, distribution: Microfacet) -> Bsdf {
    Bsdf::Dielectric {
        eta,
        alpha,
        reflect: Rgb::splat(0.95),
        transmit: Rgb::new(0.9, 0.95, 1.0),
        distribution,
    }
}

fn oren_nayar() -> Bsdf {
    Bsdf::OrenNayar {
        reflectance: Tex::Const(Rgb::new(0.7, 0.5, 0.3)),
        sigma: 0.4,
    }
}

fn blend(a: Bsdf, b: Bsdf, w: f32) -> Bsdf {
    Bsdf::Blend {
        a: Box::new(a),
        b: Box::new(b),
        weight: Tex::Const(Rgb::splat(w)),
    }
}

/// glTF's metal (Schlick's Fresnel from a gold F0), with or without multiple scattering.
fn gold_metal(alpha: f32, multiscatter: bool) -> Bsdf {
    Bsdf::Conductor {
        eta: Rgb::ONE,
        k: Rgb::ZERO,
        specular: Rgb::ONE,
        alpha,
        distribution: Microfacet::Ggx,
        schlick_f0: Some(Rgb::new(0.9, 0.6, 0.3)),
        multiscatter,
    }
}

fn coated(base: Bsdf, weight: f32, alpha: f32) -> Bsdf {
    base.with_clear_coat(Some((weight, alpha)))
}

fn material(name: &str, bsdf: Bsdf, two_sided: bool) -> Material {
    Material {
        name: name.into(),
        bsdf,
        two_sided,
        opacity: None,
        normal_detail: None,
    }
}

#[test]
fn opencl_gather_matches_cpu_gather_on_glossy_materials() {
    let Some(dev) = device() else { return };
    let mut scene = microrender::scene::cornell::cornell_box();
    scene.materials[0].bsdf = conductor(0.2, Microfacet::Ggx);
    scene.materials[1].bsdf = plastic(0.2, Microfacet::Ggx, true);
    scene.materials[2].bsdf = conductor(0.3, Microfacet::Beckmann);
    differential(
        &dev,
        &scene,
        "conductor GGX / rough plastic / conductor Beckmann",
        &[(8, Mapping::WorkItem, 1.0), (16, Mapping::LocalMemory, 1.0)],
    );
    scene.materials[0].bsdf = plastic(0.3, Microfacet::Beckmann, false);
    scene.materials[1].bsdf = blend(conductor(0.15, Microfacet::Ggx), oren_nayar(), 0.4);
    scene.materials[2].bsdf = plastic(0.0, Microfacet::Ggx, false);
    differential(
        &dev,
        &scene,
        "rough plastic Beckmann / blend / smooth plastic",
        &[(16, Mapping::WorkItem, 1.0)],
    );
    // glTF's and principled's plastics on the white and red surfaces.
    scene.materials[0].bsdf = mix_plastic(0.2);
    scene.materials[1].bsdf = disney_plastic(0.3);
    let offs = differential(
        &dev,
        &scene,
        "glTF plastic / principled plastic / smooth plastic",
        &[(8, Mapping::WorkItem, 1.0)],
    );
    assert_eq!(offs, [0], "glTF and principled plastics: tasks above 1e-3");
    // Clear coats over a diffuse base and over a metal.
    scene.materials[0].bsdf = coated(
        Bsdf::Diffuse {
            reflectance: Tex::Const(Rgb::splat(0.6)),
        },
        1.0,
        0.1,
    );
    scene.materials[1].bsdf = coated(conductor(0.25, Microfacet::Ggx), 0.8, 0.2);
    scene.materials[2].bsdf = coated(
        blend(mix_plastic(0.3), conductor(0.2, Microfacet::Ggx), 0.5),
        1.0,
        0.1,
    );
    let offs = differential(
        &dev,
        &scene,
        "clear coat over diffuse / over metal / over a plastic-metal blend",
        &[(8, Mapping::WorkItem, 1.0)],
    );
    assert_eq!(offs, [0], "clear coats: tasks above 1e-3");
}

#[test]
fn opencl_gather_matches_cpu_gather_on_a_transmissive_material() {
    let Some(dev) = device() else { return };
    let mut scene = microrender::scene::cornell::cornell_box();
    // The blocks and walls in glass: the transmission lobe gathers the lower hemisphere (the
    // blocks' inner faces, seen from behind).
    scene.materials[0].bsdf = dielectric(1.5, 0.3, Microfacet::Ggx);
    scene.materials[1].bsdf = dielectric(1.33, 0.2, Microfacet::Beckmann);
    scene.materials[2].bsdf = Bsdf::Mirror {
        color: Rgb::splat(0.9),
    };
    let tasks = make_tasks(&scene, &queries(&scene, 400));
    assert!(
        tasks.iter().any(|t| t.lobe == 1),
        "no transmission lobe task"
    );
    let offs = differential(
        &dev,
        &scene,
        "rough dielectric",
        &[(8, Mapping::WorkItem, 1.0), (16, Mapping::WorkItem, 1.0)],
    );
    // No task apart: the one that was (7.3e-3) came from the CPU's occlusion test, not rounding.
    assert_eq!(offs, [0, 0], "rough dielectric: tasks above 1e-3 per run");
}

/// The probe kernel: for each case (material block, lobe, wo, u, albedo, probe direction), the
/// dispatch's sample, and its pdf and inverse at the sampled and at the probe direction.
const PROBE: &str = r#"
__kernel void lobe_probe(__global const GpuMaterial* mats, __global const float* in, uint n, __global float* out) {
    uint g = get_global_id(0);
    if (g >= n) return;
    __global const float* c = in + 16 * g;
    __global const GpuMaterial* m = mats + as_uint(c[0]);
    uint lobe = as_uint(c[1]);
    float3 wo = (float3)(c[2], c[3], c[4]);
    float2 u = (float2)(c[5], c[6]);
    float3 albedo = (float3)(c[7], c[8], c[9]);
    float3 probe = (float3)(c[10], c[11], c[12]);
    __global float* o = out + 16 * g;
    for (int k = 0; k < 16; k++) o[k] = 0.0f;
    float3 wi, w;
    float pdf;
    int ok = mat_lobe_sample(m, albedo, lobe, wo, u, &wi, &w, &pdf);
    o[0] = ok;
    if (ok) {
        o[1] = wi.x; o[2] = wi.y; o[3] = wi.z;
        o[4] = w.x; o[5] = w.y; o[6] = w.z;
        o[7] = pdf;
    }
    o[8] = mat_lobe_pdf(m, albedo, lobe, wo, probe);
    float2 v;
    o[9] = mat_lobe_inverse(m, albedo, lobe, wo, probe, &v);
    if (o[9] != 0.0f) { o[10] = v.x; o[11] = v.y; }
}
"#;

fn run_probe(dev: &DeviceInfo, materials: &[Material], input: &[f32]) -> Vec<f32> {
    run_kernel(dev, materials, PROBE, "lobe_probe", input, input.len())
}

/// Builds the micro program with `src` appended and runs kernel `name(mats, in, n, out)` over
/// `n = input.len() / 16` work-items.
fn run_kernel(
    dev: &DeviceInfo,
    materials: &[Material],
    src: &str,
    name: &str,
    input: &[f32],
    out_len: usize,
) -> Vec<f32> {
    use opencl3::command_queue::CommandQueue;
    use opencl3::kernel::{ExecuteKernel, Kernel};
    use opencl3::memory::{Buffer, CL_MEM_READ_ONLY, CL_MEM_WRITE_ONLY};
    use opencl3::types::CL_BLOCKING;
    let d = ClDevice::open(dev.clone()).unwrap();
    let src = program::micro_program(materials, 8, Some(src)).expect("snippets for all");
    let prog = program::build(&d, &src).unwrap_or_else(|e| panic!("{e}"));
    let k = Kernel::create(&prog, name).unwrap();
    #[allow(deprecated)]
    let q = CommandQueue::create_default(&d.context, 0).unwrap();
    let mats = gpu_materials(materials);
    let n = input.len() / 16;
    unsafe {
        let mut mb = Buffer::<GpuMaterial>::create(
            &d.context,
            CL_MEM_READ_ONLY,
            mats.len(),
            std::ptr::null_mut(),
        )
        .unwrap();
        let mut ib = Buffer::<f32>::create(
            &d.context,
            CL_MEM_READ_ONLY,
            input.len(),
            std::ptr::null_mut(),
        )
        .unwrap();
        let ob =
            Buffer::<f32>::create(&d.context, CL_MEM_WRITE_ONLY, out_len, std::ptr::null_mut())
                .unwrap();
        q.enqueue_write_buffer(&mut mb, CL_BLOCKING, 0, &mats, &[])
            .unwrap();
        q.enqueue_write_buffer(&mut ib, CL_BLOCKING, 0, input, &[])
            .unwrap();
        let nn = n as u32;
        let ev = ExecuteKernel::new(&k)
            .set_arg(&mb)
            .set_arg(&ib)
            .set_arg(&nn)
            .set_arg(&ob)
            .set_global_work_size(n)
            .enqueue_nd_range(&q)
            .unwrap();
        ev.wait().unwrap();
        let mut out = vec![0.0f32; out_len];
        q.enqueue_read_buffer(&ob, CL_BLOCKING, 0, &mut out, &[])
            .unwrap();
        out
    }
}

fn rel(a: f32, b: f32) -> f32 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-6)
}

/// One material of every model the kernels carry (several variants of the microfacet ones).
fn every_model() -> Vec<Material> {
    vec![
        Material::diffuse("lambert", Rgb::new(0.5, 0.6, 0.7)),
        material("oren-nayar", oren_nayar(), false),
        material("conductor ggx", conductor(0.2, Microfacet::Ggx), false),
        material(
            "conductor beckmann 2-sided",
            conductor(0.35, Microfacet::Beckmann),
            true,
        ),
        material(
            "plastic smooth",
            plastic(0.0, Microfacet::Ggx, false),
            false,
        ),
        material(
            "plastic rough ggx nonlinear",
            plastic(0.15, Microfacet::Ggx, true),
            false,
        ),
        material(
            "plastic rough beckmann",
            plastic(0.4, Microfacet::Beckmann, false),
            true,
        ),
        material("plastic albedo-scaled (glTF)", mix_plastic(0.25), false),
        material(
            "conductor Schlick (glTF metal)",
            gold_metal(0.3, false),
            false,
        ),
        material("plastic Disney (principled)", disney_plastic(0.3), false),
        material("glass ggx", dielectric(1.5, 0.3, Microfacet::Ggx), false),
        material(
            "glass beckmann",
            dielectric(1.0 / 1.33, 0.12, Microfacet::Beckmann),
            false,
        ),
        material(
            "blend conductor+diffuse",
            blend(
                conductor(0.25, Microfacet::Ggx),
                Bsdf::Diffuse {
                    reflectance: Tex::Const(Rgb::new(0.2, 0.8, 0.4)),
                },
                0.3,
            ),
            false,
        ),
        material(
            "blend plastic+glass",
            blend(
                plastic(0.2, Microfacet::Beckmann, true),
                dielectric(1.5, 0.25, Microfacet::Ggx),
                0.6,
            ),
            false,
        ),
        material(
            "conductor Schlick, multiple scattering",
            gold_metal(0.5, true),
            false,
        ),
        material(
            "clear coat over albedo-scaled plastic",
            coated(mix_plastic(0.3), 1.0, 0.05),
            false,
        ),
        material(
            "clear coat over Schlick metal, 2-sided",
            coated(gold_metal(0.2, false), 0.6, 0.1),
            true,
        ),
        material(
            "clear coat over a blend (glTF half metal)",
            coated(
                blend(mix_plastic(0.2), gold_metal(0.2, true), 0.4),
                1.0,
                0.05,
            ),
            true,
        ),
        material(
            "clear coat over glass",
            coated(dielectric(1.5, 0.3, Microfacet::Ggx), 0.5, 0.1),
            false,
        ),
        material("mirror", Bsdf::Mirror { color: Rgb::ONE }, false),
        material("smooth conductor", conductor(0.0, Microfacet::Ggx), false),
        material("null", Bsdf::Null, false),
    ]
}

/// Every helper of the assembled program is `static inline`: OpenCL C follows C99, where a
/// plain `inline` definition emits no body of its own. A compiler that does not inline the call
/// (the NVIDIA driver under `-cl-opt-disable`) then fails to link: "ptxas fatal: Unresolved
/// extern function 'load_task'" (H200, 2026-12-24). Host-only; PoCL links either way.
#[test]
fn program_helpers_are_static_inline() {
    let src = program::micro_program(&every_model(), 8, None).expect("snippets for all");
    let plain: Vec<&str> = src
        .text
        .lines()
        .filter(|l| l.trim_start().starts_with("inline "))
        .collect();
    assert!(plain.is_empty(), "plain inline definitions: {plain:#?}");
    assert!(src.text.contains("static inline LobeQuery load_task("));
}

/// Every snippet against its Rust model, lobe by lobe, on many (wo, u) over the whole sphere of
/// `wo` (both sides: two-sided orientation, the dielectric's inside) — this catches formula drift
/// directly, without the gather's refine decisions in between.
#[test]
fn opencl_lobes_match_the_rust_lobes() {
    let Some(dev) = device() else { return };
    let materials = every_model();
    let ctx = BsdfCtx {
        images: &[],
        uv: Vec2::ZERO,
    };
    let mut rng = Pcg32::new(99, 7);
    let mut input = vec![];
    let mut cases = vec![];
    for (mi, m) in materials.iter().enumerate() {
        for lobe in 0..m.lobe_count().max(1) {
            for _ in 0..4000 {
                let wo = square_to_uniform_sphere(rng.next_2d());
                let u = rng.next_2d();
                // Probe at the host's sample (a round trip) or at a random direction.
                let probe = match m.lobe_sample(&ctx, lobe, wo, u) {
                    Some((wi, _, _)) if rng.next_f32() < 0.7 => wi,
                    _ => square_to_uniform_sphere(rng.next_2d()),
                };
                let albedo = m.lobe_albedo(&ctx, lobe);
                let mut c = [0.0f32; 16];
                c[0] = f32::from_bits(mi as u32);
                c[1] = f32::from_bits(lobe as u32);
                c[2..5].copy_from_slice(&wo.to_array());
                c[5..7].copy_from_slice(&u.to_array());
                c[7..10].copy_from_slice(&albedo.to_array());
                c[10..13].copy_from_slice(&probe.to_array());
                input.extend_from_slice(&c);
                cases.push((mi, lobe, wo, u, probe));
            }
        }
    }
    let out = run_probe(&dev, &materials, &input);
    let mut report = vec![];
    for (mi, m) in materials.iter().enumerate() {
        let (mut n, mut flips, mut off) = (0usize, 0usize, 0usize);
        let (mut dw, mut dwt, mut dp, mut dpp, mut du) = (0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
        for (k, &(cm, lobe, wo, u, probe)) in cases.iter().enumerate() {
            if cm != mi {
                continue;
            }
            n += 1;
            let o = &out[16 * k..16 * k + 16];
            let host = m.lobe_sample(&ctx, lobe, wo, u);
            let mut bad = false;
            match (host, o[0] != 0.0) {
                (Some((wi, w, p)), true) => {
                    let dwi = (wi - Vec3::new(o[1], o[2], o[3])).abs().max_element();
                    let dwe = (0..3).map(|c| rel(w[c], o[4 + c])).fold(0.0f32, f32::max);
                    let dpd = rel(p, o[7]);
                    bad |= dwi > 1e-4 || dwe > 1e-3 || dpd > 1e-3;
                    dw = dw.max(dwi);
                    dwt = dwt.max(dwe);
                    dp = dp.max(dpd);
                }
                (None, false) => {}
                _ => {
                    flips += 1;
                    continue;
                }
            }
            let hp = m.lobe_pdf(&ctx, lobe, wo, probe);
            let dpr = rel(hp, o[8]);
            dpp = dpp.max(dpr);
            bad |= dpr > 1e-3;
            match (m.lobe_inverse(&ctx, lobe, wo, probe), o[9] != 0.0) {
                (Some(hu), true) => {
                    let d1 = (hu.x - o[10]).abs();
                    let d2 = (hu.y - o[11]).abs();
                    // u2 is an angle: 0 and 1 - ε are neighbours.
                    let d = d1.max(d2.min(1.0 - d2));
                    du = du.max(d);
                    bad |= d > 1e-4;
                }
                (None, false) => {}
                _ => flips += 1,
            }
            off += bad as usize;
        }
        report.push(format!(
            "{:28} n {n:5}: flips {flips}, off {off}, max |Δwi| {dw:.1e}, weight {dwt:.1e}, pdf {dp:.1e}, probe pdf {dpp:.1e}, |Δu| {du:.1e}",
            m.name
        ));
        // Accept/reject may flip only where a test sits on its boundary (float rounding), and
        // a value may exceed the tolerance only there (e.g. pdfs near grazing half vectors).
        assert!(
            flips * 1000 <= n && off * 1000 <= n,
            "{}: {flips} flips, {off} out of tolerance in {n}\n{}",
            m.name,
            report.join("\n")
        );
    }
    eprintln!("{}", report.join("\n"));
}

#[test]
fn forced_build_failure_reports_the_mapped_line() {
    let Some(dev) = device() else { return };
    let scene = microrender::scene::cornell::cornell_box();
    let params = MicroParams {
        points: PointParams {
            points: 2000,
            ..Default::default()
        },
        resolution: 8,
        threshold: 1.0,
    };
    let h = build_hierarchy(&scene, &params.points, |_| LeafShade::default());
    match MicroGatherCl::new(
        vec![dev],
        &scene.materials,
        &h,
        &params,
        Mapping::WorkItem,
        Some("this is not OpenCL C;\n"),
    ) {
        Err(ClError::Build { log, .. }) => assert!(
            log.contains("<injected>:1"),
            "build log not mapped to the snippet: {log}"
        ),
        Err(e) => panic!("expected a build error, got {e}"),
        Ok(_) => panic!("a broken program must not build"),
    }
}

#[test]
fn an_unavailable_device_is_refused() {
    let Some(_) = device() else { return };
    assert!(matches!(
        select(DeviceChoice::Auto, Some(999)),
        Err(ClError::NoDevice(_))
    ));
    // `--cl-device` naming a CPU device while `--device gpu` asks for a GPU: the flags
    // contradict (it ran on the CPU device in silence), and the same for the other way round.
    let all = microrender::cl::list_devices().unwrap();
    for d in &all {
        let other = if d.is_gpu {
            DeviceChoice::OpenClCpu
        } else {
            DeviceChoice::Gpu
        };
        match select(other, Some(d.index)) {
            Err(ClError::NoDevice(m)) => assert!(m.contains("not what --device"), "{m}"),
            r => panic!(
                "{other}: --cl-device {} gave {:?}",
                d.index,
                r.map(|v| v.len())
            ),
        }
        assert!(select(DeviceChoice::Auto, Some(d.index)).is_ok());
    }
}

/// With `device=auto`, a scene the kernel cannot serve falls back to the CPU micro gather with a
/// warning naming the material; with an explicit OpenCL device it is an error. Needs no device:
/// the program is refused before one is asked for, and without one `auto` falls back too.
#[test]
fn auto_falls_back_to_the_cpu_gather_and_explicit_devices_refuse() {
    use microrender::gather::FinalGather;
    use microrender::gather::micro::Backend;
    use microrender::photon::PhotonMaps;
    let mut scene = microrender::scene::cornell::cornell_box();
    scene.materials[0].bsdf = blend(blend(oren_nayar(), Bsdf::Null, 0.5), oren_nayar(), 0.5);
    scene.materials[0].name = "nested".into();
    let accel = microrender::accel::Accel::build(&scene);
    let sc = microrender::integrator::SceneContext::new(&scene, &accel);
    let settings = |device: &str| {
        micro_settings(
            &scene,
            &[
                ("diffuse_photons", "2000"),
                ("micro_points", "2000"),
                ("device", device),
            ],
        )
    };
    let s = settings("auto");
    let maps = PhotonMaps::build(&sc, &s, 1, true);
    let mut warnings = vec![];
    match FinalGather::new(&s, &sc, &maps, &mut warnings).unwrap() {
        FinalGather::Micro(m) => assert!(matches!(m.backend, Backend::Cpu)),
        _ => panic!("not the micro gather"),
    }
    assert!(
        warnings.iter().any(|w| w.contains("CPU micro gather")),
        "{warnings:?}"
    );
    if device().is_some() {
        let err = FinalGather::new(&settings("opencl-cpu"), &sc, &maps, &mut vec![])
            .err()
            .expect("an explicit device refuses the scene")
            .to_string();
        assert!(err.contains("nested"), "{err}");
    }
}

/// Materials the kernel cannot run are refused by the program builder, naming the material
/// (host-only: no device is asked for).
#[test]
fn unsupported_materials_are_refused() {
    let mut scene = microrender::scene::cornell::cornell_box();
    // Lobe-less materials build (they make no tasks).
    scene.materials[1].bsdf = Bsdf::Null;
    scene.materials[2].bsdf = Bsdf::ThinDielectric {
        eta: 1.5,
        reflect: Rgb::ONE,
        transmit: Rgb::ONE,
    };
    assert!(program::micro_program(&scene.materials, 8, None).is_ok());
    // A blend with a textured weight (the factor would have to travel with each task), a
    // nested blend and a coat over one (no recursion in OpenCL C) are refused, naming the
    // material.
    let textured = Bsdf::Blend {
        a: Box::new(Bsdf::Null),
        b: Box::new(oren_nayar()),
        weight: Tex::Image {
            id: 0,
            scale: Rgb::ONE,
        },
    };
    let nested = blend(blend(oren_nayar(), Bsdf::Null, 0.5), oren_nayar(), 0.5);
    let coated_nested = coated(nested.clone(), 1.0, 0.1);
    for bsdf in [textured, nested, coated_nested] {
        scene.materials[0].bsdf = bsdf;
        scene.materials[0].name = "ghost".into();
        match program::micro_program(&scene.materials, 8, None) {
            Err(ClError::Unsupported(name)) => assert_eq!(name, "ghost"),
            other => panic!("expected Unsupported, got {:?}", other.map(|_| ())),
        }
    }
}

/// The Cornell box with a 2·10⁴-point hierarchy lit by a smooth field, and the lobe tasks of
/// 600 gather points: the multi-device tests' case.
fn multi_device_case() -> (Scene, MicroParams, Hierarchy, Vec<LobeTask>) {
    let scene = microrender::scene::cornell::cornell_box();
    let params = MicroParams {
        points: PointParams {
            points: 20_000,
            ..Default::default()
        },
        resolution: 8,
        threshold: 1.0,
    };
    let h = build_hierarchy(&scene, &params.points, |p| LeafShade {
        front: field(p.p),
        back: Rgb::ZERO,
        two_sided: false,
    });
    let tasks = make_tasks(&scene, &queries(&scene, 600));
    (scene, params, h, tasks)
}

/// The batch split across several devices (here two contexts on the one OpenCL device present,
/// standing in for two GPUs) gives the single-device result and shares that add up to the batch.
#[test]
fn batch_split_across_devices_matches_one_device() {
    let Some(dev) = device() else { return };
    let (scene, params, h, tasks) = multi_device_case();
    let mut one = MicroGatherCl::new(
        vec![dev.clone()],
        &scene.materials,
        &h,
        &params,
        Mapping::WorkItem,
        None,
    )
    .unwrap();
    let mut two = MicroGatherCl::new(
        vec![dev.clone(), dev],
        &scene.materials,
        &h,
        &params,
        Mapping::WorkItem,
        None,
    )
    .unwrap();
    two.batch = 200; // chunks of at most 200 tasks, so both devices pull several
    let a = one.gather_tasks(&tasks).unwrap();
    let b = two.gather_tasks(&tasks).unwrap();
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!(
            (*x - *y).abs().max_element() <= 1e-6 * (1.0 + x.max_element()),
            "{x} vs {y}"
        );
    }
    let shares: f64 = two.stats.shares.iter().map(|s| s.1).sum();
    assert_eq!(two.stats.shares.len(), 2);
    assert!((shares - 1.0).abs() < 1e-9, "shares add up to {shares}");
    // Both (equal) devices pull chunks from the shared queue.
    assert!(
        two.stats.shares.iter().all(|s| s.1 > 0.1),
        "shares {:?}",
        two.stats.shares
    );
    assert_eq!(two.stats.tasks, tasks.len() as u64);
}

/// Of two devices, one failing mid-call (its second launch) leaves its chunk and its later
/// share to the other: the sums are those of one device, the call succeeds, the failed device
/// is named and gets nothing more; with both failed, the call fails (the CPU then takes over).
#[test]
fn a_failing_device_leaves_its_work_to_the_others() {
    let Some(dev) = device() else { return };
    let (scene, params, h, tasks) = multi_device_case();
    let open = |n: usize| {
        MicroGatherCl::new(
            vec![dev.clone(); n],
            &scene.materials,
            &h,
            &params,
            Mapping::WorkItem,
            None,
        )
        .unwrap()
    };
    let reference = open(1).gather_tasks(&tasks).unwrap();
    let close = |got: &[Rgb]| {
        assert_eq!(got.len(), reference.len());
        for (x, y) in reference.iter().zip(got) {
            assert!(
                (*x - *y).abs().max_element() <= 1e-6 * (1.0 + x.max_element()),
                "{x} vs {y}"
            );
        }
    };
    let reference_visits = {
        let mut one = open(1);
        one.gather_tasks(&tasks).unwrap();
        one.stats.visits
    };
    let mut two = open(2);
    two.batch = 20; // chunks of at most 20 tasks: both devices pull many
    two.simulate_device_failure(1, 1);
    close(&two.gather_tasks(&tasks).unwrap());
    close(&two.gather_tasks(&tasks).unwrap());
    // By the second call, device 1 has had its second launch: failed, and idle since.
    let failed = two.failed_devices();
    assert_eq!(failed.len(), 1, "{failed:?}");
    assert!(failed[0].0.starts_with("#1 "), "{failed:?}");
    assert_eq!(two.stats.shares[1].1, 0.0, "{:?}", two.stats.shares);
    // Three and four devices failing in turn, over several rounds: every task once (the visits
    // of one device's gather), each at its place.
    let mut rounds = 0;
    for (n, batch, fails) in [
        (3, 7, &[(1, 0), (2, 2)][..]),
        (3, 7, &[(0, 1), (2, 0)]),
        (4, 5, &[(1, 0), (2, 1), (3, 3)]),
        (4, 33, &[(0, 2), (1, 0), (3, 1)]),
    ] {
        let mut g = open(n);
        g.batch = batch;
        for &(k, launches) in fails {
            g.simulate_device_failure(k, launches);
        }
        let (got, visits) = (g.gather_tasks(&tasks).unwrap(), g.stats.visits);
        close(&got);
        assert_eq!(
            visits, reference_visits,
            "{n} devices: a task run twice or not at all"
        );
        rounds = rounds.max(g.stats.rounds);
    }
    assert!(rounds >= 2, "no hand-over happened");
    // One device failing at its first launch: the same, from the start.
    let mut first = open(2);
    first.simulate_device_failure(0, 0);
    close(&first.gather_tasks(&tasks).unwrap());
    assert_eq!(first.stats.shares[0].1, 0.0, "{:?}", first.stats.shares);
    // Both failing: an error, for the CPU to take over.
    let mut both = open(2);
    both.batch = 100;
    both.simulate_device_failure(0, 1);
    both.simulate_device_failure(1, 1);
    assert!(both.gather_tasks(&tasks).is_err());
    assert_eq!(both.failed_devices().len(), 2);
}

/// Cases: (n, seed, jitter) per work-item; out: the n² sample positions of the pattern.
const PATTERN_PROBE: &str = r#"
__kernel void pattern_probe(__global const GpuMaterial* mats, __global const float* in, uint n, __global float* out) {
    uint g = get_global_id(0);
    if (g >= n) return;
    __global const float* c = in + 16 * g;
    uint res = as_uint(c[0]), seed = as_uint(c[1]);
    float2 jitter = (float2)(c[2], c[3]);
    for (uint j = 0; j < res; j++)
        for (uint i = 0; i < res; i++) {
            float2 s = multi_jittered(i, j, res, seed, jitter);
            out[g * 2 * 24 * 24 + 2 * (j * res + i)] = s.x;
            out[g * 2 * 24 * 24 + 2 * (j * res + i) + 1] = s.y;
        }
}
"#;

/// The pixel pattern's OpenCL twin places every sample where the Rust one does (the permutations
/// are integer code, so the cells agree exactly; positions up to the division's rounding).
#[test]
fn opencl_pixel_pattern_matches_the_rust_pattern() {
    let Some(dev) = device() else { return };
    let cases: Vec<(u32, u32, [f32; 2])> = vec![
        (8, 0, [0.5, 0.5]),
        (8, 0xdead_beef, [0.0, 0.999]),
        (12, 77, [0.3, 0.7]),
        (16, u32::MAX, [0.9, 0.1]),
        (24, 0x8000_0001, [0.25, 0.75]),
        (5, 12345, [0.6, 0.4]),
    ];
    let mut input = vec![0.0f32; 16 * cases.len()];
    for (c, &(n, seed, j)) in cases.iter().enumerate() {
        input[16 * c] = f32::from_bits(n);
        input[16 * c + 1] = f32::from_bits(seed);
        input[16 * c + 2] = j[0];
        input[16 * c + 3] = j[1];
    }
    let materials = vec![Material::diffuse("lambert", Rgb::splat(0.5))];
    let stride = 2 * 24 * 24;
    let out = run_kernel(
        &dev,
        &materials,
        PATTERN_PROBE,
        "pattern_probe",
        &input,
        stride * cases.len(),
    );
    for (c, &(n, seed, j)) in cases.iter().enumerate() {
        for jj in 0..n {
            for ii in 0..n {
                let k = (jj * n + ii) as usize;
                let r = microrender::sampling::multi_jittered(ii, jj, n, seed, Vec2::from_array(j));
                let g = Vec2::new(out[c * stride + 2 * k], out[c * stride + 2 * k + 1]);
                let nn = (n * n) as f32;
                assert_eq!(
                    ((g * nn).floor()).to_array(),
                    ((r * nn).floor()).to_array(),
                    "n {n} seed {seed:#x} cell ({ii},{jj}): OpenCL {g} vs Rust {r}"
                );
                assert!(
                    (g - r).abs().max_element() <= 2e-7,
                    "n {n} seed {seed:#x}: {g} vs {r}"
                );
            }
        }
    }
}

/// A frame of `--frames` whose lights alone changed relights the previous frame's hierarchy
/// (`MicroGather::relight`): on the CPU and on the OpenCL device, the relit gather holds node for
/// node and gathers bit for bit what a fresh build for the new lights does, and not what it
/// gathered before.
#[test]
fn a_relit_micro_gather_matches_a_fresh_build_for_the_new_lights() {
    use microrender::gather::micro::{Backend, MicroGather};
    use microrender::gather::{GatherContext, GatherStats};
    use microrender::integrator::SceneContext;
    use microrender::light::Light;
    use microrender::photon::PhotonMaps;
    let before = microrender::scene::cornell::cornell_box();
    let mut after = before.clone();
    for l in &mut after.lights {
        if let Light::Area { radiance, .. } = l {
            *radiance *= Rgb::new(0.5, 1.0, 2.0);
        }
    }
    let accel = Accel::build(&before);
    let (sc_before, sc_after) = (
        SceneContext::new(&before, &accel),
        SceneContext::new(&after, &accel),
    );
    let tasks = make_tasks(&before, &queries(&before, 300));
    let mut devices = vec!["cpu"];
    if device().is_some() {
        devices.push("opencl-cpu");
    }
    for dev in devices {
        let s = micro_settings(
            &before,
            &[
                ("diffuse_photons", "4000"),
                ("micro_points", "4000"),
                ("micro_resolution", "8"),
                ("device", dev),
            ],
        );
        let stats = GatherStats::default();
        let ctx = |sc, maps| GatherContext {
            sc,
            maps,
            settings: &s,
            stats: &stats,
        };
        let gather = |g: &MicroGather| match &g.backend {
            Backend::Cpu => {
                gather_tasks(&g.hierarchy, &after, &tasks, &s.micro.params, &|_| {
                    Rgb::ZERO
                })
                .0
            }
            Backend::OpenCl(cl) => cl.lock().unwrap().gather_tasks(&tasks).unwrap(),
        };
        let maps_before = PhotonMaps::build(&sc_before, &s, 1, true);
        let maps_after = PhotonMaps::build(&sc_after, &s, 1, true);
        let mut relit =
            MicroGather::new(&ctx(&sc_before, &maps_before), None, &mut vec![]).unwrap();
        let old = gather(&relit);
        let mut warnings = vec![];
        relit
            .relight(&ctx(&sc_after, &maps_after), &mut warnings)
            .unwrap();
        assert!(warnings.is_empty(), "{warnings:?}");
        let fresh = MicroGather::new(&ctx(&sc_after, &maps_after), None, &mut vec![]).unwrap();
        assert_eq!(
            matches!(relit.backend, Backend::OpenCl(_)),
            dev != "cpu",
            "{dev}"
        );
        assert!(relit.hierarchy.nodes == fresh.hierarchy.nodes, "{dev}");
        let (new, want) = (gather(&relit), gather(&fresh));
        assert!(
            new == want,
            "{dev}: the relit gather differs from a fresh build"
        );
        let moved = old.iter().zip(&new).filter(|(a, b)| a != b).count();
        assert!(
            moved * 2 > tasks.len(),
            "{dev}: relighting moved only {moved} of {} tasks",
            tasks.len()
        );
    }
}

/// A device whose gather fails mid-render loses nothing: the CPU gathers the failed slice and
/// every later one, the device is not tried again, the slices go back to the CPU's pacing (in
/// turn, from a tile per thread, not whole GPU batches), and the image is the CPU gather's, bit
/// for bit.
#[test]
fn a_device_failing_mid_render_hands_the_rest_of_the_frame_to_the_cpu() {
    let Some(_) = device() else { return };
    use microrender::gather::FinalGather;
    use microrender::gather::micro::Backend;
    use microrender::integrator::photon::{PhotonIntegrator, Slicing};
    use microrender::photon::PhotonMaps;
    // 160×160 in 16×16 tiles: 100 tiles, in GPU-style slices of at least 10 (each at most
    // double the last: 10, 20, 40, 30).
    let mut scene = microrender::scene::cornell::cornell_box();
    (scene.film.width, scene.film.height) = (160, 160);
    let accel = Accel::build(&scene);
    let sc = microrender::integrator::SceneContext::new(&scene, &accel);
    let settings = |device: &str| {
        micro_settings(
            &scene,
            &[
                ("diffuse_photons", "5000"),
                ("micro_points", "5000"),
                ("micro_resolution", "8"),
                ("device", device),
            ],
        )
    };
    let gpu_slices = Slicing {
        overlap: true,
        min_samples: 10 * 16 * 16,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let render = |device: &str, fail: bool| {
        let s = settings(device);
        let maps = PhotonMaps::build(&sc, &s, 1, true);
        let gather = FinalGather::new(&s, &sc, &maps, &mut vec![]).unwrap();
        let FinalGather::Micro(m) = &gather else {
            panic!("not the micro gather")
        };
        match &m.backend {
            Backend::OpenCl(g) => g.lock().unwrap().simulate_failure = fail.then_some(0),
            Backend::Cpu => assert_eq!(device, "cpu", "{device}: no OpenCL backend"),
        }
        let pi = PhotonIntegrator {
            sc: &sc,
            maps: &maps,
            settings: &s,
            gather: &gather,
        };
        let (out, eye) =
            pool.install(|| pi.render_slices(160, 160, scene.film.filter, 1, 4, true, gpu_slices));
        let bits: Vec<[u32; 3]> = out
            .film
            .pixels()
            .iter()
            .map(|c| c.to_array().map(f32::to_bits))
            .collect();
        let device_calls = match &m.backend {
            Backend::OpenCl(g) => g.lock().unwrap().simulate_failure,
            Backend::Cpu => None,
        };
        (bits, eye, out.tiles_done, device_calls, gather.name())
    };
    let (want, _, _, _, _) = render("cpu", false);
    let (got, eye, tiles, device_calls, name) = render("auto", true);
    assert_eq!(device_calls, Some(1), "the failed device was asked again");
    assert!(name.contains("failed"), "{name}");
    assert_eq!(tiles, 100, "tiles lost");
    // The first slice (10 tiles) failed on the device; the one traced beside it (10 or more)
    // waited and was gathered alone, and the next one was a tile per thread (2): GPU slices
    // never go below 10 tiles but for the frame's last.
    let slices = &eye.slice_tiles;
    assert!(
        slices.len() > 3 && slices[0] == 10 && slices[1] >= 10 && slices[2] == 2,
        "slices {slices:?}"
    );
    assert!(got == want, "the image differs from the CPU gather's");
}
