//! Deterministic multi-rate scheduling: the schedule is data, two executors run it.
//!
//! A [`Schedule`] lists tasks with a rate, phase, core, priority and deadline. The same
//! [`Task`] code runs under either executor:
//! - [`realtime::run`]: one thread per task, pinned with `core_affinity`, `SCHED_FIFO` where the
//!   OS allows, released at absolute `CLOCK_MONOTONIC` times with
//!   `clock_nanosleep(TIMER_ABSTIME)` so the schedule never drifts; every overrun and deadline
//!   miss is counted.
//! - [`lockstep::run`]: one thread, a virtual clock, tasks released in a fixed order at their
//!   virtual release times, as fast as the CPU allows. Same inputs ⇒ same run.
//!
//! Tasks never read the clock: "now" comes from the executor in the [`TickContext`].
//! This crate knows nothing about robots or message buses.
//!
//! ```
//! use doggy_sched::{lockstep, RunLimit, Schedule, Task, TaskError, TaskFactory, TickContext};
//!
//! struct Counter(u64);
//! impl Task for Counter {
//!     fn tick(&mut self, _ctx: &TickContext) -> Result<(), TaskError> {
//!         self.0 += 1;
//!         Ok(())
//!     }
//! }
//!
//! let schedule: Schedule = toml_like();
//! let factories: Vec<(String, TaskFactory)> = vec![
//!     ("fast".into(), Box::new(|| Ok(Box::new(Counter(0)) as Box<dyn Task>))),
//!     ("slow".into(), Box::new(|| Ok(Box::new(Counter(0)) as Box<dyn Task>))),
//! ];
//! let run = lockstep::run(&schedule, factories, RunLimit::duration_s(1.0)).unwrap();
//! assert_eq!(run.task("fast").unwrap().ticks, 500);
//! assert_eq!(run.task("slow").unwrap().ticks, 50);
//! # fn toml_like() -> Schedule {
//! #     use doggy_sched::TaskSpec;
//! #     Schedule::new(vec![
//! #         TaskSpec::new("fast", 500.0).core(0).priority(80),
//! #         TaskSpec::new("slow", 50.0).core(0).priority(70).phase_us(500),
//! #     ]).unwrap()
//! # }
//! ```

mod schedule;
mod stats;
mod task;

pub mod clock;
pub mod drift;
pub mod lockstep;
pub mod memory;
pub mod realtime;

pub use schedule::{Schedule, ScheduleError, TaskConfig, TaskSpec};
pub use stats::{RunStats, TaskStats, LATENCY_SERIES_MAX};
pub use task::{Mode, RunLimit, StopFlag, Task, TaskError, TaskFactory, TickContext, TickRecord};

/// Where in its life a task failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailurePhase {
    /// In a tick (or in `observe` right after it).
    Tick,
    /// In `finish`, after its last tick.
    Finish,
}

/// A task that failed after the run started: it returned an error or panicked. The executor
/// stops the run at once, in order (lowest priority first, the PD loop last), after telling
/// every other task ([`Task::run_failing`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TaskFailure {
    /// Task name.
    pub task: String,
    /// The tick that failed (for a failure in `finish`: the last tick it ran, if any).
    pub tick: Option<u64>,
    /// Tick or finish.
    pub phase: FailurePhase,
    /// True for a panic, false for an error the task returned.
    pub panicked: bool,
    /// The error's text, or the panic message.
    pub message: String,
    /// Executor time the failure was seen, ns (CLOCK_MONOTONIC in real time; virtual in
    /// lockstep).
    pub at_ns: u64,
}

impl std::fmt::Display for TaskFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let what = if self.panicked { "panicked" } else { "failed" };
        match (self.phase, self.tick) {
            (FailurePhase::Tick, Some(t)) => {
                write!(
                    f,
                    "task `{}` {what} at tick {t}: {}",
                    self.task, self.message
                )
            }
            (FailurePhase::Tick, None) => {
                write!(f, "task `{}` {what}: {}", self.task, self.message)
            }
            (FailurePhase::Finish, _) => write!(
                f,
                "task `{}` {what} while shutting down: {}",
                self.task, self.message
            ),
        }
    }
}

/// The text of a caught panic's payload (`panic!` with a literal or a formatted message).
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic with a non-text payload".to_string()
    }
}

/// Why a run could not start or did not finish.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The schedule names a task with no factory, or a factory has no task in the schedule.
    #[error("task `{0}` {1}")]
    Wiring(String, &'static str),
    /// A task could not be built (its factory returned an error or panicked).
    #[error("task `{task}` failed to start: {error}")]
    Start {
        /// Task name.
        task: String,
        /// What went wrong.
        error: TaskError,
    },
    /// A task failed during the run (an error or a panic, in a tick or in `finish`); the run
    /// was stopped in order. What every task measured until then comes with it, for the
    /// report.
    #[error("{failure}")]
    Failed {
        /// Which task, at which tick, why.
        failure: TaskFailure,
        /// The run's statistics up to the stop.
        stats: Box<RunStats>,
    },
    /// The OS refused a thread.
    #[error("could not spawn the thread of task `{0}`: {1}")]
    Spawn(String, std::io::Error),
}

impl RunError {
    /// The failed task, for a run that started and then lost a task.
    pub fn failure(&self) -> Option<&TaskFailure> {
        match self {
            RunError::Failed { failure, .. } => Some(failure),
            _ => None,
        }
    }
}

/// Match factories to the schedule's tasks, in schedule order.
fn pair_factories(
    schedule: &Schedule,
    mut factories: Vec<(String, TaskFactory)>,
) -> Result<Vec<(TaskSpec, TaskFactory)>, RunError> {
    let mut paired = Vec::with_capacity(schedule.tasks().len());
    for spec in schedule.tasks() {
        let i = factories
            .iter()
            .position(|(n, _)| *n == spec.name)
            .ok_or_else(|| {
                RunError::Wiring(spec.name.clone(), "is scheduled but nothing implements it")
            })?;
        paired.push((spec.clone(), factories.swap_remove(i).1));
    }
    if let Some((name, _)) = factories.first() {
        return Err(RunError::Wiring(
            name.clone(),
            "has an implementation but is not in the schedule",
        ));
    }
    Ok(paired)
}
