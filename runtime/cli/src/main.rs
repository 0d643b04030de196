//! `doggy-rt`: the command line of the runtime. Each subcommand lives in its own file under
//! `command/` with its arguments; this file sets up logging and dispatches.

use std::process::ExitCode;

use clap::Parser;

mod command;

// Threads that opt in (the policy task, whose ONNX engine allocates per run) are served from
// recycled pools: no system-allocator call in their loop after warm-up. Every other thread
// goes straight to the system allocator.
#[global_allocator]
static ALLOCATOR: doggy_pool_alloc::PoolAllocator = doggy_pool_alloc::PoolAllocator;

#[derive(Parser)]
#[command(
    name = "doggy-rt",
    version,
    about = "Zero-copy real-time control runtime for quadruped manipulation"
)]
struct Cli {
    #[command(subcommand)]
    command: command::Command,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("DOGGY_LOG")
                .unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_target(false)
        .without_time()
        .init();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    match Cli::parse().command.run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
