//! The environment's one source of randomness: PCG-64 with explicit, portable sampling.
//!
//! Sampling is written out here (not taken from `rand`'s distributions) so that a seed gives
//! the same episode on every platform and every future version of the dependencies.

use rand_core::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// A seeded, portable random stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EnvRng(Pcg64);

impl EnvRng {
    /// A stream from a 64-bit seed.
    pub fn seed(seed: u64) -> Self {
        Self(Pcg64::seed_from_u64(seed))
    }

    /// Uniform in `[0, 1)` with 24 bits of resolution.
    pub fn unit_f32(&mut self) -> f32 {
        (self.0.next_u32() >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit_f32()
    }

    /// Uniform integer in `0..n` (unbiased, by rejection). `n` must be positive.
    pub fn below(&mut self, n: usize) -> usize {
        debug_assert!(n > 0);
        let n = n as u64;
        let zone = u64::MAX - (u64::MAX % n);
        loop {
            let v = self.0.next_u64();
            if v < zone {
                return (v % n) as usize;
            }
        }
    }

    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }

    /// A fresh 64-bit value, e.g. to seed a child stream.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_ranges_hold() {
        let (mut a, mut b) = (EnvRng::seed(7), EnvRng::seed(7));
        for _ in 0..1000 {
            let x = a.uniform(-0.1, 0.5);
            assert_eq!(x.to_bits(), b.uniform(-0.1, 0.5).to_bits());
            assert!((-0.1..0.5).contains(&x));
            let k = a.below(4);
            assert_eq!(k, b.below(4));
            assert!(k < 4);
        }
        assert_ne!(EnvRng::seed(7).next_u64(), EnvRng::seed(8).next_u64());
    }

    #[test]
    fn shuffle_is_a_permutation_and_covers_all_orders() {
        let mut rng = EnvRng::seed(1);
        let mut seen = std::collections::HashSet::new();
        for _ in 0..200 {
            let mut v = [0, 1, 2];
            rng.shuffle(&mut v);
            let mut s = v;
            s.sort();
            assert_eq!(s, [0, 1, 2]);
            seen.insert(v);
        }
        assert_eq!(seen.len(), 6);
    }
}
