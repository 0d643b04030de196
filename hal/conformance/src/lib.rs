//! The `RobotHal` conformance suite: one set of tests, run against every backend.
//!
//! A backend proves it behaves like the others by implementing [`Rig`] — the HAL under test
//! plus the few things only its test harness can do (let robot time pass, freeze the state
//! stream, look at what reached the motors) — and instantiating the suite with
//! [`conformance_tests!`]. Instantiated for: the fake ([`doggy_hal::fake::FakeRobot`],
//! `hal/conformance/tests/fake.rs`), MuJoCo (`hal/mujoco/tests/conformance.rs`) and the Go2
//! HAL over its emulator (`hal/conformance/tests/backends.rs`). The pattern is iceoryx2's
//! conformance tests: the property is written once, so a new backend cannot quietly differ.
//!
//! What every backend must do:
//!
//! | test | property |
//! |---|---|
//! | [`capabilities_are_usable`] | finite positive torque and velocity limits, ordered joint ranges |
//! | [`state_timestamps_advance`] | as robot time passes, each new state carries a later measurement time and a small age |
//! | [`stale_states_are_reported`] | when the state stream stops, the age grows with robot time and [`doggy_hal::Freshness::check`] refuses it — never "fresh" |
//! | [`torque_limits_are_honoured`] | a torque command far beyond the limits reaches the motors within them |
//! | [`nan_commands_are_refused`] | a NaN torque or set-point is refused or never reaches a motor |
//! | [`a_latch_damps`] | with the PD loop's latch reported and its damping command applied, the motors damp (no position gain) whatever phase the backend was in |
//! | [`exit_damping_is_sent`] | after the HAL is dropped, the motors hold damping (a simulator, whose motors end with it, says so and is exempt) |
//!
//! ```
//! use doggy_hal::fake::FakeRobot;
//! use doggy_hal_conformance::{FakeRig, Rig};
//!
//! let mut rig = FakeRig::new(FakeRobot::new());
//! doggy_hal_conformance::stale_states_are_reported(&mut rig);
//! doggy_hal_conformance::torque_limits_are_honoured(&mut rig);
//! ```

// Per-joint arrays side by side: joint-indexed loops read like the properties.
#![allow(clippy::needless_range_loop)]

use doggy_contract::{JointTargets, LowState, SafetyCause, NUM_JOINTS};
use doggy_hal::fake::{FakeRobot, MotorCommand};
use doggy_hal::{Actuation, HalError, RobotHal};

/// One PD period, ns: the step a rig's robot time moves in.
pub const PERIOD_NS: u64 = 2_000_000;
/// The staleness limit the suite checks against, ns (the default `[safety] max_state_age_ms`).
pub const STALE_LIMIT_NS: u64 = 100_000_000;

/// What reached the motors, contract order: the torque they apply (or the feed-forward with
/// set-points) and the driver gains.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motors {
    /// Torque command (torque mode) or feed-forward (set-points), N·m.
    pub tau: [f32; NUM_JOINTS],
    /// Position gain, N·m/rad (0: no position loop).
    pub kp: [f32; NUM_JOINTS],
    /// Velocity gain, N·m·s/rad.
    pub kd: [f32; NUM_JOINTS],
}

impl From<MotorCommand> for Motors {
    fn from(m: MotorCommand) -> Self {
        Self {
            tau: m.tau,
            kp: m.kp,
            kd: m.kd,
        }
    }
}

/// A backend under test with its harness.
pub trait Rig {
    /// The HAL under test.
    fn hal(&mut self) -> &mut dyn RobotHal;
    /// Let `ns` of robot time pass with nothing new commanded: `advance` in PD periods for a
    /// simulator; real time (and `advance` for the HAL's own clock) for a robot.
    fn pass(&mut self, ns: u64);
    /// Stop the robot's state stream (the robot itself keeps running).
    fn freeze_state(&mut self);
    /// Bring the backend to where it follows commands (a robot's deploy machine: stand up,
    /// hold, policy). Default: it already does.
    fn activate(&mut self) {}
    /// What the motors got last, after everything the backend does to a command; `None`
    /// before the first command.
    fn motors(&mut self) -> Option<Motors>;
    /// Drop the HAL; what the motors hold afterwards, or why there are none (a simulator's
    /// motors end with it).
    fn drop_hal(&mut self) -> Result<Motors, &'static str>;
}

/// A state read that must succeed.
fn read(rig: &mut dyn Rig, s: &mut LowState) -> doggy_hal::Freshness {
    rig.hal()
        .read_state(s)
        .unwrap_or_else(|e| panic!("read_state failed: {e}"))
}

/// One command and a PD period for it to reach the motors.
fn command(rig: &mut dyn Rig, a: Actuation<'_>) -> Result<(), HalError> {
    let r = rig.hal().apply(a);
    rig.pass(PERIOD_NS);
    r
}

/// Limits a supervisor can enforce.
pub fn capabilities_are_usable(rig: &mut dyn Rig) {
    let c = rig.hal().capabilities().clone();
    for j in 0..NUM_JOINTS {
        assert!(
            c.torque_limit[j].is_finite() && c.torque_limit[j] > 0.0,
            "{c:?}"
        );
        assert!(c.velocity_limit[j].is_finite() && c.velocity_limit[j] > 0.0);
        let (lo, hi) = c.joint_range[j];
        assert!(lo < hi, "joint {j}: range {lo} … {hi}");
    }
}

/// New states carry later measurement times, and a fresh state is young.
pub fn state_timestamps_advance(rig: &mut dyn Rig) {
    let mut s = LowState::default();
    let mut last = read(rig, &mut s);
    for _ in 0..5 {
        rig.pass(10 * PERIOD_NS);
        let f = read(rig, &mut s);
        assert!(
            f.measured_ns > last.measured_ns,
            "no newer measurement after 20 ms: {last:?} then {f:?}"
        );
        assert!(f.age_ns < STALE_LIMIT_NS, "a live state is {f:?}");
        last = f;
    }
}

/// A frozen state stream is reported with its true, growing age, and refused as stale.
pub fn stale_states_are_reported(rig: &mut dyn Rig) {
    let mut s = LowState::default();
    let fresh = read(rig, &mut s);
    assert!(fresh.check(STALE_LIMIT_NS).is_ok(), "{fresh:?}");
    rig.freeze_state();
    rig.pass(3 * STALE_LIMIT_NS / 2);
    let old = read(rig, &mut s);
    rig.pass(10 * PERIOD_NS);
    let older = read(rig, &mut s);
    assert_eq!(
        older.measured_ns, old.measured_ns,
        "a frozen stream produced a new measurement"
    );
    assert!(older.age_ns > old.age_ns, "{old:?} then {older:?}");
    assert!(older.age_ns >= STALE_LIMIT_NS, "{older:?}");
    match older.check(STALE_LIMIT_NS) {
        Err(HalError::StateStale { age_ns, limit_ns }) => {
            assert_eq!((age_ns, limit_ns), (older.age_ns, STALE_LIMIT_NS))
        }
        other => panic!(
            "a {:?} ms old state passed: {other:?}",
            older.age_ns / 1_000_000
        ),
    }
}

/// Torques far beyond the limits reach the motors clamped.
pub fn torque_limits_are_honoured(rig: &mut dyn Rig) {
    rig.activate();
    let lim = rig.hal().capabilities().torque_limit;
    let mut s = LowState::default();
    for sign in [1.0f32, -1.0] {
        read(rig, &mut s);
        let tau: [f32; NUM_JOINTS] = std::array::from_fn(|j| sign * (10.0 * lim[j] + 500.0));
        command(rig, Actuation::Torque(&tau)).expect("a finite torque is accepted");
        let m = rig.motors().expect("a command reached the motors");
        for j in 0..NUM_JOINTS {
            assert!(
                m.tau[j].is_finite() && m.tau[j].abs() <= lim[j] + 1e-3,
                "joint {j}: {} N·m beyond the limit {}",
                m.tau[j],
                lim[j]
            );
        }
    }
}

fn all_finite(m: &Motors) -> bool {
    m.tau
        .iter()
        .chain(&m.kp)
        .chain(&m.kd)
        .all(|v| v.is_finite())
}

/// NaN commands are refused or never reach a motor.
pub fn nan_commands_are_refused(rig: &mut dyn Rig) {
    rig.activate();
    let mut s = LowState::default();
    read(rig, &mut s);
    command(rig, Actuation::Torque(&[0.0; NUM_JOINTS])).expect("zero torque is accepted");
    let mut tau = [1.0f32; NUM_JOINTS];
    tau[4] = f32::NAN;
    read(rig, &mut s);
    let r = command(rig, Actuation::Torque(&tau));
    let m = rig.motors().expect("a command reached the motors");
    assert!(all_finite(&m), "NaN reached the motors: {m:?}");
    if r.is_ok() {
        // Accepted: then joint 4 must not be driven by it.
        assert!(m.tau[4] == 0.0 || m.kp[4] == 0.0, "{m:?}");
    }
    if rig.hal().capabilities().accepts_pd_setpoints {
        read(rig, &mut s);
        let mut jt = JointTargets::default();
        jt.kp = [20.0; NUM_JOINTS];
        jt.kd = [1.0; NUM_JOINTS];
        jt.q[7] = f32::NAN;
        let r = command(rig, Actuation::PdSetpoints(&jt));
        let m = rig.motors().expect("a command reached the motors");
        assert!(all_finite(&m), "NaN reached the motors: {m:?}");
        if r.is_ok() {
            assert_eq!(m.kp[7], 0.0, "a NaN position target kept its gain: {m:?}");
        }
    }
}

/// With the latch reported and the PD loop's damping command applied, the motors damp.
pub fn a_latch_damps(rig: &mut dyn Rig) {
    rig.activate();
    let mut s = LowState::default();
    read(rig, &mut s);
    let setpoints = rig.hal().capabilities().accepts_pd_setpoints;
    rig.hal().safety_latched(Some(SafetyCause::Tilt));
    // What the PD loop sends while latched: driver damping, or −kd·q̇ as torque.
    let mut damp = JointTargets::default();
    damp.kd = [0.5; NUM_JOINTS];
    let tau: [f32; NUM_JOINTS] = std::array::from_fn(|j| -0.5 * s.dq[j]);
    for _ in 0..5 {
        read(rig, &mut s);
        rig.hal().safety_latched(Some(SafetyCause::Tilt));
        let r = if setpoints {
            command(rig, Actuation::PdSetpoints(&damp))
        } else {
            command(rig, Actuation::Torque(&tau))
        };
        r.expect("the damping command is accepted");
    }
    let m = rig.motors().expect("a command reached the motors");
    assert!(all_finite(&m));
    for j in 0..NUM_JOINTS {
        assert_eq!(
            m.kp[j], 0.0,
            "joint {j} keeps a position gain while latched: {m:?}"
        );
        assert!(
            m.kd[j] > 0.0 || m.tau[j].abs() <= 0.5 * s.dq[j].abs() + 1.0,
            "joint {j} is neither damped nor limp: {m:?}"
        );
    }
}

/// After the HAL is dropped, the motors hold damping.
pub fn exit_damping_is_sent(rig: &mut dyn Rig) {
    rig.activate();
    let mut s = LowState::default();
    read(rig, &mut s);
    let _ = command(rig, Actuation::Torque(&[0.0; NUM_JOINTS]));
    match rig.drop_hal() {
        Ok(m) => {
            for j in 0..NUM_JOINTS {
                assert_eq!(m.kp[j], 0.0, "{m:?}");
                assert!(m.kd[j] > 0.0, "joint {j} is not damped after exit: {m:?}");
                assert_eq!(m.tau[j], 0.0, "{m:?}");
            }
        }
        Err(why) => eprintln!("exit damping: not applicable: {why}"),
    }
}

/// Every test of the suite as a `#[test]`, each on a fresh rig from `$make` (an expression
/// giving a `Box<dyn Rig>`, evaluated once per test).
#[macro_export]
macro_rules! conformance_tests {
    ($make:expr) => {
        #[test]
        fn hal_capabilities_are_usable() {
            $crate::capabilities_are_usable(&mut *$make);
        }
        #[test]
        fn hal_state_timestamps_advance() {
            $crate::state_timestamps_advance(&mut *$make);
        }
        #[test]
        fn hal_stale_states_are_reported() {
            $crate::stale_states_are_reported(&mut *$make);
        }
        #[test]
        fn hal_torque_limits_are_honoured() {
            $crate::torque_limits_are_honoured(&mut *$make);
        }
        #[test]
        fn hal_nan_commands_are_refused() {
            $crate::nan_commands_are_refused(&mut *$make);
        }
        #[test]
        fn hal_a_latch_damps() {
            $crate::a_latch_damps(&mut *$make);
        }
        #[test]
        fn hal_exit_damping_is_sent() {
            $crate::exit_damping_is_sent(&mut *$make);
        }
    };
}

/// The rig of [`FakeRobot`] (the fake every service test can use).
pub struct FakeRig {
    robot: Option<FakeRobot>,
    after_exit: std::sync::Arc<std::sync::Mutex<Option<MotorCommand>>>,
}

impl FakeRig {
    /// Around a fake robot.
    pub fn new(robot: FakeRobot) -> Self {
        Self {
            after_exit: robot.after_exit(),
            robot: Some(robot),
        }
    }

    fn robot(&mut self) -> &mut FakeRobot {
        self.robot.as_mut().expect("the HAL was dropped")
    }
}

impl Rig for FakeRig {
    fn hal(&mut self) -> &mut dyn RobotHal {
        self.robot()
    }
    fn pass(&mut self, ns: u64) {
        for _ in 0..ns.div_ceil(PERIOD_NS) {
            self.robot().advance(PERIOD_NS).expect("advance");
        }
    }
    fn freeze_state(&mut self) {
        self.robot().freeze(true);
    }
    fn motors(&mut self) -> Option<Motors> {
        self.robot().motors().map(Motors::from)
    }
    fn drop_hal(&mut self) -> Result<Motors, &'static str> {
        drop(self.robot.take());
        let m = *self.after_exit.lock().unwrap_or_else(|p| p.into_inner());
        m.map(Motors::from)
            .ok_or("the fake left nothing on its motors")
    }
}
