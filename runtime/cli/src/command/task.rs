//! `doggy-rt task` (hidden): one schedule slot in a process of its own, spawned and
//! supervised by `start --isolate`.

use std::path::PathBuf;

use anyhow::Result;

use super::stop_on_ctrl_c;

/// `doggy-rt task` arguments (written by the supervisor, not by people).
#[derive(clap::Args)]
pub struct Args {
    /// `policy` or `perception`.
    name: String,
    /// The kind the slot runs (the parent's graph resolved it); without it, the config's.
    #[arg(long, default_value = "")]
    kind: String,
    /// The runtime's seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The simulated camera's vertical field of view, degrees (truth perception).
    #[arg(long, value_name = "DEG")]
    camera_fovy: Option<f64>,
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
}

/// `doggy-rt task`.
pub fn run(args: Args) -> Result<()> {
    let opts = doggy_app::task::TaskOptions {
        name: args.name,
        kind: args.kind,
        instance: args.instance,
        config: args.config,
        policy: args.policy,
        seed: args.seed,
        camera_fovy_deg: args.camera_fovy,
        stats: args.stats,
        parent_pid: args.parent_pid,
    };
    // SIGTERM from the supervisor stops the slot's executor and writes its stats.
    let stop = stop_on_ctrl_c()?;
    doggy_app::task::run_task(&opts, &stop)
}
