//! The hot loops allocate nothing after warm-up, counted by a (thread-local) global
//! allocator: PD ticks (state read, publish, PD law, physics step) and policy ticks
//! (subscribe, ramp, publish); and the timing measurements: a PD tick that receives fresh
//! joint targets carrying a camera observation records the hop (bus) and the end-to-end chain
//! (`doggy_pd::timing`) into pre-sized histograms.

use doggy_alloc_count::{counted, CountingAllocator};
use doggy_app::config::RuntimeConfig;
use doggy_bus::latency::Latencies;
use doggy_contract::JointTargets;
use doggy_sched::{Mode, Task, TickContext};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

const PD_PERIOD_NS: u64 = 2_000_000;

/// A PD task on the MuJoCo backend with the default config, its ports those of task `pd`;
/// with `run`, its receivers' and probes' latency histograms go there.
fn pd_task(instance: &str, config: &RuntimeConfig, run: Option<&Latencies>) -> doggy_pd::PdTask {
    let backend = doggy_mujoco::MujocoBackend::open(&config.mujoco, 3).unwrap();
    let mut ports =
        doggy_bus::Ports::wired(instance, "pd", doggy_pd::PdTask::PORTS, Vec::new()).unwrap();
    if let Some(run) = run {
        ports = ports.with_latencies(run.clone());
    }
    doggy_pd::PdTask::new(&ports, Box::new(backend), &config.pd).unwrap()
}

/// Lockstep context of PD tick `k`.
fn pd_ctx(k: u64) -> TickContext {
    let now = k * PD_PERIOD_NS;
    TickContext {
        tick: k,
        release_ns: now,
        now_ns: now,
        period_ns: PD_PERIOD_NS,
        mode: Mode::Lockstep,
    }
}

#[test]
fn pd_and_policy_ticks_allocate_nothing_after_warm_up() {
    let instance = format!("noalloc-{}", std::process::id());
    let config = RuntimeConfig::default_config();
    let mut pd = pd_task(&instance, &config, None);
    let mut policy =
        doggy_stand::StandTask::new(&doggy_bus::Ports::open(&instance).unwrap(), &config.stand)
            .unwrap();
    let tick = |k: u64, pd: &mut doggy_pd::PdTask, policy: &mut doggy_stand::StandTask| {
        let ctx = pd_ctx(k);
        pd.tick(&ctx).unwrap();
        if k % 10 == 5 {
            let ctx = TickContext {
                tick: k / 10,
                period_ns: 10 * PD_PERIOD_NS,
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

#[test]
fn hop_and_end_to_end_recording_allocate_nothing() {
    let instance = format!("noalloc-timing-{}", std::process::id());
    let config = RuntimeConfig::default_config();
    let run = Latencies::default();
    let mut pd = pd_task(&instance, &config, Some(&run));
    let bus = doggy_bus::Bus::open(&instance).unwrap();
    let mut targets_out = bus.publisher::<JointTargets>().unwrap();
    let period = PD_PERIOD_NS;
    let mut targets = JointTargets::default();
    // Targets the safety supervisor follows (inside every joint's range): the stand pose.
    targets.q = config.stand.default_pose();
    targets.kp = [35.0; 12];
    targets.kd = [0.6; 12];
    let mut tick = |k: u64| {
        let now = k * period;
        doggy_sched::clock::set_virtual_now(Some(now.saturating_sub(period / 2)));
        targets.seq = k + 1;
        targets.stamp_ns = now.saturating_sub(period);
        targets.target_capture_ns = now.saturating_sub(60_000_000).max(1);
        targets.target_publish_ns = now.saturating_sub(20_000_000) + k + 1;
        targets_out.publish(&targets).unwrap();
        doggy_sched::clock::set_virtual_now(Some(now));
        pd.tick(&pd_ctx(k)).unwrap();
        doggy_sched::clock::set_virtual_now(None);
    };
    for k in 0..200 {
        tick(k);
    }
    let ((), allocations) = counted(|| {
        for k in 200..2_200 {
            tick(k);
        }
    });
    assert_eq!(
        allocations, 0,
        "2000 PD ticks with timing allocated {allocations} times"
    );
    drop(pd);
    let lat = run.take();
    let get = |name: &str| {
        lat.iter()
            .find(|l| l.service == format!("{instance}/{name}"))
            .unwrap_or_else(|| {
                panic!(
                    "{name} recorded: {:?}",
                    lat.iter().map(|l| &l.service).collect::<Vec<_>>()
                )
            })
    };
    let hop = get("joint_targets");
    assert_eq!(hop.owner, "pd");
    assert_eq!(hop.histogram.len(), 2_200);
    assert!(hop.histogram.equivalent(hop.histogram.max(), 1_000_000));
    let total = &get("e2e/total").histogram;
    assert_eq!(total.len(), 2_200, "one per observation");
    assert!(total.equivalent(total.max(), 60_000_000));
}
