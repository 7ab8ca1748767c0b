/// PCG32 (O'Neill 2014): small state, good statistics, cheap to seed per pixel or per photon so that
/// results never depend on thread scheduling.
#[derive(Clone, Debug)]
pub struct Pcg32 {
    state: u64,
    inc: u64,
}

const MULT: u64 = 6364136223846793005;

impl Pcg32 {
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut r = Pcg32 {
            state: 0,
            inc: (stream << 1) | 1,
        };
        r.next_u32();
        r.state = r.state.wrapping_add(seed);
        r.next_u32();
        r
    }
    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        let old = self.state;
        self.state = old.wrapping_mul(MULT).wrapping_add(self.inc);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        let rot = (old >> 59) as u32;
        xorshifted.rotate_right(rot)
    }
    /// Uniform in [0, 1).
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        // 24 random mantissa bits: exactly representable, never 1.0.
        (self.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }
    pub fn next_2d(&mut self) -> glam::Vec2 {
        let a = self.next_f32();
        glam::Vec2::new(a, self.next_f32())
    }
}

/// SplitMix64 finaliser: decorrelates structured seeds (pixel indices, photon indices).
pub fn hash_u64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E3779B97F4A7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D049BB133111EB);
    x ^ (x >> 31)
}

/// The generator for sample `index` of an image-level `seed`: independent of thread order.
pub fn sample_seed(seed: u64, index: u64) -> Pcg32 {
    Pcg32::new(
        hash_u64(seed ^ hash_u64(index)),
        hash_u64(index.wrapping_add(seed.rotate_left(17))),
    )
}

const PRIMES: [u32; 16] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53];

/// Van der Corput radical inverse of `index` in the `dim`-th prime base (Halton sequence).
pub fn radical_inverse(dim: usize, mut index: u64) -> f32 {
    let base = PRIMES[dim % PRIMES.len()] as u64;
    let inv = 1.0 / base as f64;
    let mut f = inv;
    let mut r = 0.0f64;
    while index > 0 {
        r += (index % base) as f64 * f;
        index /= base;
        f *= inv;
    }
    (r as f32).min(1.0 - f32::EPSILON / 2.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn uniform_mean_and_range() {
        let mut r = Pcg32::new(1, 2);
        let n = 100_000;
        let mut s = 0.0f64;
        for _ in 0..n {
            let x = r.next_f32();
            assert!((0.0..1.0).contains(&x));
            s += x as f64;
        }
        assert!((s / n as f64 - 0.5).abs() < 0.005);
    }
    #[test]
    fn radical_inverse_base2() {
        assert_eq!(radical_inverse(0, 1), 0.5);
        assert_eq!(radical_inverse(0, 2), 0.25);
        assert_eq!(radical_inverse(0, 3), 0.75);
        assert!((radical_inverse(1, 1) - 1.0 / 3.0).abs() < 1e-6);
    }
}
