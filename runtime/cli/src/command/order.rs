//! `doggy-rt command`: one operator command to a running runtime.

use anyhow::Result;

/// `doggy-rt command` arguments.
#[derive(clap::Args)]
pub struct Args {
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
}

/// `doggy-rt command`.
pub fn run(args: Args) -> Result<()> {
    doggy_tools::operator::send(
        &args.instance,
        &args.mode,
        [args.vx, args.vy, args.yaw],
        args.duration,
    )
}
