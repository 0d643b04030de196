//! The Go2 backend end to end, in two processes over DDS on `lo`: `doggy-rt go2-sim` plays
//! the robot, `doggy-rt start --backend go2` drives it. Each test uses its own DDS domain
//! (tests run in parallel) and its own iceoryx2 instance.

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

/// The two-process tests run one at a time: four runtimes and four emulators at once on two
/// cores would measure the machine, not the protocol.
fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

use serde_json::Value;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_doggy-rt"))
}

fn instance(tag: &str) -> String {
    format!("go2test-{tag}-{}", std::process::id())
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{} not written: {e}", path.display()));
    serde_json::from_str(&text).expect("valid JSON")
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

fn sigterm(child: &Child) {
    // SAFETY: a signal to our own child process.
    unsafe { libc_kill(child.id() as i32, 15) };
}

fn finish(child: Child, what: &str) -> Output {
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{what} failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    out
}

fn sim(domain: u32, dir: &Path, extra: &[&str]) -> Child {
    bin()
        .args(["go2-sim", "--network-interface", "lo", "--domain"])
        .arg(domain.to_string())
        .arg("--report")
        .arg(dir)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start go2-sim")
}

/// `start --backend go2` with a long connect timeout (the emulator may still be loading its
/// model on a busy machine) and a lenient state timeout (a loaded CI host stalls processes
/// for tens of ms; these tests are about the protocol, not the watchdog).
fn start_go2(tag: &str, domain: u32, dir: &Path, extra: &[&str]) -> Child {
    let cfg = dir.join("go2.toml");
    std::fs::write(
        &cfg,
        "[go2]\nconnect_timeout_s = 30.0\nstate_timeout_ms = 1000\n",
    )
    .unwrap();
    bin()
        .args([
            "start",
            "--backend",
            "go2",
            "--network-interface",
            "lo",
            "--no-camera",
            "--domain",
        ])
        .arg(domain.to_string())
        .args(["--instance", &instance(tag), "--report"])
        .arg(dir)
        .arg("--config")
        .arg(&cfg)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start doggy-rt")
}

#[test]
fn stands_up_in_the_emulator_runs_the_policy_and_damps_on_sigterm() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let robot = sim(11, sim_dir.path(), &["--sticks", "0,0.5,0,0"]);
    let rt = start_go2("live", 11, run_dir.path(), &["--live", "--auto"]);
    // Stand-up ramp 2 s, hold 1 s, then the policy; SIGTERM while the policy runs.
    std::thread::sleep(Duration::from_secs(7));
    sigterm(&rt);
    let out = finish(rt, "doggy-rt start");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("LIVE"), "mode not announced: {stderr}");
    std::thread::sleep(Duration::from_millis(500));
    sigterm(&robot);
    finish(robot, "go2-sim");

    let r = json(&run_dir.path().join("report.json"));
    let s = json(&sim_dir.path().join("go2_sim.json"));
    let g = &r["go2"];
    eprintln!("run go2: {g}\nsim: {s}");
    assert_eq!(r["backend"], "go2");
    assert_eq!(r["stopped_early"], true);
    assert_eq!(g["live"], true);
    assert_eq!(g["lowcmd_topic"], "rt/lowcmd");
    let phases: Vec<&str> = g["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert_eq!(
        phases,
        ["zero_torque", "stand_up", "hold", "policy", "damping"]
    );
    assert!(g["fault"].is_null(), "{g}");
    // The remote's sticks became operator commands on the bus.
    let commands = r["services"]["command"]["sent"].as_u64().unwrap_or(0);
    assert!(
        commands > 50,
        "Command messages: {commands}; services {}",
        r["services"]
    );
    // One LowCmd per PD tick: the LowCmd rate equals the PD loop's own rate in this run.
    let ratio =
        g["lowcmd_rate_hz"].as_f64().unwrap() / r["tasks"]["pd"]["rate_hz"].as_f64().unwrap();
    assert!(
        (0.98..1.02).contains(&ratio),
        "LowCmd/PD rate ratio {ratio}"
    );
    assert!(g["round_trip_samples"].as_u64().unwrap() > 100, "{g}");
    assert_eq!(g["lowstate_crc_drops"], 0);
    assert!(g["exit_damping_sent"].as_u64().unwrap() > 0);

    // The emulator saw the robot stand, and the last command it got was damping.
    let sent = g["lowcmd_sent"].as_u64().unwrap() + g["exit_damping_sent"].as_u64().unwrap();
    let got = s["lowcmd_received"].as_u64().unwrap();
    assert!(
        got as f64 >= 0.95 * sent as f64,
        "sent {sent}, received {got}"
    );
    assert_eq!(s["lowcmd_crc_drops"], 0);
    assert!(
        s["base_height_at_damping_m"].as_f64().unwrap() > 0.25,
        "not standing when the policy ended: {s}"
    );
    assert!(s["standing_s"].as_f64().unwrap() > 2.0, "{s}");
    assert!(s["damping_cmds"].as_u64().unwrap() > 0);
    assert_eq!(s["last_cmd_kp"].as_f64(), Some(0.0));
    assert_eq!(s["last_cmd_kd"].as_f64(), Some(8.0));
}

#[test]
fn dry_run_publishes_nothing_on_rt_lowcmd_and_bad_crc_states_are_dropped() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let robot = sim(12, sim_dir.path(), &["--corrupt-every", "5"]);
    let rt = start_go2("dry", 12, run_dir.path(), &["--auto", "--duration", "3"]);
    let out = finish(rt, "doggy-rt start");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("DRY RUN"), "mode not announced: {stderr}");
    sigterm(&robot);
    finish(robot, "go2-sim");

    let g = json(&run_dir.path().join("report.json"))["go2"].clone();
    let s = json(&sim_dir.path().join("go2_sim.json"));
    eprintln!("run go2: {g}\nsim: {s}");
    assert_eq!(g["live"], false);
    assert_eq!(g["lowcmd_topic"], "rt/doggy/lowcmd_dryrun");
    assert!(
        g["lowcmd_sent"].as_u64().unwrap() > 500,
        "the dry run computes and publishes"
    );
    assert_eq!(s["lowcmd_received"], 0, "the robot heard a dry run: {s}");
    // Every 5th LowState had a broken CRC: dropped and counted, never used.
    let drops = g["lowstate_crc_drops"].as_u64().unwrap() as f64;
    let good = g["lowstate_received"].as_u64().unwrap() as f64;
    let share = drops / (drops + good);
    assert!((0.15..0.25).contains(&share), "dropped share {share}: {g}");
    assert!(g["fault"].is_null(), "{g}");
}

fn assert_one_line_error(args: &[&str], expected: &[&str]) {
    let out = bin().args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "should fail: {args:?}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    for e in expected {
        assert!(errors[0].contains(e), "`{e}` missing from: {}", errors[0]);
    }
}

#[test]
fn no_robot_a_missing_interface_and_misused_flags_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("go2.toml");
    std::fs::write(&cfg, "[go2]\nconnect_timeout_s = 1.0\n").unwrap();
    let cfg = cfg.to_str().unwrap();
    let inst = instance("err");
    let base = [
        "start",
        "--backend",
        "go2",
        "--no-camera",
        "--instance",
        &inst,
        "--config",
        cfg,
    ];
    let with = |extra: &[&'static str]| {
        let mut v: Vec<&str> = base.to_vec();
        v.extend_from_slice(extra);
        v
    };
    assert_one_line_error(
        &with(&["--network-interface", "lo", "--domain", "13"]),
        &[
            "no valid rt/lowstate",
            "`lo`",
            "domain 13",
            "Check the cable",
        ],
    );
    assert_one_line_error(
        &with(&["--network-interface", "nosuch0", "--domain", "13"]),
        &["network interface `nosuch0` does not exist", "lo"],
    );
    assert_one_line_error(
        &with(&["--network-interface", "lo", "--lockstep"]),
        &["--lockstep needs a simulator"],
    );
    assert_one_line_error(
        &["start", "--backend", "mujoco", "--live", "--no-camera"],
        &["--backend go2"],
    );
    std::fs::write(dir.path().join("live.toml"), "[go2]\nlive = true\n").unwrap();
    let live_cfg = dir.path().join("live.toml");
    assert_one_line_error(
        &[
            "start",
            "--backend",
            "go2",
            "--config",
            live_cfg.to_str().unwrap(),
        ],
        &["live"],
    );
}

#[test]
fn remote_keys_in_the_emulator_drive_the_state_machine_and_select_is_an_e_stop() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // Keys at simulated times counted from the emulator's start; the runtime starts at once.
    let robot = sim(
        14,
        sim_dir.path(),
        &[
            "--press",
            "start@2",
            "--press",
            "a@5.5",
            "--press",
            "select@7.5",
        ],
    );
    let rt = start_go2("keys", 14, run_dir.path(), &["--live", "--duration", "10"]);
    let out = finish(rt, "doggy-rt start");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("waiting for the remote"), "{stderr}");
    sigterm(&robot);
    finish(robot, "go2-sim");
    let g = json(&run_dir.path().join("report.json"))["go2"].clone();
    let s = json(&sim_dir.path().join("go2_sim.json"));
    eprintln!("run go2: {g}\nsim: {s}");
    let phases: Vec<&str> = g["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert_eq!(
        phases,
        ["zero_torque", "stand_up", "hold", "policy", "damping"],
        "{g}"
    );
    assert!(
        g["fault"].is_null(),
        "Select is an operator stop, not a fault: {g}"
    );
    assert!(
        s["base_height_at_damping_m"].as_f64().unwrap() > 0.25,
        "standing when Select was pressed: {s}"
    );
    // Damping from Select until the end of the run (about 2.5 s at 500 Hz), not only at exit.
    assert!(s["damping_cmds"].as_u64().unwrap() > 1000, "{s}");
}
