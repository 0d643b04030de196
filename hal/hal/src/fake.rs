//! [`FakeRobot`]: a small, deterministic `RobotHal` for tests that need a backend but not a
//! physics engine — twelve independent joints (unit-free first-order dynamics), a robot clock
//! moved only by [`RobotHal::advance`], a state source that can be frozen, and a record of
//! what reached the "motors". The HAL conformance suite runs against it like against every
//! real backend.
//!
//! ```
//! use doggy_hal::fake::FakeRobot;
//! use doggy_hal::{Actuation, RobotHal};
//! use doggy_contract::{LowState, NUM_JOINTS};
//!
//! let mut robot = FakeRobot::new();
//! let mut s = LowState::default();
//! robot.apply(Actuation::Torque(&[100.0; NUM_JOINTS])).unwrap();
//! robot.advance(2_000_000).unwrap();
//! let fresh = robot.read_state(&mut s).unwrap();
//! assert_eq!((fresh.measured_ns, fresh.age_ns), (2_000_000, 0));
//! // The motors got the torque limit, not 100 N·m.
//! assert_eq!(robot.motors().unwrap().tau[0], robot.capabilities().torque_limit[0]);
//! ```

// Per-joint arrays side by side: joint-indexed loops read like the equations.
#![allow(clippy::needless_range_loop)]

use std::sync::{Arc, Mutex};

use doggy_contract::{LowState, SafetyCause, NUM_JOINTS};

use crate::{Actuation, Capabilities, Freshness, HalError, RobotHal};

/// Joint inertia of the fake, kg·m² (a Go2 calf with its motor's reflected inertia).
const INERTIA: f32 = 0.05;
/// Velocity gain of the fake's own exit damping (the Go2 HAL's), N·m·s/rad.
pub const EXIT_DAMPING_KD: f32 = 8.0;

/// What the motors were last told, per joint in contract order: a torque (`kp` = `kd` = 0) or
/// driver set-points.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorCommand {
    /// Position set-point, rad (meaningful where `kp` > 0).
    pub q: [f32; NUM_JOINTS],
    /// Velocity set-point, rad/s.
    pub dq: [f32; NUM_JOINTS],
    /// Position gain, N·m/rad.
    pub kp: [f32; NUM_JOINTS],
    /// Velocity gain, N·m·s/rad.
    pub kd: [f32; NUM_JOINTS],
    /// Torque (feed-forward for set-points), N·m, after the limit.
    pub tau: [f32; NUM_JOINTS],
}

/// The fake robot. See the module docs.
pub struct FakeRobot {
    caps: Capabilities,
    q: [f32; NUM_JOINTS],
    dq: [f32; NUM_JOINTS],
    now_ns: u64,
    measured_ns: u64,
    frozen: bool,
    fail_reads: bool,
    motors: Option<MotorCommand>,
    latched: Option<SafetyCause>,
    after_exit: Arc<Mutex<Option<MotorCommand>>>,
}

impl Default for FakeRobot {
    fn default() -> Self {
        Self::new()
    }
}

impl FakeRobot {
    /// The same robot, reporting that its drivers run the PD law
    /// ([`Capabilities::pd_on_motors`]).
    pub fn with_pd_on_motors(mut self) -> Self {
        self.caps.pd_on_motors = true;
        self
    }

    /// A robot at rest at q = 0, clock at 0, torque limit 30 N·m, joint range ±3 rad,
    /// velocity limit 30 rad/s, taking torques and set-points.
    pub fn new() -> Self {
        Self {
            caps: Capabilities {
                backend: "fake",
                simulated: true,
                has_camera: false,
                accepts_pd_setpoints: true,
                pd_on_motors: false,
                torque_limit: [30.0; NUM_JOINTS],
                joint_range: [(-3.0, 3.0); NUM_JOINTS],
                velocity_limit: [30.0; NUM_JOINTS],
            },
            q: [0.0; NUM_JOINTS],
            dq: [0.0; NUM_JOINTS],
            now_ns: 0,
            measured_ns: 0,
            frozen: false,
            fail_reads: false,
            motors: None,
            latched: None,
            after_exit: Arc::default(),
        }
    }

    /// Stop (true) or resume (false) the state source: while frozen, `read_state` returns the
    /// last measurement, growing older as robot time passes.
    pub fn freeze(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// Make every `read_state` fail (true) with [`HalError::StateUnavailable`] (a link down).
    pub fn fail_reads(&mut self, fail: bool) {
        self.fail_reads = fail;
    }

    /// Put the joints at `q` with velocity `dq` (and measure it now).
    pub fn set_joints(&mut self, q: [f32; NUM_JOINTS], dq: [f32; NUM_JOINTS]) {
        self.q = q;
        self.dq = dq;
        self.measured_ns = self.now_ns;
    }

    /// What the motors were last told (`None` before the first `apply`).
    pub fn motors(&self) -> Option<MotorCommand> {
        self.motors
    }

    /// The latch the PD loop last reported.
    pub fn latched(&self) -> Option<SafetyCause> {
        self.latched
    }

    /// What the motors hold after the fake is dropped: its exit damping (kp 0, kd
    /// [`EXIT_DAMPING_KD`]). `None` until then.
    pub fn after_exit(&self) -> Arc<Mutex<Option<MotorCommand>>> {
        self.after_exit.clone()
    }

    fn torque(&self, m: &MotorCommand, j: usize) -> f32 {
        let t = doggy_control::pd_torque(
            m.kp[j], m.kd[j], m.q[j], m.dq[j], m.tau[j], self.q[j], self.dq[j],
        );
        doggy_control::clamp_torque(t, self.caps.torque_limit[j])
    }
}

impl RobotHal for FakeRobot {
    fn capabilities(&self) -> &Capabilities {
        &self.caps
    }

    fn read_state(&mut self, state: &mut LowState) -> Result<Freshness, HalError> {
        if self.fail_reads {
            // `String::new()` does not allocate: the no-allocation tests use this path.
            return Err(HalError::StateUnavailable(String::new()));
        }
        if !self.frozen {
            state.q = self.q;
            state.dq = self.dq;
            state.tau_est = match &self.motors {
                Some(m) => std::array::from_fn(|j| self.torque(m, j)),
                None => [0.0; NUM_JOINTS],
            };
            state.imu.quat = [1.0, 0.0, 0.0, 0.0];
            state.imu.accel = [0.0, 0.0, 9.81];
        }
        Ok(Freshness {
            measured_ns: self.measured_ns,
            age_ns: self.now_ns - self.measured_ns,
        })
    }

    fn apply(&mut self, actuation: Actuation<'_>) -> Result<(), HalError> {
        let mut m = MotorCommand::default();
        match actuation {
            Actuation::Torque(t) => {
                if t.iter().any(|x| !x.is_finite()) {
                    return Err(HalError::CommandRejected(String::new()));
                }
                for j in 0..NUM_JOINTS {
                    let lim = self.caps.torque_limit[j];
                    m.tau[j] = t[j].clamp(-lim, lim);
                }
            }
            Actuation::PdSetpoints(jt) => {
                let all = jt.q.iter().chain(&jt.dq).chain(&jt.kp).chain(&jt.kd);
                if all.chain(&jt.tau_ff).any(|x| !x.is_finite())
                    || jt.kp.iter().chain(&jt.kd).any(|g| *g < 0.0)
                {
                    return Err(HalError::CommandRejected(String::new()));
                }
                m.q = jt.q;
                m.dq = jt.dq;
                m.kp = jt.kp;
                m.kd = jt.kd;
                for j in 0..NUM_JOINTS {
                    let lim = self.caps.torque_limit[j];
                    m.tau[j] = jt.tau_ff[j].clamp(-lim, lim);
                }
            }
        }
        self.motors = Some(m);
        Ok(())
    }

    fn advance(&mut self, dt_ns: u64) -> Result<(), HalError> {
        let dt = dt_ns as f32 * 1e-9;
        if let Some(m) = self.motors {
            for j in 0..NUM_JOINTS {
                self.dq[j] += self.torque(&m, j) / INERTIA * dt;
                self.q[j] += self.dq[j] * dt;
            }
        }
        self.now_ns += dt_ns;
        if !self.frozen {
            self.measured_ns = self.now_ns;
        }
        Ok(())
    }

    fn safety_latched(&mut self, cause: Option<SafetyCause>) {
        self.latched = cause;
    }
}

impl Drop for FakeRobot {
    fn drop(&mut self) {
        let damp = MotorCommand {
            kd: [EXIT_DAMPING_KD; NUM_JOINTS],
            ..MotorCommand::default()
        };
        *self.after_exit.lock().unwrap_or_else(|p| p.into_inner()) = Some(damp);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frozen_source_ages_with_robot_time_and_resumes_fresh() {
        let mut r = FakeRobot::new();
        let mut s = LowState::default();
        r.advance(1_000_000).unwrap();
        assert_eq!(r.read_state(&mut s).unwrap(), Freshness::fresh(1_000_000));
        r.freeze(true);
        r.advance(5_000_000).unwrap();
        let f = r.read_state(&mut s).unwrap();
        assert_eq!((f.measured_ns, f.age_ns), (1_000_000, 5_000_000));
        assert!(f.check(4_000_000).is_err() && f.check(5_000_000).is_ok());
        r.freeze(false);
        r.advance(1_000_000).unwrap();
        assert_eq!(r.read_state(&mut s).unwrap().age_ns, 0);
    }

    #[test]
    fn set_points_drive_the_joints_and_exit_leaves_damping() {
        let mut r = FakeRobot::new();
        let after = r.after_exit();
        let mut jt = doggy_contract::JointTargets::default();
        jt.q = [0.5; NUM_JOINTS];
        jt.kp = [20.0; NUM_JOINTS];
        jt.kd = [1.0; NUM_JOINTS];
        for _ in 0..2000 {
            r.apply(Actuation::PdSetpoints(&jt)).unwrap();
            r.advance(1_000_000).unwrap();
        }
        let mut s = LowState::default();
        r.read_state(&mut s).unwrap();
        assert!((s.q[3] - 0.5).abs() < 0.01, "{}", s.q[3]);
        drop(r);
        let m = after.lock().unwrap().unwrap();
        assert_eq!((m.kp[0], m.kd[0]), (0.0, EXIT_DAMPING_KD));
    }
}
