//! The film: filtered sample accumulation (box / tent / gaussian, Mitsuba's normalised splatting)
//! and output to EXR (linear float), PNG (sRGB 8-bit) and Radiance HDR, chosen by extension.

use crate::error::{Error, Result};
use crate::math::{Rgb, Vec2};
use crate::scene::Filter;
use std::path::{Path, PathBuf};

/// Accumulated weighted radiance and filter weight of a rectangle of pixels.
#[derive(Clone, Debug)]
pub struct FilmTile {
    pub x0: i32,
    pub y0: i32,
    pub w: i32,
    pub h: i32,
    pub sum: Vec<Rgb>,
    pub weight: Vec<f32>,
    /// Samples that were NaN or infinite: dropped (they would spread over the filter's
    /// footprint), and counted so that the caller can say so.
    pub non_finite: u64,
}

impl FilmTile {
    /// A tile covering pixels [x0, x0+w) × [y0, y0+h) plus a margin for the filter radius.
    pub fn new(x0: i32, y0: i32, w: i32, h: i32, filter: &Filter) -> Self {
        let m = (filter.radius() - 0.5).ceil().max(0.0) as i32;
        let (x0, y0, w, h) = (x0 - m, y0 - m, w + 2 * m, h + 2 * m);
        FilmTile {
            x0,
            y0,
            w,
            h,
            sum: vec![Rgb::ZERO; (w * h) as usize],
            weight: vec![0.0; (w * h) as usize],
            non_finite: 0,
        }
    }

    /// Splats radiance `l` sampled at film position `p` (pixels, continuous) with the filter.
    pub fn add(&mut self, p: Vec2, l: Rgb, filter: &Filter) {
        if !l.is_finite() {
            self.non_finite += 1;
            return;
        }
        let r = filter.radius();
        let (xa, xb) = (
            (p.x - r - 0.5).ceil() as i32,
            (p.x + r - 0.5).floor() as i32,
        );
        let (ya, yb) = (
            (p.y - r - 0.5).ceil() as i32,
            (p.y + r - 0.5).floor() as i32,
        );
        for y in ya.max(self.y0)..=yb.min(self.y0 + self.h - 1) {
            let wy = filter.eval(y as f32 + 0.5 - p.y);
            if wy == 0.0 {
                continue;
            }
            for x in xa.max(self.x0)..=xb.min(self.x0 + self.w - 1) {
                let w = wy * filter.eval(x as f32 + 0.5 - p.x);
                if w == 0.0 {
                    continue;
                }
                let i = ((y - self.y0) * self.w + (x - self.x0)) as usize;
                self.sum[i] += l * w;
                self.weight[i] += w;
            }
        }
    }
}

pub struct Film {
    pub width: u32,
    pub height: u32,
    pub filter: Filter,
    sum: Vec<Rgb>,
    weight: Vec<f32>,
    /// Non-finite samples of the merged tiles (see [`FilmTile::non_finite`]).
    pub non_finite: u64,
}

impl Film {
    pub fn new(width: u32, height: u32, filter: Filter) -> Self {
        let n = (width * height) as usize;
        Film {
            width,
            height,
            filter,
            sum: vec![Rgb::ZERO; n],
            weight: vec![0.0; n],
            non_finite: 0,
        }
    }

    /// Adds a finished tile. Callers merge tiles in a fixed order so the sums are deterministic.
    pub fn merge(&mut self, t: &FilmTile) {
        self.non_finite += t.non_finite;
        for ty in 0..t.h {
            let y = t.y0 + ty;
            if y < 0 || y >= self.height as i32 {
                continue;
            }
            for tx in 0..t.w {
                let x = t.x0 + tx;
                if x < 0 || x >= self.width as i32 {
                    continue;
                }
                let i = (ty * t.w + tx) as usize;
                let j = (y as u32 * self.width + x as u32) as usize;
                self.sum[j] += t.sum[i];
                self.weight[j] += t.weight[i];
            }
        }
    }

    /// The developed image (linear RGB, row-major, top row first).
    pub fn pixels(&self) -> Vec<Rgb> {
        self.sum
            .iter()
            .zip(&self.weight)
            .map(|(s, &w)| if w > 0.0 { *s / w } else { Rgb::ZERO })
            .collect()
    }
}

pub(crate) fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.0031308 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

const OUTPUT_FORMATS: [&str; 8] = ["exr", "hdr", "png", "jpg", "jpeg", "tga", "tif", "tiff"];

fn output_extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// Checks before rendering that [`write_image`] can take `path` (a known extension, an existing
/// directory to write into, not a directory itself), so that a long render is not lost at the end.
pub fn check_output_path(path: &Path) -> Result<()> {
    let fail = |msg: String| {
        Err(Error::ImageWrite {
            path: path.into(),
            msg,
        })
    };
    // `Path` forgets a trailing slash (`out.png/` has the extension png), the file system does
    // not: it names a directory, and the finished render could not be written.
    if path
        .as_os_str()
        .to_string_lossy()
        .ends_with(std::path::is_separator)
    {
        return fail("ends with a path separator: that names a directory, not an image".into());
    }
    let ext = output_extension(path);
    if ext.is_empty() {
        return fail("no extension to pick the output format by (use .exr, .png or .hdr)".into());
    }
    if !OUTPUT_FORMATS.contains(&ext.as_str()) {
        return fail(format!(
            "unknown output format '.{ext}' (use .exr, .png or .hdr)"
        ));
    }
    if path.is_dir() {
        return fail("is a directory".into());
    }
    let dir = folder_of(path);
    if dir.exists() && !dir.is_dir() {
        return fail(format!("'{}' is a file, not a directory", dir.display()));
    }
    if !dir.is_dir() {
        return fail(format!("directory '{}' does not exist", dir.display()));
    }
    // Permission bits say little (root, ACLs, read-only mounts): try it.
    let probe = dir.join(format!(".microrender-write-check-{}", std::process::id()));
    match std::fs::File::create(&probe) {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => fail(format!("cannot write into '{}': {e}", dir.display())),
    }
}

/// The output file of animation frame `number` ([`check_output_path`] applies to it): the last
/// run of `#` in the file name becomes the number, zero-padded to the run's length (Blender's
/// convention: `walk_####.png` → `walk_0042.png`); a name without `#` gets `_` and four digits
/// before its extension. A number too long for the run keeps all its digits.
pub fn frame_path(template: &Path, number: u32) -> PathBuf {
    let name = template
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let numbered = match name.rfind('#') {
        Some(last) => {
            let first = name[..=last].trim_end_matches('#').len();
            let width = last + 1 - first;
            format!("{}{number:0width$}{}", &name[..first], &name[last + 1..])
        }
        None => match name.rfind('.') {
            Some(dot) if dot > 0 => format!("{}_{number:04}{}", &name[..dot], &name[dot..]),
            _ => format!("{name}_{number:04}"),
        },
    };
    template.with_file_name(numbered)
}

/// The folder a file name lies in: its parent, or `.` for a bare name (whose parent is empty).
pub fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Refuses a size the output's format cannot hold, before the render: Radiance `.hdr` scanlines
/// of 32768 pixels or more are written with a run-length marker that the format reserves for
/// shorter ones, and the file reads back corrupt.
pub fn check_format_size(path: &Path, width: u32) -> Result<()> {
    if output_extension(path) == "hdr" && width >= 32768 {
        return Err(Error::ImageWrite {
            path: path.into(),
            msg: format!("a .hdr image holds lines of at most 32767 pixels, not {width}; use .exr"),
        });
    }
    Ok(())
}

/// Bytes a `width × height` render holds at its peak: the film (sum and weight, 16 a pixel), the
/// developed image (12) and the output format's buffer (up to 12, HDR).
pub fn render_bytes(width: u32, height: u32) -> u64 {
    width as u64 * height as u64 * 40
}

/// Memory the process can still get: Linux `MemAvailable`, or less where the process's memory
/// cgroup (v2 or v1, its own or an ancestor's limit) or its address-space limit leaves less;
/// `None` where none can be read. A container's limit is what kills a render, not the host's
/// free memory.
pub fn available_memory() -> Option<u64> {
    let read = |path: &str| std::fs::read_to_string(path).ok();
    let system = read("/proc/meminfo")
        .and_then(|info| proc_number(&info, "MemAvailable:", 1))
        .map(|kib| kib * 1024);
    [cgroup_headroom(&read), address_space_headroom(&read)]
        .into_iter()
        .fold(system, |least, limit| match (least, limit) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        })
}

/// What the process's address-space limit (`ulimit -v`, a batch scheduler's `RLIMIT_AS`) leaves
/// above its present virtual size, read through `read` as [`cgroup_headroom`] does; `None`
/// without a limit. Past it, an allocation fails and the process aborts.
pub fn address_space_headroom(read: &dyn Fn(&str) -> Option<String>) -> Option<u64> {
    // "unlimited" does not parse: no limit.
    let soft = proc_number(&read("/proc/self/limits")?, "Max address space", 3)?;
    let kib = proc_number(&read("/proc/self/status")?, "VmSize:", 1)?;
    Some(soft.saturating_sub(kib * 1024))
}

/// Word `index` (0: the key's first) of the first line of a `/proc` text that starts with `key`,
/// as a number.
fn proc_number(text: &str, key: &str, index: usize) -> Option<u64> {
    text.lines()
        .find(|l| l.starts_with(key))?
        .split_whitespace()
        .nth(index)?
        .parse()
        .ok()
}

/// The least `limit − usage` over the process's memory cgroup and its ancestors, read through
/// `read` (a path → contents function, so that tests can stand in a file system). cgroup v2:
/// `memory.max` and `memory.current` under `/sys/fs/cgroup`; v1: `memory.limit_in_bytes` and
/// `memory.usage_in_bytes` under `/sys/fs/cgroup/memory`. "max" and v1's near-2⁶³ mean no limit.
pub fn cgroup_headroom(read: &dyn Fn(&str) -> Option<String>) -> Option<u64> {
    let own = read("/proc/self/cgroup")?;
    let mut least: Option<u64> = None;
    for line in own.lines() {
        let mut parts = line.splitn(3, ':');
        let (_, controllers, path) = (parts.next(), parts.next(), parts.next());
        let (Some(controllers), Some(path)) = (controllers, path) else {
            continue;
        };
        // Where the files are, and `memory.stat`'s key of the reclaimable page cache.
        let (root, limit_file, usage_file, cache_key) = if controllers.is_empty() {
            (
                "/sys/fs/cgroup",
                "memory.max",
                "memory.current",
                "inactive_file",
            )
        } else if controllers.split(',').any(|c| c == "memory") {
            (
                "/sys/fs/cgroup/memory",
                "memory.limit_in_bytes",
                "memory.usage_in_bytes",
                "total_inactive_file",
            )
        } else {
            continue;
        };
        // The cgroup's own directory, then each parent up to the mount's root (a container
        // often sees only the root, with its own limit there).
        let mut dir = path.trim_end_matches('/').to_string();
        loop {
            let limit = read(&format!("{root}{dir}/{limit_file}"))
                .and_then(|s| s.trim().parse::<u64>().ok())
                .filter(|&l| l < 1 << 60);
            // Usage counts the page cache, which the kernel gives back under pressure (a build
            // that just read gigabytes of scenes would otherwise look out of memory): less the
            // inactive file pages, as container runtimes count a working set.
            let cache = read(&format!("{root}{dir}/memory.stat"))
                .and_then(|stat| {
                    stat.lines().find_map(|l| {
                        let (k, v) = l.split_once(' ')?;
                        (k == cache_key).then(|| v.trim().parse::<u64>().ok())?
                    })
                })
                .unwrap_or(0);
            let usage = read(&format!("{root}{dir}/{usage_file}"))
                .and_then(|s| s.trim().parse::<u64>().ok())
                .map(|u| u.saturating_sub(cache));
            if let (Some(l), Some(u)) = (limit, usage) {
                let room = l.saturating_sub(u);
                least = Some(least.map_or(room, |m| m.min(room)));
            }
            match dir.rfind('/') {
                Some(k) => dir.truncate(k),
                None => break,
            }
        }
    }
    least
}

/// Refuses a film that cannot fit in the memory left: the render would be killed near its end
/// and its image lost, instead of failing at once.
pub fn check_film_memory(width: u32, height: u32) -> Result<()> {
    let need = render_bytes(width, height);
    match available_memory() {
        Some(avail) if need > avail => Err(Error::Other(format!(
            "a {width}x{height} film needs about {:.1} GiB and {:.1} GiB of memory is available: \
             render smaller (--width, --height)",
            need as f64 / (1u64 << 30) as f64,
            avail as f64 / (1u64 << 30) as f64
        ))),
        _ => Ok(()),
    }
}

/// Writes linear RGB `pixels` to `path`; the extension picks the format.
///
/// The image goes to a hidden file beside `path` (`.NAME.part.EXT`) that is renamed over `path`
/// once whole: a write that fails (a full disk) leaves the previous image standing, never a
/// truncated one, and the hidden file is removed. The new file takes the old one's permissions.
/// Written in place instead: paths that are not plain files (a symlink, `/dev/stdout`, a pipe),
/// files with other hard links (they would keep the old image), and where the hidden file
/// cannot be made (a name at the length limit) or renamed (a bind-mounted single file); if that
/// write fails too, the whole image stays in the hidden file, which the error names.
pub fn write_image(path: &Path, width: u32, height: u32, pixels: &[Rgb]) -> Result<()> {
    let ext = output_extension(path);
    let io = |msg: String| Error::ImageWrite {
        path: path.into(),
        msg,
    };
    let in_place = |why: &str| {
        encode_to_file(path, &ext, width, height, pixels)
            .map(|_| ())
            .map_err(|e| io(format!("{e}{why}")))
    };
    let old = std::fs::symlink_metadata(path).ok();
    #[cfg(unix)]
    let linked = old.as_ref().is_some_and(|m| {
        use std::os::unix::fs::MetadataExt;
        m.nlink() > 1
    });
    #[cfg(not(unix))]
    let linked = false;
    if old.as_ref().is_some_and(|m| !m.is_file()) || linked {
        return in_place("");
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let part = path.with_file_name(format!(".{name}.part.{ext}"));
    let file = match encode_to_file(&part, &ext, width, height, pixels) {
        Ok(file) => file,
        Err(e) if !part.exists() => {
            // Not made at all: nothing stands in the way of writing in place.
            return in_place(&format!(
                " (and a temporary file beside it could not be made: {e})"
            ));
        }
        Err(e) => {
            let _ = std::fs::remove_file(&part);
            return Err(io(e));
        }
    };
    if let Some(m) = &old {
        let _ = file.set_permissions(m.permissions());
    }
    drop(file);
    if std::fs::rename(&part, path).is_err() {
        return match in_place("") {
            Ok(()) => {
                let _ = std::fs::remove_file(&part);
                Ok(())
            }
            Err(e) => Err(io(format!(
                "{e}; the whole image is in '{}'",
                part.display()
            ))),
        };
    }
    Ok(())
}

/// Creates `path` and writes the image into it in the format of extension `ext`.
fn encode_to_file(
    path: &Path,
    ext: &str,
    width: u32,
    height: u32,
    pixels: &[Rgb],
) -> std::result::Result<std::fs::File, String> {
    let file = std::fs::File::create(path).map_err(|e| e.to_string())?;
    // Our own buffer, flushed and synced with its errors checked: the encoders' `save` drops the
    // error of a small image's only flush (a full disk gave exit 0 and no image), and a quota or
    // NFS may report it at the sync.
    let mut out = std::io::BufWriter::new(file);
    encode_image(ext, width, height, pixels, &mut out)?;
    let file = out.into_inner().map_err(|e| e.error().to_string())?;
    if file.metadata().is_ok_and(|m| m.is_file()) {
        file.sync_all().map_err(|e| e.to_string())?;
    }
    Ok(file)
}

/// Writes `pixels` to `out` in the format of extension `ext`.
fn encode_image<W: std::io::Write + std::io::Seek>(
    ext: &str,
    width: u32,
    height: u32,
    pixels: &[Rgb],
    out: &mut W,
) -> std::result::Result<(), String> {
    match ext {
        "exr" => {
            use exr::prelude::*;
            let channels = SpecificChannels::rgb(|Vec2(x, y): Vec2<usize>| {
                let c = pixels[y * width as usize + x];
                (c.x, c.y, c.z)
            });
            // Tiles in increasing order: the default leaves the order to the parallel
            // compressor's finishing order, so the same pixels made different files.
            let encoding = Encoding {
                line_order: LineOrder::Increasing,
                ..Encoding::FAST_LOSSLESS
            };
            Image::from_encoded_channels((width as usize, height as usize), encoding, channels)
                .write()
                .to_buffered(&mut *out)
                .map_err(|e| e.to_string())?;
        }
        "png" | "jpg" | "jpeg" | "tga" | "tif" | "tiff" => {
            let mut buf = image::RgbImage::new(width, height);
            for (i, p) in buf.pixels_mut().enumerate() {
                let c = pixels[i];
                let q = |v: f32| (linear_to_srgb(v.clamp(0.0, 1.0)) * 255.0 + 0.5) as u8;
                *p = image::Rgb([q(c.x), q(c.y), q(c.z)]);
            }
            let format = image::ImageFormat::from_extension(ext).ok_or("no encoder")?;
            buf.write_to(&mut *out, format).map_err(|e| e.to_string())?;
        }
        "hdr" => {
            let mut buf = image::Rgb32FImage::new(width, height);
            for (i, p) in buf.pixels_mut().enumerate() {
                let c = pixels[i].max(Rgb::ZERO);
                *p = image::Rgb([c.x, c.y, c.z]);
            }
            image::DynamicImage::ImageRgb32F(buf)
                .write_to(&mut *out, image::ImageFormat::Hdr)
                .map_err(|e| e.to_string())?;
        }
        _ => {
            return Err(format!(
                "unknown output format '.{ext}' (use .exr, .png or .hdr)"
            ));
        }
    }
    out.flush().map_err(|e| e.to_string())
}

/// Reads an image as linear RGB (EXR/HDR as stored, 8-bit formats decoded from sRGB).
pub fn read_image(path: &Path) -> Result<(u32, u32, Vec<Rgb>)> {
    let img = crate::texture::Image::load(path, crate::texture::ColorSpace::Srgb)?;
    Ok((img.width as u32, img.height as u32, img.rgb))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn frame_paths_number_the_last_run_of_hashes() {
        let f = |t: &str, n| frame_path(Path::new(t), n).to_string_lossy().into_owned();
        assert_eq!(f("out/walk_####.png", 42), "out/walk_0042.png");
        assert_eq!(f("a#b_##.exr", 7), "a#b_07.exr");
        assert_eq!(f("f_#.exr", 123), "f_123.exr");
        assert_eq!(f("shot.exr", 3), "shot_0003.exr");
        assert_eq!(f("dir.v2/shot", 3), "dir.v2/shot_0003");
    }
    #[test]
    fn filters_are_normalised_per_pixel() {
        for f in [Filter::Box, Filter::Tent, Filter::Gaussian { stddev: 0.5 }] {
            let mut t = FilmTile::new(0, 0, 4, 4, &f);
            let mut rng = crate::sampling::Pcg32::new(1, 1);
            for _ in 0..4000 {
                let p = rng.next_2d() * 4.0;
                t.add(p, Rgb::splat(2.0), &f);
            }
            let mut film = Film::new(4, 4, f);
            film.merge(&t);
            for c in film.pixels() {
                assert!((c - Rgb::splat(2.0)).abs().max_element() < 1e-4);
            }
        }
    }

    #[test]
    fn cgroup_headroom_takes_the_tightest_limit_of_v1_and_v2() {
        let files = |entries: &'static [(&'static str, &'static str)]| {
            move |p: &str| {
                entries
                    .iter()
                    .find(|(k, _)| *k == p)
                    .map(|(_, v)| v.to_string())
            }
        };
        // v2, a limit on the parent only; the own cgroup says "max".
        let v2 = files(&[
            ("/proc/self/cgroup", "0::/a/b\n"),
            ("/sys/fs/cgroup/a/b/memory.max", "max\n"),
            ("/sys/fs/cgroup/a/b/memory.current", "100\n"),
            ("/sys/fs/cgroup/a/memory.max", "1000\n"),
            ("/sys/fs/cgroup/a/memory.current", "400\n"),
            (
                "/sys/fs/cgroup/a/memory.stat",
                "anon 200\ninactive_file 150\nactive_file 50\n",
            ),
        ]);
        // 1000 − (400 − 150 reclaimable page cache).
        assert_eq!(cgroup_headroom(&v2), Some(750));
        // v1 inside a container: the memory controller's root holds the limit.
        let v1 = files(&[
            ("/proc/self/cgroup", "4:memory:/x\n3:cpu:/\n0::/\n"),
            ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "5000"),
            ("/sys/fs/cgroup/memory/memory.usage_in_bytes", "1500"),
            (
                "/sys/fs/cgroup/memory/x/memory.limit_in_bytes",
                "9223372036854771712",
            ),
            ("/sys/fs/cgroup/memory/x/memory.usage_in_bytes", "1500"),
        ]);
        assert_eq!(cgroup_headroom(&v1), Some(3500));
        // No limit anywhere, or nothing to read.
        let none = files(&[
            ("/proc/self/cgroup", "0::/\n"),
            ("/sys/fs/cgroup/memory.max", "max"),
        ]);
        assert_eq!(cgroup_headroom(&none), None);
        assert_eq!(cgroup_headroom(&files(&[])), None);
    }

    #[test]
    fn an_address_space_limit_leaves_what_the_process_has_not_mapped() {
        let read = |limit: &'static str| {
            move |p: &str| match p {
                "/proc/self/limits" => Some(format!(
                    "Limit                     Soft Limit           Hard Limit           Units\n\
                     Max stack size            8388608              unlimited            bytes\n\
                     Max address space         {limit}           unlimited            bytes\n"
                )),
                "/proc/self/status" => Some("Name:\tmicrorender\nVmSize:\t  1000 kB\n".into()),
                _ => None,
            }
        };
        assert_eq!(
            address_space_headroom(&read("4096000000")),
            Some(4_096_000_000 - 1_024_000)
        );
        assert_eq!(address_space_headroom(&read("unlimited")), None);
        assert_eq!(address_space_headroom(&|_: &str| None), None);
    }

    /// A write that fails at the end (a full disk) is an error for every format, small images
    /// included: the encoders' own buffered writers dropped the last flush's error.
    #[test]
    fn a_failed_write_is_an_error() {
        if !Path::new("/dev/full").exists() {
            return;
        }
        let px = vec![Rgb::splat(0.5); 16 * 16];
        for ext in ["png", "hdr", "exr", "jpg"] {
            let dir = std::env::temp_dir().join(format!("mr-full-{}-{ext}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let link = dir.join(format!("full.{ext}"));
            let _ = std::fs::remove_file(&link);
            std::os::unix::fs::symlink("/dev/full", &link).unwrap();
            let err = write_image(&link, 16, 16, &px).expect_err(ext).to_string();
            assert!(
                err.contains("full.") && err.contains("space"),
                "{ext}: {err}"
            );
            let ok = dir.join(format!("ok.{ext}"));
            write_image(&ok, 16, 16, &px).unwrap();
            assert!(std::fs::metadata(&ok).unwrap().len() > 0);
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    /// An empty directory of this process's for test `name`.
    fn fresh_dir(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("mr-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// The same pixels make the same file: the EXR encoder compresses tiles in parallel, and
    /// its default order put them in the file as they finished (a render's image differed from
    /// its rerun's byte for byte in 3 of 8 runs at 96×96, pixels the same).
    #[test]
    fn the_same_pixels_make_the_same_exr_file() {
        let dir = fresh_dir("exr-order");
        let (w, h) = (512u32, 256u32);
        let mut rng = crate::sampling::Pcg32::new(7, 1);
        let px: Vec<Rgb> = (0..w * h)
            .map(|_| Rgb::new(rng.next_f32(), rng.next_f32(), rng.next_f32()))
            .collect();
        let first = dir.join("a.exr");
        write_image(&first, w, h, &px).unwrap();
        // The order is in the header; the rewrites below show it only when the compressor's
        // threads happen to finish out of order.
        let meta = exr::meta::MetaData::read_from_file(&first, false).unwrap();
        assert_eq!(
            meta.headers[0].line_order,
            exr::meta::attribute::LineOrder::Increasing
        );
        let want = std::fs::read(&first).unwrap();
        for k in 0..6 {
            let again = dir.join(format!("b{k}.exr"));
            write_image(&again, w, h, &px).unwrap();
            assert!(std::fs::read(&again).unwrap() == want, "write {k} differs");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A replaced image keeps its file's permissions, and one with a second hard link is written
    /// in place, so that both names show the new image.
    #[cfg(unix)]
    #[test]
    fn a_replaced_image_keeps_its_permissions_and_hard_links() {
        use std::os::unix::fs::PermissionsExt;
        let dir = fresh_dir("replace");
        let out = dir.join("private.png");
        write_image(&out, 4, 4, &[Rgb::ZERO; 16]).unwrap();
        std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o600)).unwrap();
        write_image(&out, 4, 4, &[Rgb::ONE; 16]).unwrap();
        let mode = std::fs::metadata(&out).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        let link = dir.join("link.png");
        std::fs::hard_link(&out, &link).unwrap();
        write_image(&out, 4, 4, &[Rgb::splat(0.5); 16]).unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&link).unwrap());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Output paths that could not take the image are refused before any work, each saying why.
    #[test]
    fn output_paths_that_cannot_take_an_image_are_refused() {
        let dir = fresh_dir("outpath");
        std::fs::create_dir_all(dir.join("d.png")).unwrap();
        std::fs::write(dir.join("plain"), b"").unwrap();
        let d = dir.display();
        for (path, why) in [
            (format!("{d}/noext"), "no extension"),
            (format!("{d}/x.bmp"), "unknown output format '.bmp'"),
            (format!("{d}/d.png"), "is a directory"),
            // `Path` drops the slash; the file system would not, after the whole render.
            (format!("{d}/out.png/"), "ends with a path separator"),
            (format!("{d}/plain/x.png"), "is a file, not a directory"),
            (format!("{d}/missing/x.png"), "does not exist"),
        ] {
            let e = check_output_path(Path::new(&path)).unwrap_err().to_string();
            assert!(e.contains(why), "{path}: {e}");
        }
        check_output_path(&dir.join("ok.exr")).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A write that fails leaves the previous image whole (it was a truncated file before),
    /// names the image, not its hidden temporary file, and leaves no temporary file behind.
    #[test]
    fn a_failed_write_keeps_the_previous_image() {
        let dir = fresh_dir("atomic");
        let out = dir.join("frame.png");
        let grey = vec![Rgb::splat(0.5); 8 * 8];
        write_image(&out, 8, 8, &grey).unwrap();
        let before = std::fs::read(&out).unwrap();
        // The temporary file's place taken by a directory: the write cannot begin.
        let part = dir.join(".frame.png.part.png");
        std::fs::create_dir(&part).unwrap();
        let err = write_image(&out, 8, 8, &vec![Rgb::ONE; 64])
            .unwrap_err()
            .to_string();
        assert!(err.contains("frame.png: cannot write image"), "{err}");
        assert_eq!(std::fs::read(&out).unwrap(), before);
        std::fs::remove_dir(&part).unwrap();
        write_image(&out, 8, 8, &vec![Rgb::ONE; 64]).unwrap();
        assert_ne!(std::fs::read(&out).unwrap(), before);
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
        assert_eq!(names.len(), 1, "only the image: {names:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
