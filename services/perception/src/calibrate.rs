//! The camera's pose in the mouth frame from the ball itself: the detector's camera-frame
//! positions of the ball at known mouth-frame points, solved for the rigid transform that
//! maps the first onto the second by least squares (Kabsch/Umeyama without scale: the SVD of
//! the points' cross-covariance, `nalgebra`), with each point's residual and the RMS, and the
//! `[perception.camera_to_gripper]` block that configures it.
//!
//! A set that does not fix a rotation is refused: fewer than [`MIN_POINTS`] points, or points
//! (on either side) that lie on one line — a rotation about that line would fit them all.
//!
//! ```
//! use doggy_perception::calibrate::{solve, Correspondence};
//! use doggy_perception::geometry::{Rotation, Transform};
//! // A camera 0.4 m behind and 0.15 m above the mouth, pitched down 15°.
//! let truth = Transform {
//!     rotation: Rotation::optical_from_body_rpy_deg([0.0, 15.0, 0.0]),
//!     translation: [-0.40, 0.0, 0.15],
//! };
//! let mouth = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.3, 0.0], [2.0, -0.3, 0.2]];
//! let points: Vec<Correspondence> = mouth
//!     .iter()
//!     .map(|&m| Correspondence { camera_m: truth.inverse().apply(m), mouth_m: m })
//!     .collect();
//! let fit = solve(&points).unwrap();
//! assert!(fit.rms_m < 1e-9);
//! assert!((fit.transform.translation[0] + 0.40).abs() < 1e-9);
//! assert!(fit.rotation_error_deg(&truth.rotation) < 1e-6);
//! ```

use nalgebra::{Matrix3, Vector3};

use crate::geometry::{Rotation, Transform};

/// Fewest points a calibration takes: three fix the pose, the fourth checks it.
pub const MIN_POINTS: usize = 4;

/// A point set whose spread across its second direction is below this fraction of its spread
/// along the first is taken as a line (1 cm off a 1 m line is 1 %).
const MIN_SPREAD_RATIO: f64 = 0.01;

/// One ball position seen by the camera and known in the mouth frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// The ball's centre in the camera optical frame (x right, y down, z forward), m.
    pub camera_m: [f64; 3],
    /// The same point in the mouth (gripper) frame (x forward, y left, z up), m.
    pub mouth_m: [f64; 3],
}

/// Why a point set was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// Too few points.
    #[error("{got} points: a camera calibration needs at least {MIN_POINTS} (three fix the pose, a fourth checks it)")]
    TooFew {
        /// Points given.
        got: usize,
    },
    /// The points lie on one line (or one point): the rotation about it is free.
    #[error("the {side} points lie on one line (spread across it {across_mm:.1} mm, along it {along_mm:.0} mm): add points off that line, to the side or at another height")]
    Collinear {
        /// `mouth` or `camera`.
        side: &'static str,
        /// RMS distance from the line, mm.
        across_mm: f64,
        /// RMS distance along the line, mm.
        along_mm: f64,
    },
    /// A coordinate is NaN or infinite.
    #[error("point {index}: a coordinate is not a finite number")]
    NotFinite {
        /// Index in the set (from 0).
        index: usize,
    },
}

/// The solved pose and how well it fits.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Camera optical frame → mouth frame.
    pub transform: Transform,
    /// `|transform(camera_m) − mouth_m|` of each point, m, in the order given.
    pub residuals_m: Vec<f64>,
    /// Root mean square of the residuals, m.
    pub rms_m: f64,
}

fn vector(p: [f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

/// RMS spread of `points` around their centroid along their first and second principal
/// directions.
fn spread(points: &[Vector3<f64>], centroid: &Vector3<f64>) -> (f64, f64) {
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - centroid;
        cov += d * d.transpose();
    }
    let n = points.len() as f64;
    let mut eig: Vec<f64> = cov
        .symmetric_eigenvalues()
        .iter()
        .map(|l| l.max(0.0))
        .collect();
    eig.sort_by(|a, b| b.total_cmp(a));
    ((eig[0] / n).sqrt(), (eig[1] / n).sqrt())
}

fn refuse_a_line(
    side: &'static str,
    points: &[Vector3<f64>],
    centroid: &Vector3<f64>,
) -> Result<(), CalibrationError> {
    let (along, across) = spread(points, centroid);
    if across <= MIN_SPREAD_RATIO * along || along == 0.0 {
        return Err(CalibrationError::Collinear {
            side,
            across_mm: across * 1e3,
            along_mm: along * 1e3,
        });
    }
    Ok(())
}

/// The rigid transform camera → mouth that best maps every `camera_m` onto its `mouth_m`
/// (least squares over all points).
pub fn solve(points: &[Correspondence]) -> Result<Calibration, CalibrationError> {
    if points.len() < MIN_POINTS {
        return Err(CalibrationError::TooFew { got: points.len() });
    }
    if let Some(index) = points
        .iter()
        .position(|p| !p.camera_m.iter().chain(&p.mouth_m).all(|x| x.is_finite()))
    {
        return Err(CalibrationError::NotFinite { index });
    }
    let cam: Vec<Vector3<f64>> = points.iter().map(|p| vector(p.camera_m)).collect();
    let mouth: Vec<Vector3<f64>> = points.iter().map(|p| vector(p.mouth_m)).collect();
    let n = points.len() as f64;
    let cam_c = cam.iter().sum::<Vector3<f64>>() / n;
    let mouth_c = mouth.iter().sum::<Vector3<f64>>() / n;
    refuse_a_line("mouth", &mouth, &mouth_c)?;
    refuse_a_line("camera", &cam, &cam_c)?;
    // Cross-covariance H = Σ (c − c̄)(m − m̄)ᵀ = U S Vᵀ; the rotation is V D Uᵀ, D flipping
    // the last axis when V Uᵀ would be a reflection.
    let mut h = Matrix3::zeros();
    for (c, m) in cam.iter().zip(&mouth) {
        h += (c - cam_c) * (m - mouth_c).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        unreachable!("nalgebra's SVD returns U and Vᵀ when asked for them");
    };
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let t = mouth_c - r * cam_c;
    let transform = Transform {
        rotation: Rotation([0, 1, 2].map(|i| [0, 1, 2].map(|j| r[(i, j)]))),
        translation: [t[0], t[1], t[2]],
    };
    let residuals_m: Vec<f64> = points
        .iter()
        .map(|p| {
            let got = transform.apply(p.camera_m);
            (0..3)
                .map(|i| (got[i] - p.mouth_m[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let rms_m = (residuals_m.iter().map(|r| r * r).sum::<f64>() / n).sqrt();
    Ok(Calibration {
        transform,
        residuals_m,
        rms_m,
    })
}

/// The angle of the rotation `a · bᵀ` (how far apart two rotations are), degrees.
pub fn angle_between_deg(a: &Rotation, b: &Rotation) -> f64 {
    // atan2(sin θ, cos θ) from the skew and the trace of R = a·bᵀ: exact near 0, where
    // acos of the trace alone loses half the digits.
    let m = a.mul(&b.transpose()).0;
    let cos = (m[0][0] + m[1][1] + m[2][2] - 1.0) / 2.0;
    let skew = [m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]];
    let sin = skew.iter().map(|x| x * x).sum::<f64>().sqrt() / 2.0;
    sin.atan2(cos).to_degrees()
}

impl Calibration {
    /// How far the solved rotation is from `other`, degrees.
    pub fn rotation_error_deg(&self, other: &Rotation) -> f64 {
        angle_between_deg(&self.transform.rotation, other)
    }

    /// The camera body's roll / pitch / yaw in the mouth frame, degrees (the form of
    /// `rpy_deg`), recovered from the optical rotation.
    pub fn rpy_deg(&self) -> [f64; 3] {
        // body = optical · OPTICAL_IN_BODYᵀ; then Rz(yaw)·Ry(pitch)·Rx(roll) read back.
        let optical_in_body = Rotation::optical_from_body_rpy_deg([0.0; 3]);
        let b = self.transform.rotation.mul(&optical_in_body.transpose()).0;
        let pitch = (-b[2][0]).clamp(-1.0, 1.0).asin();
        let roll = b[2][1].atan2(b[2][2]);
        let yaw = b[1][0].atan2(b[0][0]);
        [roll, pitch, yaw].map(f64::to_degrees)
    }

    /// The `[perception.camera_to_gripper]` block of this pose, ready to paste into a
    /// runtime config (the full rotation, and the RMS as a comment).
    pub fn config_block(&self) -> String {
        let t = self.transform.translation;
        let r = self.transform.rotation.0;
        let rpy = self.rpy_deg();
        let row = |i: usize| format!("[{:.6}, {:.6}, {:.6}]", r[i][0], r[i][1], r[i][2]);
        format!(
            "# doggy-rt calibrate-camera: {} points, RMS residual {:.1} mm\n\
             # (camera body roll/pitch/yaw {:.2}° / {:.2}° / {:.2}°)\n\
             [perception.camera_to_gripper]\n\
             translation_m = [{:.4}, {:.4}, {:.4}]\n\
             rotation = [{}, {}, {}]\n",
            self.residuals_m.len(),
            self.rms_m * 1e3,
            rpy[0],
            rpy[1],
            rpy[2],
            t[0],
            t[1],
            t[2],
            row(0),
            row(1),
            row(2),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CameraToGripper;

    fn truth() -> Transform {
        Transform {
            rotation: Rotation::optical_from_body_rpy_deg([1.5, 17.0, -2.0]),
            translation: [-0.38, 0.01, 0.16],
        }
    }

    fn seen_from(t: &Transform, mouth: &[[f64; 3]]) -> Vec<Correspondence> {
        mouth
            .iter()
            .map(|&m| Correspondence {
                camera_m: t.inverse().apply(m),
                mouth_m: m,
            })
            .collect()
    }

    const LAYOUT: [[f64; 3]; 6] = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [2.0, 0.0, 0.0],
        [1.0, 0.3, 0.0],
        [1.0, -0.3, 0.0],
        [1.5, 0.0, 0.25],
    ];

    #[test]
    fn noise_free_points_recover_the_pose_and_the_block_configures_it() {
        let fit = solve(&seen_from(&truth(), &LAYOUT)).unwrap();
        assert!(fit.rms_m < 1e-9, "{}", fit.rms_m);
        assert!(fit.rotation_error_deg(&truth().rotation) < 1e-7);
        let rpy = fit.rpy_deg();
        for (got, want) in rpy.iter().zip([1.5, 17.0, -2.0]) {
            assert!((got - want).abs() < 1e-6, "{rpy:?}");
        }
        // The printed block parses as the config section and gives back the same transform.
        let block = fit.config_block();
        let table: toml::Table = toml::from_str(&block).unwrap();
        let section = table["perception"]["camera_to_gripper"].clone();
        let parsed: CameraToGripper = section.try_into().unwrap();
        let back = parsed.transform().unwrap();
        assert!(angle_between_deg(&back.rotation, &truth().rotation) < 1e-3);
        for i in 0..3 {
            assert!((back.translation[i] - truth().translation[i]).abs() < 1e-4);
        }
    }

    #[test]
    fn a_wrong_point_shows_in_its_residual() {
        let mut pts = seen_from(&truth(), &LAYOUT);
        pts[3].mouth_m[1] += 0.05; // taped 5 cm off
        let fit = solve(&pts).unwrap();
        let worst = fit
            .residuals_m
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert_eq!(worst, 3);
        assert!(fit.rms_m > 0.01);
    }

    #[test]
    fn degenerate_sets_are_refused_with_the_reason() {
        let pts = seen_from(&truth(), &LAYOUT[..3]);
        assert_eq!(solve(&pts), Err(CalibrationError::TooFew { got: 3 }));
        // Four points straight ahead: the roll about that line is free.
        let line = [
            [0.5, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.5, 0.0, 0.0],
            [2.0, 0.0, 0.0],
        ];
        let err = solve(&seen_from(&truth(), &line)).unwrap_err();
        assert!(
            matches!(err, CalibrationError::Collinear { side: "mouth", .. }),
            "{err}"
        );
        assert!(err.to_string().contains("one line"));
        let mut pts = seen_from(&truth(), &LAYOUT);
        pts[2].camera_m[0] = f64::NAN;
        assert_eq!(solve(&pts), Err(CalibrationError::NotFinite { index: 2 }));
    }
}
