//! A user's own Go2 MJCF with other names and SDK-ordered actuators is mapped by name.
#![allow(clippy::needless_range_loop)] // index-parallel joint arrays read clearer
mod common;

use std::collections::BTreeMap;
use std::path::PathBuf;

use common::*;
use doggy_contract::{joint_index, LowState, JOINT_NAMES, NUM_JOINTS};
use doggy_hal::{Actuation, RobotHal};
use doggy_mujoco::{MujocoBackend, MujocoConfig, NameMap, TorqueVia};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/models")
        .join(name)
}

fn user_names() -> NameMap {
    let mut joints = BTreeMap::new();
    for c in JOINT_NAMES {
        let (leg, part) = c.split_once('_').expect("leg_part");
        let part = match part {
            "hip" => "abduct",
            "thigh" => "hip",
            _ => "knee",
        };
        joints.insert(c.to_string(), format!("{}_{}", leg.to_lowercase(), part));
    }
    NameMap {
        joints,
        base_body: "torso".into(),
        floor_geom: "ground".into(),
        ..NameMap::default()
    }
}

fn user_cfg(file: &str, via: TorqueVia) -> MujocoConfig {
    MujocoConfig {
        mjcf: Some(fixture(file)),
        names: user_names(),
        torque_via: via,
        initial_base_height_m: 1.5, // in the air: only the driven joint may move
        ..MujocoConfig::default()
    }
}

/// Drive only contract joint `c` and return how far every model joint moved.
fn moved_by(sim: &mut MujocoBackend, c: &str) -> [f64; NUM_JOINTS] {
    let before = sim.joint_positions();
    let mut tau = [0.0f32; NUM_JOINTS];
    tau[joint_index(c).expect("contract joint")] = -3.0;
    for _ in 0..40 {
        sim.apply(Actuation::Torque(&tau)).expect("apply");
        sim.advance(TICK_NS).expect("advance");
    }
    let after = sim.joint_positions();
    std::array::from_fn(|i| (after[i] - before[i]).abs())
}

fn check_mapping(file: &str, via: TorqueVia) {
    // The fixture has the built-in model's bodies and joint dynamics, so in the air a torque
    // on contract joint c must move the joints exactly as it does in the built-in model.
    let builtin_cfg = MujocoConfig {
        initial_base_height_m: 1.5,
        ..MujocoConfig::default()
    };
    for c in ["FR_calf", "FL_hip", "RR_thigh", "RL_calf"] {
        let mut sim = MujocoBackend::open(&user_cfg(file, via), 0).expect("open user model");
        let moved = moved_by(&mut sim, c);
        let mut reference = MujocoBackend::open(&builtin_cfg, 0).expect("open built-in");
        let expected = moved_by(&mut reference, c);
        let i = joint_index(c).unwrap();
        assert!(
            moved[i] > 0.05,
            "{file}: torque on {c} moved it only {:.4} rad",
            moved[i]
        );
        let biggest = (0..NUM_JOINTS)
            .max_by(|a, b| moved[*a].total_cmp(&moved[*b]))
            .unwrap();
        assert_eq!(
            biggest, i,
            "{file}: torque on {c} moved {} most",
            JOINT_NAMES[biggest]
        );
        for k in 0..NUM_JOINTS {
            assert!(
                (moved[k] - expected[k]).abs() < 1e-3 + 0.02 * expected[k],
                "{file}: torque on {c}: {} moved {:.4}, built-in {:.4}",
                JOINT_NAMES[k],
                moved[k],
                expected[k]
            );
        }
        // read_state reports the same joint, by name, in contract order.
        let mut s = LowState::default();
        sim.read_state(&mut s).expect("read");
        let model = sim.model();
        let own = user_names().joint(c);
        let j = model.joint_id(&own).expect("user joint");
        let adr = model.jnt_qposadr()[j] as usize;
        assert!(
            (f64::from(s.q[i]) - sim.data().qpos()[adr]).abs() < 1e-6,
            "{c} ↔ {own}"
        );
    }
}

#[test]
fn user_model_with_sdk_ordered_motors_maps_by_name() {
    let sim = MujocoBackend::open(&user_cfg("user_go2_motors.xml", TorqueVia::Actuators), 0)
        .expect("open");
    let added = sim.additions().describe();
    for what in ["ball", "mouth", "camera", "IMU site"] {
        assert!(added.contains(what), "should have added {what}: {added}");
    }
    assert!(!sim.additions().floor, "the user's floor is kept");
    assert!(sim.model().camera_id(sim.camera_name()).is_some());
    check_mapping("user_go2_motors.xml", TorqueVia::Actuators);
}

#[test]
fn user_model_torques_via_qfrc_applied() {
    check_mapping("user_go2_motors.xml", TorqueVia::QfrcApplied);
}

#[test]
fn user_model_with_position_servos_is_driven_through_qfrc_applied() {
    // Auto: position actuators are not motors → qfrc_applied, servos neutralised.
    check_mapping("user_go2_servos.xml", TorqueVia::Auto);
    let err = MujocoBackend::open(&user_cfg("user_go2_servos.xml", TorqueVia::Actuators), 0)
        .expect_err("no motors");
    assert!(err.to_string().contains("no motor actuator"), "{err}");
}

#[test]
fn user_model_stands_and_catches() {
    let mut cfg = user_cfg("user_go2_motors.xml", TorqueVia::Auto);
    cfg.initial_base_height_m = 0.34;
    let mut sim = MujocoBackend::open(&cfg, 0).expect("open");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 1500);
    let (p, _) = sim.base_pose();
    assert!(
        (0.27..=0.32).contains(&p[2]),
        "user model height {:.3}",
        p[2]
    );
    sim.place_ball_at_mouth().expect("place");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 200);
    assert!(sim.caught());
    let mut s = LowState::default();
    sim.read_state(&mut s).expect("read");
    assert!(
        (s.imu.accel[2] - 9.81).abs() < 1.0,
        "injected accelerometer: {:?}",
        s.imu.accel
    );
    assert!(
        s.foot_force.iter().all(|f| *f > 5.0),
        "feet found via calf bodies: {:?}",
        s.foot_force
    );
}

#[test]
fn completed_user_model_still_resolves_relative_includes() {
    // The completed MJCF is compiled as a virtual file in the user file's directory, so the
    // user's relative <include>/asset paths keep working.
    let dir = std::env::temp_dir().join(format!("doggy-mujoco-inc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let text = std::fs::read_to_string(fixture("user_go2_motors.xml")).expect("fixture");
    let text = text.replacen(
        "<worldbody>",
        "<include file=\"parts/extra.xml\"/>\n  <worldbody>",
        1,
    );
    std::fs::write(dir.join("robot.xml"), text).expect("write");
    std::fs::create_dir_all(dir.join("parts")).expect("parts");
    std::fs::write(
        dir.join("parts/extra.xml"),
        "<mujoco><worldbody><site name=\"from_include\" pos=\"1 1 0\"/></worldbody></mujoco>",
    )
    .expect("write");
    let mut cfg = user_cfg("user_go2_motors.xml", TorqueVia::Auto);
    cfg.mjcf = Some(dir.join("robot.xml"));
    let sim = MujocoBackend::open(&cfg, 0).expect("open with include");
    assert!(!sim.additions().is_empty());
    assert!(sim.model().site_id("from_include").is_some());
}
