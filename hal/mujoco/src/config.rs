//! The `[mujoco]` table of the runtime configuration.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Deserialize;

use crate::MujocoError;

/// legged_gym / rl_gym Go2 default stand pose in contract order (hip + for left legs,
/// thigh 0.8 front / 1.0 rear, calf −1.5).
pub const DEFAULT_STAND_POSE: [f64; 12] = [
    0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5,
];

/// Names of the built-in scenarios: `hanging` (0.45 m, 0.8 m ahead), `paper` (hanging at the
/// paper's lowest Table I height, 0.5 m, 0.8 m ahead: the demo's), `swing` (moving at 3 m/s).
pub fn scenario_names() -> &'static [&'static str] {
    &["hanging", "paper", "swing"]
}

/// Configuration of the MuJoCo backend (`[mujoco]` in the runtime's TOML file). Every field
/// has a default; unknown keys are rejected.
///
/// ```
/// let cfg: doggy_mujoco::MujocoConfig = toml::from_str(r#"
///     torque_cap_nm = 25.0
///     scenario = "high"
///     [scenarios.high]
///     kind = "hanging"
///     height_m = 0.8
///     distance_m = 0.5
/// "#).unwrap();
/// assert!(cfg.scenario_names().contains(&"high".to_string()));
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MujocoConfig {
    /// MJCF file of the robot. `None`: the built-in Go2 + gripper + camera + ball model.
    /// A user model (e.g. MuJoCo Menagerie's `go2.xml`) is mapped by [`NameMap`]; what it
    /// lacks (floor, ball, mouth gripper and site, camera, IMU site and sensors) is added by
    /// the backend, which edits the MJCF text and recompiles it in the file's directory.
    pub mjcf: Option<PathBuf>,
    /// A directory of robot meshes with their `visuals.toml` (`./scripts/setup.sh` converts
    /// Unitree's Go2 meshes into /var/cache/doggy-rt/go2-meshes): drawn on the built-in
    /// model's bodies in the chase view only. They neither collide nor weigh anything and the
    /// robot's camera does not draw them, so physics and perception are unchanged.
    /// `doggy-rt start --record-video` uses that directory when it exists.
    pub visual_meshes: Option<PathBuf>,
    /// Simulation torque cap, N·m: each joint is clamped to min(motor limit, cap). The paper
    /// uses 30 N·m to keep jumps realistic.
    pub torque_cap_nm: f64,
    /// How joint torques reach the model.
    pub torque_via: TorqueVia,
    /// Names of the model's joints, bodies, sites and sensors.
    pub names: NameMap,
    /// Grasp ("catch PD") and ball-return parameters.
    pub catch: CatchConfig,
    /// Scenario to run: `hanging`, `paper`, `swing`, or a key of `scenarios`.
    pub scenario: String,
    /// Extra named scenarios (or overrides of the built-in ones).
    pub scenarios: BTreeMap<String, ScenarioConfig>,
    /// Initial joint angles, rad, contract order.
    pub initial_joint_pos: [f64; 12],
    /// Initial base height, m (the robot is dropped from here onto its feet).
    pub initial_base_height_m: f64,
    /// Initial heading of the robot about the world z axis, rad (0: facing +x, where the
    /// scenarios put the ball).
    pub initial_base_yaw_rad: f64,
    /// Seeded perturbation of the initial joint angles, rad (uniform in ±this per joint), the
    /// reset randomisation legged_gym-style training uses; 0 starts every run identically.
    pub initial_joint_noise_rad: f64,
    /// Contact and solver settings: `fast` (legged RL's: pyramidal cone, impratio 1, condim
    /// ≤ 3) or `accurate` (the model file's own; the built-in model's are MuJoCo Menagerie's:
    /// elliptic cone, impratio 100, condim-6 feet). See docs/physics.md for what each costs
    /// and which the shipped policies are scored in.
    pub physics: PhysicsProfile,
    /// Physics timestep, s; `None`: the model file's (the built-in model's is 2 ms). The
    /// runtime refuses a step longer than its PD period; the trainer runs its PD law at
    /// this rate.
    pub timestep_s: Option<f64>,
}

/// Contact and solver settings of the MuJoCo model (`[mujoco] physics`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PhysicsProfile {
    /// Pyramidal friction cone, impratio 1, no contact above condim 3: what legged RL
    /// trains with (MuJoCo Playground, legged_gym's PhysX), ~2.8× cheaper per step here.
    Fast,
    /// The model file's own settings.
    #[default]
    Accurate,
}

impl PhysicsProfile {
    /// The name used in configuration files and reports.
    pub fn name(self) -> &'static str {
        match self {
            PhysicsProfile::Fast => "fast",
            PhysicsProfile::Accurate => "accurate",
        }
    }
}

impl std::str::FromStr for PhysicsProfile {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "fast" => Ok(PhysicsProfile::Fast),
            "accurate" => Ok(PhysicsProfile::Accurate),
            _ => Err(format!(
                "unknown physics profile '{s}' (expected fast or accurate)"
            )),
        }
    }
}

impl Default for MujocoConfig {
    fn default() -> Self {
        Self {
            mjcf: None,
            visual_meshes: None,
            torque_cap_nm: 30.0,
            torque_via: TorqueVia::Auto,
            names: NameMap::default(),
            catch: CatchConfig::default(),
            scenario: String::from("hanging"),
            scenarios: BTreeMap::new(),
            initial_joint_pos: DEFAULT_STAND_POSE,
            initial_base_height_m: 0.34,
            initial_base_yaw_rad: 0.0,
            initial_joint_noise_rad: 0.02,
            physics: PhysicsProfile::default(),
            timestep_s: None,
        }
    }
}

impl MujocoConfig {
    /// All scenario names this configuration knows (built-in first).
    pub fn scenario_names(&self) -> Vec<String> {
        let mut v: Vec<String> = scenario_names().iter().map(|s| s.to_string()).collect();
        for k in self.scenarios.keys() {
            if !v.contains(k) {
                v.push(k.clone());
            }
        }
        v
    }

    /// The scenario called `name`, or an error listing the known ones.
    pub fn scenario(&self, name: &str) -> Result<ScenarioConfig, MujocoError> {
        if let Some(s) = self.scenarios.get(name) {
            return Ok(s.clone());
        }
        match name {
            "hanging" => Ok(ScenarioConfig::default()),
            "paper" => Ok(ScenarioConfig {
                height_m: 0.5,
                ..ScenarioConfig::default()
            }),
            "swing" => Ok(ScenarioConfig {
                kind: ScenarioKind::Swing,
                height_m: 0.45,
                distance_m: 1.0,
                ..ScenarioConfig::default()
            }),
            _ => Err(MujocoError::UnknownScenario {
                name: name.to_string(),
                known: self.scenario_names().join(", "),
            }),
        }
    }

    /// Check values that serde cannot (finite, positive, ordered).
    pub fn validate(&self) -> Result<(), MujocoError> {
        let bad = |what: &str| Err(MujocoError::Config(what.to_string()));
        if self.mjcf.is_some() && self.visual_meshes.is_some() {
            return bad(
                "visual_meshes dresses the built-in model; a user mjcf brings its own meshes",
            );
        }
        if !(self.torque_cap_nm.is_finite() && self.torque_cap_nm > 0.0) {
            return bad("torque_cap_nm must be a positive number");
        }
        if !self.initial_joint_pos.iter().all(|v| v.is_finite()) {
            return bad("initial_joint_pos must be finite");
        }
        if !(self.initial_joint_noise_rad.is_finite()
            && (0.0..=0.5).contains(&self.initial_joint_noise_rad))
        {
            return bad("initial_joint_noise_rad must be in 0..=0.5");
        }
        if !(self.initial_base_height_m.is_finite() && self.initial_base_height_m > 0.0) {
            return bad("initial_base_height_m must be positive");
        }
        if !(self.initial_base_yaw_rad.is_finite()
            && self.initial_base_yaw_rad.abs() <= 2.0 * std::f64::consts::PI)
        {
            return bad("initial_base_yaw_rad must be finite, within ±2π");
        }
        if let Some(ts) = self.timestep_s {
            if !(ts.is_finite() && (1e-4..=0.01).contains(&ts)) {
                return bad("timestep_s must be in 0.0001..=0.01 s");
            }
        }
        let c = &self.catch;
        for (v, n) in [
            (c.grasp_kp, "catch.grasp_kp"),
            (c.grasp_kd, "catch.grasp_kd"),
            (c.grasp_radius_m, "catch.grasp_radius_m"),
            (c.release_radius_m, "catch.release_radius_m"),
            (c.return_kp, "catch.return_kp"),
            (c.return_kd, "catch.return_kd"),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(MujocoError::Config(format!(
                    "{n} must be a non-negative number"
                )));
            }
        }
        if c.release_radius_m < c.grasp_radius_m {
            return bad("catch.release_radius_m must be >= catch.grasp_radius_m");
        }
        for key in self.names.joints.keys() {
            if doggy_contract::joint_index(key).is_none() {
                return Err(MujocoError::Config(format!(
                    "names.joints: '{key}' is not a contract joint (expected one of {})",
                    doggy_contract::JOINT_NAMES.join(", ")
                )));
            }
        }
        for key in self.names.actuators.keys() {
            if doggy_contract::joint_index(key).is_none() {
                return Err(MujocoError::Config(format!(
                    "names.actuators: '{key}' is not a contract joint"
                )));
            }
        }
        for (name, s) in &self.scenarios {
            s.validate()
                .map_err(|e| MujocoError::Config(format!("scenarios.{name}: {e}")))?;
        }
        Ok(())
    }
}

/// How joint torques are applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TorqueVia {
    /// Through the joint's `motor` actuator (a fixed-gain, bias-free actuator on the joint)
    /// when it has one, else through `qfrc_applied`.
    #[default]
    Auto,
    /// Always through motor actuators; a joint without one is an error.
    Actuators,
    /// Always through `qfrc_applied`. Any other actuator on a mapped joint (e.g. a position
    /// servo) is neutralised (gain and bias zeroed) so it does not fight the torques.
    QfrcApplied,
}

/// Model names. Defaults match the built-in model (and MuJoCo Menagerie's Go2 joint names).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NameMap {
    /// Contract joint name → model joint name. Missing entries default to `"<name>_joint"`
    /// (`FR_calf` → `FR_calf_joint`).
    pub joints: BTreeMap<String, String>,
    /// Contract joint name → model actuator name. Missing entries: the motor actuator whose
    /// transmission is the mapped joint, if any (so actuator order never matters).
    pub actuators: BTreeMap<String, String>,
    /// The floating base body (must have a free joint).
    pub base_body: String,
    /// IMU site on the base (added at (−0.0256, 0, 0.0423) if missing).
    pub imu_site: String,
    /// `framequat` sensor of the IMU (added on the IMU site if missing).
    pub imu_quat_sensor: String,
    /// `gyro` sensor of the IMU (added if missing).
    pub imu_gyro_sensor: String,
    /// `accelerometer` sensor of the IMU (added if missing).
    pub imu_accel_sensor: String,
    /// Centre of the gripper (added with the gripper geoms if missing).
    pub mouth_site: String,
    /// RGB-D camera (added on the back if missing).
    pub camera: String,
    /// The ball body (added if missing).
    pub ball_body: String,
    /// The floor geom (a floor is added if the model has no plane at all).
    pub floor_geom: String,
}

impl Default for NameMap {
    fn default() -> Self {
        Self {
            joints: BTreeMap::new(),
            actuators: BTreeMap::new(),
            base_body: "base".into(),
            imu_site: "imu".into(),
            imu_quat_sensor: "imu_quat".into(),
            imu_gyro_sensor: "imu_gyro".into(),
            imu_accel_sensor: "imu_acc".into(),
            mouth_site: "mouth".into(),
            camera: "depth_camera".into(),
            ball_body: "ball".into(),
            floor_geom: "floor".into(),
        }
    }
}

impl NameMap {
    /// Model joint name of contract joint `contract`.
    pub fn joint(&self, contract: &str) -> String {
        self.joints
            .get(contract)
            .cloned()
            .unwrap_or_else(|| format!("{contract}_joint"))
    }
}

/// The simulated grasp (paper, Eq. 3) and the ball's "string".
///
/// While caught, the ball gets `F = Kp (p_mouth − p_ball) − Kd (v_ball − v_mouth)` and the
/// base gets `−F` at the mouth point (equal and opposite, via `xfrc_applied`). The paper prints
/// the damping term with the opposite sign, which would pump energy in; we damp the relative
/// velocity. The ball becomes caught when `‖p_ball − p_mouth‖ < grasp_radius_m` and stays
/// caught until it is farther than `release_radius_m` — the correction that keeps a ball that
/// entered the mouth and bounced off its inner faces from flying away. While not caught, a
/// return PD with gravity compensation pulls the ball to its anchor like a string.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CatchConfig {
    /// Grasp stiffness, N/m (paper: 150).
    pub grasp_kp: f64,
    /// Grasp damping, N·s/m (paper: 2).
    pub grasp_kd: f64,
    /// D_grasp, m: the ball is caught when its centre is this close to the mouth site.
    pub grasp_radius_m: f64,
    /// A caught ball is released when farther than this from the mouth, m.
    pub release_radius_m: f64,
    /// Ball-return ("string") stiffness, N/m. 0 disables the return force.
    pub return_kp: f64,
    /// Ball-return damping relative to the anchor's velocity, N·s/m.
    pub return_kd: f64,
    /// Cancel gravity on the ball while it is not caught (it hangs from its string).
    pub hang_from_string: bool,
}

impl Default for CatchConfig {
    fn default() -> Self {
        Self {
            grasp_kp: 150.0,
            grasp_kd: 2.0,
            grasp_radius_m: 0.04,
            release_radius_m: 0.08,
            return_kp: 2.0,
            return_kd: 0.3,
            hang_from_string: true,
        }
    }
}

/// Kind of ball motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScenarioKind {
    /// The anchor is fixed: the ball hangs still.
    #[default]
    Hanging,
    /// The anchor moves along straight segments at up to `speed_mps` with sudden direction
    /// changes (the paper's human-operated string), from a PRNG seeded by the run's seed.
    Swing,
}

/// One scenario (`[mujoco.scenarios.NAME]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioConfig {
    /// Motion kind.
    pub kind: ScenarioKind,
    /// Height of the (nominal) anchor above the floor, m.
    pub height_m: f64,
    /// Forward distance of the nominal anchor from the robot's start position, m.
    pub distance_m: f64,
    /// Lateral offset of the nominal anchor (+ left), m.
    pub lateral_m: f64,
    /// Swing: top anchor speed, m/s (each segment's speed is drawn from [0.3, 1] × this).
    pub speed_mps: f64,
    /// Swing: half-extent of the region the anchor wanders in, m (lateral; forward half of
    /// it, vertical a fifth of it, never below 0.15 m).
    pub range_m: f64,
    /// Swing: shortest segment before a direction change, s.
    pub min_segment_s: f64,
    /// Swing: longest segment before a direction change, s.
    pub max_segment_s: f64,
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self {
            kind: ScenarioKind::Hanging,
            height_m: 0.45,
            distance_m: 0.8,
            lateral_m: 0.0,
            speed_mps: 3.0,
            range_m: 0.5,
            min_segment_s: 0.2,
            max_segment_s: 1.0,
        }
    }
}

impl ScenarioConfig {
    /// Check every field (finite, non-negative where it must be, ordered segment times).
    pub fn validate(&self) -> Result<(), String> {
        for (v, n) in [
            (self.height_m, "height_m"),
            (self.distance_m, "distance_m"),
            (self.lateral_m, "lateral_m"),
            (self.speed_mps, "speed_mps"),
            (self.range_m, "range_m"),
            (self.min_segment_s, "min_segment_s"),
            (self.max_segment_s, "max_segment_s"),
        ] {
            if !v.is_finite() {
                return Err(format!("{n} must be finite"));
            }
        }
        if self.speed_mps < 0.0 || self.range_m < 0.0 {
            return Err("speed_mps and range_m must be >= 0".into());
        }
        if !(self.min_segment_s > 0.0 && self.max_segment_s >= self.min_segment_s) {
            return Err("need 0 < min_segment_s <= max_segment_s".into());
        }
        Ok(())
    }
}
