//! CI jitter tests. Absolute latencies on a shared virtual machine mean little, so every
//! bound here is a ratio against the machine's own floor measured in the same test, or an
//! exact property of virtual time. Why each bound is what it is: docs/timing.md, "Jitter tests".

use std::sync::Mutex;

use doggy_app::config::RuntimeConfig;
use doggy_app::run::{start, Backend, StartOptions};
use doggy_latency_tests::{check_pd_jitter, cyclic_floor, JitterFigures};
use doggy_sched::StopFlag;

/// The real-time tests must not run at the same time as each other (or the lockstep one,
/// which keeps a core busy): each would be the other's disturbance.
static SERIAL: Mutex<()> = Mutex::new(());

const RUN_S: f64 = 8.0;
const FLOOR_NS: u64 = 3_000_000_000;

fn options(tag: &str, config: RuntimeConfig, lockstep: bool, duration_s: f64) -> StartOptions {
    StartOptions {
        backend: Backend::Mujoco,
        config,
        config_source: "<built-in default>".into(),
        duration_s: Some(duration_s),
        lockstep,
        seed: 11,
        no_camera: true,
        instance: format!("jitter-{tag}-{}", std::process::id()),
        report_dir: None,
        record: None,
        record_video: None,
        foxglove: None,
        policy: None,
        perception: doggy_app::run::PerceptionMode::Camera,
        command: None,
        kinds: doggy_app::kinds::Registry::builtin(),
    }
}

/// Floor before, run, floor after (the higher floor counts, so a neighbour that comes and
/// goes does not make the test flaky), then the one jitter assertion.
fn measure(tag: &str, config: RuntimeConfig) -> Result<JitterFigures, String> {
    let pd = config.schedule["pd"].clone();
    let period_ns = (1e9 / pd.rate_hz).round() as u64;
    let before = cyclic_floor(pd.core, pd.priority, period_ns, FLOOR_NS);
    let run = start(&options(tag, config, false, RUN_S), &StopFlag::new()).expect("runtime runs");
    let after = cyclic_floor(pd.core, pd.priority, period_ns, FLOOR_NS);
    let floor = if before.percentile_ns(0.99) >= after.percentile_ns(0.99) {
        before
    } else {
        after
    };
    let stats = run.stats.task("pd").expect("pd ran");
    let releases = (RUN_S * 1e9) as u64 / period_ns;
    let result = check_pd_jitter(&floor, stats, releases);
    match &result {
        Ok(fig) => eprintln!("{tag} ({}): ok: {fig}", floor.policy),
        Err(e) => eprintln!("{tag} ({}): Err: {e}", floor.policy),
    }
    result
}

#[test]
fn pd_jitter_stays_within_factors_of_the_machine_floor() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fig = measure("rt", RuntimeConfig::default_config()).unwrap_or_else(|e| panic!("{e}"));
    assert!(fig.wakeup_ratio().is_finite());
}

/// The same assertion must fail when the PD loop is disturbed: a test-only 3 ms sleep in
/// every 5th tick (`[pd.test_stall]`) overruns the 2 ms period, so about 2 in 5 releases are
/// missed (the stalled tick, and the release it ran past) — far beyond the miss budget unless
/// the machine's own floor is late by half a period 13% of the time.
#[test]
fn a_disturbed_pd_loop_fails_the_same_check() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let mut config = RuntimeConfig::default_config();
    config.pd.test_stall.every = 5;
    config.pd.test_stall.sleep_us = 3_000;
    let err =
        measure("disturbed", config).expect_err("a stalled PD loop must fail the jitter check");
    assert!(err.contains("deadline misses"), "{err}");
}

/// Virtual time has no jitter: exact tick counts, no misses, identical traces.
#[test]
fn lockstep_timing_is_exact() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let cfg = RuntimeConfig::default_config;
    let a = start(&options("ls-a", cfg(), true, 10.0), &StopFlag::new()).unwrap();
    let b = start(&options("ls-b", cfg(), true, 10.0), &StopFlag::new()).unwrap();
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
    // Hops in virtual time are exact too: the PD loop takes each joint-target sample 1.5 ms
    // after the policy (phase 0.5 ms) sent it, every time.
    let jt = a
        .latencies
        .iter()
        .find(|l| l.service.ends_with("/joint_targets") && l.owner == "pd")
        .expect("pd receives joint targets");
    assert_eq!(jt.histogram.len(), 500);
    assert!(jt.histogram.equivalent(jt.histogram.min(), 1_500_000));
    assert!(jt.histogram.equivalent(jt.histogram.max(), 1_500_000));
}
