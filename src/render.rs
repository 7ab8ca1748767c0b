//! The tile driver: splits the film into tiles, renders them in parallel with rayon, merges them in
//! tile order (so the image does not depend on the thread count), reports progress and stops
//! cleanly when cancelled, keeping what was finished.

use crate::film::{Film, FilmTile};
use crate::math::{Rgb, Vec2};
use crate::sampling::{Pcg32, sample_seed};
use crate::scene::Filter;
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

pub const TILE: u32 = 16;
/// Tiles rendered between merges into the film (a few per thread on any machine).
pub const MERGE_SLICE_TILES: usize = 1024;

/// Set (e.g. by a Ctrl-C handler) to stop rendering after the tiles in flight.
pub static CANCEL: AtomicBool = AtomicBool::new(false);

pub fn cancelled() -> bool {
    CANCEL.load(Ordering::Relaxed)
}

/// Progress reporting: a bar on a terminal, a line per 10% otherwise, nothing when quiet.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    total: u64,
    done: AtomicUsize,
    label: String,
    plain: bool,
}

impl Progress {
    pub fn new(label: &str, total: u64, quiet: bool) -> Self {
        use std::io::IsTerminal;
        let tty = std::io::stderr().is_terminal();
        let bar = (!quiet && tty).then(|| {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{msg:>12} [{bar:40}] {pos}/{len} {elapsed_precise} eta {eta}",
                )
                .unwrap()
                .progress_chars("=> "),
            );
            b.set_message(label.to_string());
            b
        });
        Progress {
            bar,
            total: total.max(1),
            done: AtomicUsize::new(0),
            label: label.into(),
            plain: !quiet && !tty,
        }
    }
    pub fn inc(&self, n: u64) {
        let before = self.done.fetch_add(n as usize, Ordering::Relaxed) as u64;
        if let Some(b) = &self.bar {
            b.inc(n);
        } else if self.plain {
            let (a, b) = (before * 10 / self.total, (before + n) * 10 / self.total);
            if b > a {
                eprintln!("{}: {}%", self.label, (b * 10).min(100));
            }
        }
    }
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct TileRect {
    pub index: usize,
    pub x0: u32,
    pub y0: u32,
    pub w: u32,
    pub h: u32,
}

pub fn tiles(width: u32, height: u32) -> Vec<TileRect> {
    let mut v = vec![];
    for ty in (0..height).step_by(TILE as usize) {
        for tx in (0..width).step_by(TILE as usize) {
            v.push(TileRect {
                index: v.len(),
                x0: tx,
                y0: ty,
                w: TILE.min(width - tx),
                h: TILE.min(height - ty),
            });
        }
    }
    v
}

pub struct RenderOutput {
    pub film: Film,
    pub tiles_done: usize,
    pub tiles_total: usize,
    pub seconds: f64,
    pub samples: u64,
}

impl RenderOutput {
    pub fn complete(&self) -> bool {
        self.tiles_done == self.tiles_total
    }
}

/// The per-pixel generator for `seed`: pixel `(x, y)` draws all its samples from one stream.
pub fn pixel_rng(seed: u64, width: u32, x: u32, y: u32) -> Pcg32 {
    sample_seed(seed, y as u64 * width as u64 + x as u64)
}

/// Renders `spp` samples per pixel; `estimate(film_pos, rng)` returns one radiance sample.
pub fn render<F>(
    width: u32,
    height: u32,
    filter: Filter,
    spp: u32,
    seed: u64,
    quiet: bool,
    estimate: F,
) -> RenderOutput
where
    F: Fn(Vec2, &mut Pcg32) -> Rgb + Sync,
{
    let start = Instant::now();
    let rects = tiles(width, height);
    let progress = Progress::new("render", rects.len() as u64, quiet);
    let mut film = Film::new(width, height, filter);
    let mut n = 0;
    // Tiles are merged a slice at a time, in tile order (the image does not depend on the thread
    // count), so that a large film is not held twice over as tiles.
    for slice in rects.chunks(MERGE_SLICE_TILES) {
        let done: Vec<Option<FilmTile>> = slice
            .par_iter()
            .map(|r| {
                if cancelled() {
                    return None;
                }
                let mut tile =
                    FilmTile::new(r.x0 as i32, r.y0 as i32, r.w as i32, r.h as i32, &filter);
                for y in r.y0..r.y0 + r.h {
                    for x in r.x0..r.x0 + r.w {
                        let mut rng = pixel_rng(seed, width, x, y);
                        for _ in 0..spp {
                            let p = Vec2::new(x as f32, y as f32) + rng.next_2d();
                            let l = estimate(p, &mut rng);
                            tile.add(p, l, &filter);
                        }
                    }
                }
                progress.inc(1);
                Some(tile)
            })
            .collect();
        for t in done.iter().flatten() {
            film.merge(t);
            n += 1;
        }
        if cancelled() {
            break;
        }
    }
    progress.finish();
    let samples = n as u64 * (TILE * TILE) as u64 * spp as u64;
    RenderOutput {
        film,
        tiles_done: n,
        tiles_total: rects.len(),
        seconds: start.elapsed().as_secs_f64(),
        samples,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A film of more tiles than one merge slice holds comes out as merging every tile at the
    /// end, in tile order, made it: bit for bit, none lost or doubled.
    #[test]
    fn slices_merge_as_one_pass_would() {
        let (w, h, spp, seed) = (800u32, 720u32, 2u32, 7u64);
        let rects = tiles(w, h);
        assert!(rects.len() > 2 * MERGE_SLICE_TILES);
        let estimate = |p: Vec2, rng: &mut Pcg32| Rgb::new(p.x, p.y, rng.next_f32());
        let out = render(w, h, Filter::Tent, spp, seed, true, estimate);
        assert!(out.complete());
        let mut film = Film::new(w, h, Filter::Tent);
        for r in &rects {
            let mut tile = FilmTile::new(
                r.x0 as i32,
                r.y0 as i32,
                r.w as i32,
                r.h as i32,
                &Filter::Tent,
            );
            for y in r.y0..r.y0 + r.h {
                for x in r.x0..r.x0 + r.w {
                    let mut rng = pixel_rng(seed, w, x, y);
                    for _ in 0..spp {
                        let p = Vec2::new(x as f32, y as f32) + rng.next_2d();
                        let l = estimate(p, &mut rng);
                        tile.add(p, l, &Filter::Tent);
                    }
                }
            }
            film.merge(&tile);
        }
        assert!(out.film.pixels() == film.pixels());
    }
}
