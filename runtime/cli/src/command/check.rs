//! `doggy-rt check`: a policy checked before a robot moves.

use std::path::PathBuf;

use anyhow::{Context, Result};

/// `doggy-rt check` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Policy spec (TOML beside its ONNX file).
    #[arg(long, value_name = "SPEC")]
    policy: PathBuf,
    /// Replay inputs recorded by `doggy-rt record-inputs` instead of synthetic ones.
    #[arg(long, value_name = "FILE")]
    inputs: Option<PathBuf>,
}

/// `doggy-rt check`.
pub fn run(args: Args) -> Result<()> {
    let policy = &args.policy;
    let check = || -> Result<_> {
        Ok(match &args.inputs {
            None => doggy_policy::check(policy)?,
            Some(path) => {
                let records = doggy_policy::read_input_log(path)?;
                let spec = doggy_policy::PolicySpec::load(policy)?;
                doggy_policy::check_recorded(&spec, &records, &path.display().to_string())?
            }
        })
    };
    let report = check().with_context(|| format!("policy check of {}", policy.display()))?;
    println!("{report}");
    Ok(())
}
