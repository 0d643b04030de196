//! The PD service: the 500 Hz loop that owns the robot side of the HAL.
//!
//! Each tick: read the robot state and publish it as [`LowState`] (plus [`GroundTruth`] where
//! the backend is a simulator), take the newest [`JointTargets`], compute
//! `τ = kp(q* − q) + kd(q̇* − q̇) + τ_ff` (with q̇* = 0 this is the paper's `Kp(q* − q) − Kd·q̇`),
//! clamp to the per-joint torque limit, apply it through the HAL and let the backend advance
//! one PD period. Until the first targets arrive the joints are only damped.
//!
//! The service never knows which backend it drives; it allocates nothing per tick.
//!
//! ```
//! use doggy_contract::{JointTargets, LowState, NUM_JOINTS};
//! let mut targets = JointTargets::default();
//! targets.q[0] = 0.1;
//! targets.kp = [35.0; NUM_JOINTS];
//! targets.kd = [0.6; NUM_JOINTS];
//! let state = LowState::default();
//! let mut tau = [0.0; NUM_JOINTS];
//! doggy_pd::pd_torque(&targets, &state, &[30.0; NUM_JOINTS], &mut tau);
//! assert!((tau[0] - 3.5).abs() < 1e-6);
//! ```

use doggy_bus::{Bus, Publisher, Subscriber};
use doggy_contract::{GroundTruth, JointTargets, LowState, NUM_JOINTS};
use doggy_hal::{Actuation, RobotHal};
use doggy_sched::{Task, TaskError, TickContext};
use serde::Deserialize;

pub mod timing;

/// PD service settings (`[pd]` in the runtime config).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PdConfig {
    /// Damping gain applied while no joint targets have arrived yet, N·m·s/rad.
    pub idle_kd: f32,
    /// Test-only disturbance (`[pd.test_stall]`), off by default: see [`timing::TestStall`].
    pub test_stall: timing::TestStall,
}

impl Default for PdConfig {
    fn default() -> Self {
        Self {
            idle_kd: 1.0,
            test_stall: timing::TestStall::default(),
        }
    }
}

/// `τ = kp(q* − q) + kd(q̇* − q̇) + τ_ff`, clamped to ±`limit`. A joint whose torque is not
/// finite (NaN targets or state) gets 0 N·m: never pass garbage to a motor.
pub fn pd_torque(
    targets: &JointTargets,
    state: &LowState,
    limit: &[f32; NUM_JOINTS],
    tau: &mut [f32; NUM_JOINTS],
) {
    for i in 0..NUM_JOINTS {
        let t = targets.kp[i] * (targets.q[i] - state.q[i])
            + targets.kd[i] * (targets.dq[i] - state.dq[i])
            + targets.tau_ff[i];
        tau[i] = if t.is_finite() {
            t.clamp(-limit[i], limit[i])
        } else {
            0.0
        };
    }
}

/// The PD task. Build it on the thread that runs it (see [`PdTask::new`]).
pub struct PdTask {
    hal: Box<dyn RobotHal>,
    state_out: Publisher<LowState>,
    truth_out: Option<Publisher<GroundTruth>>,
    targets_in: Subscriber<JointTargets>,
    targets: JointTargets,
    have_targets: bool,
    idle: JointTargets,
    state: LowState,
    truth: GroundTruth,
    torque: [f32; NUM_JOINTS],
    limit: [f32; NUM_JOINTS],
    e2e: timing::EndToEnd,
    stall: timing::TestStall,
    // The bus node must outlive its ports.
    _bus: Bus,
}

impl PdTask {
    /// Open the PD service's ports on `instance` and take ownership of the robot.
    pub fn new(
        instance: &str,
        hal: Box<dyn RobotHal>,
        config: &PdConfig,
    ) -> Result<Self, TaskError> {
        let bus = Bus::open(instance).map_err(|e| TaskError::new(e.to_string()))?;
        let err = |e: doggy_bus::BusError| TaskError::new(e.to_string());
        let caps = hal.capabilities().clone();
        let mut idle = JointTargets::default();
        idle.kd = [config.idle_kd; NUM_JOINTS];
        Ok(Self {
            state_out: bus.publisher().map_err(err)?,
            truth_out: if caps.simulated {
                Some(bus.publisher().map_err(err)?)
            } else {
                None
            },
            targets_in: bus.subscriber().map_err(err)?,
            targets: JointTargets::default(),
            have_targets: false,
            idle,
            state: LowState::default(),
            truth: GroundTruth::default(),
            torque: [0.0; NUM_JOINTS],
            limit: caps.torque_limit,
            e2e: timing::EndToEnd::new(instance),
            stall: config.test_stall,
            hal,
            _bus: bus,
        })
    }

    /// The torque applied in the last tick, N·m.
    pub fn last_torque(&self) -> &[f32; NUM_JOINTS] {
        &self.torque
    }
}

impl doggy_bus::Traced for PdTask {
    fn traces(&self) -> Vec<(String, doggy_bus::Trace)> {
        let mut v = vec![(self.state_out.topic().to_string(), self.state_out.trace())];
        if let Some(p) = &self.truth_out {
            v.push((p.topic().to_string(), p.trace()));
        }
        v
    }
}

impl Task for PdTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        let e = |e: doggy_bus::BusError| TaskError::new(e.to_string());
        self.hal
            .read_state(&mut self.state)
            .map_err(|e| TaskError::new(e.to_string()))?;
        self.state.seq += 1;
        self.state.tick = ctx.tick;
        self.state.stamp_ns = ctx.now_ns;
        self.state_out.publish(&self.state).map_err(e)?;
        if let Some(out) = &mut self.truth_out {
            if self.hal.ground_truth(&mut self.truth) {
                self.truth.seq += 1;
                self.truth.stamp_ns = ctx.now_ns;
                out.publish(&self.truth).map_err(e)?;
            }
        }
        let fresh = self.targets_in.latest_into(&mut self.targets).map_err(e)?;
        if fresh {
            self.have_targets = true;
        }
        let targets = if self.have_targets {
            &self.targets
        } else {
            &self.idle
        };
        pd_torque(targets, &self.state, &self.limit, &mut self.torque);
        self.hal
            .apply(Actuation::Torque(&self.torque))
            .map_err(|e| TaskError::new(e.to_string()))?;
        if fresh {
            let sent = self.targets_in.last_sent_ns();
            self.e2e
                .record(&self.targets, sent, ctx.now_ns, ctx.clock_ns());
        }
        self.stall.apply(ctx.tick);
        self.hal
            .advance(ctx.period_ns)
            .map_err(|e| TaskError::new(e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torque_follows_the_paper_law_and_is_clamped() {
        let mut t = JointTargets::default();
        t.kp = [35.0; NUM_JOINTS];
        t.kd = [0.6; NUM_JOINTS];
        t.q[1] = 1.0;
        t.q[2] = 10.0;
        t.tau_ff[3] = -2.0;
        let mut s = LowState::default();
        s.q[1] = 0.8;
        s.dq[1] = 2.0;
        let mut tau = [0.0; NUM_JOINTS];
        pd_torque(&t, &s, &[30.0; NUM_JOINTS], &mut tau);
        assert!((tau[1] - (35.0 * 0.2 - 0.6 * 2.0)).abs() < 1e-5);
        assert_eq!(tau[2], 30.0, "clamped to the limit");
        assert_eq!(tau[3], -2.0, "feed-forward passes through");
    }

    #[test]
    fn non_finite_inputs_give_zero_torque() {
        let mut t = JointTargets::default();
        t.kp = [35.0; NUM_JOINTS];
        t.q[0] = f32::NAN;
        let mut s = LowState::default();
        s.dq[5] = f32::INFINITY;
        t.kd[5] = 1.0;
        let mut tau = [1.0; NUM_JOINTS];
        pd_torque(&t, &s, &[30.0; NUM_JOINTS], &mut tau);
        assert_eq!(tau[0], 0.0);
        assert_eq!(tau[5], 0.0);
    }
}
