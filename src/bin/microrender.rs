//! The `microrender` command line: a thin layer over the library.

// As in the library: `!(x >= 0.0)` refuses NaN too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use microrender::gather::FinalGather;
use microrender::integrator::SceneContext;
use microrender::integrator::path::{PathSettings, radiance};
use microrender::integrator::photon::PhotonIntegrator;
use microrender::params::Params;
use microrender::photon::{PhotonMaps, PhotonSettings, cache};
use microrender::scene::load::LoadOptions;
use microrender::{accel::Accel, compare, film, render, scene};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

// Output that cannot panic (these shadow `std`'s): after a hangup (SIGHUP, a closed terminal)
// writing to stderr fails, and `std`'s macros would panic a render that the hangup only asked
// to stop, losing its image; stdout may be a pipe its reader closed (`params photon | head`).
macro_rules! eprintln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}
macro_rules! println {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}
macro_rules! print {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($arg)*);
    }};
}

#[derive(Parser)]
#[command(
    name = "microrender",
    version,
    about = "Physically based renderer: path tracing and photon mapping with microrendering final gather"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    /// List OpenCL platforms and devices (memory, compute units) and exit.
    #[arg(long)]
    list_devices: bool,
}

#[derive(Subcommand)]
enum Cmd {
    /// Render a scene (no SCENE: the built-in Cornell box to render.png).
    Render(RenderArgs),
    /// Compare two images: relative MSE, RMSE, mean absolute error.
    Compare {
        reference: PathBuf,
        test: PathBuf,
        /// Exit with status 1 when the relative MSE exceeds this.
        #[arg(long)]
        max_relmse: Option<f64>,
        /// Also compute ꟻLIP (HDR-FLIP when either image is EXR or HDR, else LDR-FLIP).
        #[arg(long)]
        flip: bool,
        /// Write FLIP's error map (magma colours) to this image; implies --flip.
        #[arg(long, value_name = "FILE")]
        flip_map: Option<PathBuf>,
        /// Exit with status 1 when the mean FLIP exceeds this; implies --flip.
        #[arg(long)]
        max_flip: Option<f32>,
    },
    /// Benchmark matrix: scenes × gather strategy × device × buffer resolution × point count.
    Bench(BenchArgs),
    /// List an integrator's parameters with their defaults (photon, path, micro).
    Params {
        #[arg(default_value = "photon")]
        integrator: String,
    },
}

#[derive(clap::Args)]
struct RenderArgs {
    scene: Option<PathBuf>,
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// path | photon (default: the scene file's integrator, else photon)
    #[arg(long)]
    integrator: Option<String>,
    /// Integrator parameter (YafaRay names for photon; see `microrender params`), repeatable.
    #[arg(long = "param", value_name = "NAME=VALUE")]
    params: Vec<String>,
    /// Final gather strategy of the photon integrator: raytrace | micro
    /// (shortcut for --param final_gather_method=...).
    #[arg(long)]
    gather: Option<String>,
    /// Where the micro gather runs: auto | gpu | opencl-cpu | cpu (shortcut for --param device=...).
    #[arg(long)]
    device: Option<String>,
    /// OpenCL device index from --list-devices (shortcut for --param cl_device=...).
    #[arg(long)]
    cl_device: Option<usize>,
    /// Debug view instead of the image: `points` renders the hierarchy's leaf discs coloured by
    /// their stored radiance (needs --gather micro).
    #[arg(long, value_name = "points")]
    debug_view: Option<String>,
    /// Writes the micro-buffers of the gather point at pixel X,Y beside the same directions ray
    /// traced, to OUT with `-microbuffer-X-Y` added to its name (needs --gather micro).
    #[arg(long, value_name = "X,Y")]
    debug_microbuffer: Option<String>,
    /// Point hierarchy cache for the micro gather: loaded when it was made for this scene and
    /// these settings, written when the file does not exist; another run's cache is refused
    /// (delete it), since a cache shared across an animation's frames must not be overwritten.
    #[arg(long, value_name = "FILE")]
    micro_cache: Option<PathBuf>,
    /// Camera position X,Y,Z: moves the file's camera (keeping its direction unless --camera-to
    /// is given), or places one for scenes without (standalone OBJ).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    camera_from: Option<String>,
    /// Camera target X,Y,Z: turns the file's camera to look at it (keeping its up direction).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    camera_to: Option<String>,
    /// Field of view in degrees: along the file camera's own fov axis, along the smaller image
    /// side for scenes without a camera.
    #[arg(long)]
    fov: Option<f32>,
    /// Poses a glTF scene's animations at this time in seconds (frame f at F frames per second:
    /// f/F). Where only the camera moves, the photon and hierarchy caches serve every frame.
    #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
    time: Option<f32>,
    /// Renders glTF animation frames FIRST..LAST (inclusive; or one frame N) at --fps in one
    /// run, frame f posed at f/fps seconds, to OUT numbered by its last run of `#`
    /// (`walk_####.png`; without `#`, `_NNNN` before the extension). Where only the camera
    /// moves, the BVH, photon maps and point hierarchy (and the OpenCL device's copy) serve
    /// every frame; a frame whose meshes, lights or materials changed rebuilds them.
    #[arg(long, value_name = "FIRST..LAST")]
    frames: Option<String>,
    /// Frames per second of --frames (default 24).
    #[arg(long)]
    fps: Option<f64>,
    /// Photon maps cache: loaded when it was made for this scene and these photon parameters,
    /// written when the file does not exist; another run's cache is refused (delete it).
    #[arg(long, value_name = "FILE")]
    photon_cache: Option<PathBuf>,
    #[arg(long)]
    spp: Option<u32>,
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Mitsuba-style substitution of a <default> parameter, repeatable.
    #[arg(short = 'D', value_name = "NAME=VALUE")]
    define: Vec<String>,
    /// No progress output.
    #[arg(short, long)]
    quiet: bool,
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Scene files (none: the built-in Cornell box).
    scenes: Vec<PathBuf>,
    /// JSON output.
    #[arg(long, default_value = "bench.json")]
    out: PathBuf,
    /// Markdown table output.
    #[arg(long, default_value = "bench.md")]
    markdown: PathBuf,
    /// Gather points: one per pixel of a WxH camera grid.
    #[arg(long, default_value = "256x256")]
    gather: String,
    /// Hierarchy point counts, comma separated.
    #[arg(long, default_value = "100000")]
    points: String,
    /// Micro-buffer resolutions, comma separated.
    #[arg(long, default_value = "8,16")]
    res: String,
    /// Ray-traced gathers to time, by rays per point, comma separated.
    #[arg(long, default_value = "32,128")]
    fg_samples: String,
    /// Where the OpenCL micro gather runs (cpu: skip OpenCL).
    #[arg(long, default_value = "auto")]
    device: String,
    #[arg(long)]
    cl_device: Option<usize>,
    /// OpenCL work mappings, comma separated (workitem, local).
    #[arg(long, default_value = "workitem,local")]
    mappings: String,
    /// Skip the CPU micro gather.
    #[arg(long)]
    no_cpu_micro: bool,
    /// Gather points of the batch the CPU strategies are timed on.
    #[arg(long, default_value_t = 4096)]
    cpu_points: usize,
    /// Points checked for agreement and error against the converged reference gather.
    #[arg(long, default_value_t = 1024)]
    check_points: usize,
    /// Rays per point of the reference gather.
    #[arg(long, default_value_t = 2048)]
    reference_samples: u32,
    #[arg(long = "param", value_name = "NAME=VALUE")]
    params: Vec<String>,
    #[arg(short = 'D', value_name = "NAME=VALUE")]
    define: Vec<String>,
    #[arg(long)]
    threads: Option<usize>,
    /// Only the BVH figures (build time, closest-hit rays/s) of each scene.
    #[arg(long)]
    bvh: bool,
    /// Also write each checked point (pixel, position, reference) and every strategy's value
    /// there into the JSON report, to find the points that make an error figure.
    #[arg(long)]
    per_point: bool,
}

fn list<T: std::str::FromStr>(s: &str, what: &str) -> Result<Vec<T>> {
    s.split(',')
        .filter(|x| !x.is_empty())
        .map(|x| {
            x.trim()
                .parse::<T>()
                .map_err(|_| Usage(format!("--{what}: bad value '{x}'")).into())
        })
        .collect()
}

fn run_bench(a: BenchArgs) -> Result<i32> {
    if let Some(n) = a.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build_global()
            .ok();
    }
    if a.bvh {
        for p in &a.scenes {
            let opts = LoadOptions {
                defines: split_all(&a.define)?,
                ..Default::default()
            };
            let sc = scene::load::load(p, &opts)?;
            let f = microrender::bench::bvh_figures(&sc, 512, 288);
            println!(
                "{}: {} triangles, BVH build {:.3}s, {:.2} Mrays/s closest hit ({} rays, {} threads)",
                p.display(),
                f.triangles,
                f.build_s,
                f.rays_per_s / 1e6,
                f.rays,
                rayon::current_num_threads()
            );
        }
        return Ok(0);
    }
    let (w, h) = a
        .gather
        .split_once('x')
        .ok_or_else(|| Usage("--gather expects WxH".into()))?;
    let cfg = microrender::bench::BenchConfig {
        scenes: if a.scenes.is_empty() {
            vec![None]
        } else {
            a.scenes.iter().cloned().map(Some).collect()
        },
        defines: split_all(&a.define)?,
        params: split_all(&a.params)?,
        width: w.parse().map_err(|_| Usage("--gather: bad width".into()))?,
        height: h
            .parse()
            .map_err(|_| Usage("--gather: bad height".into()))?,
        points: list(&a.points, "points")?,
        resolutions: list(&a.res, "res")?,
        fg_samples: list(&a.fg_samples, "fg-samples")?,
        cpu_micro: !a.no_cpu_micro,
        device: a.device.parse().map_err(Usage)?,
        cl_device: a.cl_device,
        mappings: a
            .mappings
            .split(',')
            .map(|m| m.parse().map_err(Usage))
            .collect::<std::result::Result<_, _>>()?,
        check_points: a.check_points,
        reference_samples: a.reference_samples,
        cpu_points: a.cpu_points,
        seed: 1,
        per_point: a.per_point,
    };
    check_bench(&cfg, &[&a.out, &a.markdown])?;
    let report = match microrender::bench::run(&cfg, &|l| eprintln!("{l}")) {
        Ok(r) => r,
        // Interrupted: said why, and exits as an interrupted render does.
        Err(e) if render::cancelled() => {
            eprintln!("{e}");
            return Ok(130);
        }
        Err(e) => return Err(e.into()),
    };
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", a.out.display()))?;
    let md = report.markdown();
    std::fs::write(&a.markdown, &md)
        .with_context(|| format!("writing {}", a.markdown.display()))?;
    println!("{md}");
    Ok(0)
}

/// The bench's ranges, checked before any work: an empty list or a zero count measured nothing
/// and printed NaN or 0 as if it were a figure.
fn check_bench(c: &microrender::bench::BenchConfig, outputs: &[&PathBuf]) -> Result<()> {
    let bad = |m: String| -> Result<()> { Err(Usage(m).into()) };
    if !(1..=8192).contains(&c.width) || !(1..=8192).contains(&c.height) {
        return bad(format!(
            "--gather {}x{}: each side must be 1…8192",
            c.width, c.height
        ));
    }
    let lists: [(&str, Vec<u64>, u64, u64); 3] = [
        (
            "points",
            c.points.iter().map(|&x| x as u64).collect(),
            1,
            1 << 31,
        ),
        (
            "res",
            c.resolutions.iter().map(|&x| x as u64).collect(),
            4,
            32,
        ),
        (
            "fg-samples",
            c.fg_samples.iter().map(|&x| x as u64).collect(),
            1,
            1 << 20,
        ),
    ];
    for (flag, values, lo, hi) in lists {
        if values.is_empty() {
            return bad(format!("--{flag}: no value given"));
        }
        if let Some(v) = values.iter().find(|v| !(lo..=hi).contains(*v)) {
            return bad(format!("--{flag} {v}: must be {lo}…{hi}"));
        }
    }
    // Bounded: a reference of 2³² rays a point ran for hours, past a Ctrl-C.
    for (flag, v, hi) in [
        ("cpu-points", c.cpu_points as u64, 1u64 << 24),
        ("check-points", c.check_points as u64, 1 << 24),
        ("reference-samples", c.reference_samples as u64, 1 << 20),
    ] {
        if !(1..=hi).contains(&v) {
            return bad(format!("--{flag} {v}: must be 1…{hi}"));
        }
    }
    for out in outputs {
        if !film::folder_of(out).is_dir() {
            return bad(format!("{}: its folder does not exist", out.display()));
        }
        if out.is_dir() {
            return bad(format!("{} is a directory", out.display()));
        }
    }
    if let [a, b] = outputs
        && same_file(a, b)
    {
        return bad(format!(
            "--out and --markdown name the same file {}",
            a.display()
        ));
    }
    Ok(())
}

/// Whether `a` and `b` name the same file, through relative paths and linked folders; neither
/// need exist yet.
fn same_file(a: &Path, b: &Path) -> bool {
    match (full_path(a), full_path(b)) {
        (Some(x), Some(y)) => x == y,
        _ => a == b,
    }
}

/// `p` made absolute with its links resolved, the file's own included where it exists (a link
/// to an image is that image); `None` where its folder does not exist or it names no file.
fn full_path(p: &Path) -> Option<PathBuf> {
    std::fs::canonicalize(p).ok().or_else(|| {
        Some(
            std::fs::canonicalize(film::folder_of(p))
                .ok()?
                .join(p.file_name()?),
        )
    })
}

/// A command-line mistake: reported like any error, but exits with status 2.
#[derive(Debug)]
struct Usage(String);

impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Usage {}

/// `X,Y` as a pixel position.
fn parse_pixel(xy: &str) -> Option<(u32, u32)> {
    let (x, y) = xy.split_once(',')?;
    Some((x.trim().parse().ok()?, y.trim().parse().ok()?))
}

/// `--debug-view points` and `--debug-microbuffer X,Y`.
fn debug_views(
    a: &RenderArgs,
    sc: &microrender::scene::Scene,
    ctx: &SceneContext,
    maps: &microrender::photon::PhotonMaps,
    m: &microrender::gather::micro::MicroGather,
    out: &Path,
) -> Result<i32> {
    use microrender::math::{Frame, Ray, Rgb, Vec2};
    use microrender::micro::debug;
    let (w, h) = (sc.film.width, sc.film.height);
    if let Some(v) = &a.debug_view {
        if v != "points" {
            return Err(Usage(format!("--debug-view: unknown view '{v}' (points)")).into());
        }
        let px: Vec<Rgb> = (0..w * h)
            .into_par_iter()
            .map(|i| {
                let r = sc.camera.generate_ray(
                    Vec2::new((i % w) as f32 + 0.5, (i / w) as f32 + 0.5),
                    w,
                    h,
                    Vec2::splat(0.5),
                );
                debug::view_points(&m.hierarchy, r.o, r.d)
            })
            .collect();
        film::write_image(out, w, h, &px)?;
        eprintln!(
            "{}: leaf discs of the point hierarchy ({} points)",
            out.display(),
            m.hierarchy.leaves
        );
    }
    if let Some(xy) = &a.debug_microbuffer {
        let (x, y) = parse_pixel(xy)
            .filter(|&(x, y)| x < w && y < h)
            .ok_or_else(|| {
                Usage(format!(
                    "--debug-microbuffer: expected X,Y inside the {w}x{h} film, got '{xy}'"
                ))
            })?;
        let ray = sc.camera.generate_ray(
            Vec2::new(x as f32 + 0.5, y as f32 + 0.5),
            w,
            h,
            Vec2::splat(0.5),
        );
        let Some(hit) = ctx.accel.intersect(&ray) else {
            bail!("--debug-microbuffer {x},{y}: the camera ray there hits nothing")
        };
        let hit = microrender::accel::SurfaceHit::new(sc, &ray, &hit);
        let material = sc.triangles[hit.tri as usize].material;
        if sc.materials[material as usize].lobe_count() == 0 {
            bail!(
                "--debug-microbuffer {x},{y}: the surface there ('{}') has no non-specular lobe to gather for",
                sc.materials[material as usize].name
            );
        }
        let wo = Frame::from_normal(hit.ns).to_local(-ray.d);
        let q = microrender::micro::MicroQuery {
            p: hit.p,
            ng: hit.ng,
            ns: hit.ns,
            wo,
            material,
            uv: hit.uv,
            seed: (y * w + x) as u64,
        };
        // The ray-traced twin: the same quantity the discs store, at the true hit.
        let reference = |o: microrender::math::Vec3, d: microrender::math::Vec3| {
            let r = Ray::new(o, d);
            let Some(hh) = ctx.accel.intersect(&r) else {
                return debug::Traced::MISS;
            };
            let s = microrender::accel::SurfaceHit::new(sc, &r, &hh);
            let mat = &sc.materials[sc.triangles[s.tri as usize].material as usize];
            let radiance = if !mat.two_sided && s.ns.dot(-d) < 0.0 {
                Rgb::ZERO
            } else {
                let n = if s.ns.dot(-d) >= 0.0 { s.ns } else { -s.ns };
                let rho = mat.diffuse_reflectance(&microrender::material::BsdfCtx {
                    images: &sc.images,
                    uv: s.uv,
                });
                // What the ray-traced gather reads at the same hit.
                maps.gathered_radiance(s.p, n, rho)
            };
            debug::Traced {
                radiance,
                distance: hh.t,
                material: sc.triangles[s.tri as usize].material,
            }
        };
        let dbg = debug::microbuffer_image(&m.hierarchy, sc, &q, &m.settings.params, &reference, 8);
        let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("render");
        let ext = out.extension().and_then(|s| s.to_str()).unwrap_or("png");
        let path = out.with_file_name(format!("{stem}-microbuffer-{x}-{y}.{ext}"));
        film::write_image(&path, dbg.width, dbg.height, &dbg.pixels)?;
        let table = path.with_extension("tsv");
        std::fs::write(&table, &dbg.table)
            .with_context(|| format!("cannot write {}", table.display()))?;
        eprintln!(
            "{}: micro-buffers (left) and the same directions ray traced (right), one row per lobe; {}: the same pixels as a table (buffer, exact leaf disc, ray-traced hit)",
            path.display(),
            table.display()
        );
    }
    Ok(0)
}

fn parse_vec3(s: &str, flag: &str) -> Result<microrender::math::Vec3> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| Usage(format!("{flag}: expected X,Y,Z, got '{s}'")))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => {
            Ok(microrender::math::Vec3::new(*x, *y, *z))
        }
        _ => Err(Usage(format!(
            "{flag}: expected three finite numbers X,Y,Z, got '{s}'"
        ))
        .into()),
    }
}

fn split_all(v: &[String]) -> Result<Vec<(String, String)>> {
    v.iter().map(|d| split_kv(d)).collect()
}

fn split_kv(s: &str) -> Result<(String, String)> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| Usage(format!("expected NAME=VALUE, got '{s}'")))?;
    Ok((k.trim().to_string(), v.trim().to_string()))
}

/// What a frame builds and the next frames reuse while their scene hashes the same (only the
/// camera moved): the BVH and, for the photon integrator, its maps and final gather (the point
/// hierarchy, and the OpenCL device with the hierarchy uploaded). Where only the lights changed
/// (the unlit hash is the same), the BVH stays and the micro gather is relit.
struct Prepared {
    hashes: cache::SceneHashes,
    accel: Accel,
    photon: Option<PhotonPrepared>,
}

struct PhotonPrepared {
    settings: PhotonSettings,
    maps: PhotonMaps,
    gather: FinalGather,
    /// The build's summary lines (photon pass, hierarchy), shown with the frame that built them.
    built: Vec<String>,
}

/// `--frames FIRST..LAST` (inclusive, like Blender's frame range) or a single frame `N`.
fn parse_frames(s: &str) -> Result<(u32, u32)> {
    let bad = || {
        Usage(format!(
            "--frames: expected FIRST..LAST or N (frame numbers), got '{s}'"
        ))
    };
    let (first, last) = match s.split_once("..") {
        Some((f, l)) => (f.trim(), l.trim()),
        None => (s.trim(), s.trim()),
    };
    let (first, last): (u32, u32) = (
        first.parse().map_err(|_| bad())?,
        last.parse().map_err(|_| bad())?,
    );
    if first > last {
        return Err(Usage(format!(
            "--frames {s}: the first frame comes after the last"
        ))
        .into());
    }
    if last - first >= 1 << 20 {
        return Err(Usage(format!("--frames {s}: more than 2^20 frames")).into());
    }
    Ok((first, last))
}

fn run_render(a: RenderArgs) -> Result<i32> {
    for (flag, v, max) in [
        ("--width", a.width, 32768),
        ("--height", a.height, 32768),
        ("--spp", a.spp, 1 << 20),
    ] {
        if v.is_some_and(|v| v == 0 || v > max) {
            return Err(Usage(format!("{flag} {} is out of range (1..={max})", v.unwrap())).into());
        }
    }
    if a.fov.is_some_and(|f| !(f > 0.0 && f < 180.0)) {
        return Err(Usage(format!(
            "--fov {} is out of range (degrees, between 0 and 180)",
            a.fov.unwrap()
        ))
        .into());
    }
    if a.threads.is_some_and(|n| n == 0 || n > 4096) {
        return Err(Usage(format!(
            "--threads {} is out of range (1..=4096)",
            a.threads.unwrap()
        ))
        .into());
    }
    let out = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from("render.png"));
    // Frame numbers and their times (None: the file as it stands, or `--time`).
    let frames: Vec<(Option<u32>, Option<f32>)> = match &a.frames {
        Some(range) => {
            if a.time.is_some() {
                return Err(Usage("--frames and --time exclude each other".into()).into());
            }
            let fps = a.fps.unwrap_or(24.0);
            // As given, in scientific notation where plain notation would run long.
            let fps_text = if fps == 0.0 || (1e-3..1e7).contains(&fps.abs()) {
                format!("{fps}")
            } else {
                format!("{fps:e}")
            };
            if !(fps > 0.0 && fps.is_finite()) {
                return Err(Usage(format!("--fps {fps_text} must be a positive number")).into());
            }
            if a.debug_view.is_some() || a.debug_microbuffer.is_some() {
                return Err(Usage(
                    "--debug-view and --debug-microbuffer show one frame: use --time".into(),
                )
                .into());
            }
            let (first, last) = parse_frames(range)?;
            let time = |f: u32| (f as f64 / fps) as f32;
            if !time(last).is_finite() {
                return Err(Usage(format!(
                    "--frames {range} at --fps {fps_text}: frame {last}'s time is not a finite number of seconds"
                ))
                .into());
            }
            (first..=last).map(|f| (Some(f), Some(time(f)))).collect()
        }
        None => {
            if a.fps.is_some() {
                return Err(Usage("--fps applies to --frames".into()).into());
            }
            vec![(None, a.time)]
        }
    };
    // The debug flags' syntax, before the photon pass (their film range once the scene is read).
    if let Some(v) = a.debug_view.as_deref().filter(|v| *v != "points") {
        return Err(Usage(format!("--debug-view: unknown view '{v}' (points)")).into());
    }
    let debug_pixel = match &a.debug_microbuffer {
        Some(xy) => Some(parse_pixel(xy).ok_or_else(|| {
            Usage(format!(
                "--debug-microbuffer: expected X,Y (pixel), got '{xy}'"
            ))
        })?),
        None => None,
    };
    if let Some(n) = a.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build_global()
            .ok();
    }
    let opts = LoadOptions {
        defines: split_all(&a.define)?,
        camera_from: a
            .camera_from
            .as_deref()
            .map(|v| parse_vec3(v, "--camera-from"))
            .transpose()?,
        camera_to: a
            .camera_to
            .as_deref()
            .map(|v| parse_vec3(v, "--camera-to"))
            .transpose()?,
        fov: a.fov,
        time: a.time,
        cache: Default::default(),
    };
    let flag = if a.frames.is_some() {
        "--frames"
    } else {
        "--time"
    };
    if let Some(t) = a.time
        && !t.is_finite()
    {
        return Err(Usage(format!("--time {t} must be a finite number of seconds")).into());
    }
    if a.time.is_some() || a.frames.is_some() {
        let gltf = a.scene.as_deref().map(scene::load::detect).transpose()?
            == Some(scene::load::Format::Gltf);
        if !gltf {
            return Err(Usage(format!(
                "{flag} poses glTF animations: the scene must be .gltf or .glb"
            ))
            .into());
        }
    }
    if opts.camera_from.is_some() && opts.camera_from == opts.camera_to {
        return Err(Usage("--camera-from and --camera-to must differ".into()).into());
    }
    // Before anything is rendered: an unwritable output would lose the whole render. Frames
    // differ only in their number, so the first frame's file stands for all.
    // (`OUT` itself first: a frame's name is built from its file name, which drops a trailing
    // slash.)
    let frame_out = |number: Option<u32>| number.map_or(out.clone(), |n| film::frame_path(&out, n));
    // A name the command line gave that no image can be written to is a usage error.
    let usage = |e: microrender::Error| Usage(e.to_string());
    film::check_output_path(&out).map_err(usage)?;
    if frames[0].0.is_some() {
        film::check_output_path(&frame_out(frames[0].0)).map_err(usage)?;
        // A later frame's name taken by a folder would fail only when that frame is written:
        // the folder's subfolders are listed once (10⁶ frames).
        let folders: std::collections::HashSet<std::ffi::OsString> =
            std::fs::read_dir(film::folder_of(&out))
                .into_iter()
                .flatten()
                .flatten()
                .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
                .map(|e| e.file_name())
                .collect();
        if let Some(taken) = frames
            .iter()
            .map(|&(n, _)| frame_out(n))
            .find(|p| p.file_name().is_some_and(|f| folders.contains(f)))
        {
            return Err(Usage(format!(
                "{}: a folder has this frame's name",
                taken.display()
            ))
            .into());
        }
    }
    // A cache the image is written over is lost (the next run finds an image there).
    for (flag, cache) in [
        ("--photon-cache", &a.photon_cache),
        ("--micro-cache", &a.micro_cache),
    ] {
        // Frames share the output's folder: their names alone are compared (10⁶ frames).
        let (Some(c), Some(o)) = (cache.as_deref().and_then(full_path), full_path(&out)) else {
            continue;
        };
        if c.parent() == o.parent()
            && frames
                .iter()
                .any(|&(n, _)| frame_out(n).file_name() == c.file_name())
        {
            return Err(Usage(format!("{flag} {} is also the output image", c.display())).into());
        }
    }
    let mut prepared: Option<Prepared> = None;
    let mut pending: PendingWrite = None;
    let mut warned = std::collections::HashSet::new();
    // Every way out of the loop, errors included, waits for the frame being written.
    let mut frames_loop = || -> Result<i32> {
        for &(number, time) in &frames {
            if render::cancelled() {
                // Ctrl-C between frames: the frames before are whole (and written), none is begun.
                eprintln!(
                    "interrupted: stopped before frame {}",
                    number.unwrap_or_default()
                );
                return Ok(130);
            }
            let frame_out = frame_out(number);
            if let (Some(n), Some(t)) = (number, time) {
                eprintln!("frame {n} (t = {t} s) → {}", frame_out.display());
            }
            let t0 = Instant::now();
            let opts = LoadOptions {
                time,
                ..opts.clone()
            };
            let before = opts.cache.reused();
            let sc = load_scene(&a, &opts, &mut warned)?;
            film::check_format_size(&out, sc.film.width).map_err(usage)?;
            let mut load = format!("load {:.2}s", t0.elapsed().as_secs_f64());
            let after = opts.cache.reused();
            let reused = [
                (after.0 - before.0, "image", "images"),
                (after.1 - before.1, "mesh's tangents", "meshes' tangents"),
            ]
            .into_iter()
            .filter(|&(n, _, _)| n > 0)
            .map(|(n, one, many)| format!("{n} {}", if n == 1 { one } else { many }))
            .collect::<Vec<_>>();
            if !reused.is_empty() {
                load += &format!(" (kept from earlier frames: {})", reused.join(", "));
            }
            if let Some((x, y)) =
                debug_pixel.filter(|&(x, y)| x >= sc.film.width || y >= sc.film.height)
            {
                return Err(Usage(format!(
                    "--debug-microbuffer {x},{y}: outside the {}x{} film",
                    sc.film.width, sc.film.height
                ))
                .into());
            }
            let writer = a.frames.is_some().then_some(&mut pending);
            let code = render_frame(
                &a,
                &sc,
                &mut prepared,
                &frame_out,
                load,
                writer,
                &mut warned,
            );
            if !matches!(code, Ok(0)) {
                return code;
            }
        }
        Ok(0)
    };
    let code = frames_loop();
    let written = finish_write(&mut pending);
    let code = code?;
    written?;
    Ok(code)
}

/// An animation frame's image being written while the next frame renders (the PNG encoder
/// runs on one core, about 0.1 s at 1080p, while the GPU waits otherwise).
type PendingWrite = Option<std::thread::JoinHandle<microrender::Result<()>>>;

/// Waits for the image being written, with its error (which names the file).
fn finish_write(pending: &mut PendingWrite) -> Result<()> {
    if let Some(h) = pending.take() {
        h.join()
            .map_err(|_| anyhow::anyhow!("the image writer thread panicked"))??;
    }
    Ok(())
}

/// The scene of one frame, with the command line's film and camera overrides applied and
/// checked; warnings not shown for an earlier frame are printed.
fn load_scene(
    a: &RenderArgs,
    opts: &LoadOptions,
    warned: &mut std::collections::HashSet<String>,
) -> Result<scene::Scene> {
    let mut sc = match &a.scene {
        Some(p) => {
            if !a.define.is_empty()
                && scene::load::detect(p).is_ok_and(|f| f != scene::load::Format::Mitsuba)
            {
                let w = format!(
                    "-D is ignored: it substitutes Mitsuba <default> parameters, and {} is no \
                     Mitsuba scene",
                    p.display()
                );
                if warned.insert(w.clone()) {
                    eprintln!("warning: {w}");
                }
            }
            scene::load::load(p, opts)?
        }
        None => {
            if !a.define.is_empty() {
                eprintln!(
                    "warning: -D substitutes Mitsuba <default> parameters; the built-in scene has none"
                );
            }
            scene::cornell::cornell_box()
        }
    };
    let mut warn = |w: String| {
        if warned.insert(w.clone()) {
            eprintln!("warning: {w}");
        }
    };
    for w in std::mem::take(&mut sc.warnings) {
        warn(w);
    }
    if let Some(w) = a.width {
        sc.film.width = w;
    }
    if let Some(h) = a.height {
        sc.film.height = h;
    }
    if let Some(s) = a.spp {
        sc.spp = s;
    }
    // Explicit flags win over the file's camera too (formats without one were framed by them).
    sc.camera
        .override_view(opts.camera_from, opts.camera_to, opts.fov)
        .map_err(Usage)?;
    sc.validate()?;
    for w in [sc.unlit_warning(), sc.scale_warning()]
        .into_iter()
        .flatten()
    {
        warn(w);
    }
    if sc.spp == 0 || sc.spp > 1 << 20 {
        bail!("--spp {} is out of range (1..=1048576)", sc.spp);
    }
    microrender::film::check_film_memory(sc.film.width, sc.film.height)?;
    Ok(sc)
}

/// Renders one frame of `sc` to `out`, building the BVH, photon maps and final gather unless
/// `prepared` holds them for a scene of the same hash (an earlier frame where only the camera
/// differed). The caches (`--photon-cache`, `--micro-cache`) serve the first build only: a later
/// one is a scene whose meshes, lights or materials moved, which the caches were not made for.
fn render_frame(
    a: &RenderArgs,
    sc: &scene::Scene,
    prepared: &mut Option<Prepared>,
    out: &Path,
    load: String,
    writer: Option<&mut PendingWrite>,
    warned: &mut std::collections::HashSet<String>,
) -> Result<i32> {
    let integrator = a
        .integrator
        .clone()
        .or(sc.integrator.kind.clone())
        .unwrap_or_else(|| "photon".into());
    // Only an animation's later frames compare them (a single render needs no hash: 0.2 s for
    // the living room's arenas).
    let hashes = if a.frames.is_some() {
        cache::scene_hashes(sc)
    } else {
        cache::SceneHashes { unlit: 0, scene: 0 }
    };
    let first_build = prepared.is_none();
    let reuse = prepared.as_ref().is_some_and(|p| p.hashes == hashes);
    // Only the lights changed: geometry, materials and textures are as they were.
    let relit = !reuse
        && prepared
            .as_ref()
            .is_some_and(|p| p.hashes.unlit == hashes.unlit);
    let mut summary = vec![load];
    // The previous frame's micro gather, for a frame whose lights alone changed to relight.
    let mut relight = None;
    if relit {
        eprintln!(
            "the scene's lights alone changed: keeping its BVH (the micro gather relights its \
             hierarchy), shooting its photons anew"
        );
        let p = prepared.as_mut().expect("compared above");
        p.hashes = hashes;
        relight = p.photon.take().map(|p| p.gather);
    } else if !reuse {
        let t1 = Instant::now();
        let accel = Accel::build(sc);
        summary.push(format!("bvh {:.2}s", t1.elapsed().as_secs_f64()));
        if !first_build {
            eprintln!(
                "the scene's meshes or materials changed: rebuilding its BVH, maps and \
                 hierarchy (in memory: the caches hold the first frame's scene)"
            );
        }
        *prepared = Some(Prepared {
            hashes,
            accel,
            photon: None,
        });
    }
    let reused = |what: &str| {
        let why = if relit {
            "only the lights changed"
        } else {
            "only the camera moved"
        };
        format!("reused from the previous frame ({why}): {what}")
    };
    let prep = prepared.as_mut().expect("built above");
    let ctx = SceneContext::new(sc, &prep.accel);
    let (w, h) = (sc.film.width, sc.film.height);
    let mut cli_params: Vec<(String, String)> = split_all(&a.params)?;
    if let Some(g) = &a.gather {
        if integrator != "photon" {
            return Err(Usage(format!(
                "--gather applies to the photon integrator, not '{integrator}'"
            ))
            .into());
        }
        cli_params.push(("final_gather_method".into(), g.clone()));
    }
    if (a.device.is_some() || a.cl_device.is_some()) && integrator != "photon" {
        return Err(Usage(format!(
            "--device and --cl-device apply to the photon integrator's micro gather, not '{integrator}'"
        ))
        .into());
    }
    if let Some(d) = &a.device {
        cli_params.push(("device".into(), d.clone()));
    }
    if let Some(i) = a.cl_device {
        cli_params.push(("cl_device".into(), i.to_string()));
    }
    let scene_origin = format!("{} (integrator parameters)", sc.source.display());
    // The file's integrator parameters belong to the integrator it names (or to the default one).
    // A file that names no integrator gets the default one (photon).
    let file_kind = sc.integrator.kind.as_deref().unwrap_or("photon");
    let scene_params: &[(String, String)] = if file_kind == integrator {
        &sc.integrator.params
    } else {
        &[]
    };
    let result = match integrator.as_str() {
        "path" => {
            if a.photon_cache.is_some() || a.micro_cache.is_some() {
                return Err(Usage(
                    "--photon-cache and --micro-cache apply to the photon integrator only".into(),
                )
                .into());
            }
            if a.debug_view.is_some() || a.debug_microbuffer.is_some() {
                return Err(Usage(
                    "--debug-view and --debug-microbuffer need the photon integrator with \
                     --gather micro"
                        .into(),
                )
                .into());
            }
            if reuse || relit {
                summary.push(reused("BVH"));
            }
            let mut p = Params::defaults("path")?;
            p.set("max_depth", &sc.integrator.max_depth.to_string(), "scene")?;
            p.set("rr_depth", &sc.integrator.rr_depth.to_string(), "scene")?;
            p.set_all(scene_params, &scene_origin)?;
            p.set_all(&cli_params, "--param")
                .map_err(|e| Usage(e.to_string()))?;
            let settings = PathSettings {
                max_depth: p.get_i64("max_depth") as i32,
                rr_depth: p.get_i64("rr_depth") as i32,
                hide_emitters: p.get_bool("hide_emitters"),
            };
            let cam = &sc.camera;
            let r = render::render(w, h, sc.film.filter, sc.spp, a.seed, a.quiet, |p, rng| {
                let ray = cam.generate_ray(p, w, h, rng.next_2d());
                radiance(&ctx, &settings, ray, rng)
            });
            summary.push(format!(
                "render {:.2}s ({:.2} Msamples/s)",
                r.seconds,
                r.samples as f64 / r.seconds / 1e6
            ));
            r
        }
        "photon" => {
            if reuse && prep.photon.is_some() {
                summary.push(reused("BVH, photon maps and final gather"));
            } else {
                if relit {
                    summary.push(reused("BVH"));
                }
                let built = build_photon(
                    a,
                    sc,
                    &ctx,
                    scene_params,
                    &scene_origin,
                    &cli_params,
                    first_build,
                    relight,
                    warned,
                )?;
                match built {
                    Ok(p) => {
                        summary.extend(p.built.iter().cloned());
                        prep.photon = Some(p);
                    }
                    Err(code) => return Ok(code),
                }
            }
            let photon = prep.photon.as_ref().expect("built above");
            let (settings, maps, gather) = (&photon.settings, &photon.maps, &photon.gather);
            if a.debug_view.is_some() || a.debug_microbuffer.is_some() {
                let FinalGather::Micro(m) = gather else {
                    return Err(Usage(
                        "--debug-view and --debug-microbuffer need --gather micro".into(),
                    )
                    .into());
                };
                return debug_views(a, sc, &ctx, maps, m, out);
            }
            let pi = PhotonIntegrator {
                sc: &ctx,
                maps,
                settings,
                gather,
            };
            let (r, eye) = pi.render(w, h, sc.film.filter, sc.spp, a.seed, a.quiet);
            summary.push(format!(
                "eye pass {:.2}s ({:.2} Msamples/s)",
                eye.seconds,
                eye.camera_samples as f64 / eye.seconds.max(1e-9) / 1e6
            ));
            if eye.gather_points > 0 {
                // Rays and lookups are the ray-traced gather's work; the micro gather's is its
                // buffers and node visits (counted on the CPU; the OpenCL kernel counts none).
                let work = match gather {
                    microrender::gather::FinalGather::RayTraced(_) => format!(
                        "{} rays ({:.2} Mrays/s), {} lookups",
                        eye.gather_rays,
                        eye.gather_rays as f64 / eye.gather_s.max(1e-9) / 1e6,
                        eye.lookups
                    ),
                    microrender::gather::FinalGather::Micro(m) => {
                        // Counts accumulate over an animation's frames: this frame's are the
                        // difference (taken and reset, so the next frame starts from zero).
                        let t = m
                            .stats
                            .lock()
                            .map(|mut t| std::mem::take(&mut *t))
                            .unwrap_or_default();
                        if t.buffers > 0 {
                            // After a device failure only the CPU's share is counted.
                            let share = if m.device_failed() {
                                " gathered on the CPU"
                            } else {
                                ""
                            };
                            format!(
                                "{} micro-buffers{share}, {:.0} node visits each, {:.1} % of pixels empty",
                                t.buffers,
                                t.visits as f64 / t.buffers as f64,
                                100.0 * t.empty_pixels as f64 / t.pixels.max(1) as f64
                            )
                        } else {
                            "micro-buffers on the OpenCL device".into()
                        }
                    }
                };
                summary.push(format!(
                    "final gather [{}] {:.2}s: {} points, {work}",
                    gather.name(),
                    eye.gather_s,
                    eye.gather_points,
                ));
            }
            r
        }
        other => {
            return Err(Usage(format!(
                "unknown integrator '{other}' (available: path, photon)"
            ))
            .into());
        }
    };
    if result.tiles_done == 0 && result.tiles_total > 0 {
        // Stopped before a single tile was finished (a signal during the load): a black image
        // would only replace what the file held.
        eprintln!(
            "interrupted before any tile was finished: no image written ({} left as it was)",
            out.display()
        );
        return Ok(130);
    }
    match writer {
        // A finished animation frame is written beside the next frame's render; an interrupted
        // one before the run stops.
        Some(pending) if result.complete() => {
            let previous = pending.take();
            let (out, pixels) = (out.to_path_buf(), result.film.pixels());
            *pending = Some(std::thread::spawn(move || {
                film::write_image(&out, w, h, &pixels)
            }));
            // The previous frame's write error, after this frame's write has begun.
            finish_write(&mut { previous })?;
        }
        _ => film::write_image(out, w, h, &result.film.pixels())?,
    }
    if result.film.non_finite > 0 {
        eprintln!(
            "warning: {} of {} samples were NaN or infinite and were dropped (their pixels keep \
             the other samples): a value in the scene overflows (e.g. a radiance or reflectance near the \
             largest float) or a material misbehaves",
            result.film.non_finite, result.samples
        );
    }
    eprintln!(
        "{}: {}x{} {} spp, {} triangles, {} lights, {integrator}",
        out.display(),
        w,
        h,
        sc.spp,
        sc.triangles.len(),
        sc.lights.len(),
    );
    for line in &summary {
        eprintln!("  {line}");
    }
    if !result.complete() {
        eprintln!(
            "interrupted: wrote the {} of {} tiles that were finished to {}",
            result.tiles_done,
            result.tiles_total,
            out.display()
        );
        return Ok(130);
    }
    Ok(0)
}

/// The photon integrator's settings, maps and final gather for `sc`; `Err(exit code)` when
/// interrupted before an image could come of them. Caches are used when `use_caches`.
#[allow(clippy::too_many_arguments)]
fn build_photon(
    a: &RenderArgs,
    sc: &scene::Scene,
    ctx: &SceneContext,
    scene_params: &[(String, String)],
    scene_origin: &str,
    cli_params: &[(String, String)],
    use_caches: bool,
    relight: Option<FinalGather>,
    warned: &mut std::collections::HashSet<String>,
) -> Result<std::result::Result<PhotonPrepared, i32>> {
    // A rebuilt animation frame would repeat them.
    let mut warn = |w: &str| {
        if warned.insert(w.to_string()) {
            eprintln!("warning: {w}");
        }
    };
    // Command-line mistakes are usage errors (exit 2), checked before any work.
    let mut check = Params::defaults("photon")?;
    check
        .set_all(cli_params, "--param")
        .map_err(|e| Usage(e.to_string()))?;
    let (settings, params) =
        match PhotonSettings::resolve_for(sc, scene_params, scene_origin, cli_params) {
            Ok(v) => v,
            // A combination the flags alone make invalid (diffuse_radius=0) is theirs too.
            Err(e) if PhotonSettings::from_params(&check).is_err() => {
                return Err(Usage(e.to_string()).into());
            }
            Err(e) => return Err(e.into()),
        };
    for w in &params.warnings {
        warn(w);
    }
    if (a.device.is_some() || a.cl_device.is_some())
        && settings.final_gather_method != microrender::photon::GatherMethod::Micro
    {
        warn(
            "--device and --cl-device apply to the micro final gather (--gather micro); the ray-traced gather runs on the CPU",
        );
    }
    if a.micro_cache.is_some()
        && settings.final_gather_method != microrender::photon::GatherMethod::Micro
    {
        return Err(Usage(
            "--micro-cache applies to the micro final gather (--gather micro)".into(),
        )
        .into());
    }
    // What would fail only after the photon pass and the hierarchy's build.
    let micro = settings.final_gather_method == microrender::photon::GatherMethod::Micro;
    if (a.debug_view.is_some() || a.debug_microbuffer.is_some())
        && !(micro && settings.final_gather)
    {
        return Err(Usage(
            "--debug-view and --debug-microbuffer need --gather micro (and final_gather)".into(),
        )
        .into());
    }
    if let (Some(p), Some(m)) = (&a.photon_cache, &a.micro_cache)
        && same_file(p, m)
    {
        return Err(Usage(format!(
            "--photon-cache and --micro-cache name the same file '{}'",
            p.display()
        ))
        .into());
    }
    let (photon_cache, micro_cache) = if use_caches {
        (a.photon_cache.as_ref(), a.micro_cache.as_ref())
    } else {
        (None, None)
    };
    if micro {
        if !micro_cache.is_some_and(|f| f.is_file()) {
            microrender::micro::check_point_budget(sc, &settings.micro.params.points)?;
        }
        use microrender::cl::DeviceChoice;
        let device = settings.micro.device;
        let explicit = settings.micro.cl_device.is_some()
            || !matches!(device, DeviceChoice::Auto | DeviceChoice::Cpu);
        if explicit {
            microrender::cl::select(device, settings.micro.cl_device).map_err(|e| {
                microrender::Error::Other(format!("OpenCL micro gather (--device {device}): {e}"))
            })?;
        }
    }
    let mut built = vec![];
    let changed = params.changed();
    if !changed.is_empty() {
        built.push(format!("photon parameters: {changed}"));
    }
    microrender::photon::check_photon_budget(&settings, microrender::film::available_memory())?;
    let t2 = Instant::now();
    let maps = match photon_cache {
        Some(file) => {
            let key = cache::CacheKey::new(sc, &settings, a.seed);
            match cache::load(file, &key, &settings)? {
                Some(m) => {
                    eprintln!("photon cache: loaded {}", file.display());
                    m
                }
                None => {
                    let m = PhotonMaps::build(ctx, &settings, a.seed, a.quiet);
                    // Incomplete maps (interrupted) must not be cached.
                    if !render::cancelled() {
                        // A cache that cannot be written costs the next run time,
                        // not this run its image.
                        match cache::save(file, &key, &m) {
                            Ok(()) => eprintln!("photon cache: wrote {}", file.display()),
                            Err(e) => eprintln!("warning: photon cache not written: {e}"),
                        }
                    }
                    m
                }
            }
        }
        None => PhotonMaps::build(ctx, &settings, a.seed, a.quiet),
    };
    let t_maps = t2.elapsed().as_secs_f64();
    if render::cancelled() {
        eprintln!("interrupted while building the photon maps: no image written");
        return Ok(Err(130));
    }
    let mut notes = vec![];
    // A frame whose lights alone changed relights the previous frame's hierarchy when its micro
    // settings are the same.
    let relit = matches!(&relight, Some(FinalGather::Micro(g))
        if micro && settings.final_gather && g.can_relight(&settings.micro));
    // The hierarchy's leaves are lit by gathers of their own: with 10⁶ points that takes
    // a while, so say what is happening (unless a cache will serve it).
    let cache_file = micro_cache.filter(|f| f.exists());
    if micro && settings.final_gather && !a.quiet && cache_file.is_none() {
        eprintln!(
            "{} the point hierarchy (diffuse leaves lit by {} rays each{})…",
            if relit { "relighting" } else { "building" },
            settings.micro.leaf_rays,
            if use_caches {
                "; --micro-cache keeps it"
            } else {
                ""
            }
        );
    }
    let stats = microrender::gather::GatherStats::default();
    let gctx = microrender::gather::GatherContext {
        sc: ctx,
        maps: &maps,
        settings: &settings,
        stats: &stats,
    };
    let gather = match (micro_cache, settings.final_gather_method) {
        (Some(file), microrender::photon::GatherMethod::Micro) if settings.final_gather => {
            use microrender::micro::cache;
            let key = cache::MicroKey::new(
                microrender::photon::cache::CacheKey::new(sc, &settings, a.seed),
                &settings.micro.params.points,
                &settings,
            );
            let cached = cache::load(file, &key)?;
            let loaded = cached.is_some();
            let g = microrender::gather::micro::MicroGather::new(&gctx, cached, &mut notes)?;
            if loaded {
                eprintln!("micro cache: loaded {}", file.display());
            } else if !render::cancelled() {
                // An interrupted build left leaves unlit: never cache it.
                match cache::save(file, &key, &g.hierarchy) {
                    Ok(()) => eprintln!("micro cache: wrote {}", file.display()),
                    Err(e) => eprintln!("warning: micro cache not written: {e}"),
                }
            }
            FinalGather::Micro(Box::new(g))
        }
        (Some(_), microrender::photon::GatherMethod::RayTrace) => {
            bail!("--micro-cache applies to the micro final gather (--gather micro)")
        }
        _ => match relight {
            // A frame whose lights alone changed, with the previous frame's micro settings.
            Some(FinalGather::Micro(mut g)) if relit => {
                g.relight(&gctx, &mut notes)?;
                FinalGather::Micro(g)
            }
            other => {
                // Not relit: the old hierarchy and its device buffers go before the new ones come.
                drop(other);
                FinalGather::new(&settings, ctx, &maps, &mut notes)?
            }
        },
    };
    if render::cancelled() {
        // Its leaves were left unlit: neither an image nor a debug view may come of it.
        eprintln!("interrupted while building the point hierarchy: no image written");
        return Ok(Err(130));
    }
    for n in &notes {
        warn(n);
    }
    let st = &maps.stats;
    if st.from_cache {
        built.push(format!("photon cache load {t_maps:.2}s"));
    } else {
        let paths = st.diffuse_paths + st.caustic_paths;
        built.push(format!(
            "shoot {:.2}s ({} paths, {:.2} Mphotons/s)",
            st.shoot_s,
            paths,
            paths as f64 / st.shoot_s.max(1e-9) / 1e6
        ));
        built.push(format!("kd-trees {:.2}s", st.tree_s));
        if settings.wants_radiance_map() {
            built.push(format!(
                "radiance map {:.2}s (thin {:.2}s, pre-gather {:.2}s)",
                st.thin_s + st.pregather_s,
                st.thin_s,
                st.pregather_s
            ));
        }
    }
    built.push(format!(
        "maps: diffuse {} photons, caustic {}, radiance {} of {} candidates",
        maps.diffuse.len(),
        maps.caustic.len(),
        maps.radiance.len(),
        st.candidates
    ));
    if let FinalGather::Micro(m) = &gather {
        built.push(format!(
            "point hierarchy {}{:.2}s ({} points, {:.1} MiB)",
            if relit { "relit " } else { "" },
            m.build_seconds,
            m.hierarchy.leaves,
            m.hierarchy.bytes() as f64 / 1048576.0
        ));
    }
    Ok(Ok(PhotonPrepared {
        settings,
        maps,
        gather,
        built,
    }))
}

struct FlipArgs {
    wanted: bool,
    map: Option<PathBuf>,
    max: Option<f32>,
}

fn run_compare(reference: &Path, test: &Path, max: Option<f64>, flip: FlipArgs) -> Result<i32> {
    if max.is_some_and(|x| !(x >= 0.0)) {
        return Err(Usage(format!(
            "--max-relmse {} must be a number ≥ 0",
            max.unwrap()
        ))
        .into());
    }
    if let Some(x) = flip.max.filter(|x| !(0.0..=1.0).contains(x)) {
        return Err(Usage(format!("--max-flip {x} must be a number in [0, 1]")).into());
    }
    if let Some(p) = &flip.map {
        film::check_output_path(p).map_err(|e| Usage(e.to_string()))?;
        // The map would overwrite the image it compares.
        if same_file(p, reference) || same_file(p, test) {
            return Err(Usage(format!(
                "--flip-map {} names an image being compared",
                p.display()
            ))
            .into());
        }
    }
    let (rw, rh, r) = film::read_image(reference)?;
    let (tw, th, t) = film::read_image(test)?;
    if (rw, rh) != (tw, th) {
        bail!(
            "{} is {}x{} but {} is {}x{}",
            test.display(),
            tw,
            th,
            reference.display(),
            rw,
            rh
        );
    }
    // The image loader reads +∞ as the largest half float: a reference with such pixels
    // weighs them as finite, which the figures would hide.
    for (img, path) in [(&r, reference), (&t, test)] {
        // Exactly the stand-in: a float EXR's brighter finite values are what they are.
        let saturated = img
            .iter()
            .filter(|c| c.to_array().contains(&65504.0))
            .count();
        if saturated > 0 {
            eprintln!(
                "warning: {}: {saturated} pixels are +∞ or the largest half float (read as 65504)",
                path.display()
            );
        }
    }
    let m = compare::metrics(&r, &t);
    println!(
        "relMSE {:.6}  RMSE {:.6}  MAE {:.6}  mean ratio {}{}",
        m.relmse,
        m.rmse,
        m.mae,
        if m.mean_ratio.is_nan() {
            "n/a (the reference is black)".to_string()
        } else {
            format!("{:.4}", m.mean_ratio)
        },
        if m.non_finite > 0 {
            format!("  NON-FINITE {}", m.non_finite)
        } else {
            String::new()
        }
    );
    let mut code = 0;
    if let Some(x) = max
        && m.relmse > x
    {
        eprintln!("relMSE {:.6} exceeds --max-relmse {x}", m.relmse);
        code = 1;
    }
    if flip.wanted {
        let is_hdr = |p: &Path| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "exr" | "hdr"))
        };
        let hdr = is_hdr(reference) || is_hdr(test);
        let f = compare::flip(&r, &t, rw, rh, hdr);
        match f.exposures {
            Some((start, stop, n)) => println!(
                "FLIP {:.6}  (HDR-FLIP: {n} exposures from {start:+.2} to {stop:+.2} stops)",
                f.mean
            ),
            None => println!("FLIP {:.6}  (LDR-FLIP)", f.mean),
        }
        if let Some(p) = &flip.map {
            film::write_image(p, rw, rh, &compare::flip_magma(&f.map, rw, rh))?;
        }
        if let Some(x) = flip.max
            && f.mean > x
        {
            eprintln!("FLIP {:.6} exceeds --max-flip {x}", f.mean);
            code = 1;
        }
    }
    Ok(code)
}

fn main() {
    let cli = Cli::parse();
    // Ctrl-C, and SIGTERM and SIGHUP too (`timeout`, `kill`, a batch scheduler, a closed
    // terminal): each stops a render or bench as Ctrl-C does, with the partial image written.
    // The other subcommands have nothing to keep and no point to stop at: the signals' default
    // ends them at once.
    if matches!(cli.cmd, Some(Cmd::Render(_) | Cmd::Bench(_))) {
        ctrlc::set_handler(|| {
            if render::cancelled() {
                std::process::exit(130);
            }
            // The flag first: nothing the message meets (stderr is gone after a hangup) may keep
            // it from being set.
            render::CANCEL.store(true, std::sync::atomic::Ordering::SeqCst);
            eprintln!(
                "\ninterrupt: finishing the tiles in flight, then writing the partial image (Ctrl-C again to abort)"
            );
        })
        .ok();
    }
    if cli.list_devices {
        print!("{}", microrender::cl::describe_devices());
        std::process::exit(0);
    }
    let Some(cmd) = cli.cmd else {
        eprintln!(
            "error: a subcommand is needed (render, compare, bench, params; --help lists them)"
        );
        std::process::exit(2);
    };
    let r = match cmd {
        Cmd::Render(a) => run_render(a),
        Cmd::Bench(a) => run_bench(a),
        Cmd::Compare {
            reference,
            test,
            max_relmse,
            flip,
            flip_map,
            max_flip,
        } => run_compare(
            &reference,
            &test,
            max_relmse,
            FlipArgs {
                wanted: flip || flip_map.is_some() || max_flip.is_some(),
                map: flip_map,
                max: max_flip,
            },
        ),
        Cmd::Params { integrator } => match microrender::params::describe(&integrator) {
            Some(text) => {
                print!("{text}");
                Ok(0)
            }
            None => {
                eprintln!(
                    "error: no parameters listed for '{integrator}' (available: photon, path, micro)"
                );
                Ok(2)
            }
        },
    };
    match r {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(if e.downcast_ref::<Usage>().is_some() {
                2
            } else {
                1
            });
        }
    }
}
