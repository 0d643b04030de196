//! `doggy-rt graph`: the task graph `start` would run, as text, Graphviz or Mermaid.

use std::path::PathBuf;

use anyhow::Result;
use doggy_app::run::{self, Backend, PerceptionMode, StartOptions};

use super::{load_config, one_of};

/// `doggy-rt graph --format`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Format {
    /// One line per topic, then one per task.
    Text,
    /// Graphviz (`| dot -Tsvg`).
    Dot,
    /// Mermaid flowchart (renders in GitHub markdown).
    Mermaid,
}

/// `doggy-rt graph` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// TOML configuration (its `[graph]` and `[schedule]` sections shape the graph).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
    /// Learned policy spec (the policy slot's kind).
    #[arg(long, value_name = "SPEC")]
    policy: Option<PathBuf>,
    /// What fills the perception slot.
    #[arg(long, value_parser = one_of::<PerceptionMode>(PerceptionMode::NAMES),
          default_value = "camera")]
    perception: PerceptionMode,
    /// Without the camera task.
    #[arg(long)]
    no_camera: bool,
}

/// `doggy-rt graph`.
pub fn run(args: Args) -> Result<()> {
    let (config, config_source) = load_config(args.config.as_deref())?;
    let opts = StartOptions {
        backend: Backend::Mujoco,
        config,
        config_source,
        duration_s: None,
        lockstep: false,
        seed: 0,
        no_camera: args.no_camera,
        instance: "graph".into(),
        report_dir: None,
        record: None,
        record_video: None,
        foxglove: None,
        policy: args.policy,
        perception: args.perception,
        command: None,
        kinds: doggy_app::kinds::Registry::builtin(),
    };
    let graph = run::planned_graph(&opts)?;
    print!(
        "{}",
        graph.render(match args.format {
            Format::Text => doggy_graph::Format::Text,
            Format::Dot => doggy_graph::Format::Dot,
            Format::Mermaid => doggy_graph::Format::Mermaid,
        })
    );
    Ok(())
}
