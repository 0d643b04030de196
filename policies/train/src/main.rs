//! `doggy-train`: train a DoggyBot policy (PPO, CPU) and export it for doggy-rt.
//!
//! ```text
//! doggy-train train --config policies/train/configs/catch_mlp.toml --out runs/catch_mlp [--resume]
//! doggy-train export --config policies/train/configs/catch_mlp.toml --run runs/catch_mlp --to policies
//! doggy-train bench --config policies/train/configs/catch_mlp_fast.toml --json
//! ```

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use doggy_train::config::TrainConfig;
use doggy_train::export::export;
use doggy_train::ppo::{IterStats, Trainer};
use doggy_train::run::RunDir;

#[derive(Parser)]
#[command(
    name = "doggy-train",
    about = "Train DoggyBot policies in doggy-rt's MuJoCo model and export them"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train (or resume) a run; checkpoints, metrics and exports go to --out.
    Train {
        /// Training configuration (TOML).
        #[arg(long)]
        config: PathBuf,
        /// Run directory.
        #[arg(long)]
        out: PathBuf,
        /// Continue the checkpoint in --out (refused without this flag, so a run is never
        /// overwritten by accident).
        #[arg(long)]
        resume: bool,
        /// Override `budget.iterations`.
        #[arg(long)]
        iterations: Option<u64>,
        /// Worker threads (default: the config's `threads`, 0 = one per core).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Measure, in one run, the training model's bare physics floor on every core and the
    /// trainer's own rate with its split (physics / forward / update / other).
    Bench {
        /// The training configuration to measure.
        #[arg(long)]
        config: PathBuf,
        /// Trainer iterations to time (after one warm-up iteration).
        #[arg(long, default_value_t = 3)]
        iterations: u64,
        /// Seconds of bare physics per measurement.
        #[arg(long, default_value_t = 5.0)]
        physics_s: f64,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Export a run's checkpoint as `<name>.onnx` + `<name>.toml` and check it with tract.
    Export {
        /// The configuration the run was trained with.
        #[arg(long)]
        config: PathBuf,
        /// Run directory (with checkpoint.json).
        #[arg(long)]
        run: PathBuf,
        /// Where to write the policy (e.g. `policies`).
        #[arg(long)]
        to: PathBuf,
    },
}

fn header(cfg_path: &Path, t: &Trainer) -> String {
    format!(
        "{} — trained by doggy-train (PPO, {:?} actor) in doggy-rt's built-in MuJoCo model.\n\
         config {}, seed {}, {} iterations, {} environment steps, {:.2} h of training.\n\
         Retrain: doggy-train train --config {} --out runs/{}\n\
         Check: doggy-rt check --policy <this file>; score: doggy-rt eval --policy <this file>",
        t.cfg.name,
        t.backbone(),
        cfg_path.display(),
        t.cfg.seed,
        t.iteration,
        t.env_steps,
        t.wall_before_s / 3600.0,
        cfg_path.display(),
        t.cfg.name,
    )
}

fn export_now(cfg_path: &Path, t: &mut Trainer, dir: &Path) -> Result<()> {
    let obs = t
        .sample_observations(50, 4)
        .context("collecting observations for the export check")?;
    let name = t.cfg.name.clone();
    let r = export(t, dir, &name, &obs, &header(cfg_path, t))?;
    eprintln!(
        "export: {} ({} observations compared with tract: max |Δaction| {:.2e})",
        r.onnx.display(),
        r.compared,
        r.max_abs_error
    );
    if r.max_abs_error > 1e-3 {
        bail!(
            "the exported ONNX disagrees with the trainer by {:.3e} (> 1e-3)",
            r.max_abs_error
        );
    }
    Ok(())
}

fn line(s: &IterStats) -> String {
    format!(
        "it {:>5} | {:>6.2}M steps | {:>5.0} st/s | ret {:>7.2} | catch {:>4.2} ok {:>4.2} | fall {:>4.2} | lvl {:>4.1}/{:>2} | walk err {:>4.2} | σ {:.2} lr {:.1e}",
        s.iteration,
        s.env_steps as f64 / 1e6,
        s.steps_per_s,
        s.mean_return,
        s.caught_rate,
        s.success_rate,
        s.fall_rate,
        s.mean_level,
        s.max_level,
        s.walk_vx_rmse,
        s.action_std,
        s.learning_rate
    ) + &format!(
        " | ends {}",
        s.end_causes
            .iter()
            .take(3)
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

fn train(
    config: &Path,
    out: &Path,
    resume: bool,
    iterations: Option<u64>,
    threads: Option<usize>,
) -> Result<()> {
    let mut cfg = TrainConfig::load(config)?;
    if let Some(n) = iterations {
        cfg.budget.iterations = n;
    }
    let threads = threads.unwrap_or(cfg.threads);
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .context("starting the worker threads")?;
    let run = RunDir::create(out)?;
    if run.has_checkpoint() && !resume {
        bail!(
            "{} already holds a checkpoint: pass --resume to continue it, or choose another --out",
            out.display()
        );
    }
    if resume && !run.has_checkpoint() {
        bail!("--resume: {} holds no checkpoint", out.display());
    }
    eprintln!(
        "doggy-train: {} envs, {:?} actor, spec {}",
        cfg.env.num_envs,
        cfg.network.backbone,
        cfg.spec_path().display()
    );
    let mut t = Trainer::new(cfg.clone())?;
    if resume {
        let meta = run.load(&mut t)?;
        run.truncate_metrics(meta.iteration)?;
        eprintln!(
            "resumed at iteration {} ({} env steps, {:.2} h)",
            meta.iteration,
            meta.env_steps,
            meta.wall_s / 3600.0
        );
    }
    let used = toml::to_string(&cfg).context("serialising the configuration")?;
    std::fs::write(out.join("config.toml"), used)
        .with_context(|| format!("writing {}", out.join("config.toml").display()))?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let tty = std::io::stderr().is_terminal();
    let bar = if tty {
        let b = indicatif::ProgressBar::new(cfg.budget.iterations);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} iterations, eta {eta} | {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_position(t.iteration);
        Some(b)
    } else {
        None
    };
    let export_dir = out.join("export");
    while t.iteration < cfg.budget.iterations && !stop.load(Ordering::SeqCst) {
        let s = t.iterate()?;
        run.append_metrics(&s)?;
        match &bar {
            Some(b) => {
                b.set_position(s.iteration);
                b.set_message(line(&s));
            }
            None => {
                if s.iteration % 5 == 0 || s.iteration == 1 {
                    eprintln!("{}", line(&s));
                }
            }
        }
        if cfg.eval.every > 0 && s.iteration % cfg.eval.every == 0 {
            let e = t.evaluate()?;
            run.append_eval(&t, &e)?;
            eprintln!(
                "eval it {} (deterministic): catch {} | walk {:.2} m/s (cmd {:.2}), falls {:.2}",
                s.iteration,
                e.success_by_height
                    .iter()
                    .map(|(h, ok)| format!("{h:.2} m {ok:.2}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                e.walk_vx,
                cfg.eval.walk_vx,
                e.walk_fall_rate
            );
        }
        if s.iteration % cfg.budget.save_every == 0 {
            run.save(&t)?;
            export_now(config, &mut t, &export_dir)?;
            run.render_curves(&cfg.name)?;
        }
    }
    if let Some(b) = &bar {
        b.finish();
    }
    run.save(&t)?;
    export_now(config, &mut t, &export_dir)?;
    let html = run.render_curves(&cfg.name)?;
    eprintln!(
        "{} at iteration {}: checkpoint in {}, learning curve {}",
        if stop.load(Ordering::SeqCst) {
            "stopped"
        } else {
            "done"
        },
        t.iteration,
        out.display(),
        html.display()
    );
    Ok(())
}

fn export_cmd(config: &Path, run_dir: &Path, to: &Path) -> Result<()> {
    let cfg = TrainConfig::load(config)?;
    let run = RunDir::create(run_dir)?;
    if !run.has_checkpoint() {
        bail!("{} holds no checkpoint", run_dir.display());
    }
    let mut t = Trainer::new(cfg)?;
    run.load(&mut t)?;
    export_now(config, &mut t, to)
}

fn main() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Train {
            config,
            out,
            resume,
            iterations,
            threads,
        } => train(&config, &out, resume, iterations, threads),
        Cmd::Export { config, run, to } => export_cmd(&config, &run, &to),
        Cmd::Bench {
            config,
            iterations,
            physics_s,
            json,
        } => {
            let cfg = TrainConfig::load(&config)?;
            let r = doggy_train::bench::run(&cfg, iterations, physics_s)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!("{r}");
            }
            Ok(())
        }
    }
}
