//! doggy-train: trains Playful DoggyBot policies with PPO in doggy-rt's own MuJoCo model, on
//! an ordinary CPU, and exports them for the runtime.
//!
//! What the policy is trained on is what the runtime runs: each environment ([`env`]) is the
//! runtime's MuJoCo backend (built-in Go2 + gripper + ball, 30 N·m cap, grasp and ball-return
//! PD), its PD law and safety supervisor at 500 Hz (a trip ends the episode), its observation
//! builder on the deploy spec (`policies/doggybot_catch_*.toml`), and the ground-truth
//! perception of `doggy-rt eval --perception truth` (field of view, 0.03–0.08 s in-order
//! latency, noise, dropouts), ticked on the lockstep executor's timeline. No bus, no threads
//! per task: environments are stepped in parallel over the cores.
//!
//! - [`bench`]: the physics floor and the trainer's rate, measured in one run;
//! - [`config`]: the TOML configuration (defaults for everything, unknown keys refused);
//! - [`env`]: one environment, its episodes (Walk: follow a velocity command; Catch: go for a
//!   hanging ball), rewards (the paper's goal-oriented terms and legged_gym's regularisers),
//!   the height curriculum;
//! - [`net`]: MLP / GRU actor, asymmetric MLP critic, observation normalisation, Adam (candle);
//! - [`ppo`]: rollouts, GAE, the clipped PPO update with an adaptive learning rate;
//! - [`export`]: ONNX (normalisation folded in) + spec, checked against tract;
//! - [`run`]: a training run on disk — checkpoints, resume, metrics CSV, learning-curve HTML.
//!
//! ```no_run
//! let cfg = doggy_train::config::TrainConfig::load("policies/train/configs/catch_mlp.toml".as_ref())?;
//! let mut trainer = doggy_train::ppo::Trainer::new(cfg)?;
//! let stats = trainer.iterate()?;
//! println!("{} env steps, {:.0} steps/s", stats.env_steps, stats.steps_per_s);
//! # Ok::<(), doggy_train::TrainError>(())
//! ```
#![warn(missing_docs)]

pub mod bench;
pub mod config;
pub mod env;
pub mod export;
pub mod net;
pub mod ppo;
pub mod run;
pub mod schedule;

use std::path::PathBuf;

/// Why training could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A file could not be read or written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        reason: String,
    },
    /// The configuration is not valid.
    #[error("training config {path}: {reason}")]
    Config {
        /// The file (or section).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The deploy spec cannot be used.
    #[error("policy spec: {0}")]
    Spec(String),
    /// The simulator could not be set up.
    #[error("simulator: {0}")]
    Sim(String),
    /// A tensor operation failed.
    #[error("tensor: {0}")]
    Tensor(#[from] candle_core::Error),
    /// A checkpoint does not fit this configuration.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint.
        path: PathBuf,
        /// Why it does not fit.
        reason: String,
    },
}
