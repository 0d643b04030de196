//! `doggy-rt go2-sim`: the Go2 emulator (`doggy-go2-sim`) with the `[mujoco]` section of
//! `--config`, until `--duration`, Ctrl-C or SIGTERM.

use std::path::PathBuf;

use anyhow::Result;
use doggy_go2_sim::Go2SimOptions;

use super::{load_config, stop_on_ctrl_c};

/// `doggy-rt go2-sim` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Network interface to serve on.
    #[arg(long, default_value = "lo")]
    network_interface: String,
    /// DDS domain (simulator convention: 1).
    #[arg(long, default_value_t = 1)]
    domain: u32,
    /// TOML configuration of doggy-rt (its `[mujoco]` section sets up the model).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seconds of simulated time to run; without it, run until Ctrl-C or SIGTERM.
    #[arg(long)]
    duration: Option<f64>,
    /// Seed of the MuJoCo backend.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Press a remote key at a simulated time for 0.2 s: `KEY@SECONDS`, e.g. `start@1`,
    /// `a@5`, `select@9` (repeatable).
    #[arg(long, value_name = "KEY@S")]
    press: Vec<String>,
    /// Hold the remote's sticks at `LX,LY,RX,RY` (each −1 … 1) for the whole run.
    #[arg(
        long,
        value_name = "LX,LY,RX,RY",
        value_delimiter = ',',
        allow_negative_numbers = true
    )]
    sticks: Vec<f32>,
    /// Corrupt the CRC of every Nth LowState (tests the receiver's CRC check).
    #[arg(long, value_name = "N", default_value_t = 0)]
    corrupt_every: u64,
    /// Start under the robot's own controller (sport mode `normal`): it stands by itself and
    /// ignores LowCmd until its motion switcher has released it.
    #[arg(long)]
    sport_mode: bool,
    /// With `--sport-mode`: ReleaseMode takes effect this many seconds after the request.
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    release_after: f64,
    /// With `--sport-mode`: answer ReleaseMode but never release (a robot that will not let go).
    #[arg(long)]
    sport_mode_refuse: bool,
    /// Stop publishing rt/lowstate at this simulated time, s (a robot whose state stream
    /// died; it keeps applying its last command).
    #[arg(long, value_name = "S")]
    freeze_after: Option<f64>,
    /// Also publish the remote on rt/wirelesscontroller, until this simulated time, s.
    #[arg(long, value_name = "S")]
    wireless_until: Option<f64>,
    /// Model a firmware that damps (kp 0, kd 8, no torque) once no LowCmd has arrived for
    /// this long, ms. Without it the emulator keeps applying the last LowCmd forever — the
    /// worst case, and what we assume of the real Go2 until measured (docs/go2.md).
    #[arg(long, value_name = "MS")]
    silent_host_damp_ms: Option<u64>,
    /// Write DIR/go2_sim.json.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
}

/// `doggy-rt go2-sim`.
pub fn run(args: Args) -> Result<()> {
    let (config, _) = load_config(args.config.as_deref())?;
    let opts = Go2SimOptions {
        network_interface: args.network_interface,
        domain: args.domain,
        duration: args.duration,
        seed: args.seed,
        press: args.press,
        sticks: args.sticks,
        corrupt_every: args.corrupt_every,
        sport_mode: args.sport_mode,
        release_after: args.release_after,
        sport_mode_refuse: args.sport_mode_refuse,
        freeze_after: args.freeze_after,
        wireless_until: args.wireless_until,
        silent_host_damp_ms: args.silent_host_damp_ms,
        report: args.report,
    };
    let stop = stop_on_ctrl_c()?;
    doggy_go2_sim::serve(&opts, &config.mujoco, &stop)
}
