//! What the PD loop decides each tick, without the bus: one implementation shared by the
//! 500 Hz PD task (`doggy-pd`, which adds the topics around it) and the trainer
//! (`doggy-train`, which ticks it on its own timeline), so that what a policy is trained on
//! is what the runtime runs.
//!
//! One tick is three calls, in this order (the order the PD task reads its topics):
//! 1. [`PdCore::begin`]: an operator reset clears the latch, another task's failure or an
//!    operator Stop latches damping;
//! 2. [`PdCore::read_state`]: read the robot state through the HAL and check its age; on a
//!    failed or stale read the joints are damped here and the tick ends (a run of them
//!    trips `state_stale`);
//! 3. [`PdCore::drive`]: with the newest joint targets (and whether they are fresh), run the
//!    target watchdogs and the resume ramp, let the [`Supervisor`] check everything and
//!    compute `τ = kp(q* − q) + kd(q̇* − q̇) + τ_ff`, and send torques — or, where the
//!    backend runs the PD law in its motor drivers (`Capabilities::pd_on_motors`), the same
//!    checked targets as set-points.
//!
//! [`PdCore::tick`] chains the three for a caller that owns its targets (the trainer).
//! Nothing here allocates or locks.
//!
//! ```
//! use doggy_contract::{JointTargets, MODE_FOLLOWING};
//! use doggy_hal::fake::FakeRobot;
//! use doggy_pd_core::PdCore;
//! use doggy_safety::SafetyConfig;
//!
//! let mut robot = FakeRobot::new();
//! let mut pd = PdCore::new(
//!     doggy_hal::RobotHal::capabilities(&robot),
//!     1.0,
//!     &SafetyConfig::default(),
//!     20_000_000,
//! )
//! .unwrap();
//! let mut targets = JointTargets::default(); // q* = 0: where the fake robot rests
//! targets.kp = [35.0; 12];
//! targets.kd = [0.6; 12];
//! let outcome = pd.tick(&mut robot, Some(&targets), 0, 0).unwrap();
//! assert_eq!(outcome.mode, MODE_FOLLOWING);
//! ```

use doggy_contract::{
    JointTargets, LowState, SafetyCause, MODE_DAMPING, MODE_FOLLOWING, NUM_JOINTS,
    SAFETY_DETAIL_LEN,
};
use doggy_hal::{Actuation, Capabilities, HalError, RobotHal};
use doggy_safety::{Demand, Limits, SafetyConfig, SafetyError, Supervisor};

/// Damping of the joints before the first targets arrive, N·m·s/rad (`[pd] idle_kd`).
pub const DEFAULT_IDLE_KD: f32 = 1.0;

/// A PD core that cannot be built from its settings.
pub type PdCoreError = SafetyError;

/// What a tick decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdOutcome {
    /// `LowState::damping`: following, holding or damping.
    pub mode: u8,
    /// A trip latched in this tick (by the supervisor, a watchdog or a Stop).
    pub tripped: bool,
    /// Fresh targets arrived and drive the motors from this tick (end to end ends here).
    pub followed_fresh: bool,
}

/// The PD loop's state between ticks. See the crate doc for one tick.
pub struct PdCore {
    targets: JointTargets,
    have_targets: bool,
    targets_rx_ns: u64,
    /// Set by an operator reset: the next fresh targets start the resume ramp.
    resume_pending: bool,
    /// Resume ramp in progress: (start time, the measured pose it starts from).
    resume: Option<(u64, [f32; NUM_JOINTS])>,
    resume_ramp_ns: u64,
    /// The targets on their way during the resume ramp.
    ramped: JointTargets,
    idle_kd: f32,
    damp_setpoints: JointTargets,
    idle_setpoints: JointTargets,
    accepts_setpoints: bool,
    /// The backend runs the PD law in its motor drivers: send set-points, not torques.
    pd_on_motors: bool,
    state: LowState,
    torque: [f32; NUM_JOINTS],
    supervisor: Supervisor,
    hold_after_ns: u64,
    damp_after_ns: u64,
    state_stale_reads: u32,
    overrun_misses: u32,
    read_failures: u32,
    max_state_age_ns: u64,
    /// Set by [`PdCore::run_failing`]: trip at the next tick.
    run_failing: bool,
    last_misses: u64,
    last_skipped: u64,
    late_streak: u64,
    /// The safety state changed outside a supervisor step (a reset): publish it.
    status_dirty: bool,
    detail: [u8; SAFETY_DETAIL_LEN],
    /// The supervisor's trip count when this tick began.
    trips_at_begin: u32,
}

impl PdCore {
    /// A core for a robot with `caps`, damping with `idle_kd` until the first targets, with
    /// the `[safety]` settings and the policy period its target watchdog counts in.
    pub fn new(
        caps: &Capabilities,
        idle_kd: f32,
        safety: &SafetyConfig,
        policy_period_ns: u64,
    ) -> Result<Self, PdCoreError> {
        let limits = Limits::new(caps, safety)?;
        let mut damp_setpoints = JointTargets::default();
        damp_setpoints.kd = [safety.damping_kd; NUM_JOINTS];
        let mut idle_setpoints = JointTargets::default();
        idle_setpoints.kd = [idle_kd; NUM_JOINTS];
        let (hold_after_ns, damp_after_ns) = safety.target_watchdog_ns(policy_period_ns)?;
        Ok(Self {
            targets: JointTargets::default(),
            have_targets: false,
            targets_rx_ns: 0,
            resume_pending: false,
            resume: None,
            resume_ramp_ns: safety.resume_ramp_ns(),
            ramped: JointTargets::default(),
            idle_kd,
            damp_setpoints,
            idle_setpoints,
            accepts_setpoints: caps.accepts_pd_setpoints,
            pd_on_motors: caps.pd_on_motors && caps.accepts_pd_setpoints,
            state: LowState::default(),
            torque: [0.0; NUM_JOINTS],
            supervisor: Supervisor::new(limits),
            hold_after_ns,
            damp_after_ns,
            state_stale_reads: safety.state_stale_reads,
            overrun_misses: safety.overrun_misses,
            read_failures: 0,
            max_state_age_ns: safety.max_state_age_ns(),
            run_failing: false,
            last_misses: 0,
            last_skipped: 0,
            late_streak: 0,
            status_dirty: true,
            detail: [0; SAFETY_DETAIL_LEN],
            trips_at_begin: 0,
        })
    }

    /// Forget everything but the settings, as at start-up (a new training episode): no
    /// latch, no targets, no watchdog history.
    pub fn restart(&mut self) {
        self.supervisor.reset();
        self.targets = JointTargets::default();
        self.have_targets = false;
        self.targets_rx_ns = 0;
        self.resume_pending = false;
        self.resume = None;
        self.read_failures = 0;
        self.run_failing = false;
        self.last_misses = 0;
        self.last_skipped = 0;
        self.late_streak = 0;
        self.status_dirty = true;
    }

    /// Step 1 of a tick: an operator `reset` clears a latch (and is ignored without one: a
    /// late-joining PD loop also receives the last reset ever sent); a failing task of the
    /// run or an operator `stop` latches damping.
    pub fn begin(&mut self, reset: bool, stop: bool, tick: u64) {
        self.trips_at_begin = self.supervisor.trips();
        if reset && self.supervisor.latched().is_some() {
            self.supervisor.reset();
            self.have_targets = false;
            self.resume_pending = true;
            self.resume = None;
            self.read_failures = 0;
            self.late_streak = 0;
            self.status_dirty = true;
        }
        if std::mem::take(&mut self.run_failing) {
            self.supervisor
                .trip_cause(SafetyCause::TaskFailed, 0.0, 0.0, tick);
        }
        if stop {
            self.supervisor
                .trip_cause(SafetyCause::OperatorStop, 0.0, 0.0, tick);
        }
    }

    /// Step 2: read the robot state into [`PdCore::state`] and stamp it. Returns false when
    /// there is no fresh state: the joints were damped (PD set-points kp 0 where the
    /// drivers take them, they have the fresh velocity; else 0 N·m) and the tick is over.
    pub fn read_state(
        &mut self,
        hal: &mut dyn RobotHal,
        tick: u64,
        now_ns: u64,
    ) -> Result<bool, HalError> {
        let max_age = self.max_state_age_ns;
        match hal
            .read_state(&mut self.state)
            .and_then(|f| f.check(max_age))
        {
            Ok(_) => {
                self.read_failures = 0;
                self.state.seq += 1;
                self.state.tick = tick;
                self.state.stamp_ns = now_ns;
                Ok(true)
            }
            Err(error) => {
                self.without_state(hal, tick, &error)?;
                Ok(false)
            }
        }
    }

    fn without_state(
        &mut self,
        hal: &mut dyn RobotHal,
        tick: u64,
        error: &HalError,
    ) -> Result<(), HalError> {
        self.read_failures = self.read_failures.saturating_add(1);
        // A stale state trips with its age and the limit (ms), a failed read with the count.
        let (value, limit) = match error {
            HalError::StateStale { age_ns, limit_ns } => {
                (*age_ns as f32 * 1e-6, *limit_ns as f32 * 1e-6)
            }
            _ => (self.read_failures as f32, self.state_stale_reads as f32),
        };
        if self.read_failures >= self.state_stale_reads
            && self
                .supervisor
                .trip_cause(SafetyCause::StateStale, value, limit, tick)
        {
            self.detail = [0; SAFETY_DETAIL_LEN];
            let mut w = Detail {
                buf: &mut self.detail,
                len: 0,
            };
            let _ = std::fmt::Write::write_fmt(&mut w, format_args!("{error}"));
        }
        self.torque = [0.0; NUM_JOINTS];
        hal.safety_latched(self.supervisor.latched().map(|t| t.cause));
        if self.accepts_setpoints {
            hal.apply(Actuation::PdSetpoints(&self.damp_setpoints))
        } else {
            hal.apply(Actuation::Torque(&self.torque))
        }
    }

    /// The newest joint targets (as received; the resume ramp may be moving them in).
    pub fn targets(&self) -> &JointTargets {
        &self.targets
    }

    /// Where the newest joint targets go before [`PdCore::drive`] (a subscriber writes
    /// into it; pass `fresh` = whether it did).
    pub fn targets_mut(&mut self) -> &mut JointTargets {
        &mut self.targets
    }

    /// Step 3: follow, hold or damp with the targets in [`PdCore::targets_mut`] (`fresh`:
    /// they arrived since the last tick) and send the actuation to `hal`.
    pub fn drive(
        &mut self,
        hal: &mut dyn RobotHal,
        fresh: bool,
        tick: u64,
        now_ns: u64,
    ) -> Result<PdOutcome, HalError> {
        if fresh {
            self.have_targets = true;
            self.targets_rx_ns = now_ns;
            if std::mem::take(&mut self.resume_pending) && self.resume_ramp_ns > 0 {
                self.resume = Some((now_ns, self.state.q));
            }
        }
        // After a reset the robot has sunk under damping: move the position targets from
        // where it is to the policy's, instead of one step that throws it.
        let ramping = match self.resume {
            Some((t0, from)) if now_ns.saturating_sub(t0) < self.resume_ramp_ns => {
                self.ramped = self.targets;
                self.ramped.q = doggy_control::ramp(
                    &from,
                    &self.targets.q,
                    now_ns.saturating_sub(t0) as f32,
                    self.resume_ramp_ns as f32,
                );
                true
            }
            _ => {
                self.resume = None;
                false
            }
        };
        let targets = if ramping { &self.ramped } else { &self.targets };
        let demand = if !self.have_targets {
            Demand::Idle { kd: self.idle_kd }
        } else {
            let age = now_ns.saturating_sub(self.targets_rx_ns);
            if age > self.damp_after_ns {
                self.supervisor.trip_cause(
                    SafetyCause::TargetsStale,
                    age as f32 * 1e-6,
                    self.damp_after_ns as f32 * 1e-6,
                    tick,
                );
            }
            if age > self.hold_after_ns {
                Demand::Hold(targets)
            } else {
                Demand::Follow(targets)
            }
        };
        let decision = self
            .supervisor
            .step(&self.state, demand, tick, &mut self.torque);
        hal.safety_latched(self.supervisor.latched().map(|t| t.cause));
        if !self.pd_on_motors {
            hal.apply(Actuation::Torque(&self.torque))?;
        } else if decision.mode == MODE_DAMPING {
            // The drivers damp with their own, fresher velocity.
            let damp = if self.supervisor.latched().is_some() {
                &self.damp_setpoints
            } else {
                &self.idle_setpoints
            };
            hal.apply(Actuation::PdSetpoints(damp))?;
        } else {
            // The same law the supervisor checked, run by the drivers: the checks above
            // (targets in range, gains ≤ max, the law's torque ≤ the factor × limit) hold
            // for it; the drivers saturate at their own torque limit.
            let followed = if ramping { &self.ramped } else { &self.targets };
            hal.apply(Actuation::PdSetpoints(followed))?;
        }
        self.state.damping = decision.mode;
        Ok(PdOutcome {
            mode: decision.mode,
            tripped: self.supervisor.trips() > self.trips_at_begin,
            followed_fresh: fresh && decision.mode == MODE_FOLLOWING,
        })
    }

    /// The three steps for a caller that owns its targets and sends no reset or stop:
    /// `fresh` are the targets that arrived since the last tick. Without a fresh state the
    /// outcome is damping.
    pub fn tick(
        &mut self,
        hal: &mut dyn RobotHal,
        fresh: Option<&JointTargets>,
        tick: u64,
        now_ns: u64,
    ) -> Result<PdOutcome, HalError> {
        self.begin(false, false, tick);
        if !self.read_state(hal, tick, now_ns)? {
            return Ok(PdOutcome {
                mode: MODE_DAMPING,
                tripped: self.supervisor.trips() > self.trips_at_begin,
                followed_fresh: false,
            });
        }
        if let Some(t) = fresh {
            self.targets = *t;
        }
        self.drive(hal, fresh.is_some(), tick, now_ns)
    }

    /// Another task of the run failed: latch damping at the next tick.
    pub fn run_failing(&mut self) {
        self.run_failing = true;
    }

    /// The executor's record of the last tick (cumulative deadline misses and skipped
    /// releases): `overrun_misses` late ticks in a row latch damping. One long stall that
    /// skips releases counts once.
    pub fn observe_timing(&mut self, deadline_misses: u64, skipped_releases: u64, tick: u64) {
        let misses = deadline_misses.saturating_sub(self.last_misses);
        let skipped = skipped_releases.saturating_sub(self.last_skipped);
        self.last_misses = deadline_misses;
        self.last_skipped = skipped_releases;
        if misses <= skipped {
            self.late_streak = 0;
            return;
        }
        self.late_streak += 1;
        if self.late_streak >= u64::from(self.overrun_misses) {
            self.supervisor.trip_cause(
                SafetyCause::Overrun,
                self.late_streak as f32,
                self.overrun_misses as f32,
                tick,
            );
        }
    }

    /// The robot state of the last successful read, stamped, with the tick's mode.
    pub fn state(&self) -> &LowState {
        &self.state
    }

    /// The torque of the last tick, N·m (what was applied, or what the drivers' law gives
    /// at the measured state when they take set-points).
    pub fn torque(&self) -> &[f32; NUM_JOINTS] {
        &self.torque
    }

    /// The supervisor (its latched trip, trip count, limits).
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    /// When the newest targets arrived, ns.
    pub fn targets_rx_ns(&self) -> u64 {
        self.targets_rx_ns
    }

    /// Targets older than this are held, ns.
    pub fn hold_after_ns(&self) -> u64 {
        self.hold_after_ns
    }

    /// The HAL's error text of a `state_stale` trip (NUL-padded).
    pub fn stale_detail(&self) -> &[u8; SAFETY_DETAIL_LEN] {
        &self.detail
    }

    /// Did the safety state change outside a supervisor step since the last call? (A status
    /// publisher sends on change.)
    pub fn take_status_dirty(&mut self) -> bool {
        std::mem::take(&mut self.status_dirty)
    }
}

/// Writes text into a fixed buffer, truncating; never allocates.
struct Detail<'a> {
    buf: &'a mut [u8; SAFETY_DETAIL_LEN],
    len: usize,
}

impl std::fmt::Write for Detail<'_> {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        for ch in s.chars() {
            let mut b = [0u8; 4];
            let enc = ch.encode_utf8(&mut b).as_bytes();
            if self.len + enc.len() > SAFETY_DETAIL_LEN {
                return Ok(());
            }
            self.buf[self.len..self.len + enc.len()].copy_from_slice(enc);
            self.len += enc.len();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use doggy_contract::MODE_HOLDING;
    use doggy_hal::fake::FakeRobot;

    fn core(robot: &FakeRobot) -> PdCore {
        PdCore::new(
            RobotHal::capabilities(robot),
            1.0,
            &SafetyConfig::default(),
            20_000_000,
        )
        .unwrap()
    }

    /// Hold the fake robot where it rests (q = 0).
    fn stand() -> JointTargets {
        let mut t = JointTargets::default();
        t.kp = [35.0; NUM_JOINTS];
        t.kd = [0.6; NUM_JOINTS];
        t
    }

    #[test]
    fn damps_until_targets_then_follows_then_holds_then_trips_stale() {
        let mut robot = FakeRobot::new();
        let mut pd = core(&robot);
        let t = stand();
        assert_eq!(pd.tick(&mut robot, None, 0, 0).unwrap().mode, MODE_DAMPING);
        let o = pd.tick(&mut robot, Some(&t), 1, 2_000_000).unwrap();
        assert_eq!(o.mode, MODE_FOLLOWING);
        assert!(o.followed_fresh);
        // 3 policy periods of 20 ms without new targets: hold; 15: damping, latched.
        let hold = pd.tick(&mut robot, None, 40, 62_000_001).unwrap();
        assert_eq!(hold.mode, MODE_HOLDING);
        let stale = pd.tick(&mut robot, None, 160, 302_000_001).unwrap();
        assert_eq!(stale.mode, MODE_DAMPING);
        assert!(stale.tripped);
        assert_eq!(
            pd.supervisor().latched().map(|t| t.cause),
            Some(SafetyCause::TargetsStale)
        );
        // Latched: fresh targets do not bring it back, a reset and new targets do.
        assert_eq!(
            pd.tick(&mut robot, Some(&t), 161, 304_000_000)
                .unwrap()
                .mode,
            MODE_DAMPING
        );
        pd.begin(true, false, 162);
        assert!(pd.take_status_dirty());
        assert!(pd.read_state(&mut robot, 162, 306_000_000).unwrap());
        assert_eq!(
            pd.drive(&mut robot, false, 162, 306_000_000).unwrap().mode,
            MODE_DAMPING,
            "after a reset only new targets move the joints"
        );
        assert_eq!(
            pd.tick(&mut robot, Some(&t), 163, 308_000_000)
                .unwrap()
                .mode,
            MODE_FOLLOWING
        );
    }

    #[test]
    fn stop_latches_and_restart_forgets() {
        let mut robot = FakeRobot::new();
        let mut pd = core(&robot);
        let t = stand();
        pd.tick(&mut robot, Some(&t), 0, 0).unwrap();
        pd.begin(false, true, 1);
        assert!(pd.read_state(&mut robot, 1, 2_000_000).unwrap());
        let o = pd.drive(&mut robot, true, 1, 2_000_000).unwrap();
        assert_eq!(o.mode, MODE_DAMPING);
        assert_eq!(
            pd.supervisor().latched().map(|t| t.cause),
            Some(SafetyCause::OperatorStop)
        );
        pd.restart();
        assert!(pd.supervisor().latched().is_none());
        assert_eq!(
            pd.tick(&mut robot, None, 0, 0).unwrap().mode,
            MODE_DAMPING,
            "a restarted core has no targets"
        );
        assert_eq!(
            pd.tick(&mut robot, Some(&t), 1, 2_000_000).unwrap().mode,
            MODE_FOLLOWING
        );
    }

    #[test]
    fn overrun_streak_trips_but_one_long_stall_does_not() {
        let mut robot = FakeRobot::new();
        let mut pd = core(&robot);
        let n = u64::from(SafetyConfig::default().overrun_misses);
        // One stall that skipped 50 releases: one miss per skipped release.
        pd.observe_timing(50, 50, 10);
        assert!(pd.supervisor().latched().is_none());
        for k in 1..=n {
            pd.observe_timing(50 + k, 50, 10 + k);
        }
        assert_eq!(
            pd.supervisor().latched().map(|t| t.cause),
            Some(SafetyCause::Overrun)
        );
        assert_eq!(pd.tick(&mut robot, None, 99, 0).unwrap().mode, MODE_DAMPING);
    }

    #[test]
    fn detail_truncates_without_splitting_characters() {
        let mut buf = [0u8; SAFETY_DETAIL_LEN];
        let mut w = Detail {
            buf: &mut buf,
            len: 0,
        };
        let long = "é".repeat(40);
        std::fmt::Write::write_str(&mut w, &long).unwrap();
        assert_eq!(w.len, 64);
        assert!(std::str::from_utf8(&buf).is_ok());
    }
}
