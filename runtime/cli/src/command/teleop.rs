//! `doggy-rt teleop`: drive a running runtime from the keyboard or a gamepad.

use std::path::PathBuf;

use anyhow::Result;

/// `doggy-rt teleop` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Instance of the running runtime.
    #[arg(long, default_value = "doggy")]
    instance: String,
    /// Joystick device (default: the first /dev/input/js*).
    #[arg(long, value_name = "PATH")]
    gamepad: Option<PathBuf>,
    /// Do not look for a gamepad.
    #[arg(long)]
    no_gamepad: bool,
}

/// `doggy-rt teleop`.
pub fn run(args: Args) -> Result<()> {
    doggy_tools::operator::teleop(&args.instance, args.gamepad, args.no_gamepad)
}
