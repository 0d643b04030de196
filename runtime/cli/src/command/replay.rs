//! `doggy-rt replay`: a policy re-run on a recording's inputs, its actions compared.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};

/// `doggy-rt replay` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Recording (`start --record`).
    path: PathBuf,
    /// Policy spec (TOML beside its ONNX file).
    #[arg(long, value_name = "SPEC")]
    policy: PathBuf,
    /// Largest |Δq*| accepted, rad.
    #[arg(long, default_value_t = 1e-5)]
    tolerance: f64,
}

/// `doggy-rt replay`.
pub fn run(args: Args) -> Result<()> {
    let tolerance = args.tolerance;
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        bail!("--tolerance must be a non-negative number of radians, got {tolerance}");
    }
    let report = doggy_tools::replay::replay(&args.path, &args.policy)
        .with_context(|| format!("replay of {}", args.path.display()))?;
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
