//! The safety supervisor of doggy-rt: the last check before torques reach the HAL.
//!
//! Every PD tick the PD service hands the [`Supervisor`] the robot state and what the joints
//! should do ([`Demand`]: follow fresh targets, hold stale ones, or idle-damp). The supervisor
//! checks, in this order:
//! - NaN/∞ anywhere in the state (joints, IMU) or in the targets (q, q̇, kp, kd, τ_ff);
//! - joint position beyond its range ± `joint_margin_rad`;
//! - |q̇| beyond the velocity limit (+ margin, capped at 40 rad/s);
//! - |τ_est| beyond the torque limit (+ margin, capped at 55 N·m);
//! - IMU quaternion not of unit length, base tilt beyond `max_tilt_deg`;
//! - gains below 0 or above `max_kp`/`max_kd`, joint targets outside the range ± margin;
//! - the PD law asking for more than `command_torque_factor` × the torque limit.
//!
//! The first broken rule **latches damping** (kp 0, kd `damping_kd`) in the same tick and is
//! kept with its joint, value, limit and tick until an explicit [`Supervisor::reset`].
//! Watchdogs outside the supervisor (stale targets, stale state, deadline overruns) latch
//! through [`Supervisor::trip`]. Whatever the inputs, every torque out of
//! [`Supervisor::step`] is finite and within the HAL's torque limit. The supervisor is pure
//! and allocates nothing.
//!
//! [`wire`] holds the validated decoders for bytes from outside (LowState, camera header).
//!
//! ```
//! use doggy_contract::{JointTargets, LowState, SafetyCause, MODE_DAMPING, NUM_JOINTS};
//! use doggy_safety::{Demand, Limits, SafetyConfig, Supervisor};
//!
//! let caps = doggy_hal::Capabilities {
//!     backend: "doc",
//!     simulated: true,
//!     has_camera: false,
//!     accepts_pd_setpoints: false,
//!     pd_on_motors: false,
//!     torque_limit: [30.0; NUM_JOINTS],
//!     joint_range: [(-1.0, 1.0); NUM_JOINTS],
//!     velocity_limit: [30.0; NUM_JOINTS],
//! };
//! let mut sup = Supervisor::new(Limits::new(&caps, &SafetyConfig::default()).unwrap());
//! let mut targets = JointTargets::default();
//! targets.kp = [35.0; NUM_JOINTS];
//! targets.q[0] = f32::NAN; // a broken policy
//! let mut state = LowState::default();
//! state.dq[0] = 2.0;
//! let mut tau = [0.0; NUM_JOINTS];
//! let d = sup.step(&state, Demand::Follow(&targets), 42, &mut tau);
//! assert!(d.tripped && d.mode == MODE_DAMPING);
//! assert_eq!(sup.latched().unwrap().cause, SafetyCause::NonFiniteTarget);
//! assert_eq!(tau[0], -0.5 * 2.0); // kp 0, kd 0.5
//! ```
#![forbid(unsafe_code)]

mod config;
mod supervisor;
pub mod wire;

pub use config::{SafetyConfig, SafetyError};
/// The torque clamp and the tilt, defined once in [`doggy_control`] (re-exported here for the
/// supervisor's users: the PD service, the monitor, eval's referee, `doggy-rt top`).
pub use doggy_control::{clamp_torque, cos_tilt, quat_norm, tilt_deg};
pub use supervisor::{
    check_state, check_targets, damping_torque, pd_law, Decision, Demand, Limits, Supervisor, Trip,
    QUAT_NORM_TOLERANCE,
};
