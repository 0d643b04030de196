//! `doggy-rt`: run the runtime, print and save its timing report.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use doggy_app::config::{RuntimeConfig, DEFAULT_CONFIG};
use doggy_app::report::{Report, Saved};
use doggy_app::run::{self, Backend, StartOptions};
use doggy_sched::StopFlag;

// Threads that opt in (the policy task, whose ONNX engine allocates per run) are served from
// recycled pools: no system-allocator call in their loop after warm-up. Every other thread
// goes straight to the system allocator.
#[global_allocator]
static ALLOCATOR: doggy_pool_alloc::PoolAllocator = doggy_pool_alloc::PoolAllocator;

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

/// `doggy-rt graph --format`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum GraphFormat {
    /// One line per topic, then one per task.
    Text,
    /// Graphviz (`| dot -Tsvg`).
    Dot,
    /// Mermaid flowchart (renders in GitHub markdown).
    Mermaid,
}

#[derive(Subcommand)]
enum Command {
    /// Run the PD, policy, perception and camera tasks on a backend.
    Start(StartArgs),
    /// Print the built-in default configuration.
    DefaultConfig,
    /// Print the task graph `start` would run: every task's ports and the topic each is
    /// wired to, with the edges' sizing.
    Graph {
        /// TOML configuration (its `[graph]` and `[schedule]` sections shape the graph).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Output format.
        #[arg(long, value_enum, default_value_t = GraphFormat::Text)]
        format: GraphFormat,
        /// Learned policy spec (the policy slot's kind).
        #[arg(long, value_name = "SPEC")]
        policy: Option<PathBuf>,
        /// What fills the perception slot.
        #[arg(long, value_enum, default_value_t = run::PerceptionMode::Camera)]
        perception: run::PerceptionMode,
        /// Without the camera task.
        #[arg(long)]
        no_camera: bool,
    },
    /// Check a policy before a robot moves: load model and spec, run it on synthetic
    /// observations, print shapes, per-term ranges, action ranges and step time.
    Check {
        /// Policy spec (TOML beside its ONNX file).
        #[arg(long, value_name = "SPEC")]
        policy: PathBuf,
        /// Replay inputs recorded by `doggy-rt record-inputs` instead of synthetic ones.
        #[arg(long, value_name = "FILE")]
        inputs: Option<PathBuf>,
    },
    /// Record what a running runtime's policy is fed (newest LowState, Target, Command once
    /// per period) for `doggy-rt check --inputs`.
    RecordInputs {
        /// Instance of the running runtime.
        #[arg(long, default_value = "doggy")]
        instance: String,
        /// Seconds to record.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// Records per second (the policy rate).
        #[arg(long, default_value_t = 50.0)]
        rate: f64,
        /// Output file.
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
    /// Clear a latched safety trip (damping) in a running runtime: sends one operator reset
    /// if the robot is damped and prints the PD loop's answer. Fails when the fault is still
    /// there or nothing runs on the instance.
    Reset {
        /// Instance of the running runtime.
        #[arg(long, default_value = "doggy")]
        instance: String,
        /// Seconds to wait for the PD loop's answer.
        #[arg(long, default_value_t = 2.0)]
        timeout: f64,
    },
    /// One schedule slot in a process of its own (spawned by `start --isolate`).
    #[command(hide = true)]
    Task {
        /// `policy` or `perception`.
        name: String,
        /// Instance prefix of every iceoryx2 service name.
        #[arg(long)]
        instance: String,
        /// The runtime's configuration file.
        #[arg(long)]
        config: Option<PathBuf>,
        /// The runtime's policy spec.
        #[arg(long, value_name = "SPEC")]
        policy: Option<PathBuf>,
        /// Write the task's scheduling policy and traces here when it stops.
        #[arg(long, value_name = "FILE")]
        stats: Option<PathBuf>,
        /// The runtime's pid: die with it.
        #[arg(long)]
        parent_pid: Option<i32>,
    },
    /// Go2 emulator: the robot's side of unitree_sdk2's DDS topics (rt/lowstate out,
    /// rt/lowcmd in), backed by the MuJoCo backend.
    Go2Sim(doggy_go2_sim::Go2SimArgs),
    /// Score a policy on the paper's catch protocol: lockstep trials per ball height, success
    /// rates with 95 % intervals against Table I → table, DIR/eval.json, DIR/eval.html.
    Eval(EvalArgs),
    /// Send an operator command to a running runtime: MODE (stand, walk, catch, stop) and an
    /// optional velocity VX VY YAW (m/s, m/s, rad/s, body frame).
    #[command(name = "command")]
    Order {
        /// Instance of the running runtime.
        #[arg(long, default_value = "doggy")]
        instance: String,
        /// stand, walk, catch or stop.
        mode: String,
        /// Forward speed, m/s.
        #[arg(allow_negative_numbers = true)]
        vx: Option<f32>,
        /// Lateral speed (+ left), m/s.
        #[arg(allow_negative_numbers = true)]
        vy: Option<f32>,
        /// Yaw rate (+ counter-clockwise), rad/s.
        #[arg(allow_negative_numbers = true)]
        yaw: Option<f32>,
        /// Hold the command this long (re-sent at 10 Hz), then send stand. Without it the
        /// command is sent once and stays in force.
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
    },
    /// Drive a running runtime from the keyboard (keys shown on screen; piped standard input
    /// is read as key presses) and a Linux gamepad when one is present.
    Teleop {
        /// Instance of the running runtime.
        #[arg(long, default_value = "doggy")]
        instance: String,
        /// Joystick device (default: the first /dev/input/js*).
        #[arg(long, value_name = "PATH")]
        gamepad: Option<PathBuf>,
        /// Do not look for a gamepad.
        #[arg(long)]
        no_gamepad: bool,
    },
    /// Record every topic of a running instance to MCAP (Foxglove), beside it, until
    /// --duration, Ctrl-C or the instance stops.
    Record {
        /// Instance of the running runtime.
        #[arg(long, default_value = "doggy")]
        instance: String,
        /// Output file (.mcap).
        #[arg(long, value_name = "PATH")]
        out: PathBuf,
        /// Seconds to record; without it, until Ctrl-C.
        #[arg(long)]
        duration: Option<f64>,
        /// TOML configuration for `[record]` (image rate, transform rate).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Overwrite `--out` if it exists (refused otherwise: a recording is never lost).
        #[arg(long)]
        force: bool,
    },
    /// Re-run a policy on the inputs an MCAP recording holds and compare its actions with the
    /// recorded ones (exit 1 when they differ by more than --tolerance).
    Replay {
        /// Recording (`start --record`).
        path: PathBuf,
        /// Policy spec (TOML beside its ONNX file).
        #[arg(long, value_name = "SPEC")]
        policy: PathBuf,
        /// Largest |Δq*| accepted, rad.
        #[arg(long, default_value_t = 1e-5)]
        tolerance: f64,
    },
    /// Live monitor of a running instance: task rates, wakeup latency, misses, safety, robot.
    Top {
        /// Instance of the running runtime.
        #[arg(long, default_value = "doggy")]
        instance: String,
        /// Print one snapshot and exit.
        #[arg(long)]
        once: bool,
        /// Seconds of history the figures cover.
        #[arg(long, default_value_t = 2.0)]
        window: f64,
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
    /// MuJoCo contact settings: fast (legged RL's) or accurate (the model file's); overrides
    /// `[mujoco] physics`.
    #[arg(long, value_name = "PROFILE")]
    physics: Option<doggy_mujoco::PhysicsProfile>,
    /// Scenario (MuJoCo backend): hanging, swing, or one defined in the config.
    #[arg(long)]
    scenario: Option<String>,
    /// Write a video (needs ffmpeg): a chase camera following the robot by default, see
    /// `[video]`.
    #[arg(long, value_name = "PATH")]
    record_video: Option<PathBuf>,
    /// Record every topic to an MCAP file (Foxglove), off the real-time path.
    #[arg(long, value_name = "PATH")]
    record: Option<PathBuf>,
    /// Overwrite the `--record` file if it exists (refused otherwise).
    #[arg(long, requires = "record")]
    force: bool,
    /// Learned policy spec (TOML beside its ONNX file) for the policy slot; without it the
    /// stand policy runs.
    #[arg(long, value_name = "SPEC")]
    policy: Option<PathBuf>,
    /// Run the policy and perception tasks as separate, supervised processes (restarted if
    /// they die); real time only. See docs/isolation.md.
    #[arg(long)]
    isolate: bool,
    /// Go2: network interface wired to the robot (simulator: lo).
    #[arg(long, value_name = "IF")]
    network_interface: Option<String>,
    /// Go2: DDS domain id (robot 0, simulator 1).
    #[arg(long, value_name = "N")]
    domain: Option<u32>,
    /// Go2: publish LowCmd on rt/lowcmd. Without it, a dry run publishes on a dry-run topic.
    #[arg(long)]
    live: bool,
    /// Go2: stand up as soon as the robot answers and hand over to the policy after the
    /// hold, without the remote.
    #[arg(long)]
    auto: bool,
    /// What produces the Target topic: the camera detector, or the simulator's ground truth
    /// through the modelled camera (MuJoCo only).
    #[arg(long, value_enum, default_value_t = run::PerceptionMode::Camera)]
    perception: run::PerceptionMode,
    /// Operator command held for the run: MODE[:VX,VY,YAW], e.g. walk:0.5,0,0 or catch
    /// (replaces the config's [[command]] schedule).
    #[arg(long, value_name = "MODE[:VX,VY,YAW]")]
    command: Option<doggy_operator::OperatorCommand>,
}

#[derive(clap::Args)]
struct EvalArgs {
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
    #[arg(long, value_enum, default_value_t = run::PerceptionMode::Truth)]
    perception: run::PerceptionMode,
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

fn start(args: StartArgs) -> Result<()> {
    let (mut config, config_source) = load_config(&args.config)?;
    if let Some(mjcf) = args.mjcf {
        config.mujoco.mjcf = Some(mjcf);
    }
    if let Some(physics) = args.physics {
        config.mujoco.physics = physics;
    }
    if let Some(scenario) = args.scenario {
        config.mujoco.scenario = scenario;
    }
    if let Some(interface) = args.network_interface {
        config.go2.network_interface = interface;
    }
    if let Some(domain) = args.domain {
        config.go2.domain = domain;
    }
    config.go2.live = args.live;
    config.go2.auto |= args.auto;
    if args.backend != Backend::Go2 && (args.live || args.auto) {
        anyhow::bail!("--live and --auto are options of --backend go2");
    }
    if let Some(path) = &args.record {
        refuse_overwrite(path, args.force, "--record")?;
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
        record: args.record,
        record_video: args.record_video,
        policy: args.policy,
        perception: args.perception,
        command: args.command,
        kinds: doggy_app::wiring::TaskKinds::shipped(),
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
    let outcome = if args.isolate {
        let iso = doggy_app::supervisor::IsolateOptions {
            exe: std::env::current_exe().context("cannot find the doggy-rt executable")?,
            config: args.config.clone(),
            policy: opts.policy.clone(),
        };
        run::start_isolated(&opts, &stop, &iso)?
    } else {
        run::start(&opts, &stop)?
    };
    let saved = Saved::from_run(&opts, &outcome);
    print!("{}", saved.report.table());
    if let Some(r) = &outcome.record {
        println!("{}", doggy_app::record::summary_line(r));
    }
    if let Some(dir) = &opts.report_dir {
        let path = saved.write(dir)?;
        println!(
            "report: {} (and {} beside it)",
            path.display(),
            doggy_app::report::REPORT_HTML
        );
    }
    // No silent task death: a task that failed mid-run fails the command.
    if let Some(f) = &outcome.failure {
        anyhow::bail!("{f}; the run was stopped with the PD loop damping");
    }
    Ok(())
}

fn load_config(path: &Option<PathBuf>) -> Result<(RuntimeConfig, String)> {
    Ok(match path {
        Some(path) => (RuntimeConfig::load(path)?, path.display().to_string()),
        None => (
            RuntimeConfig::default_config(),
            "<built-in default>".to_string(),
        ),
    })
}

fn eval(args: EvalArgs) -> Result<()> {
    use std::io::IsTerminal;
    let (mut config, config_source) = load_config(&args.config)?;
    if let Some(mjcf) = args.mjcf {
        config.mujoco.mjcf = Some(mjcf);
    }
    if let Some(physics) = args.physics {
        config.mujoco.physics = physics;
    }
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

fn check(policy: &std::path::Path, inputs: Option<&std::path::Path>) -> Result<()> {
    let report = match inputs {
        None => doggy_policy::check(policy)?,
        Some(path) => {
            let records = doggy_policy::read_input_log(path)?;
            let spec = doggy_policy::PolicySpec::load(policy)?;
            doggy_policy::check_recorded(&spec, &records, &path.display().to_string())?
        }
    };
    println!("{report}");
    Ok(())
}

/// A recording that exists is kept unless the user said `--force`.
fn refuse_overwrite(path: &std::path::Path, force: bool, flag: &str) -> Result<()> {
    if !force && path.exists() {
        anyhow::bail!(
            "{flag} {}: the file exists; pass --force to overwrite it",
            path.display()
        );
    }
    Ok(())
}

fn record(instance: &str, duration: f64, rate: f64, out: &std::path::Path) -> Result<()> {
    let stop = StopFlag::new();
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.raise())
        .context("cannot install the Ctrl-C / SIGTERM handler")?;
    let n = doggy_app::record_inputs::record_inputs(instance, duration, rate, out, &stop)?;
    println!(
        "recorded {n} periods from instance `{instance}` into {}",
        out.display()
    );
    Ok(())
}

fn reset(instance: &str, timeout_s: f64) -> Result<()> {
    if !(timeout_s.is_finite() && timeout_s > 0.0 && timeout_s <= 3600.0) {
        anyhow::bail!("--timeout must be in (0, 3600] seconds, got {timeout_s}");
    }
    let outcome = doggy_app::reset::reset(instance, std::time::Duration::from_secs_f64(timeout_s))
        .with_context(|| format!("reset of instance `{instance}`"))?;
    println!("{outcome}");
    Ok(())
}

/// `doggy-rt graph`.
fn graph(
    config: Option<PathBuf>,
    format: GraphFormat,
    policy: Option<PathBuf>,
    perception: run::PerceptionMode,
    no_camera: bool,
) -> Result<()> {
    let (config, config_source) = load_config(&config)?;
    let opts = StartOptions {
        backend: Backend::Mujoco,
        config,
        config_source,
        duration_s: None,
        lockstep: false,
        seed: 0,
        no_camera,
        instance: "graph".into(),
        report_dir: None,
        record: None,
        record_video: None,
        policy,
        perception,
        command: None,
        kinds: doggy_app::wiring::TaskKinds::shipped(),
    };
    let graph = run::planned_graph(&opts)?;
    print!(
        "{}",
        graph.render(match format {
            GraphFormat::Text => doggy_graph::Format::Text,
            GraphFormat::Dot => doggy_graph::Format::Dot,
            GraphFormat::Mermaid => doggy_graph::Format::Mermaid,
        })
    );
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
        Command::Graph {
            config,
            format,
            policy,
            perception,
            no_camera,
        } => graph(config, format, policy, perception, no_camera),
        Command::DefaultConfig => {
            print!("{DEFAULT_CONFIG}");
            Ok(())
        }
        Command::Task {
            name,
            instance,
            config,
            policy,
            stats,
            parent_pid,
        } => doggy_app::task::run_task(&doggy_app::task::TaskOptions {
            name,
            instance,
            config,
            policy,
            stats,
            parent_pid,
        }),
        Command::Check { policy, inputs } => check(&policy, inputs.as_deref())
            .with_context(|| format!("policy check of {}", policy.display())),
        Command::RecordInputs {
            instance,
            duration,
            rate,
            out,
        } => record(&instance, duration, rate, &out),
        Command::Go2Sim(args) => doggy_app::go2_sim::main(args),
        Command::Reset { instance, timeout } => reset(&instance, timeout),
        Command::Eval(args) => eval(args),
        Command::Order {
            instance,
            mode,
            vx,
            vy,
            yaw,
            duration,
        } => doggy_app::operator::send(&instance, &mode, [vx, vy, yaw], duration),
        Command::Teleop {
            instance,
            gamepad,
            no_gamepad,
        } => doggy_app::operator::teleop(&instance, gamepad, no_gamepad),
        Command::Record {
            instance,
            out,
            duration,
            config,
            force,
        } => refuse_overwrite(&out, force, "--out").and_then(|()| {
            doggy_app::commands::record(&instance, &out, duration, config.as_deref())
        }),
        Command::Replay {
            path,
            policy,
            tolerance,
        } => doggy_app::commands::replay(&path, &policy, tolerance),
        Command::Top {
            instance,
            once,
            window,
        } => doggy_app::commands::top(&instance, once, window),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
