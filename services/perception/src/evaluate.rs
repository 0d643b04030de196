//! Scoring perception against simulation ground truth (tests and reports only; a policy never
//! sees ground truth).
//!
//! Each published [`Target`] is paired with the ground-truth sample nearest its capture
//! time. The ball counts as in view when it projects at least 8 px inside the image, at least
//! 0.15 m in front of the camera, and is not held in the mouth (where the gripper hides it).

use std::collections::VecDeque;

use doggy_contract::{CameraHeader, GroundTruth, Target};
use serde::Serialize;

use crate::geometry::{Intrinsics, Transform};
use crate::{PerceptionConfig, PerceptionError};

/// Ground truth older than the newest by more than this many samples is forgotten.
const TRUTH_WINDOW: usize = 4096;
/// A target whose nearest ground truth is further away in time than this is unmatched.
const MATCH_TOLERANCE_NS: u64 = 3_000_000;
/// Margin inside the image for "in view", px.
const VIEW_MARGIN_PX: f64 = 8.0;

/// Percentiles of the position error, m.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct ErrorPercentiles {
    /// Median.
    pub p50: Option<f64>,
    /// 90th percentile.
    pub p90: Option<f64>,
    /// Largest.
    pub max: Option<f64>,
}

/// What perception achieved, for `report.json`.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct PerceptionSummary {
    /// Targets scored (one per processed frame).
    pub frames: u64,
    /// Of those, frames with the ball in view.
    pub in_view: u64,
    /// Detected / in view (`null` if the ball was never in view).
    pub detection_rate: Option<f64>,
    /// Detected / out of view (`null` if the ball was always in view).
    pub false_positive_rate: Option<f64>,
    /// Error of detected in-view targets against ground truth, gripper frame.
    pub position_error_m: ErrorPercentiles,
    /// Targets with no ground truth near their capture time.
    pub unmatched: u64,
}

/// Accumulates targets and ground truth and scores them.
pub struct Scorer {
    to_camera: Transform,
    intrinsics: Option<Intrinsics>,
    truths: VecDeque<GroundTruth>,
    pending: Vec<Target>,
    frames: u64,
    in_view: u64,
    detected_in_view: u64,
    detected_out_of_view: u64,
    unmatched: u64,
    errors: Vec<f64>,
}

impl Scorer {
    /// A scorer for the camera→gripper transform of `config`. Intrinsics come from the first
    /// camera header given to [`Scorer::set_camera`].
    pub fn new(config: &PerceptionConfig) -> Result<Self, PerceptionError> {
        Ok(Self {
            to_camera: config.camera_to_gripper.transform()?.inverse(),
            intrinsics: None,
            truths: VecDeque::with_capacity(TRUTH_WINDOW),
            pending: Vec::new(),
            frames: 0,
            in_view: 0,
            detected_in_view: 0,
            detected_out_of_view: 0,
            unmatched: 0,
            errors: Vec::new(),
        })
    }

    /// Use this camera geometry for "in view".
    pub fn set_camera(&mut self, header: &CameraHeader) {
        if self.intrinsics.is_none() {
            self.intrinsics = Intrinsics::from_header(header);
        }
    }

    /// Record a ground-truth sample.
    pub fn add_truth(&mut self, truth: &GroundTruth) {
        if self.truths.len() == TRUTH_WINDOW {
            self.truths.pop_front();
        }
        self.truths.push_back(*truth);
    }

    /// Record a published target (scored once ground truth past its capture time arrived).
    pub fn add_target(&mut self, target: &Target) {
        self.pending.push(*target);
    }

    fn in_view(&self, t: &GroundTruth) -> bool {
        let Some(k) = &self.intrinsics else {
            return false;
        };
        let c = self.to_camera.apply(t.ball_in_gripper.map(f64::from));
        let (w, h) = (2.0 * k.cx + 1.0, 2.0 * k.cy + 1.0);
        t.caught == 0
            && c[2] > 0.15
            && k.project(c).is_some_and(|[u, v]| {
                (VIEW_MARGIN_PX..w - VIEW_MARGIN_PX).contains(&u)
                    && (VIEW_MARGIN_PX..h - VIEW_MARGIN_PX).contains(&v)
            })
    }

    /// Score every pending target whose ground truth has arrived.
    pub fn score(&mut self) {
        let newest = self.truths.back().map_or(0, |t| t.stamp_ns);
        let pending = std::mem::take(&mut self.pending);
        for t in pending {
            if t.capture_ns > newest {
                self.pending.push(t);
                continue;
            }
            let best = self
                .truths
                .iter()
                .min_by_key(|g| g.stamp_ns.abs_diff(t.capture_ns))
                .filter(|g| g.stamp_ns.abs_diff(t.capture_ns) <= MATCH_TOLERANCE_NS)
                .copied();
            let Some(g) = best else {
                self.unmatched += 1;
                continue;
            };
            self.frames += 1;
            let seen = self.in_view(&g);
            self.in_view += u64::from(seen);
            if t.detected == 1 {
                if seen {
                    self.detected_in_view += 1;
                    let e = (0..3)
                        .map(|i| {
                            (f64::from(t.position[i]) - f64::from(g.ball_in_gripper[i])).powi(2)
                        })
                        .sum::<f64>()
                        .sqrt();
                    self.errors.push(e);
                } else {
                    self.detected_out_of_view += 1;
                }
            }
        }
    }

    /// The figures so far.
    pub fn summary(&self) -> PerceptionSummary {
        let rate = |a: u64, b: u64| (b > 0).then(|| a as f64 / b as f64);
        let mut errors = self.errors.clone();
        errors.sort_by(f64::total_cmp);
        let pct = |p: f64| {
            (!errors.is_empty()).then(|| errors[((errors.len() - 1) as f64 * p).round() as usize])
        };
        PerceptionSummary {
            frames: self.frames,
            in_view: self.in_view,
            detection_rate: rate(self.detected_in_view, self.in_view),
            false_positive_rate: rate(self.detected_out_of_view, self.frames - self.in_view),
            position_error_m: ErrorPercentiles {
                p50: pct(0.5),
                p90: pct(0.9),
                max: errors.last().copied(),
            },
            unmatched: self.unmatched,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> CameraHeader {
        CameraHeader::pinhole(640, 480, 58.0)
    }

    fn truth(stamp_ns: u64, ball_in_gripper: [f32; 3]) -> GroundTruth {
        let mut g = GroundTruth::default();
        g.stamp_ns = stamp_ns;
        g.ball_in_gripper = ball_in_gripper;
        g
    }

    fn target(capture_ns: u64, detected: bool, position: [f32; 3]) -> Target {
        let mut t = Target::default();
        t.capture_ns = capture_ns;
        t.detected = u8::from(detected);
        t.position = position;
        t
    }

    #[test]
    fn rates_and_errors_against_ground_truth() {
        let mut s = Scorer::new(&PerceptionConfig::default()).unwrap();
        s.set_camera(&header());
        // In view: 1 m ahead of the gripper at mouth height.
        s.add_truth(&truth(1_000_000, [1.0, 0.0, 0.0]));
        // Out of view: behind the camera.
        s.add_truth(&truth(2_000_000, [-1.0, 0.0, 0.0]));
        s.add_target(&target(1_000_000, true, [1.03, 0.0, 0.04]));
        s.add_target(&target(2_000_000, true, [0.5, 0.0, 0.0]));
        s.add_target(&target(9_000_000, true, [0.5, 0.0, 0.0]));
        s.score();
        let r = s.summary();
        assert_eq!((r.frames, r.in_view), (2, 1));
        assert_eq!(r.detection_rate, Some(1.0));
        assert_eq!(r.false_positive_rate, Some(1.0));
        assert!((r.position_error_m.max.unwrap() - 0.05).abs() < 1e-6);
        // The target captured after the newest truth waits for its truth.
        s.add_truth(&truth(9_000_000, [1.0, 0.0, 0.0]));
        s.add_target(&target(30_000_000, false, [0.0; 3]));
        s.add_truth(&truth(40_000_000, [1.0, 0.0, 0.0]));
        s.score();
        let r = s.summary();
        assert_eq!(r.frames, 3);
        assert_eq!(r.unmatched, 1);
    }
}
