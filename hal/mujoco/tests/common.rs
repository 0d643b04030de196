// Shared helpers for the integration tests (included with `mod common;`).
#![allow(dead_code, missing_docs)]
#![allow(clippy::needless_range_loop)] // index-parallel joint arrays read clearer

use doggy_contract::{JointTargets, LowState, NUM_JOINTS};
use doggy_hal::{Actuation, RobotHal};
use doggy_mujoco::{MujocoBackend, DEFAULT_STAND_POSE};

pub const TICK_NS: u64 = 2_000_000;

pub fn stand_targets(kp: f32, kd: f32) -> JointTargets {
    let mut t = JointTargets::default();
    for i in 0..NUM_JOINTS {
        t.q[i] = DEFAULT_STAND_POSE[i] as f32;
        t.kp[i] = kp;
        t.kd[i] = kd;
    }
    t
}

/// Run `ticks` PD ticks with `targets` through the HAL (set-points computed by the backend).
pub fn run_pd(sim: &mut MujocoBackend, targets: &JointTargets, ticks: usize) {
    for _ in 0..ticks {
        sim.apply(Actuation::PdSetpoints(targets)).expect("apply");
        sim.advance(TICK_NS).expect("advance");
    }
}

/// Run `ticks` PD ticks with the PD computed here and sent as torques (the PD service's way).
pub fn run_torque_pd(sim: &mut MujocoBackend, targets: &JointTargets, ticks: usize) {
    let mut s = LowState::default();
    let mut tau = [0.0f32; NUM_JOINTS];
    for _ in 0..ticks {
        sim.read_state(&mut s).expect("read");
        for i in 0..NUM_JOINTS {
            tau[i] = doggy_control::pd_torque(
                targets.kp[i],
                targets.kd[i],
                targets.q[i],
                targets.dq[i],
                targets.tau_ff[i],
                s.q[i],
                s.dq[i],
            );
        }
        sim.apply(Actuation::Torque(&tau)).expect("apply");
        sim.advance(TICK_NS).expect("advance");
    }
}

/// Pitch (rad, + nose down) and roll from a (w, x, y, z) quaternion.
pub fn pitch_roll(q: [f64; 4]) -> (f64, f64) {
    let [w, x, y, z] = q;
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    (pitch, roll)
}

/// A binary STL tetrahedron (what a Menagerie mesh asset is to the loader).
pub fn tetra_stl() -> Vec<u8> {
    let v = [
        [0.0f32, 0.0, 0.0],
        [0.05, 0.0, 0.0],
        [0.0, 0.05, 0.0],
        [0.0, 0.0, 0.05],
    ];
    let faces = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
    let mut b = vec![0u8; 80];
    b.extend_from_slice(&(faces.len() as u32).to_le_bytes());
    for f in faces {
        b.extend_from_slice(&[0u8; 12]); // normal: the loader computes it
        for i in f {
            for c in v[i] {
                b.extend_from_slice(&c.to_le_bytes());
            }
        }
        b.extend_from_slice(&[0, 0]);
    }
    b
}
