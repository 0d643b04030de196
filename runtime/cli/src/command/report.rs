//! `doggy-rt report`: a saved run report printed and re-rendered, or two compared.

use std::path::PathBuf;

use anyhow::Result;
use doggy_report::{Report, Saved};

/// `doggy-rt report` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Report directory.
    dir: PathBuf,
    /// A second report directory to compare against the first.
    other: Option<PathBuf>,
}

/// `doggy-rt report`.
pub fn run(args: Args) -> Result<()> {
    let a = Saved::load(&args.dir)?;
    let Some(other) = &args.other else {
        print!("{}", a.report.table());
        let html = a.write_html(&args.dir)?;
        println!("re-rendered {}", html.display());
        return Ok(());
    };
    let b = Saved::load(other)?;
    print!(
        "{}",
        Report::compare(
            &a.report,
            &b.report,
            &args.dir.display().to_string(),
            &other.display().to_string()
        )
    );
    Ok(())
}
