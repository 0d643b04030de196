//! Pinhole deprojection and the camera→gripper transform.
//!
//! Frames: the camera *optical* frame is OpenCV's and MuJoCo-render's (x right, y down,
//! z forward along the optical axis); the gripper frame is the mouth site's (x forward,
//! y left, z up, the base's orientation).

use doggy_contract::CameraHeader;

use crate::PerceptionError;

/// Pinhole intrinsics, pixels; pixel centres at integer coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
}

impl Intrinsics {
    /// The intrinsics of a frame header, if they are usable (finite, positive focal lengths).
    pub fn from_header(h: &CameraHeader) -> Option<Self> {
        let k = Self {
            fx: f64::from(h.fx),
            fy: f64::from(h.fy),
            cx: f64::from(h.cx),
            cy: f64::from(h.cy),
        };
        let ok = k.fx.is_finite()
            && k.fy.is_finite()
            && k.cx.is_finite()
            && k.cy.is_finite()
            && k.fx > 0.0
            && k.fy > 0.0;
        ok.then_some(k)
    }

    /// The point at depth `z` (along the optical axis) seen at pixel `(u, v)`, optical frame.
    pub fn deproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }

    /// The ray through pixel `(u, v)`, scaled to z = 1.
    pub fn ray(&self, u: f64, v: f64) -> [f64; 3] {
        self.deproject(u, v, 1.0)
    }

    /// Pixel of an optical-frame point in front of the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        (p[2] > 1e-6).then(|| {
            [
                self.fx * p[0] / p[2] + self.cx,
                self.fy * p[1] / p[2] + self.cy,
            ]
        })
    }
}

/// A rotation matrix, row-major: `out = M · in`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotation(pub [[f64; 3]; 3]);

/// Columns: the optical axes (x right, y down, z forward) in the camera body frame
/// (x forward, y left, z up).
const OPTICAL_IN_BODY: [[f64; 3]; 3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];

impl Rotation {
    /// Identity.
    pub const IDENTITY: Self = Self([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);

    /// A checked rotation matrix (orthonormal within 1e-3, determinant +1).
    pub fn from_matrix(m: [[f64; 3]; 3]) -> Result<Self, PerceptionError> {
        let r = Self(m);
        if !m.iter().flatten().all(|x| x.is_finite()) {
            return Err(PerceptionError::Config("rotation must be finite".into()));
        }
        let mtm = r.transpose().mul(&r);
        for (i, row) in mtm.0.iter().enumerate() {
            for (j, x) in row.iter().enumerate() {
                let want = if i == j { 1.0 } else { 0.0 };
                if (x - want).abs() > 1e-3 {
                    return Err(PerceptionError::Config(format!(
                        "rotation is not orthonormal (RᵀR[{i}][{j}] = {x:.4})"
                    )));
                }
            }
        }
        if r.det() < 0.0 {
            return Err(PerceptionError::Config(
                "rotation has determinant -1 (a reflection: check an axis sign)".into(),
            ));
        }
        Ok(r)
    }

    /// `Rz(yaw)·Ry(pitch)·Rx(roll)`, radians.
    pub fn from_rpy(roll: f64, pitch: f64, yaw: f64) -> Self {
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let (sy, cy) = yaw.sin_cos();
        Self([
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ])
    }

    /// Optical frame → parent frame, for a camera body at roll/pitch/yaw (degrees) in the
    /// parent (see [`crate::config::CameraToGripper::rpy_deg`]).
    pub fn optical_from_body_rpy_deg(rpy_deg: [f64; 3]) -> Self {
        let [r, p, y] = rpy_deg.map(f64::to_radians);
        Self::from_rpy(r, p, y).mul(&Self(OPTICAL_IN_BODY))
    }

    /// Matrix product `self · other`.
    pub fn mul(&self, o: &Self) -> Self {
        let mut out = [[0.0; 3]; 3];
        for (i, row) in out.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = (0..3).map(|k| self.0[i][k] * o.0[k][j]).sum();
            }
        }
        Self(out)
    }

    /// Transpose (the inverse of a rotation).
    pub fn transpose(&self) -> Self {
        let m = self.0;
        Self([
            [m[0][0], m[1][0], m[2][0]],
            [m[0][1], m[1][1], m[2][1]],
            [m[0][2], m[1][2], m[2][2]],
        ])
    }

    /// Determinant.
    pub fn det(&self) -> f64 {
        let m = self.0;
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    }

    /// `M · v`.
    pub fn apply(&self, v: [f64; 3]) -> [f64; 3] {
        let m = self.0;
        [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
    }
}

/// A rigid transform: `out = R · in + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Rotation.
    pub rotation: Rotation,
    /// Translation (the source frame's origin in the target frame).
    pub translation: [f64; 3],
}

impl Transform {
    /// Maps a point.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = self.rotation.apply(p);
        [0, 1, 2].map(|i| r[i] + self.translation[i])
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        let t = rt.apply(self.translation);
        Self {
            rotation: rt,
            translation: t.map(|x| -x),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn level_camera_maps_optical_axes_to_body_axes() {
        let r = Rotation::optical_from_body_rpy_deg([0.0; 3]);
        assert!(close(r.apply([0.0, 0.0, 1.0]), [1.0, 0.0, 0.0], 1e-12)); // z fwd → x fwd
        assert!(close(r.apply([1.0, 0.0, 0.0]), [0.0, -1.0, 0.0], 1e-12)); // x right → −y
        assert!(close(r.apply([0.0, 1.0, 0.0]), [0.0, 0.0, -1.0], 1e-12)); // y down → −z
        assert!((r.det() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn pitched_camera_matches_the_sim_model_axes() {
        // go2_doggybot.xml: xyaxes="0 -1 0 0.2588 0 0.9659" (MuJoCo camera x right, y up,
        // looking along −z).
        let r = Rotation::optical_from_body_rpy_deg([0.0, 15.0, 0.0]);
        let x = [0.0, -1.0, 0.0];
        let y_up = [0.2588, 0.0, 0.9659];
        let z_back = [
            x[1] * y_up[2] - x[2] * y_up[1],
            x[2] * y_up[0] - x[0] * y_up[2],
            x[0] * y_up[1] - x[1] * y_up[0],
        ];
        assert!(close(r.apply([1.0, 0.0, 0.0]), x, 1e-4));
        assert!(close(r.apply([0.0, 1.0, 0.0]), y_up.map(|a| -a), 1e-4));
        assert!(close(r.apply([0.0, 0.0, 1.0]), z_back.map(|a| -a), 1e-4));
        Rotation::from_matrix(r.0).unwrap();
    }

    #[test]
    fn deproject_then_transform_a_known_point() {
        let k = Intrinsics {
            fx: 433.0,
            fy: 433.0,
            cx: 319.5,
            cy: 239.5,
        };
        let t = Transform {
            rotation: Rotation::optical_from_body_rpy_deg([0.0, 15.0, 0.0]),
            translation: [-0.40, 0.0, 0.15],
        };
        // A point 1.2 m in front of the mouth, 0.1 m left, 0.05 m up.
        let g = [1.2, 0.1, 0.05];
        let cam = t.inverse().apply(g);
        let [u, v] = k.project(cam).unwrap();
        let back = t.apply(k.deproject(u, v, cam[2]));
        assert!(close(back, g, 1e-9), "{back:?}");
        // By hand: relative to the camera the point is (1.6, 0.1, −0.1) in the gripper
        // frame; the optical axis is (cos15°, 0, −sin15°), so z = 1.6·cos15° + 0.1·sin15°.
        let z = 0.965_925_8 * 1.6 + 0.258_819 * 0.1;
        assert!((cam[2] - z).abs() < 1e-6, "{} vs {z}", cam[2]);
        // Left of the camera is image left: u < cx; above the optical axis: v < cy.
        assert!(u < 319.5 && (u - (319.5 - 433.0 * 0.1 / z)).abs() < 1e-3);
        // The principal point deprojects onto the optical axis.
        let c = t.apply(k.deproject(319.5, 239.5, 1.0));
        assert!(close(c, [-0.40 + 0.965_925_8, 0.0, 0.15 - 0.258_819], 1e-6));
    }

    #[test]
    fn rotations_are_checked() {
        assert!(Rotation::from_matrix(Rotation::IDENTITY.0).is_ok());
        assert!(
            Rotation::from_matrix([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]).is_err()
        );
        assert!(
            Rotation::from_matrix([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).is_err()
        );
        assert!(Rotation::from_matrix([[f64::NAN; 3]; 3]).is_err());
    }

    #[test]
    fn header_intrinsics_are_checked() {
        let mut h = CameraHeader::default();
        assert!(Intrinsics::from_header(&h).is_none());
        h.fx = 400.0;
        h.fy = 400.0;
        h.cx = 319.5;
        h.cy = 239.5;
        assert!(Intrinsics::from_header(&h).is_some());
        h.fy = f32::INFINITY;
        assert!(Intrinsics::from_header(&h).is_none());
    }
}
