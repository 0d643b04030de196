//! The training configuration (`doggy-train --config FILE.toml`): every key has a default,
//! unknown keys are refused, values are checked before anything runs.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::TrainError;

/// The whole training configuration.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Name of the policy; the export is `<out_dir>/<name>.onnx` with `<name>.toml`.
    pub name: String,
    /// Seed of every random draw (network init, env layouts, noise, action sampling).
    pub seed: u64,
    /// The deploy spec whose observation, action law and gains the policy is trained for
    /// (relative to this file). Its `[model] path` names the ONNX file the export writes.
    pub spec: PathBuf,
    /// Worker threads stepping the environments (0: one per core).
    pub threads: usize,
    /// Environments.
    pub env: EnvConfig,
    /// Network.
    pub network: NetworkConfig,
    /// PPO.
    pub ppo: PpoConfig,
    /// Reward scales.
    pub rewards: RewardConfig,
    /// Target-height curriculum.
    pub curriculum: CurriculumConfig,
    /// How long to train and how often to save.
    pub budget: BudgetConfig,
    /// Deterministic evaluation during training.
    pub eval: EvalConfig,
    /// Where the directory of this file lives (set by [`TrainConfig::load`]).
    #[serde(skip)]
    pub base_dir: PathBuf,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            name: "doggybot_catch_mlp".into(),
            seed: 1,
            spec: PathBuf::from("../doggybot_catch_mlp.toml"),
            threads: 0,
            env: EnvConfig::default(),
            network: NetworkConfig::default(),
            ppo: PpoConfig::default(),
            rewards: RewardConfig::default(),
            curriculum: CurriculumConfig::default(),
            budget: BudgetConfig::default(),
            eval: EvalConfig::default(),
            base_dir: PathBuf::from("."),
        }
    }
}

/// `[env]`: the simulated episodes.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Parallel environments (one MuJoCo model each).
    pub num_envs: usize,
    /// Length of a Walk episode, s.
    pub episode_s: f64,
    /// Length of a Catch episode, s. Catches come ~1 s in (eval median 1.1 s): a long Catch
    /// episode spends most of its samples holding the ball, and the curriculum moves once
    /// per episode.
    pub catch_episode_s: f64,
    /// An episode ends (as a time-out, value bootstrapped) this long after the first catch, s.
    pub end_after_catch_s: f64,
    /// Contact settings of the training model (`fast`: legged RL's; `accurate`: the
    /// runtime's model file as written).
    pub physics: doggy_mujoco::PhysicsProfile,
    /// Fraction of the environments (the first ones by index) that train on the runtime's
    /// accurate contacts (elliptic cone, impratio 100, condim-6 feet) instead of `physics`:
    /// a policy that leaps only where the feet slip as in the fast profile falls on the
    /// accurate one (sim2sim). Each costs ~3× a fast one per step.
    pub accurate_fraction: f64,
    /// Physics timestep, s; the PD law runs once per step (at 1/this Hz). Must divide the
    /// spec's policy period. The runtime itself always runs 2 ms steps under its 500 Hz PD.
    pub physics_dt_s: f64,
    /// Per-episode motor strength: every joint's torque is scaled by a factor drawn in this
    /// range (the robot's motors, and what the coarser training step hides).
    pub motor_strength: [f64; 2],
    /// Per-episode PD gain factor drawn in this range (kp and kd, each joint).
    pub pd_gain_scale: [f64; 2],
    /// New joint targets reach the PD law 0..=this many PD ticks after the policy released
    /// them (drawn per episode): the runtime's PD-to-policy phase and the bus's latency.
    pub action_delay_ticks_max: u32,
    /// Fraction of episodes in Walk mode (velocity command, ball ignored); the rest are Catch.
    pub walk_fraction: f64,
    /// Walk: commanded forward speed range, m/s.
    pub vx_range: [f64; 2],
    /// Walk: commanded lateral speed range, m/s.
    pub vy_range: [f64; 2],
    /// Walk: commanded yaw-rate range, rad/s.
    pub yaw_rate_range: [f64; 2],
    /// Walk: probability of a zero command (stand still).
    pub zero_command_prob: f64,
    /// Walk: probability that the ball hangs where a Catch episode would put it (in view)
    /// instead of far away. Without it a policy never sees the ball outside Catch mode, and a
    /// robot standing or walking with the ball in view is outside its training: the first
    /// shipped policy, left in Stand mode 0.8 m from the ball, walked into it.
    pub walk_ball_near_prob: f64,
    /// Walk: the command is redrawn this often, s.
    pub command_resample_s: f64,
    /// Catch: ball distance from the robot's start, m.
    pub ball_distance_m: [f64; 2],
    /// Catch: ball bearing from the robot's heading, rad.
    pub ball_bearing_rad: [f64; 2],
    /// Initial joint noise, rad (uniform ±).
    pub joint_noise_rad: f64,
    /// Initial base height, m.
    pub base_height_m: f64,
    /// A base lower than this ends the episode as a fall, m.
    pub fall_height_m: f64,
    /// Ground-truth perception (latency, field of view, noise, dropout) feeding the target.
    pub perception: doggy_sensor_model::TruthPerceptionConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            num_envs: 256,
            episode_s: 10.0,
            catch_episode_s: 4.0,
            end_after_catch_s: 1.0,
            physics: doggy_mujoco::PhysicsProfile::Fast,
            accurate_fraction: 0.0,
            physics_dt_s: 0.005,
            motor_strength: [0.9, 1.1],
            pd_gain_scale: [0.9, 1.1],
            action_delay_ticks_max: 1,
            walk_fraction: 0.35,
            vx_range: [-0.5, 1.0],
            vy_range: [-0.4, 0.4],
            yaw_rate_range: [-1.0, 1.0],
            zero_command_prob: 0.15,
            walk_ball_near_prob: 0.5,
            command_resample_s: 4.0,
            ball_distance_m: [0.6, 1.6],
            ball_bearing_rad: [-0.5, 0.5],
            joint_noise_rad: 0.1,
            base_height_m: 0.32,
            fall_height_m: 0.12,
            perception: doggy_sensor_model::TruthPerceptionConfig::default(),
        }
    }
}

/// Backbone of the actor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Backbone {
    /// Feed-forward: the spec's observation (with its own history) → MLP.
    Mlp,
    /// One GRU layer, then an MLP head; the hidden state is carried by the runtime.
    Gru,
}

/// `[network]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Actor backbone.
    pub backbone: Backbone,
    /// GRU hidden size (backbone `gru`).
    pub gru_hidden: usize,
    /// Actor MLP hidden layers (after the GRU for `gru`), ELU between.
    pub actor_hidden: Vec<usize>,
    /// Critic MLP hidden layers; the critic sees the actor's observation plus privileged
    /// simulator state (asymmetric actor-critic).
    pub critic_hidden: Vec<usize>,
    /// Initial action standard deviation (action units).
    pub init_std: f64,
    /// Floor of the action standard deviation.
    pub min_std: f64,
    /// Ceiling of the action standard deviation. With no entropy bonus, PPO on a noisy
    /// return still pushed σ from 0.5 to 0.75 in 3 M steps (run catch_mlp_v2) while falls
    /// rose; the ceiling keeps exploration at what the robot survives.
    pub max_std: f64,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            backbone: Backbone::Mlp,
            gru_hidden: 256,
            actor_hidden: vec![256, 128, 64],
            critic_hidden: vec![256, 128, 64],
            init_std: 0.5,
            min_std: 0.05,
            max_std: 0.6,
        }
    }
}

/// `[ppo]` (rsl_rl's algorithm and defaults where they fit a CPU budget).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Policy steps per environment per iteration.
    pub rollout_steps: usize,
    /// Passes over each batch.
    pub epochs: usize,
    /// Minibatches per pass (by environment for the GRU, by sample for the MLP).
    pub minibatches: usize,
    /// Initial learning rate (Adam); adapted to `desired_kl` when that is > 0.
    pub learning_rate: f64,
    /// Target KL per update for the adaptive learning rate (0: fixed rate).
    pub desired_kl: f64,
    /// PPO ratio clip.
    pub clip: f64,
    /// Value clip around the rollout's values.
    pub value_clip: f64,
    /// Discount.
    pub gamma: f64,
    /// GAE λ.
    pub lambda: f64,
    /// Entropy bonus coefficient.
    pub entropy_coef: f64,
    /// Value loss coefficient.
    pub value_coef: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// The adaptive learning rate never goes below this. At 1e-5 (the old floor) a run sat
    /// on the floor for hundreds of iterations and stopped learning.
    pub min_learning_rate: f64,
    /// … nor above this.
    pub max_learning_rate: f64,
    /// Run the update beside the next rollout (one iteration of policy lag) instead of after
    /// it, so the core each leaves idle does the other's work ([`crate::ppo::Trainer::iterate_overlapped`]).
    pub overlap_update: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            rollout_steps: 24,
            epochs: 5,
            minibatches: 4,
            learning_rate: 1e-3,
            desired_kl: 0.01,
            clip: 0.2,
            value_clip: 0.2,
            gamma: 0.99,
            lambda: 0.95,
            entropy_coef: 0.0,
            value_coef: 1.0,
            max_grad_norm: 1.0,
            min_learning_rate: 1e-4,
            max_learning_rate: 1e-2,
            overlap_update: false,
        }
    }
}

/// `[rewards]`: scale of every term (0 switches it off). Each term is computed per policy
/// step and multiplied by its scale and the policy period (0.02 s), as in legged_gym.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Walk: exp(−‖v_xy − cmd_xy‖² / σ²), body frame.
    pub track_lin_vel: f64,
    /// Walk: exp(−(ω_z − cmd_yaw)² / σ²).
    pub track_ang_vel: f64,
    /// Walk tracking width σ², (m/s)².
    pub tracking_sigma: f64,
    /// Walk: Σ over feet of (air time − 0.5 s) at touchdown, while a command is given.
    pub feet_air_time: f64,
    /// Walk: Σ|q − q0| while the command is zero.
    pub stand_still: f64,
    /// Walk: ‖projected gravity_xy‖² (keep the body level).
    pub orientation: f64,
    /// Catch: velocity towards the ball, min(v·û, v_ref)/v_ref, 1 once within `near_m`
    /// (the paper's r_vel).
    pub approach: f64,
    /// Catch: speed the approach reward saturates at, m/s.
    pub approach_speed: f64,
    /// Catch: exp(−d / 0.25 m), d the mouth–ball distance (dense; the paper's r_pos gated at
    /// D is `reach_near`).
    pub reach: f64,
    /// Catch: exp(−d / 0.05 m) within `near_m` (the paper's precise r_pos).
    pub reach_near: f64,
    /// Catch: the distance D at which approach turns into reaching, m.
    pub near_m: f64,
    /// Catch: exp(−|ψ_goal − ψ| / 0.4) (face the ball), 1 within `near_m`.
    pub heading: f64,
    /// Catch: every step the ball is held by the grasp PD (the paper's catch bonus).
    pub holding: f64,
    /// Both: every step alive.
    pub alive: f64,
    /// Both: added once (not × dt) when the episode ends by a fall or a safety trip.
    pub termination: f64,
    /// Both: v_z² while walking or approaching (not near the ball).
    pub lin_vel_z: f64,
    /// Both: ω_x² + ω_y² while walking or approaching.
    pub ang_vel_xy: f64,
    /// Both: Στ².
    pub torques: f64,
    /// Both: Σ(Δq̇/dt)².
    pub dof_acc: f64,
    /// Both: Σ(Δa)² of the clipped actions.
    pub action_rate: f64,
    /// Both: bodies other than feet touching the ground (count).
    pub collision: f64,
    /// Both: joints beyond 90 % of their range (sum of the excess, rad).
    pub dof_pos_limits: f64,
    /// Both: joint speeds beyond 80 % of the safety supervisor's limit (sum of the excess,
    /// rad/s); beyond 100 % the supervisor trips and the episode ends.
    pub dof_vel_limits: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            track_lin_vel: 1.5,
            track_ang_vel: 0.75,
            tracking_sigma: 0.25,
            feet_air_time: 1.0,
            stand_still: -0.2,
            orientation: -1.0,
            approach: 1.0,
            approach_speed: 0.6,
            reach: 2.0,
            reach_near: 3.0,
            near_m: 0.35,
            heading: 0.5,
            holding: 10.0,
            alive: 0.5,
            termination: -10.0,
            lin_vel_z: -2.0,
            ang_vel_xy: -0.05,
            torques: -1e-4,
            dof_acc: -2.5e-7,
            action_rate: -0.01,
            collision: -1.0,
            dof_pos_limits: -10.0,
            dof_vel_limits: -1.0,
        }
    }
}

/// `[curriculum]`: the ball height of Catch episodes by level, h = `base_height_m` +
/// `level_step_m` × level. A success (caught, not fallen) moves the environment up a level;
/// an episode without a catch moves it down.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurriculumConfig {
    /// Height of level 0, m (the ball's centre above the floor).
    pub base_height_m: f64,
    /// Height step per level, m.
    pub level_step_m: f64,
    /// Highest level.
    pub max_level: u32,
    /// Highest starting level (drawn uniformly in 0..=this).
    pub start_max_level: u32,
    /// Probability that a Catch episode is a replay: its height is drawn uniformly from the
    /// levels up to the highest any environment reached, and its outcome leaves the
    /// environment's own level where it is (keeps the heights already learned in the mix).
    pub replay_prob: f64,
    /// Random extra height within a level, ± m.
    pub height_jitter_m: f64,
    /// An episode without a catch moves its environment down only if the mouth site never
    /// came this close to the ball's centre, m (sampled each policy step) (the authors demote only when it spent ≤ 0.05 s within
    /// 3 cm); 0: every miss moves down.
    pub demote_beyond_m: f64,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        Self {
            base_height_m: 0.3,
            level_step_m: 0.05,
            max_level: 14,
            start_max_level: 2,
            replay_prob: 0.25,
            height_jitter_m: 0.025,
            demote_beyond_m: 0.0,
        }
    }
}

/// `[eval]`: every `every` iterations the deterministic policy (mean action, no noise) is
/// scored on fixed tasks in environments of its own — the numbers to steer by, since the
/// stochastic training episodes flatter it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Iterations between evaluations (0: never).
    pub every: u64,
    /// Ball heights of the Catch trials, m.
    pub heights_m: Vec<f64>,
    /// Trials per height (and Walk trials).
    pub trials: usize,
    /// Forward speed of the Walk trials, m/s.
    pub walk_vx: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            every: 10,
            heights_m: vec![0.4, 0.5, 0.7],
            trials: 8,
            walk_vx: 0.5,
        }
    }
}

/// `[budget]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct BudgetConfig {
    /// PPO iterations in all (a resumed run continues up to this).
    pub iterations: u64,
    /// Save a checkpoint (and export) every this many iterations.
    pub save_every: u64,
}

impl Default for BudgetConfig {
    fn default() -> Self {
        Self {
            iterations: 3000,
            save_every: 25,
        }
    }
}

fn range_ok(r: [f64; 2]) -> bool {
    r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]
}

impl TrainConfig {
    /// Read and check a configuration file.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::Io {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        let mut cfg: TrainConfig = toml::from_str(&text).map_err(|e| TrainError::Config {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        cfg.base_dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        cfg.validate().map_err(|reason| TrainError::Config {
            path: path.to_path_buf(),
            reason,
        })?;
        Ok(cfg)
    }

    /// The spec path, resolved against the configuration's directory.
    pub fn spec_path(&self) -> PathBuf {
        if self.spec.is_absolute() {
            self.spec.clone()
        } else {
            self.base_dir.join(&self.spec)
        }
    }

    /// Check values serde cannot.
    pub fn validate(&self) -> Result<(), String> {
        let e = &self.env;
        if self.name.is_empty() || self.name.contains(['/', '\\']) {
            return Err(format!("name `{}` must be a plain file stem", self.name));
        }
        if !(1..=65_536).contains(&e.num_envs) {
            return Err(format!("env.num_envs {} must be in 1..=65536", e.num_envs));
        }
        if !(e.episode_s.is_finite() && (0.1..=600.0).contains(&e.episode_s)) {
            return Err(format!(
                "env.episode_s {} must be in 0.1..=600",
                e.episode_s
            ));
        }
        if !(e.catch_episode_s.is_finite() && (0.1..=600.0).contains(&e.catch_episode_s)) {
            return Err(format!(
                "env.catch_episode_s {} must be in 0.1..=600",
                e.catch_episode_s
            ));
        }
        if !(e.physics_dt_s.is_finite() && (0.0005..=0.01).contains(&e.physics_dt_s)) {
            return Err(format!(
                "env.physics_dt_s {} must be in 0.0005..=0.01",
                e.physics_dt_s
            ));
        }
        for (r, n) in [
            (e.motor_strength, "env.motor_strength"),
            (e.pd_gain_scale, "env.pd_gain_scale"),
        ] {
            if !(range_ok(r) && r[0] > 0.0 && r[1] <= 2.0) {
                return Err(format!("{n} must be [low, high] with 0 < low <= high <= 2"));
            }
        }
        if !(e.accurate_fraction.is_finite() && (0.0..=1.0).contains(&e.accurate_fraction)) {
            return Err("env.accurate_fraction must be in 0..=1".into());
        }
        if e.action_delay_ticks_max > 10 {
            return Err("env.action_delay_ticks_max must be <= 10".into());
        }
        if !(e.walk_ball_near_prob.is_finite() && (0.0..=1.0).contains(&e.walk_ball_near_prob)) {
            return Err("env.walk_ball_near_prob must be in [0, 1]".into());
        }
        if !(e.walk_fraction.is_finite() && (0.0..=1.0).contains(&e.walk_fraction)) {
            return Err("env.walk_fraction must be in 0..=1".into());
        }
        for (r, n) in [
            (e.vx_range, "env.vx_range"),
            (e.vy_range, "env.vy_range"),
            (e.yaw_rate_range, "env.yaw_rate_range"),
            (e.ball_distance_m, "env.ball_distance_m"),
            (e.ball_bearing_rad, "env.ball_bearing_rad"),
        ] {
            if !range_ok(r) {
                return Err(format!("{n} must be [low, high] with low <= high"));
            }
        }
        if e.ball_distance_m[0] <= 0.0 {
            return Err("env.ball_distance_m must be positive".into());
        }
        e.perception
            .validate()
            .map_err(|x| format!("env.perception: {x}"))?;
        let p = &self.ppo;
        if p.rollout_steps == 0 || p.epochs == 0 || p.minibatches == 0 {
            return Err("ppo.rollout_steps, epochs and minibatches must be >= 1".into());
        }
        if p.minibatches > e.num_envs {
            return Err("ppo.minibatches must not exceed env.num_envs".into());
        }
        for (v, n) in [
            (p.learning_rate, "ppo.learning_rate"),
            (p.clip, "ppo.clip"),
            (p.gamma, "ppo.gamma"),
            (p.lambda, "ppo.lambda"),
            (p.max_grad_norm, "ppo.max_grad_norm"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{n} must be a positive number"));
            }
        }
        if !(p.min_learning_rate.is_finite()
            && p.min_learning_rate > 0.0
            && p.min_learning_rate <= p.learning_rate
            && p.learning_rate <= p.max_learning_rate)
        {
            return Err(
                "ppo: need 0 < min_learning_rate <= learning_rate <= max_learning_rate".into(),
            );
        }
        let n = &self.network;
        if n.actor_hidden.is_empty() || n.critic_hidden.is_empty() {
            return Err("network.actor_hidden and critic_hidden need at least one layer".into());
        }
        if n.actor_hidden
            .iter()
            .chain(&n.critic_hidden)
            .any(|&h| h == 0 || h > 4096)
        {
            return Err("network layer sizes must be in 1..=4096".into());
        }
        if !(n.init_std > 0.0
            && n.min_std > 0.0
            && n.min_std <= n.init_std
            && n.init_std <= n.max_std)
        {
            return Err("network: need 0 < min_std <= init_std <= max_std".into());
        }
        let c = &self.curriculum;
        if c.start_max_level > c.max_level {
            return Err("curriculum.start_max_level must be <= max_level".into());
        }
        if !(c.replay_prob.is_finite() && (0.0..=1.0).contains(&c.replay_prob)) {
            return Err("curriculum.replay_prob must be in [0, 1]".into());
        }
        if !(c.demote_beyond_m.is_finite() && c.demote_beyond_m >= 0.0) {
            return Err("curriculum.demote_beyond_m must be a finite distance >= 0".into());
        }
        let v = &self.eval;
        if v.every > 0
            && (v.trials == 0
                || v.heights_m
                    .iter()
                    .any(|h| !(h.is_finite() && (0.05..=1.5).contains(h)))
                || !v.walk_vx.is_finite())
        {
            return Err(
                "eval: need trials >= 1, heights_m in 0.05..=1.5 m, a finite walk_vx".into(),
            );
        }
        if self.budget.save_every == 0 {
            return Err("budget.save_every must be >= 1".into());
        }
        Ok(())
    }
}
