//! One training environment: the runtime's own MuJoCo backend, PD loop (`doggy-pd-core`: the
//! watchdogs, safety supervisor and PD law of the PD task), observation builder and
//! ground-truth perception, ticked on the lockstep executor's timeline (the releases of the
//! runtime's default schedule, [`crate::schedule`]) without the bus — so that what the policy is trained on is, bit for bit, what
//! `doggy-rt start --lockstep` and `doggy-rt eval --perception truth` feed it.
//!
//! Timeline of one policy period (the lockstep executor's release order, PD at phase 0,
//! perception at +1 ms every 1/30 s, policy at +0.5 ms every 20 ms). The PD law runs once per
//! physics step, `env.physics_dt_s` (5 ms by default, the paper's: the runtime's own 2 ms step with its
//! accurate contacts costs ~5× more per policy step, and legged RL trains this way; the
//! coarser step is covered by randomising motor strength, PD gains and the action delay):
//! - PD tick at t: the PD core reads the state, lets the supervisor turn the current joint
//!   targets into torques (or trip) and applies them (the simulated motors deliver them ×
//!   the episode's motor strength); take the ground truth, advance one physics step;
//! - a perception release in (t, t + step) captures that ground truth through
//!   [`TruthPerception`] and may deliver a target;
//! - the policy release at t + 0.5 ms after the last PD tick of a period sees the state of
//!   that tick, and its joint targets take effect from the next PD tick (or up to
//!   `action_delay_ticks_max` ticks later).

use std::f64::consts::PI;

use doggy_contract::{
    Command, CommandMode, GroundTruth, JointTargets, LowState, Target, NUM_FEET, NUM_JOINTS,
};
use doggy_hal::RobotHal;
use doggy_mujoco::{MujocoBackend, MujocoConfig, ScenarioConfig, ScenarioKind};
use doggy_pd_core::PdCore;
use doggy_policy::{Inputs, ObservationBuilder, PolicySpec, Resolved};
use doggy_rng::SplitMix64;
use doggy_safety::{Limits, SafetyConfig};
use doggy_sensor_model::{CameraFov, TruthPerception};

use crate::config::{CurriculumConfig, EnvConfig, RewardConfig};
use crate::schedule::Timeline;
use crate::TrainError;

/// Values of privileged simulator state the critic sees besides the actor's observation.
pub const PRIVILEGED_LEN: usize = 17;

/// Which skill an episode trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeMode {
    /// Follow a velocity command (zero: stand).
    Walk,
    /// Go for the ball and catch it.
    Catch,
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndCause {
    /// The time limit (or the hold time after a catch): not a failure.
    TimeOut,
    /// The safety supervisor tripped (the runtime would latch damping).
    Trip(doggy_contract::SafetyCause),
    /// The base went below `fall_height_m`.
    Low,
    /// The trunk touched the floor.
    TrunkContact,
    /// The simulator refused a step (unstable) or a command.
    SimError,
}

/// What an episode did, reported when it ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeInfo {
    /// Its skill.
    pub mode: EpisodeMode,
    /// Curriculum level the episode's height was drawn at (Catch).
    pub level: u32,
    /// A replay episode (its height drawn below the highest level reached): its outcome
    /// does not move the environment's level.
    pub replayed: bool,
    /// Ball height, m (Catch).
    pub ball_height_m: f64,
    /// The ball was held by the grasp at some point.
    pub caught: bool,
    /// Ended by a fall or a safety trip.
    pub fell: bool,
    /// Sum of rewards.
    pub ret: f64,
    /// Policy steps.
    pub steps: u32,
    /// Time of the first catch from the episode start, s.
    pub catch_time_s: Option<f64>,
    /// Catch: the mouth's closest approach to the ball, m (infinite in Walk).
    pub closest_m: f64,
    /// Walk: RMS error of the body-frame forward speed against the command, m/s.
    pub vx_rmse: f64,
    /// Walk: mean commanded forward speed, m/s.
    pub mean_cmd_vx: f64,
    /// Walk: mean measured forward speed, m/s.
    pub mean_vx: f64,
    /// Why it ended.
    pub end: EndCause,
}

impl EpisodeInfo {
    /// Caught and still standing at the end: the paper's success.
    pub fn success(&self) -> bool {
        self.caught && !self.fell
    }
}

/// The outcome of one policy step.
#[derive(Debug, Clone, Copy)]
pub struct StepOutcome {
    /// Reward of the step.
    pub reward: f32,
    /// The episode ended (the observation written is already the next episode's).
    pub done: bool,
    /// It ended by the time limit (or after a catch): bootstrap the value.
    pub truncated: bool,
    /// Set when `done`.
    pub info: Option<EpisodeInfo>,
}

/// One PD tick as an environment ran it (see [`CatchEnv::log_pd_ticks`]).
#[derive(Debug, Clone, Copy)]
pub struct PdTickLog {
    /// The tick's number and time in the episode, ns.
    pub tick: u64,
    /// Its time in the episode, ns.
    pub now_ns: u64,
    /// The robot state the PD loop read.
    pub state: LowState,
    /// Targets that arrived for this tick.
    pub fresh: Option<JointTargets>,
    /// The torque it sent, N·m (before the simulated motors' strength).
    pub torque: [f32; NUM_JOINTS],
    /// Following, holding or damping.
    pub mode: u8,
}

/// Read-only pieces every environment shares.
#[derive(Debug, Clone)]
pub struct EnvShared {
    /// The deploy spec.
    pub spec: PolicySpec,
    /// Its resolved arrays.
    pub resolved: Resolved,
    /// `[env]`.
    pub cfg: EnvConfig,
    /// `[rewards]`.
    pub rewards: RewardConfig,
    /// `[curriculum]`.
    pub curriculum: CurriculumConfig,
    /// Policy steps per Walk episode.
    pub max_steps: u32,
    /// Policy steps per Catch episode.
    pub max_catch_steps: u32,
    /// PD ticks (= physics steps) per policy step.
    pub decimation: u32,
    /// PD (= physics) period, ns.
    pub pd_period_ns: u64,
    /// The runtime's policy and perception releases (its default schedule).
    pub timeline: Timeline,
}

impl EnvShared {
    /// Check the spec against the runtime's timing and build the shared pieces.
    pub fn new(
        spec: PolicySpec,
        cfg: EnvConfig,
        rewards: RewardConfig,
        curriculum: CurriculumConfig,
    ) -> Result<Self, TrainError> {
        let resolved = spec
            .resolve()
            .map_err(|e| TrainError::Spec(e.to_string()))?;
        let period = spec.period_ns();
        let pd_period_ns = (cfg.physics_dt_s * 1e9).round() as u64;
        if period == 0 || pd_period_ns == 0 || !period.is_multiple_of(pd_period_ns) {
            return Err(TrainError::Spec(format!(
                "period_s {} is not a whole number of {} s physics steps (env.physics_dt_s)",
                spec.period_s, cfg.physics_dt_s
            )));
        }
        let timeline = Timeline::runtime_default().map_err(TrainError::Spec)?;
        if period != timeline.policy_period_ns {
            return Err(TrainError::Spec(format!(
                "period_s {} is not the runtime's policy period ({} s, [schedule.policy] of \
                 runtime/app/default.toml)",
                spec.period_s,
                timeline.policy_period_ns as f64 * 1e-9
            )));
        }
        let decimation = (period / pd_period_ns) as u32;
        let steps = |s: f64| (s * 1e9 / period as f64).round().max(1.0) as u32;
        let max_steps = steps(cfg.episode_s);
        let max_catch_steps = steps(cfg.catch_episode_s);
        Ok(Self {
            spec,
            resolved,
            cfg,
            rewards,
            curriculum,
            max_steps,
            max_catch_steps,
            decimation,
            pd_period_ns,
            timeline,
        })
    }

    /// The shared pieces of a training configuration: its spec (loaded), `[env]`,
    /// `[rewards]` and `[curriculum]`.
    pub fn from_config(cfg: &crate::config::TrainConfig) -> Result<Self, TrainError> {
        let spec =
            PolicySpec::load(cfg.spec_path()).map_err(|e| TrainError::Spec(e.to_string()))?;
        Self::new(
            spec,
            cfg.env.clone(),
            cfg.rewards.clone(),
            cfg.curriculum.clone(),
        )
    }

    /// Length of the actor observation.
    pub fn obs_len(&self) -> usize {
        self.resolved.obs_len
    }

    /// Length of the critic observation (actor observation + privileged state).
    pub fn critic_len(&self) -> usize {
        self.resolved.obs_len + PRIVILEGED_LEN
    }

    /// Does environment `index` train on the accurate contacts (`env.accurate_fraction`)?
    pub fn accurate_env(&self, index: usize) -> bool {
        (index as f64) < (self.cfg.accurate_fraction * self.cfg.num_envs as f64).round()
    }

    /// Ball height of a curriculum level, m (without the jitter).
    pub fn level_height(&self, level: u32) -> f64 {
        self.curriculum.base_height_m + self.curriculum.level_step_m * level as f64
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Contact {
    Floor,
    Foot(usize),
    /// A robot body that may touch the floor only as a penalised collision.
    Penalised,
    /// The trunk (and what is mounted on it): touching the floor is a fall.
    Fatal,
    Other,
}

/// The runtime's MuJoCo backend configuration as the trainer runs it: the built-in model
/// with `[env]`'s contact profile and timestep, start pose and its noise.
pub fn training_mujoco_config(cfg: &EnvConfig) -> MujocoConfig {
    MujocoConfig {
        initial_base_height_m: cfg.base_height_m,
        initial_joint_noise_rad: cfg.joint_noise_rad,
        initial_joint_pos: doggy_mujoco::DEFAULT_STAND_POSE,
        physics: cfg.physics,
        timestep_s: Some(cfg.physics_dt_s),
        ..MujocoConfig::default()
    }
}

/// One environment.
pub struct CatchEnv {
    sim: MujocoBackend,
    /// The runtime's PD loop: watchdogs, supervisor, actuation.
    pd: PdCore,
    timeline: Timeline,
    builder: ObservationBuilder,
    perception: TruthPerception,
    rng: SplitMix64,
    geom_kind: Vec<Contact>,
    pd_period_ns: u64,
    // Episode.
    mode: EpisodeMode,
    /// The environment's curriculum level (moved by its own non-replay episodes).
    level: u32,
    /// The level this episode's height was drawn at (= `level` unless a replay).
    episode_level: u32,
    replay: bool,
    max_steps: u32,
    gain_scale: [f32; NUM_JOINTS],
    action_delay_ticks: u32,
    pending_targets: JointTargets,
    fixed_command: bool,
    ball_height: f64,
    command: Command,
    tick: u64,
    now_ns: u64,
    next_perception_ns: u64,
    steps: u32,
    targets: JointTargets,
    default_targets: JointTargets,
    action: [f32; NUM_JOINTS],
    last_action: [f32; NUM_JOINTS],
    last_dq: [f32; NUM_JOINTS],
    truth: GroundTruth,
    target: Target,
    have_target: bool,
    caught_at: Option<u64>,
    fell: bool,
    foot_air_s: [f32; NUM_FEET],
    foot_contact: [bool; NUM_FEET],
    torque_sq: f64,
    ret: f64,
    closest_m: f64,
    vx_err_sq: f64,
    sum_cmd_vx: f64,
    sum_vx: f64,
    joint_range: [(f32, f32); NUM_JOINTS],
    dq_soft: [f32; NUM_JOINTS],
    /// Every PD tick, while [`CatchEnv::log_pd_ticks`] is on.
    pd_log: Option<Vec<PdTickLog>>,
}

fn wrap_pi(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

fn yaw_of(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

impl CatchEnv {
    /// Open environment `index` of a run seeded with `seed`, and start its first episode.
    pub fn new(
        shared: &EnvShared,
        seed: u64,
        index: usize,
        level: u32,
    ) -> Result<Self, TrainError> {
        let mut mcfg = training_mujoco_config(&shared.cfg);
        if shared.accurate_env(index) {
            mcfg.physics = doggy_mujoco::PhysicsProfile::Accurate;
        }
        let env_seed = seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(index as u64 + 1);
        let sim =
            MujocoBackend::open(&mcfg, env_seed).map_err(|e| TrainError::Sim(e.to_string()))?;
        let caps = sim.capabilities().clone();
        let safety = SafetyConfig::default();
        let limits = Limits::new(&caps, &safety).map_err(|e| TrainError::Sim(e.to_string()))?;
        let limits_dq = limits.dq_max;
        let pd = PdCore::new(
            &caps,
            doggy_pd_core::DEFAULT_IDLE_KD,
            &safety,
            shared.timeline.policy_period_ns,
        )
        .map_err(|e| TrainError::Sim(e.to_string()))?;
        let model = sim.model();
        let names = &mcfg.names;
        let base = model.body_id(&names.base_body).unwrap_or(0);
        let floor = model.geom_id(&names.floor_geom);
        let feet: Vec<Option<usize>> = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
            .iter()
            .map(|n| model.geom_id(n))
            .collect();
        let bodies = model.geom_bodyid();
        let geom_kind = (0..bodies.len())
            .map(|g| {
                if Some(g) == floor {
                    Contact::Floor
                } else if let Some(leg) = feet.iter().position(|f| *f == Some(g)) {
                    Contact::Foot(leg)
                } else if bodies[g] as usize == base {
                    Contact::Fatal
                } else if bodies[g] as usize == sim_ball_body(&model, &names.ball_body)
                    || bodies[g] == 0
                {
                    Contact::Other
                } else {
                    Contact::Penalised
                }
            })
            .collect();
        let fov = CameraFov::from_fovy(camera_fovy(&model, &names.camera), 640, 480);
        let perception = TruthPerception::new(&shared.cfg.perception, fov, env_seed ^ 0x5EED)
            .map_err(|e| TrainError::Config {
                path: "env.perception".into(),
                reason: e.to_string(),
            })?;
        let mut default_targets = JointTargets::default();
        shared.resolved.apply_action(
            &[0.0; NUM_JOINTS],
            shared.spec.action_clip,
            &mut [0.0; NUM_JOINTS],
            &mut default_targets,
        );
        let mut env = Self {
            sim,
            pd,
            timeline: shared.timeline,
            builder: ObservationBuilder::new(
                &shared.resolved,
                shared.spec.observation_clip,
                shared.spec.target_max_age_s,
            ),
            perception,
            rng: SplitMix64::new(env_seed ^ 0xC0FF_EE00),
            geom_kind,
            pd_period_ns: shared.pd_period_ns,
            mode: EpisodeMode::Catch,
            level,
            episode_level: level,
            replay: false,
            max_steps: shared.max_steps,
            gain_scale: [1.0; NUM_JOINTS],
            action_delay_ticks: 0,
            pending_targets: default_targets,
            fixed_command: false,
            ball_height: 0.0,
            command: Command::default(),
            tick: 0,
            now_ns: 0,
            next_perception_ns: shared.timeline.perception_phase_ns,
            steps: 0,
            targets: default_targets,
            default_targets,
            action: [0.0; NUM_JOINTS],
            last_action: [0.0; NUM_JOINTS],
            last_dq: [0.0; NUM_JOINTS],
            truth: GroundTruth::default(),
            target: Target::default(),
            have_target: false,
            caught_at: None,
            fell: false,
            foot_air_s: [0.0; NUM_FEET],
            foot_contact: [true; NUM_FEET],
            torque_sq: 0.0,
            ret: 0.0,
            closest_m: f64::INFINITY,
            vx_err_sq: 0.0,
            sum_cmd_vx: 0.0,
            sum_vx: 0.0,
            joint_range: caps.joint_range,
            dq_soft: std::array::from_fn(|j| 0.8 * limits_dq[j]),
            pd_log: None,
        };
        env.reset_episode(shared, level, level)?;
        Ok(env)
    }

    /// The simulator (tests, tools).
    pub fn sim(&self) -> &MujocoBackend {
        &self.sim
    }

    /// Record every PD tick from now on (true) or stop and drop the record (false): what a
    /// test compares with the runtime's PD task.
    pub fn log_pd_ticks(&mut self, on: bool) {
        self.pd_log = on.then(Vec::new);
    }

    /// The PD ticks recorded since the last call.
    pub fn take_pd_log(&mut self) -> Vec<PdTickLog> {
        self.pd_log.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// The current episode's skill.
    pub fn mode(&self) -> EpisodeMode {
        self.mode
    }

    /// The curriculum level this environment is at.
    pub fn level(&self) -> u32 {
        self.level
    }

    /// The level the current episode's ball height was drawn at (a replay's is below the
    /// highest level reached, whatever the environment's own level).
    pub fn episode_level(&self) -> u32 {
        self.episode_level
    }

    /// Is the current episode a replay?
    pub fn is_replay(&self) -> bool {
        self.replay
    }

    /// The ball height of the current episode, m.
    pub fn ball_height(&self) -> f64 {
        self.ball_height
    }

    /// Draw an episode's skill (`walk_fraction` of them Walk).
    fn draw_mode(&mut self, shared: &EnvShared) -> EpisodeMode {
        if self.rng.next_f64() < shared.cfg.walk_fraction {
            EpisodeMode::Walk
        } else {
            EpisodeMode::Catch
        }
    }

    fn draw_command(&mut self, shared: &EnvShared) {
        let c = &shared.cfg;
        let (vx, vy, yaw) = if self.rng.next_f64() < c.zero_command_prob {
            (0.0, 0.0, 0.0)
        } else {
            (
                self.rng.range(c.vx_range[0], c.vx_range[1]),
                self.rng.range(c.vy_range[0], c.vy_range[1]),
                self.rng.range(c.yaw_rate_range[0], c.yaw_rate_range[1]),
            )
        };
        self.command.mode = CommandMode::Walk as u8;
        self.command.vx = vx as f32;
        self.command.vy = vy as f32;
        self.command.yaw_rate = yaw as f32;
    }

    /// Start a new episode at curriculum `level` (its skill drawn as configured; a Catch
    /// episode is a replay with probability `curriculum.replay_prob`, its height then drawn
    /// uniformly from the levels `0..=replay_ceiling`).
    pub fn reset_episode(
        &mut self,
        shared: &EnvShared,
        level: u32,
        replay_ceiling: u32,
    ) -> Result<(), TrainError> {
        let cur = &shared.curriculum;
        let mode = self.draw_mode(shared);
        self.level = level.min(cur.max_level);
        let replay = mode == EpisodeMode::Catch && self.rng.next_f64() < cur.replay_prob;
        self.episode_level = if replay {
            self.rng.up_to(u64::from(replay_ceiling.min(cur.max_level))) as u32
        } else {
            self.level
        };
        let height = self.draw_height(shared, self.episode_level);
        self.reset_layout(shared, mode, height, None)?;
        self.replay = replay;
        Ok(())
    }

    fn draw_height(&mut self, shared: &EnvShared, level: u32) -> f64 {
        let cur = &shared.curriculum;
        let jitter = self.rng.range(-cur.height_jitter_m, cur.height_jitter_m);
        (shared.level_height(level) + jitter).max(0.05)
    }

    /// Start a new episode of `mode` at `level`.
    pub fn reset_with(
        &mut self,
        shared: &EnvShared,
        mode: EpisodeMode,
        level: u32,
    ) -> Result<(), TrainError> {
        self.level = level.min(shared.curriculum.max_level);
        self.episode_level = self.level;
        let height = self.draw_height(shared, self.level);
        self.reset_layout(shared, mode, height, None)
    }

    /// Start a new episode of `mode` with the ball at `height_m` (Catch; Walk puts it near
    /// at that height or far away) and, for Walk, the command `walk_command` (vx, vy, yaw
    /// rate) held for the whole episode instead of drawn. The curriculum level is left as
    /// it is.
    pub fn reset_layout(
        &mut self,
        shared: &EnvShared,
        mode: EpisodeMode,
        height_m: f64,
        walk_command: Option<[f32; 3]>,
    ) -> Result<(), TrainError> {
        let c = &shared.cfg;
        self.mode = mode;
        self.replay = false;
        let yaw = self.rng.range(-PI, PI);
        let (dist, bearing, height) = match mode {
            EpisodeMode::Catch => (
                self.rng.range(c.ball_distance_m[0], c.ball_distance_m[1]),
                self.rng.range(c.ball_bearing_rad[0], c.ball_bearing_rad[1]),
                height_m,
            ),
            // Near and in view (the policy must learn to ignore it outside Catch mode), or
            // out of the way.
            EpisodeMode::Walk if self.rng.next_f64() < c.walk_ball_near_prob => (
                self.rng.range(c.ball_distance_m[0], c.ball_distance_m[1]),
                self.rng.range(c.ball_bearing_rad[0], c.ball_bearing_rad[1]),
                height_m,
            ),
            EpisodeMode::Walk => (8.0, self.rng.range(-PI, PI), 0.3),
        };
        self.ball_height = height;
        let dir = yaw + bearing;
        let scenario = ScenarioConfig {
            kind: ScenarioKind::Hanging,
            height_m: height,
            distance_m: dist * dir.cos(),
            lateral_m: dist * dir.sin(),
            ..ScenarioConfig::default()
        };
        let seed = self.rng.next_u64();
        self.sim
            .reset_episode(&scenario, yaw, seed)
            .map_err(|e| TrainError::Sim(e.to_string()))?;
        match (mode, walk_command) {
            (EpisodeMode::Walk, None) => self.draw_command(shared),
            (EpisodeMode::Walk, Some([vx, vy, yaw_rate])) => {
                self.command = Command::default();
                self.command.mode = CommandMode::Walk as u8;
                self.command.vx = vx;
                self.command.vy = vy;
                self.command.yaw_rate = yaw_rate;
            }
            (EpisodeMode::Catch, _) => {
                self.command = Command::default();
                self.command.mode = CommandMode::Catch as u8;
            }
        }
        self.fixed_command = walk_command.is_some();
        self.max_steps = match mode {
            EpisodeMode::Walk => shared.max_steps,
            EpisodeMode::Catch => shared.max_catch_steps,
        };
        let mut strength = [1.0; NUM_JOINTS];
        for (motor, gain) in strength.iter_mut().zip(&mut self.gain_scale) {
            *motor = self.rng.range(c.motor_strength[0], c.motor_strength[1]);
            *gain = self.rng.range(c.pd_gain_scale[0], c.pd_gain_scale[1]) as f32;
        }
        self.sim.set_motor_strength(strength);
        self.action_delay_ticks = self.rng.up_to(u64::from(c.action_delay_ticks_max)) as u32;
        self.pd.restart();
        self.builder.reset();
        self.perception.reset();
        self.tick = 0;
        self.now_ns = 0;
        self.next_perception_ns = self.timeline.perception_phase_ns;
        self.steps = 0;
        self.targets = self.scaled(&self.default_targets);
        self.pending_targets = self.targets;
        self.action = [0.0; NUM_JOINTS];
        self.last_action = [0.0; NUM_JOINTS];
        self.have_target = false;
        self.target = Target::default();
        self.caught_at = None;
        self.fell = false;
        self.foot_air_s = [0.0; NUM_FEET];
        self.foot_contact = [true; NUM_FEET];
        self.ret = 0.0;
        self.closest_m = f64::INFINITY;
        self.vx_err_sq = 0.0;
        self.sum_cmd_vx = 0.0;
        self.sum_vx = 0.0;
        // PD tick 0: the state the first policy release sees (a start that trips shows up
        // at the first step).
        let _ = self.pd_tick(true);
        self.last_dq = self.pd.state().dq;
        Ok(())
    }

    /// One PD tick of the runtime's own PD loop with the current targets (`fresh`: they
    /// were just set); the cause when the episode must end.
    fn pd_tick(&mut self, fresh: bool) -> Result<(), EndCause> {
        let fresh = fresh.then_some(&self.targets);
        let Ok(outcome) = self.pd.tick(&mut self.sim, fresh, self.tick, self.now_ns) else {
            return Err(EndCause::SimError);
        };
        for t in self.pd.torque() {
            self.torque_sq += f64::from(t * t);
        }
        if let Some(log) = &mut self.pd_log {
            log.push(PdTickLog {
                tick: self.tick,
                now_ns: self.now_ns,
                state: *self.pd.state(),
                fresh: fresh.copied(),
                torque: *self.pd.torque(),
                mode: outcome.mode,
            });
        }
        let dt = self.pd_period_ns;
        let need_truth = self.next_perception_ns < self.now_ns + dt;
        if need_truth {
            self.sim.ground_truth(&mut self.truth);
        }
        if self.sim.advance(dt).is_err() {
            return Err(EndCause::SimError);
        }
        while self.next_perception_ns < self.now_ns + dt {
            if self
                .perception
                .tick(self.next_perception_ns, &self.truth, &mut self.target)
            {
                self.have_target = true;
            }
            self.next_perception_ns += self.timeline.perception_period_ns;
        }
        self.tick += 1;
        self.now_ns += dt;
        if self.caught_at.is_none() && self.sim.caught() {
            self.caught_at = Some(self.now_ns);
        }
        // A trip latches damping in the runtime: the episode is lost either way.
        match (outcome.tripped, self.pd.supervisor().latched()) {
            (true, Some(trip)) => Err(EndCause::Trip(trip.cause)),
            _ => Ok(()),
        }
    }

    /// `t` with this episode's PD gain factors applied.
    fn scaled(&self, t: &JointTargets) -> JointTargets {
        let mut out = *t;
        for j in 0..NUM_JOINTS {
            out.kp[j] *= self.gain_scale[j];
            out.kd[j] *= self.gain_scale[j];
        }
        out
    }

    /// Write the actor observation of the current state into `obs`.
    pub fn observe(&mut self, obs: &mut [f32]) {
        let inputs = Inputs {
            state: self.pd.state(),
            target: self.have_target.then_some(&self.target),
            command: &self.command,
            now_ns: self.now_ns - self.pd_period_ns + self.timeline.policy_phase_ns,
        };
        self.builder.build(&inputs, obs);
    }

    /// Write the privileged state into `out` ([`PRIVILEGED_LEN`] values).
    pub fn privileged(&self, out: &mut [f32]) {
        let (bp, bq) = self.sim.base_pose();
        let (ball, _) = self.sim.ball_state();
        let mouth = self.sim.mouth_pos();
        let q = glam::DQuat::from_xyzw(bq[1], bq[2], bq[3], bq[0]);
        let rel = q.inverse()
            * glam::DVec3::new(ball[0] - mouth[0], ball[1] - mouth[1], ball[2] - mouth[2]);
        let lin = self.pd.state().base_lin_vel;
        let contacts = self.foot_contact.map(|c| if c { 1.0 } else { 0.0 });
        let catch = (self.mode == EpisodeMode::Catch) as u8 as f32;
        let vals = [
            lin[0] * 2.0,
            lin[1] * 2.0,
            lin[2] * 2.0,
            bp[2] as f32,
            rel.x as f32,
            rel.y as f32,
            rel.z as f32,
            rel.length() as f32,
            self.sim.caught() as u8 as f32,
            contacts[0],
            contacts[1],
            contacts[2],
            contacts[3],
            catch,
            self.steps as f32 / self.max_steps as f32,
            self.ball_height as f32 * catch,
            self.perception.latency_ns() as f32 * 1e-8,
        ];
        out[..PRIVILEGED_LEN].copy_from_slice(&vals);
    }

    fn contacts(&mut self) -> (u32, bool) {
        let mut feet = [false; NUM_FEET];
        let mut penalised = 0;
        let mut fatal = false;
        let data = self.sim.data();
        for c in 0..data.ncon() {
            let Some((g1, g2)) = data.contact_geoms(c) else {
                continue;
            };
            let (a, b) = (self.geom_kind[g1], self.geom_kind[g2]);
            let other = match (a, b) {
                (Contact::Floor, o) | (o, Contact::Floor) => o,
                _ => continue,
            };
            match other {
                Contact::Foot(leg) => feet[leg] = true,
                Contact::Penalised => penalised += 1,
                Contact::Fatal => fatal = true,
                _ => {}
            }
        }
        self.foot_contact = feet;
        (penalised, fatal)
    }

    /// Apply the network's raw `action` (policy order), run one policy period, score it, and
    /// write the next observation (of a fresh episode when this one ended) into `obs`. When
    /// the episode was truncated, `terminal_critic` receives the critic observation of its
    /// last state (for bootstrapping) before the reset.
    #[allow(clippy::too_many_arguments)] // the rollout's buffers, passed by slice: no copies
    pub fn step(
        &mut self,
        shared: &EnvShared,
        raw: &[f32; NUM_JOINTS],
        obs: &mut [f32],
        critic: &mut [f32],
        terminal_critic: &mut [f32],
        replay_ceiling: u32,
        next_level: impl FnOnce(&EpisodeInfo, u32) -> u32,
    ) -> StepOutcome {
        let spec = &shared.spec;
        self.last_action = self.action;
        let mut commanded = JointTargets::default();
        shared
            .resolved
            .apply_action(raw, spec.action_clip, &mut self.action, &mut commanded);
        self.pending_targets = self.scaled(&commanded);
        self.builder.set_previous_action(&self.action);
        self.torque_sq = 0.0;
        let mut end = None;
        for k in 0..shared.decimation {
            let fresh = k == self.action_delay_ticks;
            if fresh {
                self.targets = self.pending_targets;
            }
            if let Err(cause) = self.pd_tick(fresh) {
                end = Some(cause);
                break;
            }
            let (bp, _) = self.sim.base_pose();
            if bp[2] < shared.cfg.fall_height_m {
                end = Some(EndCause::Low);
                break;
            }
        }
        self.steps += 1;
        let (penalised, fatal) = self.contacts();
        if fatal && end.is_none() {
            end = Some(EndCause::TrunkContact);
        }
        let alive = end.is_none();
        let mut reward = self.reward(shared, penalised);
        if !alive {
            self.fell = true;
            reward += shared.rewards.termination;
        }
        self.ret += reward;
        if self.mode == EpisodeMode::Walk
            && !self.fixed_command
            && self.steps as f64 * spec.period_s >= shared.cfg.command_resample_s
            && (self.steps as f64 * spec.period_s % shared.cfg.command_resample_s) < spec.period_s
        {
            self.draw_command(shared);
        }
        let after_catch = self
            .caught_at
            .is_some_and(|t| (self.now_ns - t) as f64 * 1e-9 >= shared.cfg.end_after_catch_s);
        let timeout = self.steps >= self.max_steps || after_catch;
        let done = !alive || timeout;
        let end = end.unwrap_or(EndCause::TimeOut);
        let mut info = None;
        if done {
            if alive {
                self.observe(obs);
                self.privileged(&mut terminal_critic[shared.obs_len()..]);
                terminal_critic[..shared.obs_len()].copy_from_slice(obs);
            }
            let n = self.steps.max(1) as f64;
            let e = EpisodeInfo {
                mode: self.mode,
                level: self.episode_level,
                replayed: self.replay,
                ball_height_m: self.ball_height,
                caught: self.caught_at.is_some(),
                fell: self.fell,
                ret: self.ret,
                steps: self.steps,
                catch_time_s: self.caught_at.map(|t| t as f64 * 1e-9),
                closest_m: self.closest_m,
                vx_rmse: (self.vx_err_sq / n).sqrt(),
                mean_cmd_vx: self.sum_cmd_vx / n,
                mean_vx: self.sum_vx / n,
                end,
            };
            info = Some(e);
            let level = if self.replay {
                self.level
            } else {
                next_level(&e, self.level)
            };
            // A reset that fails leaves the old episode; the next step ends it again.
            let _ = self.reset_episode(shared, level, replay_ceiling);
        }
        self.observe(obs);
        critic[..shared.obs_len()].copy_from_slice(obs);
        self.privileged(&mut critic[shared.obs_len()..]);
        StepOutcome {
            reward: reward as f32,
            done,
            truncated: done && alive,
            info,
        }
    }

    fn reward(&mut self, shared: &EnvShared, penalised: u32) -> f64 {
        let r = &shared.rewards;
        let dt = shared.spec.period_s;
        let s = self.pd.state();
        let (bp, bq) = self.sim.base_pose();
        let vw = {
            let v = self.sim.data().qvel();
            [v[0], v[1], v[2]]
        };
        let vb = s.base_lin_vel.map(f64::from);
        let w = s.imu.gyro.map(f64::from);
        let g = doggy_policy::projected_gravity(s.imu.quat).map(f64::from);
        let mut total = r.alive;
        // Regularisers of both skills.
        total += r.torques * self.torque_sq / shared.decimation as f64;
        let mut acc = 0.0;
        let mut rate = 0.0;
        let mut limits = 0.0;
        let mut vel_excess = 0.0;
        for j in 0..NUM_JOINTS {
            let d = f64::from((s.dq[j] - self.last_dq[j]) / dt as f32);
            acc += d * d;
            let a = f64::from(self.action[j] - self.last_action[j]);
            rate += a * a;
            let (lo, hi) = self.joint_range[j];
            let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
            let (slo, shi) = (mid - 0.9 * half, mid + 0.9 * half);
            let q = s.q[j];
            limits += f64::from((slo - q).max(0.0) + (q - shi).max(0.0));
            vel_excess += f64::from((s.dq[j].abs() - self.dq_soft[j]).max(0.0));
        }
        self.last_dq = s.dq;
        total += r.dof_acc * acc + r.action_rate * rate + r.dof_pos_limits * limits;
        total += r.dof_vel_limits * vel_excess;
        total += r.collision * penalised as f64;
        // Feet air time (Walk with a command).
        let mut touchdown_air = 0.0;
        for leg in 0..NUM_FEET {
            if self.foot_contact[leg] {
                if self.foot_air_s[leg] > 0.0 {
                    touchdown_air += f64::from(self.foot_air_s[leg]) - 0.5;
                }
                self.foot_air_s[leg] = 0.0;
            } else {
                self.foot_air_s[leg] += dt as f32;
            }
        }
        match self.mode {
            EpisodeMode::Walk => {
                let c = &self.command;
                let (cx, cy, cw) = (f64::from(c.vx), f64::from(c.vy), f64::from(c.yaw_rate));
                let e = (vb[0] - cx).powi(2) + (vb[1] - cy).powi(2);
                total += r.track_lin_vel * (-e / r.tracking_sigma).exp();
                total += r.track_ang_vel * (-(w[2] - cw).powi(2) / r.tracking_sigma).exp();
                let moving = cx.abs() + cy.abs() + cw.abs() > 0.1;
                if moving {
                    total += r.feet_air_time * touchdown_air;
                } else {
                    let dev: f32 = (0..NUM_JOINTS)
                        .map(|j| {
                            let c = shared.resolved.to_contract[j];
                            (s.q[c] - shared.resolved.default_pos[j]).abs()
                        })
                        .sum();
                    total += r.stand_still * f64::from(dev);
                }
                total += r.orientation * (g[0] * g[0] + g[1] * g[1]);
                total += r.lin_vel_z * vb[2] * vb[2] + r.ang_vel_xy * (w[0] * w[0] + w[1] * w[1]);
                self.vx_err_sq += (vb[0] - cx).powi(2);
                self.sum_cmd_vx += cx;
                self.sum_vx += vb[0];
            }
            EpisodeMode::Catch => {
                let (ball, _) = self.sim.ball_state();
                let mouth = self.sim.mouth_pos();
                let d = [ball[0] - mouth[0], ball[1] - mouth[1], ball[2] - mouth[2]];
                let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                self.closest_m = self.closest_m.min(dist);
                let dxy = (d[0] * d[0] + d[1] * d[1]).sqrt();
                let near = dxy <= r.near_m;
                if near {
                    total += r.approach + r.heading;
                } else {
                    let towards = (vw[0] * d[0] + vw[1] * d[1]) / dxy.max(1e-6);
                    total += r.approach * towards.min(r.approach_speed) / r.approach_speed;
                    let goal = (ball[1] - bp[1]).atan2(ball[0] - bp[0]);
                    let err = wrap_pi(goal - yaw_of(bq)).abs();
                    total += r.heading * (-err / 0.4).exp();
                    total +=
                        r.lin_vel_z * vb[2] * vb[2] + r.ang_vel_xy * (w[0] * w[0] + w[1] * w[1]);
                }
                total += r.reach * (-dist / 0.25).exp();
                if dist <= r.near_m {
                    total += r.reach_near * (-dist / 0.05).exp();
                }
                if self.sim.caught() {
                    total += r.holding;
                }
            }
        }
        total * dt
    }
}

fn sim_ball_body(model: &doggy_mujoco::Model, name: &str) -> usize {
    model.body_id(name).unwrap_or(usize::MAX)
}

fn camera_fovy(model: &doggy_mujoco::Model, name: &str) -> f64 {
    model
        .camera_id(name)
        .map(|c| model.cam_fovy()[c])
        .unwrap_or(58.0)
}
