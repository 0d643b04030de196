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
/// model on a busy machine) and a lenient state age limit (a loaded CI host stalls processes
/// for tens of ms; these tests are about the protocol, not the watchdog).
fn start_go2(tag: &str, domain: u32, dir: &Path, extra: &[&str]) -> Child {
    start_go2_with(
        tag,
        domain,
        dir,
        extra,
        "[safety]\nmax_state_age_ms = 1000\n",
        &[],
    )
}

/// [`start_go2`] with more config (`toml`, after `[go2.sport_mode] recheck_after_s`: its keys,
/// then any tables) and environment.
fn start_go2_with(
    tag: &str,
    domain: u32,
    dir: &Path,
    extra: &[&str],
    toml: &str,
    env: &[(&str, &str)],
) -> Child {
    start_go2_keys(tag, domain, dir, extra, "", toml, env)
}

/// [`start_go2_with`] with `go2_keys` in the `[go2]` table itself (e.g. `actuation`).
fn start_go2_keys(
    tag: &str,
    domain: u32,
    dir: &Path,
    extra: &[&str],
    go2_keys: &str,
    toml: &str,
    env: &[(&str, &str)],
) -> Child {
    let cfg = dir.join("go2.toml");
    std::fs::write(
        &cfg,
        format!("[go2]\nconnect_timeout_s = 30.0\n{go2_keys}[go2.sport_mode]\nrecheck_after_s = 0.3\n{toml}"),
    )
    .unwrap();
    bin()
        .envs(env.iter().copied())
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
    // The remote's sticks became operator commands on the bus — published on change only: a
    // stick held still for seconds is one command per phase (stand, walk), not 50 a second
    // that would drown an operator's command.
    let commands = r["services"]["command"]["sent"].as_u64().unwrap_or(0);
    assert!(
        (1..=5).contains(&commands),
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

fn phases(g: &Value) -> Vec<String> {
    g["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect()
}

#[test]
fn sport_mode_on_is_released_before_the_first_lowcmd_then_the_run_goes_live() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let robot = sim(
        15,
        sim_dir.path(),
        &["--sport-mode", "--release-after", "0.5"],
    );
    let rt = start_go2(
        "sport",
        15,
        run_dir.path(),
        &["--live", "--auto", "--duration", "6"],
    );
    let out = finish(rt, "doggy-rt start");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("sport mode `normal` is active: releasing it"),
        "{stderr}"
    );
    assert!(stderr.contains("released"), "{stderr}");
    sigterm(&robot);
    finish(robot, "go2-sim");
    let g = json(&run_dir.path().join("report.json"))["go2"].clone();
    let s = json(&sim_dir.path().join("go2_sim.json"));
    eprintln!("run go2: {g}\nsim: {s}");
    let sm = &g["sport_mode"];
    assert_eq!(sm["outcome"], "released", "{g}");
    assert_eq!(sm["found"], "normal");
    assert!(sm["release_requests"].as_u64().unwrap() >= 1);
    // The robot saw the release, and not one LowCmd while its own controller ran.
    assert!(s["sport_mode"]["released_at_s"].is_number(), "{s}");
    assert_eq!(s["lowcmd_ignored_sport_mode"], 0, "{s}");
    // Then the run was live: the robot stood under doggy-rt's commands.
    assert!(s["lowcmd_received"].as_u64().unwrap() > 1000, "{s}");
    assert!(s["standing_s"].as_f64().unwrap() > 1.0, "{s}");
    assert_eq!(phases(&g)[..3], ["zero_torque", "stand_up", "hold"]);
}

#[test]
fn a_sport_mode_that_will_not_release_refuses_the_run_and_nothing_reaches_rt_lowcmd() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let robot = sim(16, sim_dir.path(), &["--sport-mode", "--sport-mode-refuse"]);
    let rt = start_go2_with(
        "refuse",
        16,
        run_dir.path(),
        &["--live", "--auto", "--duration", "5"],
        "release_timeout_s = 2.0\n",
        &[],
    );
    let out = rt.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the run must be refused: {stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    for want in [
        "sport mode `normal` is still active",
        "refusing to go live",
        "nothing was sent on rt/lowcmd",
    ] {
        assert!(errors[0].contains(want), "`{want}` missing: {}", errors[0]);
    }
    assert!(!run_dir.path().join("report.json").exists());
    std::thread::sleep(Duration::from_millis(300));
    sigterm(&robot);
    finish(robot, "go2-sim");
    let s = json(&sim_dir.path().join("go2_sim.json"));
    eprintln!("sim: {s}");
    assert!(s["sport_mode"]["releases"].as_u64().unwrap() >= 2, "{s}");
    assert!(s["sport_mode"]["released_at_s"].is_null());
    // Not a single LowCmd on rt/lowcmd, applied or ignored.
    assert_eq!(s["lowcmd_received"], 0, "{s}");
    assert_eq!(s["lowcmd_ignored_sport_mode"], 0, "{s}");
    assert_eq!(s["lowcmd_crc_drops"], 0, "{s}");
}

#[test]
fn a_frozen_rt_lowstate_damps_within_the_state_age_limit_and_stays_latched() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // The stream stops at 5 s of the emulator's time (the robot is in the policy phase then).
    let robot = sim(17, sim_dir.path(), &["--freeze-after", "5"]);
    let rt = start_go2_with(
        "freeze",
        17,
        run_dir.path(),
        &["--live", "--auto", "--duration", "8"],
        "[safety]\nmax_state_age_ms = 300\n",
        &[],
    );
    let out = finish(rt, "doggy-rt start");
    let _ = out;
    sigterm(&robot);
    finish(robot, "go2-sim");
    let r = json(&run_dir.path().join("report.json"));
    let s = json(&sim_dir.path().join("go2_sim.json"));
    let (g, safety) = (&r["go2"], &r["safety"]);
    eprintln!("run go2: {g}\nsafety: {safety}\nsim: {s}");
    let trips = safety["trips"].as_array().unwrap();
    assert_eq!(trips.len(), 1, "{safety}");
    let t = &trips[0];
    assert_eq!(t["cause"], "state_stale", "{t}");
    // Tripped on the age itself: just over the 300 ms limit (a stalled host adds to it).
    let age = t["value"].as_f64().unwrap();
    assert!(age > 300.0 && age < 1000.0, "tripped at age {age} ms");
    assert_eq!(t["limit"].as_f64(), Some(300.0));
    assert!(t["detail"].as_str().unwrap().contains("stale"), "{t}");
    assert_eq!(safety["latched_at_end"], true);
    assert_eq!(safety["final_mode"], "damping");
    // The robot got damping after the freeze, within the limit plus a few periods.
    let frozen = s["lowstate_frozen_at_s"].as_f64().unwrap();
    let damped = s["first_damping_at_s"].as_f64().unwrap();
    let delay = damped - frozen;
    assert!(
        delay > 0.29 && delay < 1.0,
        "damping {delay:.3} s after the freeze: {s}"
    );
    assert!(
        s["base_height_at_damping_m"].as_f64().unwrap() > 0.25,
        "{s}"
    );
    assert_eq!(s["last_cmd_kp"].as_f64(), Some(0.0));
    assert!(
        s["damping_cmds"].as_u64().unwrap() > 500,
        "damping stayed: {s}"
    );
    assert_eq!(phases(g).last().map(String::as_str), Some("damping"));
}

#[test]
fn a_silent_remote_topic_falls_back_to_lowstate_and_its_select_damps() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // rt/wirelesscontroller carries the remote until 5 s, then only LowState does.
    let robot = sim(
        18,
        sim_dir.path(),
        &[
            "--wireless-until",
            "5",
            "--press",
            "start@3",
            "--press",
            "select@7.5",
        ],
    );
    let rt = start_go2(
        "remote",
        18,
        run_dir.path(),
        &["--live", "--duration", "10"],
    );
    finish(rt, "doggy-rt start");
    sigterm(&robot);
    finish(robot, "go2-sim");
    let g = json(&run_dir.path().join("report.json"))["go2"].clone();
    let s = json(&sim_dir.path().join("go2_sim.json"));
    eprintln!("run go2: {g}\nsim: {s}");
    assert!(
        g["remote_controller_samples"].as_u64().unwrap() > 100,
        "{g}"
    );
    assert_eq!(g["remote_fallbacks"], 1, "{g}");
    // Start came over rt/wirelesscontroller, Select over LowState after the fallback.
    assert_eq!(
        phases(&g),
        ["zero_torque", "stand_up", "hold", "damping"],
        "{g}"
    );
    assert!(g["fault"].is_null(), "{g}");
    assert!(
        s["base_height_at_damping_m"].as_f64().unwrap() > 0.25,
        "{s}"
    );
    assert!(s["damping_cmds"].as_u64().unwrap() > 500, "{s}");
}

#[test]
fn a_panicking_pd_task_ends_the_run_with_the_robot_damped_at_the_next_command() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let robot = sim(19, sim_dir.path(), &[]);
    // PD tick 2500 = 5 s: standing, policy phase. Debug builds only (the test build).
    let rt = start_go2_with(
        "pdpanic",
        19,
        run_dir.path(),
        &["--live", "--auto", "--duration", "10"],
        "[safety]\nmax_state_age_ms = 1000\n",
        // No backtrace: symbolising one of this debug binary takes the panicking thread a
        // second on a loaded machine, which is the shell's setting, not the runtime's reaction.
        &[("DOGGY_RT_TEST_PANIC", "pd@2500"), ("RUST_BACKTRACE", "0")],
    );
    let out = rt.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a panicking PD must fail the run: {stderr}"
    );
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains("task `pd` panicked at tick 25") && errors[0].contains("injected fault"),
        "{}",
        errors[0]
    );
    std::thread::sleep(Duration::from_millis(300));
    sigterm(&robot);
    finish(robot, "go2-sim");
    let r = json(&run_dir.path().join("report.json"));
    let s = json(&sim_dir.path().join("go2_sim.json"));
    eprintln!("failure: {}\nsim: {s}", r["failure"]);
    let f = &r["failure"];
    assert_eq!(f["task"], "pd");
    // Tick 2500, or the next one run if the host skipped that release.
    assert!((2500..2510).contains(&f["tick"].as_u64().unwrap()), "{f}");
    assert_eq!(f["panicked"], true);
    assert!(f["message"].as_str().unwrap().contains("injected fault"));
    assert!(
        r["duration_s"].as_f64().unwrap() < 7.0,
        "the run went on: {r}"
    );
    // The command right after the last normal one is damping: within one PD period.
    let first = s["first_damping_seq"].as_u64().unwrap();
    assert_eq!(first, s["seq_before_damping"].as_u64().unwrap() + 1, "{s}");
    assert!(
        s["base_height_at_damping_m"].as_f64().unwrap() > 0.25,
        "{s}"
    );
    assert!(s["damping_cmds"].as_u64().unwrap() > 100, "{s}");
    assert_eq!(
        (s["last_cmd_kp"].as_f64(), s["last_cmd_kd"].as_f64()),
        (Some(0.0), Some(8.0))
    );
}

/// `kill -9` of the runtime while the policy drives the emulated robot: what the motors keep.
fn killed_mid_policy(tag: &str, domain: u32, actuation: &str, sim_extra: &[&str]) -> Value {
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let robot = sim(domain, sim_dir.path(), sim_extra);
    let rt = start_go2_keys(
        tag,
        domain,
        run_dir.path(),
        &["--live", "--auto"],
        actuation,
        "[safety]\nmax_state_age_ms = 1000\n",
        &[],
    );
    // Stand-up ramp 2 s, hold 1 s, then the policy; killed while it runs.
    std::thread::sleep(Duration::from_secs(6));
    // SAFETY: a signal to our own child process.
    unsafe { libc_kill(rt.id() as i32, 9) };
    let _ = rt.wait_with_output();
    std::thread::sleep(Duration::from_secs(1));
    sigterm(&robot);
    finish(robot, "go2-sim");
    let s = json(&sim_dir.path().join("go2_sim.json"));
    eprintln!("{tag}: sim {s}");
    assert!(
        s["standing_s"].as_f64().unwrap() > 2.0,
        "the robot stood before the kill: {s}"
    );
    assert_eq!(s["damping_cmds"], 0, "nobody sent damping: {s}");
    assert!(s["host_silent_s"].as_f64().unwrap() > 0.5, "{s}");
    s
}

#[test]
fn a_runtime_killed_mid_run_leaves_a_position_hold_never_a_stale_torque() {
    let _serial = serial();
    // The default actuation: the drivers run the PD; the last command is a hold.
    let s = killed_mid_policy("kill9", 23, "", &[]);
    assert_eq!(s["end_command"], "hold", "{s}");
    assert!(s["last_cmd_kp"].as_f64().unwrap() > 0.0, "{s}");
    assert!(
        s["base_height_final_m"].as_f64().unwrap() > 0.2,
        "still held up a second after the kill: {s}"
    );
}

#[test]
fn torque_mode_leaves_the_stale_torque_unless_the_firmware_damps_a_silent_host() {
    let _serial = serial();
    // What `actuation = "torque"` risks: the last torque stays (the emulator's default
    // firmware keeps the last command) ...
    let torque = "actuation = \"torque\"\n";
    let s = killed_mid_policy("kill9t", 24, torque, &[]);
    assert_eq!(s["end_command"], "torque", "{s}");
    // ... and what a firmware that damps a silent host would do with it.
    let s = killed_mid_policy("kill9f", 25, torque, &["--silent-host-damp-ms", "100"]);
    assert_eq!(s["end_command"], "damping", "{s}");
    assert!(s["firmware_damped_at_s"].as_f64().is_some(), "{s}");
}

#[test]
fn record_keeps_recording_through_a_state_stale_fault() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // The robot's state stream dies 5 s in: the PD loop damps and publishes no LowState.
    let robot = sim(26, sim_dir.path(), &["--freeze-after", "5"]);
    let rt = start_go2(
        "recfault",
        26,
        run_dir.path(),
        &["--auto", "--duration", "14"],
    );
    let inst = instance("recfault");
    let mcap = run_dir.path().join("fault.mcap");
    let t0 = std::time::Instant::now();
    let mut rec = None;
    while t0.elapsed() < Duration::from_secs(30) {
        let o = bin()
            .args(["record", "--instance", &inst, "--duration", "8", "--out"])
            .arg(&mcap)
            .output()
            .unwrap();
        if o.status.success() || !String::from_utf8_lossy(&o.stderr).contains("running?") {
            rec = Some((o, t0.elapsed()));
            break;
        }
    }
    let (o, _) = rec.expect("record attached");
    let said = String::from_utf8_lossy(&o.stderr).to_string();
    sigterm(&rt);
    let _ = rt.wait_with_output();
    sigterm(&robot);
    let _ = robot.wait_with_output();
    assert!(o.status.success(), "record: {said}");
    assert!(
        said.contains("recording on"),
        "it noticed the silence and went on: {said}"
    );
    let rec = doggy_record::read::Recording::open(&mcap).unwrap();
    let counts = rec.counts().unwrap();
    // The fault itself is in the file: the PD loop's safety status after the freeze.
    let trips: Vec<doggy_contract::SafetyStatus> = rec.messages("/safety_status").unwrap();
    assert!(
        trips
            .iter()
            .any(|s| s.cause() == doggy_contract::SafetyCause::StateStale),
        "the state_stale trip was recorded: {counts:?}"
    );
}

#[test]
fn command_stop_with_the_remote_active_damps_the_robot_and_stays_latched() {
    let _serial = serial();
    let (sim_dir, run_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // The remote's stick pushed forward the whole run: it keeps asking for Walk.
    let robot = sim(27, sim_dir.path(), &["--sticks", "0,0.5,0,0"]);
    let rt = start_go2(
        "stopremote",
        27,
        run_dir.path(),
        &["--live", "--auto", "--duration", "10"],
    );
    let inst = instance("stopremote");
    // Past stand-up and hold, in the policy phase.
    std::thread::sleep(Duration::from_secs(6));
    let stop = bin()
        .args(["command", "--instance", &inst, "stop"])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&stop.stdout).to_string();
    let out = finish(rt, "doggy-rt start");
    sigterm(&robot);
    finish(robot, "go2-sim");
    assert!(
        stop.status.success() && said.contains("operator_stop latched"),
        "{said}{}",
        String::from_utf8_lossy(&stop.stderr)
    );
    let r = json(&run_dir.path().join("report.json"));
    let s = json(&sim_dir.path().join("go2_sim.json"));
    let trips = r["safety"]["trips"].as_array().unwrap();
    assert_eq!(trips[0]["cause"], "operator_stop", "{}", r["safety"]);
    assert_eq!(r["safety"]["final_mode"], "damping", "{}", r["safety"]);
    // The robot got damping from the stop on, not only at exit.
    let stop_at = s["first_damping_at_s"].as_f64().unwrap();
    assert!(
        stop_at > 5.0 && stop_at < s["sim_time_s"].as_f64().unwrap() - 1.0,
        "damping began at {stop_at} s: {s}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
