//! `doggy-rt`: run the runtime, print and save its timing report.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use doggy_rt::config::{RuntimeConfig, DEFAULT_CONFIG};
use doggy_rt::report::{Report, Saved};
use doggy_rt::run::{self, Backend, StartOptions};
use doggy_sched::StopFlag;

#[derive(Parser)]
#[command(
    name = "doggy-rt",
    version,
    about = "Zero-copy real-time control runtime for quadruped manipulation"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the PD, policy, perception and camera tasks on a backend.
    Start(StartArgs),
    /// Print the built-in default configuration.
    DefaultConfig,
    /// Check a policy before a robot moves: load model and spec, run it on synthetic
    /// observations, print shapes, per-term ranges, action ranges and step time.
    Check {
        /// Policy spec (TOML beside its ONNX file).
        #[arg(long, value_name = "SPEC")]
        policy: PathBuf,
    },
    /// Print a saved report (`--report DIR` of `start`) and re-render its report.html from the
    /// saved files; with two directories, compare the runs side by side.
    Report {
        /// Report directory.
        dir: PathBuf,
        /// A second report directory to compare against the first.
        other: Option<PathBuf>,
    },
}

#[derive(clap::Args)]
struct StartArgs {
    /// Robot backend.
    #[arg(long, value_enum)]
    backend: Backend,
    /// TOML configuration; what it names overrides the built-in default.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seconds to run (executor time); without it, run until Ctrl-C or SIGTERM.
    #[arg(long)]
    duration: Option<f64>,
    /// Lockstep: virtual time, one thread, as fast as possible, deterministic.
    #[arg(long)]
    lockstep: bool,
    /// Seed for scenarios and modelled latencies.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Do not render the camera.
    #[arg(long)]
    no_camera: bool,
    /// Instance prefix of every iceoryx2 service name.
    #[arg(long, default_value = "doggy")]
    instance: String,
    /// Write DIR/report.json.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Robot MJCF to use instead of the built-in model (MuJoCo backend).
    #[arg(long, value_name = "PATH")]
    mjcf: Option<PathBuf>,
    /// Scenario (MuJoCo backend): hanging, swing, or one defined in the config.
    #[arg(long)]
    scenario: Option<String>,
    /// Write the camera's frames to a video file (needs ffmpeg).
    #[arg(long, value_name = "PATH")]
    record_video: Option<PathBuf>,
    /// Learned policy spec (TOML beside its ONNX file) for the policy slot; without it the
    /// stand policy runs.
    #[arg(long, value_name = "SPEC")]
    policy: Option<PathBuf>,
}

fn start(args: StartArgs) -> Result<()> {
    let (mut config, config_source) = match &args.config {
        Some(path) => (RuntimeConfig::load(path)?, path.display().to_string()),
        None => (
            RuntimeConfig::default_config(),
            "<built-in default>".to_string(),
        ),
    };
    if let Some(mjcf) = args.mjcf {
        config.mujoco.mjcf = Some(mjcf);
    }
    if let Some(scenario) = args.scenario {
        config.mujoco.scenario = scenario;
    }
    let opts = StartOptions {
        backend: args.backend,
        config,
        config_source,
        duration_s: args.duration,
        lockstep: args.lockstep,
        seed: args.seed,
        no_camera: args.no_camera,
        instance: args.instance,
        report_dir: args.report,
        record_video: args.record_video,
        policy: args.policy,
    };
    let stop = StopFlag::new();
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.raise())
        .context("cannot install the Ctrl-C / SIGTERM handler")?;
    eprintln!(
        "doggy-rt: starting {} on {} ({}), instance `{}`{}",
        run::mode_name(opts.lockstep),
        opts.backend.as_str(),
        opts.config_source,
        opts.instance,
        opts.duration_s
            .map_or(" until Ctrl-C".to_string(), |d| format!(", {d} s"))
    );
    let outcome = run::start(&opts, &stop)?;
    let saved = Saved::from_run(&opts, &outcome);
    print!("{}", saved.report.table());
    if let Some(dir) = &opts.report_dir {
        let path = saved.write(dir)?;
        println!(
            "report: {} (and {} beside it)",
            path.display(),
            doggy_rt::report::REPORT_HTML
        );
    }
    Ok(())
}

fn report(dir: PathBuf, other: Option<PathBuf>) -> Result<()> {
    let a = Saved::load(&dir)?;
    match other {
        None => {
            print!("{}", a.report.table());
            let html = a.write_html(&dir)?;
            println!("re-rendered {}", html.display());
        }
        Some(other) => {
            let b = Saved::load(&other)?;
            print!(
                "{}",
                Report::compare(
                    &a.report,
                    &b.report,
                    &dir.display().to_string(),
                    &other.display().to_string()
                )
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("DOGGY_LOG")
                .unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_target(false)
        .without_time()
        .init();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Start(args) => start(args),
        Command::Report { dir, other } => report(dir, other),
        Command::DefaultConfig => {
            print!("{DEFAULT_CONFIG}");
            Ok(())
        }
        Command::Check { policy } => doggy_policy::check(&policy)
            .map(|report| print!("{report}"))
            .with_context(|| format!("policy check of {}", policy.display())),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
