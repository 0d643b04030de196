//! A recording survives its run (issue 23): a run killed with `kill -9` leaves an MCAP file
//! that reads back up to its last complete record — at most the writer's flush period lost —
//! and says it was not closed; an existing recording is never overwritten without `--force`.

use std::process::Stdio;
use std::time::{Duration, Instant};

use doggy_record::read::Recording;

mod support;
use support::doggy;

#[test]
fn a_killed_runs_recording_reads_back_to_its_last_second_and_is_never_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("run.mcap");
    let inst = format!("recsurv-{}", std::process::id());
    let mut run = doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--no-camera",
            "--duration",
            "30",
        ])
        .args(["--instance", &inst, "--record"])
        .arg(&mcap)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Running once the file has grown past its header; then 3 s more.
    let t0 = Instant::now();
    while std::fs::metadata(&mcap).map_or(0, |m| m.len()) < 100_000 {
        assert!(t0.elapsed() < Duration::from_secs(30), "nothing recorded");
        std::thread::sleep(Duration::from_millis(50));
    }
    let recording_from = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    run.kill().unwrap(); // SIGKILL: no chance to close the file
    let recorded_s = recording_from.elapsed().as_secs_f64();
    let _ = run.wait();

    let rec = Recording::open(&mcap).unwrap();
    let end = rec.end().unwrap();
    assert!(
        end.truncated.is_some(),
        "a killed run's file is not closed: {end}"
    );
    let states = rec
        .counts()
        .unwrap()
        .get("/low_state")
        .copied()
        .unwrap_or(0);
    // 500 Hz for the 3 s it recorded after the check, less at most ~1 s (the 0.5 s flush
    // period, the writer's queue, a loaded machine's missed ticks).
    assert!(
        states as f64 >= 500.0 * (recorded_s - 1.0),
        "{states} LowState read back from {recorded_s:.1} s of recording: {end}"
    );
    let messages: Vec<doggy_contract::LowState> = rec.messages("/low_state").unwrap();
    assert_eq!(
        messages.len() as u64,
        states,
        "every counted message decodes"
    );

    // The file is kept: a second run refuses to overwrite it without --force.
    let before = std::fs::metadata(&mcap).unwrap().len();
    let record_again = |tag: &str, force: &[&str]| {
        doggy()
            .args(["start", "--backend", "mujoco", "--lockstep", "--no-camera"])
            .args(["--duration", "0.2", "--instance", &format!("{inst}-{tag}")])
            .args(force)
            .arg("--record")
            .arg(&mcap)
            .output()
            .unwrap()
    };
    let again = record_again("2", &[]);
    let said = String::from_utf8_lossy(&again.stderr);
    assert!(
        !again.status.success() && said.contains("--force"),
        "{said}"
    );
    assert_eq!(std::fs::metadata(&mcap).unwrap().len(), before, "untouched");
    let forced = record_again("3", &["--force"]);
    assert!(
        forced.status.success(),
        "{}",
        String::from_utf8_lossy(&forced.stderr)
    );
    let end = Recording::open(&mcap).unwrap().end().unwrap();
    assert!(
        end.truncated.is_none(),
        "a closed file reads complete: {end}"
    );
}
