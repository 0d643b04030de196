//! `doggy-train bench`: the two numbers that say whether training is at its floor, measured
//! in one run on the same machine state — the training model's bare physics rate on every
//! worker thread (random PD targets at the policy rate, nothing else), and the trainer's own
//! rate over a few PPO iterations with where its time goes.
//!
//! A config that trains a share of its environments on the accurate contacts
//! (`env.accurate_fraction`) trains on a mix, and its floor is the mix's: both profiles are
//! measured and combined by the share of steps each takes (the time per step adds, so the
//! rates combine harmonically). The fast profile's own floor is printed beside it.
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
use doggy_mujoco::{MujocoBackend, MujocoConfig, PhysicsProfile};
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
    /// The PPO update (overlapped: the time it ran beside the rollout, so the shares can
    /// sum past 1 and `other` is what is left, if anything).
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
    /// Bare physics of the config's contact profile (`env.physics`), all threads: policy
    /// steps per second.
    pub floor_policy_steps_per_s: f64,
    /// Bare physics: mean wall time of one `mj_step` of that profile, µs (per thread).
    pub floor_us_per_physics_step: f64,
    /// Share of the environments on the accurate contacts (`env.accurate_fraction`).
    pub accurate_fraction: f64,
    /// Bare physics of the accurate contacts at the training step, all threads (0 when no
    /// environment trains on them: not measured).
    pub floor_accurate_policy_steps_per_s: f64,
    /// The floor of what the trainer steps: the two profiles mixed by `accurate_fraction`.
    pub floor_mix_policy_steps_per_s: f64,
    /// Environments of the trainer.
    pub num_envs: usize,
    /// Timed trainer iterations.
    pub iterations: u64,
    /// The trainer, rollout and update: environment (policy) steps per second.
    pub trainer_env_steps_per_s: f64,
    /// `trainer_env_steps_per_s / floor_mix_policy_steps_per_s`: the trainer against the
    /// physics it actually steps.
    pub trainer_to_floor: f64,
    /// Whether the config runs the update beside the next rollout (`ppo.overlap_update`);
    /// `trainer_env_steps_per_s` and the split are that mode's.
    pub overlap_update: bool,
    /// The trainer with the update after the rollout.
    pub sequential_env_steps_per_s: f64,
    /// The trainer with the update beside the next rollout.
    pub overlapped_env_steps_per_s: f64,
    /// Cores the trainer kept busy over its iterations (process CPU time ÷ wall time).
    pub cores_busy: f64,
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
        if self.accurate_fraction > 0.0 {
            writeln!(
                f,
                "         {:>8.0} policy steps/s on the accurate contacts; {:.0} % of the envs \
                 on them: {:.0} policy steps/s",
                self.floor_accurate_policy_steps_per_s,
                self.accurate_fraction * 100.0,
                self.floor_mix_policy_steps_per_s
            )?;
        }
        writeln!(
            f,
            "trainer: {:>8.0} env steps/s = {:.2}× the floor ({} envs, {} iterations)",
            self.trainer_env_steps_per_s, self.trainer_to_floor, self.num_envs, self.iterations
        )?;
        writeln!(
            f,
            "         update after the rollout {:.0}, beside the next one {:.0} env steps/s \
             (config: {}); {:.2} of {} cores busy",
            self.sequential_env_steps_per_s,
            self.overlapped_env_steps_per_s,
            if self.overlap_update {
                "beside"
            } else {
                "after"
            },
            self.cores_busy,
            self.threads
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
    physics: PhysicsProfile,
    seed: u64,
    dur: Duration,
) -> Result<(u64, u64, Duration), TrainError> {
    let mcfg = MujocoConfig {
        physics,
        ..training_mujoco_config(&cfg.env)
    };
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

/// Bare physics of one contact profile on every thread at once for `dur`: (policy steps
/// per second summed over the threads, mean µs per `mj_step`).
fn physics_floor(
    cfg: &TrainConfig,
    shared: &EnvShared,
    physics: PhysicsProfile,
    threads: usize,
    dur: Duration,
) -> Result<(f64, f64), TrainError> {
    let per_thread = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|i| {
                s.spawn(move || physics_floor_one(cfg, shared, physics, cfg.seed + i as u64, dur))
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
    let rate: f64 = per_thread
        .iter()
        .map(|(p, _, t)| *p as f64 / t.as_secs_f64())
        .sum();
    let us_per_step = per_thread
        .iter()
        .map(|(_, n, t)| t.as_secs_f64() * 1e6 / (*n).max(1) as f64)
        .sum::<f64>()
        / per_thread.len() as f64;
    Ok((rate, us_per_step))
}

/// The rate of environments of which a share `accurate_fraction` steps at `accurate` and
/// the rest at `fast` (each step's time adds).
pub fn mixed_rate(fast: f64, accurate: f64, accurate_fraction: f64) -> f64 {
    if accurate_fraction <= 0.0 {
        return fast;
    }
    1.0 / ((1.0 - accurate_fraction) / fast.max(1e-9) + accurate_fraction / accurate.max(1e-9))
}

/// Measure the floor (`physics_s` seconds on every thread at once, per contact profile the
/// config trains on), then the trainer (one warm-up iteration, then `iterations` timed ones).
pub fn run(cfg: &TrainConfig, iterations: u64, physics_s: f64) -> Result<BenchReport, TrainError> {
    let shared = EnvShared::from_config(cfg)?;
    let threads = rayon::current_num_threads().max(1);
    let dur = Duration::from_secs_f64(physics_s.clamp(0.1, 600.0));
    let (floor, us_per_step) = physics_floor(cfg, &shared, cfg.env.physics, threads, dur)?;
    let accurate_fraction = cfg.env.accurate_fraction;
    let floor_accurate = if accurate_fraction > 0.0 {
        physics_floor(cfg, &shared, PhysicsProfile::Accurate, threads, dur)?.0
    } else {
        0.0
    };
    let floor_mix = mixed_rate(floor, floor_accurate, accurate_fraction);

    let sequential = measure_trainer(cfg, false, iterations, threads)?;
    let overlapped = measure_trainer(cfg, true, iterations, threads)?;
    let mine = if cfg.ppo.overlap_update {
        &overlapped
    } else {
        &sequential
    };
    Ok(BenchReport {
        physics: cfg.env.physics.name(),
        physics_dt_s: cfg.env.physics_dt_s,
        decimation: shared.decimation,
        threads,
        floor_policy_steps_per_s: floor,
        floor_us_per_physics_step: us_per_step,
        accurate_fraction,
        floor_accurate_policy_steps_per_s: floor_accurate,
        floor_mix_policy_steps_per_s: floor_mix,
        num_envs: cfg.env.num_envs,
        iterations: iterations.max(1),
        overlap_update: cfg.ppo.overlap_update,
        trainer_env_steps_per_s: mine.rate,
        trainer_to_floor: mine.rate / floor_mix.max(1e-9),
        sequential_env_steps_per_s: sequential.rate,
        overlapped_env_steps_per_s: overlapped.rate,
        cores_busy: mine.cores_busy,
        split: mine.split.clone(),
    })
}

/// The trainer's rate in one mode (update after the rollout, or beside the next one).
struct TrainerMeasure {
    rate: f64,
    cores_busy: f64,
    split: Split,
}

/// Build a trainer of `cfg` in the given mode, run one warm-up iteration (in the overlapped
/// mode it collects the first batch), then time `iterations`.
fn measure_trainer(
    cfg: &TrainConfig,
    overlap: bool,
    iterations: u64,
    threads: usize,
) -> Result<TrainerMeasure, TrainError> {
    let mut cfg = cfg.clone();
    cfg.ppo.overlap_update = overlap;
    let mut t = Trainer::new(cfg.clone())?;
    t.iterate()?;
    let (mut steps, mut wall, mut physics, mut forward, mut update) = (0u64, 0.0, 0.0, 0.0, 0.0);
    let mut cpu = 0.0;
    for _ in 0..iterations.max(1) {
        let s = t.iterate()?;
        cpu += s.rollout_cpu_s + s.update_cpu_s;
        steps += (cfg.ppo.rollout_steps * cfg.env.num_envs) as u64;
        wall += s.iter_s;
        physics += s.physics_cpu_s / threads as f64;
        forward += s.forward_s;
        update += s.update_s;
    }
    let wall = f64::max(wall, 1e-9);
    Ok(TrainerMeasure {
        rate: steps as f64 / wall,
        cores_busy: cpu / wall,
        split: Split {
            physics: physics / wall,
            forward: forward / wall,
            update: update / wall,
            other: ((wall - physics - forward - update) / wall).max(0.0),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::mixed_rate;

    #[test]
    fn a_mix_of_profiles_runs_at_the_harmonic_rate_of_its_shares() {
        // A quarter of the steps at a third of the speed: each step costs 0.75 × 1 + 0.25 × 3
        // = 1.5 fast steps.
        assert!((mixed_rate(9000.0, 3000.0, 0.25) - 6000.0).abs() < 1e-6);
        assert_eq!(
            mixed_rate(9000.0, 0.0, 0.0),
            9000.0,
            "no accurate envs: the fast floor"
        );
        assert!((mixed_rate(9000.0, 3000.0, 1.0) - 3000.0).abs() < 1e-6);
    }
}
