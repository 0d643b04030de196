//! The doggy-rt application: configuration, the registry of task kinds (`kinds`), the run's
//! graph and its wiring (`wiring`, `run`),
//! the isolation supervisor, `eval`, reports and the tools that look at runs. This is the
//! composition root, the one crate that names concrete backends and services; everything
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
//!     policy: None,
//!     perception: doggy_app::run::PerceptionMode::Camera,
//!     command: None,
//!     kinds: doggy_app::kinds::Registry::builtin(),
//! };
//! let outcome = start(&opts, &doggy_sched::StopFlag::new()).unwrap();
//! println!("trace_hash {:016x}", outcome.trace_hash);
//! ```

pub mod attach;
pub mod chart;
pub mod config;
pub mod eval;
pub mod fault_inject;
pub mod go2_sim;
pub mod html;
pub mod instance_lock;
pub mod kinds;
pub mod monitor;
pub mod operator;
pub mod progress;
pub mod record;
pub mod record_inputs;
pub mod recorder;
pub mod replay;
pub mod report;
pub mod reset;
pub mod robot_html;
pub mod run;
pub mod soak;
pub mod supervisor;
pub mod task;
pub mod top;
pub mod track;
pub mod video;
pub mod wiring;
