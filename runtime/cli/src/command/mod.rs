//! One file per subcommand: each owns its clap arguments (`Args`) and its `run`, which checks
//! them, calls the library and prints the result. What they share is here: loading a
//! configuration, the one Ctrl-C / SIGTERM handler, refusing to overwrite a recording, and
//! the value parsers of the library's enums.

use std::path::Path;

use anyhow::{Context, Result};
use clap::builder::{PossibleValuesParser, TypedValueParser};
use doggy_app::config::RuntimeConfig;
use doggy_sched::StopFlag;

pub mod calibrate_camera;
pub mod camera;
pub mod check;
pub mod default_config;
pub mod eval;
pub mod go2_sim;
pub mod graph;
pub mod order;
pub mod record;
pub mod record_inputs;
pub mod replay;
pub mod report;
pub mod reset;
pub mod start;
pub mod task;
pub mod teleop;
pub mod top;
pub mod view;

/// The subcommands of `doggy-rt`.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Run the PD, policy, perception and camera tasks on a backend.
    Start(start::Args),
    /// Print the built-in default configuration, or one value of it (`--get KEY`).
    DefaultConfig(default_config::Args),
    /// Print the task graph `start` would run: every task's ports and the topic each is
    /// wired to, with the edges' sizing.
    Graph(graph::Args),
    /// Check a policy before a robot moves: load model and spec, run it on synthetic
    /// observations, print shapes, per-term ranges, action ranges and step time.
    Check(check::Args),
    /// Record what a running runtime's policy is fed (newest LowState, Target, Command once
    /// per period) for `doggy-rt check --inputs`.
    RecordInputs(record_inputs::Args),
    /// Clear a latched safety trip (damping) in a running runtime: sends one operator reset
    /// if the robot is damped and prints the PD loop's answer. Fails when the fault is still
    /// there or nothing runs on the instance.
    Reset(reset::Args),
    /// One schedule slot in a process of its own (spawned by `start --isolate`).
    #[command(hide = true)]
    Task(task::Args),
    /// Go2 emulator: the robot's side of unitree_sdk2's DDS topics (rt/lowstate out,
    /// rt/lowcmd in), backed by the MuJoCo backend.
    Go2Sim(go2_sim::Args),
    /// Score a policy on the paper's catch protocol: lockstep trials per ball height, success
    /// rates with 95 % intervals against Table I → table, DIR/eval.json, DIR/eval.html.
    Eval(eval::Args),
    /// Send an operator command to a running runtime: MODE (stand, walk, catch, stop) and an
    /// optional velocity VX VY YAW (m/s, m/s, rad/s, body frame).
    #[command(name = "command")]
    Order(order::Args),
    /// Drive a running runtime from the keyboard (keys shown on screen; piped standard input
    /// is read as key presses) and a Linux gamepad when one is present.
    Teleop(teleop::Args),
    /// Record every topic of a running instance to MCAP (Foxglove), beside it, until
    /// --duration, Ctrl-C or the instance stops.
    Record(record::Args),
    /// Re-run a policy on the inputs an MCAP recording holds and compare its actions with the
    /// recorded ones (exit 1 when they differ by more than --tolerance).
    Replay(replay::Args),
    /// Live monitor of a running instance: task rates, wakeup latency, misses, safety, robot.
    Top(top::Args),
    /// Serve a running instance live to Foxglove (WebSocket: transforms, camera image,
    /// detections, joint states, torques, commands, safety), beside it.
    View(view::Args),
    /// Print a saved report (`--report DIR` of `start`) and re-render its report.html from the
    /// saved files; with two directories, compare the runs side by side.
    Report(report::Args),
    /// The camera's pose in the mouth frame from the ball at known points: per-point
    /// residuals, the RMS, and the `[perception.camera_to_gripper]` block to paste.
    CalibrateCamera(calibrate_camera::Args),
    /// A camera driver: publish RGB-D frames (a RealSense, a V4L2 camera, or a recording
    /// played as if live) into a running instance, for its perception.
    Camera(camera::Args),
}

impl Command {
    /// Run the subcommand.
    pub fn run(self) -> Result<()> {
        match self {
            Command::Start(a) => start::run(a),
            Command::DefaultConfig(a) => default_config::run(a),
            Command::Graph(a) => graph::run(a),
            Command::Check(a) => check::run(a),
            Command::RecordInputs(a) => record_inputs::run(a),
            Command::Reset(a) => reset::run(a),
            Command::Task(a) => task::run(a),
            Command::Go2Sim(a) => go2_sim::run(a),
            Command::Eval(a) => eval::run(a),
            Command::Order(a) => order::run(a),
            Command::Teleop(a) => teleop::run(a),
            Command::Record(a) => record::run(a),
            Command::Replay(a) => replay::run(a),
            Command::Top(a) => top::run(a),
            Command::View(a) => view::run(a),
            Command::Report(a) => report::run(a),
            Command::CalibrateCamera(a) => calibrate_camera::run(a),
            Command::Camera(a) => camera::run(a),
        }
    }
}

/// The configuration of `--config` (or the built-in default) and where it came from.
pub fn load_config(path: Option<&Path>) -> Result<(RuntimeConfig, String)> {
    Ok(match path {
        Some(path) => (RuntimeConfig::load(path)?, path.display().to_string()),
        None => (
            RuntimeConfig::default_config(),
            "<built-in default>".to_string(),
        ),
    })
}

/// `--mjcf` and `--physics` of `start` and `eval` into the configuration's `[mujoco]`.
pub fn mujoco_flags(
    config: &mut RuntimeConfig,
    mjcf: Option<std::path::PathBuf>,
    physics: Option<doggy_mujoco::PhysicsProfile>,
) {
    if let Some(mjcf) = mjcf {
        config.mujoco.mjcf = Some(mjcf);
    }
    if let Some(physics) = physics {
        config.mujoco.physics = physics;
    }
}

/// The process's one Ctrl-C / SIGTERM handler: it raises the returned flag instead of killing
/// the process, so that a run stops with its report written and its motors damped. Only
/// commands that stop on the flag install it (any other command dies on Ctrl-C as usual).
pub fn stop_on_ctrl_c() -> Result<StopFlag> {
    let stop = StopFlag::new();
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.raise())
        .context("cannot install the Ctrl-C / SIGTERM handler")?;
    Ok(stop)
}

/// A recording that exists is kept unless the user said `--force`.
pub fn refuse_overwrite(path: &Path, force: bool, flag: &str) -> Result<()> {
    if !force && path.exists() {
        anyhow::bail!(
            "{flag} {}: the file exists; pass --force to overwrite it",
            path.display()
        );
    }
    Ok(())
}

/// A clap parser for a library enum with these `names` (listed in `--help` and in the error
/// for another value) that parses with its `FromStr`.
pub fn one_of<T>(names: [&'static str; 2]) -> impl TypedValueParser<Value = T>
where
    T: std::str::FromStr + Clone + Send + Sync + 'static,
{
    PossibleValuesParser::new(names).map(|s| match s.parse::<T>() {
        Ok(v) => v,
        // The names are the library's own: each parses.
        Err(_) => unreachable!("`{s}` is one of the enum's names"),
    })
}
