//! OpenCL micro gather on whatever OpenCL device is present (PoCL in CI): struct layouts on the
//! device, CPU-vs-OpenCL differential on the same lobe tasks, and the documented fallbacks.
//! Without a device these tests skip, unless MICRORENDER_REQUIRE_OPENCL=1 makes that a failure.

use microrender::accel::{Accel, SurfaceHit};
use microrender::cl::layout::{ClLayout, host_layout};
use microrender::cl::micro::{Mapping, MicroGatherCl};
use microrender::cl::{ClDevice, ClError, DeviceChoice, DeviceInfo, program, select};
use microrender::material::gpu::GpuMaterial;
use microrender::math::{Frame, Rgb, Vec2, Vec3};
use microrender::micro::hierarchy::{LeafShade, Node};
use microrender::micro::points::PointParams;
use microrender::micro::task::{LobeTask, make_tasks};
use microrender::micro::{MicroParams, MicroQuery, build_hierarchy, gather_tasks};
use microrender::sampling::Pcg32;
use microrender::scene::Scene;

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

#[test]
fn opencl_gather_matches_cpu_gather_on_the_same_tasks() {
    let Some(dev) = device() else { return };
    let scene = microrender::scene::cornell::cornell_box();
    for (res, mapping) in [
        (8u32, Mapping::WorkItem),
        (16, Mapping::WorkItem),
        (16, Mapping::LocalMemory),
    ] {
        let params = MicroParams {
            points: PointParams {
                points: 40_000,
                ..Default::default()
            },
            resolution: res,
            threshold: 1.0,
        };
        let h = build_hierarchy(&scene, &params.points, |p| LeafShade {
            front: field(p.p),
            back: Rgb::splat(0.05),
            two_sided: false,
        });
        let tasks: Vec<LobeTask> = make_tasks(&scene, &queries(&scene, 400));
        let (cpu, _) = gather_tasks(&h, &scene, &tasks, &params, &|_| Rgb::ZERO);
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
        eprintln!(
            "R={res} {mapping:?}: worst relative difference {worst:.2e}, {off} of {} tasks above 1e-3",
            tasks.len()
        );
        // Float rounding (acos/atan2 on the device) can flip a refine/splat decision for a
        // node exactly at the threshold; such tasks must stay rare and the totals agree.
        assert!(
            off * 100 <= tasks.len(),
            "{off} tasks differ by more than 1e-3"
        );
        let (sa, sb): (f32, f32) = (
            cpu.iter().map(|c| c.element_sum()).sum(),
            gpu.iter().map(|c| c.element_sum()).sum(),
        );
        assert!((sa / sb - 1.0).abs() < 1e-3, "totals {sa} vs {sb}");
    }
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
fn unavailable_device_and_unsupported_material_are_refused() {
    let Some(_) = device() else { return };
    assert!(matches!(
        select(DeviceChoice::Auto, Some(999)),
        Err(ClError::NoDevice(_))
    ));
    let mut scene = microrender::scene::cornell::cornell_box();
    scene.materials[0].bsdf = microrender::material::Bsdf::Null;
    scene.materials[0].name = "ghost".into();
    match program::micro_program(&scene.materials, 8, None) {
        Err(ClError::Unsupported(name)) => assert_eq!(name, "ghost"),
        other => panic!("expected Unsupported, got {:?}", other.map(|_| ())),
    }
}
