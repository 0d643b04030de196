//! The real thing: the backend's Go2 + gripper + ball model through `SimCamera`.

mod common;

use common::*;
use doggy_hal::{CameraHal, RobotHal};
use doggy_mujoco::{MujocoBackend, MujocoConfig};
use doggy_mujoco_render::{CameraConfig, SimCamera};

const BALL_RADIUS: f64 = 0.02;

#[test]
fn go2_camera_sees_the_ball_where_projection_says() {
    let mut sim = MujocoBackend::open(&MujocoConfig::default(), 7).unwrap();
    let mut cam = SimCamera::for_backend(&sim, &CameraConfig::default(), 1).unwrap();
    // Let the robot settle a little so the snapshot is not the initial one.
    for _ in 0..50 {
        sim.apply(doggy_hal::Actuation::Torque(&[0.0; 12])).unwrap();
        sim.advance(2_000_000).unwrap();
    }
    let mut frame = new_frame();
    assert_eq!(cam.capture(&mut frame).unwrap(), None);
    let t = cam.last_snapshot_time().unwrap();
    assert!(
        (t - sim.sim_time()).abs() < 1e-9,
        "rendered {t}, sim at {}",
        sim.sim_time()
    );

    for path in [
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("doggy_go2_frame.png"),
        std::path::PathBuf::from("/tmp/doggy_frame.png"),
    ] {
        write_png(&path, &frame);
        println!("frame saved to {}", path.display());
    }

    let h = cam.header();
    assert_eq!(frame.header.fx, h.fx);
    let (pos, mat) = cam.renderer().camera_pose();
    let (ball, _) = sim.ball_state();
    let (u, v, z) = project(pos, mat, &h, ball);
    println!("ball at {ball:?} projects to ({u:.1}, {v:.1}), z {z:.3} m");
    assert!(
        u > 5.0 && u < 635.0 && v > 5.0 && v < 475.0,
        "ball off screen"
    );
    let (n, cu, cv) = green_centroid(&frame);
    assert!(n > 20, "only {n} green pixels");
    println!("green centroid ({cu:.1}, {cv:.1}) over {n} px");
    assert!((cu - u).abs() < 2.0 && (cv - v).abs() < 2.0);

    let dist =
        ((ball[0] - pos[0]).powi(2) + (ball[1] - pos[1]).powi(2) + (ball[2] - pos[2]).powi(2))
            .sqrt();
    let expect = (dist - BALL_RADIUS) * z / dist;
    let got = frame.depth[(v.round() as usize) * 640 + u.round() as usize] as f64 * 0.001;
    println!(
        "depth at ball centre {got:.4} m, expected {expect:.4} m, error {:.4} m",
        got - expect
    );
    assert!((got - expect).abs() < 0.01);
}

#[test]
fn latency_is_seeded_in_range_and_keeps_frame_order() {
    let sim = MujocoBackend::open(&MujocoConfig::default(), 7).unwrap();
    let cfg = CameraConfig {
        latency_jitter_s: 0.01,
        ..CameraConfig::default()
    };
    let frame_ns = 33_333_333u64;
    let ready = |seed: u64| -> Vec<u64> {
        let mut cam = SimCamera::for_backend(&sim, &cfg, seed).unwrap();
        (0..300)
            .map(|k| cam.modelled_ready_ns(k * frame_ns))
            .collect()
    };
    let (a, b, c) = (ready(42), ready(42), ready(43));
    assert_eq!(a, b);
    assert_ne!(a, c);
    // In order, and every latency within [min, max + jitter].
    assert!(a.windows(2).all(|w| w[1] >= w[0]), "frames never overtake");
    for (k, r) in a.iter().enumerate() {
        let l = r - k as u64 * frame_ns;
        assert!((30_000_000..=90_000_000).contains(&l), "frame {k}: {l} ns");
    }
    // One base latency per run: across runs (seeds) it spreads over the range.
    let bases: Vec<u64> = (0..200)
        .map(|s| {
            SimCamera::for_backend(&sim, &CameraConfig::default(), s)
                .unwrap()
                .latency_ns()
        })
        .collect();
    let mean = bases.iter().sum::<u64>() as f64 / bases.len() as f64;
    assert!((mean - 55e6).abs() < 4e6, "mean {mean}");
    assert!(bases.iter().all(|l| (30_000_000..=80_000_000).contains(l)));
}

#[test]
fn unknown_camera_override_is_rejected() {
    let sim = MujocoBackend::open(&MujocoConfig::default(), 7).unwrap();
    let cfg = CameraConfig {
        camera: Some("no_such_camera".into()),
        ..CameraConfig::default()
    };
    assert!(SimCamera::for_backend(&sim, &cfg, 1).is_err());
}
