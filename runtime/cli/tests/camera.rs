//! `doggy-rt camera`: a recording's whole RGB-D frames played into another running instance
//! feed its perception through the real pipeline and give the recorded run's detections; a
//! RealSense that is not there is one line and a failure.

use std::collections::BTreeMap;
use std::time::Duration;

use doggy_contract::Target;

mod support;

use support::doggy;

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
    let b = format!("cam-b-{}", std::process::id());
    let replayed = dir.path().join("replayed.mcap");
    let mut run = doggy()
        .args([
            "start",
            "--backend",
            "mujoco",
            "--no-camera",
            "--duration",
            "9",
        ])
        .args(["--instance", &b, "--record"])
        .arg(&replayed)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    support::wait_until_up(&b, Duration::from_secs(20));
    let played = doggy()
        .args(["camera", "--instance", &b, "--source"])
        .arg(format!("mcap:{}", original.display()))
        .output()
        .unwrap();
    assert!(
        played.status.success(),
        "{}",
        String::from_utf8_lossy(&played.stderr)
    );
    let said = String::from_utf8_lossy(&played.stdout);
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
    assert!(run.wait().unwrap().success());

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
