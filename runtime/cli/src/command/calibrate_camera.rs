//! `doggy-rt calibrate-camera`: the camera's pose in the mouth frame from the ball at known
//! points (docs/perception.md).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};

use super::{load_config, refuse_overwrite};

/// `doggy-rt calibrate-camera` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// The known points (TOML: `[[point]] mouth_m = [x, y, z]`, with `from_s`/`to_s` for a
    /// recording, or `camera_m` when measured already).
    #[arg(long, value_name = "FILE")]
    points: PathBuf,
    /// Take each point's ball position from this recording's `/target` (`start --record`).
    #[arg(long, value_name = "RUN.mcap", conflicts_with = "instance")]
    recording: Option<PathBuf>,
    /// Take them from this running instance: place the ball, press Enter, one window each.
    #[arg(long)]
    instance: Option<String>,
    /// Seconds of detections averaged per point on a running instance.
    #[arg(long, default_value_t = 1.0)]
    window: f64,
    /// The runtime configuration the recording or instance ran with (its camera pose reads
    /// the targets back into the camera frame); default: the built-in one.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Also write the `[perception.camera_to_gripper]` block to this file.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Overwrite --out if it exists.
    #[arg(long)]
    force: bool,
}

/// `doggy-rt calibrate-camera`.
pub fn run(args: Args) -> Result<()> {
    if !(args.window.is_finite() && args.window > 0.0 && args.window <= 60.0) {
        bail!("--window must be in (0, 60] seconds, got {}", args.window);
    }
    if let Some(out) = &args.out {
        refuse_overwrite(out, args.force, "--out")?;
    }
    let (config, _) = load_config(args.config.as_deref())?;
    let configured = config
        .perception
        .camera_to_gripper
        .transform()
        .context("[perception.camera_to_gripper]")?;
    let points = doggy_tools::calibrate::PointsFile::load(&args.points)?;
    let pairs = match (&args.recording, &args.instance) {
        (Some(rec), _) => doggy_tools::calibrate::from_recording(&points, rec, &configured)?,
        (None, Some(instance)) => {
            doggy_bus::check_instance(instance)?;
            doggy_tools::calibrate::from_instance(
                &points,
                instance,
                &configured,
                std::time::Duration::from_secs_f64(args.window),
                &mut std::io::stdin().lock(),
            )?
        }
        (None, None) => doggy_tools::calibrate::from_file(&points)?,
    };
    let (fit, text) = doggy_tools::calibrate::report(&pairs)?;
    print!("{text}");
    if let Some(out) = &args.out {
        std::fs::write(out, fit.config_block())
            .with_context(|| format!("cannot write {}", out.display()))?;
    }
    Ok(())
}
