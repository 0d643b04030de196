//! The doggy-rt application: configuration, the registry of task kinds (`kinds`), the run's
//! graph and its wiring (`wiring`, `run`), the isolation supervisor, `eval`, and the tasks
//! tied to one backend or output (`go2`: the real robot's connection and remote; `mcap`:
//! the recording task and `doggy-rt record`; `video`: `--record-video`). The report renders
//! in `doggy-report`, the tools that join a running instance are `doggy-tools`, the monitor
//! task is `doggy-monitor`. This is the composition root, the one crate that names concrete backends and services; everything
//! below it knows only traits and messages. The `doggy-rt` binary (`runtime/cli`) is argument
//! parsing over it.
//!
//! ```no_run
//! use doggy_app::{config::RuntimeConfig, run::{start, Backend, StartOptions}};
//! let opts = StartOptions {
//!     backend: Backend::Mujoco,
//!     config: RuntimeConfig::default_config(),
//!     config_source: "<built-in default>".into(),
//!     duration_s: Some(5.0),
//!     lockstep: true,
//!     seed: 1,
//!     no_camera: true,
//!     instance: "example".into(),
//!     report_dir: None,
//!     record: None,
//!     record_video: None,
//!     foxglove: None,
//!     policy: None,
//!     perception: doggy_app::run::PerceptionMode::Camera,
//!     command: None,
//!     kinds: doggy_app::kinds::Registry::builtin(),
//! };
//! let outcome = start(&opts, &doggy_sched::StopFlag::new()).unwrap();
//! println!("trace_hash {:016x}", outcome.trace_hash);
//! ```

pub mod config;
pub mod eval;
pub mod fault_inject;
pub mod go2;
pub mod kinds;
pub mod mcap;
pub mod progress;
pub mod run;
pub mod supervisor;
pub mod task;
pub mod video;
mod viewer;
pub mod wiring;
