//! Seeing a run: the MCAP recording read back by an independent reader (the MCAP project's
//! Python library, installed by `scripts/setup.sh`), replay of the recorded inputs, `top`
//! against a live instance, and the robot section of the report.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_doggy-rt"))
}

fn instance(tag: &str) -> String {
    format!("seetest-{tag}-{}", std::process::id())
}

/// Serialises the real-time runs of this test binary (they would measure each other).
fn realtime_guard() -> std::sync::MutexGuard<'static, ()> {
    static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());
    REALTIME.lock().unwrap_or_else(|p| p.into_inner())
}

fn ok(out: Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what}: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn python() -> PathBuf {
    let venv = std::env::var("DOGGY_MCAP_VENV").unwrap_or("/var/cache/doggy-rt/venv-mcap".into());
    let py = Path::new(&venv).join("bin/python");
    assert!(
        py.exists(),
        "{} missing: run scripts/setup.sh (it installs the pinned mcap reader)",
        py.display()
    );
    py
}

/// What the MCAP project's own reader sees in a file: per channel its schema name and
/// encoding, message count, and for /tf the child frames of every message.
const READER: &str = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    channels = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        channels[ch.topic] = {
            "schema": schema.name if schema else None,
            "schema_encoding": schema.encoding if schema else None,
            "schema_bytes": len(schema.data) if schema else 0,
            "encoding": ch.message_encoding,
            "count": summary.statistics.channel_message_counts.get(cid, 0),
        }
    tf_with_base = 0
    tf_frames = set()
    last_ns = {}
    backwards = 0
    for schema, channel, message in reader.iter_messages():
        if channel.topic == "/tf":
            doc = json.loads(message.data)
            kids = [t["child_frame_id"] for t in doc["transforms"]]
            tf_frames.update(kids)
            tf_with_base += "base" in kids
        if message.log_time < last_ns.get(channel.topic, 0):
            backwards += 1
        last_ns[channel.topic] = message.log_time
    print(json.dumps({
        "channels": channels,
        "tf_with_base": tf_with_base,
        "tf_frames": sorted(tf_frames),
        "backwards": backwards,
        "messages": summary.statistics.message_count,
    }))
"#;

fn read_with_python(path: &Path) -> Value {
    let out = Command::new(python())
        .args(["-c", READER])
        .arg(path)
        .output()
        .expect("python runs");
    serde_json::from_str(&ok(out, "python mcap reader")).expect("reader prints JSON")
}

fn within(got: u64, want: f64, what: &str) {
    assert!(
        (got as f64 - want).abs() <= 0.01 * want,
        "{what}: {got} messages, expected {want} ± 1 %"
    );
}

#[test]
fn a_10_s_run_recorded_to_mcap_reads_back_in_the_mcap_python_library() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("run.mcap");
    let config = dir.path().join("rec.toml");
    // Images at 5 Hz, a transform every 4th PD tick: the configured downsampling.
    std::fs::write(&config, "[record]\nimage_hz = 5\ntf_every = 4\n").unwrap();
    let inst = instance("mcap");
    let out = bin()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--lockstep",
            "--duration",
            "10",
        ])
        .args(["--seed", "3", "--instance", &inst, "--config"])
        .arg(&config)
        .arg("--record")
        .arg(&mcap)
        .arg("--report")
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = ok(out, "start --record");
    assert!(
        stdout.contains("recorded ") && stdout.contains("lost 0"),
        "{stdout}"
    );
    let seen = read_with_python(&mcap);
    let ch = &seen["channels"];
    let count = |t: &str| ch[t]["count"].as_u64().unwrap_or(0);
    // Lockstep: exact rates over 10 s of virtual time.
    within(count("/low_state"), 5000.0, "/low_state (500 Hz)");
    within(count("/ground_truth"), 5000.0, "/ground_truth (500 Hz)");
    within(count("/joint_targets"), 500.0, "/joint_targets (50 Hz)");
    within(count("/camera_frame"), 300.0, "/camera_frame (30 Hz)");
    within(count("/camera/image"), 50.0, "/camera/image (5 Hz)");
    within(
        count("/camera/calibration"),
        50.0,
        "/camera/calibration (5 Hz)",
    );
    // Every 4th PD tick the base's frames (from the ground truth) and the legs' (from the
    // state's joint angles), each a message.
    within(count("/tf"), 2500.0, "/tf (every 4th PD tick, twice)");
    assert_eq!(count("/robot"), 1, "the robot's meshes, once: {ch}");
    // Every task's telemetry: pd 500 + policy 50 + perception 30 + camera 30 + monitor 25
    // + mcap 25 Hz.
    within(count("/telemetry"), 6600.0, "/telemetry");
    assert!(count("/safety_status") >= 1, "{ch}");
    for (topic, schema) in [
        ("/low_state", "doggy.LowState"),
        ("/ground_truth", "doggy.GroundTruth"),
        ("/joint_targets", "doggy.JointTargets"),
        ("/telemetry", "doggy.TaskTiming"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/camera/image", "foxglove.CompressedImage"),
        ("/camera/calibration", "foxglove.CameraCalibration"),
        ("/robot", "foxglove.SceneUpdate"),
    ] {
        assert_eq!(ch[topic]["schema"], schema, "{topic}: {ch}");
        assert_eq!(ch[topic]["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(ch[topic]["encoding"], "json", "{topic}");
        assert!(ch[topic]["schema_bytes"].as_u64().unwrap() > 50, "{topic}");
    }
    assert_eq!(seen["tf_with_base"].as_u64(), Some(count("/tf") / 2));
    let mut frames: Vec<String> = ["ball", "base", "camera", "mouth"]
        .map(String::from)
        .to_vec();
    for leg in ["FL", "FR", "RL", "RR"] {
        for link in ["hip", "thigh", "calf"] {
            frames.push(format!("{leg}_{link}"));
        }
    }
    frames.sort();
    assert_eq!(seen["tf_frames"], serde_json::json!(frames));
    assert_eq!(seen["backwards"], 0, "log times run forward per channel");
    // Every sample every publisher sent is in the file: lockstep waits for the writer.
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap())
            .unwrap();
    let services = report["services"].as_object().unwrap();
    for (topic, trace) in services {
        assert_eq!(
            Some(count(&format!("/{topic}"))),
            trace["sent"].as_u64(),
            "/{topic}: recorded vs sent"
        );
    }
    // Perception publishes one target per frame that became ready (the modelled camera
    // latency decides how many): sent == recorded above, and some at least.
    assert!(count("/target") > 150, "{ch}");
    let rec = &report["record"];
    assert_eq!(rec["dropped_queue"], 0);
    assert_eq!(rec["lost_upstream"], serde_json::json!({}));
    assert_eq!(rec["messages"]["/tf"].as_u64(), Some(count("/tf")));
    assert_eq!(rec["images"].as_u64(), Some(count("/camera/image")));
    // …and the robot section of the report has its data.
    let robot = &report["robot"];
    assert!(robot["distance_m"].as_f64().is_some(), "{robot}");
    assert!(
        robot["final_base_pos"][2].as_f64().unwrap() > 0.15,
        "{robot}"
    );
    let series: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("robot_series.json")).unwrap(),
    )
    .unwrap();
    let n = series["t_s"].as_array().unwrap().len();
    assert!((249..=251).contains(&n), "25 points a second for 10 s: {n}");
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    for id in [
        "robot-path",
        "robot-height",
        "robot-vx",
        "robot-mouth-ball",
        "robot-timelines",
    ] {
        assert!(html.contains(&format!("id=\"{id}\"")), "{id} missing");
    }
}

#[test]
fn replay_reproduces_the_recorded_actions_of_a_learned_policy() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("gru.mcap");
    let spec = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../policies/doggybot_gru.toml"
    );
    let inst = instance("replay");
    let out = bin()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--lockstep",
            "--duration",
            "6",
        ])
        .args([
            "--no-camera",
            "--seed",
            "5",
            "--instance",
            &inst,
            "--policy",
            spec,
        ])
        .arg("--record")
        .arg(&mcap)
        .output()
        .unwrap();
    ok(out, "start --policy --record");
    let out = bin()
        .arg("replay")
        .arg(&mcap)
        .args(["--policy", spec, "--tolerance", "0"])
        .output()
        .unwrap();
    let text = ok(out, "replay");
    assert!(
        text.contains("messages, complete"),
        "a closed recording reads to its end: {text}"
    );
    // "replayed N recorded policy outputs: C compared, C bit-identical, …"
    let replayed = text
        .lines()
        .find(|l| l.starts_with("replayed"))
        .unwrap_or_else(|| panic!("no replay line: {text}"));
    let nums: Vec<u64> = replayed
        .split(|c: char| !c.is_ascii_digit())
        .filter_map(|w| w.parse().ok())
        .collect();
    assert!(nums.len() >= 3, "{text}");
    assert_eq!(nums[0], 300, "50 Hz for 6 s: {text}");
    // The spec's stand ramp and hold (3 s) come first; the model's outputs after it.
    assert!(nums[1] >= 140, "the model's outputs are compared: {text}");
    assert_eq!(
        nums[1], nums[2],
        "every compared output is bit-identical: {text}"
    );
}

fn wait_for_telemetry(inst: &str, deadline: Duration) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < deadline {
        let out = bin()
            .args(["top", "--once", "--window", "0.2", "--instance", inst])
            .output()
            .unwrap();
        if out.status.success() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    false
}

/// `top --once` rows: task → (rate Hz, skipped releases in the window).
fn top_rates(text: &str) -> Vec<(String, f64, u64)> {
    text.lines()
        .skip(2)
        .take_while(|l| !l.starts_with("safety:"))
        .filter_map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            Some((
                w.first()?.to_string(),
                w.get(1)?.parse().ok()?,
                w.last()?.parse().ok()?,
            ))
        })
        .collect()
}

#[test]
fn top_shows_every_task_at_its_rate_and_record_attaches_beside_a_running_instance() {
    let _rt = realtime_guard();
    let dir = tempfile::tempdir().unwrap();
    let inst = instance("top");
    let mut child = bin()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--duration",
            "12",
            "--no-camera",
        ])
        .args(["--instance", &inst])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    assert!(
        wait_for_telemetry(&inst, Duration::from_secs(8)),
        "the runtime never published telemetry"
    );
    let out = bin()
        .args(["top", "--once", "--window", "2", "--instance", &inst])
        .output()
        .unwrap();
    let text = ok(out, "top --once");
    let rows = top_rates(&text);
    let schedule = [
        ("pd", 500.0),
        ("policy", 50.0),
        ("perception", 30.0),
        ("monitor", 25.0),
    ];
    for (task, hz) in schedule {
        let (_, rate, skipped) = rows
            .iter()
            .find(|(n, _, _)| n == task)
            .unwrap_or_else(|| panic!("{task} missing:\n{text}"));
        // A release the machine made the task skip is counted, not run late: the rate can
        // only fall short by the skipped releases, which a quiet host does not have.
        let skipped_ok = *skipped > 0 && *rate < hz && *rate + *skipped as f64 / 2.0 >= 0.99 * hz;
        assert!(
            (rate - hz).abs() <= 0.01 * hz || skipped_ok,
            "{task}: {rate} Hz, schedule {hz} Hz\n{text}"
        );
    }
    assert!(text.contains("safety: following"), "{text}");
    assert!(text.contains("robot: height 0."), "{text}");
    assert!(text.contains("MiB RSS"), "{text}");
    // An external recorder beside the running instance, which also has a topic of a user's
    // own (published from here): the recorder finds it on the bus and records it too.
    let bus = doggy_bus::Bus::open(&inst).unwrap();
    let smooth = doggy_bus::Edge::of::<doggy_contract::Target>("target_smooth");
    let mut user_topic = bus.publisher_on::<doggy_contract::Target>(&smooth).unwrap();
    let mcap = dir.path().join("beside.mcap");
    let recorder = bin()
        .args(["record", "--instance", &inst, "--duration", "2", "--out"])
        .arg(&mcap)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut sent = 0u64;
    let until = Instant::now() + Duration::from_millis(1500);
    while Instant::now() < until {
        let mut t = doggy_contract::Target::default();
        sent += 1;
        t.seq = sent;
        user_topic.publish(&t).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    let said = ok(recorder.wait_with_output().unwrap(), "record");
    assert!(said.contains("recorded "), "{said}");
    let seen = read_with_python(&mcap);
    let low_state = seen["channels"]["/low_state"]["count"].as_u64().unwrap();
    // 2 s at 500 Hz, give or take start-up and a stalled host: at least 80 %.
    assert!(low_state >= 800, "{seen}");
    assert_eq!(
        seen["channels"]["/tf"]["schema"],
        "foxglove.FrameTransforms"
    );
    // Those published after it subscribed, on a channel of their own (the recorder starts
    // in well under the 1.5 s of publishing).
    let user = seen["channels"]["/target_smooth"]["count"]
        .as_u64()
        .unwrap_or(0);
    assert!(user >= sent / 4 && user <= sent, "{user} of {sent}: {seen}");
    let status = child.wait().unwrap();
    assert!(status.success());
    let _ = child.stdout.take();
}

#[test]
fn top_with_nothing_running_says_so_in_one_line() {
    let out = bin()
        .args(["top", "--once", "--instance", &instance("nobody")])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.lines().count(), 1, "{text}");
    assert!(text.contains("no doggy-rt running"), "{text}");
}

/// Robot pixels of the built-in model: the orange mouth gripper and the light-grey trunk
/// (the floor is a darker grey checker, the background black).
fn is_robot(b: u8, g: u8, r: u8) -> bool {
    let orange = r > 150 && r as i32 - g as i32 > 40 && g as i32 - b as i32 > 30;
    let (lo, hi) = (b.min(g).min(r), b.max(g).max(r));
    let trunk = lo > 150 && hi - lo < 30;
    orange || trunk
}

#[test]
fn a_chase_camera_frame_shows_the_robot_near_the_centre() {
    use doggy_hal::RobotHal;
    let mut sim =
        doggy_mujoco::MujocoBackend::open(&doggy_mujoco::MujocoConfig::default(), 1).unwrap();
    sim.advance(2_000_000).unwrap(); // publishes the first snapshot
    let mut view =
        doggy_app::video::ChaseView::new(sim.model(), sim.snapshots(), sim.camera_name(), true)
            .unwrap();
    let overlay = doggy_app::video::OverlayState::default();
    let t0 = Instant::now();
    let frames = 20;
    for _ in 0..frames {
        sim.advance(2_000_000).unwrap();
        assert!(view.render(&overlay).unwrap().is_some());
    }
    let fps = frames as f64 / t0.elapsed().as_secs_f64();
    eprintln!("chase view: {fps:.1} frames/s (640x480, this machine)");
    let f = view.frame_mut();
    let (w, h) = (f.header.width as usize, f.header.height as usize);
    let (mut n, mut sx, mut sy) = (0usize, 0usize, 0usize);
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            if is_robot(f.bgr[i], f.bgr[i + 1], f.bgr[i + 2]) {
                n += 1;
                sx += x;
                sy += y;
            }
        }
    }
    assert!(n > w * h / 100, "robot pixels: {n} of {}", w * h);
    let (cx, cy) = (sx as f64 / n as f64, sy as f64 / n as f64);
    assert!(
        (cx - w as f64 / 2.0).abs() < w as f64 / 5.0
            && (cy - h as f64 / 2.0).abs() < h as f64 / 4.0,
        "the robot's pixels centre at ({cx:.0}, {cy:.0}) in a {w}x{h} frame"
    );
}

#[test]
fn record_video_films_the_chase_view_at_30_simulated_fps_in_lockstep() {
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("chase.mp4");
    let out = bin()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--lockstep",
            "--duration",
            "2",
        ])
        .args([
            "--no-camera",
            "--instance",
            &instance("video"),
            "--record-video",
        ])
        .arg(&video)
        .output()
        .unwrap();
    ok(out.clone(), "start --record-video");
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("recorded 60 frames"), "{said}");
    assert!(std::fs::metadata(&video).unwrap().len() > 10_000);
}
