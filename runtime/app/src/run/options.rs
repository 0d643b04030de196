//! What `start` takes and gives back: the options (backend, perception, …) and the outcome.

use std::path::PathBuf;

use crate::config::RuntimeConfig;
pub use doggy_report::RunOutcome;

/// Robot backends (`mujoco`, `go2`: [`Backend::NAMES`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// MuJoCo 2.2.2 simulation of the Go2 with gripper, camera and ball.
    Mujoco,
    /// A real Go2 over unitree_sdk2's DDS protocol.
    Go2,
}

impl Backend {
    /// Every backend's name, as `--backend` takes it.
    pub const NAMES: [&'static str; 2] = ["mujoco", "go2"];

    /// Name in reports and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Mujoco => "mujoco",
            Backend::Go2 => "go2",
        }
    }
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "mujoco" => Ok(Backend::Mujoco),
            "go2" => Ok(Backend::Go2),
            _ => Err(format!("unknown backend '{s}' (expected mujoco or go2)")),
        }
    }
}

/// Everything `start` needs, from the command line.
#[derive(Debug, Clone)]
pub struct StartOptions {
    /// Backend.
    pub backend: Backend,
    /// Configuration (already loaded).
    pub config: RuntimeConfig,
    /// Where the configuration came from, for the report.
    pub config_source: String,
    /// Executor time to run, s; `None` until Ctrl-C / SIGTERM.
    pub duration_s: Option<f64>,
    /// Lockstep (virtual time) instead of real time.
    pub lockstep: bool,
    /// Seed for every random choice (scenario, camera latency).
    pub seed: u64,
    /// Run without camera rendering.
    pub no_camera: bool,
    /// Instance prefix of every service name.
    pub instance: String,
    /// Directory for `report.json`.
    pub report_dir: Option<PathBuf>,
    /// Record every topic to this MCAP file (`--record`).
    pub record: Option<PathBuf>,
    /// Write the camera's frames to this video file.
    pub record_video: Option<PathBuf>,
    /// Serve every topic live to Foxglove on this address (`--foxglove`).
    pub foxglove: Option<std::net::SocketAddr>,
    /// Policy spec (TOML beside its ONNX file); `None` runs the stand policy.
    pub policy: Option<PathBuf>,
    /// What fills the perception slot: the camera detector or the ground-truth perception.
    pub perception: PerceptionMode,
    /// `--command`: one operator command held for the run (replaces the config's
    /// `[[command]]` schedule).
    pub command: Option<doggy_operator::OperatorCommand>,
    /// The task kinds the run's slots may name (`[graph.tasks.X] kind = "..."`): the
    /// runtime's own ([`crate::kinds::Registry::builtin`]) and the caller's.
    pub kinds: crate::kinds::Registry,
}

impl StartOptions {
    /// What the report says of how this run was started.
    pub fn meta(&self) -> doggy_report::RunMeta {
        doggy_report::RunMeta {
            backend: self.backend.as_str().to_string(),
            seed: self.seed,
            instance: self.instance.clone(),
            config_source: self.config_source.clone(),
            camera_latency_s: (
                self.config.camera.latency_min_s,
                self.config.camera.latency_max_s,
            ),
        }
    }
}

/// What produces the `Target` topic (`camera`, `truth`: [`PerceptionMode::NAMES`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PerceptionMode {
    /// Rendered RGB-D frames through the HSV detector (the real robot's path).
    #[default]
    Camera,
    /// The simulator's ground truth through the modelled camera: field of view, in-order
    /// latency, noise, dropouts (`[truth_perception]`). What the trainer trains on.
    Truth,
}

impl std::str::FromStr for PerceptionMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "camera" => Ok(PerceptionMode::Camera),
            "truth" => Ok(PerceptionMode::Truth),
            _ => Err(format!(
                "unknown perception '{s}' (expected camera or truth)"
            )),
        }
    }
}

impl PerceptionMode {
    /// Every mode's name, as `--perception` takes it.
    pub const NAMES: [&'static str; 2] = ["camera", "truth"];

    /// Name in reports and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            PerceptionMode::Camera => "camera",
            PerceptionMode::Truth => "truth",
        }
    }
}
