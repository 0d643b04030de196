//! Catch physics (paper Eq. 3), the ball's return "string" and the scenarios.
#![allow(clippy::needless_range_loop)] // index-parallel joint arrays read clearer
mod common;

use common::*;
use doggy_contract::GroundTruth;
use doggy_hal::RobotHal;
use doggy_mujoco::{MujocoBackend, MujocoConfig, MujocoError};

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn standing() -> MujocoBackend {
    let mut sim = MujocoBackend::open(&MujocoConfig::default(), 3).expect("open");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 500);
    sim
}

#[test]
fn ball_at_mouth_is_held_while_the_robot_moves() {
    let mut sim = standing();
    sim.place_ball_at_mouth().expect("place");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 50);
    assert!(sim.caught(), "ball at the mouth centre is caught");
    // Pitch the body by crouching the front legs and extending the rear ones, then back,
    // while pushing the base sideways: the ball must stay in the mouth.
    let mut t = stand_targets(35.0, 0.6);
    let mut max_d: f64 = 0.0;
    sim.set_base_push([0.0, 20.0, 0.0]).expect("push");
    for k in 0..1500 {
        let phase = (k as f32) * 0.002 * std::f32::consts::TAU; // 1 Hz
        for leg in 0..2 {
            t.q[3 * leg + 1] = 0.8 + 0.3 * phase.sin();
            t.q[3 * leg + 2] = -1.5 - 0.4 * phase.sin();
        }
        if k == 500 {
            sim.set_base_push([0.0; 3]).expect("push");
        }
        run_pd(&mut sim, &t, 1);
        max_d = max_d.max(dist(sim.ball_state().0, sim.mouth_pos()));
        assert!(
            sim.caught(),
            "dropped the ball at step {k}, distance {:.3}",
            max_d
        );
    }
    let (_, q) = sim.base_pose();
    let (pitch, _) = pitch_roll(q);
    eprintln!(
        "max ball-mouth distance while moving: {max_d:.4} m, final pitch {:.1} deg",
        pitch.to_degrees()
    );
    assert!(max_d < 0.04, "ball wandered {max_d:.3} m from the mouth");
    let mut gt = GroundTruth::default();
    assert!(sim.ground_truth(&mut gt));
    assert_eq!(gt.caught, 1);
    let n = gt.ball_in_gripper.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!(n < 0.04, "ball in gripper frame {:?}", gt.ball_in_gripper);
}

#[test]
fn ball_in_gripper_frame_points_forward() {
    let mut sim = standing();
    let m = sim.mouth_pos();
    sim.set_ball_state([m[0] + 0.3, m[1] + 0.1, m[2] + 0.05], [0.0; 3])
        .expect("set");
    let mut gt = GroundTruth::default();
    sim.ground_truth(&mut gt);
    let b = gt.ball_in_gripper;
    assert!(
        (b[0] - 0.3).abs() < 0.02 && (b[1] - 0.1).abs() < 0.02 && (b[2] - 0.05).abs() < 0.02,
        "{b:?}"
    );
    assert_eq!(gt.caught, 0);
}

#[test]
fn ball_outside_grasp_radius_is_not_caught_inside_is() {
    // No string force: the ball floats (gravity compensated) where it is put.
    let mut cfg = MujocoConfig::default();
    cfg.catch.return_kp = 0.0;
    let mut sim = MujocoBackend::open(&cfg, 3).expect("open");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 500);
    let m = sim.mouth_pos();
    // 5 cm in front of the mouth centre: outside D_grasp (4 cm), clear of the gripper.
    sim.set_ball_state([m[0] + 0.05, m[1], m[2]], [0.0; 3])
        .expect("set");
    for _ in 0..500 {
        run_pd(&mut sim, &stand_targets(35.0, 0.6), 1);
        assert!(
            !sim.caught(),
            "caught from {:.3} m",
            dist(sim.ball_state().0, sim.mouth_pos())
        );
    }
    assert!(dist(sim.ball_state().0, sim.mouth_pos()) > 0.04);
    // 3.5 cm: inside D_grasp, pulled in and held.
    let m = sim.mouth_pos();
    sim.set_ball_state([m[0] + 0.035, m[1], m[2]], [0.0; 3])
        .expect("set");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 500);
    assert!(sim.caught());
    assert!(dist(sim.ball_state().0, sim.mouth_pos()) < 0.01);
}

#[test]
fn knocked_ball_returns_to_its_anchor() {
    let mut sim = standing();
    let a = sim.anchor();
    let (p0, _) = sim.ball_state();
    assert!(dist(p0, a) < 1e-3, "hanging ball starts at its anchor");
    sim.set_ball_state(a, [1.5, 2.0, 0.5]).expect("knock");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 100);
    let away = dist(sim.ball_state().0, a);
    assert!(away > 0.1, "the knock moved the ball ({away:.3} m)");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 5000);
    let (p, v) = sim.ball_state();
    let back = dist(p, a);
    let speed = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(
        back < 0.02 && speed < 0.05,
        "ball {back:.3} m from anchor, speed {speed:.3}"
    );
}

#[test]
fn hanging_ball_hangs_still() {
    let mut sim = standing();
    let a = sim.anchor();
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 1000);
    assert!(dist(sim.ball_state().0, a) < 0.005);
}

fn swing_run(seed: u64, ticks: usize) -> Vec<f64> {
    let cfg = MujocoConfig {
        scenario: "swing".into(),
        ..MujocoConfig::default()
    };
    let mut sim = MujocoBackend::open(&cfg, seed).expect("open");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), ticks);
    sim.data().qpos().to_vec()
}

#[test]
fn same_seed_same_run_different_seed_differs() {
    let a = swing_run(11, 1000);
    let b = swing_run(11, 1000);
    let c = swing_run(12, 1000);
    assert_eq!(a, b, "same seed must give bit-identical qpos");
    assert_ne!(a, c, "different seeds must give different swings");
}

#[test]
fn swing_ball_moves_fast_with_direction_changes() {
    let cfg = MujocoConfig {
        scenario: "swing".into(),
        ..MujocoConfig::default()
    };
    let mut sim = MujocoBackend::open(&cfg, 5).expect("open");
    let mut max_anchor_v: f64 = 0.0;
    let mut prev = sim.anchor();
    for _ in 0..2500 {
        run_pd(&mut sim, &stand_targets(35.0, 0.6), 1);
        let a = sim.anchor();
        max_anchor_v = max_anchor_v.max(dist(a, prev) / 0.002);
        prev = a;
    }
    assert!(
        max_anchor_v > 1.5 && max_anchor_v <= 3.0 + 1e-6,
        "anchor speed {max_anchor_v}"
    );
    let (_, v) = sim.ball_state();
    assert!(v.iter().all(|x| x.is_finite()));
}

#[test]
fn configured_scenarios_and_unknown_names() {
    let cfg: MujocoConfig = toml::from_str(
        r#"
        scenario = "high"
        [scenarios.high]
        kind = "hanging"
        height_m = 0.8
        distance_m = 0.5
        "#,
    )
    .expect("toml");
    let sim = MujocoBackend::open(&cfg, 0).expect("open");
    let a = sim.anchor();
    assert!((a[2] - 0.8).abs() < 1e-9 && (a[0] - 0.5).abs() < 1e-9);
    let bad = MujocoConfig {
        scenario: "nope".into(),
        ..MujocoConfig::default()
    };
    match MujocoBackend::open(&bad, 0) {
        Err(e @ MujocoError::UnknownScenario { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("hanging") && msg.contains("swing") && msg.contains("nope"),
                "{msg}"
            );
        }
        other => panic!("expected UnknownScenario, got {other:?}"),
    }
    let unknown_key = toml::from_str::<MujocoConfig>("torque_cap = 3.0");
    assert!(unknown_key.is_err(), "unknown keys are rejected");
}

#[test]
fn fast_ball_flying_into_the_mouth_is_caught_and_kept() {
    let mut sim = standing();
    let m = sim.mouth_pos();
    // Thrown straight into the opening at 3 m/s from 15 cm in front of the mouth.
    sim.set_ball_state([m[0] + 0.15, m[1], m[2]], [-3.0, 0.0, 0.0])
        .expect("throw");
    let mut caught_at = None;
    for k in 0..1000 {
        run_pd(&mut sim, &stand_targets(35.0, 0.6), 1);
        if sim.caught() && caught_at.is_none() {
            caught_at = Some(k);
        }
        if caught_at.is_some() {
            assert!(sim.caught(), "ball escaped at tick {k}");
        }
    }
    assert!(caught_at.is_some(), "never caught");
    let d = dist(sim.ball_state().0, sim.mouth_pos());
    assert!(d < 0.01, "held ball settles at the mouth centre ({d:.3} m)");
}

#[test]
fn the_fast_physics_profile_is_legged_rls_contacts_and_accurate_is_the_file() {
    use doggy_mujoco::PhysicsProfile;
    let accurate = MujocoBackend::open(&MujocoConfig::default(), 1).expect("accurate");
    let m = accurate.model();
    assert!(m.cone_is_elliptic() && m.impratio() == 100.0);
    assert_eq!(
        m.geom_condim().iter().max(),
        Some(&6),
        "condim-6 feet as written"
    );
    assert_eq!(m.timestep(), 0.002);
    let cfg: MujocoConfig = toml::from_str("physics = \"fast\"\ntimestep_s = 0.004").expect("toml");
    assert_eq!(cfg.physics, PhysicsProfile::Fast);
    let fast = MujocoBackend::open(&cfg, 1).expect("fast");
    let f = fast.model();
    assert!(!f.cone_is_elliptic());
    assert_eq!(f.impratio(), 1.0);
    assert!(f.geom_condim().iter().all(|&c| c <= 3));
    assert_eq!(f.timestep(), 0.004);
    // The built-in model kept per process is not changed by a fast backend.
    let again = MujocoBackend::open(&MujocoConfig::default(), 1).expect("accurate again");
    assert!(again.model().cone_is_elliptic());
    let bad: Result<MujocoConfig, _> = toml::from_str("physics = \"quick\"");
    assert!(bad.unwrap_err().to_string().contains("quick"));
    let too_long = MujocoConfig {
        timestep_s: Some(0.05),
        ..MujocoConfig::default()
    };
    let err = MujocoBackend::open(&too_long, 1).expect_err("50 ms step");
    assert!(err.to_string().contains("timestep_s"), "{err}");
}
