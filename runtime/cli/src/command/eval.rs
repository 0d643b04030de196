//! `doggy-rt eval`: the paper's catch protocol (Table I) on a policy, in lockstep.

use std::path::PathBuf;

use anyhow::Result;
use doggy_app::run::{self, PerceptionMode};

use super::{load_config, mujoco_flags, one_of};

/// `doggy-rt eval` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Policy spec; without it the built-in stand policy is scored (a baseline).
    #[arg(long, value_name = "SPEC")]
    policy: Option<PathBuf>,
    /// Ball heights, m, comma-separated.
    #[arg(long, default_value = "0.5,0.7,0.9")]
    heights: String,
    /// Trials per height.
    #[arg(long, default_value_t = 20)]
    trials: usize,
    /// Seed of every trial's layout and noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// camera: the detector on rendered frames; truth: ground truth through the modelled
    /// camera (fast; what training sees).
    #[arg(long, value_parser = one_of::<PerceptionMode>(PerceptionMode::NAMES),
          default_value = "truth")]
    perception: PerceptionMode,
    /// Trials run in parallel (default: one per core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Robot MJCF instead of the built-in model.
    #[arg(long, value_name = "PATH")]
    mjcf: Option<PathBuf>,
    /// MuJoCo contact settings: fast (legged RL's) or accurate (the model file's); overrides
    /// `[mujoco] physics` (the sim2sim row of a policy is its score in the other profile).
    #[arg(long, value_name = "PROFILE")]
    physics: Option<doggy_mujoco::PhysicsProfile>,
    /// Runtime configuration (TOML; [eval.rules], [eval.layout], [truth_perception] …).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output directory for eval.json and eval.html.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// `doggy-rt eval`.
pub fn run(args: Args) -> Result<()> {
    use std::io::IsTerminal;
    let (mut config, config_source) = load_config(args.config.as_deref())?;
    mujoco_flags(&mut config, args.mjcf, args.physics);
    let jobs = args
        .jobs
        .unwrap_or_else(|| run::usable_cores().len().max(1));
    let opts = doggy_app::eval::EvalOptions {
        policy: args.policy,
        heights: doggy_app::eval::parse_heights(&args.heights)?,
        trials: args.trials,
        seed: args.seed,
        perception: args.perception,
        jobs,
        config,
        config_source,
        out: args.out.clone(),
        progress: std::io::stderr().is_terminal(),
    };
    let report = doggy_app::eval::eval(&opts)?;
    print!("{}", report.table());
    println!(
        "wrote {} and {}",
        args.out.join("eval.json").display(),
        args.out.join("eval.html").display()
    );
    Ok(())
}
