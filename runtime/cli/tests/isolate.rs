//! `doggy-rt start --isolate` under faults, in real time: `kill -9` of an isolated task, of
//! the whole runtime, a second runtime on a live instance, and who may write the shared
//! memory. Each run is short (≈ 8–10 s); runs are serialised so two real-time runtimes never
//! share the two cores at once.
//!
//! Bounds (docs/isolation.md): in the second after a kill the PD loop skips at most 10 of its
//! 500 releases, or 3× the run's own average per second when the shared machine is noisier;
//! every release of the run is ticked or counted; a killed task is restarted and publishes
//! again within 1 s of the kill.

use std::collections::BTreeSet;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use doggy_bus::Bus;
use doggy_contract::{JointTargets, LowState, Target, TaskTiming};
use doggy_sched::realtime::monotonic_ns;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use serde_json::Value;

/// One real-time runtime at a time.
static SERIAL: Mutex<()> = Mutex::new(());

const PD_SKIPS_AROUND_A_KILL: u64 = 10;
const REJOIN_NS: u64 = 1_000_000_000;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_doggy-rt"))
}

fn instance(tag: &str) -> String {
    format!("isotest-{tag}-{}", std::process::id())
}

/// A `doggy-rt start` under test, its stderr in a file.
struct Runtime {
    child: Child,
    dir: tempfile::TempDir,
    instance: String,
}

impl Runtime {
    fn spawn(instance: &str, args: &[&str]) -> Self {
        Self::spawn_logging(instance, args, "warn")
    }

    /// With `DOGGY_LOG=log`.
    fn spawn_logging(instance: &str, args: &[&str], log: &str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let stderr = std::fs::File::create(dir.path().join("stderr.txt")).unwrap();
        let child = bin()
            .env("DOGGY_LOG", log)
            .args([
                "start",
                "--backend",
                "mujoco",
                "--instance",
                instance,
                "--report",
            ])
            .arg(dir.path())
            .args(args)
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .expect("doggy-rt runs");
        Self {
            child,
            dir,
            instance: instance.to_string(),
        }
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("stderr.txt")).unwrap_or_default()
    }

    /// Wait for the run to end by itself; must succeed. Returns report.json.
    fn finish(mut self) -> (Value, String) {
        let deadline = Instant::now() + Duration::from_secs(60);
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("runtime did not end: {}", self.stderr());
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let stderr = self.stderr();
        assert!(status.success(), "runtime failed ({status}): {stderr}");
        let text = std::fs::read_to_string(self.dir.path().join("report.json"))
            .expect("report.json written");
        (serde_json::from_str(&text).unwrap(), stderr)
    }

    /// The pid of the child process running isolated task `name`.
    fn task_pid(&self, name: &str) -> i32 {
        children(self.child.id() as i32)
            .into_iter()
            .find(|pid| {
                let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
                let args: Vec<&[u8]> = cmd.split(|b| *b == 0).collect();
                args.len() > 2 && args[1] == b"task" && args[2] == name.as_bytes()
            })
            .unwrap_or_else(|| panic!("no child runs `{name}`"))
    }
}

fn children(pid: i32) -> Vec<i32> {
    let mut out = Vec::new();
    if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for t in tasks.flatten() {
            let text = std::fs::read_to_string(t.path().join("children")).unwrap_or_default();
            out.extend(
                text.split_whitespace()
                    .filter_map(|p| p.parse::<i32>().ok()),
            );
        }
    }
    out
}

fn kill9(pid: i32) {
    // SAFETY: sending a signal to a process this test started (or its child).
    let rc = unsafe { libc::kill(pid, libc::SIGKILL) };
    assert_eq!(rc, 0, "kill -9 {pid}");
}

fn alive(pid: i32) -> bool {
    // A zombie is dead for our purposes.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| !s.contains(") Z "))
        .unwrap_or(false)
}

/// Everything a test process sees on the instance's services, each sample with the time
/// its publisher stamped on it (CLOCK_MONOTONIC, the executor clock of every process), so a
/// test thread that is scheduled late does not shift what it measures.
#[derive(Default, Clone)]
struct Seen {
    /// (published, seq).
    targets: Vec<(u64, u64)>,
    /// (published, seq, target_capture_ns).
    joint_targets: Vec<(u64, u64, u64)>,
    /// (state stamp, damping).
    damping: Vec<(u64, u8)>,
    /// (release, task, tick, skipped releases so far).
    timing: Vec<(u64, String, u64, u64)>,
}

/// Subscribes to the instance from this (test) process until stopped.
struct Observer {
    seen: Arc<Mutex<Seen>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Observer {
    fn start(instance: &str) -> Self {
        let seen: Arc<Mutex<Seen>> = Arc::default();
        let stop: Arc<AtomicBool> = Arc::default();
        let inst = instance.to_string();
        let (s, st) = (seen.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let bus = Bus::open(&inst).unwrap();
            let mut targets = bus.subscriber::<Target>().unwrap();
            let mut joint_targets = bus.subscriber::<JointTargets>().unwrap();
            let mut state = bus.subscriber::<LowState>().unwrap();
            let mut timing = bus.subscriber::<TaskTiming>().unwrap();
            while !st.load(Ordering::SeqCst) {
                let mut seen = s.lock().unwrap();
                targets
                    .drain(|t| seen.targets.push((t.publish_ns, t.seq)))
                    .unwrap();
                joint_targets
                    .drain(|t| {
                        seen.joint_targets
                            .push((t.stamp_ns, t.seq, t.target_capture_ns))
                    })
                    .unwrap();
                state
                    .drain(|t| seen.damping.push((t.stamp_ns, t.damping)))
                    .unwrap();
                timing
                    .drain(|t| {
                        seen.timing.push((
                            t.release_ns,
                            t.name().to_string(),
                            t.tick,
                            t.skipped_releases,
                        ))
                    })
                    .unwrap();
                drop(seen);
                std::thread::sleep(Duration::from_millis(2));
            }
        });
        Self {
            seen,
            stop,
            thread: Some(thread),
        }
    }

    fn snapshot(&self) -> Seen {
        self.seen.lock().unwrap().clone()
    }

    /// Wait until `ok` holds for what was seen (or fail after `timeout`).
    fn wait_for(&self, what: &str, timeout: Duration, ok: impl Fn(&Seen) -> bool) {
        let deadline = Instant::now() + timeout;
        while !ok(&self.seen.lock().unwrap()) {
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn stop(mut self) -> Seen {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
        self.snapshot()
    }
}

/// First sample of a new incarnation after `kill_ns`: a sequence number that went down.
fn rejoin_ns(seqs: &[(u64, u64)], kill_ns: u64) -> Option<u64> {
    let before = seqs
        .iter()
        .filter(|(t, _)| *t <= kill_ns)
        .map(|(_, s)| *s)
        .max()?;
    seqs.iter()
        .find(|(t, s)| *t > kill_ns && *s < before)
        .map(|(t, _)| *t)
}

/// PD releases skipped in [from, to] (release time), from its telemetry.
fn pd_skips(seen: &Seen, from: u64, to: u64) -> u64 {
    let pd: Vec<u64> = seen
        .timing
        .iter()
        .filter(|(t, name, _, _)| name == "pd" && *t >= from && *t <= to)
        .map(|(_, _, _, skipped)| *skipped)
        .collect();
    assert!(
        pd.len() > 200,
        "PD telemetry in the window: {} samples",
        pd.len()
    );
    pd.last().unwrap() - pd.first().unwrap()
}

/// The kill costs the PD loop nothing: releases skipped in the second after the kill are at
/// most [`PD_SKIPS_AROUND_A_KILL`], or 3× what this run skipped in an average second (the
/// shared machine's own noise; a kill that stalled the PD for 20 ms would skip 10 at once).
fn assert_kill_left_pd_on_schedule(r: &Value, seen: &Seen, kill_ns: u64) {
    let pd = &r["tasks"]["pd"];
    let per_s = pd["skipped_releases"].as_f64().unwrap() / r["duration_s"].as_f64().unwrap();
    let bound = (PD_SKIPS_AROUND_A_KILL as f64).max(3.0 * per_s);
    let skips = pd_skips(seen, kill_ns, kill_ns + 1_000_000_000);
    let before = pd_skips(seen, kill_ns - 1_500_000_000, kill_ns - 500_000_000);
    eprintln!(
        "PD skipped {skips} releases in the second after the kill, {before} in a second before it (bound {bound:.0})"
    );
    assert!(
        skips as f64 <= bound,
        "PD skipped {skips} releases in the second after the kill (bound {bound:.0}; run: {pd})"
    );
}

/// 500 Hz: every release of the run was either ticked or counted as skipped, and the
/// skipped ones stay a small share (most of them are the shared machine's noise).
fn assert_pd_on_schedule(r: &Value) {
    let pd = &r["tasks"]["pd"];
    assert_eq!(pd["nominal_rate_hz"], 500.0);
    let releases = pd["ticks"].as_u64().unwrap() + pd["skipped_releases"].as_u64().unwrap();
    let expected = 500.0 * r["duration_s"].as_f64().unwrap();
    assert!(
        (releases as f64 - expected).abs() / expected < 0.01,
        "PD releases {releases}, expected {expected}: {pd}"
    );
    let rate = pd["rate_hz"].as_f64().unwrap();
    assert!(rate > 0.8 * 500.0, "PD at {rate} Hz: {pd}");
}

fn assert_standing(r: &Value) {
    let robot = &r["robot"];
    assert_eq!(robot["fell"], false, "{robot}");
    let min = robot["base_height_min_m"].as_f64().unwrap();
    assert!((0.25..=0.32).contains(&min), "base height fell to {min} m");
}

fn policies_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../policies")
}

/// A learned policy that stands (action scale 0: the targets are its default pose) and
/// counts a target older than 0.1 s as not detected.
fn standing_policy(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(policies_dir().join("doggybot_mlp.toml")).unwrap();
    let onnx = policies_dir().join("doggybot_mlp.onnx");
    let text = text
        .replace("action_scale = 0.5", "action_scale = 0.0")
        .replace("target_max_age_s = 0.25", "target_max_age_s = 0.1")
        .replace("hold_s = 1.0", "hold_s = 0.3")
        .replace(
            "path = \"doggybot_mlp.onnx\"",
            &format!("path = \"{}\"", onnx.display()),
        );
    assert!(text.contains("action_scale = 0.0") && text.contains("target_max_age_s = 0.1"));
    let path = dir.join("standing_mlp.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Files of every live iceoryx2 node of `instance`: (path, mode, owner uid), and the pids of
/// the processes those nodes belong to.
fn instance_files(instance: &str) -> (Vec<(PathBuf, u32, u32)>, BTreeSet<i32>) {
    let config = doggy_bus::iceoryx_config().unwrap();
    let mut ids = Vec::new();
    let mut pids = BTreeSet::new();
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(view) = state {
            if view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == doggy_bus::node_name(instance))
            {
                ids.push(view.id().value());
                pids.insert(view.id().pid().value());
            }
        }
        CallbackProgression::Continue
    })
    .unwrap();
    let node_dir = PathBuf::from(config.global.node_dir().to_string());
    let service_dir = PathBuf::from(config.global.service_dir().to_string());
    let mut keys = BTreeSet::new();
    let mut files = Vec::new();
    for id in &ids {
        let dir = node_dir.join(id.to_string());
        files.push(dir.clone());
        for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            // <prefix><service hash>.service_tag, <prefix><port id>.port_tag
            if name.ends_with("_tag") {
                let prefix = config.global.prefix.to_string();
                if let Some(key) = name.strip_prefix(&prefix).and_then(|n| n.split('.').next()) {
                    keys.insert(key.to_string());
                }
            }
            files.push(e.path());
        }
        for e in std::fs::read_dir(&node_dir).into_iter().flatten().flatten() {
            if e.file_name().to_string_lossy().contains(&id.to_string()) {
                files.push(e.path());
            }
        }
    }
    for dir in [Path::new("/dev/shm"), service_dir.as_path()] {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if keys.iter().any(|k| name.contains(k.as_str())) {
                files.push(e.path());
            }
        }
    }
    files.sort();
    files.dedup();
    let stat = files
        .into_iter()
        .filter_map(|f| {
            let m = std::fs::metadata(&f).ok()?;
            Some((f, m.permissions().mode() & 0o7777, m.uid()))
        })
        .collect();
    (stat, pids)
}

/// What the perception-kill run measured (shared by the tests that read it).
struct PerceptionKill {
    report: Value,
    stderr: String,
    seen: Seen,
    kill_ns: u64,
    files: Vec<(PathBuf, u32, u32)>,
    node_pids: BTreeSet<i32>,
    lock_mode: u32,
}

fn perception_kill_run() -> &'static PerceptionKill {
    static RUN: OnceLock<PerceptionKill> = OnceLock::new();
    RUN.get_or_init(|| {
        let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        let spec_dir = tempfile::tempdir().unwrap();
        let spec = standing_policy(spec_dir.path());
        let inst = instance("perception");
        let rt = Runtime::spawn(
            &inst,
            &[
                "--isolate",
                "--duration",
                "9",
                "--policy",
                spec.to_str().unwrap(),
            ],
        );
        let obs = Observer::start(&rt.instance);
        // The learned policy runs and sees fresh targets.
        obs.wait_for(
            "the learned policy to see targets",
            Duration::from_secs(20),
            |s| s.joint_targets.iter().filter(|j| j.2 != 0).count() >= 25,
        );
        let (files, node_pids) = instance_files(&inst);
        let lock = doggy_bus::instance_lock::lock_path(&inst).unwrap();
        let lock_mode = std::fs::metadata(lock).unwrap().permissions().mode() & 0o777;
        let pid = rt.task_pid("perception");
        kill9(pid);
        let kill_ns = monotonic_ns();
        let (report, stderr) = rt.finish();
        let seen = obs.stop();
        PerceptionKill {
            report,
            stderr,
            seen,
            kill_ns,
            files,
            node_pids,
            lock_mode,
        }
    })
}

#[test]
fn perception_killed_mid_run_pd_keeps_schedule_robot_stands_and_perception_rejoins() {
    let run = perception_kill_run();
    let (r, seen, k) = (&run.report, &run.seen, run.kill_ns);
    // The supervisor logged the exit with its status and the restart, and counted it.
    assert!(
        run.stderr.contains("`perception`") && run.stderr.contains("SIGKILL"),
        "{}",
        run.stderr
    );
    assert!(run.stderr.contains("restarted"), "{}", run.stderr);
    assert_eq!(r["restarts"]["perception"], 1, "{}", r["restarts"]);
    assert_eq!(r["restarts"]["policy"], 0, "{}", r["restarts"]);
    // The hops into the isolated processes are in the parent's report (measured there, sent
    // in their stats files): the policy's LowState and Target, perception's camera frames
    // (its restarted incarnation's only: the killed one could not say).
    for (hop, receiver) in [
        ("low_state", "policy"),
        ("target", "policy"),
        ("camera_frame", "perception"),
    ] {
        let p = &r["hops"][hop]["by_receiver"][receiver];
        assert!(
            p["count"].as_u64().unwrap_or(0) > 10 && p["p50"].as_f64().unwrap_or(0.0) > 0.0,
            "{hop} into {receiver}: {}",
            r["hops"]
        );
    }
    assert_eq!(
        r["hops"]["low_state"]["receiver"], "policy",
        "{}",
        r["hops"]
    );
    // PD: on schedule through the kill, robot standing.
    assert_pd_on_schedule(r);
    assert_kill_left_pd_on_schedule(r, seen, k);
    assert_standing(r);
    // Targets stop, then a new perception process publishes within 1 s.
    let rejoin = rejoin_ns(&seen.targets, k).expect("perception rejoined: a new Target");
    eprintln!(
        "perception rejoined {} ms after kill -9",
        (rejoin - k) / 1_000_000
    );
    assert!(
        rejoin - k < REJOIN_NS,
        "perception rejoined {} ms after the kill",
        (rejoin - k) / 1_000_000
    );
    let last_old = seen
        .targets
        .iter()
        .filter(|(t, _)| *t < rejoin)
        .map(|(t, _)| *t)
        .max()
        .unwrap();
    assert!(last_old <= k, "targets kept coming after the kill");
    // The policy saw "not detected" in the gap (target too old), and fresh targets after.
    let gap: Vec<u64> = seen
        .joint_targets
        .iter()
        .filter(|(t, _, _)| *t > k && *t < rejoin)
        .map(|(_, _, capture)| *capture)
        .collect();
    assert!(
        gap.contains(&0),
        "policy never saw the target as not detected: {gap:?}"
    );
    let after = seen
        .joint_targets
        .iter()
        .filter(|(t, _, _)| *t > rejoin + 500_000_000)
        .filter(|(_, _, capture)| *capture != 0)
        .count();
    assert!(after > 10, "policy did not see targets again: {after}");
    // Its telemetry rejoined the report: ticks of both incarnations, at about 30 Hz.
    let p = &r["tasks"]["perception"];
    assert!(
        p["ticks"].as_u64().unwrap() > 150 && p["rate_hz"].as_f64().unwrap() > 25.0,
        "{p}"
    );
    assert!(r["tasks"]["policy"]["ticks"].as_u64().unwrap() > 300);
}

#[test]
fn shared_memory_of_a_running_instance_is_not_writable_by_other_users() {
    let run = perception_kill_run();
    // SAFETY: getuid has no preconditions.
    let uid = unsafe { libc::getuid() };
    let count = |suffix: &str| {
        run.files
            .iter()
            .filter(|(p, _, _)| p.to_string_lossy().ends_with(suffix))
            .count()
    };
    // The runtime and its two isolated children each hold nodes of the instance.
    assert!(run.node_pids.len() >= 3, "{:?}", run.node_pids);
    for suffix in [
        ".data",
        ".dynamic",
        ".connection",
        ".service",
        ".node_monitor",
    ] {
        assert!(count(suffix) > 0, "no {suffix} file found: {:?}", run.files);
    }
    for (path, mode, owner) in &run.files {
        assert_eq!(
            mode & 0o022,
            0,
            "{} is writable by group or others ({mode:o})",
            path.display()
        );
        assert_eq!(*owner, uid, "{} is owned by uid {owner}", path.display());
    }
    assert_eq!(
        run.lock_mode, 0o600,
        "instance lock mode {:o}",
        run.lock_mode
    );
}

#[test]
fn policy_killed_mid_run_is_restarted_and_rejoins_within_a_second() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let inst = instance("policy");
    let rt = Runtime::spawn(&inst, &["--isolate", "--duration", "8", "--no-camera"]);
    let obs = Observer::start(&inst);
    // Past the stand ramp (2 s at 50 Hz).
    obs.wait_for(
        "the stand policy to ramp up",
        Duration::from_secs(20),
        |s| s.joint_targets.len() >= 125,
    );
    kill9(rt.task_pid("policy"));
    let k = monotonic_ns();
    let (r, stderr) = rt.finish();
    let seen = obs.stop();
    assert!(
        stderr.contains("`policy`") && stderr.contains("SIGKILL"),
        "{stderr}"
    );
    assert_eq!(r["restarts"]["policy"], 1, "{}", r["restarts"]);
    assert_eq!(r["restarts"]["perception"], 0, "{}", r["restarts"]);
    let seqs: Vec<(u64, u64)> = seen.joint_targets.iter().map(|j| (j.0, j.1)).collect();
    let rejoin = rejoin_ns(&seqs, k).expect("policy rejoined: new JointTargets");
    eprintln!(
        "policy rejoined {} ms after kill -9",
        (rejoin - k) / 1_000_000
    );
    assert!(
        rejoin - k < REJOIN_NS,
        "policy rejoined {} ms after the kill",
        (rejoin - k) / 1_000_000
    );
    assert_pd_on_schedule(&r);
    assert_kill_left_pd_on_schedule(&r, &seen, k);
    assert_eq!(r["robot"]["fell"], false, "{}", r["robot"]);
}

/// A policy child frozen with SIGSTOP (its process alive, releasing nothing) is noticed,
/// killed and restarted, and the releases it missed count as misses of that task.
#[test]
fn a_frozen_policy_child_is_killed_restarted_and_its_missed_releases_counted() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let inst = instance("frozen");
    let rt = Runtime::spawn(&inst, &["--isolate", "--duration", "8", "--no-camera"]);
    let obs = Observer::start(&inst);
    obs.wait_for(
        "the stand policy to ramp up",
        Duration::from_secs(20),
        |s| s.joint_targets.len() >= 125,
    );
    let pid = rt.task_pid("policy");
    // SAFETY: a signal to a process this test started (a child of its runtime).
    assert_eq!(unsafe { libc::kill(pid, libc::SIGSTOP) }, 0);
    let (r, stderr) = rt.finish();
    let _ = obs.stop();
    assert!(
        stderr.contains("`policy`") && stderr.contains("released no tick"),
        "{stderr}"
    );
    assert_eq!(r["restarts"]["policy"], 1, "{}", r["restarts"]);
    // Frozen for at least 200 ms at 50 Hz, then restarted: ≥ 10 releases missed.
    let misses = r["tasks"]["policy"]["deadline_misses"].as_u64().unwrap();
    assert!(
        misses >= 10,
        "policy misses {misses}: {}",
        r["tasks"]["policy"]
    );
    assert_pd_on_schedule(&r);
}

/// An operator Stop, then the policy child killed and restarted: the restarted policy does
/// not stand the robot back up — the latch lives in the PD loop, not in the child.
#[test]
fn a_policy_child_restarted_after_an_operator_stop_finds_the_robot_still_stopped() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let inst = instance("stopkill");
    let rt = Runtime::spawn(&inst, &["--isolate", "--duration", "7", "--no-camera"]);
    let obs = Observer::start(&inst);
    obs.wait_for(
        "the stand policy to ramp up",
        Duration::from_secs(20),
        |s| s.joint_targets.len() >= 125,
    );
    let stop = bin()
        .args(["command", "--instance", &inst, "stop"])
        .output()
        .expect("command runs");
    let said = String::from_utf8_lossy(&stop.stdout).to_string();
    assert!(
        stop.status.success() && said.contains("operator_stop"),
        "{said}"
    );
    kill9(rt.task_pid("policy"));
    let (r, stderr) = rt.finish();
    let _ = obs.stop();
    assert_eq!(r["restarts"]["policy"], 1, "{stderr}");
    let s = &r["safety"];
    let trips = s["trips"].as_array().expect("trips");
    assert_eq!(trips.len(), 1, "{s}");
    assert_eq!(trips[0]["cause"], "operator_stop");
    assert_eq!(s["final_mode"], "damping", "still stopped at the end: {s}");
    assert_eq!(s["latched_at_end"], true, "{s}");
}

/// `doggy-rt reset --instance I`, its exit status and output.
fn operator_reset(instance: &str) -> (bool, String) {
    let out = bin()
        .args(["reset", "--instance", instance])
        .stdin(Stdio::null())
        .output()
        .expect("doggy-rt reset runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// Policy process killed with a restart slower than the watchdogs (1.5 s): the PD loop
/// holds, then damps; the restarted policy rejoins, and the damping stays latched until the
/// operator's `doggy-rt reset` (a robot that went limp must not be jerked back by a fresh
/// policy: docs/safety.md); after the reset the PD loop follows the policy again.
#[test]
fn policy_killed_pd_holds_then_damps_until_it_rejoins_and_the_operator_resets() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let (ok, text) = operator_reset(&instance("nobody-runs-here"));
    assert!(
        !ok && text.contains("running?"),
        "reset of a dead instance: {text}"
    );
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("slow-restart.toml");
    std::fs::write(&config, "[isolate]\nrestart_backoff_ms = 1500\n").unwrap();
    let inst = instance("damp");
    let rt = Runtime::spawn(
        &inst,
        &[
            "--isolate",
            "--duration",
            "11",
            "--no-camera",
            "--config",
            config.to_str().unwrap(),
        ],
    );
    let obs = Observer::start(&inst);
    obs.wait_for(
        "the stand policy to ramp up",
        Duration::from_secs(20),
        |s| s.joint_targets.len() >= 125,
    );
    let (ok, text) = operator_reset(&inst);
    assert!(
        ok && text.contains("nothing latched"),
        "reset while following: {text}"
    );
    kill9(rt.task_pid("policy"));
    let k = monotonic_ns();
    let latched_after_rejoin = |s: &Seen| {
        let seqs: Vec<(u64, u64)> = s.joint_targets.iter().map(|j| (j.0, j.1)).collect();
        rejoin_ns(&seqs, k).is_some_and(|r| {
            s.damping
                .iter()
                .filter(|(t, _)| *t > r + 300_000_000)
                .count()
                > 50
        })
    };
    obs.wait_for(
        "the policy to rejoin and 300 ms of latched damping after it",
        Duration::from_secs(8),
        latched_after_rejoin,
    );
    let reset_sent_after_ns = monotonic_ns();
    let (ok, text) = operator_reset(&inst);
    let reset_ns = monotonic_ns();
    eprintln!("doggy-rt reset: {}", text.trim());
    assert!(
        ok && text.contains("latch cleared") && text.contains("targets_stale"),
        "reset of the latched watchdog trip: {text}"
    );
    obs.wait_for(
        "the PD loop to follow the policy again after the reset",
        Duration::from_secs(3),
        |s| s.damping.iter().any(|(t, d)| *t > reset_ns && *d == 0),
    );
    let (r, _) = rt.finish();
    let seen = obs.stop();
    let seqs: Vec<(u64, u64)> = seen.joint_targets.iter().map(|j| (j.0, j.1)).collect();
    let rejoin = rejoin_ns(&seqs, k).expect("policy rejoined");
    let before: Vec<u8> = seen
        .damping
        .iter()
        .filter(|(t, _)| *t > k - 300_000_000 && *t <= k)
        .map(|(_, d)| *d)
        .collect();
    assert!(
        before.iter().all(|d| *d == 0),
        "PD was not following before the kill"
    );
    let gap: Vec<u8> = seen
        .damping
        .iter()
        .filter(|(t, _)| *t > k && *t < rejoin)
        .map(|(_, d)| *d)
        .collect();
    let first_hold = gap
        .iter()
        .position(|d| *d == 2)
        .expect("PD held the last targets");
    let first_damp = gap
        .iter()
        .position(|d| *d == 1)
        .expect("PD went to damping");
    assert!(first_hold < first_damp, "hold must come before damping");
    assert!(
        gap[..first_hold].iter().all(|d| *d == 0),
        "nothing but following before the hold"
    );
    let latched: Vec<u8> = seen
        .damping
        .iter()
        .filter(|(t, _)| *t > rejoin && *t < reset_sent_after_ns)
        .map(|(_, d)| *d)
        .collect();
    assert!(
        !latched.is_empty() && latched.iter().all(|d| *d == 1),
        "damping stays latched after the policy rejoins until the reset"
    );
    assert_pd_on_schedule(&r);
}

#[test]
fn after_kill_9_of_the_whole_runtime_the_next_start_works_and_a_second_live_one_is_refused() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let inst = instance("crash");
    // A runtime with its children, killed outright mid-run: every process at once.
    let mut rt = Runtime::spawn(&inst, &["--isolate"]);
    let obs = Observer::start(&inst);
    obs.wait_for(
        "the first run to be running",
        Duration::from_secs(20),
        |s| s.joint_targets.len() >= 25 && s.targets.len() >= 10,
    );
    drop(obs.stop());
    let parent = rt.child.id() as i32;
    let kids = children(parent);
    assert_eq!(kids.len(), 2, "two isolated children: {kids:?}");
    kill9(parent);
    for pid in &kids {
        // SAFETY: signalling a grandchild of this test; it may already be gone.
        unsafe { libc::kill(*pid, libc::SIGKILL) };
    }
    rt.child.wait().unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    while kids.iter().any(|p| alive(*p)) {
        assert!(Instant::now() < deadline, "children outlived the runtime");
        std::thread::sleep(Duration::from_millis(10));
    }
    // Same instance, no manual cleanup.
    let rt2 = Runtime::spawn(&inst, &["--isolate", "--duration", "7"]);
    let obs = Observer::start(&inst);
    obs.wait_for(
        "the second run to be running",
        Duration::from_secs(20),
        |s| s.joint_targets.len() >= 25,
    );
    drop(obs.stop());
    // While it lives, another runtime on its instance is refused, quickly and clearly.
    let t0 = Instant::now();
    let out = bin()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--no-camera",
            "--duration",
            "3",
            "--instance",
            &inst,
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a second runtime ran: {err}");
    assert!(
        err.contains("already in use") && err.contains(&inst),
        "unclear refusal: {err}"
    );
    assert!(
        t0.elapsed() < Duration::from_secs(2),
        "refusal took {:?}",
        t0.elapsed()
    );
    let (r, stderr) = rt2.finish();
    assert_pd_on_schedule(&r);
    assert_standing(&r);
    assert_eq!(r["restarts"]["policy"], 0, "{stderr}");
    assert_eq!(r["restarts"]["perception"], 0, "{stderr}");
    for task in ["policy", "perception"] {
        let rate = r["tasks"][task]["rate_hz"].as_f64().unwrap();
        let want = if task == "policy" { 50.0 } else { 30.0 };
        assert!((rate - want).abs() / want < 0.05, "{task} at {rate} Hz");
    }
}

#[test]
fn an_enlarged_telemetry_edge_reaches_the_supervisor_from_every_child() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("telemetry.toml");
    // The supervisor opens telemetry before any child starts: with the built-in sizing it
    // would create the service too small for the children, and the first child is refused.
    std::fs::write(
        &config,
        "[graph.edges.telemetry]\nsubscriber_buffer = 512\n",
    )
    .unwrap();
    let inst = instance("telemetry");
    let rt = Runtime::spawn(
        &inst,
        &[
            "--isolate",
            "--duration",
            "2",
            "--no-camera",
            "--config",
            config.to_str().unwrap(),
        ],
    );
    let (r, _) = rt.finish();
    assert_pd_on_schedule(&r);
    // The policy child's ticks came to the report through the supervisor's telemetry.
    let policy = r["tasks"]["policy"]["ticks"].as_u64().unwrap();
    assert!(policy >= 80, "policy ticks {policy} in 2 s: {}", r["tasks"]);
    assert_eq!(r["restarts"]["policy"], 0, "{}", r["restarts"]);
}

#[test]
fn sigterm_stops_the_children_first_lowest_priority_first_and_the_pd_last() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let inst = instance("term");
    // Info level: the supervisor logs each child it stops.
    let rt = Runtime::spawn_logging(&inst, &["--isolate"], "info");
    let obs = Observer::start(&inst);
    obs.wait_for("the run to be running", Duration::from_secs(20), |s| {
        s.joint_targets.len() >= 25 && s.targets.len() >= 10
    });
    let kids = children(rt.child.id() as i32);
    // SAFETY: signalling the runtime this test started.
    unsafe { libc::kill(rt.child.id() as i32, libc::SIGTERM) };
    let (r, stderr) = rt.finish();
    let seen = obs.stop();
    assert_eq!(r["stopped_early"], true);
    assert!(
        !stderr.contains("restart"),
        "restarted during shutdown: {stderr}"
    );
    assert!(
        kids.iter().all(|p| !alive(*p)),
        "children outlived the runtime"
    );
    let perception = stderr.find("`perception` (pid").expect(&stderr);
    let policy = stderr.find("`policy` (pid").expect(&stderr);
    assert!(
        perception < policy,
        "perception must stop before the policy: {stderr}"
    );
    // The PD loop kept running after its last targets: it stops last.
    let last_targets = seen.joint_targets.last().unwrap().0;
    let last_state = seen.damping.last().unwrap().0;
    assert!(
        last_state > last_targets + 20_000_000,
        "PD stopped {} ms after the policy",
        (last_state as i64 - last_targets as i64) / 1_000_000
    );
}

#[test]
fn isolate_is_refused_with_lockstep_and_a_child_that_cannot_start_fails_the_start() {
    let inst = instance("refuse");
    let out = bin()
        .args(["start", "--backend", "mujoco", "--isolate", "--lockstep"])
        .args(["--duration", "1", "--instance", &inst])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("--isolate") && err.contains("--lockstep"),
        "{err}"
    );
    // A policy whose model is not ONNX: the child fails while building its task, and the
    // start fails naming it, instead of restarting it forever.
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let spec = standing_policy(dir.path());
    let broken = dir.path().join("broken.onnx");
    std::fs::write(&broken, b"not a model").unwrap();
    let text = std::fs::read_to_string(&spec).unwrap();
    let onnx = policies_dir().join("doggybot_mlp.onnx");
    let text = text.replace(&onnx.display().to_string(), &broken.display().to_string());
    std::fs::write(&spec, text).unwrap();
    let t0 = Instant::now();
    let out = bin()
        .args(["start", "--backend", "mujoco", "--isolate", "--no-camera"])
        .args(["--duration", "5", "--instance", &inst, "--policy"])
        .arg(&spec)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("isolated task `policy`") && err.contains("before it ticked once"),
        "{err}"
    );
    assert!(!err.contains("restart"), "{err}");
    assert!(t0.elapsed() < Duration::from_secs(20));
}

/// Trust boundary (docs/isolation.md): another process of the user writes implausible
/// samples into the isolated policy's inputs. The policy refuses every one (never feeds them
/// to the network), the report counts them per hop and receiver, and the robot stands.
#[test]
fn implausible_samples_from_another_process_are_refused_counted_and_change_nothing() {
    use doggy_bus::Message;
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let inst = instance("garbage");
    let dir = tempfile::tempdir().unwrap();
    let policy = standing_policy(dir.path());
    let policy = policy.to_str().unwrap();
    let rt = Runtime::spawn(
        &inst,
        &[
            "--isolate",
            "--duration",
            "6",
            "--no-camera",
            "--policy",
            policy,
        ],
    );
    let obs = Observer::start(&inst);
    obs.wait_for("the policy to publish", Duration::from_secs(20), |s| {
        s.joint_targets.len() >= 25
    });
    let bus = Bus::open(&inst).unwrap();
    let mut states = bus.publisher::<LowState>().unwrap();
    let mut targets = bus.publisher::<Target>().unwrap();
    let mut state = LowState::default();
    state.tau_est[4] = 1e6; // no motor makes 1000 kN·m
    let mut target = Target::default();
    target.position = [f32::NAN, 0.0, 0.2];
    target.detected = 1;
    let mut sent = 0u64;
    let until = Instant::now() + Duration::from_secs(2);
    while Instant::now() < until {
        states.publish(&state).unwrap();
        targets.publish(&target).unwrap();
        sent += 1;
        std::thread::sleep(Duration::from_millis(10));
    }
    drop((states, targets, bus));
    let (r, stderr) = rt.finish();
    obs.stop();
    let refused = |topic: &str| r["hops"][topic]["refused"]["policy"].as_u64().unwrap_or(0);
    let (low, tgt) = (refused(LowState::TOPIC), refused(Target::TOPIC));
    eprintln!("sent {sent} of each; policy refused {low} states, {tgt} targets");
    // A latest-value reader drains its queue every tick: it sees (and refuses) every garbage
    // sample that reached its queue; a few may be lost to a full queue, none are let through.
    assert!(
        low >= sent / 2 && low <= sent,
        "refused {low} of {sent} states: {}",
        r["hops"]
    );
    assert!(
        tgt >= sent / 2 && tgt <= sent,
        "refused {tgt} of {sent} targets: {}",
        r["hops"]
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_pd_on_schedule(&r);
    assert_standing(&r);
    let trips = r["safety"]["trips"].as_array().unwrap();
    assert!(trips.is_empty(), "no safety trip: {trips:?}");
}

/// Any kind the graph allows runs isolated: truth perception (the simulator's ground truth
/// through the modelled camera) in a child process of its own, told its kind and the camera's
/// field of view by the runtime, feeds the learned policy as it does in-process — and is
/// restarted like any isolated task.
#[test]
fn truth_perception_runs_in_its_own_process_and_is_restarted_when_killed() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let inst = instance("truth");
    let policy = policies_dir().join("doggybot_catch_mlp.toml");
    let rt = Runtime::spawn(
        &inst,
        &[
            "--isolate",
            "--duration",
            "6",
            "--perception",
            "truth",
            "--policy",
            policy.to_str().unwrap(),
            "--command",
            "catch",
        ],
    );
    let obs = Observer::start(&inst);
    obs.wait_for(
        "targets from the isolated truth perception",
        Duration::from_secs(20),
        |s| s.targets.len() >= 20,
    );
    let pid = rt.task_pid("perception");
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let args: Vec<String> = cmdline
        .split(|b| *b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    let kind = args
        .iter()
        .position(|a| a == "--kind")
        .map(|i| args[i + 1].as_str());
    assert_eq!(kind, Some("truth_perception"), "{args:?}");
    kill9(pid);
    let k = monotonic_ns();
    let (r, stderr) = rt.finish();
    let seen = obs.stop();
    assert_eq!(
        r["restarts"]["perception"], 1,
        "{}: {stderr}",
        r["restarts"]
    );
    let rejoin = rejoin_ns(&seen.targets, k).expect("truth perception rejoined: new targets");
    assert!(
        rejoin - k < REJOIN_NS,
        "truth perception rejoined {} ms after the kill",
        (rejoin - k) / 1_000_000
    );
    // 30 Hz for 6 s, less the restart: the child delivered targets all run long.
    assert!(seen.targets.len() > 120, "{} targets", seen.targets.len());
    assert!(
        r["tasks"].get("camera").is_none(),
        "no camera for truth perception"
    );
    assert_pd_on_schedule(&r);
}
