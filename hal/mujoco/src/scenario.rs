//! Ball anchor motion (the "string" the ball hangs from) and its deterministic PRNG.

use crate::config::{ScenarioConfig, ScenarioKind};
use doggy_rng::SplitMix64;

/// Where the ball's string is held, and how it moves.
#[derive(Debug, Clone)]
pub struct Anchor {
    cfg: ScenarioConfig,
    centre: [f64; 3],
    /// Current anchor position, world, m.
    pub pos: [f64; 3],
    /// Current anchor velocity, world, m/s.
    pub vel: [f64; 3],
    target: [f64; 3],
    speed: f64,
    segment_left_s: f64,
    rng: SplitMix64,
}

impl Anchor {
    /// Anchor for `cfg`, relative to the robot's start position `origin` (x, y on the floor).
    pub fn new(cfg: &ScenarioConfig, origin: [f64; 2], seed: u64) -> Self {
        let centre = [
            origin[0] + cfg.distance_m,
            origin[1] + cfg.lateral_m,
            cfg.height_m,
        ];
        let mut a = Self {
            cfg: cfg.clone(),
            centre,
            pos: centre,
            vel: [0.0; 3],
            target: centre,
            speed: 0.0,
            segment_left_s: 0.0,
            rng: SplitMix64::new(seed ^ 0x00D0_661E_BA11),
        };
        if a.cfg.kind == ScenarioKind::Swing {
            a.new_segment();
        }
        a
    }

    fn new_segment(&mut self) {
        let r = self.cfg.range_m;
        let c = self.centre;
        self.target = [
            c[0] + self.rng.range(-0.5 * r, 0.5 * r),
            c[1] + self.rng.range(-r, r),
            (c[2] + self.rng.range(-0.2 * r, 0.2 * r)).max(0.15),
        ];
        self.speed = self.cfg.speed_mps * self.rng.range(0.3, 1.0);
        self.segment_left_s = self
            .rng
            .range(self.cfg.min_segment_s, self.cfg.max_segment_s);
    }

    /// Move the anchor by `dt` seconds (no allocation).
    pub fn advance(&mut self, dt: f64) {
        if self.cfg.kind == ScenarioKind::Hanging {
            self.vel = [0.0; 3];
            return;
        }
        self.segment_left_s -= dt;
        let d = [
            self.target[0] - self.pos[0],
            self.target[1] - self.pos[1],
            self.target[2] - self.pos[2],
        ];
        let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let step = self.speed * dt;
        if dist <= step || self.segment_left_s <= 0.0 {
            if dist <= step {
                self.pos = self.target;
            }
            self.new_segment();
            self.vel = [0.0; 3];
            return;
        }
        for ((p, v), di) in self.pos.iter_mut().zip(self.vel.iter_mut()).zip(d) {
            *v = di / dist * self.speed;
            *p += *v * dt;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn swing_is_seeded_and_bounded_in_speed() {
        let cfg = ScenarioConfig {
            kind: ScenarioKind::Swing,
            ..ScenarioConfig::default()
        };
        let run = |seed| {
            let mut a = Anchor::new(&cfg, [0.0, 0.0], seed);
            let mut max_v: f64 = 0.0;
            for _ in 0..5000 {
                a.advance(0.002);
                let v = a.vel.iter().map(|x| x * x).sum::<f64>().sqrt();
                max_v = max_v.max(v);
            }
            (a.pos, max_v)
        };
        let (p1, v1) = run(1);
        let (p1b, _) = run(1);
        let (p2, _) = run(2);
        assert_eq!(p1, p1b);
        assert_ne!(p1, p2);
        assert!(v1 <= 3.0 + 1e-9 && v1 > 1.0, "max anchor speed {v1}");
    }
}
