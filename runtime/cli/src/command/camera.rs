//! `doggy-rt camera`: a camera driver publishing `CameraFrame`s into a running instance.

use anyhow::{Context, Result};

use super::stop_on_ctrl_c;

/// `doggy-rt camera` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Where the frames come from: realsense, v4l2:DEVICE, or mcap:PATH (a recording made
    /// with `[record] rgbd = true`, played at its recorded rate).
    #[arg(long, value_name = "SOURCE")]
    source: doggy_tools::camera::Source,
    /// Instance to publish into (start it with --no-camera: one camera per instance).
    #[arg(long, default_value = "doggy")]
    instance: String,
}

/// `doggy-rt camera`.
pub fn run(args: Args) -> Result<()> {
    doggy_bus::check_instance(&args.instance)?;
    let stop = stop_on_ctrl_c()?;
    let summary = doggy_tools::camera::run(&args.instance, &args.source, &stop)
        .with_context(|| format!("camera into instance `{}`", args.instance))?;
    println!("{summary}");
    Ok(())
}
