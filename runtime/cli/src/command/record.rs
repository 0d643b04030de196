//! `doggy-rt record`: every topic of a running instance into an MCAP file, beside it.

use std::path::PathBuf;

use anyhow::{Context, Result};

use super::{load_config, refuse_overwrite, stop_on_ctrl_c};

/// `doggy-rt record` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Instance of the running runtime.
    #[arg(long, default_value = "doggy")]
    instance: String,
    /// Output file (.mcap).
    #[arg(long, value_name = "PATH")]
    out: PathBuf,
    /// Seconds to record; without it, until Ctrl-C.
    #[arg(long)]
    duration: Option<f64>,
    /// TOML configuration for `[record]` (image rate, transform rate).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Overwrite `--out` if it exists (refused otherwise: a recording is never lost).
    #[arg(long)]
    force: bool,
}

/// `doggy-rt record`.
pub fn run(args: Args) -> Result<()> {
    refuse_overwrite(&args.out, args.force, "--out")?;
    let (config, _) = load_config(args.config.as_deref())?;
    let stop = stop_on_ctrl_c()?;
    let instance = &args.instance;
    let to = doggy_record::Destination::File(args.out.clone());
    let summary = doggy_app::mcap::record(instance, &to, args.duration, &config, &stop)
        .with_context(|| format!("record of instance `{instance}`"))?;
    println!("{}", doggy_app::mcap::summary_line(&summary));
    Ok(())
}
