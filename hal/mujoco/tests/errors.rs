//! Broken or incomplete models give one clear Rust error — no panic, no stdin prompt.
#![allow(clippy::needless_range_loop)] // index-parallel joint arrays read clearer
use std::collections::BTreeMap;
use std::io::Write;

use doggy_contract::LowState;
use doggy_hal::{Actuation, HalError, RobotHal};
use doggy_mujoco::{Model, MujocoBackend, MujocoConfig, MujocoError, NameMap};

fn temp_file(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("doggy-mujoco-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let p = dir.join(name);
    std::fs::File::create(&p)
        .and_then(|mut f| f.write_all(text.as_bytes()))
        .expect("write");
    p
}

#[test]
fn init_is_idempotent_and_checks_the_version() {
    doggy_mujoco::init().expect("libmujoco 2.2.2");
    doggy_mujoco::init().expect("second init");
}

#[test]
fn broken_mjcf_string_gives_mujocos_message() {
    let err = Model::from_xml_string("<mujoco><worldbody><bod></worldbody></mujoco>", None)
        .expect_err("broken XML");
    let msg = err.to_string();
    assert!(msg.contains("XML") && msg.contains("bod"), "{msg}");
}

#[test]
fn broken_mjcf_compile_error_gives_mujocos_message() {
    // Compiles as XML, fails in the compiler (mju_error path inside MuJoCo).
    let xml = "<mujoco><worldbody><body><joint/></body></worldbody></mujoco>";
    let err = Model::from_xml_string(xml, None).expect_err("massless moving body");
    assert!(
        err.to_string()
            .contains("mass and inertia of moving bodies"),
        "{err}"
    );
}

#[test]
fn missing_mjcf_path_is_a_clear_error() {
    let cfg = MujocoConfig {
        mjcf: Some("/nonexistent/go2.xml".into()),
        ..MujocoConfig::default()
    };
    let err = MujocoBackend::open(&cfg, 0).expect_err("missing file");
    assert!(matches!(err, MujocoError::Load(_)));
    assert!(err.to_string().contains("/nonexistent/go2.xml"), "{err}");
}

#[test]
fn broken_mjcf_file_is_a_clear_error() {
    let p = temp_file(
        "broken.xml",
        "<mujoco><worldbody><geom type='sphere' size='-1'/></worldbody></mujoco>",
    );
    let cfg = MujocoConfig {
        mjcf: Some(p),
        ..MujocoConfig::default()
    };
    let err = MujocoBackend::open(&cfg, 0).expect_err("broken file");
    assert!(err.to_string().contains("sizes must be positive"), "{err}");
}

#[test]
fn model_without_the_named_joints_lists_everything_missing() {
    let p = temp_file(
        "one_leg.xml",
        r#"<mujoco><worldbody><body name="base" pos="0 0 1"><freejoint/><geom size="0.1" mass="5"/>
        <body name="l"><joint name="FL_hip_joint" axis="1 0 0"/><geom size="0.05" mass="1"/></body>
        </body></worldbody></mujoco>"#,
    );
    let cfg = MujocoConfig {
        mjcf: Some(p),
        ..MujocoConfig::default()
    };
    let err = MujocoBackend::open(&cfg, 0).expect_err("missing joints");
    let msg = err.to_string();
    match &err {
        MujocoError::MissingNames { missing, .. } => assert_eq!(missing.len(), 11, "{msg}"),
        other => panic!("expected MissingNames, got {other:?}"),
    }
    assert!(
        msg.contains("FR_calf_joint")
            && msg.contains("RR_hip_joint")
            && !msg.contains("FL_hip_joint"),
        "{msg}"
    );
}

#[test]
fn model_without_free_base_is_reported() {
    let cfg = MujocoConfig {
        names: NameMap {
            base_body: "FL_hip".into(),
            ..NameMap::default()
        },
        ..MujocoConfig::default()
    };
    let err = MujocoBackend::open(&cfg, 0).expect_err("no free joint on FL_hip");
    assert!(
        err.to_string().contains("free joint on body 'FL_hip'"),
        "{err}"
    );
}

#[test]
fn bad_config_values_are_rejected() {
    let cfg = MujocoConfig {
        torque_cap_nm: f64::NAN,
        ..MujocoConfig::default()
    };
    assert!(matches!(
        MujocoBackend::open(&cfg, 0),
        Err(MujocoError::Config(_))
    ));
    let mut joints = BTreeMap::new();
    joints.insert("FL_knee".to_string(), "x".to_string());
    let cfg = MujocoConfig {
        names: NameMap {
            joints,
            ..NameMap::default()
        },
        ..MujocoConfig::default()
    };
    let err = MujocoBackend::open(&cfg, 0).expect_err("bad key");
    assert!(err.to_string().contains("FL_knee"), "{err}");
}

#[test]
fn non_finite_commands_are_rejected_and_torques_clamped() {
    let mut sim = MujocoBackend::open(&MujocoConfig::default(), 0).expect("open");
    let mut tau = [0.0f32; 12];
    tau[3] = f32::NAN;
    assert!(matches!(
        sim.apply(Actuation::Torque(&tau)),
        Err(HalError::CommandRejected(_))
    ));
    let tau = [100.0f32; 12];
    sim.apply(Actuation::Torque(&tau)).expect("apply");
    sim.advance(2_000_000).expect("advance");
    let mut s = LowState::default();
    sim.read_state(&mut s).expect("read");
    let caps = sim.capabilities().clone();
    for i in 0..12 {
        assert_eq!(s.tau_est[i], caps.torque_limit[i], "joint {i} clamped");
        assert!(caps.torque_limit[i] <= 30.0);
    }
    assert_eq!(caps.torque_limit[0], 23.7);
    assert_eq!(caps.torque_limit[2], 30.0, "calf: min(45.43 motor, 30 cap)");
}

#[test]
fn exploding_simulation_is_a_hal_error() {
    // A huge push makes the state diverge: advance must report it, not hand back garbage.
    let mut sim = MujocoBackend::open(&MujocoConfig::default(), 0).expect("open");
    sim.set_base_push([1e12, 0.0, 1e12]).expect("push");
    let mut failed = None;
    for _ in 0..200 {
        if let Err(e) = sim.advance(2_000_000) {
            failed = Some(e);
            break;
        }
    }
    match failed {
        Some(HalError::Simulation(msg)) => assert!(
            msg.contains("MuJoCo") || msg.contains("non-finite"),
            "{msg}"
        ),
        other => panic!("expected a simulation error, got {other:?}"),
    }
}
