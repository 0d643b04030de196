//! doggy-mujoco: the MuJoCo 2.2.2 simulation backend of doggy-rt.
//!
//! It simulates a Unitree Go2 with a passive mouth gripper, a back-mounted RGB-D camera and a
//! ball hanging from a (virtual) string, and offers it to the runtime as a
//! [`doggy_hal::RobotHal`]:
//!
//! - [`ffi`]: the only `unsafe` code of the crate — a small safe wrapper over `mujoco-sys`
//!   ([`Model`], [`Data`], [`init`]), with MuJoCo's stdin-waiting error handler replaced;
//! - [`MujocoBackend`]: model loading (the built-in [`GO2_DOGGYBOT_XML`] or a user MJCF mapped by
//!   name), torque / PD actuation with clamping, state reading, the paper's catch PD (Eq. 3),
//!   the ball-return "string", and seeded scenarios (`hanging`, `paper`, `swing`, user-defined);
//! - [`viewer`]: the robot's joint frames and meshes as a 3-D viewer draws them;
//! - [`SnapshotReader`]: lock-free state snapshots for the renderer (written at 500 Hz by the PD
//!   thread without blocking or allocating).
//!
//! ```
//! use doggy_hal::{Actuation, RobotHal};
//! use doggy_mujoco::{MujocoBackend, MujocoConfig};
//!
//! let mut sim = MujocoBackend::open(&MujocoConfig::default(), 7)?;
//! let mut state = doggy_contract::LowState::default();
//! sim.apply(Actuation::Torque(&[0.0; 12]))?;
//! sim.advance(2_000_000)?; // one 2 ms PD tick
//! sim.read_state(&mut state)?;
//! assert!(state.imu.quat[0] > 0.9);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod backend;
pub mod config;
#[allow(unsafe_code)]
pub mod ffi;
pub mod mjcf;
pub mod scenario;
pub mod snapshot;
pub mod viewer;

pub use backend::{MotorDrive, MujocoBackend, PHYSICS_WALL_SUMMARY};
pub use config::{
    scenario_names, CatchConfig, MujocoConfig, NameMap, PhysicsProfile, ScenarioConfig,
    ScenarioKind, TorqueVia, DEFAULT_STAND_POSE,
};
pub use ffi::{init, Data, Model, ObjType, REQUIRED_MUJOCO_VERSION};
pub use mjcf::{
    PlacedMesh, DRESSED_PRIMITIVE_GROUP, GO2_DOGGYBOT_XML, MESH_VISUAL_GROUP, MESH_VISUAL_PREFIX,
};
pub use snapshot::{Snapshot, SnapshotReader};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum MujocoError {
    /// The linked libmujoco is not the version this crate was written for.
    #[error("libmujoco version {found} is linked, but doggy-mujoco needs {required} (2.2.2)")]
    Version {
        /// `mj_version()` of the linked library.
        found: i32,
        /// What this crate requires.
        required: i32,
    },
    /// MuJoCo could not load or compile the MJCF (MuJoCo's own message).
    #[error("MuJoCo could not load the model: {0}")]
    Load(String),
    /// The model lacks names the backend needs.
    #[error("model {model} lacks: {}", missing.join("; "))]
    MissingNames {
        /// Which model (path or "built-in").
        model: String,
        /// Every missing item.
        missing: Vec<String>,
    },
    /// The `[mujoco]` configuration is invalid.
    #[error("invalid [mujoco] configuration: {0}")]
    Config(String),
    /// Unknown scenario name.
    #[error("unknown scenario '{name}'; known scenarios: {known}")]
    UnknownScenario {
        /// The name asked for.
        name: String,
        /// Every known name.
        known: String,
    },
}

impl From<MujocoError> for doggy_hal::HalError {
    fn from(e: MujocoError) -> Self {
        doggy_hal::HalError::Setup(e.to_string())
    }
}
