//! `doggy-rt view`: a running instance live in Foxglove, served beside it.

use std::path::PathBuf;

use anyhow::{Context, Result};

use super::{load_config, stop_on_ctrl_c};

/// `doggy-rt view` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Instance of the running runtime.
    #[arg(long, default_value = "doggy")]
    instance: String,
    /// Where to serve (Foxglove WebSocket); port 0 picks a free port.
    #[arg(long, value_name = "ADDR", default_value = doggy_app::mcap::LIVE_DEFAULT_ADDR)]
    addr: std::net::SocketAddr,
    /// Seconds to serve; without it, until Ctrl-C or the instance stops.
    #[arg(long)]
    duration: Option<f64>,
    /// TOML configuration for `[record]` (image rate, transform rate).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// `doggy-rt view`.
pub fn run(args: Args) -> Result<()> {
    let (config, _) = load_config(args.config.as_deref())?;
    let stop = stop_on_ctrl_c()?;
    let instance = &args.instance;
    doggy_bus::check_instance(instance)?;
    let to = doggy_record::Destination::Live(args.addr);
    let summary = doggy_app::mcap::record(instance, &to, args.duration, &config, &stop)
        .with_context(|| format!("live view of instance `{instance}`"))?;
    println!("{}", doggy_app::mcap::summary_line(&summary));
    Ok(())
}
