//! What the end-to-end tests of the `doggy-rt` binary share: running it, and waiting until a
//! started instance takes operator commands. (`mod support;` in each test file; not every file
//! uses every helper.)
#![allow(dead_code)]

use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// The binary under test.
pub fn doggy() -> Command {
    Command::new(env!("CARGO_BIN_EXE_doggy-rt"))
}

/// Run it to the end.
pub fn run(args: &[&str]) -> Output {
    doggy().args(args).output().expect("doggy-rt runs")
}

/// Until `instance` takes operator commands, sending `stand` — what a fresh instance does
/// anyway — through `cmd` (a shell of the caller's choosing: environment, directory) until one
/// is accepted; panics after `timeout` with the last refusal.
pub fn wait_until_up_with(instance: &str, timeout: Duration, cmd: impl Fn() -> Command) {
    let t0 = Instant::now();
    loop {
        let o = cmd()
            .args(["command", "--instance", instance, "stand"])
            .output()
            .expect("doggy-rt runs");
        if o.status.success() {
            return;
        }
        assert!(
            t0.elapsed() < timeout,
            "instance {instance} never came up: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// [`wait_until_up_with`] from the test's own shell.
pub fn wait_until_up(instance: &str, timeout: Duration) {
    wait_until_up_with(instance, timeout, doggy);
}

/// `doggy-rt start --backend mujoco --lockstep --duration SECONDS --instance INSTANCE` with
/// `args`, to the end; panics with its standard error unless it succeeds. Its report.json.
pub fn lockstep(instance: &str, seconds: &str, args: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let out = doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--lockstep",
            "--duration",
            seconds,
        ])
        .args(["--instance", instance, "--report"])
        .arg(dir.path())
        .args(args)
        .output()
        .expect("doggy-rt runs");
    assert!(
        out.status.success(),
        "doggy-rt start {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.path().join("report.json")).expect("report.json");
    serde_json::from_str(&text).expect("report.json is JSON")
}
