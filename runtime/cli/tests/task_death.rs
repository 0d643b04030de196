//! No silent task death, end to end: a task that panics mid-run (fault injection of the test
//! build, `DOGGY_RT_TEST_PANIC`) ends the run at once with the PD loop damping, a non-zero
//! exit, one error line and a report that names the task, the tick and the message. (A
//! panicking PD loop on the Go2, where its HAL's exit damping reaches the emulator, is in
//! `go2.rs`.)

use std::process::Command;

use serde_json::Value;

#[test]
fn a_panicking_policy_ends_the_run_with_the_pd_loop_damping_from_its_next_tick() {
    let dir = tempfile::tempdir().unwrap();
    // A shared test machine can stall the policy for longer than the target watchdog's
    // 300 ms; this test is about the failure, so the watchdog waits 10 s here.
    let cfg = dir.path().join("patient.toml");
    std::fs::write(
        &cfg,
        "[safety]\nhold_after_periods = 250\ndamp_after_periods = 500\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_doggy-rt"))
        .arg("start")
        .arg("--config")
        .arg(&cfg)
        .args(["--backend", "mujoco", "--no-camera", "--duration", "8"])
        .args(["--instance", &format!("death-{}", std::process::id())])
        .arg("--report")
        .arg(dir.path())
        // Policy tick 100 = 2 s: the robot stands, the PD follows the stand policy.
        .env("DOGGY_RT_TEST_PANIC", "policy@100")
        .env("RUST_BACKTRACE", "0") // the reaction is timed, not the backtrace printing
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        !out.status.success(),
        "a panicking task must fail the run: {stderr}"
    );
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains("task `policy` panicked at tick 10") && errors[0].contains("damping"),
        "{}",
        errors[0]
    );
    assert!(
        stdout.contains("FAILED: task `policy` panicked"),
        "{stdout}"
    );
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap())
            .unwrap();
    let f = &r["failure"];
    eprintln!("failure {f}\nsafety {}", r["safety"]);
    assert_eq!(f["task"], "policy");
    assert_eq!(f["panicked"], true);
    assert!((100..110).contains(&f["tick"].as_u64().unwrap()), "{f}");
    assert!(
        f["message"].as_str().unwrap().contains("injected fault"),
        "{f}"
    );
    // Stopped at once, not at the end of its 8 s.
    assert!(
        r["duration_s"].as_f64().unwrap() < 4.0,
        "{}",
        r["duration_s"]
    );
    // The PD loop latched damping at its first tick after the failure was seen (its ticks
    // are release numbers, 2 ms apart from the run's start), and was still damping at the end.
    let trips = r["safety"]["trips"].as_array().unwrap();
    assert_eq!(trips.len(), 1, "{}", r["safety"]);
    assert_eq!(trips[0]["cause"], "task_failed");
    let seen_tick = f["time_s"].as_f64().unwrap() / 0.002;
    let trip_tick = trips[0]["tick"].as_f64().unwrap();
    // One period, plus two for a host that delays the PD's wakeup.
    assert!(
        trip_tick >= seen_tick.floor() && trip_tick <= seen_tick.ceil() + 3.0,
        "failure seen at PD tick {seen_tick:.1}, damping from PD tick {trip_tick}"
    );
    assert_eq!(r["safety"]["final_mode"], "damping");
    assert_eq!(r["safety"]["latched_at_end"], true);
    // Every task's timing up to the stop is in the report.
    assert!(r["tasks"]["pd"]["ticks"].as_u64().unwrap() >= 900);
    let policy = &r["tasks"]["policy"];
    let releases = policy["ticks"].as_u64().unwrap() + policy["skipped_releases"].as_u64().unwrap();
    assert!(releases >= 100, "{policy}");
}
