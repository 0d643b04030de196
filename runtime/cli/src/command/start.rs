//! `doggy-rt start`: run the tasks on a backend until `--duration`, Ctrl-C or SIGTERM, then
//! print (and with `--report`, save) the timing report.

use std::path::PathBuf;

use anyhow::{Context, Result};
use doggy_app::run::{self, Backend, PerceptionMode, StartOptions};
use doggy_report::Saved;

use super::{load_config, mujoco_flags, one_of, refuse_overwrite, stop_on_ctrl_c};

/// `doggy-rt start` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Robot backend.
    #[arg(long, value_parser = one_of::<Backend>(Backend::NAMES))]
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
    /// Scenario (MuJoCo backend): hanging (0.45 m), paper (0.5 m, the demo's), swing, or one
    /// defined in the config.
    #[arg(long)]
    scenario: Option<String>,
    /// Write a video (needs ffmpeg): a chase camera following the robot by default, see
    /// `[video]`.
    #[arg(long, value_name = "PATH")]
    record_video: Option<PathBuf>,
    /// Record every topic to an MCAP file (Foxglove), off the real-time path.
    #[arg(long, value_name = "PATH")]
    record: Option<PathBuf>,
    /// Serve every topic live to Foxglove (WebSocket, the recording's channels) on ADDR;
    /// without a value 127.0.0.1:8765 (this machine only). Port 0 picks a free port.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = doggy_app::mcap::LIVE_DEFAULT_ADDR)]
    foxglove: Option<std::net::SocketAddr>,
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
    #[arg(long, value_parser = one_of::<PerceptionMode>(PerceptionMode::NAMES),
          default_value = "camera")]
    perception: PerceptionMode,
    /// Operator command held for the run: MODE[:VX,VY,YAW], e.g. walk:0.5,0,0 or catch
    /// (replaces the config's [[command]] schedule).
    #[arg(long, value_name = "MODE[:VX,VY,YAW]")]
    command: Option<doggy_operator::OperatorCommand>,
}

/// `doggy-rt start`.
pub fn run(args: Args) -> Result<()> {
    let (mut config, config_source) = load_config(args.config.as_deref())?;
    mujoco_flags(&mut config, args.mjcf, args.physics);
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
        foxglove: args.foxglove,
        policy: args.policy,
        perception: args.perception,
        command: args.command,
        kinds: doggy_app::kinds::Registry::builtin(),
    };
    let stop = stop_on_ctrl_c()?;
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
    let saved = Saved::from_run(&opts.meta(), &outcome);
    print!("{}", saved.report.table());
    for r in outcome.record.iter().chain(&outcome.live_view) {
        println!("{}", doggy_app::mcap::summary_line(r));
    }
    if let Some(dir) = &opts.report_dir {
        let path = saved.write(dir)?;
        println!(
            "report: {} (and {} beside it)",
            path.display(),
            doggy_report::REPORT_HTML
        );
    }
    // No silent task death: a task that failed mid-run fails the command.
    if let Some(f) = &outcome.failure {
        anyhow::bail!("{f}; the run was stopped with the PD loop damping");
    }
    Ok(())
}
