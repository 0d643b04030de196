//! The chase view: a third-person camera that follows the robot from behind and to the side,
//! aimed between the robot and the ball so both stay in the picture. Pure geometry, fed the
//! base pose and ball position of each frame; smoothed from frame to frame (deterministic).

/// Where the chase camera looks from, as MuJoCo's free camera takes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FreeCamera {
    /// Point looked at, world, m.
    pub lookat: [f64; 3],
    /// Distance from the point, m.
    pub distance: f64,
    /// Heading of the viewing direction, degrees (0: looking along world +x).
    pub azimuth_deg: f64,
    /// Pitch of the viewing direction, degrees (negative: looking down).
    pub elevation_deg: f64,
}

/// The chase camera's settings and smoothing state.
#[derive(Debug, Clone)]
pub struct Chase {
    /// Offset of the viewing direction from the robot's heading, degrees (behind-left).
    pub azimuth_offset_deg: f64,
    /// Pitch, degrees.
    pub elevation_deg: f64,
    /// Smallest distance, m.
    pub min_distance_m: f64,
    /// Beyond this distance from the robot the ball is not kept in view, m.
    pub ball_range_m: f64,
    /// Per-frame smoothing of heading and aim point, 0–1 (1: no smoothing).
    pub smoothing: f64,
    state: Option<FreeCamera>,
}

impl Default for Chase {
    fn default() -> Self {
        Self {
            azimuth_offset_deg: 35.0,
            elevation_deg: -22.0,
            min_distance_m: 1.5,
            ball_range_m: 3.0,
            smoothing: 0.25,
            state: None,
        }
    }
}

fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

impl Chase {
    /// The camera for this frame: `base` position, `yaw` (rad) of the robot, `ball` position.
    pub fn update(&mut self, base: [f64; 3], yaw: f64, ball: Option<[f64; 3]>) -> FreeCamera {
        let mut aim = base;
        let mut distance = self.min_distance_m;
        if let Some(b) = ball {
            let d = ((b[0] - base[0]).powi(2) + (b[1] - base[1]).powi(2)).sqrt();
            if d < self.ball_range_m {
                for (a, (p, q)) in aim.iter_mut().zip(base.iter().zip(b)) {
                    *a = p + 0.35 * (q - p);
                }
                distance = self.min_distance_m.max(0.9 + 1.1 * d);
            }
        }
        aim[2] = aim[2].max(0.15);
        let azimuth = yaw.to_degrees() + self.azimuth_offset_deg;
        let target = FreeCamera {
            lookat: aim,
            distance,
            azimuth_deg: wrap_deg(azimuth),
            elevation_deg: self.elevation_deg,
        };
        let a = self.smoothing.clamp(0.0, 1.0);
        let next = match self.state {
            None => target,
            Some(prev) => {
                let mut lookat = prev.lookat;
                for (l, t) in lookat.iter_mut().zip(target.lookat) {
                    *l += a * (t - *l);
                }
                FreeCamera {
                    lookat,
                    distance: prev.distance + a * (target.distance - prev.distance),
                    azimuth_deg: wrap_deg(
                        prev.azimuth_deg + a * wrap_deg(target.azimuth_deg - prev.azimuth_deg),
                    ),
                    elevation_deg: target.elevation_deg,
                }
            }
        };
        self.state = Some(next);
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn looks_between_robot_and_ball_and_turns_smoothly() {
        let mut c = Chase::default();
        let cam = c.update([0.0, 0.0, 0.3], 0.0, Some([1.0, 0.0, 0.5]));
        assert!((cam.lookat[0] - 0.35).abs() < 1e-9);
        assert!(cam.distance >= 1.5);
        assert_eq!(cam.azimuth_deg, 35.0);
        // The robot turns left by 90°: the camera follows a quarter of the way per frame.
        let cam = c.update([0.0, 0.0, 0.3], std::f64::consts::FRAC_PI_2, None);
        assert!(
            (cam.azimuth_deg - (35.0 + 0.25 * 90.0)).abs() < 1e-9,
            "{cam:?}"
        );
        // Across ±180° it takes the short way round.
        let mut c = Chase::default();
        c.update([0.0; 3], 140f64.to_radians(), None);
        let cam = c.update([0.0; 3], (-140f64).to_radians(), None);
        assert!(
            cam.azimuth_deg < -150.0 || cam.azimuth_deg > 175.0,
            "{cam:?}"
        );
        // A far ball is not chased.
        let mut c = Chase::default();
        let cam = c.update([0.0, 0.0, 0.3], 0.0, Some([10.0, 0.0, 0.0]));
        assert_eq!(cam.lookat, [0.0, 0.0, 0.3]);
    }
}
