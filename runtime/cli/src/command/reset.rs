//! `doggy-rt reset`: clear a latched safety trip in a running runtime.

use anyhow::{Context, Result};

/// `doggy-rt reset` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Instance of the running runtime.
    #[arg(long, default_value = "doggy")]
    instance: String,
    /// Seconds to wait for the PD loop's answer.
    #[arg(long, default_value_t = 2.0)]
    timeout: f64,
}

/// `doggy-rt reset`.
pub fn run(args: Args) -> Result<()> {
    let timeout_s = args.timeout;
    if !(timeout_s.is_finite() && timeout_s > 0.0 && timeout_s <= 3600.0) {
        anyhow::bail!("--timeout must be in (0, 3600] seconds, got {timeout_s}");
    }
    let instance = &args.instance;
    let outcome =
        doggy_tools::reset::reset(instance, std::time::Duration::from_secs_f64(timeout_s))
            .with_context(|| format!("reset of instance `{instance}`"))?;
    println!("{outcome}");
    Ok(())
}
