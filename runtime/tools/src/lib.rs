//! The tools that join a running doggy-rt instance from a process of their own, beside the
//! runtime and never on its real-time path: `top` (rates, latencies and the robot in a
//! terminal), `teleop` and `order` ([`operator`]), `reset` (clear a latched safety stop),
//! `record-inputs` (what the policy is fed, for `doggy-rt check --inputs`) and `replay` (a
//! policy run on a recording's inputs), `camera` (a camera driver publishing frames into an instance), and `calibrate-camera` (the camera's pose from the
//! ball at known points, from a recording or a running instance). Each joins through [`attach`], so "nothing answers"
//! is one message with one timeout for all of them.
//!
//! ```no_run
//! // What `doggy-rt top --once` prints for an instance, or why nothing is there.
//! match doggy_tools::top::once("doggy", 2.0).unwrap() {
//!     Some(screen) => print!("{}", screen.text()),
//!     None => println!("{}", doggy_tools::top::nothing_running("doggy")),
//! }
//! ```

pub mod attach;
pub mod calibrate;
pub mod camera;
pub mod operator;
pub mod record_inputs;
pub mod replay;
pub mod reset;
pub mod top;
