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

/// An MJCF with the structure of MuJoCo Menagerie's `unitree_go2/go2.xml`: `meshdir`, nested
/// default classes with `childclass`, mesh visuals, motors listed in SDK order, an `imu` site,
/// no floor, no sensors, and a `home` keyframe sized for the robot alone.
fn menagerie_like_go2() -> String {
    let mut legs = String::new();
    for (leg, x, y, thigh_class) in [
        ("FL", 0.1934, 0.0465, "front_hip"),
        ("FR", 0.1934, -0.0465, "front_hip"),
        ("RL", -0.1934, 0.0465, "back_hip"),
        ("RR", -0.1934, -0.0465, "back_hip"),
    ] {
        let side = if y > 0.0 { 1.0 } else { -1.0 };
        legs.push_str(&format!(
            r#"
      <body name="{leg}_hip" pos="{x} {y} 0">
        <inertial pos="0 0 0" mass="0.678" diaginertia="8.8e-4 6.0e-4 4.8e-4"/>
        <joint name="{leg}_hip_joint" class="abduction"/>
        <geom class="visual" mesh="part"/>
        <body name="{leg}_thigh" pos="0 {t} 0">
          <inertial pos="-0.0037 {ty} -0.033" mass="1.152" diaginertia="5.9e-3 5.8e-3 8.8e-4"/>
          <joint name="{leg}_thigh_joint" class="{thigh_class}"/>
          <geom class="collision" size="0.1065 0.01225 0.017" pos="0 0 -0.1065" quat="0.707107 0 0.707107 0" type="box"/>
          <body name="{leg}_calf" pos="0 0 -0.213">
            <inertial pos="0.006 0 -0.141" mass="0.241" diaginertia="1.49e-3 1.46e-3 5.3e-5"/>
            <joint name="{leg}_calf_joint" class="knee"/>
            <geom class="collision" size="0.012 0.06" pos="0.008 0 -0.06" quat="0.994493 0 -0.104807 0" type="cylinder"/>
            <geom name="{leg}" class="foot" pos="-0.002 0 -0.213"/>
          </body>
        </body>
      </body>"#,
            t = 0.0955 * side,
            ty = -0.022 * side,
        ));
    }
    let mut motors = String::new();
    for leg in ["FR", "FL", "RR", "RL"] {
        motors.push_str(&format!(
            r#"
    <motor class="abduction" name="{leg}_hip" joint="{leg}_hip_joint"/>
    <motor class="hip" name="{leg}_thigh" joint="{leg}_thigh_joint"/>
    <motor class="knee" name="{leg}_calf" joint="{leg}_calf_joint"/>"#
        ));
    }
    format!(
        r#"<mujoco model="go2">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>
  <option cone="elliptic" impratio="100"/>
  <default>
    <default class="go2">
      <geom friction="0.4" margin="0.001" condim="1"/>
      <joint axis="0 1 0" damping="0.1" armature="0.01" frictionloss="0.2"/>
      <motor ctrlrange="-23.7 23.7"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-1.0472 1.0472"/>
      </default>
      <default class="hip">
        <default class="front_hip">
          <joint range="-1.5708 3.4907"/>
        </default>
        <default class="back_hip">
          <joint range="-0.5236 4.5379"/>
        </default>
      </default>
      <default class="knee">
        <joint range="-2.7227 -0.83776"/>
        <motor ctrlrange="-45.43 45.43"/>
      </default>
      <default class="visual">
        <geom type="mesh" contype="0" conaffinity="0" group="2"/>
      </default>
      <default class="collision">
        <geom group="3"/>
        <default class="foot">
          <geom size="0.022" pos="-0.002 0 -0.213" priority="1" condim="6" friction="0.4 0.02 0.01"/>
        </default>
      </default>
    </default>
  </default>
  <asset>
    <mesh name="part" file="part.stl"/>
  </asset>
  <worldbody>
    <body name="base" pos="0 0 0.445" childclass="go2">
      <inertial pos="0.021112 0 -0.005366" quat="-0.000543471 0.713435 -0.00173769 0.700719" mass="6.921" diaginertia="0.107027 0.0980771 0.0244531"/>
      <freejoint/>
      <geom class="visual" mesh="part"/>
      <geom size="0.1881 0.04675 0.057" type="box" class="collision"/>
      <site name="imu" pos="-0.02557 0 0.04232"/>{legs}
    </body>
  </worldbody>
  <actuator>{motors}
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 0.27 1 0 0 0 0 0.9 -1.8 0 0.9 -1.8 0 0.9 -1.8 0 0.9 -1.8"
      ctrl="0 0.9 -1.8 0 0.9 -1.8 0 0.9 -1.8 0 0.9 -1.8"/>
  </keyframe>
</mujoco>
"#
    )
}

#[test]
fn a_menagerie_structured_go2_loads_with_its_keyframe_and_meshes() {
    let dir = tempfile::tempdir().expect("tmp");
    std::fs::create_dir_all(dir.path().join("assets")).expect("assets");
    std::fs::write(dir.path().join("assets/part.stl"), common::tetra_stl()).expect("mesh");
    let path = dir.path().join("go2.xml");
    std::fs::write(&path, menagerie_like_go2()).expect("model");
    let cfg = MujocoConfig {
        mjcf: Some(path.clone()),
        ..MujocoConfig::default()
    };
    let mut sim = MujocoBackend::open(&cfg, 0).expect("Menagerie-structured go2.xml loads");
    let added = sim.additions().describe();
    assert!(
        added.contains("ball") && added.contains("floor") && added.contains("1 keyframe"),
        "the note names what was added: {added}"
    );
    assert!(
        !sim.additions().imu_site,
        "the model's own imu site is used"
    );
    // It stands on the added floor with the motors mapped by name (listed in SDK order).
    let mut t = doggy_contract::JointTargets::default();
    for i in 0..NUM_JOINTS {
        t.q[i] = doggy_mujoco::DEFAULT_STAND_POSE[i] as f32;
        t.kp[i] = 35.0;
        t.kd[i] = 0.6;
    }
    let mut s = LowState::default();
    for _ in 0..1000 {
        sim.apply(Actuation::PdSetpoints(&t)).expect("apply");
        sim.advance(TICK_NS).expect("advance");
    }
    sim.read_state(&mut s).expect("state");
    let (p, _) = sim.base_pose();
    assert!(p[2] > 0.2, "standing: base at {} m", p[2]);
    for i in 0..NUM_JOINTS {
        assert!(
            (s.q[i] - t.q[i]).abs() < 0.25,
            "{} at {}",
            JOINT_NAMES[i],
            s.q[i]
        );
    }
    // A mesh file that is not there is named in the error.
    std::fs::remove_file(dir.path().join("assets/part.stl")).expect("rm");
    let err = MujocoBackend::open(&cfg, 0)
        .expect_err("missing mesh")
        .to_string();
    assert!(err.contains("part.stl"), "{err}");
}

#[test]
fn a_model_without_the_robots_joints_names_what_is_missing() {
    let dir = tempfile::tempdir().expect("tmp");
    std::fs::create_dir_all(dir.path().join("assets")).expect("assets");
    std::fs::write(dir.path().join("assets/part.stl"), common::tetra_stl()).expect("mesh");
    let path = dir.path().join("go2.xml");
    let text = menagerie_like_go2().replace("RR_calf_joint", "RR_knee");
    std::fs::write(&path, text).expect("model");
    let cfg = MujocoConfig {
        mjcf: Some(path),
        ..MujocoConfig::default()
    };
    let err = MujocoBackend::open(&cfg, 0)
        .expect_err("unmappable")
        .to_string();
    assert!(
        err.contains("joint 'RR_calf_joint' (contract RR_calf)"),
        "the error names the missing joint: {err}"
    );
}
