//! The jump filter: a short constant-velocity track of the ball in the camera optical frame.
//!
//! The paper's failure mode is a depth taken from the background (motion blur makes the
//! colour contour overlap background pixels in the depth image). The bearing (pixel
//! centroid) stays good; the depth jumps by the ball-to-background distance. So:
//!
//! * a measured depth is compared with the track's constant-velocity prediction at the
//!   frame's capture time, not with the previous depth: a real fast ball (3 m/s is 10 cm per
//!   frame at 30 Hz) moves with the prediction and passes, a jump to the background does not;
//!   until the track has a velocity the gate is widened by `max_ball_speed_mps · dt`;
//! * a rejected (or missing) depth keeps the measured bearing and takes the depth from the
//!   prediction (published detected, with the lower `predicted_confidence`);
//! * `reacquire_after` consecutive rejections restart the track on the new depth (the track
//!   itself was wrong, e.g. it started on the background);
//! * a frame without a detection is bridged by the prediction for at most `predict_max_s`
//!   after the last accepted measurement; a track without an accepted measurement for
//!   `track_timeout_s` is dropped.

use crate::config::FilterConfig;

/// How an [`Estimate`] was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EstimateKind {
    /// Measured bearing and depth (accepted by the gate, or a new track).
    Measured,
    /// Measured bearing, depth from the track (the measured depth was rejected or missing).
    DepthFromTrack,
    /// No detection in this frame: the track's constant-velocity prediction.
    Predicted,
}

/// What one frame says about the ball.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The ray through the ball's centroid, optical frame, scaled to z = 1.
    pub ray: [f64; 3],
    /// The ball centre's depth along the optical axis, m, when the frame measured one.
    pub depth_m: Option<f64>,
}

/// The filter's answer for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Ball centre, optical frame, m.
    pub position: [f64; 3],
    /// How it was obtained.
    pub kind: EstimateKind,
    /// 1 for a measurement, `predicted_confidence` otherwise.
    pub confidence: f32,
}

/// Counters of the filter's decisions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TrackStats {
    /// Measurements accepted (including track starts).
    pub accepted: u64,
    /// Depths rejected by the gate.
    pub rejected: u64,
    /// Tracks restarted after `reacquire_after` rejections.
    pub reacquired: u64,
    /// Frames bridged by prediction.
    pub predicted: u64,
}

#[derive(Debug, Clone, Copy)]
struct State {
    p: [f64; 3],
    v: Option<[f64; 3]>,
    t_ns: u64,
}

/// The jump filter.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: FilterConfig,
    state: Option<State>,
    rejects: u32,
    stats: TrackStats,
}

fn secs(a_ns: u64, b_ns: u64) -> f64 {
    (a_ns as f64 - b_ns as f64) * 1e-9
}

fn along(ray: [f64; 3], z: f64) -> [f64; 3] {
    ray.map(|r| r * z)
}

impl Tracker {
    /// A filter with no track.
    pub fn new(cfg: &FilterConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            state: None,
            rejects: 0,
            stats: TrackStats::default(),
        }
    }

    /// Decision counters so far.
    pub fn stats(&self) -> TrackStats {
        self.stats
    }

    /// Forgets the track.
    pub fn reset(&mut self) {
        self.state = None;
        self.rejects = 0;
    }

    /// Whether a track is alive at `t_ns`.
    pub fn has_track(&self, t_ns: u64) -> bool {
        self.live(t_ns).is_some()
    }

    /// The track's constant-velocity prediction at `t_ns`, if the track is alive.
    pub fn predict(&self, t_ns: u64) -> Option<[f64; 3]> {
        self.live(t_ns).map(|(s, dt)| Self::extrapolate(&s, dt))
    }

    fn live(&self, t_ns: u64) -> Option<(State, f64)> {
        let s = self.state?;
        let dt = secs(t_ns, s.t_ns);
        (t_ns >= s.t_ns && dt <= self.cfg.track_timeout_s).then_some((s, dt))
    }

    fn extrapolate(s: &State, dt: f64) -> [f64; 3] {
        match s.v {
            Some(v) => [0, 1, 2].map(|i| s.p[i] + v[i] * dt),
            None => s.p,
        }
    }

    fn start(&mut self, t_ns: u64, p: [f64; 3]) -> Estimate {
        self.state = Some(State { p, v: None, t_ns });
        self.rejects = 0;
        self.stats.accepted += 1;
        Estimate {
            position: p,
            kind: EstimateKind::Measured,
            confidence: 1.0,
        }
    }

    /// Feeds one frame (captured at `t_ns`; `None`: nothing detected) and returns what to
    /// publish (`None`: not detected).
    pub fn update(&mut self, t_ns: u64, obs: Option<Observation>) -> Option<Estimate> {
        if self.state.is_some_and(|s| t_ns < s.t_ns) {
            // Time went backwards (a restarted camera): the track means nothing now.
            self.reset();
        }
        let live = self.live(t_ns);
        if live.is_none() {
            self.reset();
        }
        let depth = obs
            .and_then(|o| o.depth_m)
            .filter(|z| z.is_finite() && *z > 0.0);
        let Some(obs) = obs.filter(|o| o.ray.iter().all(|x| x.is_finite())) else {
            // Nothing seen: bridge a short gap with the prediction.
            let (s, dt) = live?;
            if dt > self.cfg.predict_max_s {
                return None;
            }
            self.stats.predicted += 1;
            return Some(Estimate {
                position: Self::extrapolate(&s, dt),
                kind: EstimateKind::Predicted,
                confidence: self.cfg.predicted_confidence,
            });
        };
        let Some((s, dt)) = live else {
            // No track: only a full measurement starts one (no phantom from a bearing alone).
            return depth.map(|z| self.start(t_ns, along(obs.ray, z)));
        };
        let pred = Self::extrapolate(&s, dt);
        if let Some(z) = depth {
            let gate = self.cfg.jump_threshold_m
                + if s.v.is_none() {
                    self.cfg.max_ball_speed_mps * dt
                } else {
                    0.0
                };
            let p = along(obs.ray, z);
            if (z - pred[2]).abs() <= gate {
                let v = if dt > 0.0 {
                    let inst = [0, 1, 2].map(|i| (p[i] - s.p[i]) / dt);
                    let a = self.cfg.velocity_smoothing;
                    Some(match s.v {
                        Some(v) => [0, 1, 2].map(|i| a * inst[i] + (1.0 - a) * v[i]),
                        None => inst,
                    })
                } else {
                    s.v
                };
                self.state = Some(State { p, v, t_ns });
                self.rejects = 0;
                self.stats.accepted += 1;
                return Some(Estimate {
                    position: p,
                    kind: EstimateKind::Measured,
                    confidence: 1.0,
                });
            }
            self.stats.rejected += 1;
            self.rejects += 1;
            if self.rejects >= self.cfg.reacquire_after {
                self.stats.reacquired += 1;
                return Some(self.start(t_ns, p));
            }
        }
        // The bearing is measured, the depth comes from the track.
        (pred[2] > 0.0).then(|| Estimate {
            position: along(obs.ray, pred[2]),
            kind: EstimateKind::DepthFromTrack,
            confidence: self.cfg.predicted_confidence,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: u64 = 33_333_333;

    fn obs(p: [f64; 3]) -> Option<Observation> {
        Some(Observation {
            ray: [p[0] / p[2], p[1] / p[2], 1.0],
            depth_m: Some(p[2]),
        })
    }

    fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
        (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
    }

    #[test]
    fn keeps_a_fast_true_track() {
        // 3 m/s straight at the camera and sideways, 10 cm of depth per frame.
        let mut f = Tracker::new(&FilterConfig::default());
        for k in 0..20u64 {
            let t = k as f64 * DT as f64 * 1e-9;
            let p = [0.3 - 1.2 * t, 0.1, 2.8 - 2.75 * t];
            let e = f.update(k * DT, obs(p)).unwrap();
            assert_eq!(e.kind, EstimateKind::Measured, "frame {k}");
            assert!(dist(e.position, p) < 1e-9);
        }
        assert_eq!(f.stats().rejected, 0);
    }

    #[test]
    fn the_gate_follows_the_velocity_not_the_last_depth() {
        // A gate tighter than the per-frame motion: comparing with the last depth would drop
        // this 3 m/s ball every frame; the constant-velocity prediction keeps it...
        let cfg = FilterConfig {
            jump_threshold_m: 0.04,
            ..FilterConfig::default()
        };
        let mut f = Tracker::new(&cfg);
        let ball = |k: u64| [0.0, 0.0, 2.5 - 0.1 * k as f64];
        for k in 0..12 {
            let e = f.update(k * DT, obs(ball(k))).unwrap();
            assert_eq!(e.kind, EstimateKind::Measured, "frame {k}");
        }
        // ...and still rejects a 6 cm jump against the motion.
        let back = [0.0, 0.0, ball(12)[2] + 0.06];
        assert_eq!(
            f.update(12 * DT, obs(back)).unwrap().kind,
            EstimateKind::DepthFromTrack
        );
    }

    #[test]
    fn keeps_a_swinging_ball_that_reverses() {
        // A pendulum swinging in depth: ±0.5 m at 1 Hz (peak 3.1 m/s), direction changes.
        let mut f = Tracker::new(&FilterConfig::default());
        for k in 0..90u64 {
            let t = k as f64 * DT as f64 * 1e-9;
            let p = [0.0, -0.1, 1.5 + 0.5 * (std::f64::consts::TAU * t).sin()];
            let e = f.update(k * DT, obs(p)).unwrap();
            assert_eq!(e.kind, EstimateKind::Measured, "frame {k}");
        }
    }

    #[test]
    fn rejects_a_jump_to_the_background() {
        let mut f = Tracker::new(&FilterConfig::default());
        let ball = |k: u64| [0.05, 0.0, 1.5 - 0.05 * k as f64];
        for k in 0..5 {
            f.update(k * DT, obs(ball(k)));
        }
        // Frame 5: the contour's depth is the wall at 3.2 m; the bearing is right.
        let wall = Observation {
            ray: obs(ball(5)).unwrap().ray,
            depth_m: Some(3.2),
        };
        let e = f.update(5 * DT, Some(wall)).unwrap();
        assert_eq!(e.kind, EstimateKind::DepthFromTrack);
        assert!(dist(e.position, ball(5)) < 0.01, "{:?}", e.position);
        assert!(e.confidence < 1.0);
        // The real ball again: accepted, the track carried on.
        let e = f.update(6 * DT, obs(ball(6))).unwrap();
        assert_eq!(e.kind, EstimateKind::Measured);
        assert_eq!(f.stats().rejected, 1);
        // A jump to a nearer background (the floor in front) is rejected just the same.
        let floor = Observation {
            ray: obs(ball(7)).unwrap().ray,
            depth_m: Some(0.6),
        };
        assert_eq!(
            f.update(7 * DT, Some(floor)).unwrap().kind,
            EstimateKind::DepthFromTrack
        );
    }

    #[test]
    fn a_wrong_track_is_replaced() {
        let mut f = Tracker::new(&FilterConfig::default());
        // Starts on the background (3 m) while the ball is at 1 m.
        f.update(0, obs([0.0, 0.0, 3.0]));
        let mut kinds = Vec::new();
        for k in 1..=4 {
            kinds.push(f.update(k * DT, obs([0.0, 0.0, 1.0])).unwrap().kind);
        }
        assert_eq!(
            kinds,
            [
                EstimateKind::DepthFromTrack,
                EstimateKind::DepthFromTrack,
                EstimateKind::Measured,
                EstimateKind::Measured
            ]
        );
        assert_eq!(f.stats().reacquired, 1);
    }

    #[test]
    fn predicts_across_a_short_gap_only() {
        let mut f = Tracker::new(&FilterConfig::default());
        for k in 0..4 {
            f.update(k * DT, obs([0.1 * k as f64, 0.0, 1.0]));
        }
        // One missed frame: constant-velocity prediction (3 m/s along x).
        let e = f.update(4 * DT, None).unwrap();
        assert_eq!(e.kind, EstimateKind::Predicted);
        assert!(dist(e.position, [0.4, 0.0, 1.0]) < 1e-6, "{:?}", e.position);
        assert!(e.confidence < 1.0);
        assert!(f.update(5 * DT, None).is_some()); // 67 ms: still within 70 ms
        assert!(f.update(6 * DT, None).is_none()); // 100 ms: gone
                                                   // A bearing without depth cannot start a track once it timed out.
        let no_depth = Observation {
            ray: [0.0, 0.0, 1.0],
            depth_m: None,
        };
        assert!(f.update(20 * DT, Some(no_depth)).is_none());
        assert!(!f.has_track(20 * DT));
    }

    #[test]
    fn missing_depth_uses_the_track_and_bad_values_are_ignored() {
        let mut f = Tracker::new(&FilterConfig::default());
        let t0 = 10 * DT;
        f.update(t0, obs([0.0, 0.0, 2.0]));
        let e = f
            .update(
                t0 + DT,
                Some(Observation {
                    ray: [0.1, 0.0, 1.0],
                    depth_m: None,
                }),
            )
            .unwrap();
        assert_eq!(e.kind, EstimateKind::DepthFromTrack);
        assert!(dist(e.position, [0.2, 0.0, 2.0]) < 1e-9);
        let nan = Observation {
            ray: [f64::NAN, 0.0, 1.0],
            depth_m: Some(f64::NAN),
        };
        let e = f.update(t0 + 2 * DT, Some(nan)).unwrap();
        assert_eq!(e.kind, EstimateKind::Predicted);
        // Time going backwards drops the track.
        assert!(f.update(t0 - DT, None).is_none());
        assert!(!f.has_track(t0));
    }
}
