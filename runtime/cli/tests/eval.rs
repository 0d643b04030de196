//! `doggy-rt eval` end to end on the real binary: the harness tells a catch from a fall,
//! results do not depend on `--jobs`, bad input gets one clear error.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_doggy-rt"))
        .args(args)
        .output()
        .expect("doggy-rt runs")
}

fn eval_ok(args: &[&str], out: &Path) -> (Value, String) {
    let mut all = vec!["eval", "--out", out.to_str().expect("utf-8 path")];
    all.extend_from_slice(args);
    let o = run(&all);
    assert!(
        o.status.success(),
        "eval {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(out.join("eval.json")).expect("eval.json written");
    assert!(out.join("eval.html").exists(), "eval.html written");
    (
        serde_json::from_str(&text).expect("eval.json is JSON"),
        String::from_utf8_lossy(&o.stdout).into_owned(),
    )
}

fn config(dir: &Path, text: &str) -> String {
    let p = dir.join("eval.toml");
    std::fs::write(&p, text).expect("config written");
    p.to_str().expect("utf-8 path").to_string()
}

/// The ball hung where the standing robot's mouth is (mouth site 0.36 m ahead of the base
/// origin, about 0.29 m high): a policy that holds still "moves the mouth onto the ball".
const BALL_AT_MOUTH: &str = r#"
[eval.layout]
distance_m = [0.36, 0.36]
bearing_rad = [0.0, 0.0]
[eval.rules]
time_limit_s = 2.0
"#;

#[test]
fn the_harness_tells_a_catch_from_a_fall() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = config(dir.path(), BALL_AT_MOUTH);
    let (ok, table) = eval_ok(
        &[
            "--heights",
            "0.3",
            "--trials",
            "3",
            "--config",
            &cfg,
            "--jobs",
            "2",
        ],
        &dir.path().join("hold"),
    );
    let h = &ok["heights"]["0.3"];
    assert_eq!(h["trials"], 3);
    assert_eq!(h["successes"], 3, "holding the mouth on the ball: {h}");
    assert_eq!(h["fell"], 0);
    assert!(h["ci95_low"].as_f64().expect("ci") > 0.3);
    assert!(table.contains("0.3 m"), "{table}");
    // The same layout with a limp robot (no stiffness): it collapses, the trial is a fall.
    let limp = format!("{BALL_AT_MOUTH}\n[stand]\nkp = 0.0\nkd = 0.0\n");
    let cfg = config(dir.path(), &limp);
    let (bad, _) = eval_ok(
        &[
            "--heights",
            "0.3",
            "--trials",
            "3",
            "--config",
            &cfg,
            "--jobs",
            "2",
        ],
        &dir.path().join("limp"),
    );
    let h = &bad["heights"]["0.3"];
    assert_eq!(h["successes"], 0, "a falling robot scores nothing: {h}");
    assert_eq!(h["fell"], 3, "{h}");
    let causes: Vec<&str> = bad["trials"]
        .as_array()
        .expect("trials")
        .iter()
        .filter_map(|t| t["result"]["fell_cause"].as_str())
        .collect();
    assert_eq!(causes.len(), 3, "every fall names its cause: {causes:?}");
}

#[test]
fn results_do_not_depend_on_jobs_and_random_policies_score_as_they_do() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = config(dir.path(), "[eval.rules]\ntime_limit_s = 3.0\n");
    let spec = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../policies/doggybot_gru.toml"
    );
    let args = |jobs: &'static str| {
        vec![
            "--policy",
            spec,
            "--heights",
            "0.5,0.7",
            "--trials",
            "3",
            "--seed",
            "9",
            "--config",
            &cfg,
            "--jobs",
            jobs,
        ]
    };
    let (one, _) = eval_ok(&args("1"), &dir.path().join("j1"));
    let (two, _) = eval_ok(&args("2"), &dir.path().join("j2"));
    for h in ["0.5", "0.7"] {
        assert_eq!(one["heights"][h], two["heights"][h], "height {h}");
        assert_eq!(one["heights"][h]["trials"], 3);
    }
    assert_eq!(one["trials"], two["trials"], "every trial identical");
    // The placeholder GRU has random weights: whatever it scores is reported as it is.
    assert!(one["episodes_per_s"].as_f64().expect("rate") > 0.0);
    // The physics floor is measured inside the trials: a share of their time, never all of
    // it (the policy, perception and the referee run too), never nothing.
    let share = one["physics_share"].as_f64().expect("physics_share");
    assert!(share > 0.05 && share < 1.0, "physics share {share}");
    let wall = one["wall_s"].as_f64().expect("wall");
    assert!(wall > 0.0);
    // CPU seconds of the trials: one job's worth of work can take at most its wall time
    // (plus start-up threads).
    let cpu = one["cpu_s"].as_f64().expect("cpu_s");
    assert!(
        cpu > 0.0 && cpu <= wall * 1.1 + 0.05,
        "cpu {cpu} s in {wall} s"
    );
}

#[test]
fn bad_input_gets_one_clear_error() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("e");
    let out = out.to_str().expect("utf-8");
    let err = |args: &[&str]| {
        let o = run(args);
        assert!(!o.status.success(), "{args:?} must fail");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = err(&["eval", "--heights", "0.5,3", "--out", out]);
    assert!(e.contains("3 m is out of range"), "{e}");
    let e = err(&["eval", "--heights", "0.5,x", "--out", out]);
    assert!(e.contains("`x` is not a number"), "{e}");
    let e = err(&["eval", "--trials", "0", "--out", out]);
    assert!(e.contains("--trials must be at least 1"), "{e}");
    let e = err(&["eval", "--policy", "/nonexistent.toml", "--out", out]);
    assert!(e.contains("/nonexistent.toml"), "{e}");
    let e = err(&[
        "start",
        "--backend",
        "mujoco",
        "--lockstep",
        "--duration",
        "1",
        "--command",
        "jump",
    ]);
    assert!(e.contains("unknown command mode `jump`"), "{e}");
    let e = err(&[
        "start",
        "--backend",
        "mujoco",
        "--lockstep",
        "--duration",
        "1",
        "--command",
        "walk:NaN,0,0",
    ]);
    assert!(e.contains("vx NaN"), "{e}");
    let e = err(&[
        "start",
        "--backend",
        "mujoco",
        "--lockstep",
        "--duration",
        "1",
        "--command",
        "walk:7,0,0",
    ]);
    assert!(e.contains("vx 7") && e.contains("±2"), "{e}");
    let e = err(&["command", "--instance", "nobody-runs-this", "walk", "0.5"]);
    assert!(
        e.contains("is `doggy-rt start --instance nobody-runs-this` running?"),
        "{e}"
    );
}
