//! Image comparison metrics used by tests, benchmarks and `microrender compare`.

use crate::math::{Rgb, luminance};

#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Metrics {
    /// mean over pixels and channels of (t − r)² / (r² + 1e-2)
    pub relmse: f64,
    pub rmse: f64,
    pub mae: f64,
    /// mean(test) / mean(reference), per channel averaged; NaN for a black reference
    pub mean_ratio: f64,
    pub non_finite: usize,
}

pub fn metrics(reference: &[Rgb], test: &[Rgb]) -> Metrics {
    assert_eq!(reference.len(), test.len());
    let (mut rel, mut se, mut ae, mut sr, mut st) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut bad = 0;
    for (r, t) in reference.iter().zip(test) {
        for c in 0..3 {
            let rv = r[c] as f64;
            let mut tv = t[c] as f64;
            if !tv.is_finite() {
                bad += 1;
                tv = 0.0;
            }
            let d = tv - rv;
            rel += d * d / (rv * rv + 1e-2);
            se += d * d;
            ae += d.abs();
            sr += rv;
            st += tv;
        }
    }
    let n = (reference.len() * 3).max(1) as f64;
    Metrics {
        relmse: rel / n,
        rmse: (se / n).sqrt(),
        mae: ae / n,
        mean_ratio: if sr > 0.0 { st / sr } else { f64::NAN },
        non_finite: bad,
    }
}

/// Relative MSE restricted to pixels where `mask` is true.
pub fn relmse_masked(reference: &[Rgb], test: &[Rgb], mask: &[bool]) -> f64 {
    let mut rel = 0.0f64;
    let mut n = 0usize;
    for ((r, t), &m) in reference.iter().zip(test).zip(mask) {
        if !m {
            continue;
        }
        for c in 0..3 {
            let d = (t[c] - r[c]) as f64;
            rel += d * d / ((r[c] as f64).powi(2) + 1e-2);
            n += 1;
        }
    }
    rel / n.max(1) as f64
}

/// ꟻLIP (Andersson et al., HPG 2020; HDR: Eurographics 2021) of a test image against its
/// reference: a per-pixel perceptual error in [0, 1] and its mean.
pub struct Flip {
    pub mean: f32,
    /// Row-major, one value per pixel.
    pub map: Vec<f32>,
    /// HDR-FLIP's exposure sweep: first and last exposure (stops) and the number of exposures;
    /// `None` for LDR-FLIP.
    pub exposures: Option<(f32, f32, usize)>,
}

/// Viewing conditions of the FLIP paper's default: 0.7 m from a 0.7 m wide 3840-pixel display.
pub const FLIP_PIXELS_PER_DEGREE: f32 = nv_flip::DEFAULT_PIXELS_PER_DEGREE;

/// ACES fit as HDR-FLIP uses it: (a x² + b x + c) / (d x² + e x + f), with its 0.6 pre-exposure
/// folded in.
const ACES: [f32; 6] = [
    0.6 * 0.6 * 2.51,
    0.6 * 0.03,
    0.0,
    0.6 * 0.6 * 2.43,
    0.6 * 0.59,
    0.14,
];

fn aces(x: f32) -> f32 {
    let [a, b, c, d, e, f] = ACES;
    ((a * x + b) * x + c) / ((d * x + e) * x + f)
}

/// HDR-FLIP's exposure range for a reference: the first exposure maps its brightest pixel to a
/// tone-mapped 0.85, the last its median pixel. The number of exposures is one per stop, at least
/// two. An all-black reference gets the one exposure 0.
pub fn flip_exposures(reference: &[Rgb]) -> (f32, f32, usize) {
    // x where aces(x) = 0.85: the larger root of (a − t d) x² + (b − t e) x + (c − t f) = 0.
    let t = 0.85;
    let [a, b, c, d, e, f] = ACES;
    let (qa, qb, qc) = (a - t * d, b - t * e, c - t * f);
    let x_max = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
    let mut lum: Vec<f32> = reference
        .iter()
        .map(|&p| luminance(p))
        .filter(|y| y.is_finite())
        .collect();
    lum.sort_by(f32::total_cmp);
    let y_max = lum.last().copied().unwrap_or(0.0);
    if !(y_max > 0.0) {
        return (0.0, 0.0, 1);
    }
    let median = |v: &[f32]| 0.5 * (v[(v.len() / 2).saturating_sub(1)] + v[v.len() / 2]);
    let mut y_median = median(&lum);
    // A mostly black reference (FLIP's median would be 0, its sweep endless): the median of its
    // lit pixels.
    if !(y_median > 0.0) {
        let first_lit = lum.partition_point(|&y| !(y > 0.0));
        y_median = median(&lum[first_lit..]);
    }
    let start = (x_max / y_max).log2();
    let stop = (x_max / y_median).log2().min(start + MAX_FLIP_STOPS);
    let count = ((stop - start).ceil() as usize).max(2);
    (start, stop, count)
}

/// Longest HDR-FLIP sweep: 24 stops cover any rendered image's useful range; a reference whose
/// median lies deeper (a few lit pixels on black) would otherwise cost one exposure per stop.
pub const MAX_FLIP_STOPS: f32 = 24.0;

/// Exposures evaluated at once: each holds several float copies of the image (about 450 MB at
/// 4K), so a many-core machine must not run them all together.
const FLIP_EXPOSURES_AT_ONCE: usize = 4;

fn srgb8(c: Rgb, scale: f32, tone_map: bool) -> [u8; 3] {
    let q = |v: f32| {
        let v = if v.is_finite() { v * scale } else { 0.0 };
        let v = if tone_map { aces(v.max(0.0)) } else { v };
        (crate::film::linear_to_srgb(v.clamp(0.0, 1.0)) * 255.0 + 0.5) as u8
    };
    [q(c.x), q(c.y), q(c.z)]
}

fn flip_ldr_at(
    reference: &[Rgb],
    test: &[Rgb],
    w: u32,
    h: u32,
    scale: f32,
    tone_map: bool,
) -> Vec<f32> {
    let image = |img: &[Rgb]| {
        let bytes: Vec<u8> = img
            .iter()
            .flat_map(|&c| srgb8(c, scale, tone_map))
            .collect();
        nv_flip::FlipImageRgb8::with_data(w, h, &bytes)
    };
    nv_flip::flip(image(reference), image(test), FLIP_PIXELS_PER_DEGREE).to_vec()
}

/// LDR-FLIP for display images (`hdr` false: linear values in [0, 1], shown as sRGB), or HDR-FLIP
/// (`hdr` true): LDR-FLIP of ACES tone-mapped exposures across the reference's range, the
/// per-pixel maximum. Non-finite test pixels count as black, as in [`metrics`].
pub fn flip(reference: &[Rgb], test: &[Rgb], w: u32, h: u32, hdr: bool) -> Flip {
    assert_eq!(reference.len(), (w * h) as usize);
    assert_eq!(test.len(), reference.len());
    let (map, exposures) = if hdr {
        let (start, stop, count) = flip_exposures(reference);
        let step = if count > 1 {
            (stop - start) / (count - 1) as f32
        } else {
            0.0
        };
        use rayon::prelude::*;
        let mut map = vec![0.0f32; reference.len()];
        let exposures: Vec<usize> = (0..count).collect();
        for batch in exposures.chunks(FLIP_EXPOSURES_AT_ONCE) {
            let maps: Vec<Vec<f32>> = batch
                .par_iter()
                .map(|&i| {
                    let scale = (start + step * i as f32).exp2();
                    flip_ldr_at(reference, test, w, h, scale, true)
                })
                .collect();
            for m in maps {
                for (acc, x) in map.iter_mut().zip(m) {
                    *acc = acc.max(x);
                }
            }
        }
        (map, Some((start, stop, count)))
    } else {
        (flip_ldr_at(reference, test, w, h, 1.0, false), None)
    };
    let mean = (map.iter().map(|&x| x as f64).sum::<f64>() / map.len().max(1) as f64) as f32;
    Flip {
        mean,
        map,
        exposures,
    }
}

/// FLIP's magma colour map of an error map (black: no error, pale yellow: 1), in linear RGB.
pub fn flip_magma(map: &[f32], w: u32, h: u32) -> Vec<Rgb> {
    let bytes = nv_flip::FlipImageFloat::with_data(w, h, map)
        .apply_color_lut(&nv_flip::magma_lut())
        .to_vec();
    let lin = |b: u8| crate::texture::srgb_to_linear(b as f32 / 255.0);
    bytes
        .chunks_exact(3)
        .map(|c| Rgb::new(lin(c[0]), lin(c[1]), lin(c[2])))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn identical_images_have_zero_error() {
        let a = vec![Rgb::new(0.5, 1.0, 2.0); 10];
        let m = metrics(&a, &a);
        assert_eq!(m.relmse, 0.0);
        assert!((m.mean_ratio - 1.0).abs() < 1e-12);
        let b = vec![Rgb::new(0.6, 1.0, 2.0); 10];
        assert!(metrics(&a, &b).relmse > 0.0);
        // A black reference has no ratio (it read 0, as if the test were black).
        let black = vec![Rgb::ZERO; 10];
        assert!(metrics(&black, &a).mean_ratio.is_nan());
    }
}

#[cfg(test)]
mod flip_tests {
    use super::*;

    #[test]
    fn flip_exposure_range_follows_the_reference() {
        // aces(x_max) = 0.85 at exposure 0 for a pixel of luminance x_max.
        let (start, _, _) = flip_exposures(&[Rgb::splat(1.0)]);
        let x_max = start.exp2();
        assert!((aces(x_max) - 0.85).abs() < 1e-5, "{x_max}");
        // Brightest 8, median 1: three stops, four exposures.
        let mut img = vec![Rgb::splat(1.0); 9];
        img[0] = Rgb::splat(8.0);
        img[1] = Rgb::splat(0.5);
        let (start, stop, count) = flip_exposures(&img);
        assert!((stop - start - 3.0).abs() < 1e-5, "{start} {stop}");
        assert!((start - (x_max / 8.0).log2()).abs() < 1e-5);
        assert_eq!(count, 3);
        assert_eq!(flip_exposures(&[Rgb::ZERO; 4]), (0.0, 0.0, 1));
        // Mostly black: the median of the lit pixels (1 and 4 → 2.5), log2(4 / 2.5) below the top.
        let mut dark = vec![Rgb::ZERO; 10];
        dark[0] = Rgb::splat(1.0);
        dark[1] = Rgb::splat(4.0);
        let (start, stop, _) = flip_exposures(&dark);
        assert!(
            (stop - start - (4.0f32 / 2.5).log2()).abs() < 1e-5,
            "{start} {stop}"
        );
        // A median far below the top: the sweep stops at MAX_FLIP_STOPS.
        let mut deep = vec![Rgb::splat(1e-12); 10];
        deep[0] = Rgb::splat(1.0);
        let (start, stop, count) = flip_exposures(&deep);
        assert_eq!((stop - start, count), (MAX_FLIP_STOPS, 24));
    }

    /// A 64×48 HDR pair: a gradient with a bright window (reference) and the same with
    /// multiplicative noise and a missing highlight (test).
    fn hdr_pair() -> (Vec<Rgb>, Vec<Rgb>) {
        let (w, h) = (64u32, 48u32);
        let mut rng = crate::sampling::Pcg32::new(11, 3);
        let mut reference = Vec::new();
        let mut test = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
                let window = (0.6..0.8).contains(&u) && (0.1..0.4).contains(&v);
                let c = if window {
                    Rgb::new(12.0, 11.0, 9.0)
                } else {
                    Rgb::new(0.05 + 0.6 * u, 0.1 + 0.3 * v, 0.2 * u * v)
                };
                reference.push(c);
                let mut t = c * (0.7 + 0.6 * rng.next_f32());
                if window && x % 7 == 0 {
                    t = Rgb::splat(0.5);
                }
                test.push(t);
            }
        }
        (reference, test)
    }

    /// Against NVIDIA's own implementation: pip package flip-evaluator 1.7, `evaluate(ref, test,
    /// "HDR")` on these images (written as EXR when MICRORENDER_FLIP_PAIR names a folder) gave a
    /// mean of 0.128489 over 6 exposures from −2.385051 to +2.991408 stops. The exposure range
    /// matches; the mean is 1 % higher here, from the 8-bit quantisation of nv-flip's input.
    #[test]
    fn hdr_flip_matches_the_reference_implementation() {
        let (r, t) = hdr_pair();
        if let Ok(dir) = std::env::var("MICRORENDER_FLIP_PAIR") {
            let dir = std::path::Path::new(&dir);
            crate::film::write_image(&dir.join("flip-ref.exr"), 64, 48, &r).unwrap();
            crate::film::write_image(&dir.join("flip-test.exr"), 64, 48, &t).unwrap();
        }
        let f = flip(&r, &t, 64, 48, true);
        let (start, stop, n) = f.exposures.unwrap();
        assert_eq!(n, 6);
        assert!(
            (start + 2.385051).abs() < 1e-4 && (stop - 2.991408).abs() < 1e-4,
            "{start} {stop}"
        );
        assert!((f.mean / 0.128489 - 1.0).abs() < 0.02, "{}", f.mean);
    }

    #[test]
    fn flip_is_zero_for_equal_images_and_grows_with_the_difference() {
        let (w, h) = (32u32, 32u32);
        let reference: Vec<Rgb> = (0..w * h)
            .map(|i| Rgb::new((i % w) as f32 / w as f32, (i / w) as f32 / h as f32, 0.3))
            .collect();
        for hdr in [false, true] {
            assert_eq!(flip(&reference, &reference, w, h, hdr).mean, 0.0);
            let noisy = |amp: f32| -> Vec<Rgb> {
                let mut rng = crate::sampling::Pcg32::new(7, 1);
                reference
                    .iter()
                    .map(|&c| c * (1.0 + amp * (rng.next_f32() - 0.5)))
                    .collect()
            };
            let small = flip(&reference, &noisy(0.1), w, h, hdr).mean;
            let large = flip(&reference, &noisy(0.8), w, h, hdr).mean;
            assert!(
                0.0 < small && small < large && large < 1.0,
                "{hdr}: {small} {large}"
            );
        }
    }
}
