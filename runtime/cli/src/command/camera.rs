//! `doggy-rt camera`: a camera driver publishing `CameraFrame`s into a running instance.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};

use super::{load_config, stop_on_ctrl_c};

/// `doggy-rt camera` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Where the frames come from: realsense (the camera, as `[realsense]` says),
    /// realsense:RECORDING (a .bag/.db3 made with Intel's tools), v4l2:DEVICE, or mcap:PATH
    /// (a recording made with `[record] rgbd = true`); recordings play at their recorded rate.
    #[arg(long, value_name = "SOURCE")]
    source: doggy_tools::camera::Source,
    /// Instance to publish into (start it with --no-camera: one camera per instance).
    #[arg(long, default_value = "doggy")]
    instance: String,
    /// TOML configuration for `[realsense]` (size, rate, fixed exposure, serial) and `[v4l2]`
    /// (size, rate, format, exposure, intrinsics, depth node).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Core to pin the driver (and the SDK's threads) to; default: the `[schedule.camera]`
    /// slot's. Never the PD loop's.
    #[arg(long)]
    core: Option<usize>,
}

/// `doggy-rt camera`.
pub fn run(args: Args) -> Result<()> {
    doggy_bus::check_instance(&args.instance)?;
    let (config, _) = load_config(args.config.as_deref())?;
    config
        .realsense
        .validate()
        .context("the configuration's [realsense]")?;
    config
        .v4l2
        .validate()
        .context("the configuration's [v4l2]")?;
    let core = args
        .core
        .or_else(|| config.schedule.get("camera").map(|t| t.core));
    let pd_core = config.schedule.get("pd").map(|t| t.core);
    if let Some(core) = core {
        if Some(core) == pd_core {
            bail!("--core {core} is the PD loop's core: the camera driver runs beside it, never on it");
        }
        if !core_affinity::set_for_current(core_affinity::CoreId { id: core }) {
            bail!(
                "cannot pin the camera driver to core {core} (this machine has {} cores)",
                std::thread::available_parallelism().map_or(0, |n| n.get())
            );
        }
    }
    let stop = stop_on_ctrl_c()?;
    let settings = doggy_tools::camera::Settings {
        realsense: config.realsense.clone(),
        v4l2: config.v4l2.clone(),
    };
    let summary = doggy_tools::camera::run(&args.instance, &args.source, &settings, &stop)
        .with_context(|| format!("camera into instance `{}`", args.instance))?;
    println!("{summary}");
    Ok(())
}
