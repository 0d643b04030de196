//! The catch-success protocol behind `doggy-rt eval`: the paper's Table I as a command.
//!
//! - [`layout`]: where each trial puts the robot and the ball (seeded per trial, so results do
//!   not depend on how many trials run in parallel);
//! - [`judge`]: the rules of one trial as a pure state machine ([`Judge`]) — caught (held by
//!   the grasp PD), fell, attempts (both front feet off the ground), time limits — and the
//!   [`RefereeTask`] that feeds it from the bus inside a lockstep run and stops the run once
//!   the trial is decided;
//! - [`summary`]: per-height counts with 95 % Wilson intervals, the text table, `eval.json`
//!   and `eval.html` (a bar chart against the paper's Table I rows).
//!
//! The exact rules are in `docs/eval.md`.
//!
//! ```
//! use doggy_eval::summary::wilson;
//! let (lo, hi) = wilson(8, 10);
//! assert!(lo > 0.44 && lo < 0.5 && hi > 0.94 && hi < 0.98);
//! ```
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod judge;
pub mod layout;
pub mod summary;

pub use judge::{Judge, RefereeTask, TrialResult, TrialRules};
pub use layout::{LayoutConfig, TrialLayout};
pub use summary::{EvalReport, HeightSummary};
