//! `doggy-rt top`: live rates, latencies, misses, safety and robot of a running instance.

use anyhow::{bail, Result};

use super::stop_on_ctrl_c;

/// `doggy-rt top` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Instance of the running runtime.
    #[arg(long, default_value = "doggy")]
    instance: String,
    /// Print one snapshot and exit.
    #[arg(long)]
    once: bool,
    /// Seconds of history the figures cover.
    #[arg(long, default_value_t = 2.0)]
    window: f64,
}

/// `doggy-rt top`.
pub fn run(args: Args) -> Result<()> {
    let (instance, window) = (&args.instance, args.window);
    if !(window.is_finite() && window > 0.0 && window <= 600.0) {
        bail!("--window must be in (0, 600] seconds, got {window}");
    }
    doggy_bus::check_instance(instance)?;
    if !args.once {
        let stop = stop_on_ctrl_c()?;
        return doggy_tools::top::live(instance, window, &stop);
    }
    match doggy_tools::top::once(instance, window)? {
        Some(s) => {
            print!("{}", s.text());
            Ok(())
        }
        None => {
            // One line on standard output, exit status 1: what scripts polling for a run read.
            println!("{}", doggy_tools::top::nothing_running(instance));
            std::process::exit(1);
        }
    }
}
