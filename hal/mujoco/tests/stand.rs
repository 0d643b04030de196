//! The robot stands on the default pose with the paper's PD gains.
#![allow(clippy::needless_range_loop)] // index-parallel joint arrays read clearer
mod common;

use common::*;
use doggy_contract::LowState;
use doggy_hal::RobotHal;
use doggy_mujoco::{MujocoBackend, MujocoConfig};

#[test]
fn stands_on_default_pose_with_kp35_kd06_for_10s() {
    let mut sim = MujocoBackend::open(&MujocoConfig::default(), 1).expect("open");
    let t = stand_targets(35.0, 0.6);
    let mut min_h = f64::MAX;
    let mut max_pitch: f64 = 0.0;
    for s in 0..10 {
        run_torque_pd(&mut sim, &t, 500);
        let (p, q) = sim.base_pose();
        let (pitch, roll) = pitch_roll(q);
        eprintln!(
            "t={:>2}s height {:.4} pitch {:.2} deg roll {:.2} deg",
            s + 1,
            p[2],
            pitch.to_degrees(),
            roll.to_degrees()
        );
        if s >= 1 {
            min_h = min_h.min(p[2]);
            max_pitch = max_pitch.max(pitch.abs());
        }
    }
    let (p, _) = sim.base_pose();
    assert!((0.27..=0.32).contains(&p[2]), "base height {:.3} m", p[2]);
    assert!(min_h >= 0.27, "sagged to {min_h:.3}");
    assert!(
        max_pitch.to_degrees() < 10.0,
        "pitch {:.1} deg",
        max_pitch.to_degrees()
    );
    // Proprioception looks like standing: gravity in the accelerometer, feet loaded.
    let mut s = LowState::default();
    sim.read_state(&mut s).expect("read");
    assert!(
        (s.imu.accel[2] - 9.81).abs() < 0.5,
        "accel {:?}",
        s.imu.accel
    );
    let total: f32 = s.foot_force.iter().sum();
    assert!(
        (100.0..200.0).contains(&total),
        "foot forces {:?}",
        s.foot_force
    );
    assert!(
        s.foot_force.iter().all(|f| *f > 10.0),
        "every foot loaded: {:?}",
        s.foot_force
    );
    assert_eq!(s.base_lin_vel_valid, 1);
}

#[test]
fn stands_with_backend_pd_setpoints_too() {
    let mut sim = MujocoBackend::open(&MujocoConfig::default(), 1).expect("open");
    run_pd(&mut sim, &stand_targets(35.0, 0.6), 2500);
    let (p, q) = sim.base_pose();
    let (pitch, _) = pitch_roll(q);
    assert!((0.27..=0.32).contains(&p[2]), "base height {:.3} m", p[2]);
    assert!(pitch.to_degrees().abs() < 10.0);
}
