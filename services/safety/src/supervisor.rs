//! The supervisor: per-tick checks, the PD law, latched damping and the final clamp.

// Per-joint arrays side by side (state, targets, limits, torques): joint-indexed loops read
// like the equations.
#![allow(clippy::needless_range_loop)]

use doggy_contract::{
    JointTargets, LowState, SafetyCause, MODE_DAMPING, MODE_FOLLOWING, MODE_HOLDING, NO_JOINT,
    NUM_JOINTS,
};
use doggy_control::{clamp_torque, cos_tilt, quat_norm};
use doggy_hal::Capabilities;

use crate::config::{SafetyConfig, SafetyError};

/// A quaternion whose norm is further than this from 1 is not an orientation.
pub const QUAT_NORM_TOLERANCE: f32 = 0.1;

/// The limits the supervisor enforces, per joint, resolved once from the HAL's
/// capabilities and `[safety]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Lowest allowed joint position (range lower bound − margin), rad.
    pub q_min: [f32; NUM_JOINTS],
    /// Highest allowed joint position, rad.
    pub q_max: [f32; NUM_JOINTS],
    /// Lowest allowed joint target, rad.
    pub target_min: [f32; NUM_JOINTS],
    /// Highest allowed joint target, rad.
    pub target_max: [f32; NUM_JOINTS],
    /// Largest allowed |q̇|, rad/s.
    pub dq_max: [f32; NUM_JOINTS],
    /// Largest allowed |τ_est|, N·m.
    pub tau_est_max: [f32; NUM_JOINTS],
    /// Largest PD command before it counts as broken, N·m.
    pub tau_cmd_max: [f32; NUM_JOINTS],
    /// The torque limit: nothing beyond it ever reaches the HAL, N·m.
    pub tau_max: [f32; NUM_JOINTS],
    /// Largest position gain.
    pub max_kp: f32,
    /// Largest velocity gain.
    pub max_kd: f32,
    /// cos of the largest tilt.
    pub min_cos_tilt: f32,
    /// Largest tilt, degrees (for reports).
    pub max_tilt_deg: f32,
    /// Damping gain while tripped.
    pub damping_kd: f32,
}

impl Limits {
    /// Resolve from a backend's capabilities and `[safety]`. Fails on an invalid config or on
    /// torque limits that are not finite and positive.
    pub fn new(caps: &Capabilities, cfg: &SafetyConfig) -> Result<Self, SafetyError> {
        cfg.validate()?;
        let mut l = Limits {
            q_min: [0.0; NUM_JOINTS],
            q_max: [0.0; NUM_JOINTS],
            target_min: [0.0; NUM_JOINTS],
            target_max: [0.0; NUM_JOINTS],
            dq_max: [0.0; NUM_JOINTS],
            tau_est_max: [0.0; NUM_JOINTS],
            tau_cmd_max: [0.0; NUM_JOINTS],
            tau_max: [0.0; NUM_JOINTS],
            max_kp: cfg.max_kp,
            max_kd: cfg.max_kd,
            min_cos_tilt: cfg.max_tilt_deg.to_radians().cos(),
            max_tilt_deg: cfg.max_tilt_deg,
            damping_kd: cfg.damping_kd,
        };
        for i in 0..NUM_JOINTS {
            let t = caps.torque_limit[i];
            if !(t.is_finite() && t > 0.0) {
                return Err(SafetyError::Capabilities(format!(
                    "torque limit of joint {i} is {t}; expected a finite number > 0"
                )));
            }
            let (lo, hi) = caps.joint_range[i];
            if lo.is_nan() || hi.is_nan() || lo > hi {
                return Err(SafetyError::Capabilities(format!(
                    "joint {i} range ({lo}, {hi}) is not a range"
                )));
            }
            let v = caps.velocity_limit[i];
            if v.is_nan() || v <= 0.0 {
                return Err(SafetyError::Capabilities(format!(
                    "velocity limit of joint {i} is {v}; expected > 0"
                )));
            }
            l.q_min[i] = lo - cfg.joint_margin_rad;
            l.q_max[i] = hi + cfg.joint_margin_rad;
            l.target_min[i] = lo - cfg.target_margin_rad;
            l.target_max[i] = hi + cfg.target_margin_rad;
            l.dq_max[i] = (v + cfg.velocity_margin_rad_s).min(cfg.max_joint_velocity_rad_s);
            l.tau_est_max[i] = (t + cfg.tau_est_margin_nm).min(cfg.max_tau_est_nm);
            l.tau_cmd_max[i] = t * cfg.command_torque_factor;
            l.tau_max[i] = t;
        }
        Ok(l)
    }
}

/// A trip: which rule, which joint, the value and the limit it crossed, when.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    /// The rule.
    pub cause: SafetyCause,
    /// Joint index in the contract order, or [`NO_JOINT`].
    pub joint: u8,
    /// The value that tripped (units per [`SafetyCause`]).
    pub value: f32,
    /// The limit it crossed.
    pub limit: f32,
    /// PD tick.
    pub tick: u64,
}

impl Trip {
    fn at(cause: SafetyCause, joint: usize, value: f32, limit: f32) -> Self {
        Self {
            cause,
            joint: joint as u8,
            value,
            limit,
            tick: 0,
        }
    }
    fn whole(cause: SafetyCause, value: f32, limit: f32) -> Self {
        Self {
            joint: NO_JOINT,
            ..Self::at(cause, 0, value, limit)
        }
    }
}

/// What the joints should do this tick, as the PD service decided from its watchdogs.
#[derive(Debug, Clone, Copy)]
pub enum Demand<'a> {
    /// Track fresh targets.
    Follow(&'a JointTargets),
    /// Keep tracking the last targets, which are stale.
    Hold(&'a JointTargets),
    /// No targets yet: damp with this gain (not a trip).
    Idle {
        /// Velocity gain.
        kd: f32,
    },
}

/// `τ = kp(q* − q) + kd(q̇* − q̇) + τ_ff` of joint `i`, unclamped: [`doggy_control::pd_torque`].
#[inline]
pub fn pd_law(targets: &JointTargets, state: &LowState, i: usize) -> f32 {
    doggy_control::pd_torque(
        targets.kp[i],
        targets.kd[i],
        targets.q[i],
        targets.dq[i],
        targets.tau_ff[i],
        state.q[i],
        state.dq[i],
    )
}

/// The first rule the state breaks, if any.
pub fn check_state(state: &LowState, l: &Limits) -> Option<Trip> {
    use SafetyCause::*;
    for i in 0..NUM_JOINTS {
        for v in [state.q[i], state.dq[i], state.tau_est[i]] {
            if !v.is_finite() {
                return Some(Trip::at(NonFiniteState, i, v, 0.0));
            }
        }
    }
    if let Some(v) = state.imu.quat.iter().find(|v| !v.is_finite()) {
        return Some(Trip::whole(NonFiniteState, *v, 0.0));
    }
    for i in 0..NUM_JOINTS {
        let q = state.q[i];
        if q < l.q_min[i] {
            return Some(Trip::at(JointPosition, i, q, l.q_min[i]));
        }
        if q > l.q_max[i] {
            return Some(Trip::at(JointPosition, i, q, l.q_max[i]));
        }
        if state.dq[i].abs() > l.dq_max[i] {
            return Some(Trip::at(JointVelocity, i, state.dq[i], l.dq_max[i]));
        }
        if state.tau_est[i].abs() > l.tau_est_max[i] {
            return Some(Trip::at(
                TorqueEstimate,
                i,
                state.tau_est[i],
                l.tau_est_max[i],
            ));
        }
    }
    let q = state.imu.quat;
    let norm = quat_norm(q);
    if !((1.0 - QUAT_NORM_TOLERANCE)..=(1.0 + QUAT_NORM_TOLERANCE)).contains(&norm) {
        return Some(Trip::whole(ImuInvalid, norm, 1.0));
    }
    let c = cos_tilt(q);
    if c < l.min_cos_tilt {
        let deg = c.clamp(-1.0, 1.0).acos().to_degrees();
        return Some(Trip::whole(Tilt, deg, l.max_tilt_deg));
    }
    Option::None
}

/// The first rule the targets break, if any (the commanded torque is checked separately).
pub fn check_targets(t: &JointTargets, l: &Limits) -> Option<Trip> {
    use SafetyCause::*;
    for i in 0..NUM_JOINTS {
        for v in [t.q[i], t.dq[i], t.kp[i], t.kd[i], t.tau_ff[i]] {
            if !v.is_finite() {
                return Some(Trip::at(NonFiniteTarget, i, v, 0.0));
            }
        }
    }
    for i in 0..NUM_JOINTS {
        if t.kp[i] < 0.0 {
            return Some(Trip::at(Gain, i, t.kp[i], 0.0));
        }
        if t.kp[i] > l.max_kp {
            return Some(Trip::at(Gain, i, t.kp[i], l.max_kp));
        }
        if t.kd[i] < 0.0 {
            return Some(Trip::at(Gain, i, t.kd[i], 0.0));
        }
        if t.kd[i] > l.max_kd {
            return Some(Trip::at(Gain, i, t.kd[i], l.max_kd));
        }
        if t.q[i] < l.target_min[i] {
            return Some(Trip::at(TargetRange, i, t.q[i], l.target_min[i]));
        }
        if t.q[i] > l.target_max[i] {
            return Some(Trip::at(TargetRange, i, t.q[i], l.target_max[i]));
        }
    }
    Option::None
}

/// The outcome of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// `LowState::damping`: [`MODE_FOLLOWING`], [`MODE_DAMPING`] or [`MODE_HOLDING`].
    pub mode: u8,
    /// A trip latched in this tick.
    pub tripped: bool,
}

/// The supervisor. Pure and allocation-free: state, demand and tick in, torques out.
#[derive(Debug, Clone)]
pub struct Supervisor {
    limits: Limits,
    latched: Option<Trip>,
    trips: u32,
}

impl Supervisor {
    /// A supervisor enforcing `limits`, not tripped.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            latched: None,
            trips: 0,
        }
    }

    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The latched trip, if any (the first one since the last reset, with its values).
    pub fn latched(&self) -> Option<&Trip> {
        self.latched.as_ref()
    }

    /// Trips since start.
    pub fn trips(&self) -> u32 {
        self.trips
    }

    /// Latch a trip found outside the supervisor (a watchdog). A trip while latched is
    /// ignored: the first cause is kept. Returns true if this latched.
    pub fn trip(&mut self, mut trip: Trip, tick: u64) -> bool {
        if self.latched.is_some() {
            return false;
        }
        trip.tick = tick;
        self.latched = Some(trip);
        self.trips += 1;
        true
    }

    /// Latch `cause` (no joint) from a watchdog.
    pub fn trip_cause(&mut self, cause: SafetyCause, value: f32, limit: f32, tick: u64) -> bool {
        self.trip(Trip::whole(cause, value, limit), tick)
    }

    /// Operator reset: clear the latch. Returns the trip that was latched. If the fault is
    /// still there, the next [`Supervisor::step`] trips again.
    pub fn reset(&mut self) -> Option<Trip> {
        self.latched.take()
    }

    /// One PD tick: check the state and the demanded targets, compute the torques into `tau`.
    /// Any broken rule latches damping (kp 0, kd `damping_kd`) in this same tick. Whatever the
    /// inputs, every `tau[i]` is finite and within ±`tau_max[i]`.
    pub fn step(
        &mut self,
        state: &LowState,
        demand: Demand<'_>,
        tick: u64,
        tau: &mut [f32; NUM_JOINTS],
    ) -> Decision {
        let mut tripped = false;
        if self.latched.is_none() {
            let mut found = check_state(state, &self.limits);
            if found.is_none() {
                if let Demand::Follow(t) | Demand::Hold(t) = demand {
                    found = check_targets(t, &self.limits);
                    if found.is_none() {
                        for i in 0..NUM_JOINTS {
                            let raw = pd_law(t, state, i);
                            tau[i] = raw;
                            if raw.is_nan() || raw.abs() > self.limits.tau_cmd_max[i] {
                                found = Some(Trip::at(
                                    SafetyCause::TorqueCommand,
                                    i,
                                    raw,
                                    self.limits.tau_cmd_max[i],
                                ));
                                break;
                            }
                        }
                    }
                }
            }
            if let Some(trip) = found {
                tripped = self.trip(trip, tick);
            }
        }
        let l = &self.limits;
        let mode = if self.latched.is_some() {
            for i in 0..NUM_JOINTS {
                tau[i] = -l.damping_kd * state.dq[i];
            }
            MODE_DAMPING
        } else {
            match demand {
                // The torques were computed above.
                Demand::Follow(_) => MODE_FOLLOWING,
                Demand::Hold(_) => MODE_HOLDING,
                Demand::Idle { kd } => {
                    for i in 0..NUM_JOINTS {
                        tau[i] = -kd * state.dq[i];
                    }
                    MODE_DAMPING
                }
            }
        };
        for i in 0..NUM_JOINTS {
            tau[i] = clamp_torque(tau[i], l.tau_max[i]);
        }
        Decision { mode, tripped }
    }
}

/// Damping torques `−kd·q̇`, clamped; joints with a non-finite velocity get 0.
pub fn damping_torque(
    state: &LowState,
    kd: f32,
    limit: &[f32; NUM_JOINTS],
    tau: &mut [f32; NUM_JOINTS],
) {
    for i in 0..NUM_JOINTS {
        tau[i] = clamp_torque(-kd * state.dq[i], limit[i]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn caps() -> Capabilities {
        Capabilities {
            backend: "test",
            simulated: true,
            has_camera: false,
            accepts_pd_setpoints: false,
            pd_on_motors: false,
            torque_limit: [30.0; NUM_JOINTS],
            joint_range: [(-1.0, 1.0); NUM_JOINTS],
            velocity_limit: [30.0; NUM_JOINTS],
        }
    }

    fn sup() -> Supervisor {
        Supervisor::new(Limits::new(&caps(), &SafetyConfig::default()).unwrap())
    }

    fn targets() -> JointTargets {
        let mut t = JointTargets::default();
        t.kp = [35.0; NUM_JOINTS];
        t.kd = [0.6; NUM_JOINTS];
        t
    }

    /// One tick with the given state and targets; returns (decision, torques).
    fn run(s: &mut Supervisor, st: &LowState, t: &JointTargets) -> (Decision, [f32; NUM_JOINTS]) {
        let mut tau = [0.0; NUM_JOINTS];
        let d = s.step(st, Demand::Follow(t), 7, &mut tau);
        (d, tau)
    }

    fn assert_trips(
        st: &LowState,
        t: &JointTargets,
        cause: SafetyCause,
        joint: u8,
        value: f32,
        limit: f32,
    ) {
        let mut s = sup();
        let (d, tau) = run(&mut s, st, t);
        assert!(d.tripped, "{cause:?} did not trip");
        assert_eq!(d.mode, MODE_DAMPING);
        let trip = *s.latched().unwrap();
        assert_eq!(trip.cause, cause);
        assert_eq!(trip.joint, joint);
        assert_eq!(trip.tick, 7);
        if value.is_nan() {
            assert!(trip.value.is_nan());
        } else if value.is_infinite() {
            assert_eq!(trip.value, value);
        } else {
            assert!((trip.value - value).abs() < 1e-3, "{trip:?}");
        }
        assert!((trip.limit - limit).abs() < 1e-3, "{trip:?}");
        // Same tick: damping, kp 0.
        for i in 0..NUM_JOINTS {
            let expect = clamp_torque(-0.5 * st.dq[i], 30.0);
            assert_eq!(tau[i], expect, "joint {i}");
        }
    }

    #[test]
    fn clean_inputs_follow_the_pd_law_clamped() {
        let mut s = sup();
        let mut t = targets();
        t.q[0] = 0.5;
        t.q[1] = 1.0;
        let mut st = LowState::default();
        st.q[1] = 0.2;
        st.dq[0] = 1.0;
        let (d, tau) = run(&mut s, &st, &t);
        assert_eq!(
            d,
            Decision {
                mode: MODE_FOLLOWING,
                tripped: false
            }
        );
        assert!((tau[0] - (35.0 * 0.5 - 0.6)).abs() < 1e-5);
        assert_eq!(tau[1], 28.0);
        // Saturation (28 < 35·0.8 = 28 … push it): clamped, no trip below 3× the limit.
        t.q[1] = 1.09;
        st.q[1] = -1.09;
        let (d, tau) = run(&mut s, &st, &t);
        assert_eq!(d.mode, MODE_FOLLOWING);
        assert_eq!(tau[1], 30.0);
    }

    #[test]
    fn each_state_rule_trips_with_its_values() {
        let t = targets();
        let mut st = LowState::default();
        st.q[4] = 1.2;
        assert_trips(&st, &t, SafetyCause::JointPosition, 4, 1.2, 1.1);
        let mut st = LowState::default();
        st.q[4] = -1.2;
        assert_trips(&st, &t, SafetyCause::JointPosition, 4, -1.2, -1.1);
        let mut st = LowState::default();
        st.dq[2] = -41.0;
        // min(30 + 10, 40) = 40 rad/s.
        assert_trips(&st, &t, SafetyCause::JointVelocity, 2, -41.0, 40.0);
        let mut st = LowState::default();
        st.tau_est[11] = 41.0;
        assert_trips(&st, &t, SafetyCause::TorqueEstimate, 11, 41.0, 40.0);
        let mut st = LowState::default();
        st.dq[3] = f32::NAN;
        assert_trips(&st, &t, SafetyCause::NonFiniteState, 3, f32::NAN, 0.0);
        let mut st = LowState::default();
        st.imu.quat[2] = f32::INFINITY;
        assert_trips(
            &st,
            &t,
            SafetyCause::NonFiniteState,
            NO_JOINT,
            f32::INFINITY,
            0.0,
        );
        let mut st = LowState::default();
        st.imu.quat = [0.5, 0.0, 0.0, 0.0];
        assert_trips(&st, &t, SafetyCause::ImuInvalid, NO_JOINT, 0.5, 1.0);
        // 70° pitch: beyond 60°.
        let h = 35f32.to_radians();
        let mut st = LowState::default();
        st.imu.quat = [h.cos(), 0.0, h.sin(), 0.0];
        assert_trips(&st, &t, SafetyCause::Tilt, NO_JOINT, 70.0, 60.0);
    }

    #[test]
    fn tilt_below_the_limit_is_fine_and_upside_down_is_not() {
        let h = 25f32.to_radians();
        let mut st = LowState::default();
        st.imu.quat = [h.cos(), h.sin(), 0.0, 0.0]; // 50° roll
        let mut s = sup();
        assert!(!run(&mut s, &st, &targets()).0.tripped);
        st.imu.quat = [0.0, 1.0, 0.0, 0.0];
        assert_trips(&st, &targets(), SafetyCause::Tilt, NO_JOINT, 180.0, 60.0);
        // Yaw alone is no tilt.
        let mut s = sup();
        st.imu.quat = [0.0, 0.0, 0.0, 1.0];
        assert!(!run(&mut s, &st, &targets()).0.tripped);
    }

    #[test]
    fn each_target_rule_trips_with_its_values() {
        let st = LowState::default();
        let mut t = targets();
        t.q[5] = f32::NAN;
        assert_trips(&st, &t, SafetyCause::NonFiniteTarget, 5, f32::NAN, 0.0);
        let mut t = targets();
        t.tau_ff[0] = f32::NEG_INFINITY;
        assert_trips(
            &st,
            &t,
            SafetyCause::NonFiniteTarget,
            0,
            f32::NEG_INFINITY,
            0.0,
        );
        let mut t = targets();
        t.q[6] = 1.5;
        assert_trips(&st, &t, SafetyCause::TargetRange, 6, 1.5, 1.1);
        let mut t = targets();
        t.kp[1] = -1.0;
        assert_trips(&st, &t, SafetyCause::Gain, 1, -1.0, 0.0);
        let mut t = targets();
        t.kd[1] = 25.0;
        assert_trips(&st, &t, SafetyCause::Gain, 1, 25.0, 20.0);
        // Within range, but the PD law asks for 100 N·m > 3 × 30.
        let mut t = targets();
        t.tau_ff[9] = 100.0;
        assert_trips(&st, &t, SafetyCause::TorqueCommand, 9, 100.0, 90.0);
    }

    #[test]
    fn the_trip_latches_until_reset_and_keeps_the_first_cause() {
        let mut s = sup();
        let mut st = LowState::default();
        let t = targets();
        st.dq[0] = 50.0;
        let mut tau = [0.0; NUM_JOINTS];
        assert!(s.step(&st, Demand::Follow(&t), 3, &mut tau).tripped);
        // Clean again, and another fault: still the first trip, still damping.
        st.dq[0] = 1.0;
        for k in 4..100 {
            let d = s.step(&st, Demand::Follow(&t), k, &mut tau);
            assert_eq!(d.mode, MODE_DAMPING);
            assert!(!d.tripped);
        }
        assert!(!s.trip_cause(SafetyCause::Overrun, 12.0, 10.0, 100));
        let trip = *s.latched().unwrap();
        assert_eq!(
            (trip.cause, trip.joint, trip.tick),
            (SafetyCause::JointVelocity, 0, 3)
        );
        assert_eq!(tau[0], -0.5);
        assert_eq!(s.trips(), 1);
        // Reset: follows again.
        assert_eq!(s.reset().unwrap().cause, SafetyCause::JointVelocity);
        let d = s.step(&st, Demand::Follow(&t), 101, &mut tau);
        assert_eq!(d.mode, MODE_FOLLOWING);
        assert!((tau[0] - -0.6).abs() < 1e-6);
        // Reset while the fault persists: trips again in the same tick.
        st.dq[0] = 50.0;
        assert!(s.step(&st, Demand::Follow(&t), 102, &mut tau).tripped);
        s.reset();
        assert!(s.step(&st, Demand::Follow(&t), 103, &mut tau).tripped);
        assert_eq!(s.trips(), 3);
    }

    #[test]
    fn hold_and_idle_report_their_modes_and_idle_is_checked_too() {
        let mut s = sup();
        let st = LowState::default();
        let t = targets();
        let mut tau = [0.0; NUM_JOINTS];
        assert_eq!(
            s.step(&st, Demand::Hold(&t), 1, &mut tau).mode,
            MODE_HOLDING
        );
        let mut st2 = st;
        st2.dq = [2.0; NUM_JOINTS];
        let d = s.step(&st2, Demand::Idle { kd: 1.0 }, 2, &mut tau);
        assert_eq!(
            d,
            Decision {
                mode: MODE_DAMPING,
                tripped: false
            }
        );
        assert_eq!(tau, [-2.0; NUM_JOINTS]);
        st2.q[0] = 5.0;
        assert!(s.step(&st2, Demand::Idle { kd: 1.0 }, 3, &mut tau).tripped);
    }

    #[test]
    fn limits_reject_broken_capabilities() {
        let mut c = caps();
        c.torque_limit[3] = f32::INFINITY;
        let e = Limits::new(&c, &SafetyConfig::default()).unwrap_err();
        assert!(e.to_string().contains("torque limit of joint 3"), "{e}");
        let mut c = caps();
        c.joint_range[0] = (1.0, -1.0);
        assert!(Limits::new(&c, &SafetyConfig::default()).is_err());
        // Unlimited joints are allowed: no position trip.
        let mut c = caps();
        c.joint_range = [(f32::NEG_INFINITY, f32::INFINITY); NUM_JOINTS];
        let mut s = Supervisor::new(Limits::new(&c, &SafetyConfig::default()).unwrap());
        let mut st = LowState::default();
        st.q[0] = 100.0;
        let mut t = targets();
        t.q[0] = 100.0;
        assert!(!run(&mut s, &st, &t).0.tripped);
    }
}
