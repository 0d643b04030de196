//! `doggy-rt start` end to end: the acceptance checks of the runtime spine, run on the real
//! binary with the MuJoCo backend.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_doggy-rt"))
}

fn instance(tag: &str) -> String {
    format!("clitest-{tag}-{}", std::process::id())
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("doggy-rt runs")
}

/// Serialises the real-time runs of this test binary.
fn realtime_guard() -> std::sync::MutexGuard<'static, ()> {
    static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());
    REALTIME.lock().unwrap_or_else(|p| p.into_inner())
}

fn report(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("report.json")).expect("report.json written");
    serde_json::from_str(&text).expect("report.json is JSON")
}

/// `doggy-rt start --backend mujoco ARGS --instance <unique> --report <tmp>`: must succeed;
/// returns report.json and what the run printed.
fn start_ok(tag: &str, args: &[&str]) -> (Value, String) {
    // Real-time runs pin their PD loop to the same core at the same priority: two at once
    // would measure each other. One at a time (lockstep runs need no guard).
    let _rt = (!args.contains(&"--lockstep")).then(realtime_guard);
    let dir = tempfile::tempdir().unwrap();
    let inst = instance(tag);
    let mut all = vec!["start", "--backend", "mujoco"];
    all.extend_from_slice(args);
    all.extend_from_slice(&[
        "--instance",
        &inst,
        "--report",
        dir.path().to_str().unwrap(),
    ]);
    let out = run(&all);
    assert!(
        out.status.success(),
        "{tag}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    (
        report(dir.path()),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

fn start_lockstep(tag: &str, seed: &str, extra: &[&str]) -> Value {
    let dir = tempfile::tempdir().unwrap();
    let inst = instance(tag);
    let mut args = vec![
        "start",
        "--backend",
        "mujoco",
        "--lockstep",
        "--duration",
        "30",
        "--no-camera",
        "--seed",
        seed,
        "--instance",
        &inst,
        "--report",
    ];
    let d = dir.path().to_str().unwrap().to_string();
    args.push(&d);
    args.extend_from_slice(extra);
    let out = run(&args);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    report(dir.path())
}

#[test]
fn lockstep_is_fast_and_bit_identical_per_seed_and_config() {
    let a = start_lockstep("det-a", "7", &[]);
    let b = start_lockstep("det-b", "7", &[]);
    let other_seed = start_lockstep("det-c", "8", &[]);
    let cfg = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(cfg.path(), "[stand]\nkp = 36.0\n").unwrap();
    let other_config = start_lockstep("det-d", "7", &["--config", cfg.path().to_str().unwrap()]);

    assert_eq!(a["mode"], "lockstep");
    assert_eq!(
        a["trace_hash"], b["trace_hash"],
        "same seed and config must give the same bytes"
    );
    assert_eq!(a["services"], b["services"]);
    assert_ne!(
        a["trace_hash"], other_seed["trace_hash"],
        "the seed must matter"
    );
    assert_ne!(
        a["trace_hash"], other_config["trace_hash"],
        "the config must matter"
    );
    // 30 s of virtual time: exact tick counts.
    assert_eq!(a["tasks"]["pd"]["ticks"], 15_000);
    assert_eq!(a["tasks"]["policy"]["ticks"], 1_500);
    assert_eq!(a["tasks"]["perception"]["ticks"], 900);
    assert_eq!(a["robot"]["fell"], false);
    // Acceptance: 30 s without rendering in under 6 s of wall time (typically ~0.7 s).
    let wall = a["wall_time_s"].as_f64().unwrap();
    assert!(wall < 6.0, "lockstep took {wall} s");
}

/// The full stack (camera rendering included) in real time for a minute: the spine's rate
/// and report checks, and the backend's "stands for 60 s with a Go2 posture".
#[test]
fn realtime_run_keeps_the_rates_and_the_robot_stands_for_a_minute() {
    let (r, stdout) = start_ok("rt", &["--duration", "60"]);
    assert!(
        stdout.contains("wake p99") && stdout.contains("fell: no"),
        "{stdout}"
    );
    assert_eq!(r["mode"], "realtime");
    assert_eq!(r["backend"], "mujoco");
    for (task, hz) in [("pd", 500.0), ("policy", 50.0), ("perception", 30.0)] {
        let t = &r["tasks"][task];
        // Nothing is lost silently: every release of the minute was ticked or counted as
        // skipped. The achieved rate itself depends on the host (a shared VM stalls for
        // milliseconds under load), so it is held to 5 % here and reported exactly.
        let ticks = t["ticks"].as_u64().unwrap();
        let skipped = t["skipped_releases"].as_u64().unwrap();
        let releases = (60.0 * hz) as u64;
        assert!(
            (ticks + skipped).abs_diff(releases) <= 1,
            "{task}: {ticks} ticks + {skipped} skipped != {releases} releases"
        );
        let rate = t["rate_hz"].as_f64().unwrap();
        assert!((rate - hz).abs() / hz < 0.05, "{task}: {rate} Hz");
        assert!(t["core"].is_u64());
        let policy = t["sched_policy"].as_str().unwrap();
        assert!(
            policy.starts_with("SCHED_FIFO") || policy.starts_with("SCHED_OTHER"),
            "{policy}"
        );
        for key in ["p50", "p99", "p999", "max"] {
            assert!(t["wakeup_latency_us"][key].is_f64(), "{task} {key}");
            assert!(t["exec_time_us"][key].is_f64(), "{task} {key}");
        }
        assert!(t["deadline_misses"].is_u64());
    }
    assert_eq!(r["robot"]["fell"], false);
    let min_height = r["robot"]["base_height_min_m"].as_f64().unwrap();
    assert!(
        (0.27..=0.32).contains(&min_height),
        "base height after the ramp: {min_height}"
    );
    assert!(r["robot"]["pitch_max_deg"].as_f64().unwrap() < 10.0);
    // Rendering ran on its own thread. On llvmpipe a frame takes 15–40 ms of a 33 ms period,
    // so under load it skips releases (counted); it must still deliver most frames.
    let camera = r["tasks"]["camera"]["ticks"].as_u64().unwrap();
    assert!(
        camera > 60 * 15,
        "camera rendered only {camera} frames in 60 s"
    );
}

#[test]
fn robot_stands_for_a_minute_in_lockstep_with_a_go2_posture() {
    let (r, _) = start_ok(
        "stand60",
        &["--lockstep", "--duration", "60", "--no-camera"],
    );
    let robot = &r["robot"];
    assert_eq!(robot["fell"], false);
    let min = robot["base_height_min_m"].as_f64().unwrap();
    let fin = robot["base_height_final_m"].as_f64().unwrap();
    assert!(
        (0.27..=0.32).contains(&min) && (0.27..=0.32).contains(&fin),
        "height {min}..{fin}"
    );
    assert!(robot["pitch_max_deg"].as_f64().unwrap() < 10.0);
}

#[test]
fn sigterm_shuts_down_in_order_and_still_reports() {
    let _rt = realtime_guard();
    let dir = tempfile::tempdir().unwrap();
    let inst = instance("term");
    let child = bin()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--no-camera",
            "--instance",
            &inst,
            "--report",
        ])
        .arg(dir.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(3));
    // SAFETY: sending a signal to our own child process.
    unsafe { libc_kill(child.id() as i32, 15) };
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = report(dir.path());
    assert_eq!(r["stopped_early"], true);
    assert!(r["tasks"]["pd"]["ticks"].as_u64().unwrap() > 500);
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

/// One clear line naming the problem, a failing exit status, no panic.
fn assert_clear_error(args: &[&str], expected: &[&str]) {
    let out = run(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "should fail: {args:?}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for e in expected {
        assert!(stderr.contains(e), "expected `{e}` in: {stderr}");
    }
}

fn config_file(text: &str) -> tempfile::NamedTempFile {
    let f = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    std::fs::write(f.path(), text).unwrap();
    f
}

#[test]
fn bad_input_gets_one_clear_error() {
    let start = ["start", "--lockstep", "--duration", "1", "--no-camera"];
    let with = |extra: &[&str]| -> Vec<String> {
        start.iter().chain(extra).map(|s| s.to_string()).collect()
    };
    let run_with = |extra: &[&str], expected: &[&str]| {
        let v = with(extra);
        let args: Vec<&str> = v.iter().map(String::as_str).collect();
        assert_clear_error(&args, expected);
    };
    run_with(
        &["--backend", "roomba"],
        &["invalid value 'roomba'", "mujoco"],
    );

    let f = config_file("[stand]\nkp = 35.0\nkpp = 1.0\n");
    let p = f.path().to_str().unwrap();
    run_with(
        &["--backend", "mujoco", "--config", p],
        &[p, "kpp", "line 3"],
    );

    let f = config_file("[schedule.pd]\nrate_hz = \"fast\"\ncore = 1\npriority = 80\n");
    let p = f.path().to_str().unwrap();
    run_with(
        &["--backend", "mujoco", "--config", p],
        &[p, "rate_hz", "line 2"],
    );

    let f = config_file("[schedule.pd]\nrate_hz = 0\ncore = 1\npriority = 80\n");
    let p = f.path().to_str().unwrap();
    run_with(
        &["--backend", "mujoco", "--config", p],
        &["task `pd`", "rate_hz = 0"],
    );

    let f = config_file("[schedule.pd]\nrate_hz = 500\ncore = 64\npriority = 80\n");
    let p = f.path().to_str().unwrap();
    run_with(
        &["--backend", "mujoco", "--config", p],
        &["task `pd`", "core 64 does not exist"],
    );

    // A physics step longer than a PD tick would hold one torque over several ticks.
    let f = config_file("[mujoco]\nphysics = \"fast\"\ntimestep_s = 0.004\n");
    let p = f.path().to_str().unwrap();
    run_with(
        &["--backend", "mujoco", "--config", p],
        &["timestep_s 0.004", "longer than the PD period"],
    );
    run_with(
        &["--backend", "mujoco", "--physics", "quick"],
        &["quick", "fast or accurate"],
    );
    // A duration no clock can count to is refused, not made "for ever".
    assert_clear_error(
        &[
            "start",
            "--lockstep",
            "--no-camera",
            "--backend",
            "mujoco",
            "--duration",
            "1e11",
        ],
        &["--duration", "30 days", "100000000000"],
    );

    run_with(
        &["--backend", "mujoco", "--config", "/nonexistent/doggy.toml"],
        &["/nonexistent/doggy.toml"],
    );
    run_with(
        &["--backend", "mujoco", "--mjcf", "/nonexistent/go2.xml"],
        &["/nonexistent/go2.xml"],
    );
    run_with(
        &["--backend", "mujoco", "--scenario", "juggle"],
        &["juggle", "hanging", "paper", "swing"],
    );
    run_with(
        &["--backend", "mujoco", "--instance", "a/b"],
        &["invalid instance name"],
    );
    // The go2 backend runs in real time only, against a robot or `doggy-rt go2-sim`.
    run_with(
        &["--backend", "go2"],
        &["--lockstep needs a simulator", "go2-sim"],
    );
}

#[test]
fn default_config_is_printed_and_round_trips() {
    let out = run(&["default-config"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let parsed = doggy_app::config::RuntimeConfig::parse(&text, "printed").unwrap();
    assert_eq!(parsed, doggy_app::config::RuntimeConfig::default_config());
}

fn policies_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../policies")
}

#[test]
fn every_shipped_backbone_runs_in_the_policy_slot() {
    for backbone in ["mlp", "gru", "transformer"] {
        let spec = policies_dir().join(format!("doggybot_{backbone}.toml"));
        let tag = format!("pol-{backbone}");
        let args = [
            "--lockstep",
            "--duration",
            "3",
            "--no-camera",
            "--policy",
            spec.to_str().unwrap(),
        ];
        let (r, _) = start_ok(&tag, &args);
        let policy = &r["tasks"]["policy"];
        assert_eq!(policy["ticks"], 150, "{backbone} at 50 Hz");
        assert!(policy["exec_time_us"]["p99"].as_f64().unwrap() > 0.0);
        assert_eq!(
            r["services"]["joint_targets"]["sent"], 150,
            "{backbone}: one target per tick"
        );
    }
}

#[test]
fn check_reports_a_policy_before_it_runs_and_refuses_a_broken_spec() {
    let spec = policies_dir().join("doggybot_gru.toml");
    let out = run(&["check", "--policy", spec.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("step time") && stdout.contains("FR_calf"),
        "{stdout}"
    );
    // A shipped spec with one unknown observation term: refused at load, naming the term.
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(policies_dir().join("doggybot_mlp.toml")).unwrap();
    assert!(text.contains("term = \"joint_vel\""));
    let broken = text.replace("term = \"joint_vel\"", "term = \"joint_torque\"");
    std::fs::write(dir.path().join("bad.toml"), broken).unwrap();
    std::fs::copy(
        policies_dir().join("doggybot_mlp.onnx"),
        dir.path().join("doggybot_mlp.onnx"),
    )
    .unwrap();
    let bad = dir.path().join("bad.toml");
    assert_clear_error(
        &["check", "--policy", bad.to_str().unwrap()],
        &["joint_torque", "observation"],
    );
}

#[test]
fn swinging_ball_is_scored_against_ground_truth_in_the_report() {
    let (r, _) = start_ok(
        "percep",
        &["--lockstep", "--duration", "4", "--scenario", "swing"],
    );
    let p = &r["perception"];
    assert!(p["frames"].as_u64().unwrap() > 90, "{p}");
    assert!(p["detection_rate"].as_f64().unwrap() >= 0.95, "{p}");
    assert!(
        p["position_error_m"]["p50"].as_f64().unwrap() <= 0.02,
        "{p}"
    );
}

#[test]
fn perception_processes_every_camera_frame_in_order() {
    // One latency per run, frames in order: each 30 Hz perception tick finds exactly one new
    // ready frame. (With a latency drawn per frame, frames overtook each other and a quarter
    // of them were never processed.)
    let (r, _) = start_ok("everyframe", &["--lockstep", "--duration", "20"]);
    let frames = r["perception"]["frames"].as_u64().unwrap();
    let camera = r["tasks"]["camera"]["ticks"].as_u64().unwrap();
    assert!(camera >= 599, "camera frames in 20 s: {camera}");
    // The last frames of the run are still in flight (their latency has not passed).
    assert!(
        frames as f64 >= 0.99 * camera as f64 - 3.0,
        "perception processed {frames} of {camera} frames"
    );
}

#[test]
fn a_ball_out_of_view_gives_no_phantom_targets() {
    // The ball hangs 1 m to the robot's left: outside the camera's 87° horizontal view.
    let cfg = config_file(
        "[mujoco]\nscenario = \"aside\"\n[mujoco.scenarios.aside]\nkind = \"hanging\"\nheight_m = 0.4\ndistance_m = 0.3\nlateral_m = 1.0\n",
    );
    let (r, _) = start_ok(
        "phantom",
        &[
            "--lockstep",
            "--duration",
            "3",
            "--config",
            cfg.path().to_str().unwrap(),
        ],
    );
    let p = &r["perception"];
    assert!(p["frames"].as_u64().unwrap() > 60, "{p}");
    assert_eq!(p["in_view"], 0, "{p}");
    assert_eq!(p["false_positive_rate"].as_f64(), Some(0.0), "{p}");
}

#[test]
fn every_shipped_backbone_keeps_50_hz_in_real_time() {
    for backbone in ["mlp", "gru", "transformer"] {
        let spec = policies_dir().join(format!("doggybot_{backbone}.toml"));
        let tag = format!("polrt-{backbone}");
        let args = [
            "--duration",
            "4",
            "--no-camera",
            "--policy",
            spec.to_str().unwrap(),
        ];
        let (r, _) = start_ok(&tag, &args);
        let policy = &r["tasks"]["policy"];
        assert_eq!(
            policy["nominal_rate_hz"], 50.0,
            "{backbone}: the spec's period"
        );
        // Every release of the run is ticked or counted as skipped.
        let releases =
            policy["ticks"].as_u64().unwrap() + policy["skipped_releases"].as_u64().unwrap();
        let expected = 50.0 * r["duration_s"].as_f64().unwrap();
        assert!(
            (releases as f64 - expected).abs() <= 0.02 * expected + 1.0,
            "{backbone}: {releases} releases, expected {expected}"
        );
        // The achieved rate against the same run's PD loop: a host that stalls every thread
        // (a shared machine) lowers both; a policy too slow for its period lowers its own.
        let rate = policy["rate_hz"].as_f64().unwrap();
        let pd_rate = r["tasks"]["pd"]["rate_hz"].as_f64().unwrap();
        assert!(
            rate / 50.0 >= pd_rate / 500.0 - 0.05,
            "{backbone}: policy at {rate} Hz while the PD loop ran at {pd_rate} Hz"
        );
        // A step of ~0.1 ms in a 20 ms period: a miss is a host stall, not the model (a
        // shared 2-vCPU machine under a build stalls a few in 200); a model too slow for
        // its period misses nearly every one.
        let misses = policy["deadline_misses"].as_u64().unwrap();
        let ticks = policy["ticks"].as_u64().unwrap();
        assert!(
            misses * 20 <= ticks,
            "{backbone}: {misses} misses in {ticks} ticks"
        );
        // Step time is in the report, and far below the 20 ms period.
        assert!(
            policy["exec_time_us"]["p99"].as_f64().unwrap() < 10_000.0,
            "{backbone}: {policy}"
        );
    }
}

/// The range line of one observation term in `doggy-rt check` output: (min, max).
fn term_range(check_out: &str, term: &str) -> (f32, f32) {
    let line = check_out
        .lines()
        .find(|l| l.split_whitespace().nth(2) == Some(term) || l.contains(&format!(") {term} ")))
        .unwrap_or_else(|| panic!("no `{term}` line in {check_out}"));
    let nums: Vec<f32> = line
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    (nums[nums.len() - 2], nums[nums.len() - 1])
}

#[test]
fn check_replays_inputs_recorded_from_a_running_robot() {
    let inst = instance("recin");
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("inputs.bin");
    // A standing robot in real time, the ball hanging in view.
    let _rt = realtime_guard();
    let mut runtime = bin()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--duration",
            "7",
            "--instance",
            &inst,
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(2500));
    let rec = run(&[
        "record-inputs",
        "--instance",
        &inst,
        "--duration",
        "3",
        "--out",
        log.to_str().unwrap(),
    ]);
    let status = runtime.wait().unwrap();
    assert!(status.success(), "runtime failed");
    assert!(
        rec.status.success(),
        "{}",
        String::from_utf8_lossy(&rec.stderr)
    );
    let said = String::from_utf8_lossy(&rec.stdout);
    let n: u64 = said
        .split_whitespace()
        .nth(1)
        .and_then(|w| w.parse().ok())
        .unwrap_or_else(|| panic!("{said}"));
    assert!((120..=151).contains(&n), "3 s at 50 Hz: {said}");

    let spec = policies_dir().join("doggybot_gru.toml");
    let out = run(&[
        "check",
        "--policy",
        spec.to_str().unwrap(),
        "--inputs",
        log.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("inputs: recorded"), "{stdout}");
    // What a standing robot looking at a hanging ball feeds the policy: gravity straight
    // down in the body frame, the ball seen (the synthetic inputs tilt and lose it instead).
    let (gmin, gmax) = term_range(&stdout, "projected_gravity");
    assert!(
        gmin < -0.97 && gmax < 0.1,
        "gravity {gmin} … {gmax}\n{stdout}"
    );
    let (_, seen) = term_range(&stdout, "target_detected");
    assert_eq!(seen, 1.0, "{stdout}");

    // Not a log: one clear error.
    std::fs::write(&log, "q,dq\n").unwrap();
    assert_clear_error(
        &[
            "check",
            "--policy",
            spec.to_str().unwrap(),
            "--inputs",
            log.to_str().unwrap(),
        ],
        &["not a doggy-rt input log"],
    );
    // Nothing running on the instance: says so.
    assert_clear_error(
        &[
            "record-inputs",
            "--instance",
            &instance("nobody"),
            "--duration",
            "5",
            "--out",
            log.to_str().unwrap(),
        ],
        &["no LowState", "doggy-rt start --instance"],
    );
}
