//! Modelled sensor imperfections of the doggy-rt simulation, shared by the runtime and the
//! trainer so that a policy is trained on exactly what it is later evaluated on.
//!
//! - [`InOrderLatency`]: a camera pipeline's delay. One latency is drawn per episode in
//!   `[min, max]` (plus an optional small per-frame jitter), and ready times never go
//!   backwards: frames arrive late, but in order, like a real camera's.
//! - [`TruthPerception`]: the ball as a perfect detector behind that pipeline would report it:
//!   the ground-truth ball position in the gripper frame, a field-of-view rule on the ball in
//!   the camera frame, per-frame noise, random dropouts, the same latency. It is what
//!   `doggy-rt eval --perception truth` feeds the policy and what the trainer trains on.
//!
//! ```
//! use doggy_contract::{GroundTruth, Target};
//! use doggy_sensor_model::{CameraFov, TruthPerception, TruthPerceptionConfig};
//!
//! let cfg = TruthPerceptionConfig { latency_min_s: 0.05, latency_max_s: 0.05, dropout: 0.0,
//!                                   noise_m: 0.0, ..Default::default() };
//! let mut truth = TruthPerception::new(&cfg, CameraFov::from_fovy(58.0, 640, 480), 7)?;
//! let mut gt = GroundTruth::default();
//! gt.ball_in_gripper = [0.5, 0.0, 0.2];
//! gt.ball_in_camera = [0.0, -0.1, 0.9]; // ahead of the camera, a little up
//! let mut target = Target::default();
//! // Frames captured every 1/30 s; the first one is ready 50 ms after its capture.
//! assert!(!truth.tick(0, &gt, &mut target));
//! assert!(!truth.tick(33_333_333, &gt, &mut target));
//! assert!(truth.tick(66_666_666, &gt, &mut target));
//! assert_eq!((target.capture_ns, target.detected), (0, 1));
//! assert_eq!(target.position, [0.5, 0.0, 0.2]);
//! # Ok::<(), doggy_sensor_model::SensorModelError>(())
//! ```
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use doggy_contract::{GroundTruth, Target};
use doggy_rng::SplitMix64;
use serde::{Deserialize, Serialize};

/// Invalid sensor-model settings.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SensorModelError {
    /// A setting is out of range; the message names it and the range.
    #[error("{0}")]
    Config(String),
}

fn to_ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

fn check_latency(min_s: f64, max_s: f64, jitter_s: f64) -> Result<(), SensorModelError> {
    let ok = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
    if !(ok(min_s) && ok(max_s) && min_s <= max_s) {
        return Err(SensorModelError::Config(format!(
            "latency range [{min_s}, {max_s}] s must be finite with 0 <= min <= max <= 1"
        )));
    }
    if !(jitter_s.is_finite() && (0.0..=0.1).contains(&jitter_s)) {
        return Err(SensorModelError::Config(format!(
            "latency jitter {jitter_s} s must be in 0..=0.1"
        )));
    }
    Ok(())
}

/// A camera pipeline's delay that keeps frame order: a base latency drawn once per episode
/// (uniform in `[min, max]`), plus a per-frame jitter uniform in `[0, jitter]`, with ready
/// times that never decrease. Drawing every frame's latency independently (the old model)
/// let frames overtake each other, and a consumer that takes the newest ready frame skipped
/// about one in four.
#[derive(Debug, Clone)]
pub struct InOrderLatency {
    min_ns: u64,
    span_ns: u64,
    jitter_ns: u64,
    base_ns: u64,
    last_ready_ns: u64,
    rng: SplitMix64,
}

impl InOrderLatency {
    /// Latency in `[min_s, max_s]` per episode plus jitter in `[0, jitter_s]` per frame,
    /// seeded. Fails unless `0 <= min <= max <= 1` s and `0 <= jitter <= 0.1` s.
    pub fn new(min_s: f64, max_s: f64, jitter_s: f64, seed: u64) -> Result<Self, SensorModelError> {
        check_latency(min_s, max_s, jitter_s)?;
        let min_ns = to_ns(min_s);
        let mut l = Self {
            min_ns,
            span_ns: to_ns(max_s).saturating_sub(min_ns),
            jitter_ns: to_ns(jitter_s),
            base_ns: min_ns,
            last_ready_ns: 0,
            rng: SplitMix64::new(seed ^ 0x6A09_E667_F3BC_C909),
        };
        l.reset();
        Ok(l)
    }

    /// A new episode: draw its base latency, forget the last ready time.
    pub fn reset(&mut self) {
        self.base_ns = self.min_ns + self.rng.up_to(self.span_ns);
        self.last_ready_ns = 0;
    }

    /// This episode's base latency, ns.
    pub fn base_latency_ns(&self) -> u64 {
        self.base_ns
    }

    /// The largest latency this model can give a frame, ns.
    pub fn max_latency_ns(&self) -> u64 {
        self.min_ns + self.span_ns + self.jitter_ns
    }

    /// When a frame captured at `capture_ns` may be delivered: capture + base latency +
    /// jitter, and never before the previous frame's ready time.
    pub fn ready_ns(&mut self, capture_ns: u64) -> u64 {
        let jitter = if self.jitter_ns == 0 {
            0
        } else {
            self.rng.up_to(self.jitter_ns)
        };
        let ready = (capture_ns + self.base_ns + jitter).max(self.last_ready_ns);
        self.last_ready_ns = ready;
        ready
    }
}

/// `[perception.truth]`: how the ground-truth perception degrades the truth.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct TruthPerceptionConfig {
    /// Smallest capture-to-delivery latency, s (the paper's best band: 0.03–0.08 s).
    pub latency_min_s: f64,
    /// Largest latency, s; one value in `[min, max]` is drawn per episode.
    pub latency_max_s: f64,
    /// Per-frame extra delay, uniform in `[0, this]`, s; frames still arrive in order, but a
    /// consumer polling at the frame rate then sees two frames ready in one tick for up to a
    /// quarter of frames and keeps the newer (0, the default, delivers every frame).
    pub latency_jitter_s: f64,
    /// Position noise, uniform in ±this per axis and frame, m.
    pub noise_m: f64,
    /// Probability that a ball in view is reported as not detected (occlusion, blur).
    pub dropout: f64,
    /// Balls farther than this along the optical axis are not detected, m.
    pub max_depth_m: f64,
    /// Balls nearer than this along the optical axis are not detected, m.
    pub min_depth_m: f64,
}

impl Default for TruthPerceptionConfig {
    fn default() -> Self {
        Self {
            latency_min_s: 0.03,
            latency_max_s: 0.08,
            latency_jitter_s: 0.0,
            noise_m: 0.01,
            dropout: 0.05,
            max_depth_m: 3.0,
            min_depth_m: 0.1,
        }
    }
}

impl TruthPerceptionConfig {
    /// Check every field (ranges named in the message).
    pub fn validate(&self) -> Result<(), SensorModelError> {
        check_latency(
            self.latency_min_s,
            self.latency_max_s,
            self.latency_jitter_s,
        )?;
        let bad = |m: String| Err(SensorModelError::Config(m));
        if !(self.noise_m.is_finite() && (0.0..=0.5).contains(&self.noise_m)) {
            return bad(format!("noise_m {} must be in 0..=0.5 m", self.noise_m));
        }
        if !(self.dropout.is_finite() && (0.0..=1.0).contains(&self.dropout)) {
            return bad(format!("dropout {} must be in 0..=1", self.dropout));
        }
        if !(self.min_depth_m.is_finite()
            && self.max_depth_m.is_finite()
            && 0.0 <= self.min_depth_m
            && self.min_depth_m < self.max_depth_m)
        {
            return bad(format!(
                "depth range [{}, {}] m must be finite with 0 <= min < max",
                self.min_depth_m, self.max_depth_m
            ));
        }
        Ok(())
    }
}

/// A camera's field of view as the tangents of its half angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFov {
    /// tan of half the horizontal field of view.
    pub tan_half_h: f32,
    /// tan of half the vertical field of view.
    pub tan_half_v: f32,
}

impl CameraFov {
    /// A pinhole camera with vertical field of view `fovy_deg` and square pixels on a
    /// `width`×`height` image (MuJoCo's camera model, `CameraHeader::pinhole`).
    pub fn from_fovy(fovy_deg: f64, width: u32, height: u32) -> Self {
        let tv = (fovy_deg.to_radians() / 2.0).tan();
        Self {
            tan_half_h: (tv * width as f64 / height as f64) as f32,
            tan_half_v: tv as f32,
        }
    }

    /// Is a point in the camera's optical frame (x right, y down, z forward) in view?
    pub fn contains(&self, p: [f32; 3], min_depth: f32, max_depth: f32) -> bool {
        let z = p[2];
        z >= min_depth
            && z <= max_depth
            && p[0].abs() <= self.tan_half_h * z
            && p[1].abs() <= self.tan_half_v * z
    }
}

/// Frames in flight at most; a latency of 1 s at 60 Hz fits.
const QUEUE: usize = 64;

#[derive(Debug, Clone, Copy, Default)]
struct InFlight {
    capture_ns: u64,
    ready_ns: u64,
    frame_seq: u64,
    position: [f32; 3],
    detected: bool,
}

/// What a [`TruthPerception`] did since its start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TruthCounters {
    /// Frames captured.
    pub frames: u64,
    /// Frames delivered as a `Target`.
    pub delivered: u64,
    /// Frames that became ready while a newer one was ready too (not delivered).
    pub skipped: u64,
    /// Delivered frames with the ball detected.
    pub detected: u64,
}

/// The ground-truth perception: each [`TruthPerception::tick`] captures the truth as a frame
/// and delivers the newest frame whose modelled latency has passed, as a [`Target`] in the
/// gripper frame. A frame reports the ball as detected when it is in the camera's field of
/// view and depth range and the frame was not dropped (probability `dropout`); its position is
/// the true one plus uniform noise. Allocation-free after [`TruthPerception::new`].
#[derive(Debug, Clone)]
pub struct TruthPerception {
    cfg: TruthPerceptionConfig,
    fov: CameraFov,
    latency: InOrderLatency,
    rng: SplitMix64,
    queue: [InFlight; QUEUE],
    head: usize,
    len: usize,
    frame_seq: u64,
    seq: u64,
    counters: TruthCounters,
}

impl TruthPerception {
    /// A truth perception with `cfg` (validated) for a camera with `fov`, seeded.
    pub fn new(
        cfg: &TruthPerceptionConfig,
        fov: CameraFov,
        seed: u64,
    ) -> Result<Self, SensorModelError> {
        cfg.validate()?;
        Ok(Self {
            cfg: cfg.clone(),
            fov,
            latency: InOrderLatency::new(
                cfg.latency_min_s,
                cfg.latency_max_s,
                cfg.latency_jitter_s,
                seed,
            )?,
            rng: SplitMix64::new(seed ^ 0x7472_7574_6870_6572),
            queue: [InFlight::default(); QUEUE],
            head: 0,
            len: 0,
            frame_seq: 0,
            seq: 0,
            counters: TruthCounters::default(),
        })
    }

    /// A new episode: frames in flight are dropped, a new base latency is drawn. Sequence
    /// numbers keep counting, so a consumer never mistakes a new target for an old one.
    pub fn reset(&mut self) {
        self.head = 0;
        self.len = 0;
        self.latency.reset();
    }

    /// This episode's base latency, ns.
    pub fn latency_ns(&self) -> u64 {
        self.latency.base_latency_ns()
    }

    /// Counters since start.
    pub fn counters(&self) -> TruthCounters {
        self.counters
    }

    /// Would the ball at `ball_in_camera` (optical frame) be in view?
    pub fn in_view(&self, ball_in_camera: [f32; 3]) -> bool {
        self.fov.contains(
            ball_in_camera,
            self.cfg.min_depth_m as f32,
            self.cfg.max_depth_m as f32,
        )
    }

    /// Capture `truth` as a frame at `now_ns`, then write the newest frame that is ready by
    /// `now_ns` into `out` (sequence, stamps, position, detected, confidence). Returns false
    /// when no frame became ready since the last call (`out` untouched).
    pub fn tick(&mut self, now_ns: u64, truth: &GroundTruth, out: &mut Target) -> bool {
        self.capture(now_ns, truth);
        self.deliver(now_ns, out)
    }

    fn capture(&mut self, now_ns: u64, truth: &GroundTruth) {
        self.frame_seq += 1;
        self.counters.frames += 1;
        let visible = self.in_view(truth.ball_in_camera)
            && truth.ball_in_gripper.iter().all(|v| v.is_finite());
        // Draw the same numbers whether or not the ball is visible: the random stream (and so
        // every later frame) must not depend on what the robot happened to look at.
        let drop = self.rng.next_f64() < self.cfg.dropout;
        let n = self.cfg.noise_m;
        let noise: [f64; 3] = std::array::from_fn(|_| self.rng.range(-n, n));
        let mut position = truth.ball_in_gripper;
        for (p, e) in position.iter_mut().zip(noise) {
            *p += e as f32;
        }
        let frame = InFlight {
            capture_ns: now_ns,
            ready_ns: self.latency.ready_ns(now_ns),
            frame_seq: self.frame_seq,
            position,
            detected: visible && !drop,
        };
        if self.len == QUEUE {
            // Cannot happen with a validated latency at camera rates; keep the newest.
            self.head = (self.head + 1) % QUEUE;
            self.len -= 1;
            self.counters.skipped += 1;
        }
        self.queue[(self.head + self.len) % QUEUE] = frame;
        self.len += 1;
    }

    fn deliver(&mut self, now_ns: u64, out: &mut Target) -> bool {
        let mut newest = None;
        while self.len > 0 && self.queue[self.head].ready_ns <= now_ns {
            if newest.is_some() {
                self.counters.skipped += 1;
            }
            newest = Some(self.queue[self.head]);
            self.head = (self.head + 1) % QUEUE;
            self.len -= 1;
        }
        let Some(f) = newest else {
            return false;
        };
        self.seq += 1;
        self.counters.delivered += 1;
        self.counters.detected += u64::from(f.detected);
        out.seq = self.seq;
        out.capture_ns = f.capture_ns;
        out.publish_ns = now_ns;
        out.frame_seq = f.frame_seq;
        out.position = f.position;
        out.detected = u8::from(f.detected);
        out.confidence = if f.detected { 1.0 } else { 0.0 };
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME_NS: u64 = 33_333_333;

    fn in_view_truth() -> GroundTruth {
        let mut gt = GroundTruth::default();
        gt.ball_in_gripper = [0.6, 0.0, 0.1];
        gt.ball_in_camera = [0.0, 0.0, 1.0];
        gt
    }

    #[test]
    fn every_frame_is_delivered_in_order_whatever_the_latency() {
        // Without jitter a consumer ticking at the frame rate gets every frame. With jitter,
        // two frames land in one tick interval when a tick boundary falls inside the jitter
        // band and frame k's jitter crosses it while frame k+1's does not: at most
        // P(cross) * P(not cross) = 1/4 of frames, depending on the episode's latency phase.
        for (jitter_s, max_skipped) in [(0.0, 0u64), (0.01, 600 / 4 + 600 / 20)] {
            for seed in 0..20 {
                let cfg = TruthPerceptionConfig {
                    latency_jitter_s: jitter_s,
                    ..Default::default()
                };
                let mut tp = TruthPerception::new(&cfg, CameraFov::from_fovy(58.0, 640, 480), seed)
                    .expect("valid");
                let gt = in_view_truth();
                let mut out = Target::default();
                let mut last_capture = None;
                for k in 0..600u64 {
                    if tp.tick(k * FRAME_NS, &gt, &mut out) {
                        assert!(last_capture.is_none_or(|c| out.capture_ns > c), "order");
                        last_capture = Some(out.capture_ns);
                    }
                }
                let c = tp.counters();
                assert_eq!(c.frames, 600);
                // Only the frames still in flight at the end are neither delivered nor skipped.
                assert!(c.delivered + c.skipped >= 596, "{c:?}");
                // The 1/4 bound plus sampling slack.
                assert!(
                    c.skipped <= max_skipped,
                    "jitter {jitter_s} s, seed {seed}: {c:?}"
                );
            }
        }
    }

    #[test]
    fn latency_is_drawn_per_episode_within_the_range() {
        let mut l = InOrderLatency::new(0.03, 0.08, 0.0, 3).expect("valid");
        let mut seen = Vec::new();
        for _ in 0..200 {
            l.reset();
            let b = l.base_latency_ns();
            assert!((30_000_000..=80_000_000).contains(&b));
            // Constant within the episode.
            assert_eq!(l.ready_ns(1_000) - 1_000, b);
            assert_eq!(l.ready_ns(40_000_000) - 40_000_000, b);
            seen.push(b);
        }
        let lo = *seen.iter().min().expect("samples");
        let hi = *seen.iter().max().expect("samples");
        assert!(lo < 35_000_000 && hi > 75_000_000, "spread {lo}..{hi}");
    }

    #[test]
    fn ready_times_never_go_backwards() {
        let mut l = InOrderLatency::new(0.0, 0.0, 0.05, 9).expect("valid");
        let mut last = 0;
        for k in 0..1000 {
            let r = l.ready_ns(k * 1_000_000);
            assert!(r >= last && r >= k * 1_000_000);
            last = r;
        }
    }

    #[test]
    fn out_of_view_and_out_of_range_balls_are_not_detected() {
        let cfg = TruthPerceptionConfig {
            dropout: 0.0,
            ..Default::default()
        };
        let tp =
            TruthPerception::new(&cfg, CameraFov::from_fovy(58.0, 640, 480), 1).expect("valid");
        assert!(tp.in_view([0.0, 0.0, 1.0]));
        // 58° vertical: tan 29° = 0.554; 4:3 horizontal: 0.739.
        assert!(tp.in_view([0.7, 0.0, 1.0]));
        assert!(!tp.in_view([0.76, 0.0, 1.0]));
        assert!(tp.in_view([0.0, -0.54, 1.0]));
        assert!(!tp.in_view([0.0, -0.57, 1.0]));
        assert!(!tp.in_view([0.0, 0.0, -1.0]), "behind the camera");
        assert!(!tp.in_view([0.0, 0.0, 3.5]), "beyond max depth");
        assert!(!tp.in_view([0.0, 0.0, 0.05]), "nearer than min depth");
    }

    #[test]
    fn dropout_and_noise_follow_the_config() {
        let cfg = TruthPerceptionConfig {
            dropout: 0.25,
            noise_m: 0.02,
            latency_min_s: 0.0,
            latency_max_s: 0.0,
            ..Default::default()
        };
        let mut tp =
            TruthPerception::new(&cfg, CameraFov::from_fovy(58.0, 640, 480), 5).expect("valid");
        let gt = in_view_truth();
        let mut out = Target::default();
        let mut detected = 0;
        let mut max_err: f32 = 0.0;
        for k in 0..4000u64 {
            assert!(
                tp.tick(k * FRAME_NS, &gt, &mut out),
                "zero latency: every tick"
            );
            detected += u32::from(out.detected);
            for (p, t) in out.position.iter().zip(gt.ball_in_gripper) {
                max_err = max_err.max((p - t).abs());
            }
        }
        let rate = detected as f64 / 4000.0;
        assert!((0.72..0.78).contains(&rate), "detection rate {rate}");
        assert!(max_err <= 0.02 + 1e-6 && max_err > 0.015, "noise {max_err}");
    }

    #[test]
    fn same_seed_same_targets() {
        let run = |seed| {
            let mut tp = TruthPerception::new(
                &TruthPerceptionConfig::default(),
                CameraFov::from_fovy(58.0, 640, 480),
                seed,
            )
            .expect("valid");
            let gt = in_view_truth();
            let mut out = Target::default();
            let mut v = Vec::new();
            for k in 0..100u64 {
                if tp.tick(k * FRAME_NS, &gt, &mut out) {
                    v.push((out.capture_ns, out.position, out.detected));
                }
            }
            v
        };
        assert_eq!(run(4), run(4));
        assert_ne!(run(4), run(5));
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let bad = |f: fn(&mut TruthPerceptionConfig)| {
            let mut c = TruthPerceptionConfig::default();
            f(&mut c);
            c.validate().expect_err("refused").to_string()
        };
        assert!(bad(|c| c.latency_min_s = 0.1).contains("latency range"));
        assert!(bad(|c| c.latency_max_s = f64::NAN).contains("latency range"));
        assert!(bad(|c| c.noise_m = -1.0).contains("noise_m"));
        assert!(bad(|c| c.dropout = 1.5).contains("dropout"));
        assert!(bad(|c| c.max_depth_m = 0.0).contains("depth range"));
    }
}
