//! The deployment state machine: what the motors are told in each phase of a run on the
//! robot. Pure: time comes in as `advance_ns(dt)`, inputs as requests, keys and states.
//!
//! ```text
//!  ZeroTorque ──Stand──► StandUp ──(ramp done)──► Hold ──Policy──► Policy
//!                                                   ▲─────Hold──────┘
//!  any phase ──Damp / fault──► Damping (latched: only a restart leaves it)
//! ```
//!
//! Remote keys: Start = stand up, A = policy, B = back to hold, Select = damping (e-stop).
//!
//! ```
//! use doggy_go2::deploy::{Deploy, DeployConfig, Phase, Request};
//! let mut d = Deploy::new(DeployConfig::default());
//! let q = [0.0; 12];
//! d.request(Request::Stand, &q);
//! assert_eq!(d.phase(), Phase::StandUp);
//! d.advance_ns(2_500_000_000);
//! assert_eq!(d.phase(), Phase::Hold);
//! d.request(Request::Damp, &q);
//! assert_eq!(d.command(&q, None).kd, [8.0; 12]);
//! ```

use doggy_contract::{SafetyCause, JOINT_NAMES, NUM_JOINTS};
use serde::Deserialize;

use crate::remote::Key;

/// legged_gym's Go2 default pose, contract order (FL, FR, RL, RR × hip, thigh, calf).
pub const DEFAULT_POSE: [f32; NUM_JOINTS] = [
    0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5,
];

/// Phase of a deployment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Motors in servo mode with zero gains and torque: the robot is limp.
    ZeroTorque,
    /// Linear ramp from the pose at the request to the stand pose.
    StandUp,
    /// Hold the stand pose.
    Hold,
    /// Follow the runtime's policy (through the PD service).
    Policy,
    /// kp 0, kd ≈ 8: the robot sinks slowly. Latched.
    Damping,
}

impl Phase {
    /// Lower-case name for logs and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::ZeroTorque => "zero_torque",
            Phase::StandUp => "stand_up",
            Phase::Hold => "hold",
            Phase::Policy => "policy",
            Phase::Damping => "damping",
        }
    }
}

/// What an operator (remote or CLI) asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Stand up from zero torque.
    Stand,
    /// Hand over to the policy (from hold).
    Policy,
    /// Leave the policy, hold the stand pose.
    Hold,
    /// Damping (e-stop).
    Damp,
}

/// Why the machine went to damping on its own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// The PD loop's safety supervisor latched damping (its checks of the state: NaN, joint
    /// range, velocity, estimated torque, tilt, …; docs/safety.md).
    Supervisor(SafetyCause),
    /// The policy's command was not finite.
    NonFinite,
    /// The policy's command had a negative gain (joint index, the gain).
    NegativeGain(usize, f32),
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Fault::Supervisor(c) => write!(f, "safety supervisor: {}", c.as_str()),
            Fault::NonFinite => write!(f, "non-finite command"),
            Fault::NegativeGain(j, g) => write!(f, "{} commanded with gain {g}", JOINT_NAMES[j]),
        }
    }
}

/// Settings of the state machine (part of `[go2]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeployConfig {
    /// Stand pose, rad, contract order.
    pub stand_pose: [f32; NUM_JOINTS],
    /// Stand-up ramp, s.
    pub ramp_s: f32,
    /// Gains while standing up and holding.
    pub stand_kp: f32,
    /// Damping gain while standing up and holding.
    pub stand_kd: f32,
    /// Damping gain of the damping phase.
    pub damping_kd: f32,
}

impl Default for DeployConfig {
    fn default() -> Self {
        Self {
            stand_pose: DEFAULT_POSE,
            ramp_s: 2.0,
            stand_kp: 40.0,
            stand_kd: 1.0,
            damping_kd: 8.0,
        }
    }
}

/// One command per joint, contract order: the motor driver's law
/// `tau + kp (q − q_now) + kd (dq − dq_now)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointCmd {
    /// Position targets, rad.
    pub q: [f32; NUM_JOINTS],
    /// Velocity targets, rad/s.
    pub dq: [f32; NUM_JOINTS],
    /// Position gains.
    pub kp: [f32; NUM_JOINTS],
    /// Velocity gains.
    pub kd: [f32; NUM_JOINTS],
    /// Feed-forward torque, N·m.
    pub tau: [f32; NUM_JOINTS],
}

impl JointCmd {
    /// True when every value is finite.
    pub fn is_finite(&self) -> bool {
        self.q
            .iter()
            .chain(&self.dq)
            .chain(&self.kp)
            .chain(&self.kd)
            .chain(&self.tau)
            .all(|v| v.is_finite())
    }
}

/// The state machine.
#[derive(Debug, Clone)]
pub struct Deploy {
    cfg: DeployConfig,
    phase: Phase,
    in_phase_ns: u64,
    ramp_from: [f32; NUM_JOINTS],
    prev_keys: u16,
    fault: Option<Fault>,
    joint_range: [(f32, f32); NUM_JOINTS],
}

impl Deploy {
    /// Start in zero torque.
    pub fn new(cfg: DeployConfig) -> Deploy {
        Deploy {
            cfg,
            phase: Phase::ZeroTorque,
            in_phase_ns: 0,
            ramp_from: [0.0; NUM_JOINTS],
            prev_keys: 0,
            fault: None,
            joint_range: [(f32::MIN, f32::MAX); NUM_JOINTS],
        }
    }

    /// Keep the stand-up ramp inside the joints' range: it starts from the measured pose
    /// clamped into `range`, so one wild reading cannot make the first set-point one.
    pub fn with_joint_range(mut self, range: [(f32, f32); NUM_JOINTS]) -> Deploy {
        self.joint_range = range;
        self
    }

    /// Current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Seconds spent in the current phase.
    pub fn time_in_phase_s(&self) -> f32 {
        self.in_phase_ns as f32 * 1e-9
    }

    /// The fault that caused damping, if any.
    pub fn fault(&self) -> Option<Fault> {
        self.fault
    }

    /// The settings.
    pub fn config(&self) -> &DeployConfig {
        &self.cfg
    }

    fn enter(&mut self, p: Phase) {
        self.phase = p;
        self.in_phase_ns = 0;
    }

    /// Apply an operator request; `q` is the measured pose (the ramp starts there, clamped
    /// into the joint range). Requests that make no sense in the current phase are ignored, and
    /// so is standing up from a pose that is not finite (the robot stays limp).
    pub fn request(&mut self, r: Request, q: &[f32; NUM_JOINTS]) {
        match (self.phase, r) {
            (Phase::Damping, _) => {}
            (_, Request::Damp) => self.enter(Phase::Damping),
            (Phase::ZeroTorque, Request::Stand) if q.iter().all(|v| v.is_finite()) => {
                for (j, from) in self.ramp_from.iter_mut().enumerate() {
                    let (lo, hi) = self.joint_range[j];
                    *from = q[j].clamp(lo, hi);
                }
                self.enter(Phase::StandUp);
            }
            (Phase::Hold, Request::Policy) => self.enter(Phase::Policy),
            (Phase::Policy, Request::Hold) => self.enter(Phase::Hold),
            _ => {}
        }
    }

    /// Feed the remote's key mask; acts on keys that went down since the last call.
    pub fn on_keys(&mut self, keys: u16, q: &[f32; NUM_JOINTS]) {
        let down = keys & !self.prev_keys;
        self.prev_keys = keys;
        // Damping first: an e-stop wins over anything pressed with it.
        for (key, req) in [
            (Key::Select, Request::Damp),
            (Key::Start, Request::Stand),
            (Key::A, Request::Policy),
            (Key::B, Request::Hold),
        ] {
            if down & key.bit() != 0 {
                self.request(req, q);
            }
        }
    }

    /// A fault: go to damping and remember why (the first fault is kept).
    pub fn on_fault(&mut self, f: Fault) {
        if self.phase != Phase::Damping {
            self.fault.get_or_insert(f);
            self.enter(Phase::Damping);
        }
    }

    /// Check the runtime's command while the policy drives the motors: one that is not
    /// finite or has a negative gain is a fault (damping). Returns the fault raised, if any.
    pub fn check_command(&mut self, policy: &JointCmd) -> Option<Fault> {
        if self.phase != Phase::Policy {
            return None;
        }
        let fault = if !policy.is_finite() {
            Some(Fault::NonFinite)
        } else {
            (0..NUM_JOINTS).find_map(|j| {
                let g = policy.kp[j].min(policy.kd[j]);
                (g < 0.0).then_some(Fault::NegativeGain(j, g))
            })
        };
        if let Some(f) = fault {
            self.on_fault(f);
        }
        fault
    }

    /// Let `dt_ns` pass: the stand-up ramp ends in hold.
    pub fn advance_ns(&mut self, dt_ns: u64) {
        self.in_phase_ns = self.in_phase_ns.saturating_add(dt_ns);
        if self.phase == Phase::StandUp && self.time_in_phase_s() >= self.cfg.ramp_s {
            self.enter(Phase::Hold);
        }
    }

    /// What the motors should do now. `policy` is the runtime's command (used in the policy
    /// phase; without one, or a non-finite one, the stand pose is held).
    pub fn command(&self, _q_now: &[f32; NUM_JOINTS], policy: Option<&JointCmd>) -> JointCmd {
        let c = &self.cfg;
        let hold = |q: [f32; NUM_JOINTS]| JointCmd {
            q,
            dq: [0.0; NUM_JOINTS],
            kp: [c.stand_kp; NUM_JOINTS],
            kd: [c.stand_kd; NUM_JOINTS],
            tau: [0.0; NUM_JOINTS],
        };
        match self.phase {
            Phase::ZeroTorque => JointCmd::default(),
            Phase::StandUp => hold(doggy_control::ramp(
                &self.ramp_from,
                &c.stand_pose,
                self.time_in_phase_s(),
                c.ramp_s,
            )),
            Phase::Hold => hold(c.stand_pose),
            Phase::Policy => match policy {
                Some(p) if p.is_finite() => *p,
                _ => hold(c.stand_pose),
            },
            Phase::Damping => JointCmd {
                kd: [c.damping_kd; NUM_JOINTS],
                ..JointCmd::default()
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LYING: [f32; NUM_JOINTS] = [
        0.0, 1.36, -2.65, 0.0, 1.36, -2.65, 0.0, 1.36, -2.65, 0.0, 1.36, -2.65,
    ];

    #[test]
    fn starts_limp_and_ramps_linearly_to_the_stand_pose_in_two_seconds() {
        let mut d = Deploy::new(DeployConfig::default());
        let z = d.command(&LYING, None);
        assert_eq!((z.kp, z.kd, z.tau), ([0.0; 12], [0.0; 12], [0.0; 12]));
        d.request(Request::Stand, &LYING);
        assert_eq!(d.phase(), Phase::StandUp);
        assert_eq!(d.command(&LYING, None).q, LYING);
        for _ in 0..500 {
            d.advance_ns(2_000_000);
        }
        let mid = d.command(&LYING, None);
        assert_eq!(d.phase(), Phase::StandUp);
        for j in 0..12 {
            let want = 0.5 * (LYING[j] + DEFAULT_POSE[j]);
            assert!(
                (mid.q[j] - want).abs() < 1e-3,
                "joint {j}: {} vs {want}",
                mid.q[j]
            );
            assert_eq!(mid.kp[j], 40.0);
        }
        for _ in 0..500 {
            d.advance_ns(2_000_000);
        }
        assert_eq!(d.phase(), Phase::Hold);
        assert_eq!(d.command(&LYING, None).q, DEFAULT_POSE);
    }

    #[test]
    fn policy_only_from_hold_and_its_command_passes_through() {
        let mut d = Deploy::new(DeployConfig::default());
        let q = DEFAULT_POSE;
        d.request(Request::Policy, &q);
        assert_eq!(d.phase(), Phase::ZeroTorque, "no policy from zero torque");
        d.request(Request::Stand, &q);
        d.request(Request::Policy, &q);
        assert_eq!(d.phase(), Phase::StandUp, "no policy during the ramp");
        d.advance_ns(2_000_000_000);
        d.request(Request::Policy, &q);
        assert_eq!(d.phase(), Phase::Policy);
        let mut p = JointCmd::default();
        p.tau[3] = 1.5;
        assert_eq!(d.command(&q, Some(&p)), p);
        assert_eq!(d.command(&q, None).q, DEFAULT_POSE, "no policy yet: hold");
        p.q[0] = f32::NAN;
        assert_eq!(d.command(&q, Some(&p)).q, DEFAULT_POSE, "NaN policy: hold");
        d.request(Request::Hold, &q);
        assert_eq!(d.phase(), Phase::Hold);
    }

    #[test]
    fn damping_is_latched_with_kp_zero_kd_eight() {
        let mut d = Deploy::new(DeployConfig::default());
        d.request(Request::Stand, &LYING);
        d.request(Request::Damp, &LYING);
        assert_eq!(d.phase(), Phase::Damping);
        let c = d.command(&LYING, None);
        assert_eq!(
            (c.kp, c.kd, c.tau, c.dq),
            ([0.0; 12], [8.0; 12], [0.0; 12], [0.0; 12])
        );
        d.request(Request::Stand, &LYING);
        d.on_keys(Key::Start.bit(), &LYING);
        assert_eq!(d.phase(), Phase::Damping);
    }

    #[test]
    fn remote_keys_act_on_the_press_not_the_hold() {
        let mut d = Deploy::new(DeployConfig::default());
        d.on_keys(Key::Start.bit(), &LYING);
        assert_eq!(d.phase(), Phase::StandUp);
        d.advance_ns(2_000_000_000);
        d.on_keys(Key::Start.bit() | Key::A.bit(), &LYING);
        assert_eq!(d.phase(), Phase::Policy);
        d.on_keys(Key::Start.bit() | Key::A.bit(), &LYING);
        d.on_keys(Key::B.bit(), &LYING);
        assert_eq!(d.phase(), Phase::Hold);
        d.on_keys(Key::B.bit() | Key::Select.bit(), &LYING);
        assert_eq!(d.phase(), Phase::Damping);
    }

    #[test]
    fn stand_up_starts_inside_the_joint_range_and_never_from_a_nan_pose() {
        let range = [(-1.0, 1.0); NUM_JOINTS];
        let mut d = Deploy::new(DeployConfig::default()).with_joint_range(range);
        let mut nan = LYING;
        nan[4] = f32::NAN;
        d.request(Request::Stand, &nan);
        assert_eq!(
            d.phase(),
            Phase::ZeroTorque,
            "a NaN reading does not start the ramp"
        );
        let mut wild = [0.5; NUM_JOINTS];
        wild[2] = 1e30;
        wild[7] = -7.0;
        d.request(Request::Stand, &wild);
        assert_eq!(d.phase(), Phase::StandUp);
        let first = d.command(&wild, None).q;
        assert_eq!((first[0], first[2], first[7]), (0.5, 1.0, -1.0));
    }

    #[test]
    fn a_policy_command_with_a_negative_gain_or_nan_is_a_fault() {
        let mut d = Deploy::new(DeployConfig::default());
        d.request(Request::Stand, &LYING);
        d.advance_ns(3_000_000_000);
        d.request(Request::Policy, &LYING);
        let mut cmd = JointCmd {
            kp: [20.0; NUM_JOINTS],
            kd: [0.5; NUM_JOINTS],
            ..JointCmd::default()
        };
        assert_eq!(d.check_command(&cmd), None);
        assert_eq!(d.phase(), Phase::Policy);
        cmd.kd[5] = -0.5;
        assert_eq!(d.check_command(&cmd), Some(Fault::NegativeGain(5, -0.5)));
        assert_eq!(d.phase(), Phase::Damping);
        assert_eq!(d.command(&LYING, Some(&cmd)).kp, [0.0; NUM_JOINTS]);
    }

    #[test]
    fn faults_go_to_damping_and_the_first_is_remembered() {
        let z = [0.0; 12];
        let mut d = Deploy::new(DeployConfig::default());
        d.on_fault(Fault::Supervisor(SafetyCause::JointVelocity));
        assert_eq!(d.phase(), Phase::Damping, "even limp: damping, latched");
        d.on_fault(Fault::NonFinite);
        d.request(Request::Stand, &z);
        assert_eq!(d.phase(), Phase::Damping);
        assert_eq!(
            d.fault(),
            Some(Fault::Supervisor(SafetyCause::JointVelocity))
        );
        assert_eq!(
            d.fault().unwrap().to_string(),
            "safety supervisor: joint_velocity"
        );
    }
}
