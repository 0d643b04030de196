//! CI jitter tests. Absolute latencies on a shared virtual machine mean little, so every
//! bound here is a ratio against the machine's own floor measured in the same test, or an
//! exact property of virtual time.

use doggy_latency_tests::cyclic_floor;
use doggy_rt::config::RuntimeConfig;
use doggy_rt::run::{start, Backend, StartOptions};
use doggy_sched::StopFlag;

fn options(tag: &str, lockstep: bool, duration_s: f64) -> StartOptions {
    StartOptions {
        backend: Backend::Mujoco,
        config: RuntimeConfig::default_config(),
        config_source: "<built-in default>".into(),
        duration_s: Some(duration_s),
        lockstep,
        seed: 11,
        no_camera: true,
        instance: format!("jitter-{tag}-{}", std::process::id()),
        report_dir: None,
        record_video: None,
        policy: None,
    }
}

/// Why these bounds: the floor loop and the PD loop use the same release mechanism on the
/// same core at the same priority, so with an ideal runtime their wakeup latency
/// distributions match. The PD thread additionally runs ~0.1 ms of work per 2 ms period
/// (cache and TLB state differ from an idle loop) and shares the machine with the other
/// tasks on core 0, so we allow 3× the floor's p99 plus 100 µs of absolute slack (one
/// host-level hiccup on a shared vCPU is typically tens of µs). The floor is measured before
/// and after the run and the higher one is used, so a noisy neighbour that comes and goes
/// does not make the test flaky.
#[test]
fn pd_wakeup_p99_stays_within_a_factor_of_the_machine_floor() {
    let cfg = RuntimeConfig::default_config();
    let pd = &cfg.schedule["pd"];
    let period_ns = (1e9 / pd.rate_hz).round() as u64;
    let before = cyclic_floor(pd.core, pd.priority, period_ns, 5_000_000_000);
    let run = start(&options("rt", false, 10.0), &StopFlag::new()).expect("runtime runs");
    let after = cyclic_floor(pd.core, pd.priority, period_ns, 5_000_000_000);
    let floor_p99 = before.percentile_ns(0.99).max(after.percentile_ns(0.99));
    let pd_stats = run.stats.task("pd").expect("pd ran");
    let pd_p99 = pd_stats.wakeup_latency.value_at_quantile(0.99);
    let bound = 3 * floor_p99 + 100_000;
    eprintln!(
        "floor p99 {:.1} µs ({}), PD wakeup p99 {:.1} µs, bound {:.1} µs, ratio {:.2}",
        floor_p99 as f64 / 1e3,
        before.policy,
        pd_p99 as f64 / 1e3,
        bound as f64 / 1e3,
        pd_p99 as f64 / floor_p99.max(1) as f64
    );
    assert_eq!(
        pd_stats.ticks + pd_stats.skipped_releases,
        5_000,
        "every release accounted for"
    );
    assert!(
        pd_p99 <= bound,
        "PD wakeup p99 {pd_p99} ns exceeds {bound} ns (floor p99 {floor_p99} ns)"
    );
}

/// Virtual time has no jitter: exact tick counts, no misses, identical traces.
#[test]
fn lockstep_timing_is_exact() {
    let a = start(&options("ls-a", true, 10.0), &StopFlag::new()).unwrap();
    let b = start(&options("ls-b", true, 10.0), &StopFlag::new()).unwrap();
    for (task, ticks) in [
        ("pd", 5_000),
        ("policy", 500),
        ("perception", 300),
        ("monitor", 250),
    ] {
        let s = a.stats.task(task).unwrap();
        assert_eq!(s.ticks, ticks, "{task}");
        assert_eq!(s.deadline_misses + s.skipped_releases, 0, "{task}");
        assert_eq!(
            s.wakeup_latency.max(),
            0,
            "{task}: virtual releases are exact"
        );
        assert_eq!(s.rate_hz(), b.stats.task(task).unwrap().rate_hz());
    }
    assert_eq!(a.trace_hash, b.trace_hash);
    assert_eq!(a.traces, b.traces);
}
