//! The one seeded PRNG of doggy-rt: SplitMix64 (Steele, Lea, Flood 2014) — tiny, fast, and the
//! same sequence on every platform, so that a seed names a scenario, a sensor-noise stream,
//! an eval layout or a training run everywhere. Not for cryptography.
//!
//! ```
//! use doggy_rng::SplitMix64;
//! let mut a = SplitMix64::new(7);
//! let mut b = SplitMix64::new(7);
//! let x = a.range(-1.0, 1.0);
//! assert!((-1.0..1.0).contains(&x));
//! assert_eq!(x, b.range(-1.0, 1.0));
//! ```

/// The golden-ratio increment of SplitMix64; also a good odd constant to mix seeds with.
pub const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64. See the crate docs.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GOLDEN_GAMMA);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1), 53 bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [0, 1), 24 bits.
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// Uniform integer in [0, n] (n + 1 values), by multiply-shift (bias ≤ n / 2⁶⁴).
    pub fn up_to(&mut self, n: u64) -> u64 {
        ((self.next_u64() as u128 * (n as u128 + 1)) >> 64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_reference_sequence() {
        // The first outputs of the reference implementation (Vigna's splitmix64.c) seeded 0 —
        // a changed constant would change every scenario and every trained policy's data.
        let mut r = SplitMix64::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(r.next_u64(), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn draws_stay_in_their_ranges_and_cover_them() {
        let mut r = SplitMix64::new(42);
        let mut seen = [false; 4];
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for _ in 0..10_000 {
            let x = r.range(-2.0, 3.0);
            assert!((-2.0..3.0).contains(&x));
            lo = lo.min(x);
            hi = hi.max(x);
            let k = r.up_to(3);
            assert!(k <= 3);
            seen[k as usize] = true;
            let f = r.next_f32();
            assert!((0.0..1.0).contains(&f));
        }
        assert!(seen.iter().all(|s| *s), "every value of 0..=3 drawn");
        assert!(
            lo < -1.99 && hi > 2.99,
            "the whole range is reached: {lo}..{hi}"
        );
    }
}
