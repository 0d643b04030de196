//! `[perception]` of the runtime config: colour thresholds, contour limits, the depth
//! statistic, the camera→gripper transform and the tracking (jump filter) settings.
//!
//! Every field has a default (the paper's values where it gives them, the simulation model's
//! geometry otherwise), so an empty table is valid. `docs/perception.md` tells how to measure
//! each of them on a real robot.
//!
//! ```
//! let cfg: doggy_perception::PerceptionConfig = toml::from_str(r#"
//!     hsv_ranges = [[[0, 120, 80], [10, 255, 255]], [[170, 120, 80], [180, 255, 255]]]
//!     depth_statistic = "median"
//!     [camera_to_gripper]
//!     translation_m = [-0.38, 0.0, 0.16]
//!     rpy_deg = [0.0, 14.2, 0.5]
//! "#).unwrap();
//! cfg.validate().unwrap();
//! ```

use serde::Deserialize;

use crate::geometry::{Rotation, Transform};
use crate::PerceptionError;

/// An inclusive HSV box, OpenCV 8-bit units: `[[h, s, v] low, [h, s, v] high]`, hue in
/// 0..=180 (degrees / 2), saturation and value in 0..=255. A range whose low hue is above
/// its high hue wraps through 180/0 (e.g. red `[[170, 100, 80], [10, 255, 255]]`).
pub type HsvRange = [[u8; 3]; 2];

/// Which statistic of the valid depth values inside the contour is taken as the ball's
/// (front-surface) depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DepthStatistic {
    /// The median of all valid depths (the paper's text).
    Median,
    /// The median of the nearer half of the valid depths (the paper's deployment): robust to
    /// up to ~75 % of the contour's pixels seeing the background through motion blur.
    #[default]
    NearHalfMedian,
}

impl DepthStatistic {
    /// Where on the ball's visible disk the statistic lands, as the ball's depth extent in
    /// front of its centre over its radius (orthographic sphere: the median of all its
    /// pixels is at `sqrt(1/2)`, of the nearer half at `sqrt(3/4)`).
    pub fn surface_factor(self) -> f64 {
        match self {
            Self::Median => std::f64::consts::FRAC_1_SQRT_2,
            Self::NearHalfMedian => 0.75f64.sqrt(),
        }
    }
}

/// Where the camera is on the robot: its pose in the gripper (mouth) frame.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraToGripper {
    /// Camera optical centre in the gripper frame (x forward, y left, z up), m.
    pub translation_m: [f64; 3],
    /// Orientation of the camera *body* (x along the optical axis, y left, z up, as a ROS
    /// `camera_link`) in the gripper frame, roll/pitch/yaw in degrees, applied as
    /// `Rz(yaw)·Ry(pitch)·Rx(roll)`. A camera pitched down by 15° is `[0, 15, 0]`.
    pub rpy_deg: [f64; 3],
    /// Optional full rotation from the camera *optical* frame (x right, y down, z forward)
    /// to the gripper frame, row-major (a calibration tool's output). Overrides `rpy_deg`.
    pub rotation: Option<[[f64; 3]; 3]>,
}

impl Default for CameraToGripper {
    fn default() -> Self {
        // The simulation model (`depth_camera` of go2_doggybot.xml): 0.40 m behind and
        // 0.15 m above the mouth site, looking forward and 15° down.
        Self {
            translation_m: [-0.40, 0.0, 0.15],
            rpy_deg: [0.0, 15.0, 0.0],
            rotation: None,
        }
    }
}

impl CameraToGripper {
    /// The transform from the camera optical frame to the gripper frame.
    pub fn transform(&self) -> Result<Transform, PerceptionError> {
        if !self.translation_m.iter().all(|x| x.is_finite()) {
            return Err(PerceptionError::Config(
                "camera_to_gripper.translation_m must be finite".into(),
            ));
        }
        let rotation = match &self.rotation {
            Some(m) => Rotation::from_matrix(*m)?,
            None => {
                if !self.rpy_deg.iter().all(|x| x.is_finite()) {
                    return Err(PerceptionError::Config(
                        "camera_to_gripper.rpy_deg must be finite".into(),
                    ));
                }
                Rotation::optical_from_body_rpy_deg(self.rpy_deg)
            }
        };
        Ok(Transform {
            rotation,
            translation: self.translation_m,
        })
    }
}

/// The jump filter and track.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterConfig {
    /// A measured depth further than this from the track's constant-velocity prediction is
    /// rejected as a jump (depth taken from the background), m.
    pub jump_threshold_m: f64,
    /// Fastest ball expected, m/s: while the track has no velocity yet (one measurement),
    /// the gate is widened by this speed times the time since that measurement.
    pub max_ball_speed_mps: f64,
    /// Weight of the newest finite-difference velocity in the track's velocity (0..=1].
    pub velocity_smoothing: f64,
    /// After this many consecutive rejected depths the track is restarted on the new
    /// measurement (the old track was the wrong one).
    pub reacquire_after: u32,
    /// Across a frame without a detection, the track is extrapolated (constant velocity)
    /// and published as detected with `predicted_confidence` for at most this long after the
    /// last accepted measurement, s. 0 disables the prediction.
    pub predict_max_s: f64,
    /// Confidence of a predicted target, and of one whose depth came from the track.
    pub predicted_confidence: f32,
    /// A track without an accepted measurement for this long is dropped, s: the next
    /// detection starts a new track and the search covers the whole frame.
    pub track_timeout_s: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            jump_threshold_m: 0.15,
            max_ball_speed_mps: 4.0,
            velocity_smoothing: 0.6,
            reacquire_after: 3,
            predict_max_s: 0.07,
            predicted_confidence: 0.5,
            track_timeout_s: 0.3,
        }
    }
}

/// `[perception]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionConfig {
    /// Colour ranges of the ball, OR-ed together (see [`HsvRange`]). Default: the paper's
    /// green `[35, 60, 60]`–`[82, 255, 255]`.
    pub hsv_ranges: Vec<HsvRange>,
    /// Smallest contour accepted as the ball, in boundary points (`findContours` without
    /// approximation). The paper uses 15 at 848×480 (D435i colour, fx ≈ 600 px); the 4 cm ball
    /// 2.9 m from a 640×480, 58° camera (fx ≈ 433 px) is a 6 px disk with 14 points, so the
    /// default is the paper's 15 scaled by the focal length ratio: 10.
    pub min_contour_points: usize,
    /// Smallest contour accepted as the ball, in filled area, px².
    pub min_contour_area_px: f64,
    /// Largest contour accepted as the ball, px² (a 4 cm ball 0.1 m from the camera covers
    /// ~23 000 px² at 640×480, 58° fovy): a frame that is mostly "ball colour" is no ball.
    pub max_contour_area_px: f64,
    /// A window with more contours than this is treated as clutter (not detected): bounds the
    /// detector's time on noisy images.
    pub max_contours: usize,
    /// Statistic of the valid depths inside the contour.
    pub depth_statistic: DepthStatistic,
    /// Depths outside `[min_depth_m, max_depth_m]` are invalid (besides 0), m.
    pub min_depth_m: f64,
    /// See `min_depth_m`.
    pub max_depth_m: f64,
    /// Ball radius, m: the depth statistic is on the ball's front surface and the target is
    /// its centre. 0 reports the surface point.
    pub ball_radius_m: f64,
    /// Side of the square search window around the predicted ball, px (grown to four times
    /// the last blob); 0 always searches the whole frame.
    pub search_window_px: u32,
    /// A ready frame captured longer ago than this is published as not detected, s.
    pub max_frame_age_s: f64,
    /// Threads OpenCV may use (process-wide `cv::setNumThreads`); 1 keeps the detector on
    /// the perception task's own thread, ≤ 0 leaves OpenCV's default.
    pub opencv_threads: i32,
    /// The camera's pose in the gripper frame.
    pub camera_to_gripper: CameraToGripper,
    /// The jump filter and track.
    pub filter: FilterConfig,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            hsv_ranges: vec![[[35, 60, 60], [82, 255, 255]]],
            min_contour_points: 10,
            min_contour_area_px: 10.0,
            max_contour_area_px: 40_000.0,
            max_contours: 256,
            depth_statistic: DepthStatistic::default(),
            min_depth_m: 0.1,
            max_depth_m: 8.0,
            ball_radius_m: 0.02,
            search_window_px: 160,
            max_frame_age_s: 0.25,
            opencv_threads: 1,
            camera_to_gripper: CameraToGripper::default(),
            filter: FilterConfig::default(),
        }
    }
}

/// Most ranges after splitting wrapping hues (each costs one `inRange` per frame).
pub const MAX_HSV_RANGES: usize = 4;

impl PerceptionConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), PerceptionError> {
        let bad = |m: String| Err(PerceptionError::Config(m));
        if self.hsv_ranges.is_empty() {
            return bad("hsv_ranges must not be empty".into());
        }
        for (i, [lo, hi]) in self.hsv_ranges.iter().enumerate() {
            if lo[0] > 180 || hi[0] > 180 {
                return bad(format!("hsv_ranges[{i}]: hue is 0..=180 (degrees / 2)"));
            }
            if lo[1] > hi[1] || lo[2] > hi[2] {
                return bad(format!(
                    "hsv_ranges[{i}]: low saturation/value above high ({lo:?} > {hi:?})"
                ));
            }
        }
        if self.split_hsv_ranges().len() > MAX_HSV_RANGES {
            return bad(format!(
                "at most {MAX_HSV_RANGES} hsv ranges (a wrapping hue counts twice)"
            ));
        }
        if self.min_contour_points < 3 {
            return bad("min_contour_points must be at least 3".into());
        }
        if !(self.min_contour_area_px.is_finite()
            && self.max_contour_area_px.is_finite()
            && self.min_contour_area_px >= 0.0
            && self.min_contour_area_px < self.max_contour_area_px)
        {
            return bad("need 0 <= min_contour_area_px < max_contour_area_px, finite".into());
        }
        if self.max_contours == 0 {
            return bad("max_contours must be at least 1".into());
        }
        if !(self.min_depth_m.is_finite()
            && self.max_depth_m.is_finite()
            && self.min_depth_m >= 0.0
            && self.min_depth_m < self.max_depth_m)
        {
            return bad("need 0 <= min_depth_m < max_depth_m, finite".into());
        }
        if !(self.ball_radius_m.is_finite() && (0.0..0.5).contains(&self.ball_radius_m)) {
            return bad("ball_radius_m must be in [0, 0.5)".into());
        }
        if !(self.max_frame_age_s.is_finite() && self.max_frame_age_s > 0.0) {
            return bad("max_frame_age_s must be > 0".into());
        }
        let f = &self.filter;
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !pos(f.jump_threshold_m) || !pos(f.track_timeout_s) {
            return bad("filter.jump_threshold_m and track_timeout_s must be > 0".into());
        }
        if !(f.max_ball_speed_mps.is_finite() && f.max_ball_speed_mps >= 0.0) {
            return bad("filter.max_ball_speed_mps must be >= 0".into());
        }
        if !(f.velocity_smoothing > 0.0 && f.velocity_smoothing <= 1.0) {
            return bad("filter.velocity_smoothing must be in (0, 1]".into());
        }
        if !(f.predict_max_s.is_finite() && f.predict_max_s >= 0.0) {
            return bad("filter.predict_max_s must be >= 0".into());
        }
        if f.predict_max_s > f.track_timeout_s {
            return bad("filter.predict_max_s must not exceed track_timeout_s".into());
        }
        if !(f.predicted_confidence > 0.0 && f.predicted_confidence <= 1.0) {
            return bad("filter.predicted_confidence must be in (0, 1]".into());
        }
        if f.reacquire_after == 0 {
            return bad("filter.reacquire_after must be at least 1".into());
        }
        self.camera_to_gripper.transform()?;
        Ok(())
    }

    /// The HSV ranges with wrapping hues split in two (`[lo..=180]` and `[0..=hi]`).
    pub fn split_hsv_ranges(&self) -> Vec<HsvRange> {
        let mut out = Vec::with_capacity(self.hsv_ranges.len() * 2);
        for &[lo, hi] in &self.hsv_ranges {
            if lo[0] > hi[0] {
                out.push([lo, [180, hi[1], hi[2]]]);
                out.push([[0, lo[1], lo[2]], hi]);
            } else {
                out.push([lo, hi]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_table_is_the_default_and_valid() {
        let cfg: PerceptionConfig = toml::from_str("").unwrap();
        assert_eq!(cfg, PerceptionConfig::default());
        cfg.validate().unwrap();
        assert_eq!(cfg.hsv_ranges, vec![[[35, 60, 60], [82, 255, 255]]]);
        assert_eq!(cfg.min_contour_points, 10);
        assert_eq!(cfg.depth_statistic, DepthStatistic::NearHalfMedian);
    }

    #[test]
    fn unknown_fields_are_rejected() {
        assert!(toml::from_str::<PerceptionConfig>("hsv_range = []").is_err());
        assert!(toml::from_str::<PerceptionConfig>("[filter]\njump = 1.0").is_err());
        assert!(toml::from_str::<PerceptionConfig>("depth_statistic = \"mean\"").is_err());
    }

    #[test]
    fn bad_values_are_rejected() {
        let mut c = PerceptionConfig::default();
        c.hsv_ranges.clear();
        assert!(c.validate().is_err());
        let mut c = PerceptionConfig::default();
        c.hsv_ranges = vec![[[10, 200, 0], [20, 100, 255]]];
        assert!(c.validate().is_err());
        let mut c = PerceptionConfig::default();
        c.hsv_ranges = vec![[[0, 0, 0], [200, 255, 255]]];
        assert!(c.validate().is_err());
        let mut c = PerceptionConfig::default();
        c.filter.velocity_smoothing = 0.0;
        assert!(c.validate().is_err());
        let mut c = PerceptionConfig::default();
        c.camera_to_gripper.rotation = Some([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]]);
        assert!(c.validate().is_err());
        let mut c = PerceptionConfig::default();
        c.min_depth_m = f64::NAN;
        assert!(c.validate().is_err());
    }

    #[test]
    fn wrapping_hue_is_split() {
        let mut c = PerceptionConfig::default();
        c.hsv_ranges = vec![[[170, 100, 80], [10, 255, 255]]];
        c.validate().unwrap();
        assert_eq!(
            c.split_hsv_ranges(),
            vec![
                [[170, 100, 80], [180, 255, 255]],
                [[0, 100, 80], [10, 255, 255]]
            ]
        );
    }
}
