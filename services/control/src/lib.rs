//! The control math of doggy-rt, one implementation each, shared by the safety supervisor,
//! the PD service, the stand policy, the learned-policy observations, the training env and
//! every HAL (MuJoCo, Go2, the fake): the PD law, the torque clamp, the linear pose ramp and
//! the IMU quaternion geometry (projected gravity, tilt).
//!
//! Pure functions: no bus, no allocation, nothing but glam and the contract's joint order, so
//! a HAL can use them as well as a service. The stand pose and its ramp ([`stand`]) are here
//! for the same reason: the stand task, a learned policy's start-up and the trainer share it. Quaternions are the contract's `[w, x, y, z]`.
//!
//! The operand order of each function is part of its definition: the lockstep trace hashes
//! are bit-for-bit, and a reordered sum rounds differently. Change one only together with
//! the expected hashes.
//!
//! ```
//! use doggy_control::{clamp_torque, pd_torque, projected_gravity, ramp, tilt_deg};
//!
//! // τ = kp(q* − q) + kd(q̇* − q̇) + τ_ff, then clamped to the motor's limit.
//! let tau = pd_torque(20.0f32, 0.5, 1.0, 0.0, 0.1, 0.5, 2.0);
//! assert_eq!(tau, 20.0 * 0.5 + 0.5 * -2.0 + 0.1);
//! assert_eq!(clamp_torque(tau, 5.0), 5.0);
//! assert_eq!(clamp_torque(f32::NAN, 5.0), 0.0);
//!
//! // Halfway through a 2 s ramp from 0 to 1 rad; clamped at the end.
//! assert_eq!(ramp(&[0.0, 1.0], &[1.0, 1.0], 1.0, 2.0), [0.5, 1.0]);
//! assert_eq!(ramp(&[0.0], &[1.0], 9.0, 2.0), [1.0]);
//!
//! // Upright: gravity straight down in the body frame, no tilt.
//! assert_eq!(projected_gravity([1.0, 0.0, 0.0, 0.0]), [0.0, 0.0, -1.0]);
//! assert_eq!(tilt_deg([2.0, 0.0, 0.0, 0.0]), 0.0);
//! ```

pub mod stand;

use std::ops::{Add, Mul, Sub};

use glam::{Quat, Vec3};

/// The float types the PD law and the clamp run in: `f32` (the contract, the supervisor, the
/// Go2 drivers) and `f64` (MuJoCo).
pub trait Real:
    Copy + PartialOrd + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + private::Sealed
{
    /// Zero.
    const ZERO: Self;
    /// Neither infinite nor NaN.
    fn is_finite(self) -> bool;
    /// Restrict to `[lo, hi]`.
    fn clamp(self, lo: Self, hi: Self) -> Self;
    /// Minus `self`.
    fn neg(self) -> Self;
}

mod private {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

macro_rules! real {
    ($t:ty) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            #[inline]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline]
            fn clamp(self, lo: Self, hi: Self) -> Self {
                <$t>::clamp(self, lo, hi)
            }
            #[inline]
            fn neg(self) -> Self {
                -self
            }
        }
    };
}
real!(f32);
real!(f64);

/// The PD law of one joint, unclamped: `τ = kp(q* − q) + kd(q̇* − q̇) + τ_ff`, summed in
/// that order (the supervisor's order, which the trace hashes were recorded with).
/// `q_target`, `dq_target`: the set-points; `q`, `dq`: the measured joint.
#[inline]
pub fn pd_torque<T: Real>(kp: T, kd: T, q_target: T, dq_target: T, tau_ff: T, q: T, dq: T) -> T {
    kp * (q_target - q) + kd * (dq_target - dq) + tau_ff
}

/// Clamp a torque to ±`limit`; anything not finite becomes 0 N·m (never pass garbage to a
/// motor).
#[inline]
pub fn clamp_torque<T: Real>(tau: T, limit: T) -> T {
    if tau.is_finite() {
        tau.clamp(limit.neg(), limit)
    } else {
        T::ZERO
    }
}

/// How far along a linear ramp of `duration` is after `elapsed` (any unit, the same for
/// both): `elapsed / duration` clamped to `[0, 1]`; 1 (done) when `duration` ≤ 0.
#[inline]
pub fn ramp_fraction(elapsed: f32, duration: f32) -> f32 {
    if duration <= 0.0 {
        1.0
    } else {
        (elapsed / duration).clamp(0.0, 1.0)
    }
}

/// The pose `elapsed` into a linear ramp of `duration` from `start` to `goal`, clamped:
/// `(1 − α)·start + α·goal` with `α` = [`ramp_fraction`]`(elapsed, duration)`. Exactly
/// `start` at α = 0 and exactly `goal` from the end on.
#[inline]
pub fn ramp<const N: usize>(
    start: &[f32; N],
    goal: &[f32; N],
    elapsed: f32,
    duration: f32,
) -> [f32; N] {
    let alpha = ramp_fraction(elapsed, duration);
    let mut q = [0.0; N];
    for (i, v) in q.iter_mut().enumerate() {
        *v = (1.0 - alpha) * start[i] + alpha * goal[i];
    }
    q
}

/// `|q|` of a quaternion (w, x, y, z), summed in that order; a unit one is 1.
#[inline]
pub fn quat_norm(q: [f32; 4]) -> f32 {
    (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt()
}

/// The contract's quaternion `[w, x, y, z]` as a glam [`Quat`], as given (not normalised).
#[inline]
pub fn to_quat(q: [f32; 4]) -> Quat {
    Quat::from_xyzw(q[1], q[2], q[3], q[0])
}

/// The contract's quaternion `[w, x, y, z]` as a unit glam [`Quat`]: divided by
/// [`quat_norm`], the identity when that is not above 1e-6 (no orientation).
#[inline]
pub fn unit_quat(q: [f32; 4]) -> Quat {
    let n = quat_norm(q);
    if n > 1e-6 {
        Quat::from_xyzw(q[1] / n, q[2] / n, q[3] / n, q[0] / n)
    } else {
        Quat::IDENTITY
    }
}

/// `v` rotated by the unit quaternion `q` (body → world).
#[inline]
pub fn rotate(q: Quat, v: Vec3) -> Vec3 {
    rotate_signed(q, v, 1.0)
}

/// `v` rotated by the inverse of the unit quaternion `q` (world → body).
#[inline]
pub fn rotate_inverse(q: Quat, v: Vec3) -> Vec3 {
    rotate_signed(q, v, -1.0)
}

/// `v' = v (2w² − 1) + 2w (u × v)·sign + 2u (u · v)`, u the vector part of `q`; sign −1
/// rotates by the conjugate. Not glam's `q * v`: that one evaluates
/// `v (w² − |u|²) + 2u (u · v) + 2w (u × v)` with a SIMD dot product, which rounds
/// differently, and the policy observations built from this one feed the trace hashes.
#[inline]
fn rotate_signed(q: Quat, v: Vec3, sign: f32) -> Vec3 {
    let w = q.w;
    let u = q.xyz();
    let a = 2.0 * w * w - 1.0;
    v * a + 2.0 * w * u.cross(v) * sign + 2.0 * u * u.dot(v)
}

/// [`rotate`] on the contract's arrays: `v` rotated by `q` (w, x, y, z), which is used as
/// given (a unit quaternion).
#[inline]
pub fn quat_rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    rotate(to_quat(q), Vec3::from_array(v)).to_array()
}

/// [`rotate_inverse`] on the contract's arrays: `v` rotated by the inverse of `q`
/// (w, x, y, z), which is used as given (a unit quaternion).
#[inline]
pub fn quat_rotate_inverse(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    rotate_inverse(to_quat(q), Vec3::from_array(v)).to_array()
}

/// Gravity's direction (0, 0, −1) in the body frame of a base with orientation `q`
/// (w, x, y, z, normalised here; no orientation counts as upright). The one definition the
/// policy observations, the training env's rewards and the tilt all use.
#[inline]
pub fn projected_gravity(q: [f32; 4]) -> [f32; 3] {
    rotate_inverse(unit_quat(q), Vec3::NEG_Z).to_array()
}

/// cos of the base tilt: the world z component of the body's z axis, which is minus the z
/// of [`projected_gravity`]. 1 upright, 0 on its side, −1 upside down.
#[inline]
pub fn cos_tilt(q: [f32; 4]) -> f32 {
    -projected_gravity(q)[2]
}

/// Tilt of the base from upright, degrees, from the IMU quaternion (w, x, y, z), normalised:
/// the angle between the body's z axis and the world's, from [`cos_tilt`]. The one
/// definition the safety trip, the run monitor, eval's referee, `doggy-rt top` and the
/// report's series all use, so they cannot disagree about a fall.
#[inline]
pub fn tilt_deg(q: [f32; 4]) -> f64 {
    f64::from(cos_tilt(q).clamp(-1.0, 1.0)).acos().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axis_angle(axis: [f32; 3], angle: f32) -> [f32; 4] {
        let (s, c) = (angle / 2.0).sin_cos();
        [c, axis[0] * s, axis[1] * s, axis[2] * s]
    }

    fn close(a: [f32; 3], b: [f32; 3]) -> bool {
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-5)
    }

    #[test]
    fn the_rotation_is_glams_up_to_rounding() {
        let mut seed = 1u32;
        let mut r = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        };
        for _ in 0..1000 {
            let q = [r(), r(), r(), r()];
            let v = [r(), r(), r()];
            let g = unit_quat(q);
            let unit = [g.w, g.x, g.y, g.z];
            let v3 = Vec3::from_array(v);
            assert!(close(quat_rotate(unit, v), (g * v3).to_array()));
            assert!(close(
                quat_rotate_inverse(unit, v),
                (g.inverse() * v3).to_array()
            ));
            assert!(close(
                projected_gravity(q),
                (g.inverse() * Vec3::NEG_Z).to_array()
            ));
        }
    }

    #[test]
    fn tilt_from_the_projected_gravity() {
        assert_eq!(cos_tilt([1.0, 0.0, 0.0, 0.0]), 1.0);
        assert_eq!(
            cos_tilt([0.0, 0.0, 0.0, 0.0]),
            1.0,
            "no orientation: upright"
        );
        let t = 0.6f32;
        let q = axis_angle([1.0, 0.0, 0.0], t);
        assert!((cos_tilt(q) - t.cos()).abs() < 1e-6);
        assert!((tilt_deg(q.map(|v| v * 3.0)) - f64::from(t).to_degrees()).abs() < 1e-3);
        // Yaw is not tilt; upside down is 180°.
        assert!(tilt_deg(axis_angle([0.0, 0.0, 1.0], 2.0)) < 1e-3);
        assert!((tilt_deg([0.0, 1.0, 0.0, 0.0]) - 180.0).abs() < 1e-9);
        assert_eq!(quat_norm([0.0, 3.0, 0.0, 4.0]), 5.0);
    }

    #[test]
    fn pd_law_in_both_precisions() {
        assert_eq!(pd_torque(10.0f32, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0), 5.0);
        assert_eq!(pd_torque(10.0f64, 1.0, 0.0, 0.0, 2.0, 0.0, 3.0), -1.0);
        assert_eq!(clamp_torque(-9.0f64, 4.0), -4.0);
        assert_eq!(clamp_torque(f64::INFINITY, 4.0), 0.0);
    }

    #[test]
    fn ramp_ends() {
        let (s, g) = ([0.3f32, -1.1], [0.7f32, 2.9]);
        assert_eq!(ramp(&s, &g, 0.0, 1.5), s);
        assert_eq!(ramp(&s, &g, -1.0, 1.5), s);
        assert_eq!(ramp(&s, &g, 1.5, 1.5), g);
        assert_eq!(ramp(&s, &g, 0.0, 0.0), g, "no ramp: at the goal at once");
        assert_eq!(ramp_fraction(3.0, 4.0), 0.75);
    }
}
