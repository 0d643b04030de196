//! Frame in, target out: detector, deprojection, jump filter and the camera→gripper
//! transform, without the bus (the task wraps it; tests and benchmarks drive it directly).

use doggy_contract::{CameraFrame, Target};

use crate::config::PerceptionConfig;
use crate::detector::{frame_geometry_ok, Blob, Detector, PixelRect};
use crate::geometry::{Intrinsics, Transform};
use crate::track::{Estimate, EstimateKind, Observation, TrackStats, Tracker};
use crate::PerceptionError;

/// What the pipeline made of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// The estimate (optical frame) when the ball is reported, `None`: not detected.
    pub estimate: Option<Estimate>,
    /// Ball centre in the gripper frame, m (zero when not detected).
    pub position: [f64; 3],
    /// Confidence in [0, 1] (zero when not detected).
    pub confidence: f32,
    /// The blob the detector found, if any (also when the filter did not report it).
    pub blob: Option<Blob>,
}

impl Output {
    const NONE: Self = Self {
        estimate: None,
        position: [0.0; 3],
        confidence: 0.0,
        blob: None,
    };

    /// Whether the ball is reported.
    pub fn detected(&self) -> bool {
        self.estimate.is_some()
    }
}

/// Counters of the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PipelineStats {
    /// Frames processed.
    pub frames: u64,
    /// Frames with a blob.
    pub blobs: u64,
    /// Frames reported as detected (measured, depth from track or predicted).
    pub reported: u64,
    /// Frames with unusable geometry or intrinsics.
    pub bad_frames: u64,
    /// Frames older than `max_frame_age_s` when processed.
    pub stale_frames: u64,
    /// Frames searched in a window only.
    pub windowed: u64,
    /// Window searches that fell back to the whole frame (nothing found, or a clipped blob).
    pub full_frame_retries: u64,
    /// OpenCV errors (the frame is reported as not detected).
    pub errors: u64,
}

/// The perception pipeline.
#[derive(Debug)]
pub struct Pipeline {
    detector: Detector,
    tracker: Tracker,
    to_gripper: Transform,
    centre_offset_m: f64,
    search_window_px: i32,
    max_frame_age_ns: u64,
    last_blob_side: i32,
    stats: PipelineStats,
}

impl Pipeline {
    /// A pipeline for `config` (validated here).
    pub fn new(config: &PerceptionConfig) -> Result<Self, PerceptionError> {
        let detector = Detector::new(config)?;
        Ok(Self {
            detector,
            tracker: Tracker::new(&config.filter),
            to_gripper: config.camera_to_gripper.transform()?,
            centre_offset_m: config.ball_radius_m * config.depth_statistic.surface_factor(),
            search_window_px: config.search_window_px.min(4096) as i32,
            max_frame_age_ns: (config.max_frame_age_s * 1e9) as u64,
            last_blob_side: 0,
            stats: PipelineStats::default(),
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> PipelineStats {
        self.stats
    }

    /// The jump filter's counters.
    pub fn track_stats(&self) -> TrackStats {
        self.tracker.stats()
    }

    /// The camera→gripper transform in use.
    pub fn camera_to_gripper(&self) -> Transform {
        self.to_gripper
    }

    /// Processes one frame at executor time `now_ns`. Never fails: an OpenCV error is
    /// counted and reported as not detected.
    pub fn process(&mut self, frame: &CameraFrame, now_ns: u64) -> Output {
        self.stats.frames += 1;
        match self.try_process(frame, now_ns) {
            Ok(out) => {
                self.stats.reported += u64::from(out.detected());
                out
            }
            Err(_) => {
                self.stats.errors += 1;
                Output::NONE
            }
        }
    }

    /// Fills the detection fields of `target` (position, confidence, detected, capture and
    /// frame numbers) from one frame; `seq` and `publish_ns` are the caller's.
    pub fn fill_target(&mut self, frame: &CameraFrame, now_ns: u64, target: &mut Target) -> Output {
        let out = self.process(frame, now_ns);
        target.frame_seq = frame.header.seq;
        target.capture_ns = frame.header.capture_ns;
        target.detected = u8::from(out.detected());
        target.confidence = out.confidence;
        target.position = out.position.map(|x| x as f32);
        out
    }

    fn try_process(&mut self, frame: &CameraFrame, now_ns: u64) -> Result<Output, PerceptionError> {
        let h = frame.header;
        let k = match Intrinsics::from_header(&h) {
            Some(k) if frame_geometry_ok(frame) => k,
            _ => {
                self.stats.bad_frames += 1;
                return Ok(Output::NONE);
            }
        };
        if now_ns.saturating_sub(h.capture_ns) > self.max_frame_age_ns {
            self.stats.stale_frames += 1;
            return Ok(Output::NONE);
        }
        let t = h.capture_ns;

        // Search around the predicted ball first, the whole frame when lost.
        let window = (self.search_window_px > 0)
            .then(|| self.tracker.predict(t))
            .flatten()
            .and_then(|p| k.project(p))
            .map(|[u, v]| {
                let side = self.search_window_px.max(4 * self.last_blob_side);
                PixelRect::centred(u, v, side)
            })
            .filter(|w| w.clamp_to(h.width as i32, h.height as i32).is_some());
        let mut blob = self.detector.detect(frame, window)?;
        if window.is_some() {
            self.stats.windowed += 1;
            if blob.is_none_or(|b| b.clipped_by_window) {
                self.stats.full_frame_retries += 1;
                blob = self.detector.detect(frame, None)?;
            }
        }
        if let Some(b) = &blob {
            self.stats.blobs += 1;
            self.last_blob_side = b.bbox.width.max(b.bbox.height);
        }

        let obs = blob.map(|b| Observation {
            ray: k.ray(b.centroid[0], b.centroid[1]),
            depth_m: b.surface_depth_m.map(|d| d + self.centre_offset_m),
        });
        let Some(est) = self.tracker.update(t, obs) else {
            return Ok(Output {
                blob,
                ..Output::NONE
            });
        };
        let position = self.to_gripper.apply(est.position);
        if !position.iter().all(|x| x.is_finite()) {
            self.tracker.reset();
            return Ok(Output {
                blob,
                ..Output::NONE
            });
        }
        // A measurement whose contour is mostly without depth is less certain.
        let quality = match (est.kind, blob) {
            (EstimateKind::Measured, Some(b)) if b.filled_px > 0 => {
                (2.0 * b.valid_depth_px as f32 / b.filled_px as f32).min(1.0)
            }
            _ => 1.0,
        };
        Ok(Output {
            estimate: Some(est),
            position,
            confidence: (est.confidence * quality).clamp(0.0, 1.0),
            blob,
        })
    }
}
