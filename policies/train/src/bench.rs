//! `doggy-train bench`: the two numbers that say whether training is at its floor, measured
//! in one run on the same machine state — the training model's bare physics rate on every
//! worker thread (random PD targets at the policy rate, nothing else), and the trainer's own
//! rate over a few PPO iterations with where its time goes.
//!
//! ```no_run
//! let cfg = doggy_train::config::TrainConfig::load("policies/train/configs/catch_mlp.toml".as_ref())?;
//! let r = doggy_train::bench::run(&cfg, 3, 5.0)?;
//! println!("trainer at {:.2}× its floor", r.trainer_to_floor);
//! # Ok::<(), doggy_train::TrainError>(())
//! ```

use std::time::{Duration, Instant};

use doggy_contract::{JointTargets, LowState, NUM_JOINTS};
use doggy_hal::{Actuation, RobotHal};
use doggy_mujoco::MujocoBackend;
use doggy_rng::SplitMix64;
use serde::Serialize;

use crate::config::TrainConfig;
use crate::env::{training_mujoco_config, EnvShared};
use crate::ppo::Trainer;
use crate::TrainError;

/// Where an iteration's wall time goes (shares summing to 1).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Split {
    /// Inside MuJoCo's step functions (CPU time over the worker threads ÷ threads).
    pub physics: f64,
    /// The rollout's actor and critic forward passes.
    pub forward: f64,
    /// The PPO update.
    pub update: f64,
    /// Everything else: observations, rewards, resets, the supervisor, bookkeeping.
    pub other: f64,
}

/// What `doggy-train bench` measured.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BenchReport {
    /// Contact profile of the training model.
    pub physics: &'static str,
    /// Physics (= PD) timestep, s.
    pub physics_dt_s: f64,
    /// Physics steps per policy step.
    pub decimation: u32,
    /// Worker threads (the floor runs one model per thread).
    pub threads: usize,
    /// Bare physics, all threads: policy steps per second.
    pub floor_policy_steps_per_s: f64,
    /// Bare physics: mean wall time of one `mj_step`, µs (per thread).
    pub floor_us_per_physics_step: f64,
    /// Environments of the trainer.
    pub num_envs: usize,
    /// Timed trainer iterations.
    pub iterations: u64,
    /// The trainer, rollout and update: environment (policy) steps per second.
    pub trainer_env_steps_per_s: f64,
    /// `trainer_env_steps_per_s / floor_policy_steps_per_s`.
    pub trainer_to_floor: f64,
    /// Where the trainer's time goes.
    pub split: Split,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "physics {} at {} ms ({} steps per policy step), {} threads",
            self.physics,
            self.physics_dt_s * 1e3,
            self.decimation,
            self.threads
        )?;
        writeln!(
            f,
            "floor:   {:>8.0} policy steps/s ({:.1} µs per mj_step)",
            self.floor_policy_steps_per_s, self.floor_us_per_physics_step
        )?;
        writeln!(
            f,
            "trainer: {:>8.0} env steps/s = {:.2}× the floor ({} envs, {} iterations)",
            self.trainer_env_steps_per_s, self.trainer_to_floor, self.num_envs, self.iterations
        )?;
        let s = &self.split;
        write!(
            f,
            "split:   physics {:.0} %, forward {:.0} %, update {:.0} %, other {:.0} %",
            s.physics * 100.0,
            s.forward * 100.0,
            s.update * 100.0,
            s.other * 100.0
        )
    }
}

/// Bare physics of the training model on one thread for `dur`: random joint targets around
/// the stand pose, redrawn every policy period, PD in the backend; the robot is put back
/// when it falls. Returns (policy steps, physics steps, wall time).
fn physics_floor_one(
    cfg: &TrainConfig,
    shared: &EnvShared,
    seed: u64,
    dur: Duration,
) -> Result<(u64, u64, Duration), TrainError> {
    let mcfg = training_mujoco_config(&cfg.env);
    let mut sim = MujocoBackend::open(&mcfg, seed).map_err(|e| TrainError::Sim(e.to_string()))?;
    let mut rng = SplitMix64::new(seed);
    let mut state = LowState::default();
    let mut targets = JointTargets::default();
    let period = shared.spec.period_ns();
    let (mut policy_steps, mut since_reset) = (0u64, 0u32);
    let start = Instant::now();
    while start.elapsed() < dur {
        for _ in 0..50 {
            for j in 0..NUM_JOINTS {
                targets.q[j] = (doggy_mujoco::DEFAULT_STAND_POSE[j] + rng.range(-0.3, 0.3)) as f32;
                targets.kp[j] = 35.0;
                targets.kd[j] = 0.6;
            }
            sim.apply(Actuation::PdSetpoints(&targets))
                .map_err(|e| TrainError::Sim(e.to_string()))?;
            let stepped = sim.advance(period);
            policy_steps += 1;
            since_reset += 1;
            let fell = sim.base_pose().0[2] < cfg.env.fall_height_m;
            if stepped.is_err() || fell || since_reset >= 500 {
                sim.reset();
                since_reset = 0;
            }
            // Reading the state is part of every PD tick the trainer runs.
            let _ = sim.read_state(&mut state);
        }
    }
    Ok((
        policy_steps,
        policy_steps * u64::from(shared.decimation),
        start.elapsed(),
    ))
}

/// Measure the floor (`physics_s` seconds on every thread at once), then the trainer
/// (one warm-up iteration, then `iterations` timed ones).
pub fn run(cfg: &TrainConfig, iterations: u64, physics_s: f64) -> Result<BenchReport, TrainError> {
    let shared = EnvShared::from_config(cfg)?;
    let threads = rayon::current_num_threads().max(1);
    let dur = Duration::from_secs_f64(physics_s.clamp(0.1, 600.0));
    let per_thread = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|i| {
                let shared = &shared;
                s.spawn(move || physics_floor_one(cfg, shared, cfg.seed + i as u64, dur))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(TrainError::Sim("a physics thread panicked".into())))
            })
            .collect::<Result<Vec<_>, _>>()
    })?;
    let floor: f64 = per_thread
        .iter()
        .map(|(p, _, t)| *p as f64 / t.as_secs_f64())
        .sum();
    let us_per_step = per_thread
        .iter()
        .map(|(_, n, t)| t.as_secs_f64() * 1e6 / (*n).max(1) as f64)
        .sum::<f64>()
        / per_thread.len() as f64;

    let mut t = Trainer::new(cfg.clone())?;
    t.iterate()?;
    let (mut steps, mut wall, mut physics, mut forward, mut update) = (0u64, 0.0, 0.0, 0.0, 0.0);
    for _ in 0..iterations.max(1) {
        let s = t.iterate()?;
        steps += (cfg.ppo.rollout_steps * cfg.env.num_envs) as u64;
        wall += s.iter_s;
        physics += s.physics_cpu_s / threads as f64;
        forward += s.forward_s;
        update += s.update_s;
    }
    let wall = wall.max(1e-9);
    let trainer = steps as f64 / wall;
    Ok(BenchReport {
        physics: cfg.env.physics.name(),
        physics_dt_s: cfg.env.physics_dt_s,
        decimation: shared.decimation,
        threads,
        floor_policy_steps_per_s: floor,
        floor_us_per_physics_step: us_per_step,
        num_envs: cfg.env.num_envs,
        iterations: iterations.max(1),
        trainer_env_steps_per_s: trainer,
        trainer_to_floor: trainer / floor.max(1e-9),
        split: Split {
            physics: physics / wall,
            forward: forward / wall,
            update: update / wall,
            other: ((wall - physics - forward - update) / wall).max(0.0),
        },
    })
}
