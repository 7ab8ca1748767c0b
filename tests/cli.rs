//! The command line as a user meets it: the `microrender` binary itself.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("microrender-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn microrender() -> Command {
    Command::new(env!("CARGO_BIN_EXE_microrender"))
}

/// SIGTERM and SIGHUP (`timeout`, `kill`, a batch scheduler, a closed terminal) stop a render
/// the way Ctrl-C does: the finished tiles are written and the exit code is 130. Before, the
/// default action killed the process and the render was lost.
#[cfg(unix)]
#[test]
fn termination_signals_write_the_finished_tiles() {
    let dir = tmpdir("signals");
    for (signal, number) in [
        ("INT", libc::SIGINT),
        ("TERM", libc::SIGTERM),
        ("HUP", libc::SIGHUP),
    ] {
        let out = dir.join(format!("{signal}.png"));
        // Seconds of samples, in tiles that each take a fraction of one: a stop finishes the
        // tiles in flight.
        let mut child = microrender()
            .args([
                "render",
                "--integrator",
                "path",
                "--width",
                "128",
                "--height",
                "128",
            ])
            .args(["--spp", "1000", "--threads", "2", "-o"])
            .arg(&out)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Until the render reports progress: by then the handler is installed.
        let mut stderr = child.stderr.take().unwrap();
        let reader = std::thread::spawn(move || {
            use std::io::Read;
            let mut all = vec![];
            let mut buf = [0u8; 256];
            let mut signalled = false;
            while let Ok(n) = stderr.read(&mut buf) {
                if n == 0 {
                    break;
                }
                all.extend_from_slice(&buf[..n]);
                if !signalled && String::from_utf8_lossy(&all).contains("render:") {
                    signalled = true;
                    // SAFETY: signalling a child that has not been waited for (its pid is live).
                    assert_eq!(unsafe { libc::kill(child.id() as i32, number) }, 0);
                }
            }
            (
                child.wait().unwrap(),
                String::from_utf8_lossy(&all).into_owned(),
            )
        });
        let t0 = Instant::now();
        while !reader.is_finished() && t0.elapsed() < Duration::from_secs(120) {
            std::thread::sleep(Duration::from_millis(50));
        }
        assert!(reader.is_finished(), "{signal}: the render did not stop");
        let (status, err) = reader.join().unwrap();
        assert_eq!(status.code(), Some(130), "{signal}: {err}");
        assert!(err.contains("interrupted: wrote the"), "{signal}: {err}");
        let (w, h, _) = microrender::film::read_image(&out).unwrap();
        assert_eq!((w, h), (128, 128), "{signal}");
    }
}

/// Reads the child's stderr until it closes, sending `signal` `delay` after `needle` first
/// appears; the exit status, the whole stderr and when the signal went.
#[cfg(unix)]
fn signal_after(
    mut child: std::process::Child,
    needle: &str,
    delay: Duration,
    signal: i32,
) -> (std::process::ExitStatus, String, Option<Instant>) {
    let mut stderr = child.stderr.take().unwrap();
    let (mut all, mut buf) = (vec![], [0u8; 256]);
    let mut signalled = None;
    while let Ok(k) = std::io::Read::read(&mut stderr, &mut buf) {
        if k == 0 {
            break;
        }
        all.extend_from_slice(&buf[..k]);
        if signalled.is_none() && String::from_utf8_lossy(&all).contains(needle) {
            std::thread::sleep(delay);
            signalled = Some(Instant::now());
            // SAFETY: signalling a child that has not been waited for (its pid is live).
            assert_eq!(unsafe { libc::kill(child.id() as i32, signal) }, 0);
        }
    }
    let status = child.wait().unwrap();
    (
        status,
        String::from_utf8_lossy(&all).into_owned(),
        signalled,
    )
}

/// A signal before any tile is finished (here during the BVH build of a large mesh, right after
/// the load's warning) writes no image: a black one would only have replaced the file's
/// previous content.
#[cfg(unix)]
#[test]
fn a_signal_before_the_first_tile_leaves_the_old_image() {
    use std::fmt::Write as _;
    let dir = tmpdir("early");
    // 400 × 400 quads (320 k triangles) and no light: the load warns, then the BVH takes a while.
    let n = 400;
    let mut obj = String::new();
    for j in 0..=n {
        for i in 0..=n {
            writeln!(obj, "v {i} {j} {}", (i * j) % 7).unwrap();
        }
    }
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i + 1;
            writeln!(obj, "f {a} {} {}", a + 1, a + n + 2).unwrap();
            writeln!(obj, "f {a} {} {}", a + n + 2, a + n + 1).unwrap();
        }
    }
    let scene = dir.join("grid.obj");
    std::fs::write(&scene, obj).unwrap();
    let out = dir.join("old.png");
    std::fs::write(&out, b"the previous image").unwrap();
    let child = microrender()
        .arg("render")
        .arg(&scene)
        .args([
            "--integrator",
            "path",
            "--width",
            "32",
            "--height",
            "32",
            "-o",
        ])
        .arg(&out)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (status, err, _) =
        signal_after(child, "no emissive material", Duration::ZERO, libc::SIGTERM);
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("before any tile was finished"), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), b"the previous image");
}

/// `-D` substitutes Mitsuba `<default>` parameters: for another format it is said to be
/// ignored, not dropped in silence.
#[test]
fn defines_for_a_scene_that_is_not_mitsuba_are_warned_of() {
    let dir = tmpdir("defines");
    let obj = dir.join("tri.obj");
    std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let out = microrender()
        .arg("render")
        .arg(&obj)
        .args([
            "-D", "spp=4", "--width", "8", "--height", "8", "--spp", "1", "-q", "-o",
        ])
        .arg(dir.join("tri.png"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(
        err.contains("-D is ignored") && err.contains("no Mitsuba scene"),
        "{err}"
    );
}

/// Flags whose values no render can take are usage errors (exit 2), found before any work: each
/// alone, a radius of 0 that only the photon settings' own check refuses (diffuse is on), and
/// output names no image can be written to.
#[test]
fn impossible_flag_values_are_usage_errors() {
    let dir = tmpdir("usage");
    let png = dir.join("x.png");
    for (flags, out) in [
        (&["--param", "diffuse_radius=0"][..], &png),
        (&["--param", "diffuse_radius=-1"], &png),
        (
            &["--param", "micro_resolution=1000", "--gather", "micro"],
            &png,
        ),
        (&["--spp", "0"], &png),
        (&["--integrator", "path", "--device", "gpu"], &png),
        (
            &["--gather", "micro", "--device", "cpu", "--cl-device", "0"],
            &png,
        ),
        (&[], &dir.join("x.bmp")),
        (&[], &dir.join("missing").join("x.png")),
        // Radiance lines of 32768 pixels read back corrupt.
        (&["--width", "32768"], &dir.join("wide.hdr")),
    ] {
        let run = microrender()
            .arg("render")
            .args(["--width", "8", "--height", "8", "-q"])
            .args(flags)
            .arg("-o")
            .arg(out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert_eq!(
            run.status.code(),
            Some(2),
            "{flags:?} {}: {err}",
            out.display()
        );
        assert!(!out.exists(), "{flags:?}: an image was written");
    }
}

/// A signal stops the CPU micro gather within a fraction of a second, even where a slice of a tile
/// per thread takes long (here 256 spp: before, the stop waited for the slice, about a minute and
/// a half on 2 cores). The slice it stopped in is dropped; none was finished, so no image is
/// written.
#[cfg(unix)]
#[test]
fn a_signal_stops_the_cpu_micro_gather_within_its_slice() {
    let dir = tmpdir("micro-signal");
    let out = dir.join("micro.png");
    let child = microrender()
        .args([
            "render",
            "--gather",
            "micro",
            "--device",
            "cpu",
            "--param",
            "micro_points=5000",
            "--width",
            "64",
            "--height",
            "64",
            "--spp",
            "256",
            "--threads",
            "2",
            "-o",
        ])
        .arg(&out)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The build (0.1 s), the first slice's eye pass, then its gather: well inside the slice,
    // which takes a minute.
    let (status, err, signalled) = signal_after(
        child,
        "point hierarchy (",
        Duration::from_millis(2000),
        libc::SIGTERM,
    );
    let waited = signalled.expect("the render never started").elapsed();
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(
        waited < Duration::from_secs(5),
        "stopped {waited:?} after the signal: {err}"
    );
    assert!(err.contains("before any tile was finished"), "{err}");
}

/// Files a command would overwrite with another kind of output are usage errors, found before
/// any work: a cache that is the output image (the image replaced it), a ꟻLIP map over an image
/// being compared, the bench's two reports in one file or in a folder; and a bench reference of
/// 2³² rays a point (it ran for hours, past a Ctrl-C).
#[test]
fn outputs_that_would_overwrite_inputs_are_usage_errors() {
    let dir = tmpdir("overwrite");
    let img = dir.join("a.exr");
    let render = microrender()
        .args(["render", "--width", "8", "--height", "8", "-q", "-o"])
        .arg(&img)
        .output()
        .unwrap();
    assert_eq!(render.status.code(), Some(0));
    let before = std::fs::read(&img).unwrap();
    let same = dir.join("same.png");
    // A link to the compared image is that image.
    let link = dir.join("link.exr");
    let _ = std::fs::remove_file(&link);
    #[cfg(unix)]
    std::os::unix::fs::symlink(&img, &link).unwrap();
    #[cfg(not(unix))]
    std::fs::copy(&img, &link).unwrap();
    let (img_s, same_s, link_s) = (
        img.to_str().unwrap(),
        same.to_str().unwrap(),
        link.to_str().unwrap(),
    );
    let (report, dir_s) = (dir.join("r.md"), dir.to_str().unwrap());
    let report_s = report.to_str().unwrap();
    // Tiny benches: if a check regresses, they finish (exit 0) in a second instead of running.
    let bench = |extra: &[&'static str]| -> Vec<String> {
        let tiny = [
            "bench",
            "--gather",
            "2x2",
            "--points",
            "1000",
            "--res",
            "8",
            "--fg-samples",
            "1",
            "--cpu-points",
            "1",
            "--check-points",
            "1",
            "--device",
            "cpu",
        ];
        tiny.iter().chain(extra).map(|a| a.to_string()).collect()
    };
    let owned = |a: &[&str]| -> Vec<String> { a.iter().map(|a| a.to_string()).collect() };
    let mut out_md = bench(&["--out"]);
    out_md.extend(owned(&[report_s, "--markdown", report_s]));
    let mut out_dir = bench(&["--out"]);
    out_dir.push(dir_s.to_string());
    let runs = [
        owned(&[
            "render",
            "--width",
            "8",
            "--height",
            "8",
            "--photon-cache",
            same_s,
            "-o",
            same_s,
        ]),
        owned(&["compare", img_s, img_s, "--flip-map", img_s]),
        owned(&["compare", img_s, img_s, "--flip-map", link_s]),
        out_md,
        out_dir,
        bench(&["--reference-samples", "4294967295"]),
    ];
    for args in runs {
        let run = microrender().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(2), "{args:?}: {err}");
    }
    assert_eq!(
        std::fs::read(&img).unwrap(),
        before,
        "the compared image was overwritten"
    );
    assert!(!same.exists() && !dir.join("r.md").exists());
}

/// `bench --per-point` writes every checked point (pixel, position, reference) and each
/// strategy's value there, and each row's relMSE and mean ratio follow from those values: the
/// figures can be traced to the points that make them.
#[test]
fn bench_per_point_values_make_the_rows_figures() {
    let dir = tmpdir("bench-per-point");
    let (json, md) = (dir.join("b.json"), dir.join("b.md"));
    let out = microrender()
        .args([
            "bench",
            "--gather",
            "12x12",
            "--points",
            "3000",
            "--res",
            "8",
            "--fg-samples",
            "4",
            "--cpu-points",
            "8",
            "--check-points",
            "24",
            "--reference-samples",
            "16",
            "--device",
            "cpu",
            "--param",
            "diffuse_photons=20000",
            "--per-point",
            "--out",
        ])
        .arg(&json)
        .arg("--markdown")
        .arg(&md)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let checked = &report["checked"][0]["points"];
    let n = checked.as_array().unwrap().len();
    assert_eq!(n, 24);
    let rgb =
        |v: &serde_json::Value| -> [f64; 3] { std::array::from_fn(|c| v[c].as_f64().unwrap()) };
    let reference: Vec<[f64; 3]> = (0..n).map(|i| rgb(&checked[i]["reference"])).collect();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "a ray-traced and a CPU micro row");
    for row in rows {
        let values = row["values"].as_array().unwrap();
        assert_eq!(values.len(), n);
        // compare::metrics: per channel (v − r)² / (r² + 10⁻²), and Σ values / Σ reference.
        let (mut rel, mut sv, mut sr) = (0.0, 0.0, 0.0);
        for (v, r) in values.iter().map(rgb).zip(&reference) {
            for c in 0..3 {
                rel += (v[c] - r[c]).powi(2) / (r[c] * r[c] + 1e-2);
                sv += v[c];
                sr += r[c];
            }
        }
        let relmse = rel / (3 * n) as f64;
        let got = row["relmse"].as_f64().unwrap();
        assert!(
            (relmse - got).abs() <= 1e-6 + 1e-3 * got,
            "{relmse} against {got}"
        );
        let ratio = row["mean_ratio"].as_f64().unwrap();
        assert!(
            (sv / sr - ratio).abs() < 1e-4,
            "{} against {ratio}",
            sv / sr
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
