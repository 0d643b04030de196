//! The PD tick allocates nothing on any path: following, holding stale targets, a trip and
//! latched damping, an operator reset, failed state reads, an overrun trip. A fake HAL keeps
//! the test about the PD service alone (the MuJoCo path is `runtime/app/tests/no_alloc.rs`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use doggy_alloc_count::{counted, CountingAllocator};
use doggy_bus::Bus;
use doggy_contract::{
    JointTargets, LowState, SafetyCause, SafetyReset, MODE_DAMPING, MODE_FOLLOWING, MODE_HOLDING,
    NUM_JOINTS,
};
use doggy_hal::{Actuation, Capabilities, Freshness, HalError, RobotHal};
use doggy_sched::{Mode, Task, TickContext, TickRecord};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

struct FakeHal {
    caps: Capabilities,
    fail_reads: Arc<AtomicBool>,
    nan_state: bool,
}

impl RobotHal for FakeHal {
    fn capabilities(&self) -> &Capabilities {
        &self.caps
    }
    fn read_state(&mut self, state: &mut LowState) -> Result<Freshness, HalError> {
        if self.fail_reads.load(Ordering::Relaxed) {
            // `String::new()` does not allocate: only the PD side is measured.
            return Err(HalError::StateUnavailable(String::new()));
        }
        state.q = [0.1; NUM_JOINTS];
        state.dq = [if self.nan_state { f32::NAN } else { 0.2 }; NUM_JOINTS];
        state.imu.quat = [1.0, 0.0, 0.0, 0.0];
        Ok(Freshness::fresh(0))
    }
    fn apply(&mut self, _actuation: Actuation<'_>) -> Result<(), HalError> {
        Ok(())
    }
    fn advance(&mut self, _dt_ns: u64) -> Result<(), HalError> {
        Ok(())
    }
}

#[test]
fn every_pd_path_allocates_nothing() {
    let instance = format!("pd-noalloc-{}", std::process::id());
    let fail = Arc::new(AtomicBool::new(false));
    let hal = FakeHal {
        caps: Capabilities {
            backend: "fake",
            simulated: false,
            has_camera: false,
            accepts_pd_setpoints: true,
            pd_on_motors: false,
            torque_limit: [30.0; NUM_JOINTS],
            joint_range: [(-1.0, 1.0); NUM_JOINTS],
            velocity_limit: [30.0; NUM_JOINTS],
        },
        fail_reads: fail.clone(),
        nan_state: false,
    };
    let mut pd = doggy_pd::PdTask::new(
        &doggy_bus::Ports::open(&instance).unwrap(),
        Box::new(hal),
        &Default::default(),
    )
    .unwrap();
    let bus = Bus::open(&instance).unwrap();
    let mut targets_out = bus.publisher::<JointTargets>().unwrap();
    let mut reset_out = bus.publisher::<SafetyReset>().unwrap();
    let mut states = bus.subscriber::<LowState>().unwrap();
    let mut targets = JointTargets::default();
    targets.q = [0.1; NUM_JOINTS];
    targets.kp = [35.0; NUM_JOINTS];
    targets.kd = [0.6; NUM_JOINTS];
    let mut reset = SafetyReset::default();
    let mut state = LowState::default();
    let mut k = 0u64;
    let mut misses = 0u64;
    // One PD tick; `publish` also sends targets (the policy's 50 Hz).
    let mut nan = false;
    let mut tick = |pd: &mut doggy_pd::PdTask, publish: bool, late: bool, nan: bool| -> u8 {
        if publish && k.is_multiple_of(10) {
            targets.seq += 1;
            let mut t = targets;
            if nan {
                t.q[3] = f32::NAN;
            }
            targets_out.publish(&t).unwrap();
        }
        let ctx = TickContext {
            tick: k,
            release_ns: k * 2_000_000,
            now_ns: k * 2_000_000,
            period_ns: 2_000_000,
            mode: Mode::Lockstep,
        };
        pd.tick(&ctx).unwrap();
        misses += late as u64;
        pd.observe(&TickRecord {
            tick: k,
            deadline_misses: misses,
            ..Default::default()
        });
        k += 1;
        if states.latest_into(&mut state).unwrap() {
            state.damping
        } else {
            u8::MAX // no state published (failed read)
        }
    };
    // Warm up: every path once.
    for _ in 0..100 {
        tick(&mut pd, true, false, nan);
    }
    let ((), allocations) = counted(|| {
        for _ in 0..100 {
            assert_eq!(tick(&mut pd, true, false, nan), MODE_FOLLOWING);
        }
        // Stale targets: hold, then the stale trip.
        let mut seen_hold = false;
        for _ in 0..200 {
            seen_hold |= tick(&mut pd, false, false, nan) == MODE_HOLDING;
        }
        assert!(seen_hold);
        assert_eq!(pd.status().cause(), SafetyCause::TargetsStale);
        // Operator reset, following again.
        reset.seq += 1;
        reset_out.publish(&reset).unwrap();
        for _ in 0..50 {
            tick(&mut pd, true, false, nan);
        }
        assert_eq!(tick(&mut pd, true, false, nan), MODE_FOLLOWING);
        // NaN targets: trip, latched damping.
        nan = true;
        for _ in 0..50 {
            tick(&mut pd, true, false, nan);
        }
        assert_eq!(pd.status().cause(), SafetyCause::NonFiniteTarget);
        nan = false;
        reset.seq += 1;
        reset_out.publish(&reset).unwrap();
        for _ in 0..50 {
            tick(&mut pd, true, false, nan);
        }
        // Lost robot state: damping through set-points, trip with the HAL's message.
        fail.store(true, Ordering::Relaxed);
        for _ in 0..5 {
            assert_eq!(tick(&mut pd, true, false, nan), u8::MAX);
        }
        fail.store(false, Ordering::Relaxed);
        assert_eq!(tick(&mut pd, true, false, nan), MODE_DAMPING);
        assert_eq!(pd.status().cause(), SafetyCause::StateStale);
        reset.seq += 1;
        reset_out.publish(&reset).unwrap();
        for _ in 0..50 {
            tick(&mut pd, true, false, nan);
        }
        // Overruns: ten late ticks in a row.
        for _ in 0..12 {
            tick(&mut pd, true, true, nan);
        }
        assert_eq!(tick(&mut pd, true, false, nan), MODE_DAMPING);
        assert_eq!(pd.status().cause(), SafetyCause::Overrun);
    });
    assert_eq!(allocations, 0, "the PD paths allocated {allocations} times");
    assert!(pd.supervisor().trips() >= 4);
}
