//! The MuJoCo robot backend: `RobotHal` over the simulated Go2, catch physics, scenarios.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use doggy_contract::{GroundTruth, JointTargets, LowState, JOINT_NAMES, NUM_FEET, NUM_JOINTS};
use doggy_hal::{Actuation, Capabilities, Freshness, HalError, RobotHal};
use mujoco_sys as sys;

use crate::config::{MujocoConfig, PhysicsProfile, ScenarioConfig, TorqueVia};
use crate::ffi::{Data, Model};
use crate::mjcf::{self, AddNames, Additions};
use crate::scenario::Anchor;
use crate::snapshot::{self, SnapshotReader, SnapshotWriter};
use crate::MujocoError;

/// Motor torque limits from the Go2 facts (hip, thigh, calf), N·m.
const MOTOR_TORQUE: [f64; 3] = [23.7, 23.7, 45.43];
/// Joint velocity limits from the facts (hip, thigh, calf), rad/s.
const VELOCITY_LIMIT: [f32; 3] = [30.1, 30.1, 20.07];

#[derive(Debug, Clone, Copy)]
enum Drive {
    /// ctrl[id] = tau / gear.
    Actuator { id: usize, gear: f64 },
    /// qfrc_applied[dof] = tau.
    Qfrc { dof: usize },
}

// Stored inline on purpose: boxing the PD variant would allocate on the hot path.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
enum Mode {
    Torque([f64; NUM_JOINTS]),
    Pd {
        q: [f64; NUM_JOINTS],
        dq: [f64; NUM_JOINTS],
        kp: [f64; NUM_JOINTS],
        kd: [f64; NUM_JOINTS],
        ff: [f64; NUM_JOINTS],
    },
}

/// What drives the joints ([`MujocoBackend::motor_drive`]), contract order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorDrive {
    /// Position gain of the set-points, N·m/rad (0 under a torque command).
    pub kp: [f64; NUM_JOINTS],
    /// Velocity gain, N·m·s/rad.
    pub kd: [f64; NUM_JOINTS],
    /// Torque of the last physics step, N·m (after the limit).
    pub tau: [f64; NUM_JOINTS],
}

/// Resolved model indices.
#[derive(Debug, Clone)]
struct Layout {
    jnt_qpos: [usize; NUM_JOINTS],
    jnt_dof: [usize; NUM_JOINTS],
    drive: [Drive; NUM_JOINTS],
    torque_limit: [f64; NUM_JOINTS],
    base_body: usize,
    base_qpos: usize,
    base_dof: usize,
    calf_body: [usize; NUM_FEET],
    imu_quat: usize,
    imu_gyro: usize,
    imu_accel: usize,
    mouth_site: usize,
    camera: usize,
    ball_body: usize,
    ball_qpos: usize,
    ball_dof: usize,
    ball_mass: f64,
}

/// The MuJoCo backend: owns the model, the simulation state and the ball scenario.
///
/// It implements [`RobotHal`] directly; take [`MujocoBackend::model`],
/// [`MujocoBackend::snapshots`] and [`MujocoBackend::camera_name`] for the renderer before
/// boxing it as `Box<dyn RobotHal>`.
///
/// Stepping: each physics step is `mj_step2` (forces, contacts, integration) followed by
/// `mj_step1` of the new state, so between steps kinematics and position/velocity sensors
/// are current: `read_state` returns q, dq, IMU orientation and gyro of *now*; the
/// accelerometer and foot forces come from the step that led here. `advance(dt_ns)` runs
/// `ceil(dt / timestep)` steps (one per 2 ms PD tick with the built-in model); torques are
/// computed per step (PD set-points are re-evaluated every step, like a motor driver), the
/// catch/return forces and pushes are rewritten into `xfrc_applied` every step. Foot force =
/// summed contact normal force on each calf body (foot sphere included), so any model works
/// without foot names. After a `HalError::Simulation` (MuJoCo resets its state on bad-qacc
/// warnings) call [`MujocoBackend::reset`].
pub struct MujocoBackend {
    model: Arc<Model>,
    data: Data,
    lay: Layout,
    caps: Capabilities,
    camera: String,
    cfg: MujocoConfig,
    scenario: ScenarioConfig,
    anchor: Anchor,
    mode: Mode,
    tau_applied: [f64; NUM_JOINTS],
    /// What each motor delivers per commanded N·m (1 unless a trainer randomises it).
    motor_strength: [f64; NUM_JOINTS],
    foot_force: [f64; NUM_FEET],
    caught: bool,
    base_push: [f64; 6],
    warnings_seen: [i32; 8],
    steps_per_ns: u64,
    writer: SnapshotWriter,
    reader: SnapshotReader,
    additions: Additions,
    seed: u64,
    /// Robot time `advance` was asked to reach, ns (= simulated time unless paused).
    clock_ns: u64,
    /// Simulated time of the state `read_state` returns, ns.
    measured_ns: u64,
    paused: bool,
    /// Wall time spent inside MuJoCo's `mj_step1`/`mj_step2`, ns (see
    /// [`MujocoBackend::physics_wall_ns`]).
    physics_ns: Arc<AtomicU64>,
    /// Step time not yet added to `physics_ns`.
    physics_pending: std::time::Duration,
}

impl std::fmt::Debug for MujocoBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MujocoBackend")
            .field("model", &self.model)
            .field("time", &self.data.time())
            .field("caught", &self.caught)
            .finish()
    }
}

fn leg_of(j: usize) -> usize {
    j % 3
}

fn finite3(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Rotate `v` by the inverse of unit quaternion `q` (w, x, y, z): world → body.
fn rotate_inv(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let (w, x, y, z) = (q[0], -q[1], -q[2], -q[3]);
    // t = 2 * cross(q.xyz, v); v' = v + w t + cross(q.xyz, t)
    let t = [
        2.0 * (y * v[2] - z * v[1]),
        2.0 * (z * v[0] - x * v[2]),
        2.0 * (x * v[1] - y * v[0]),
    ];
    [
        v[0] + w * t[0] + (y * t[2] - z * t[1]),
        v[1] + w * t[1] + (z * t[0] - x * t[2]),
        v[2] + w * t[2] + (x * t[1] - y * t[0]),
    ]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn three(s: &[f64], at: usize) -> [f64; 3] {
    [s[at], s[at + 1], s[at + 2]]
}

fn free_joint_of(model: &Model, body: usize) -> Option<usize> {
    let free = sys::mjtJoint_::mjJNT_FREE as i32;
    (0..model.njnt())
        .find(|&j| model.jnt_bodyid()[j] as usize == body && model.jnt_type()[j] == free)
}

/// What the user model lacks, given the config's names.
fn missing_additions(model: &Model, cfg: &MujocoConfig) -> Additions {
    let n = &cfg.names;
    let plane = sys::mjtGeom_::mjGEOM_PLANE as i32;
    let has_plane = model.geom_type().contains(&plane);
    let imu_site = model.site_id(&n.imu_site).is_none();
    Additions {
        floor: model.geom_id(&n.floor_geom).is_none() && !has_plane,
        ball: model.body_id(&n.ball_body).is_none(),
        mouth: model.site_id(&n.mouth_site).is_none(),
        camera: model.camera_id(&n.camera).is_none(),
        imu_site,
        imu_quat: model.sensor_id(&n.imu_quat_sensor).is_none(),
        imu_gyro: model.sensor_id(&n.imu_gyro_sensor).is_none(),
        imu_accel: model.sensor_id(&n.imu_accel_sensor).is_none(),
        keyframes_extended: 0,
    }
}

/// Names the robot itself must have (they cannot be invented): joints and the free base.
fn check_robot_names(model: &Model, cfg: &MujocoConfig, origin: &str) -> Result<(), MujocoError> {
    let mut missing = Vec::new();
    let hinge = sys::mjtJoint_::mjJNT_HINGE as i32;
    for c in JOINT_NAMES {
        let name = cfg.names.joint(c);
        match model.joint_id(&name) {
            None => missing.push(format!("joint '{name}' (contract {c})")),
            Some(j) if model.jnt_type()[j] != hinge => {
                missing.push(format!("joint '{name}' (contract {c}) is not a hinge"))
            }
            Some(_) => {}
        }
        if let Some(a) = cfg.names.actuators.get(c) {
            if model.actuator_id(a).is_none() {
                missing.push(format!("actuator '{a}' (contract {c})"));
            }
        }
    }
    match model.body_id(&cfg.names.base_body) {
        None => missing.push(format!("body '{}' (base)", cfg.names.base_body)),
        Some(b) if free_joint_of(model, b).is_none() => missing.push(format!(
            "a free joint on body '{}' (base)",
            cfg.names.base_body
        )),
        Some(_) => {}
    }
    if missing.is_empty() {
        Ok(())
    } else {
        Err(MujocoError::MissingNames {
            model: origin.to_string(),
            missing,
        })
    }
}

/// The built-in model, compiled once per process (with the name map it was checked
/// against). `doggy-rt eval` opens a backend per trial; compiling the same MJCF again was
/// ~1–2 % of a trial's wall time, a copy of the compiled model is microseconds. A user's
/// `mjcf` is compiled every time: its meshes and includes may change between runs of one
/// process, and a cache keyed by the main file alone would miss that. Start-up only: never
/// touched by a step.
static BUILT_IN: std::sync::Mutex<Option<(String, Model)>> = std::sync::Mutex::new(None);

fn load_model(cfg: &MujocoConfig) -> Result<(Model, Additions), MujocoError> {
    if cfg.mjcf.is_some() || cfg.visual_meshes.is_some() {
        return compile_model(cfg);
    }
    let names = format!("{:?}", cfg.names);
    let mut cached = BUILT_IN.lock().unwrap_or_else(|p| p.into_inner());
    if let Some((n, model)) = cached.as_ref() {
        if *n == names {
            return Ok((model.try_clone()?, Additions::default()));
        }
    }
    let (model, add) = compile_model(cfg)?;
    *cached = Some((names, model.try_clone()?));
    Ok((model, add))
}

/// The primitives of the bodies a mesh dresses (but DoggyBot's gripper and camera post) to
/// [`mjcf::DRESSED_PRIMITIVE_GROUP`], so the chase view can hide them under the meshes.
fn regroup_dressed_primitives(m: &mut Model, bodies: &[String]) {
    let dressed: Vec<i32> = bodies
        .iter()
        .filter_map(|b| m.body_id(b))
        .map(|b| b as i32)
        .collect();
    let keep: Vec<usize> = mjcf::UNDRESSED_GEOMS
        .iter()
        .filter_map(|g| m.geom_id(g))
        .collect();
    for g in 0..m.ngeom() {
        let group = m.geom_group()[g];
        if dressed.contains(&m.geom_bodyid()[g])
            && group < mjcf::DRESSED_PRIMITIVE_GROUP as i32
            && !keep.contains(&g)
        {
            m.set_geom_group(g, mjcf::DRESSED_PRIMITIVE_GROUP as i32);
        }
    }
}

fn compile_model(cfg: &MujocoConfig) -> Result<(Model, Additions), MujocoError> {
    match &cfg.mjcf {
        None => {
            let m = match &cfg.visual_meshes {
                None => Model::from_xml_string(mjcf::GO2_DOGGYBOT_XML, None)?,
                Some(dir) => {
                    let (xml, bodies) = mjcf::with_mesh_visuals(mjcf::GO2_DOGGYBOT_XML, dir)?;
                    let mut m = Model::from_xml_string(&xml, None)?;
                    regroup_dressed_primitives(&mut m, &bodies);
                    m
                }
            };
            check_robot_names(&m, cfg, "built-in go2_doggybot.xml")?;
            let add = missing_additions(&m, cfg);
            if !add.is_empty() {
                // Only possible with a name map that does not fit the built-in model.
                return Err(MujocoError::Config(format!(
                    "the built-in model has no {} under the configured names; \
                     leave [mujoco.names] at its defaults when mjcf is unset",
                    add.describe()
                )));
            }
            Ok((m, add))
        }
        Some(path) => {
            let origin = path.display().to_string();
            let first = Model::from_xml_file(path)?;
            check_robot_names(&first, cfg, &origin)?;
            let mut add = missing_additions(&first, cfg);
            if add.is_empty() {
                return Ok((first, add));
            }
            drop(first);
            let text = std::fs::read_to_string(path)
                .map_err(|e| MujocoError::Load(format!("cannot read {origin}: {e}")))?;
            let n = &cfg.names;
            let names = AddNames {
                base_body: &n.base_body,
                imu_site: &n.imu_site,
                imu_quat: &n.imu_quat_sensor,
                imu_gyro: &n.imu_gyro_sensor,
                imu_accel: &n.imu_accel_sensor,
                mouth_site: &n.mouth_site,
                camera: &n.camera,
                ball_body: &n.ball_body,
                floor: &n.floor_geom,
            };
            let edited = mjcf::complete_user_mjcf(&text, &mut add, &names)?;
            let dir = path
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            let m = Model::from_xml_string(&edited, Some(dir)).map_err(|e| match e {
                MujocoError::Load(msg) => MujocoError::Load(format!(
                    "{origin} compiled, but not after adding {}: {msg}",
                    add.describe()
                )),
                other => other,
            })?;
            Ok((m, add))
        }
    }
}

fn resolve(model: &mut Model, cfg: &MujocoConfig) -> Result<Layout, MujocoError> {
    let n = &cfg.names;
    let mut missing = Vec::new();
    let mut jnt = [0usize; NUM_JOINTS];
    for (i, c) in JOINT_NAMES.iter().enumerate() {
        // Presence was checked in check_robot_names.
        jnt[i] = model.joint_id(&n.joint(c)).unwrap_or(0);
    }
    let base_body = model.body_id(&n.base_body).unwrap_or(0);
    let base_jnt = free_joint_of(model, base_body).unwrap_or(0);
    let sensor = |name: &str, dim: i32, missing: &mut Vec<String>| -> usize {
        match model.sensor_id(name) {
            Some(s) if model.sensor_dim()[s] == dim => model.sensor_adr()[s] as usize,
            Some(_) => {
                missing.push(format!("sensor '{name}' with {dim} values"));
                0
            }
            None => {
                missing.push(format!("sensor '{name}'"));
                0
            }
        }
    };
    let imu_quat = sensor(&n.imu_quat_sensor, 4, &mut missing);
    let imu_gyro = sensor(&n.imu_gyro_sensor, 3, &mut missing);
    let imu_accel = sensor(&n.imu_accel_sensor, 3, &mut missing);
    let mouth_site = model.site_id(&n.mouth_site).unwrap_or_else(|| {
        missing.push(format!("site '{}'", n.mouth_site));
        0
    });
    let ball_body = model.body_id(&n.ball_body).unwrap_or_else(|| {
        missing.push(format!("body '{}'", n.ball_body));
        0
    });
    let ball_jnt = free_joint_of(model, ball_body);
    if ball_jnt.is_none() {
        missing.push(format!("a free joint on body '{}' (ball)", n.ball_body));
    }
    let camera = model.camera_id(&n.camera).unwrap_or_else(|| {
        missing.push(format!("camera '{}'", n.camera));
        0
    });
    if !missing.is_empty() {
        return Err(MujocoError::MissingNames {
            model: "model".into(),
            missing,
        });
    }

    // Actuation per joint.
    let joint_trn = sys::mjtTrn_::mjTRN_JOINT as i32;
    let fixed = sys::mjtGain_::mjGAIN_FIXED as i32;
    let nobias = sys::mjtBias_::mjBIAS_NONE as i32;
    let mut drive = [Drive::Qfrc { dof: 0 }; NUM_JOINTS];
    let mut torque_limit = [0.0; NUM_JOINTS];
    let mut to_neutralise = Vec::new();
    let mut errors = Vec::new();
    for (i, c) in JOINT_NAMES.iter().enumerate() {
        let j = jnt[i];
        let dof = model.jnt_dofadr()[j] as usize;
        let on_joint: Vec<usize> = (0..model.nu())
            .filter(|&a| {
                model.actuator_trntype()[a] == joint_trn
                    && model.actuator_trnid()[2 * a] as usize == j
            })
            .collect();
        let motor = match n.actuators.get(*c) {
            Some(name) => model.actuator_id(name),
            None => on_joint.iter().copied().find(|&a| {
                model.actuator_gaintype()[a] == fixed && model.actuator_biastype()[a] == nobias
            }),
        };
        let is_motor = |a: usize| {
            model.actuator_gaintype()[a] == fixed
                && model.actuator_biastype()[a] == nobias
                && model.actuator_trntype()[a] == joint_trn
                && model.actuator_trnid()[2 * a] as usize == j
        };
        let mut limit = MOTOR_TORQUE[leg_of(i)];
        let use_motor = match cfg.torque_via {
            TorqueVia::QfrcApplied => None,
            TorqueVia::Actuators => match motor {
                Some(a) if is_motor(a) => Some(a),
                _ => {
                    errors.push(format!(
                        "joint {c}: no motor actuator (fixed gain, no bias) on it"
                    ));
                    None
                }
            },
            TorqueVia::Auto => motor.filter(|&a| is_motor(a)),
        };
        match use_motor {
            Some(a) => {
                let gear = model.actuator_gear()[6 * a];
                if !(gear.is_finite() && gear.abs() > 1e-9) {
                    errors.push(format!("joint {c}: actuator gear is zero"));
                }
                if model.actuator_ctrllimited()[a] != 0 {
                    let r = &model.actuator_ctrlrange()[2 * a..2 * a + 2];
                    limit = limit.min((r[0].abs().min(r[1].abs()) * gear.abs()).max(0.0));
                }
                drive[i] = Drive::Actuator { id: a, gear };
                to_neutralise.extend(on_joint.iter().copied().filter(|&o| o != a));
            }
            None => {
                drive[i] = Drive::Qfrc { dof };
                to_neutralise.extend(on_joint.iter().copied());
            }
        }
        torque_limit[i] = limit.min(cfg.torque_cap_nm);
    }
    if !errors.is_empty() {
        return Err(MujocoError::Config(errors.join("; ")));
    }
    for a in to_neutralise {
        model.neutralise_actuator(a);
    }
    let mut calf_body = [0usize; NUM_FEET];
    for (leg, c) in calf_body.iter_mut().enumerate() {
        *c = model.jnt_bodyid()[jnt[3 * leg + 2]] as usize;
    }
    let ball_jnt = ball_jnt.unwrap_or(0);
    Ok(Layout {
        jnt_qpos: jnt.map(|j| model.jnt_qposadr()[j] as usize),
        jnt_dof: jnt.map(|j| model.jnt_dofadr()[j] as usize),
        drive,
        torque_limit,
        base_body,
        base_qpos: model.jnt_qposadr()[base_jnt] as usize,
        base_dof: model.jnt_dofadr()[base_jnt] as usize,
        calf_body,
        imu_quat,
        imu_gyro,
        imu_accel,
        mouth_site,
        camera,
        ball_body,
        ball_qpos: model.jnt_qposadr()[ball_jnt] as usize,
        ball_dof: model.jnt_dofadr()[ball_jnt] as usize,
        ball_mass: model.body_mass()[ball_body],
    })
}

impl MujocoBackend {
    /// Load the model described by `cfg`, map it, place robot and ball, and compute the
    /// initial state. `seed` drives the initial joint perturbation and the scenario's PRNG
    /// (swing); the same seed gives the same run bit for bit.
    pub fn open(cfg: &MujocoConfig, seed: u64) -> Result<MujocoBackend, MujocoError> {
        crate::ffi::init()?;
        cfg.validate()?;
        let scenario = cfg.scenario(&cfg.scenario)?;
        let (mut model, additions) = load_model(cfg)?;
        if cfg.physics == PhysicsProfile::Fast {
            model.use_fast_contacts();
        }
        if let Some(ts) = cfg.timestep_s {
            model.set_timestep(ts);
        }
        let lay = resolve(&mut model, cfg)?;
        let ts = model.timestep();
        if !(ts.is_finite() && ts > 0.0) {
            return Err(MujocoError::Config(format!(
                "model timestep {ts} is not positive"
            )));
        }
        let model = Arc::new(model);
        let data = Data::new(&model)?;
        let mut joint_range = [(0.0f32, 0.0f32); NUM_JOINTS];
        for (i, c) in JOINT_NAMES.iter().enumerate() {
            let j = model.joint_id(&cfg.names.joint(c)).unwrap_or(0);
            let r = &model.jnt_range()[2 * j..2 * j + 2];
            joint_range[i] = if model.jnt_limited()[j] != 0 {
                (r[0] as f32, r[1] as f32)
            } else {
                (f32::NEG_INFINITY, f32::INFINITY)
            };
        }
        let caps = Capabilities {
            backend: "mujoco",
            simulated: true,
            has_camera: true,
            accepts_pd_setpoints: true,
            pd_on_motors: false,
            torque_limit: lay.torque_limit.map(|t| t as f32),
            joint_range,
            velocity_limit: std::array::from_fn(|i| VELOCITY_LIMIT[leg_of(i)]),
        };
        let (writer, reader) = snapshot::channel(model.nq());
        let anchor = Anchor::new(&scenario, [0.0, 0.0], seed);
        let mut be = MujocoBackend {
            camera: cfg.names.camera.clone(),
            model,
            data,
            lay,
            caps,
            cfg: cfg.clone(),
            scenario,
            anchor,
            mode: Mode::Torque([0.0; NUM_JOINTS]),
            tau_applied: [0.0; NUM_JOINTS],
            motor_strength: [1.0; NUM_JOINTS],
            foot_force: [0.0; NUM_FEET],
            caught: false,
            base_push: [0.0; 6],
            warnings_seen: [0; 8],
            steps_per_ns: (ts * 1e9).round().max(1.0) as u64,
            writer,
            reader,
            physics_ns: Arc::default(),
            physics_pending: std::time::Duration::ZERO,
            additions,
            seed,
            clock_ns: 0,
            measured_ns: 0,
            paused: false,
        };
        be.reset();
        Ok(be)
    }

    /// Make each motor deliver `strength[i]` × the torque it is commanded (after the torque
    /// limit): the motor-strength randomisation of training, a model of motors that are
    /// weaker or stronger than their datasheet. Kept across [`MujocoBackend::reset`].
    pub fn set_motor_strength(&mut self, strength: [f64; NUM_JOINTS]) {
        self.motor_strength = strength;
    }

    /// Put robot and ball back to their initial state (time 0) and restart the scenario
    /// with the same seed-derived sequence it started with.
    pub fn reset(&mut self) {
        self.data.reset();
        self.anchor = Anchor::new(&self.scenario, [0.0, 0.0], self.seed);
        let l = &self.lay;
        let h = self.cfg.initial_base_height_m;
        let mut pose = self.cfg.initial_joint_pos;
        let noise = self.cfg.initial_joint_noise_rad;
        let mut rng = doggy_rng::SplitMix64::new(self.seed ^ 0x1A17_0F05_E000);
        for q in &mut pose {
            *q += rng.range(-noise, noise);
        }
        let anchor = self.anchor.pos;
        {
            let qpos = self.data.qpos_mut();
            let half_yaw = 0.5 * self.cfg.initial_base_yaw_rad;
            qpos[l.base_qpos..l.base_qpos + 7].copy_from_slice(&[
                0.0,
                0.0,
                h,
                half_yaw.cos(),
                0.0,
                0.0,
                half_yaw.sin(),
            ]);
            for (i, &a) in l.jnt_qpos.iter().enumerate() {
                qpos[a] = pose[i];
            }
            qpos[l.ball_qpos..l.ball_qpos + 7]
                .copy_from_slice(&[anchor[0], anchor[1], anchor[2], 1.0, 0.0, 0.0, 0.0]);
        }
        self.data.qvel_mut().fill(0.0);
        self.data.xfrc_applied_mut().fill(0.0);
        self.data.qfrc_applied_mut().fill(0.0);
        self.data.ctrl_mut().fill(0.0);
        self.mode = Mode::Torque([0.0; NUM_JOINTS]);
        self.tau_applied = [0.0; NUM_JOINTS];
        self.caught = false;
        self.base_push = [0.0; 6];
        self.data.clear_warnings();
        self.warnings_seen = [0; 8];
        self.clock_ns = 0;
        self.measured_ns = 0;
        self.refresh();
    }

    /// Pause (true) or resume (false) the physics: while paused, `advance` moves only the
    /// robot clock, so the state `read_state` returns grows older — a simulator stopped in a
    /// debugger, or a sensor that froze. Resuming steps on from the paused state.
    pub fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
    }

    /// What drives the joints now, contract order: the gains of the last `apply` (0 for a
    /// torque command) and the torque of the last physics step.
    pub fn motor_drive(&self) -> MotorDrive {
        let (kp, kd) = match &self.mode {
            Mode::Torque(_) => ([0.0; NUM_JOINTS], [0.0; NUM_JOINTS]),
            Mode::Pd { kp, kd, .. } => (*kp, *kd),
        };
        MotorDrive {
            kp,
            kd,
            tau: self.tau_applied,
        }
    }

    /// Simulation-only: start a new episode with another layout — `scenario` (where the ball
    /// hangs or swings, relative to the robot's start), the robot's start heading and the seed
    /// of the episode's random draws — and reset to it. What `open` + `reset` would give with
    /// that configuration, without recompiling the model.
    pub fn reset_episode(
        &mut self,
        scenario: &ScenarioConfig,
        base_yaw_rad: f64,
        seed: u64,
    ) -> Result<(), MujocoError> {
        scenario
            .validate()
            .map_err(|e| MujocoError::Config(format!("episode scenario: {e}")))?;
        if !(base_yaw_rad.is_finite() && base_yaw_rad.abs() <= 2.0 * std::f64::consts::PI) {
            return Err(MujocoError::Config(format!(
                "episode base yaw {base_yaw_rad} rad must be finite, within ±2π"
            )));
        }
        self.cfg.initial_base_yaw_rad = base_yaw_rad;
        self.scenario = scenario.clone();
        self.seed = seed;
        self.reset();
        Ok(())
    }

    /// Recompute everything derived from qpos/qvel (after the state was edited).
    fn refresh(&mut self) {
        self.data.forward();
        self.update_foot_force();
        self.writer.publish(self.data.time(), self.data.qpos());
    }

    /// The compiled model (shared, read-only), e.g. for the renderer.
    pub fn model(&self) -> Arc<Model> {
        Arc::clone(&self.model)
    }

    /// A reader of the state snapshots published after every `advance`.
    pub fn snapshots(&self) -> SnapshotReader {
        self.reader.clone()
    }

    /// Wall time this backend has spent inside MuJoCo's step functions so far, ns, readable
    /// from any thread while it runs: the physics floor of the very trajectory a run
    /// simulated (`doggy-rt eval` reports the stack's time beyond it).
    pub fn physics_wall_ns(&self) -> Arc<AtomicU64> {
        self.physics_ns.clone()
    }

    /// Name of the RGB-D camera in the model.
    pub fn camera_name(&self) -> &str {
        &self.camera
    }

    /// The simulation state (read-only), for tests and tools.
    pub fn data(&self) -> &Data {
        &self.data
    }

    /// What was added to a user model (empty for the built-in model).
    pub fn additions(&self) -> &Additions {
        &self.additions
    }

    /// The running scenario.
    pub fn scenario(&self) -> &ScenarioConfig {
        &self.scenario
    }

    /// Simulated time, s.
    pub fn sim_time(&self) -> f64 {
        self.data.time()
    }

    /// True while the ball is held in the mouth.
    pub fn caught(&self) -> bool {
        self.caught
    }

    /// Current anchor of the ball's string, world, m.
    pub fn anchor(&self) -> [f64; 3] {
        self.anchor.pos
    }

    /// Model joint positions in contract order, f64 (tests).
    pub fn joint_positions(&self) -> [f64; NUM_JOINTS] {
        let q = self.data.qpos();
        self.lay.jnt_qpos.map(|a| q[a])
    }

    /// Base position (world) and orientation (w, x, y, z).
    pub fn base_pose(&self) -> ([f64; 3], [f64; 4]) {
        let q = self.data.qpos();
        let a = self.lay.base_qpos;
        (
            [q[a], q[a + 1], q[a + 2]],
            [q[a + 3], q[a + 4], q[a + 5], q[a + 6]],
        )
    }

    /// Mouth site position, world, m.
    pub fn mouth_pos(&self) -> [f64; 3] {
        three(self.data.site_xpos(), 3 * self.lay.mouth_site)
    }

    /// Ball centre in the camera's optical frame (x right, y down, z forward), m.
    pub fn ball_in_camera(&self) -> [f32; 3] {
        let c = self.lay.camera;
        let p = three(self.data.cam_xpos(), 3 * c);
        let xm = &self.data.cam_xmat()[9 * c..9 * c + 9];
        let (pb, _) = self.ball_state();
        let d = [pb[0] - p[0], pb[1] - p[1], pb[2] - p[2]];
        // Columns of xmat are the camera's axes in the world; MuJoCo cameras look along −z
        // with +y up, the optical frame looks along +z with +y down.
        let along = |k: usize| xm[k] * d[0] + xm[3 + k] * d[1] + xm[6 + k] * d[2];
        [along(0) as f32, -along(1) as f32, -along(2) as f32]
    }

    /// Ball position and velocity, world.
    pub fn ball_state(&self) -> ([f64; 3], [f64; 3]) {
        (
            three(self.data.qpos(), self.lay.ball_qpos),
            three(self.data.qvel(), self.lay.ball_dof),
        )
    }

    /// Simulation-only: teleport the ball (world position, linear velocity; spin cleared).
    pub fn set_ball_state(&mut self, pos: [f64; 3], vel: [f64; 3]) -> Result<(), HalError> {
        if !finite3(&pos) || !finite3(&vel) {
            return Err(HalError::CommandRejected(
                "ball state must be finite".into(),
            ));
        }
        let (qa, da) = (self.lay.ball_qpos, self.lay.ball_dof);
        self.data.qpos_mut()[qa..qa + 7]
            .copy_from_slice(&[pos[0], pos[1], pos[2], 1.0, 0.0, 0.0, 0.0]);
        self.data.qvel_mut()[da..da + 6].copy_from_slice(&[vel[0], vel[1], vel[2], 0.0, 0.0, 0.0]);
        self.refresh();
        Ok(())
    }

    /// Simulation-only: put the ball at the mouth centre, at rest relative to the world.
    pub fn place_ball_at_mouth(&mut self) -> Result<(), HalError> {
        let p = self.mouth_pos();
        self.set_ball_state(p, [0.0; 3])
    }

    /// Simulation-only: a constant external force (world frame, N) on the base CoM, applied
    /// on every step until changed (zero to stop).
    pub fn set_base_push(&mut self, force: [f64; 3]) -> Result<(), HalError> {
        if !finite3(&force) {
            return Err(HalError::CommandRejected("push must be finite".into()));
        }
        self.base_push = [force[0], force[1], force[2], 0.0, 0.0, 0.0];
        Ok(())
    }

    fn update_foot_force(&mut self) {
        let mut f = [0.0; NUM_FEET];
        let gb = self.model.geom_bodyid();
        for c in 0..self.data.ncon() {
            let Some((g1, g2)) = self.data.contact_geoms(c) else {
                continue;
            };
            let (b1, b2) = (gb[g1] as usize, gb[g2] as usize);
            for (leg, &cb) in self.lay.calf_body.iter().enumerate() {
                if b1 == cb || b2 == cb {
                    f[leg] += self.data.contact_force(c)[0].abs();
                }
            }
        }
        self.foot_force = f;
    }

    fn compute_torques(&mut self) {
        let q = self.data.qpos();
        let dq = self.data.qvel();
        let mut tau = [0.0; NUM_JOINTS];
        match &self.mode {
            Mode::Torque(t) => tau = *t,
            Mode::Pd {
                q: qs,
                dq: dqs,
                kp,
                kd,
                ff,
            } => {
                for i in 0..NUM_JOINTS {
                    tau[i] = doggy_control::pd_torque(
                        kp[i],
                        kd[i],
                        qs[i],
                        dqs[i],
                        ff[i],
                        q[self.lay.jnt_qpos[i]],
                        dq[self.lay.jnt_dof[i]],
                    );
                }
            }
        }
        for ((t, lim), strength) in tau
            .iter_mut()
            .zip(self.lay.torque_limit)
            .zip(self.motor_strength)
        {
            *t = doggy_control::clamp_torque(*t, lim) * strength;
        }
        self.tau_applied = tau;
        for (i, d) in self.lay.drive.iter().enumerate() {
            match *d {
                Drive::Actuator { id, gear } => self.data.ctrl_mut()[id] = tau[i] / gear,
                Drive::Qfrc { dof } => self.data.qfrc_applied_mut()[dof] = tau[i],
            }
        }
    }

    /// Catch PD, ball return PD and pushes → xfrc_applied (ball and base rows, recomputed
    /// every step; MuJoCo never clears xfrc_applied).
    fn apply_ball_forces(&mut self) {
        let c = &self.cfg.catch;
        let (pb, vb) = self.ball_state();
        let pm = self.mouth_pos();
        let vm6 = self.data.site_velocity(self.lay.mouth_site);
        let vm = [vm6[3], vm6[4], vm6[5]];
        let d = [pm[0] - pb[0], pm[1] - pb[1], pm[2] - pb[2]];
        let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if self.caught {
            if dist > c.release_radius_m {
                self.caught = false;
            }
        } else if dist < c.grasp_radius_m {
            self.caught = true;
        }
        let mut f_ball = [0.0; 3];
        let mut f_base = self.base_push;
        if self.caught {
            for k in 0..3 {
                f_ball[k] = c.grasp_kp * d[k] - c.grasp_kd * (vb[k] - vm[k]);
            }
            let com = three(self.data.xipos(), 3 * self.lay.base_body);
            let neg = [-f_ball[0], -f_ball[1], -f_ball[2]];
            let r = [pm[0] - com[0], pm[1] - com[1], pm[2] - com[2]];
            let tq = cross(r, neg);
            for k in 0..3 {
                f_base[k] += neg[k];
                f_base[3 + k] += tq[k];
            }
        } else {
            let a = self.anchor.pos;
            let va = self.anchor.vel;
            let g = self.model.gravity();
            for k in 0..3 {
                f_ball[k] = c.return_kp * (a[k] - pb[k]) + c.return_kd * (va[k] - vb[k]);
                if c.hang_from_string {
                    f_ball[k] -= self.lay.ball_mass * g[k];
                }
            }
        }
        let (bb, base) = (self.lay.ball_body, self.lay.base_body);
        let x = self.data.xfrc_applied_mut();
        x[6 * bb..6 * bb + 6].copy_from_slice(&[f_ball[0], f_ball[1], f_ball[2], 0.0, 0.0, 0.0]);
        x[6 * base..6 * base + 6].copy_from_slice(&f_base);
    }

    fn check_step(&mut self) -> Result<(), HalError> {
        let w = self.data.warning_counts();
        use sys::mjtWarning_::*;
        for (kind, label) in [
            (
                mjWARN_BADQACC,
                "simulation unstable (bad qacc: NaN/Inf/huge acceleration)",
            ),
            (mjWARN_BADQPOS, "bad qpos (NaN/Inf/huge)"),
            (mjWARN_BADQVEL, "bad qvel (NaN/Inf/huge)"),
            (mjWARN_BADCTRL, "bad ctrl (NaN/Inf/huge)"),
            (mjWARN_CONTACTFULL, "contact buffer full"),
            (mjWARN_CNSTRFULL, "constraint buffer full"),
        ] {
            let k = kind as usize;
            if w[k] > self.warnings_seen[k] {
                self.warnings_seen = w;
                return Err(HalError::Simulation(format!(
                    "MuJoCo: {label} at t = {:.3} s (MuJoCo resets the state on this warning)",
                    self.data.time()
                )));
            }
        }
        self.warnings_seen = w;
        if !self.data.qpos().iter().all(|v| v.is_finite())
            || !self.data.qvel().iter().all(|v| v.is_finite())
        {
            return Err(HalError::Simulation(format!(
                "non-finite state at t = {:.3} s",
                self.data.time()
            )));
        }
        Ok(())
    }

    /// One physics step. Invariant between steps: position/velocity stages are current
    /// (`step1` or `forward` ran for the present qpos/qvel).
    fn step_once(&mut self) -> Result<(), HalError> {
        self.compute_torques();
        self.apply_ball_forces();
        let t = Instant::now();
        self.data.step2();
        self.physics_pending += t.elapsed();
        self.update_foot_force();
        self.check_step()?;
        self.anchor.advance(self.model.timestep());
        let t = Instant::now();
        self.data.step1();
        self.physics_pending += t.elapsed();
        self.check_step()
    }
}

/// The name, in the run's summaries, of the wall time spent inside MuJoCo's step functions
/// (ns, `u64`): the physics floor of the run's own trajectory.
pub const PHYSICS_WALL_SUMMARY: &str = "physics_wall_ns";

impl RobotHal for MujocoBackend {
    fn report(&mut self, out: &doggy_observe::Summaries) {
        // Wall time inside MuJoCo's step functions: this run's physics floor.
        out.put(
            PHYSICS_WALL_SUMMARY,
            self.physics_ns.load(Ordering::Relaxed),
        );
    }

    fn capabilities(&self) -> &Capabilities {
        &self.caps
    }

    fn read_state(&mut self, state: &mut LowState) -> Result<Freshness, HalError> {
        let q = self.data.qpos();
        let dq = self.data.qvel();
        let s = self.data.sensordata();
        for i in 0..NUM_JOINTS {
            state.q[i] = q[self.lay.jnt_qpos[i]] as f32;
            state.dq[i] = dq[self.lay.jnt_dof[i]] as f32;
            state.tau_est[i] = self.tau_applied[i] as f32;
        }
        let l = &self.lay;
        for k in 0..4 {
            state.imu.quat[k] = s[l.imu_quat + k] as f32;
        }
        for k in 0..3 {
            state.imu.gyro[k] = s[l.imu_gyro + k] as f32;
            state.imu.accel[k] = s[l.imu_accel + k] as f32;
        }
        for (o, f) in state.foot_force.iter_mut().zip(self.foot_force) {
            *o = f as f32;
        }
        let bq = [
            q[l.base_qpos + 3],
            q[l.base_qpos + 4],
            q[l.base_qpos + 5],
            q[l.base_qpos + 6],
        ];
        let v = rotate_inv(bq, three(dq, l.base_dof));
        state.base_lin_vel = v.map(|x| x as f32);
        state.base_lin_vel_valid = 1;
        if !state.q.iter().chain(state.dq.iter()).all(|x| x.is_finite()) {
            return Err(HalError::StateUnavailable(
                "simulator state is not finite".into(),
            ));
        }
        Ok(Freshness {
            measured_ns: self.measured_ns,
            age_ns: self.clock_ns.saturating_sub(self.measured_ns),
        })
    }

    fn apply(&mut self, actuation: Actuation<'_>) -> Result<(), HalError> {
        match actuation {
            Actuation::Torque(t) => {
                if let Some(i) = t.iter().position(|x| !x.is_finite()) {
                    return Err(HalError::CommandRejected(format!(
                        "non-finite torque for {}",
                        JOINT_NAMES[i]
                    )));
                }
                let mut tau = [0.0; NUM_JOINTS];
                for i in 0..NUM_JOINTS {
                    let lim = self.lay.torque_limit[i];
                    tau[i] = f64::from(t[i]).clamp(-lim, lim);
                }
                self.mode = Mode::Torque(tau);
            }
            Actuation::PdSetpoints(jt) => {
                let jt: &JointTargets = jt;
                let all =
                    jt.q.iter()
                        .chain(&jt.dq)
                        .chain(&jt.kp)
                        .chain(&jt.kd)
                        .chain(&jt.tau_ff);
                if !all.clone().all(|x| x.is_finite()) {
                    return Err(HalError::CommandRejected("non-finite PD set-point".into()));
                }
                if jt.kp.iter().chain(&jt.kd).any(|g| *g < 0.0) {
                    return Err(HalError::CommandRejected("negative PD gain".into()));
                }
                self.mode = Mode::Pd {
                    q: jt.q.map(f64::from),
                    dq: jt.dq.map(f64::from),
                    kp: jt.kp.map(f64::from),
                    kd: jt.kd.map(f64::from),
                    ff: jt.tau_ff.map(f64::from),
                };
            }
        }
        Ok(())
    }

    fn advance(&mut self, dt_ns: u64) -> Result<(), HalError> {
        self.clock_ns = self.clock_ns.saturating_add(dt_ns);
        if self.paused {
            return Ok(());
        }
        let n = dt_ns.div_ceil(self.steps_per_ns);
        let stepped = (0..n).try_for_each(|_| self.step_once());
        // One relaxed add per advance: no lock, no allocation, nothing the reader waits on.
        let physics = std::mem::take(&mut self.physics_pending);
        self.physics_ns
            .fetch_add(physics.as_nanos() as u64, Ordering::Relaxed);
        stepped?;
        self.measured_ns = (self.data.time() * 1e9).round() as u64;
        // Steps are whole: simulated time may run a little ahead of the clock.
        self.clock_ns = self.clock_ns.max(self.measured_ns);
        self.writer.publish(self.data.time(), self.data.qpos());
        Ok(())
    }

    fn ground_truth(&self, t: &mut GroundTruth) -> bool {
        let (bp, bq) = self.base_pose();
        let dq = self.data.qvel();
        let (pb, vb) = self.ball_state();
        let pm = self.mouth_pos();
        let xm = &self.data.site_xmat()[9 * self.lay.mouth_site..9 * self.lay.mouth_site + 9];
        let d = [pb[0] - pm[0], pb[1] - pm[1], pb[2] - pm[2]];
        let mut local = [0.0f32; 3];
        for (i, l) in local.iter_mut().enumerate() {
            *l = (xm[i] * d[0] + xm[3 + i] * d[1] + xm[6 + i] * d[2]) as f32;
        }
        t.sim_time_s = self.data.time();
        t.base_pos = bp.map(|x| x as f32);
        t.base_quat = bq.map(|x| x as f32);
        t.base_lin_vel_world = three(dq, self.lay.base_dof).map(|x| x as f32);
        t.ball_pos = pb.map(|x| x as f32);
        t.ball_vel = vb.map(|x| x as f32);
        t.mouth_pos = pm.map(|x| x as f32);
        t.ball_in_gripper = local;
        t.ball_in_camera = self.ball_in_camera();
        t.caught = u8::from(self.caught);
        true
    }
}
