//! Trial layouts: the robot at the origin with a random heading, the ball hanging at a random
//! distance and bearing in front of it at the height under test.

use doggy_rng::SplitMix64;
use serde::{Deserialize, Serialize};

/// `[eval]` ranges of the random layout.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct LayoutConfig {
    /// Horizontal distance from the robot's start (base origin) to the ball, m.
    pub distance_m: [f64; 2],
    /// Bearing of the ball from the robot's heading, rad (+ left).
    pub bearing_rad: [f64; 2],
}

impl Default for LayoutConfig {
    fn default() -> Self {
        Self {
            distance_m: [0.8, 1.4],
            bearing_rad: [-0.3, 0.3],
        }
    }
}

impl LayoutConfig {
    /// Check the ranges.
    pub fn validate(&self) -> Result<(), String> {
        let ok = |r: [f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] <= r[1];
        if !ok(self.distance_m) || self.distance_m[0] <= 0.0 {
            return Err("eval.distance_m must be [low, high] with 0 < low <= high".into());
        }
        if !ok(self.bearing_rad) || self.bearing_rad[0].abs().max(self.bearing_rad[1].abs()) > 3.2 {
            return Err("eval.bearing_rad must be [low, high] within ±π".into());
        }
        Ok(())
    }
}

/// One trial's layout.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrialLayout {
    /// Height of the ball's centre, m.
    pub height_m: f64,
    /// Horizontal distance robot → ball, m.
    pub distance_m: f64,
    /// Bearing of the ball from the robot's heading, rad.
    pub bearing_rad: f64,
    /// The robot's heading in the world, rad.
    pub yaw_rad: f64,
    /// Seed of everything random in the trial's run.
    pub seed: u64,
}

impl TrialLayout {
    /// Trial `trial` at height `height_m` (its `height_index`-th height) of a run seeded with
    /// `seed`: the same arguments give the same layout, whatever runs beside it.
    pub fn draw(
        cfg: &LayoutConfig,
        seed: u64,
        height_index: usize,
        trial: usize,
        height_m: f64,
    ) -> Self {
        let key = seed
            ^ (height_index as u64 + 1).wrapping_mul(0xA076_1D64_78BD_642F)
            ^ (trial as u64 + 1).wrapping_mul(0xE703_7ED1_A0B4_28DB);
        let mut rng = SplitMix64::new(key);
        let distance_m = rng.range(cfg.distance_m[0], cfg.distance_m[1]);
        let bearing_rad = rng.range(cfg.bearing_rad[0], cfg.bearing_rad[1]);
        let yaw_rad = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
        Self {
            height_m,
            distance_m,
            bearing_rad,
            yaw_rad,
            seed: rng.next_u64(),
        }
    }

    /// The ball's world position (x, y) with the robot at the origin.
    pub fn ball_xy(&self) -> (f64, f64) {
        let dir = self.yaw_rad + self.bearing_rad;
        (self.distance_m * dir.cos(), self.distance_m * dir.sin())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_seeded_per_trial_and_within_range() {
        let cfg = LayoutConfig::default();
        let a = TrialLayout::draw(&cfg, 5, 1, 7, 0.7);
        assert_eq!(a, TrialLayout::draw(&cfg, 5, 1, 7, 0.7));
        assert_ne!(a, TrialLayout::draw(&cfg, 5, 1, 8, 0.7));
        assert_ne!(a, TrialLayout::draw(&cfg, 5, 2, 7, 0.7));
        assert_ne!(a, TrialLayout::draw(&cfg, 6, 1, 7, 0.7));
        for t in 0..200 {
            let l = TrialLayout::draw(&cfg, 1, 0, t, 0.5);
            assert!((0.8..=1.4).contains(&l.distance_m));
            assert!(l.bearing_rad.abs() <= 0.3);
            let (x, y) = l.ball_xy();
            assert!(((x * x + y * y).sqrt() - l.distance_m).abs() < 1e-9);
        }
    }
}
