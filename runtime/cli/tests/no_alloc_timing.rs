//! The timing measurements allocate nothing either: a PD tick that receives fresh joint
//! targets carrying a camera observation records the hop (bus) and the end-to-end chain
//! (`doggy_pd::timing`) into pre-sized histograms, counted by a global allocator.

use doggy_alloc_count::{counted, CountingAllocator};
use doggy_contract::JointTargets;
use doggy_sched::{Mode, Task, TickContext};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn hop_and_end_to_end_recording_allocate_nothing() {
    let instance = format!("noalloc-timing-{}", std::process::id());
    let config = doggy_rt::config::RuntimeConfig::default_config();
    let backend = doggy_mujoco::MujocoBackend::open(&config.mujoco, 3).unwrap();
    doggy_bus::latency::set_owner("pd");
    let mut pd = doggy_pd::PdTask::new(&instance, Box::new(backend), &config.pd).unwrap();
    doggy_bus::latency::set_owner("");
    let bus = doggy_bus::Bus::open(&instance).unwrap();
    let mut targets_out = bus.publisher::<JointTargets>().unwrap();
    let period = 2_000_000u64;
    let mut targets = JointTargets::default();
    // Targets the safety supervisor follows (inside every joint's range): the stand pose.
    targets.q = config.stand.default_pose();
    targets.kp = [35.0; 12];
    targets.kd = [0.6; 12];
    let mut tick = |k: u64| {
        let now = k * period;
        doggy_bus::latency::set_virtual_now(Some(now.saturating_sub(period / 2)));
        targets.seq = k + 1;
        targets.stamp_ns = now.saturating_sub(period);
        targets.target_capture_ns = now.saturating_sub(60_000_000).max(1);
        targets.target_publish_ns = now.saturating_sub(20_000_000) + k + 1;
        targets_out.publish(&targets).unwrap();
        doggy_bus::latency::set_virtual_now(Some(now));
        let ctx = TickContext {
            tick: k,
            release_ns: now,
            now_ns: now,
            period_ns: period,
            mode: Mode::Lockstep,
        };
        pd.tick(&ctx).unwrap();
        doggy_bus::latency::set_virtual_now(None);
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
    let lat = doggy_bus::latency::take(&instance);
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
