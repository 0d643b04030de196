//! `doggy-rt camera`: a camera driver publishing `CameraFrame`s into a running instance.

use std::path::PathBuf;

use anyhow::{Context, Result};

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
    /// TOML configuration for `[realsense]` (size, rate, fixed exposure, serial).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// `doggy-rt camera`.
pub fn run(args: Args) -> Result<()> {
    doggy_bus::check_instance(&args.instance)?;
    let (config, _) = load_config(args.config.as_deref())?;
    config
        .realsense
        .validate()
        .context("the configuration's [realsense]")?;
    let stop = stop_on_ctrl_c()?;
    let summary = doggy_tools::camera::run(&args.instance, &args.source, &config.realsense, &stop)
        .with_context(|| format!("camera into instance `{}`", args.instance))?;
    println!("{summary}");
    Ok(())
}
