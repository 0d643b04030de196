//! `doggy-rt calibrate-camera` end to end: a recorded run whose perception was configured
//! with the wrong camera pose gives, from the ball's detections at known mouth-frame points,
//! the model's true pose; a degenerate point set is refused with one line.

use doggy_contract::{GroundTruth, Target};

mod support;

use support::doggy;

#[test]
fn calibrate_camera_recovers_the_true_pose_from_a_recording_made_with_a_wrong_one() {
    let dir = tempfile::tempdir().unwrap();
    let wrong = dir.path().join("wrong.toml");
    std::fs::write(
        &wrong,
        "[perception.camera_to_gripper]\ntranslation_m = [-0.37, 0.015, 0.13]\nrpy_deg = [2.0, 11.0, -3.0]\n",
    )
    .unwrap();
    let mcap = dir.path().join("run.mcap");
    let inst = format!("calib-{}", std::process::id());
    support::lockstep(
        &inst,
        "8",
        &[
            "--scenario",
            "swing",
            "--seed",
            "5",
            "--config",
            wrong.to_str().unwrap(),
            "--record",
            mcap.to_str().unwrap(),
        ],
    );

    // The known points: where the simulator had the ball (mouth frame) when the camera
    // captured a frame in which it was detected, one frame every ~0.3 s after settling.
    let rec = doggy_record::read::Recording::open(&mcap).unwrap();
    let targets: Vec<Target> = rec.messages("/target").unwrap();
    let truth: Vec<GroundTruth> = rec.messages("/ground_truth").unwrap();
    let t0 = targets
        .iter()
        .map(|t| t.capture_ns)
        .filter(|&t| t > 0)
        .min()
        .unwrap();
    let mut points = String::new();
    let mut last_s = f64::NEG_INFINITY;
    let mut n = 0;
    for t in targets.iter().filter(|t| t.detected == 1) {
        let s = (t.capture_ns - t0) as f64 * 1e-9;
        if s < 2.5 || s - last_s < 0.3 {
            continue;
        }
        let g = truth
            .iter()
            .min_by_key(|g| g.stamp_ns.abs_diff(t.capture_ns))
            .unwrap();
        assert!(g.stamp_ns.abs_diff(t.capture_ns) <= 1_000_000);
        let m = g.ball_in_gripper;
        points += &format!(
            "[[point]]\nmouth_m = [{}, {}, {}]\nfrom_s = {}\nto_s = {}\n",
            m[0],
            m[1],
            m[2],
            s - 1e-4,
            s + 1e-4
        );
        last_s = s;
        n += 1;
    }
    assert!(n >= 8, "only {n} detected frames to calibrate on");
    let points_path = dir.path().join("points.toml");
    std::fs::write(&points_path, points).unwrap();
    let block_path = dir.path().join("camera.toml");
    let out = doggy()
        .arg("calibrate-camera")
        .arg("--points")
        .arg(&points_path)
        .arg("--recording")
        .arg(&mcap)
        .arg("--config")
        .arg(&wrong)
        .arg("--out")
        .arg(&block_path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{text}");
    assert_eq!(
        text.matches("residual").count(),
        n + 2,
        "one line per point, then the RMS"
    );

    // The written block is a config that puts the camera where the model has it.
    let block: toml::Table =
        toml::from_str(&std::fs::read_to_string(&block_path).unwrap()).unwrap();
    let got: doggy_perception::config::CameraToGripper = block["perception"]["camera_to_gripper"]
        .clone()
        .try_into()
        .unwrap();
    let got = got.transform().unwrap();
    let truth = doggy_perception::PerceptionConfig::default()
        .camera_to_gripper
        .transform()
        .unwrap();
    let dt: f64 = (0..3)
        .map(|i| (got.translation[i] - truth.translation[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    let da = doggy_perception::calibrate::angle_between_deg(&got.rotation, &truth.rotation);
    println!(
        "recovered pose: {:.1} mm, {da:.2}° from the model's",
        dt * 1e3
    );
    assert!(dt < 0.01, "translation off by {:.1} mm", dt * 1e3);
    assert!(da < 1.0, "rotation off by {da:.2}°");
}

#[test]
fn a_degenerate_point_set_is_refused_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let points = dir.path().join("line.toml");
    let mut text = String::new();
    for x in [0.5, 1.0, 1.5, 2.0] {
        text += &format!(
            "[[point]]\nmouth_m = [{x}, 0.0, 0.0]\ncamera_m = [0.0, 0.1, {}]\n",
            x + 0.4
        );
    }
    std::fs::write(&points, text).unwrap();
    let out = doggy()
        .arg("calibrate-camera")
        .arg("--points")
        .arg(&points)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("one line"), "{err}");

    std::fs::write(
        &points,
        "[[point]]\nmouth_m = [1.0, 0.0, 0.0]\ncamera_m = [0.0, 0.0, 1.0]\n",
    )
    .unwrap();
    let out = doggy()
        .arg("calibrate-camera")
        .arg("--points")
        .arg(&points)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("needs at least 4"), "{err}");
}
