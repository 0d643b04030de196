//! Heap use of the policy tick after start-up, with the runtime's allocator
//! (`doggy-pool-alloc`) installed as in the `doggy-rt` binary.
//!
//! Our side (observation building, action mapping, input tensors reused in place) allocates
//! nothing at all. tract's `SimpleState::run` allocates each node's output tensor every run;
//! on the policy thread those requests are served from recycled pool blocks. After the
//! task's start-up warm-up, a full `PolicyTask` tick — bus reads, observation, model run,
//! publish — must make **no call into the system allocator** and must not grow the pools,
//! for every shipped backbone.

mod common;

use common::*;
use doggy_bus::Bus;
use doggy_contract::{Command, JointTargets, LowState, Target};
use doggy_policy::{Inputs, ObservationBuilder, PolicySpec, PolicyTask};
use doggy_pool_alloc::{thread_stats, PoolAllocator};
use doggy_sched::{Mode, Task, TickContext};

#[global_allocator]
static ALLOCATOR: PoolAllocator = PoolAllocator;

#[test]
fn observation_building_allocates_nothing() {
    let spec = PolicySpec::load(shipped("doggybot_gru.toml")).unwrap();
    let resolved = spec.resolve().unwrap();
    let mut b = ObservationBuilder::new(&resolved, 100.0, 0.25);
    let mut obs = vec![0.0; b.len()];
    let s = LowState::default();
    let c = Command::default();
    let inputs = Inputs {
        state: &s,
        target: None,
        command: &c,
        now_ns: 0,
    };
    b.build(&inputs, &mut obs);
    let before = thread_stats();
    for _ in 0..1000 {
        b.build(&inputs, &mut obs);
    }
    let after = thread_stats();
    assert_eq!(after.system_calls, before.system_calls);
    assert_eq!(
        after.pool_allocs, before.pool_allocs,
        "not even a pool block"
    );
}

/// Ticks of a real `PolicyTask` (learned phase from the first tick), with fresh inputs on
/// the bus every tick. Returns (pool blocks per tick, system calls, blocks carved) over
/// `measured` ticks after `warm` ticks.
fn policy_ticks(name: &str, warm: u64, measured: u64) -> (f64, u64, u64) {
    let instance = format!("policyalloc-{name}-{}", std::process::id());
    let mut spec = PolicySpec::load(shipped(&format!("{name}.toml"))).unwrap();
    // No stand ramp: every tick runs the model.
    spec.stand = None;
    let bus = Bus::open(&instance).unwrap();
    let mut state_out = bus.publisher::<LowState>().unwrap();
    let mut target_out = bus.publisher::<Target>().unwrap();
    let mut targets_in = bus.subscriber::<JointTargets>().unwrap();
    let mut task = PolicyTask::new(&doggy_bus::Ports::open(&instance).unwrap(), &spec).unwrap();
    let period = 20_000_000u64;
    let mut s = LowState::default();
    s.imu.quat = [1.0, 0.0, 0.0, 0.0];
    let mut t = Target::default();
    t.detected = 1;
    let mut got = JointTargets::default();
    let mut tick = |k: u64, task: &mut PolicyTask| {
        let now = 1_000_000_000 + k * period;
        s.seq = k + 1;
        s.stamp_ns = now;
        s.imu.gyro[0] = (k as f32 * 0.1).sin();
        s.q[2] = -1.5 + 0.1 * (k as f32 * 0.3).cos();
        state_out.publish(&s).unwrap();
        t.seq = k + 1;
        t.capture_ns = now - 30_000_000;
        t.publish_ns = now - 5_000_000;
        t.position = [0.5, 0.05 * (k as f32 * 0.2).sin(), -0.1];
        target_out.publish(&t).unwrap();
        let ctx = TickContext {
            tick: k,
            release_ns: now,
            now_ns: now,
            period_ns: period,
            mode: Mode::Lockstep,
        };
        task.tick(&ctx).unwrap();
        assert!(targets_in.latest_into(&mut got).unwrap());
        assert!(got.q.iter().all(|x| x.is_finite()));
    };
    for k in 0..warm {
        tick(k, &mut task);
    }
    let before = thread_stats();
    for k in warm..warm + measured {
        tick(k, &mut task);
    }
    let after = thread_stats();
    assert!(task.is_learned());
    assert_eq!(task.policy().counters().faults, 0);
    (
        (after.pool_allocs - before.pool_allocs) as f64 / measured as f64,
        after.system_calls - before.system_calls,
        after.carved - before.carved,
    )
}

#[test]
fn a_warm_policy_tick_never_calls_the_system_allocator() {
    for name in ["doggybot_mlp", "doggybot_gru", "doggybot_transformer"] {
        // One tick after construction: the warm-up already grew the pools.
        let (blocks, system, carved) = policy_ticks(name, 1, 300);
        println!(
            "{name}: {blocks} pool blocks per tick (tract's per-run tensors), {system} system-allocator calls, {carved} blocks carved over 300 ticks"
        );
        assert_eq!(system, 0, "{name}: system allocator called after warm-up");
        assert_eq!(
            carved, 0,
            "{name}: the pool's working set grew after warm-up"
        );
        assert!(
            blocks > 0.0,
            "{name}: the engine's requests really went through the pool"
        );
    }
}
