//! `[camera]` configuration parsing and validation (no rendering).

use doggy_contract::CameraHeader;
use doggy_mujoco_render::{linearize_depth, CameraConfig};

#[test]
fn defaults_and_toml() {
    let d = CameraConfig::default();
    assert_eq!(
        (d.width, d.height, d.latency_min_s, d.latency_max_s),
        (640, 480, 0.03, 0.08)
    );
    d.validate().unwrap();
    let c: CameraConfig =
        toml::from_str("latency_min_s = 0.0\nlatency_max_s = 0.0\ncamera = \"cam2\"").unwrap();
    assert_eq!(c.camera.as_deref(), Some("cam2"));
    c.validate().unwrap();
    assert!(
        toml::from_str::<CameraConfig>("fps = 30").is_err(),
        "unknown keys are rejected"
    );
}

#[test]
fn invalid_values_are_rejected() {
    for bad in [
        CameraConfig {
            width: 320,
            ..Default::default()
        },
        CameraConfig {
            height: 240,
            ..Default::default()
        },
        CameraConfig {
            latency_min_s: 0.1,
            latency_max_s: 0.05,
            ..Default::default()
        },
        CameraConfig {
            latency_min_s: -0.1,
            ..Default::default()
        },
        CameraConfig {
            latency_max_s: f64::NAN,
            ..Default::default()
        },
        CameraConfig {
            max_depth_m: 0.0,
            ..Default::default()
        },
        CameraConfig {
            max_depth_m: 70.0,
            ..Default::default()
        },
        CameraConfig {
            camera: Some(String::new()),
            ..Default::default()
        },
    ] {
        assert!(bad.validate().is_err(), "{bad:?} accepted");
    }
}

#[test]
fn intrinsics_follow_fovy() {
    let h = CameraHeader::pinhole(640, 480, 90.0);
    assert!((h.fy - 240.0).abs() < 1e-3 && h.fx == h.fy);
    assert_eq!((h.cx, h.cy, h.depth_scale), (319.5, 239.5, 0.001));
}

#[test]
fn depth_linearisation_end_points() {
    assert!((linearize_depth(0.0, 0.1, 50.0) - 0.1).abs() < 1e-9);
    assert!((linearize_depth(1.0, 0.1, 50.0) - 50.0).abs() < 1e-3);
}
