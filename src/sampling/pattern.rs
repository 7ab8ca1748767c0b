//! Sample patterns over a grid of cells: one sample per cell, placed so that the fine columns and
//! rows (n² of each for an n×n grid) hold one sample each as well (multi-jittering). A micro-buffer
//! puts one sample in each pixel; with a single offset shared by all pixels its samples would line
//! up in n rows and n columns, and measured against a converged gather its 64 directions (R = 8,
//! Sponza) were as noisy as 32 rays of the ray-traced gather.

use glam::Vec2;

/// Element `i` of a seeded pseudo-random permutation of `0..len`, without tables (`i < len`): a
/// bijection of the smallest power-of-two range holding `len` values, applied until the value
/// lands inside `0..len` (walking the bijection's cycle keeps it one on `0..len`).
pub fn permute(i: u32, len: u32, seed: u32) -> u32 {
    if len <= 1 {
        return 0;
    }
    let mask = u32::MAX >> (len - 1).leading_zeros();
    let mut x = i;
    loop {
        x = scramble(x, mask, seed);
        if x < len {
            return x;
        }
    }
}

/// A bijection of `0..=mask` (`mask` = 2^k − 1) picked by `seed`: every step is one (xor with a
/// constant, multiplication by an odd number or addition modulo 2^k, xor with its own right shift).
#[inline]
fn scramble(mut x: u32, mask: u32, seed: u32) -> u32 {
    x ^= seed & mask;
    x = x.wrapping_mul(0x2545_f491) & mask;
    x ^= x >> 1;
    x = x.wrapping_add(seed >> 8) & mask;
    x = x.wrapping_mul((seed >> 15) | 1) & mask;
    x ^= x >> 2;
    x ^= (seed >> 21) & mask;
    x = x.wrapping_mul(0x9e37_79b9) & mask;
    x ^= x >> 3;
    x
}

/// Seeds of the two permutations (sub-columns along rows, sub-rows along columns).
#[inline]
pub fn pattern_seeds(seed: u32) -> (u32, u32) {
    (seed, seed.rotate_left(16) ^ 0x68e3_1da5)
}

/// Sample of cell (i, j) of an n×n grid over the unit square: inside the cell, in sub-column
/// `permute(j)` and sub-row `permute(i)` of its own n×n sub-grid, offset there by `jitter` ∈ [0,1)².
/// Each of the n² thin columns and thin rows of the square then holds exactly one sample.
pub fn multi_jittered(i: u32, j: u32, n: u32, seed: u32, jitter: Vec2) -> Vec2 {
    let (sx, sy) = pattern_seeds(seed);
    multi_jittered_at(i, j, n, permute(j, n, sx), permute(i, n, sy), jitter)
}

/// [`multi_jittered`] given the cell's sub-column and sub-row (the OpenCL kernel tabulates the
/// permutations once per buffer: it recomputes pixel samples where it needs them).
#[inline]
pub fn multi_jittered_at(i: u32, j: u32, n: u32, sub_col: u32, sub_row: u32, jitter: Vec2) -> Vec2 {
    let nn = (n * n) as f32;
    // One division each (the OpenCL twin computes the same).
    Vec2::new(
        ((i * n + sub_col) as f32 + jitter.x) / nn,
        ((j * n + sub_row) as f32 + jitter.y) / nn,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permute_is_a_permutation() {
        for len in 1..=70u32 {
            for seed in [0u32, 1, 0xdead_beef, 0x8000_0000, 12345] {
                let mut seen = vec![false; len as usize];
                for i in 0..len {
                    let p = permute(i, len, seed);
                    assert!(p < len && !seen[p as usize], "len {len} seed {seed}");
                    seen[p as usize] = true;
                }
            }
        }
    }

    #[test]
    fn permutations_differ_between_seeds() {
        // Not a fixed shuffle: over many seeds each element goes to many places.
        let len = 16;
        let mut places = vec![std::collections::HashSet::new(); len as usize];
        for seed in 0..200u32 {
            let seed = seed.wrapping_mul(0x9e37_79b9);
            for i in 0..len {
                places[i as usize].insert(permute(i, len, seed));
            }
        }
        assert!(places.iter().all(|p| p.len() >= 12), "{places:?}");
    }

    #[test]
    fn one_sample_per_cell_and_per_thin_column_and_row() {
        for n in [1u32, 5, 8, 12, 16, 24] {
            for (seed, jitter) in [
                (0u32, Vec2::ZERO),
                (77, Vec2::new(0.3, 0.9)),
                (u32::MAX, Vec2::splat(0.999)),
            ] {
                let nn = (n * n) as usize;
                let (mut cols, mut rows) = (vec![0; nn], vec![0; nn]);
                for j in 0..n {
                    for i in 0..n {
                        let s = multi_jittered(i, j, n, seed, jitter);
                        assert!(s.x >= 0.0 && s.x < 1.0 && s.y >= 0.0 && s.y < 1.0);
                        assert_eq!(((s.x * n as f32) as u32, (s.y * n as f32) as u32), (i, j));
                        cols[(s.x * nn as f32) as usize] += 1;
                        rows[(s.y * nn as f32) as usize] += 1;
                    }
                }
                assert!(
                    cols.iter().chain(&rows).all(|&c| c == 1),
                    "n {n} seed {seed}"
                );
            }
        }
    }
}
