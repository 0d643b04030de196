//! Modelled camera latency: uniform in a range, from a small seeded PRNG (SplitMix64), so the
//! same seed gives the same latencies on every machine.

/// Deterministic uniform latency sampler.
#[derive(Debug, Clone)]
pub struct LatencyModel {
    min_ns: u64,
    span_ns: u64,
    state: u64,
}

impl LatencyModel {
    /// Latencies uniform in `[min_s, max_s]` seconds (validated by
    /// [`crate::CameraConfig::validate`]; out-of-range input is clamped to `0 <= min <= max`).
    pub fn new(min_s: f64, max_s: f64, seed: u64) -> Self {
        let to_ns = |s: f64| {
            if s.is_finite() && s > 0.0 {
                (s * 1e9).round() as u64
            } else {
                0
            }
        };
        let min_ns = to_ns(min_s);
        let max_ns = to_ns(max_s).max(min_ns);
        Self {
            min_ns,
            span_ns: max_ns - min_ns,
            state: seed ^ 0x6a09_e667_f3bc_c909,
        }
    }

    fn next_u64(&mut self) -> u64 {
        // SplitMix64 (Steele, Lea, Flood 2014).
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Next latency, ns, in `[min, max]`.
    pub fn sample_ns(&mut self) -> u64 {
        if self.span_ns == 0 {
            return self.min_ns;
        }
        // Multiply-shift maps 64 random bits onto [0, span] without modulo bias worth noting.
        let r = ((self.next_u64() as u128 * (self.span_ns as u128 + 1)) >> 64) as u64;
        self.min_ns + r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn degenerate_range_is_constant() {
        let mut l = LatencyModel::new(0.05, 0.05, 1);
        assert!((0..10).all(|_| l.sample_ns() == 50_000_000));
    }
}
