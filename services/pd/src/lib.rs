//! The PD service: the 500 Hz loop that owns the robot side of the HAL.
//!
//! Each tick: take an operator [`SafetyReset`] if one arrived, read the robot state, take the
//! newest [`JointTargets`], run the watchdogs, let the safety supervisor ([`doggy_safety`])
//! check everything and compute `τ = kp(q* − q) + kd(q̇* − q̇) + τ_ff` (with q̇* = 0 this is
//! the paper's `Kp(q* − q) − Kd·q̇`), clamped to the per-joint torque limit, apply it through
//! the HAL, publish the state as [`LowState`] (plus [`GroundTruth`] where the backend is a
//! simulator), publish a [`SafetyStatus`] when the safety state changed, and let the backend
//! advance one PD period. Until the first targets arrive the joints are only damped.
//!
//! Watchdogs (periods from `[safety]`):
//! - no new targets for `hold_after_periods` policy periods → hold the last targets
//!   (`LowState::damping` = 2); for `damp_after_periods` → damping, latched;
//! - `state_stale_reads` failed state reads in a row → damping, latched, with the HAL's error
//!   in the status detail (the tick itself damps without a state: PD set-points kp 0 where the
//!   backend's drivers take them, else 0 N·m). A state the HAL reports older than
//!   `max_state_age_ms` is a failed read: a robot that stopped publishing is not "fresh";
//! - another task of the run failed ([`Task::run_failing`]) → damping, latched, from the next
//!   tick until the executor stops the PD loop last;
//! - `overrun_misses` ticks in a row that end after their deadline (from the executor's tick
//!   records; one long stall that skips releases counts once) → damping, latched;
//! - an operator [`Command`] with mode Stop, from any publisher (`doggy-rt command stop`,
//!   teleop, the robot's remote) → damping, latched (`operator_stop`): every sample queued
//!   since the last tick is looked at, so a Stop among a stream of Walks is never superseded,
//!   and whatever the policy does next (a stand policy that reads no command, a policy child
//!   restarted under `--isolate`) the motors stay damped.
//!
//! A latched trip is cleared only by a [`SafetyReset`] message; afterwards the joints stay
//! damped until *new* targets arrive. A reset while nothing is latched is ignored.
//!
//! Where the backend runs the PD law in its motor drivers (`Capabilities::pd_on_motors`: the
//! Go2 with `actuation = "pd_setpoints"`, the default), the same checked targets go to the
//! drivers as set-points and damping as kp 0, kd `damping_kd`: a host that dies mid-run then
//! leaves the motors holding the last position targets, never a stale torque.
//!
//! The decisions are [`PdCore`]'s (crate `doggy-pd-core`, bus-free, which the trainer ticks
//! too); this crate puts the topics around it. The service never knows which backend it
//! drives; it allocates nothing per tick.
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

use doggy_bus::{PortDecl, Ports, Publisher, Subscriber, TaskPorts};
use doggy_contract::{
    topic, Command, CommandMode, GroundTruth, JointTargets, LowState, SafetyCause, SafetyReset,
    SafetyStatus, MODE_DAMPING, NO_JOINT, NUM_JOINTS, SAFETY_DETAIL_LEN,
};
use doggy_hal::RobotHal;
pub use doggy_pd_core::{PdCore, PdOutcome};
use doggy_safety::{SafetyConfig, Supervisor};
use doggy_sched::{Task, TaskError, TickContext, TickRecord};
use serde::Deserialize;

/// PD ticks between two connection updates of the on-change `SafetyStatus` publisher (10 Hz
/// at 500 Hz).
const STATUS_CONNECT_EVERY: u64 = 50;

/// The policy period assumed by [`PdTask::new`] (the paper's 50 Hz).
pub const DEFAULT_POLICY_PERIOD_NS: u64 = 20_000_000;
pub mod timing;

/// PD service settings (`[pd]` in the runtime config).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PdConfig {
    /// Damping gain applied while no joint targets have arrived yet, N·m·s/rad.
    pub idle_kd: f32,
    /// Test-only disturbance (`[pd.test_stall]`), off by default: see [`timing::TestStall`].
    /// Compiled in debug builds only: a release binary refuses the key as unknown.
    #[cfg(debug_assertions)]
    pub test_stall: timing::TestStall,
}

impl Default for PdConfig {
    fn default() -> Self {
        Self {
            idle_kd: doggy_pd_core::DEFAULT_IDLE_KD,
            #[cfg(debug_assertions)]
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
        tau[i] = doggy_control::clamp_torque(doggy_safety::pd_law(targets, state, i), limit[i]);
    }
}

/// The PD task: [`PdCore`] between its topics. Build it on the thread that runs it (see
/// [`PdTask::new`]).
pub struct PdTask {
    hal: Box<dyn RobotHal>,
    core: PdCore,
    state_out: Publisher<LowState>,
    truth_out: Option<Publisher<GroundTruth>>,
    status_out: Publisher<SafetyStatus>,
    targets_in: Subscriber<JointTargets>,
    reset_in: Subscriber<SafetyReset>,
    command_in: Subscriber<Command>,
    truth: GroundTruth,
    reset_msg: SafetyReset,
    status: SafetyStatus,
    e2e: timing::EndToEnd,
    #[cfg(debug_assertions)]
    stall: timing::TestStall,
}

impl PdTask {
    /// What the PD service reads and writes (`ground_truth` only on a simulator).
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[
            PortDecl::of::<JointTargets>(topic::JOINT_TARGETS),
            PortDecl::of::<SafetyReset>(topic::SAFETY_RESET),
            PortDecl::of::<Command>(topic::COMMAND),
        ],
        outputs: &[
            PortDecl::of::<LowState>(topic::LOW_STATE),
            PortDecl::of::<GroundTruth>(topic::GROUND_TRUTH),
            PortDecl::of::<SafetyStatus>(topic::SAFETY_STATUS),
        ],
    };

    /// Open the PD service's [`PdTask::PORTS`] and take ownership of the robot, with the
    /// default `[safety]` settings and a 50 Hz policy.
    pub fn new(
        ports: &Ports,
        hal: Box<dyn RobotHal>,
        config: &PdConfig,
    ) -> Result<Self, TaskError> {
        Self::with_safety(
            ports,
            hal,
            config,
            &SafetyConfig::default(),
            DEFAULT_POLICY_PERIOD_NS,
        )
    }

    /// Like [`PdTask::new`], with the `[safety]` settings and the policy period the target
    /// watchdog counts in.
    pub fn with_safety(
        ports: &Ports,
        hal: Box<dyn RobotHal>,
        config: &PdConfig,
        safety: &SafetyConfig,
        policy_period_ns: u64,
    ) -> Result<Self, TaskError> {
        if policy_period_ns == 0 {
            return Err(TaskError::new("PD: the policy period must be > 0"));
        }
        let caps = hal.capabilities().clone();
        let core = PdCore::new(&caps, config.idle_kd, safety, policy_period_ns)
            .map_err(|e| TaskError::new(format!("PD: {e}")))?;
        Ok(Self {
            state_out: ports.publisher(topic::LOW_STATE)?,
            truth_out: if caps.simulated {
                Some(ports.publisher(topic::GROUND_TRUTH)?)
            } else {
                None
            },
            status_out: ports.publisher(topic::SAFETY_STATUS)?,
            targets_in: ports.subscriber(topic::JOINT_TARGETS)?,
            reset_in: ports.subscriber(topic::SAFETY_RESET)?,
            command_in: ports.subscriber(topic::COMMAND)?,
            core,
            truth: GroundTruth::default(),
            reset_msg: SafetyReset::default(),
            status: SafetyStatus {
                mode: u8::MAX, // the first tick always publishes
                ..SafetyStatus::default()
            },
            e2e: timing::EndToEnd::new(ports),
            #[cfg(debug_assertions)]
            stall: config.test_stall,
            hal,
        })
    }

    /// The torque applied in the last tick, N·m.
    pub fn last_torque(&self) -> &[f32; NUM_JOINTS] {
        self.core.torque()
    }

    /// The supervisor (its latched trip, trip count, limits).
    pub fn supervisor(&self) -> &Supervisor {
        self.core.supervisor()
    }

    /// The last published safety status.
    pub fn status(&self) -> &SafetyStatus {
        &self.status
    }

    fn publish_status(&mut self, ctx: &TickContext, mode: u8) -> Result<(), TaskError> {
        let dirty = self.core.take_status_dirty();
        let supervisor = self.core.supervisor();
        let latched = supervisor.latched().copied();
        let trips = supervisor.trips();
        let s = &mut self.status;
        if !dirty && s.mode == mode && s.trips == trips && (s.latched != 0) == latched.is_some() {
            // Unchanged, so nothing is sent: let a reader that attached since (`top`) have
            // the status in force, ten times a second.
            if ctx.tick.is_multiple_of(STATUS_CONNECT_EVERY) {
                self.status_out.update_connections()?;
            }
            return Ok(());
        }
        s.seq += 1;
        s.stamp_ns = ctx.now_ns;
        s.tick = ctx.tick;
        s.mode = mode;
        s.trips = trips;
        s.detail = [0; SAFETY_DETAIL_LEN];
        match latched {
            Some(t) => {
                s.latched = 1;
                s.cause = t.cause as u8;
                s.joint = t.joint;
                s.value = t.value;
                s.limit = t.limit;
                s.trip_tick = t.tick;
                if t.cause == SafetyCause::StateStale {
                    s.detail = *self.core.stale_detail();
                }
            }
            None => {
                s.latched = 0;
                s.trip_tick = 0;
                s.joint = NO_JOINT;
                if mode == doggy_contract::MODE_HOLDING {
                    let rx = self.core.targets_rx_ns();
                    s.cause = SafetyCause::TargetsStale as u8;
                    s.value = (ctx.now_ns.saturating_sub(rx)) as f32 * 1e-6;
                    s.limit = self.core.hold_after_ns() as f32 * 1e-6;
                } else {
                    s.cause = SafetyCause::None as u8;
                    s.value = 0.0;
                    s.limit = 0.0;
                }
            }
        }
        Ok(self.status_out.publish(&self.status)?)
    }
}

impl doggy_bus::Traced for PdTask {
    fn traces(&self) -> Vec<(String, doggy_bus::Trace)> {
        let mut v = vec![
            (self.state_out.topic().to_string(), self.state_out.trace()),
            (self.status_out.topic().to_string(), self.status_out.trace()),
        ];
        if let Some(p) = &self.truth_out {
            v.push((p.topic().to_string(), p.trace()));
        }
        v
    }
}

impl Task for PdTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        let now = ctx.now_ns;
        let reset = self.reset_in.latest_into(&mut self.reset_msg)?;
        let mut stop = false;
        self.command_in
            .drain(|c| stop |= c.mode == CommandMode::Stop as u8)?;
        self.core.begin(reset, stop, ctx.tick);
        if !self.core.read_state(&mut *self.hal, ctx.tick, now)? {
            self.publish_status(ctx, MODE_DAMPING)?;
            return Ok(self.hal.advance(ctx.period_ns)?);
        }
        let fresh = self.targets_in.latest_into(self.core.targets_mut())?;
        let outcome = self.core.drive(&mut *self.hal, fresh, ctx.tick, now)?;
        if outcome.followed_fresh {
            // End to end ends here: these targets now drive the motors.
            let sent = self.targets_in.last_sent_ns();
            self.e2e
                .record(self.core.targets(), sent, ctx.now_ns, ctx.clock_ns());
        }
        self.state_out.publish(self.core.state())?;
        if let Some(out) = &mut self.truth_out {
            if self.hal.ground_truth(&mut self.truth) {
                self.truth.seq += 1;
                self.truth.stamp_ns = now;
                out.publish(&self.truth)?;
            }
        }
        self.publish_status(ctx, outcome.mode)?;
        #[cfg(debug_assertions)]
        self.stall.apply(ctx.tick);
        Ok(self.hal.advance(ctx.period_ns)?)
    }

    fn run_failing(&mut self) {
        self.core.run_failing();
    }

    fn report(&mut self, out: &doggy_observe::Summaries) {
        self.hal.report(out);
    }

    fn observe(&mut self, record: &TickRecord) {
        self.core
            .observe_timing(record.deadline_misses, record.skipped_releases, record.tick);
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
