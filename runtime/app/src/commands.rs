//! The command-line edge of `doggy-rt record`, `replay` and `top`: arguments checked, the
//! library called, the result printed (kept out of `main.rs`).

use std::path::Path;

use anyhow::{bail, Context, Result};
use doggy_sched::StopFlag;

use crate::config::RuntimeConfig;

fn stop_on_ctrl_c() -> Result<StopFlag> {
    let stop = StopFlag::new();
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.raise())
        .context("cannot install the Ctrl-C / SIGTERM handler")?;
    Ok(stop)
}

/// `doggy-rt record`.
pub fn record(
    instance: &str,
    out: &Path,
    duration: Option<f64>,
    config: Option<&Path>,
) -> Result<()> {
    let config = match config {
        Some(p) => RuntimeConfig::load(p)?,
        None => RuntimeConfig::default_config(),
    };
    let stop = stop_on_ctrl_c()?;
    let summary = crate::record::record(instance, out, duration, &config, &stop)
        .with_context(|| format!("record of instance `{instance}`"))?;
    println!("{}", crate::record::summary_line(&summary));
    Ok(())
}

/// `doggy-rt replay`.
pub fn replay(path: &Path, policy: &Path, tolerance: f64) -> Result<()> {
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        bail!("--tolerance must be a non-negative number of radians, got {tolerance}");
    }
    let report = crate::replay::replay(path, policy)
        .with_context(|| format!("replay of {}", path.display()))?;
    println!("{report}");
    if report.compared == 0 {
        bail!("no policy output could be compared");
    }
    if report.max_abs_diff > tolerance {
        bail!(
            "the replayed actions differ from the recorded ones by up to {:.3e} rad (tolerance {tolerance:.1e})",
            report.max_abs_diff
        );
    }
    Ok(())
}

/// `doggy-rt top`.
pub fn top(instance: &str, once: bool, window: f64) -> Result<()> {
    if !(window.is_finite() && window > 0.0 && window <= 600.0) {
        bail!("--window must be in (0, 600] seconds, got {window}");
    }
    doggy_bus::check_instance(instance)?;
    if once {
        match crate::top::once(instance, window)? {
            Some(s) => {
                print!("{}", s.text());
                Ok(())
            }
            None => {
                println!("{}", crate::top::nothing_running(instance));
                std::process::exit(1);
            }
        }
    } else {
        let stop = stop_on_ctrl_c()?;
        crate::top::live(instance, window, &stop)
    }
}
