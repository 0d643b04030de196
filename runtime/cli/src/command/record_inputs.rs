//! `doggy-rt record-inputs`: what a running policy is fed, for `doggy-rt check --inputs`.

use std::path::PathBuf;

use anyhow::Result;

use super::stop_on_ctrl_c;

/// `doggy-rt record-inputs` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Instance of the running runtime.
    #[arg(long, default_value = "doggy")]
    instance: String,
    /// Seconds to record.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Records per second (the policy rate).
    #[arg(long, default_value_t = 50.0)]
    rate: f64,
    /// Output file.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
}

/// `doggy-rt record-inputs`.
pub fn run(args: Args) -> Result<()> {
    let stop = stop_on_ctrl_c()?;
    let n = doggy_tools::record_inputs::record_inputs(
        &args.instance,
        args.duration,
        args.rate,
        &args.out,
        &stop,
    )?;
    println!(
        "recorded {n} periods from instance `{}` into {}",
        args.instance,
        args.out.display()
    );
    Ok(())
}
