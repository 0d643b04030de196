//! The hot loops allocate nothing after warm-up: PD ticks (state read, publish, PD law,
//! physics step) and policy ticks (subscribe, ramp, publish), counted by a global allocator.

use doggy_alloc_count::{counted, CountingAllocator};
use doggy_sched::{Mode, Task, TickContext};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn pd_and_policy_ticks_allocate_nothing_after_warm_up() {
    let instance = format!("noalloc-{}", std::process::id());
    let config = doggy_rt::config::RuntimeConfig::default_config();
    let backend = doggy_mujoco::MujocoBackend::open(&config.mujoco, 3).unwrap();
    let mut pd = doggy_pd::PdTask::new(&instance, Box::new(backend), &config.pd).unwrap();
    let mut policy = doggy_stand::StandTask::new(&instance, &config.stand).unwrap();
    let period = 2_000_000u64;
    let tick = |k: u64, pd: &mut doggy_pd::PdTask, policy: &mut doggy_stand::StandTask| {
        let now = k * period;
        let ctx = TickContext {
            tick: k,
            release_ns: now,
            now_ns: now,
            period_ns: period,
            mode: Mode::Lockstep,
        };
        pd.tick(&ctx).unwrap();
        if k % 10 == 5 {
            let ctx = TickContext {
                tick: k / 10,
                period_ns: 10 * period,
                ..ctx
            };
            policy.tick(&ctx).unwrap();
        }
    };
    for k in 0..1_000 {
        tick(k, &mut pd, &mut policy);
    }
    let ((), allocations) = counted(|| {
        for k in 1_000..6_000 {
            tick(k, &mut pd, &mut policy);
        }
    });
    assert_eq!(
        allocations, 0,
        "5000 PD ticks and 500 policy ticks allocated {allocations} times"
    );
    // The loop really ran: the robot is held up by the policy's targets.
    let torque: f32 = pd.last_torque().iter().map(|t| t.abs()).sum();
    assert!(torque > 1.0, "standing needs torque, got {torque}");
}
