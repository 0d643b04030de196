//! Validated decoding of bytes that cross a trust boundary: a [`LowState`] from another
//! process or a robot bridge, a [`CameraHeader`] from a camera driver. Every function returns
//! an error for any input, never panics (they are fuzzed: `fuzz/`).

use doggy_contract::{
    CameraHeader, Command, CommandMode, LowState, Target, CAMERA_HEIGHT, CAMERA_PIXELS,
    CAMERA_WIDTH,
};

use crate::supervisor::QUAT_NORM_TOLERANCE;
use doggy_control::quat_norm;

/// Largest |q| a joint can plausibly report, rad (a few turns; anything beyond is garbage).
pub const MAX_PLAUSIBLE_Q: f32 = 4.0 * std::f32::consts::PI;
/// Largest plausible |q̇|, rad/s.
pub const MAX_PLAUSIBLE_DQ: f32 = 1000.0;
/// Largest plausible |τ|, N·m.
pub const MAX_PLAUSIBLE_TAU: f32 = 1000.0;
/// Farthest plausible target, m (the depth camera sees a few metres).
pub const MAX_PLAUSIBLE_TARGET_M: f32 = 100.0;
/// Largest plausible commanded speed or yaw rate, m/s or rad/s.
pub const MAX_PLAUSIBLE_COMMAND: f32 = 10.0;

/// Why bytes were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// Wrong number of bytes.
    #[error("expected {expected} bytes, got {got}")]
    Length {
        /// Size of the message.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// Padding bytes that must be zero are not.
    #[error("padding bytes are not zero")]
    Padding,
    /// A field holds a value no robot or camera produces.
    #[error("implausible {field}: {why}")]
    Implausible {
        /// Field name.
        field: &'static str,
        /// What is wrong.
        why: &'static str,
    },
}

fn implausible(field: &'static str, why: &'static str) -> DecodeError {
    DecodeError::Implausible { field, why }
}

/// A [`LowState`] from exactly `size_of::<LowState>()` bytes (any alignment), checked with
/// [`check_low_state`].
pub fn decode_low_state(bytes: &[u8]) -> Result<LowState, DecodeError> {
    let expected = std::mem::size_of::<LowState>();
    if bytes.len() != expected {
        return Err(DecodeError::Length {
            expected,
            got: bytes.len(),
        });
    }
    // The two trailing bytes are the private padding.
    if bytes[expected - 2..].iter().any(|b| *b != 0) {
        return Err(DecodeError::Padding);
    }
    let state: LowState =
        bytemuck::try_pod_read_unaligned(bytes).map_err(|_| DecodeError::Length {
            expected,
            got: bytes.len(),
        })?;
    check_low_state(&state)?;
    Ok(state)
}

/// Plausibility of a robot state: every number finite and within physical bounds, a unit
/// quaternion, flags that are flags.
pub fn check_low_state(s: &LowState) -> Result<(), DecodeError> {
    let within = |v: &[f32], max: f32| v.iter().all(|x| x.is_finite() && x.abs() <= max);
    if !within(&s.q, MAX_PLAUSIBLE_Q) {
        return Err(implausible("q", "not finite or beyond 4π rad"));
    }
    if !within(&s.dq, MAX_PLAUSIBLE_DQ) {
        return Err(implausible("dq", "not finite or beyond 1000 rad/s"));
    }
    if !within(&s.tau_est, MAX_PLAUSIBLE_TAU) {
        return Err(implausible("tau_est", "not finite or beyond 1000 N·m"));
    }
    if !within(&s.imu.gyro, MAX_PLAUSIBLE_DQ) {
        return Err(implausible("imu.gyro", "not finite or beyond 1000 rad/s"));
    }
    if !within(&s.imu.accel, 1e4) {
        return Err(implausible("imu.accel", "not finite or beyond 1e4 m/s²"));
    }
    if !within(&s.foot_force, 1e5) {
        return Err(implausible("foot_force", "not finite or beyond 1e5 N"));
    }
    if !within(&s.base_lin_vel, 100.0) {
        return Err(implausible("base_lin_vel", "not finite or beyond 100 m/s"));
    }
    if !within(&s.imu.quat, 2.0) {
        return Err(implausible("imu.quat", "not finite"));
    }
    if (quat_norm(s.imu.quat) - 1.0).abs() > QUAT_NORM_TOLERANCE {
        return Err(implausible("imu.quat", "not a unit quaternion"));
    }
    if s.base_lin_vel_valid > 1 {
        return Err(implausible("base_lin_vel_valid", "not 0 or 1"));
    }
    if s.damping > 2 {
        return Err(implausible("damping", "not 0, 1 or 2"));
    }
    Ok(())
}

/// A [`CameraHeader`] from exactly `size_of::<CameraHeader>()` bytes, checked with
/// [`check_camera_header`].
pub fn decode_camera_header(bytes: &[u8]) -> Result<CameraHeader, DecodeError> {
    let expected = std::mem::size_of::<CameraHeader>();
    if bytes.len() != expected {
        return Err(DecodeError::Length {
            expected,
            got: bytes.len(),
        });
    }
    if bytes[expected - 4..].iter().any(|b| *b != 0) {
        return Err(DecodeError::Padding);
    }
    let header: CameraHeader =
        bytemuck::try_pod_read_unaligned(bytes).map_err(|_| DecodeError::Length {
            expected,
            got: bytes.len(),
        })?;
    check_camera_header(&header)?;
    Ok(header)
}

/// A frame header a consumer can use: geometry inside the fixed buffers, positive finite
/// intrinsics with the principal point inside the image, a positive depth scale, and time
/// stamps in order (capture ≤ ready, capture ≤ publish).
pub fn check_camera_header(h: &CameraHeader) -> Result<(), DecodeError> {
    let (w, hh) = (h.width as usize, h.height as usize);
    if !(8..=CAMERA_WIDTH).contains(&w) {
        return Err(implausible("width", "not in 8..=640"));
    }
    if !(8..=CAMERA_HEIGHT).contains(&hh) {
        return Err(implausible("height", "not in 8..=480"));
    }
    if w * hh > CAMERA_PIXELS {
        return Err(implausible(
            "width × height",
            "larger than the frame buffer",
        ));
    }
    for (field, v) in [("fx", h.fx), ("fy", h.fy)] {
        if !(v.is_finite() && v > 0.0 && v < 1e6) {
            return Err(implausible(field, "not a positive finite focal length"));
        }
    }
    if !(h.cx.is_finite() && h.cx >= 0.0 && h.cx <= w as f32) {
        return Err(implausible("cx", "outside the image"));
    }
    if !(h.cy.is_finite() && h.cy >= 0.0 && h.cy <= hh as f32) {
        return Err(implausible("cy", "outside the image"));
    }
    if !(h.depth_scale.is_finite() && h.depth_scale > 0.0) {
        return Err(implausible("depth_scale", "not a positive finite scale"));
    }
    if h.ready_ns < h.capture_ns {
        return Err(implausible("ready_ns", "earlier than capture_ns"));
    }
    if h.publish_ns != 0 && h.publish_ns < h.capture_ns {
        return Err(implausible("publish_ns", "earlier than capture_ns"));
    }
    Ok(())
}

/// A perception target the policy can use: a finite position within
/// [`MAX_PLAUSIBLE_TARGET_M`], a confidence in [0, 1], a detected bit that is a bit.
pub fn check_target(t: &Target) -> Result<(), DecodeError> {
    if !t
        .position
        .iter()
        .all(|x| x.is_finite() && x.abs() <= MAX_PLAUSIBLE_TARGET_M)
    {
        return Err(implausible("position", "not finite or beyond 100 m"));
    }
    if !(t.confidence.is_finite() && (0.0..=1.0).contains(&t.confidence)) {
        return Err(implausible("confidence", "not in [0, 1]"));
    }
    if t.detected > 1 {
        return Err(implausible("detected", "not 0 or 1"));
    }
    Ok(())
}

/// An operator command the policy can follow: a known mode and finite velocities within
/// [`MAX_PLAUSIBLE_COMMAND`]. A Stop is accepted whatever its velocities say: a stop must
/// always get through.
pub fn check_command(c: &Command) -> Result<(), DecodeError> {
    let Some(mode) = CommandMode::from_u8(c.mode) else {
        return Err(implausible("mode", "not a known command mode"));
    };
    if mode == CommandMode::Stop {
        return Ok(());
    }
    if ![c.vx, c.vy, c.yaw_rate]
        .iter()
        .all(|v| v.is_finite() && v.abs() <= MAX_PLAUSIBLE_COMMAND)
    {
        return Err(implausible(
            "velocity",
            "not finite or beyond 10 m/s or rad/s",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_and_commands_a_policy_cannot_use_are_refused_but_a_stop_always_passes() {
        let mut t = Target::default();
        t.position = [0.4, 0.0, 0.1];
        t.confidence = 1.0;
        t.detected = 1;
        assert_eq!(check_target(&t), Ok(()));
        let breaks: [fn(&mut Target); 4] = [
            |t| t.position[0] = f32::NAN,
            |t| t.position[1] = 1e3,
            |t| t.confidence = 1.5,
            |t| t.detected = 2,
        ];
        for b in breaks {
            let mut bad = t;
            b(&mut bad);
            assert!(check_target(&bad).is_err(), "{bad:?}");
        }
        let mut c = Command::default();
        (c.mode, c.vx) = (CommandMode::Walk as u8, 0.5);
        assert_eq!(check_command(&c), Ok(()));
        let breaks: [fn(&mut Command); 3] = [
            |c| c.vx = f32::INFINITY,
            |c| c.yaw_rate = -40.0,
            |c| c.mode = 9,
        ];
        for b in breaks {
            let mut bad = c;
            b(&mut bad);
            assert!(check_command(&bad).is_err(), "{bad:?}");
        }
        let mut stop = c;
        (stop.mode, stop.vx) = (CommandMode::Stop as u8, f32::NAN);
        assert_eq!(check_command(&stop), Ok(()), "a stop is never refused");
    }

    fn header() -> CameraHeader {
        let mut h = CameraHeader::pinhole(640, 480, 58.0);
        (h.capture_ns, h.ready_ns, h.publish_ns) = (10, 20, 30);
        h
    }

    #[test]
    fn a_valid_state_round_trips_and_broken_ones_are_refused() {
        let mut s = LowState::default();
        s.q[0] = 0.8;
        s.damping = 2;
        let bytes = bytemuck::bytes_of(&s).to_vec();
        assert_eq!(decode_low_state(&bytes).unwrap(), s);
        // Unaligned.
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&bytes);
        assert_eq!(decode_low_state(&shifted[1..]).unwrap(), s);
        assert!(matches!(
            decode_low_state(&bytes[1..]),
            Err(DecodeError::Length { .. })
        ));
        let mut b = bytes.clone();
        *b.last_mut().unwrap() = 1;
        assert_eq!(decode_low_state(&b), Err(DecodeError::Padding));
        let mut bad = s;
        bad.dq[3] = f32::NAN;
        let e = decode_low_state(bytemuck::bytes_of(&bad)).unwrap_err();
        assert!(e.to_string().contains("dq"), "{e}");
        let mut bad = s;
        bad.imu.quat = [0.0; 4];
        assert!(decode_low_state(bytemuck::bytes_of(&bad)).is_err());
        let mut bad = s;
        bad.damping = 3;
        assert!(decode_low_state(bytemuck::bytes_of(&bad)).is_err());
    }

    #[test]
    fn camera_headers_are_checked_field_by_field() {
        let h = header();
        assert_eq!(decode_camera_header(bytemuck::bytes_of(&h)).unwrap(), h);
        type Break = fn(&mut CameraHeader);
        let cases: [(&str, Break); 8] = [
            ("width", |h| h.width = 0),
            ("height", |h| h.height = 100_000),
            ("fx", |h| h.fx = f32::NAN),
            ("fy", |h| h.fy = -1.0),
            ("cx", |h| h.cx = 700.0),
            ("depth_scale", |h| h.depth_scale = 0.0),
            ("ready_ns", |h| h.ready_ns = 0),
            ("publish_ns", |h| h.publish_ns = 5),
        ];
        for (field, break_it) in cases {
            let mut bad = header();
            break_it(&mut bad);
            let e = check_camera_header(&bad).unwrap_err().to_string();
            assert!(e.contains(field), "{field}: {e}");
        }
    }
}
