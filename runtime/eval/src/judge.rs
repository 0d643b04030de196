//! The rules of one trial, and the task that applies them inside a lockstep run.
//!
//! A trial is **a success** when the ball was caught (held by the grasp PD at some moment)
//! while the robot had left the ground with both front feet at most `max_attempts` times,
//! the robot did not fall at any moment, and it stands upright `hold_s` after the catch.
//! It **fell** when the safety supervisor latched a trip, the base dropped below
//! `fall_height_m`, or the body tilted beyond `fall_tilt_deg`. A trial without a catch ends
//! at `judge_from_s + time_limit_s` as a **time-out**.

use std::sync::{Arc, Mutex};

use doggy_bus::{PortDecl, Ports, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{topic, GroundTruth, LowState, SafetyCause, SafetyStatus};
use doggy_safety::tilt_deg;
use doggy_sched::{StopFlag, Task, TaskError, TickContext};
use serde::{Deserialize, Serialize};

/// The rules (`[eval]` in the runtime config; the defaults are the documented protocol).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrialRules {
    /// The policy takes over after this long (its stand ramp and hold), s.
    pub judge_from_s: f64,
    /// From then on, this long to catch the ball, s.
    pub time_limit_s: f64,
    /// After the catch the run goes on this long; the robot must be upright at its end, s.
    pub hold_s: f64,
    /// Leaps (both front feet off the ground) allowed up to the catch.
    pub max_attempts: u32,
    /// A foot carrying less than this normal force is off the ground, N.
    pub lift_force_n: f32,
    /// Both front feet must stay off at least this long to count as a leap, s.
    pub lift_min_s: f64,
    /// Base below this is a fall, m.
    pub fall_height_m: f64,
    /// Tilt beyond this is a fall, degrees (the safety supervisor trips at its own limit).
    pub fall_tilt_deg: f64,
    /// At the end the tilt must be at most this, degrees.
    pub upright_tilt_deg: f64,
}

impl Default for TrialRules {
    fn default() -> Self {
        Self {
            judge_from_s: 3.0,
            time_limit_s: 10.0,
            hold_s: 2.0,
            max_attempts: 3,
            lift_force_n: 2.0,
            lift_min_s: 0.05,
            fall_height_m: 0.15,
            fall_tilt_deg: 60.0,
            upright_tilt_deg: 30.0,
        }
    }
}

impl TrialRules {
    /// Check every value.
    pub fn validate(&self) -> Result<(), String> {
        for (v, n) in [
            (self.judge_from_s, "judge_from_s"),
            (self.hold_s, "hold_s"),
            (self.lift_min_s, "lift_min_s"),
            (self.fall_height_m, "fall_height_m"),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("eval.{n} must be a finite number >= 0, got {v}"));
            }
        }
        if !(self.time_limit_s.is_finite() && self.time_limit_s > 0.0 && self.time_limit_s <= 600.0)
        {
            return Err(format!(
                "eval.time_limit_s must be in (0, 600] s, got {}",
                self.time_limit_s
            ));
        }
        for (v, n) in [
            (self.fall_tilt_deg, "fall_tilt_deg"),
            (self.upright_tilt_deg, "upright_tilt_deg"),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 180.0) {
                return Err(format!("eval.{n} must be in (0, 180] degrees, got {v}"));
            }
        }
        if !(self.lift_force_n.is_finite() && self.lift_force_n >= 0.0) {
            return Err("eval.lift_force_n must be >= 0".into());
        }
        Ok(())
    }

    /// Executor time at which an undecided trial ends, ns.
    pub fn deadline_ns(&self) -> u64 {
        ((self.judge_from_s + self.time_limit_s) * 1e9) as u64
    }
}

/// How one trial went.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct TrialResult {
    /// Caught, no fall, upright at the end, within the attempts.
    pub success: bool,
    /// The ball was held by the grasp PD at some moment.
    pub caught: bool,
    /// Time of the first catch, s from the policy's takeover.
    pub catch_time_s: Option<f64>,
    /// Leaps counted up to the catch.
    pub attempts_at_catch: u32,
    /// Leaps counted in all.
    pub attempts: u32,
    /// The robot fell.
    pub fell: bool,
    /// Why it fell (safety trip cause, `low base`, `tilt`).
    pub fell_cause: Option<String>,
    /// When, s from the policy's takeover.
    pub fell_time_s: Option<f64>,
    /// No catch and no fall before the time limit.
    pub timed_out: bool,
    /// Closest mouth–ball distance during the trial, m.
    pub min_distance_m: f64,
    /// Mouth–ball distance at the catch, m.
    pub catch_distance_m: Option<f64>,
    /// Tilt at the end, degrees.
    pub final_tilt_deg: f64,
    /// Base height at the end, m.
    pub final_height_m: f64,
    /// Executor time the trial was decided, s.
    pub end_s: f64,
}

/// The rules applied to a stream of observations. Feed it in time order; once
/// [`Judge::decided`] is true, [`Judge::result`] is final.
#[derive(Debug, Clone)]
pub struct Judge {
    rules: TrialRules,
    r: TrialResult,
    off_since_ns: Option<u64>,
    counted_off: bool,
    caught_at_ns: Option<u64>,
    decided: bool,
    judge_from_ns: u64,
}

impl Judge {
    /// A judge for `rules`.
    pub fn new(rules: &TrialRules) -> Self {
        Self {
            rules: rules.clone(),
            r: TrialResult {
                min_distance_m: f64::INFINITY,
                ..TrialResult::default()
            },
            off_since_ns: None,
            counted_off: false,
            caught_at_ns: None,
            decided: false,
            judge_from_ns: (rules.judge_from_s * 1e9) as u64,
        }
    }

    fn rel_s(&self, t_ns: u64) -> f64 {
        (t_ns as f64 - self.judge_from_ns as f64) * 1e-9
    }

    /// Foot forces (contract order FL, FR, RL, RR) at `t_ns`.
    pub fn feet(&mut self, t_ns: u64, foot_force: [f32; 4]) {
        if self.decided {
            return;
        }
        let off =
            foot_force[0] < self.rules.lift_force_n && foot_force[1] < self.rules.lift_force_n;
        if !off {
            self.off_since_ns = None;
            self.counted_off = false;
            return;
        }
        let since = *self.off_since_ns.get_or_insert(t_ns);
        let min_ns = (self.rules.lift_min_s * 1e9) as u64;
        if !self.counted_off && t_ns.saturating_sub(since) >= min_ns && t_ns >= self.judge_from_ns {
            self.counted_off = true;
            self.r.attempts += 1;
        }
    }

    /// A latched safety trip.
    pub fn safety(&mut self, t_ns: u64, status: &SafetyStatus) {
        if status.latched != 0 && status.cause != SafetyCause::None as u8 {
            let cause = format!("safety trip: {}", status.cause().as_str());
            self.fall(t_ns, cause);
        }
    }

    fn fall(&mut self, t_ns: u64, cause: String) {
        if self.decided || self.r.fell {
            return;
        }
        self.r.fell = true;
        self.r.fell_cause = Some(cause);
        self.r.fell_time_s = Some(self.rel_s(t_ns));
        self.finish(t_ns, None);
    }

    /// The simulator's ground truth at `t_ns`.
    pub fn truth(&mut self, t_ns: u64, gt: &GroundTruth) {
        if self.decided {
            return;
        }
        let d = {
            let b = gt.ball_pos;
            let m = gt.mouth_pos;
            let v = [b[0] - m[0], b[1] - m[1], b[2] - m[2]];
            f64::from((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        };
        self.r.min_distance_m = self.r.min_distance_m.min(d);
        let tilt = tilt_deg(gt.base_quat);
        let height = f64::from(gt.base_pos[2]);
        if height < self.rules.fall_height_m {
            return self.fall(t_ns, format!("base below {} m", self.rules.fall_height_m));
        }
        if tilt > self.rules.fall_tilt_deg {
            return self.fall(t_ns, format!("tilt beyond {}°", self.rules.fall_tilt_deg));
        }
        if gt.caught != 0 && self.caught_at_ns.is_none() {
            self.caught_at_ns = Some(t_ns);
            self.r.caught = true;
            self.r.catch_time_s = Some(self.rel_s(t_ns));
            self.r.catch_distance_m = Some(d);
            // A leap in progress but not yet confirmed still counts: the catch happened in it.
            let pending = usize::from(self.off_since_ns.is_some() && !self.counted_off) as u32;
            self.r.attempts_at_catch = self.r.attempts + pending;
        }
        let hold_ns = (self.rules.hold_s * 1e9) as u64;
        if let Some(c) = self.caught_at_ns {
            if t_ns >= c + hold_ns {
                return self.finish(t_ns, Some((tilt, height)));
            }
        }
        if t_ns >= self.rules.deadline_ns() {
            self.finish(t_ns, Some((tilt, height)));
        }
    }

    fn finish(&mut self, t_ns: u64, end: Option<(f64, f64)>) {
        self.decided = true;
        self.r.end_s = t_ns as f64 * 1e-9;
        if let Some((tilt, height)) = end {
            self.r.final_tilt_deg = tilt;
            self.r.final_height_m = height;
        }
        let upright = end.is_some_and(|(tilt, height)| {
            tilt <= self.rules.upright_tilt_deg && height >= self.rules.fall_height_m
        });
        self.r.timed_out = !self.r.caught && !self.r.fell;
        self.r.success = self.r.caught
            && !self.r.fell
            && upright
            && self.r.attempts_at_catch <= self.rules.max_attempts;
    }

    /// Is the trial over?
    pub fn decided(&self) -> bool {
        self.decided
    }

    /// The result so far (final once decided).
    pub fn result(&self) -> &TrialResult {
        &self.r
    }
}

/// Where the referee leaves its verdict.
pub type Verdict = Arc<Mutex<Option<TrialResult>>>;

/// The referee: reads the PD loop's `LowState` (feet), `GroundTruth` (ball, base, catch) and
/// `SafetyStatus` in a lockstep run, applies the [`Judge`], and raises `stop` once the trial
/// is decided (the run then ends at once), leaving the result in `verdict`.
pub struct RefereeTask {
    judge: Judge,
    state_in: Subscriber<LowState>,
    truth_in: Subscriber<GroundTruth>,
    safety_in: Subscriber<SafetyStatus>,
    truth: GroundTruth,
    status: SafetyStatus,
    verdict: Verdict,
    stop: StopFlag,
}

impl RefereeTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[
            PortDecl::of::<LowState>(topic::LOW_STATE),
            PortDecl::of::<GroundTruth>(topic::GROUND_TRUTH),
            PortDecl::of::<SafetyStatus>(topic::SAFETY_STATUS),
        ],
        outputs: &[],
    };

    /// Open the [`RefereeTask::PORTS`].
    pub fn new(
        ports: &Ports,
        rules: &TrialRules,
        verdict: Verdict,
        stop: StopFlag,
    ) -> Result<Self, TaskError> {
        Ok(Self {
            judge: Judge::new(rules),
            state_in: ports.subscriber(topic::LOW_STATE)?,
            truth_in: ports.subscriber(topic::GROUND_TRUTH)?,
            safety_in: ports.subscriber(topic::SAFETY_STATUS)?,
            truth: GroundTruth::default(),
            status: SafetyStatus::default(),
            verdict,
            stop,
        })
    }
}

impl Task for RefereeTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        let judge = &mut self.judge;
        self.state_in
            .drain(|s| judge.feet(s.stamp_ns, s.foot_force))?;
        if self.safety_in.latest_into(&mut self.status)? {
            self.judge.safety(ctx.now_ns, &self.status);
        }
        if self.truth_in.latest_into(&mut self.truth)? {
            self.judge.truth(ctx.now_ns, &self.truth);
        }
        if self.judge.decided() {
            let mut v = self.verdict.lock().unwrap_or_else(|p| p.into_inner());
            if v.is_none() {
                *v = Some(self.judge.result().clone());
            }
            self.stop.raise();
        }
        Ok(())
    }
}

impl Traced for RefereeTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn standing(caught: bool) -> GroundTruth {
        let mut gt = GroundTruth::default();
        gt.base_pos = [0.0, 0.0, 0.3];
        gt.base_quat = [1.0, 0.0, 0.0, 0.0];
        gt.mouth_pos = [0.36, 0.0, 0.29];
        gt.ball_pos = if caught {
            [0.37, 0.0, 0.29]
        } else {
            [1.0, 0.0, 0.5]
        };
        gt.caught = u8::from(caught);
        gt
    }

    #[test]
    fn a_catch_held_upright_is_a_success() {
        let rules = TrialRules::default();
        let mut j = Judge::new(&rules);
        let mut t = 0;
        while !j.decided() {
            let caught = t >= 5_000 * MS;
            j.feet(t, [30.0; 4]);
            j.truth(t, &standing(caught));
            t += 10 * MS;
        }
        let r = j.result();
        assert!(r.success && r.caught && !r.fell && !r.timed_out, "{r:?}");
        assert!((r.catch_time_s.expect("time") - 2.0).abs() < 1e-9);
        assert!(
            (r.end_s - 7.0).abs() < 0.011,
            "ends hold_s after the catch: {}",
            r.end_s
        );
    }

    #[test]
    fn a_fall_after_the_catch_is_not_a_success() {
        let mut j = Judge::new(&TrialRules::default());
        j.truth(4_000 * MS, &standing(true));
        let mut fallen = standing(true);
        fallen.base_pos[2] = 0.1;
        j.truth(4_500 * MS, &fallen);
        let r = j.result();
        assert!(j.decided() && r.caught && r.fell && !r.success, "{r:?}");
        assert!(r
            .fell_cause
            .as_deref()
            .is_some_and(|c| c.contains("base below")));
    }

    #[test]
    fn a_safety_trip_is_a_fall() {
        let mut j = Judge::new(&TrialRules::default());
        let mut s = SafetyStatus::default();
        s.latched = 1;
        s.cause = SafetyCause::JointVelocity as u8;
        j.safety(3_500 * MS, &s);
        let r = j.result();
        assert!(j.decided() && r.fell && !r.success);
        assert_eq!(r.fell_cause.as_deref(), Some("safety trip: joint_velocity"));
    }

    #[test]
    fn no_catch_times_out_at_the_limit() {
        let rules = TrialRules::default();
        let mut j = Judge::new(&rules);
        let mut t = 0;
        while !j.decided() {
            j.truth(t, &standing(false));
            t += 20 * MS;
        }
        let r = j.result();
        assert!(r.timed_out && !r.success && !r.fell);
        assert!((r.end_s - 13.0).abs() < 0.021);
        assert!((r.min_distance_m - (0.64f64 * 0.64 + 0.21 * 0.21).sqrt()).abs() < 1e-3);
    }

    #[test]
    fn a_fourth_leap_before_the_catch_fails_the_trial() {
        let rules = TrialRules::default();
        let mut j = Judge::new(&rules);
        let mut t = 3_000 * MS;
        for _ in 0..4 {
            // 100 ms with both front feet off, then 200 ms on the ground.
            for k in 0..50 {
                j.feet(t + k * 2 * MS, [0.0, 0.0, 40.0, 40.0]);
            }
            t += 100 * MS;
            for k in 0..100 {
                j.feet(t + k * 2 * MS, [20.0; 4]);
            }
            t += 200 * MS;
        }
        assert_eq!(j.result().attempts, 4);
        let mut tt = t;
        while !j.decided() {
            j.truth(tt, &standing(true));
            tt += 10 * MS;
        }
        let r = j.result();
        assert!(r.caught && !r.success && r.attempts_at_catch == 4, "{r:?}");
        // One foot down is not a leap; a blip shorter than lift_min_s is not either.
        let mut j = Judge::new(&rules);
        for k in 0..100 {
            j.feet(3_000 * MS + k * 2 * MS, [0.0, 20.0, 40.0, 40.0]);
        }
        for k in 0..10 {
            j.feet(3_300 * MS + k * 2 * MS, [0.0, 0.0, 40.0, 40.0]);
        }
        assert_eq!(j.result().attempts, 0);
    }

    #[test]
    fn bad_rules_are_refused_by_name() {
        let mut r = TrialRules::default();
        r.time_limit_s = 0.0;
        assert!(r
            .validate()
            .expect_err("zero limit")
            .contains("time_limit_s"));
        let mut r = TrialRules::default();
        r.fall_tilt_deg = f64::NAN;
        assert!(r.validate().expect_err("nan").contains("fall_tilt_deg"));
    }
}
