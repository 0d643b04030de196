//! The shipped, trained policy on the full runtime in lockstep (the same PD, policy,
//! perception and safety code as `start`): it keeps catching at the rate measured when it was
//! shipped. If a retrained or re-exported policy, or a change anywhere on the deploy path
//! (observation, action law, PD, latency model, grasp), makes it worse, this fails. (Walk mode
//! has no test: the shipped policy does not yet walk, policies/README.md.)

use std::path::Path;

use serde_json::Value;

const SPEC: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../policies/doggybot_catch_mlp.toml"
);

mod support;
use support::{doggy, run};

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("valid JSON")
}

/// Successes of the shipped policy in `trials` seeded trials at `height` m, truth perception.
fn successes(height: &str, trials: &str, seed: &str, out: &Path) -> (u64, Value) {
    let o = run(&[
        "eval",
        "--policy",
        SPEC,
        "--heights",
        height,
        "--trials",
        trials,
        "--seed",
        seed,
        "--perception",
        "truth",
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert!(
        o.status.success(),
        "eval: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let e = json(&out.join("eval.json"));
    let h = e["heights"][height].clone();
    (h["successes"].as_u64().expect("successes"), h)
}

#[test]
fn the_shipped_catch_policy_keeps_its_measured_success_rate() {
    // Measured when the policy was shipped (policies/README.md): 10 trials, seed 1, truth
    // perception, 0.4 m: 9/10 (0.90 of 100 at seed 0). The margin (2 of 10) covers another
    // MuJoCo build's rounding, not a worse policy: the stand policy scores 0 here.
    const MEASURED_AT_0_4: u64 = 9;
    const MARGIN: u64 = 2;
    let dir = tempfile::tempdir().expect("tmp");
    let (ok, h) = successes("0.4", "10", "1", &dir.path().join("e"));
    assert!(
        ok + MARGIN >= MEASURED_AT_0_4,
        "the shipped policy caught {ok}/10 at 0.4 m, measured {MEASURED_AT_0_4}: {h}"
    );
    assert_eq!(h["fell"], 0, "and never fell: {h}");
}

#[test]
fn the_shipped_catch_policy_catches_at_the_papers_lowest_height() {
    // Measured when the policy was shipped (policies/README.md): 10 trials, seed 1, truth
    // perception, 0.5 m: 10/10 (0.91 of 100 at seed 0). The stand policy scores 0 here.
    const MEASURED_AT_0_5: u64 = 10;
    const MARGIN: u64 = 2;
    let dir = tempfile::tempdir().expect("tmp");
    let (ok, h) = successes("0.5", "10", "1", &dir.path().join("e"));
    assert!(
        ok + MARGIN >= MEASURED_AT_0_5,
        "the shipped policy caught {ok}/10 at 0.5 m, measured {MEASURED_AT_0_5}: {h}"
    );
    assert_eq!(h["fell"], 0, "and never fell: {h}");
}

#[test]
fn the_shipped_policy_catches_the_demos_ball() {
    // scripts/demo.sh: the ball hanging at 0.5 m (scenario `paper`), the camera's perception,
    // Catch from the start. In lockstep, seed 1: first catch at 5.47 s when shipped.
    let report = support::lockstep(
        &instance("demo"),
        "10",
        &[
            "--policy",
            SPEC,
            "--command",
            "catch",
            "--scenario",
            "paper",
            "--seed",
            "1",
        ],
    );
    let robot = &report["robot"];
    let catches = robot["catches"].as_array().map_or(0, Vec::len);
    assert!(catches >= 1, "the demo's ball was caught: {robot}");
    assert_eq!(robot["fell"], false, "{robot}");
}

#[test]
fn the_shipped_policy_walks_on_command() {
    // 10 s at a 0.5 m/s command (3 s of them the spec's stand ramp and hold), in lockstep on
    // the runtime's default contacts: 2.99 m when shipped.
    let report = support::lockstep(
        &instance("walk"),
        "10",
        &["--no-camera", "--policy", SPEC, "--command", "walk:0.5,0,0"],
    );
    let robot = &report["robot"];
    let distance = robot["distance_m"].as_f64().expect("distance_m");
    assert!(distance >= 2.5, "walked {distance:.2} m in 10 s: {robot}");
    assert_eq!(robot["fell"], false, "{robot}");
}

/// The ball hung 1 m ahead at 0.4 m: the shipped policy catches it about a second after its
/// stand phase (4.0–4.3 s into the run, seeds 1–4 in lockstep).
const BALL_AHEAD: &str = r#"
[mujoco]
scenario = "ahead"
[mujoco.scenarios.ahead]
kind = "hanging"
height_m = 0.4
distance_m = 1.0
"#;

/// A real-time run of the shipped policy, standing (no command), on `instance`.
fn start_standing(dir: &Path, instance: &str) -> std::process::Child {
    let cfg = dir.join("ahead.toml");
    std::fs::write(&cfg, BALL_AHEAD).expect("config written");
    doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--duration",
            "11",
            "--no-camera",
            "--perception",
            "truth",
            "--policy",
            SPEC,
            "--instance",
            instance,
            "--config",
            cfg.to_str().expect("utf-8 path"),
            "--report",
            dir.join("report").to_str().expect("utf-8 path"),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start runs")
}

fn finish(child: std::process::Child, dir: &Path) -> Value {
    let o = child.wait_with_output().expect("start ends");
    assert!(
        o.status.success(),
        "start: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    json(&dir.join("report").join("report.json"))
}

// Waiting for the instance (support::wait_until_up) stays inside the spec's 3 s stand phase:
// the policy has to see the catch command from its first step, as in training (a robot left in
// Stand mode with the ball in view is outside what it was trained on, policies/README.md).

fn instance(tag: &str) -> String {
    format!("shipped-{tag}-{}", std::process::id())
}

#[test]
fn doggy_rt_command_sends_a_running_robot_after_the_ball() {
    let dir = tempfile::tempdir().expect("tmp");
    let inst = instance("cmd");
    let child = start_standing(dir.path(), &inst);
    support::wait_until_up(&inst, std::time::Duration::from_secs(20));
    let o = run(&["command", "--instance", &inst, "catch"]);
    assert!(
        o.status.success(),
        "command: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let r = finish(child, dir.path());
    let robot = &r["robot"];
    let catches = robot["catches"].as_array().map_or(0, Vec::len);
    assert!(catches >= 1, "told to catch, the robot caught: {robot}");
}

#[test]
fn teleop_keys_send_a_running_robot_after_the_ball_and_stand_it_on_exit() {
    use std::io::Write;
    let dir = tempfile::tempdir().expect("tmp");
    let inst = instance("teleop");
    let child = start_standing(dir.path(), &inst);
    support::wait_until_up(&inst, std::time::Duration::from_secs(20));
    let mut teleop = doggy()
        .args(["teleop", "--instance", &inst, "--no-gamepad"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("teleop runs");
    let mut keys = teleop.stdin.take().expect("stdin");
    keys.write_all(b"c").expect("key c (catch)");
    keys.flush().expect("flush");
    std::thread::sleep(std::time::Duration::from_secs(6));
    drop(keys); // end of input: teleop quits and sends stand
    let t = teleop.wait_with_output().expect("teleop ends");
    assert!(
        t.status.success(),
        "teleop: {}",
        String::from_utf8_lossy(&t.stderr)
    );
    assert!(
        String::from_utf8_lossy(&t.stdout).contains("sent stand"),
        "teleop leaves the robot standing"
    );
    let r = finish(child, dir.path());
    let robot = &r["robot"];
    let catches = robot["catches"].as_array().map_or(0, Vec::len);
    assert!(
        catches >= 1,
        "c on the keyboard sent it for the ball: {robot}"
    );
}
