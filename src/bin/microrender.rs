//! The `microrender` command line: a thin layer over the library.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use microrender::integrator::SceneContext;
use microrender::integrator::path::{PathSettings, radiance};
use microrender::scene::load::LoadOptions;
use microrender::{accel::Accel, compare, film, render, scene};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Parser)]
#[command(
    name = "microrender",
    version,
    about = "Physically based renderer: path tracing and photon mapping with microrendering final gather"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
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
    },
}

#[derive(clap::Args)]
struct RenderArgs {
    scene: Option<PathBuf>,
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// path (default: the scene file's integrator, else path)
    #[arg(long)]
    integrator: Option<String>,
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

fn split_kv(s: &str) -> Result<(String, String)> {
    let (k, v) = s
        .split_once('=')
        .with_context(|| format!("expected NAME=VALUE, got '{s}'"))?;
    Ok((k.trim().to_string(), v.trim().to_string()))
}

fn run_render(a: RenderArgs) -> Result<i32> {
    if let Some(n) = a.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build_global()
            .ok();
    }
    let t0 = Instant::now();
    let opts = LoadOptions {
        defines: a
            .define
            .iter()
            .map(|d| split_kv(d))
            .collect::<Result<_>>()?,
        ..Default::default()
    };
    let mut sc = match &a.scene {
        Some(p) => scene::load::load(p, &opts)?,
        None => scene::cornell::cornell_box(),
    };
    for w in &sc.warnings {
        eprintln!("warning: {w}");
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
    sc.validate()?;
    if sc.spp == 0 || sc.spp > 1 << 20 {
        bail!("--spp {} is out of range (1..=1048576)", sc.spp);
    }
    let integrator = a
        .integrator
        .clone()
        .or(sc.integrator.kind.clone())
        .unwrap_or_else(|| "path".into());
    let out = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from("render.png"));
    let t_load = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let accel = Accel::build(&sc);
    let t_bvh = t1.elapsed().as_secs_f64();
    let ctx = SceneContext::new(&sc, &accel);
    let (w, h) = (sc.film.width, sc.film.height);
    let result = match integrator.as_str() {
        "path" => {
            let settings = PathSettings {
                max_depth: sc.integrator.max_depth,
                rr_depth: sc.integrator.rr_depth,
            };
            let cam = &sc.camera;
            render::render(w, h, sc.film.filter, sc.spp, a.seed, a.quiet, |p, rng| {
                let ray = cam.generate_ray(p, w, h, rng.next_2d());
                radiance(&ctx, &settings, ray, rng)
            })
        }
        other => bail!("unknown integrator '{other}' (available: path)"),
    };
    film::write_image(&out, w, h, &result.film.pixels())?;
    let msps = result.samples as f64 / result.seconds / 1e6;
    eprintln!(
        "{}: {}x{} {} spp, {} triangles, {} lights | load {:.2}s, bvh {:.2}s, render {:.2}s ({:.2} Msamples/s)",
        out.display(),
        w,
        h,
        sc.spp,
        sc.triangles.len(),
        sc.lights.len(),
        t_load,
        t_bvh,
        result.seconds,
        msps
    );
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

fn run_compare(reference: &Path, test: &Path, max: Option<f64>) -> Result<i32> {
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
    let m = compare::metrics(&r, &t);
    println!(
        "relMSE {:.6}  RMSE {:.6}  MAE {:.6}  mean ratio {:.4}{}",
        m.relmse,
        m.rmse,
        m.mae,
        m.mean_ratio,
        if m.non_finite > 0 {
            format!("  NON-FINITE {}", m.non_finite)
        } else {
            String::new()
        }
    );
    if let Some(x) = max {
        if m.relmse > x {
            eprintln!("relMSE {:.6} exceeds --max-relmse {x}", m.relmse);
            return Ok(1);
        }
    }
    Ok(0)
}

fn main() {
    let cli = Cli::parse();
    ctrlc::set_handler(|| {
        if render::cancelled() {
            std::process::exit(130);
        }
        eprintln!("\ninterrupt: finishing the tiles in flight, then writing the partial image (Ctrl-C again to abort)");
        render::CANCEL.store(true, std::sync::atomic::Ordering::SeqCst);
    })
    .ok();
    let r = match cli.cmd {
        Cmd::Render(a) => run_render(a),
        Cmd::Compare {
            reference,
            test,
            max_relmse,
        } => run_compare(&reference, &test, max_relmse),
    };
    match r {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}
