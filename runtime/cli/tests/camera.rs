//! `doggy-rt camera`: a recording's whole RGB-D frames played into another running instance
//! feed its perception through the real pipeline and give the recorded run's detections; a
//! RealSense recording of a known scene, played through librealsense2's own pipeline and
//! alignment, gives the ball where it was; a RealSense that is not there is one line and a
//! failure.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use doggy_contract::Target;

mod support;

use support::doggy;

/// Start an instance with no camera of its own, recording to `record`, for `seconds`; play
/// `source` into it with `doggy-rt camera` once it is up; wait for both. What the driver
/// printed on success.
fn play_into_fresh_instance(name: &str, seconds: &str, source: &str, record: &Path) -> String {
    let instance = format!("{name}-{}", std::process::id());
    let mut run = doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--no-camera",
            "--duration",
            seconds,
        ])
        .args(["--instance", &instance, "--record"])
        .arg(record)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    support::wait_until_up(&instance, Duration::from_secs(20));
    let played = doggy()
        .args(["camera", "--instance", &instance, "--source", source])
        .output()
        .unwrap();
    assert!(
        played.status.success(),
        "{}",
        String::from_utf8_lossy(&played.stderr)
    );
    assert!(run.wait().unwrap().success());
    String::from_utf8_lossy(&played.stdout).into_owned()
}

#[test]
fn a_recorded_rgbd_stream_played_into_an_instance_reproduces_its_detections() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("rgbd.toml");
    std::fs::write(&config, "[record]\nrgbd = true\n").unwrap();
    let original = dir.path().join("original.mcap");
    let a = format!("cam-a-{}", std::process::id());
    support::lockstep(
        &a,
        "4",
        &[
            "--scenario",
            "swing",
            "--seed",
            "9",
            "--config",
            config.to_str().unwrap(),
            "--record",
            original.to_str().unwrap(),
        ],
    );

    // A second instance with no camera of its own: its perception sees only the played frames.
    let replayed = dir.path().join("replayed.mcap");
    let said = play_into_fresh_instance(
        "cam-b",
        "9",
        &format!("mcap:{}", original.display()),
        &replayed,
    );
    let recorded = doggy_record::read::Recording::open(&original)
        .unwrap()
        .counts()
        .unwrap()[doggy_record::RGBD_TOPIC];
    assert!(
        recorded >= 110,
        "{recorded} whole frames recorded in 4 s at 30 Hz"
    );
    assert!(
        said.contains(&format!("published {recorded} frames, dropped 0")),
        "{said}"
    );

    let targets = |path: &std::path::Path| -> BTreeMap<u64, Target> {
        doggy_record::read::Recording::open(path)
            .unwrap()
            .messages::<Target>("/target")
            .unwrap()
            .into_iter()
            .filter(|t| t.frame_seq > 0)
            .map(|t| (t.frame_seq, t))
            .collect()
    };
    let (want, got) = (targets(&original), targets(&replayed));
    let detected: Vec<&Target> = want.values().filter(|t| t.detected == 1).collect();
    assert!(
        detected.len() >= 60,
        "the original run detected {} frames",
        detected.len()
    );
    let mut matched = 0;
    let mut worst = 0.0f32;
    for t in &detected {
        let Some(r) = got.get(&t.frame_seq) else {
            continue;
        };
        assert_eq!(
            r.detected, 1,
            "frame {}: detected in the original, not in the replay",
            t.frame_seq
        );
        let d = (0..3)
            .map(|i| (r.position[i] - t.position[i]).powi(2))
            .sum::<f32>()
            .sqrt();
        worst = worst.max(d);
        matched += 1;
    }
    println!(
        "{matched} of {} detected frames were processed by the replay's perception; worst position difference {:.2} mm",
        detected.len(),
        worst * 1e3
    );
    // Perception takes the newest ready frame each 30 Hz release: on a loaded machine two
    // frames can be ready at once and the older is skipped; the rest must agree.
    assert!(
        matched * 10 >= detected.len() * 9,
        "{matched} of {}",
        detected.len()
    );
    assert!(worst < 0.01, "worst difference {:.1} mm", worst * 1e3);
}

#[test]
fn the_camera_driver_refuses_the_pd_loops_core() {
    let out = doggy()
        .args([
            "camera",
            "--source",
            "realsense",
            "--instance",
            "nobody-cam",
        ])
        .args(["--core", "1"]) // [schedule.pd] core in the default configuration
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is the PD loop's core"), "{err}");
}

#[test]
fn a_realsense_that_is_not_there_is_one_line_and_a_failure() {
    let out = doggy()
        .args([
            "camera",
            "--source",
            "realsense",
            "--instance",
            "nobody-cam",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("no RealSense device found") || err.contains("librealsense2 not found"),
        "{err}"
    );
}

#[test]
fn a_v4l2_source_that_is_not_a_camera_is_one_line_and_a_failure() {
    for (device, says) in [
        (
            "/dev/video-doggy-none",
            "no V4L2 device /dev/video-doggy-none",
        ),
        // A file that exists but is no video node: OpenCV's V4L2 backend refuses it.
        ("/dev/null", "cannot be opened as a V4L2 capture device"),
    ] {
        let out = doggy()
            .args(["camera", "--source", &format!("v4l2:{device}")])
            .args(["--instance", "nobody-cam"])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{device}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(says), "{err}");
    }
}

#[test]
fn a_v4l2_camera_slot_names_what_it_lacks_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    for (n, (extra, says)) in [
        ("", "[v4l2] device is not set"),
        (
            "\n[v4l2]\ndevice = \"/dev/null\"\n",
            "/dev/null cannot be opened as a V4L2 capture device",
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let config = dir.path().join(format!("v4l2-{n}.toml"));
        std::fs::write(
            &config,
            format!("[graph.tasks.camera]\nkind = \"v4l2\"\n{extra}"),
        )
        .unwrap();
        let out = doggy()
            .args(["start", "--backend", "mujoco", "--duration", "2"])
            .args([
                "--instance",
                &format!("v4l2-slot-{n}-{}", std::process::id()),
            ])
            .arg("--config")
            .arg(&config)
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.trim().lines().last().unwrap_or("");
        assert!(
            last.starts_with("error: task `camera` failed to start"),
            "{err}"
        );
        assert!(last.contains(says), "{err}");
    }
}

/// The venv `./scripts/setup.sh` makes with Intel's pyrealsense2 (and numpy).
fn realsense_python() -> std::path::PathBuf {
    let venv = std::env::var("DOGGY_REALSENSE_VENV")
        .unwrap_or_else(|_| "/var/cache/doggy-rt/venv-realsense".into());
    let python = std::path::Path::new(&venv).join("bin/python");
    assert!(
        python.exists(),
        "{} missing: run ./scripts/setup.sh (it installs pyrealsense2)",
        python.display()
    );
    python
}

/// The RealSense playback tests take turns: a recording plays in real time, and two of them
/// beside the rest of the suite on two cores make the SDK drop frames the driver was too busy
/// to take.
static REALSENSE_PLAYBACK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A RealSense recording of a known scene (`tests/fixtures/realsense_recording.py`, written
/// once per test run with the SDK's software device and recorder) and its truth.
fn realsense_recording() -> (&'static std::path::Path, &'static [serde_json::Value]) {
    static MADE: std::sync::OnceLock<(std::path::PathBuf, Vec<serde_json::Value>)> =
        std::sync::OnceLock::new();
    let (bag, truth) = MADE.get_or_init(|| {
        let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("realsense-fixture");
        std::fs::create_dir_all(&dir).unwrap();
        let (bag, truth) = (dir.join("ball.db3"), dir.join("truth.json"));
        // The recorder refuses to overwrite.
        let _ = std::fs::remove_file(&bag);
        let made = std::process::Command::new(realsense_python())
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/fixtures/realsense_recording.py"
            ))
            .args([&bag, &truth])
            .output()
            .unwrap();
        assert!(
            made.status.success(),
            "{}",
            String::from_utf8_lossy(&made.stderr)
        );
        let truth = serde_json::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
        (bag, truth)
    });
    (bag.as_path(), truth.as_slice())
}

/// Every measured target of `recorded` against the recording's truth: the worst centre
/// error, and the capture stamps' spacing; `published` frames went in.
fn check_against_truth(recorded: &std::path::Path, truth: &[serde_json::Value], published: usize) {
    // Where the default camera pose puts each true centre in the gripper frame.
    let to_gripper = doggy_perception::config::CameraToGripper::default()
        .transform()
        .unwrap();
    let targets: BTreeMap<u64, Target> = doggy_record::read::Recording::open(recorded)
        .unwrap()
        .messages::<Target>("/target")
        .unwrap()
        .into_iter()
        // Measurements only: a frame perception skipped (older than `max_frame_age_s` on a
        // loaded machine) is published as a prediction, with a lower confidence.
        .filter(|t| t.frame_seq > 0 && t.detected == 1 && t.confidence == 1.0)
        .map(|t| (t.frame_seq, t))
        .collect();
    let mut worst = 0.0f64;
    for t in targets.values() {
        // The camera's frame counter from 1: frame number k is seq k + 1.
        let c = &truth[(t.frame_seq - 1) as usize]["center_m"];
        let want = to_gripper.apply([0, 1, 2].map(|i| c[i].as_f64().unwrap()));
        let d = (0..3)
            .map(|i| (f64::from(t.position[i]) - want[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        worst = worst.max(d);
    }
    // Capture times come from the device's stamps (33.3 ms apart as recorded), not from
    // when each frame happened to arrive.
    let stamps: Vec<(u64, u64)> = targets
        .values()
        .map(|t| (t.frame_seq, t.capture_ns))
        .collect();
    let mut spacing: Vec<f64> = stamps
        .windows(2)
        .filter(|w| w[1].0 == w[0].0 + 1)
        .map(|w| (w[1].1 - w[0].1) as f64 / 1e6)
        .collect();
    assert!(
        spacing.len() >= 20,
        "{} consecutive frames measured",
        spacing.len()
    );
    // Stamped by the device, consecutive frames are 33.333 ms apart to the µs; stamped by
    // their arrival they would scatter by the machine's scheduling (milliseconds here).
    let exact = spacing
        .iter()
        .filter(|&&d| (d - 1000.0 / 30.0).abs() < 0.05)
        .count();
    spacing.sort_by(f64::total_cmp);
    println!(
        "{} of {} frames measured; worst centre error {:.2} mm; {exact} of {} spacings within 50 µs of 33.333 ms ({:.3}..{:.3} ms)",
        targets.len(),
        truth.len(),
        worst * 1e3,
        spacing.len(),
        spacing[0],
        spacing[spacing.len() - 1]
    );
    // Perception takes the newest ready frame each 30 Hz release and skips one too old: on a
    // loaded machine (two cores, a trainer beside the tests) some go; most must be measured.
    assert!(
        targets.len() * 3 >= published * 2,
        "{} of {published}",
        targets.len()
    );
    // The intrinsics, the alignment (depth 15 mm beside colour, its own intrinsics) and the
    // 0.25 mm depth units all went through: a wrong one is centimetres off.
    assert!(worst < 0.005, "worst centre error {:.1} mm", worst * 1e3);
    // The mapping moves only when a faster frame comes (early on): most spacings are exact.
    assert!(
        exact * 10 >= spacing.len() * 8,
        "{exact} of {}",
        spacing.len()
    );
}

#[test]
fn a_real_camera_slot_is_refused_under_lockstep() {
    let dir = tempfile::tempdir().unwrap();
    for kind in ["realsense", "v4l2"] {
        let config = dir.path().join(format!("{kind}.toml"));
        std::fs::write(
            &config,
            format!("[graph.tasks.camera]\nkind = \"{kind}\"\n"),
        )
        .unwrap();
        lockstep_refuses(&config, kind);
    }
}

fn lockstep_refuses(config: &std::path::Path, kind: &str) {
    let out = doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--lockstep",
            "--duration",
            "1",
        ])
        .arg("--config")
        .arg(config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("delivers frames in real time"), "{err}");
    assert!(err.contains(&format!("kind = \"{kind}\"")), "{err}");
}

#[test]
fn a_realsense_recording_of_a_known_scene_puts_the_ball_where_it_was() {
    let _one_at_a_time = REALSENSE_PLAYBACK.lock().unwrap_or_else(|p| p.into_inner());
    let (bag, truth) = realsense_recording();
    let dir = tempfile::tempdir().unwrap();
    let recorded = dir.path().join("run.mcap");
    let said = play_into_fresh_instance(
        "rs",
        "8",
        &format!("realsense:{}", bag.display()),
        &recorded,
    );
    let count = |what: &str| -> usize {
        let at = said
            .find(what)
            .unwrap_or_else(|| panic!("{what} in {said}"))
            + what.len();
        said[at..]
            .split(|c: char| !c.is_ascii_digit())
            .find(|s| !s.is_empty())
            .unwrap()
            .parse()
            .unwrap()
    };
    let (published, lost) = (count("published "), count("lost by the camera "));
    // One frame per colour frame, each with the depth of its instant. Playing at the
    // recorded rate, the SDK drops a frame the driver was too busy to take (a loaded
    // machine): a gap after the first is counted as lost.
    assert_eq!(count("dropped "), 0, "{said}");
    // Every frame is accounted for; most arrive even with the rest of the suite beside it.
    assert!(
        published + lost <= truth.len() && published * 3 >= truth.len() * 2,
        "{said}"
    );

    check_against_truth(&recorded, truth, published);
}

#[test]
fn a_realsense_as_the_runs_own_camera_feeds_its_perception() {
    // `[graph.tasks.camera] kind = "realsense"`: the camera slot runs the driver on its own
    // schedule (each tick takes the newest frame, if a new one came) — here on a recording.
    let _one_at_a_time = REALSENSE_PLAYBACK.lock().unwrap_or_else(|p| p.into_inner());
    let (bag, truth) = realsense_recording();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("realsense.toml");
    std::fs::write(
        &config,
        format!(
            "[graph.tasks.camera]\nkind = \"realsense\"\n\n[realsense]\nrecording = {:?}\n",
            bag.display().to_string()
        ),
    )
    .unwrap();
    let recorded = dir.path().join("run.mcap");
    let out = doggy()
        .args(["start", "--backend", "mujoco", "--duration", "5"])
        .args(["--instance", &format!("rs-own-{}", std::process::id())])
        .arg("--config")
        .arg(&config)
        .arg("--record")
        .arg(&recorded)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let frames = doggy_record::read::Recording::open(&recorded)
        .unwrap()
        .counts()
        .unwrap()
        .get("/camera_frame")
        .copied()
        .unwrap_or(0) as usize;
    // The recording starts playing when the camera task is built, before the schedule runs.
    assert!(
        (60..=truth.len()).contains(&frames),
        "{frames} of the recording's {} frames sent, each once",
        truth.len()
    );
    check_against_truth(&recorded, truth, frames);
}
