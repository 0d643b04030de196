//! The PD loop's state-age watchdog and its reaction to a failing sibling task, on the fake
//! robot (`doggy_hal::fake`): a state stream that stops is never "fresh" — the tick after it
//! grows older than `[safety] max_state_age_ms` damps and latches, and neither path
//! allocates.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use doggy_alloc_count::{counted, CountingAllocator};
use doggy_bus::Bus;
use doggy_contract::{
    JointTargets, LowState, SafetyCause, SafetyStatus, MODE_DAMPING, MODE_FOLLOWING, NUM_JOINTS,
};
use doggy_hal::fake::{FakeRobot, MotorCommand};
use doggy_hal::{Actuation, Capabilities, Freshness, HalError, RobotHal};
use doggy_sched::{Mode, Task, TickContext};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

/// The fake robot with its state stream switchable from the test and its motors visible.
struct Shared {
    robot: FakeRobot,
    frozen: Arc<AtomicBool>,
    motors: Arc<Mutex<Option<MotorCommand>>>,
}

impl RobotHal for Shared {
    fn capabilities(&self) -> &Capabilities {
        self.robot.capabilities()
    }
    fn read_state(&mut self, state: &mut LowState) -> Result<Freshness, HalError> {
        self.robot.freeze(self.frozen.load(Ordering::Relaxed));
        self.robot.read_state(state)
    }
    fn apply(&mut self, a: Actuation<'_>) -> Result<(), HalError> {
        let r = self.robot.apply(a);
        *self.motors.lock().unwrap() = self.robot.motors();
        r
    }
    fn advance(&mut self, dt_ns: u64) -> Result<(), HalError> {
        self.robot.advance(dt_ns)
    }
}

struct Rig {
    instance: String,
    pd: doggy_pd::PdTask,
    frozen: Arc<AtomicBool>,
    motors: Arc<Mutex<Option<MotorCommand>>>,
    targets_out: doggy_bus::Publisher<JointTargets>,
    status_in: doggy_bus::Subscriber<SafetyStatus>,
    targets: JointTargets,
    k: u64,
}

impl Rig {
    fn new(tag: &str) -> Rig {
        Self::with_robot(tag, FakeRobot::new())
    }

    fn with_robot(tag: &str, robot: FakeRobot) -> Rig {
        let instance = format!("pd-watch-{tag}-{}", std::process::id());
        let (frozen, motors) = (Arc::new(AtomicBool::new(false)), Arc::default());
        let hal = Shared {
            robot,
            frozen: Arc::clone(&frozen),
            motors: Arc::clone(&motors),
        };
        let pd = doggy_pd::PdTask::new(
            &doggy_bus::Ports::open(&instance).unwrap(),
            Box::new(hal),
            &Default::default(),
        )
        .unwrap();
        let bus = Bus::open(&instance).unwrap();
        let mut targets = JointTargets::default();
        targets.kp = [35.0; NUM_JOINTS];
        targets.kd = [0.6; NUM_JOINTS];
        Rig {
            instance,
            pd,
            frozen,
            motors,
            targets_out: bus.publisher().unwrap(),
            status_in: bus.subscriber().unwrap(),
            targets,
            k: 0,
        }
    }

    /// One PD tick at 2 ms, with fresh targets every 10th (the policy's 50 Hz).
    fn tick(&mut self) {
        if self.k.is_multiple_of(10) {
            self.targets.seq += 1;
            self.targets_out.publish(&self.targets).unwrap();
        }
        let ctx = TickContext {
            tick: self.k,
            release_ns: self.k * 2_000_000,
            now_ns: self.k * 2_000_000,
            period_ns: 2_000_000,
            mode: Mode::Lockstep,
        };
        self.pd.tick(&ctx).unwrap();
        self.k += 1;
    }

    fn pd_instance(&self) -> &str {
        &self.instance
    }

    fn motors(&self) -> MotorCommand {
        self.motors.lock().unwrap().expect("a command")
    }

    fn last_status(&mut self) -> SafetyStatus {
        let mut s = SafetyStatus::default();
        self.status_in.latest_into(&mut s).unwrap();
        s
    }
}

#[test]
fn a_frozen_state_stream_damps_after_the_age_limit_latched_and_without_allocating() {
    let mut rig = Rig::new("stale");
    for _ in 0..100 {
        rig.tick();
    }
    // Following: the PD law goes to the motors as torque (no driver gains).
    assert_eq!(rig.pd.status().mode, MODE_FOLLOWING);
    assert_eq!(rig.motors().kd[0], 0.0);
    let (frozen_at, allocations) = counted(|| {
        rig.frozen.store(true, Ordering::Relaxed);
        let frozen_at = rig.k;
        while rig.motors().kd[0] == 0.0 {
            rig.tick();
            assert!(rig.k < frozen_at + 200, "never damped");
        }
        frozen_at
    });
    assert_eq!(
        allocations, 0,
        "the stale path allocated {allocations} times"
    );
    // The state ages 2 ms per tick: ticks 0..=50 after the freeze (0 … 100 ms old) follow,
    // tick 51 (102 ms > the 100 ms limit) damps.
    let ticks_run = rig.k - frozen_at;
    assert_eq!(
        ticks_run,
        52,
        "damped at tick {} after the freeze",
        ticks_run - 1
    );
    let m = rig.motors();
    assert_eq!((m.kp[0], m.kd[0]), (0.0, 0.5), "driver damping");
    let s = rig.last_status();
    assert_eq!(s.cause(), SafetyCause::StateStale);
    assert!((s.value - 102.0).abs() < 0.01 && s.limit == 100.0, "{s:?}");
    assert!(s.detail().contains("stale"), "{}", s.detail());
    // The stream comes back: still damping, latched until an operator reset.
    rig.frozen.store(false, Ordering::Relaxed);
    for _ in 0..50 {
        rig.tick();
    }
    assert_eq!(rig.pd.status().mode, MODE_DAMPING);
    assert!(rig.pd.supervisor().latched().is_some());
    assert_eq!(rig.pd.supervisor().trips(), 1);
}

#[test]
fn a_failing_sibling_task_damps_at_the_next_tick() {
    let mut rig = Rig::new("sibling");
    for _ in 0..100 {
        rig.tick();
    }
    assert_eq!(rig.pd.status().mode, MODE_FOLLOWING);
    let ((), n) = counted(|| {
        rig.pd.run_failing();
        rig.tick();
    });
    assert_eq!(n, 0);
    assert_eq!(
        rig.pd.status().mode,
        MODE_DAMPING,
        "damping in the very next tick"
    );
    let s = rig.last_status();
    assert_eq!(s.cause(), SafetyCause::TaskFailed);
    assert_eq!(s.trip_tick, 100);
}

#[test]
fn an_operator_stop_among_walk_commands_latches_damping_until_a_reset() {
    use doggy_contract::{Command, CommandMode, SafetyReset};
    let mut rig = Rig::new("stop");
    // Targets away from the pose, so that following and damping give different torques.
    rig.targets.q = [0.3; NUM_JOINTS];
    let bus = Bus::open(rig.pd_instance()).unwrap();
    // Two publishers, as on the robot: the remote repeating Walk, the operator's Stop.
    let mut remote = bus.publisher::<Command>().unwrap();
    let mut operator = bus.publisher::<Command>().unwrap();
    let mut reset = bus.publisher::<SafetyReset>().unwrap();
    let mut state_in = bus.subscriber::<LowState>().unwrap();
    let mut walk = Command::default();
    walk.mode = CommandMode::Walk as u8;
    walk.vx = 0.5;
    let mut stop = Command::default();
    stop.mode = CommandMode::Stop as u8;
    for _ in 0..100 {
        rig.tick();
    }
    assert_eq!(rig.pd.status().mode, MODE_FOLLOWING);
    let ((), n) = counted(|| {
        walk.seq += 1;
        remote.publish(&walk).unwrap();
        stop.seq += 1;
        operator.publish(&stop).unwrap();
        // Newer than the Stop: a reader of the newest sample only would never see the Stop.
        walk.seq += 1;
        remote.publish(&walk).unwrap();
        rig.tick();
    });
    assert_eq!(n, 0, "the stop path allocated {n} times");
    assert_eq!(
        rig.pd.status().mode,
        MODE_DAMPING,
        "damped in the same tick"
    );
    let s = rig.last_status();
    assert_eq!(s.cause(), SafetyCause::OperatorStop);
    assert_eq!(s.trip_tick, 100);
    // The remote keeps saying Walk and the policy keeps sending targets: still damped.
    for _ in 0..100 {
        walk.seq += 1;
        remote.publish(&walk).unwrap();
        rig.tick();
    }
    assert_eq!(rig.pd.status().mode, MODE_DAMPING);
    // The damping law on the last measured velocity (τ = −kd·q̇, kd = [safety] damping_kd),
    // not the policy's stand targets.
    let mut state = LowState::default();
    assert!(state_in.latest_into(&mut state).unwrap());
    let m = rig.motors();
    for j in 0..NUM_JOINTS {
        assert!(
            (m.tau[j] + 0.5 * state.dq[j]).abs() < 1e-4 && m.kp[j] == 0.0,
            "joint {j}: {} N·m at q̇ {}",
            m.tau[j],
            state.dq[j]
        );
    }
    // Only an explicit reset clears it; the next targets are followed again.
    reset
        .publish(&SafetyReset {
            seq: 1,
            stamp_ns: 0,
        })
        .unwrap();
    for _ in 0..20 {
        rig.tick();
    }
    assert_eq!(rig.pd.status().mode, MODE_FOLLOWING);
    assert_eq!(rig.pd.supervisor().trips(), 1);
}

#[test]
fn drivers_that_run_the_pd_law_get_set_points_so_a_dead_host_leaves_a_hold() {
    use doggy_contract::{Command, CommandMode};
    let mut rig = Rig::with_robot("onmotor", FakeRobot::new().with_pd_on_motors());
    rig.targets.q = [0.3; NUM_JOINTS];
    for _ in 0..5 {
        rig.tick();
    }
    let ((), n) = counted(|| {
        for _ in 0..100 {
            rig.tick();
        }
    });
    assert_eq!(n, 0, "the set-point path allocated {n} times");
    assert_eq!(rig.pd.status().mode, MODE_FOLLOWING);
    // What the drivers keep if the host dies now: the position targets with the gains,
    // no torque of the host's.
    let m = rig.motors();
    for j in 0..NUM_JOINTS {
        assert_eq!((m.q[j], m.kp[j], m.kd[j], m.tau[j]), (0.3, 35.0, 0.6, 0.0));
    }
    let bus = Bus::open(rig.pd_instance()).unwrap();
    let mut operator = bus.publisher::<Command>().unwrap();
    let mut stop = Command::default();
    stop.mode = CommandMode::Stop as u8;
    stop.seq = 1;
    operator.publish(&stop).unwrap();
    rig.tick();
    let m = rig.motors();
    for j in 0..NUM_JOINTS {
        assert_eq!(
            (m.kp[j], m.kd[j], m.tau[j]),
            (0.0, 0.5, 0.0),
            "driver damping"
        );
    }
}
