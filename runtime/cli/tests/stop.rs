//! Stop means stop (issue 23), end to end on the real binary and the MuJoCo backend: an
//! operator's `doggy-rt command stop` damps whatever policy runs — the stand policy, which
//! reads no command, included — returns only once the PD loop reports the damping, and stays
//! latched through later commands until `doggy-rt reset`.

use std::path::Path;
use std::process::{Child, Output, Stdio};
use std::time::Duration;

use serde_json::Value;

mod support;
use support::{doggy, run, wait_until_up};

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A real-time run of the stand policy (the default without `--policy`) on `instance`.
fn start_stand(dir: &Path, instance: &str, duration_s: &str) -> Child {
    doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--duration",
            duration_s,
            "--no-camera",
            "--instance",
            instance,
            "--report",
            dir.join("report").to_str().expect("utf-8 path"),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start runs")
}

fn finish(child: Child, dir: &Path) -> Value {
    let o = child.wait_with_output().expect("start ends");
    assert!(o.status.success(), "start: {}", text(&o));
    let path = dir.join("report").join("report.json");
    let s = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&s).expect("valid JSON")
}

#[test]
fn command_stop_damps_the_stand_policy_and_stays_latched_until_reset() {
    let dir = tempfile::tempdir().expect("tmp");
    let inst = format!("stop-stand-{}", std::process::id());
    let child = start_stand(dir.path(), &inst, "12");
    wait_until_up(&inst, Duration::from_secs(30));

    let stop = run(&["command", "--instance", &inst, "stop"]);
    let said = text(&stop);
    assert!(stop.status.success(), "command stop: {said}");
    assert!(
        said.contains("damps") && said.contains("operator_stop latched"),
        "command stop returns once the PD loop reports damping: {said}"
    );

    // Later commands (the remote's, a teleop's) do not stand it back up.
    assert!(run(&["command", "--instance", &inst, "stand"])
        .status
        .success());
    std::thread::sleep(Duration::from_millis(300));
    let top = run(&["top", "--instance", &inst, "--once"]);
    let shown = text(&top);
    assert!(
        shown.contains("operator_stop"),
        "still latched after a stand command: {shown}"
    );

    let reset = run(&["reset", "--instance", &inst]);
    let said = text(&reset);
    assert!(reset.status.success(), "reset: {said}");
    assert!(
        said.contains("latch cleared") && said.contains("operator_stop"),
        "{said}"
    );

    let r = finish(child, dir.path());
    let trips = r["safety"]["trips"].as_array().expect("trips");
    assert_eq!(trips.len(), 1, "{}", r["safety"]);
    assert_eq!(trips[0]["cause"], "operator_stop");
}
