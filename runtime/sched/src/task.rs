//! What a task is, and what the executor tells it each tick.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Which executor runs the tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Pinned threads, absolute-time releases on CLOCK_MONOTONIC.
    Realtime,
    /// One thread, virtual time.
    Lockstep,
}

impl Mode {
    /// The name used in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Realtime => "realtime",
            Mode::Lockstep => "lockstep",
        }
    }
}

/// What a task gets each tick. Tasks take time only from here, never from a clock, so the
/// same task code is deterministic under the lockstep executor.
#[derive(Debug, Clone, Copy)]
pub struct TickContext {
    /// Tick number of this task, from 0.
    pub tick: u64,
    /// Scheduled release time, ns on the executor clock.
    pub release_ns: u64,
    /// Time the tick started, ns on the executor clock (== `release_ns` in lockstep).
    pub now_ns: u64,
    /// The task's period, ns.
    pub period_ns: u64,
    /// Executor kind.
    pub mode: Mode,
}

impl TickContext {
    /// The context of a last drain from [`Task::finish`]: tick 0 at time 0, lockstep (no
    /// clock to read). Readers that stop before their writers take what arrived after their
    /// last tick with it.
    pub fn final_drain() -> TickContext {
        TickContext {
            tick: 0,
            release_ns: 0,
            now_ns: 0,
            period_ns: 0,
            mode: Mode::Lockstep,
        }
    }

    /// The executor clock now, ns: CLOCK_MONOTONIC in real time, the (frozen) virtual time in
    /// lockstep. For stamping events inside a long tick (a frame sent after rendering).
    pub fn clock_ns(&self) -> u64 {
        match self.mode {
            Mode::Realtime => crate::realtime::monotonic_ns(),
            Mode::Lockstep => self.now_ns,
        }
    }
}

/// Timing of one finished tick, as the executor measured it.
#[derive(Debug, Clone, Copy, Default)]
pub struct TickRecord {
    /// Tick number, from 0.
    pub tick: u64,
    /// Scheduled release, ns, executor clock.
    pub release_ns: u64,
    /// Start, ns, executor clock.
    pub start_ns: u64,
    /// End, ns, executor clock (== start in lockstep, where virtual time stands still).
    pub end_ns: u64,
    /// Wall-clock execution time, ns.
    pub exec_ns: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Skipped releases so far.
    pub skipped_releases: u64,
}

/// A task failed; the executor stops the run and reports it with the task's name.
///
/// Any error type converts into it with `?` (the task's own typed error is kept, with its
/// source chain, for the report); [`TaskError::new`] is for a failure that is only a message.
/// Like `anyhow::Error` it does not implement `std::error::Error` itself: that is what lets
/// every error convert into it.
pub struct TaskError(Box<dyn std::error::Error + Send + Sync + 'static>);

impl TaskError {
    /// An error with a message.
    pub fn new(msg: impl Into<String>) -> Self {
        Self(msg.into().into())
    }

    /// The underlying error.
    pub fn inner(&self) -> &(dyn std::error::Error + Send + Sync + 'static) {
        &*self.0
    }
}

impl<E: std::error::Error + Send + Sync + 'static> From<E> for TaskError {
    fn from(e: E) -> Self {
        Self(Box::new(e))
    }
}

impl std::fmt::Display for TaskError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The chain on one line: "camera: could not open …: no such file". A source whose
        // text its parent already printed (`#[error("opencv: {0}")]` over `#[from]`) is not
        // repeated.
        let mut shown = self.0.to_string();
        let mut source = self.0.source();
        while let Some(s) = source {
            let text = s.to_string();
            if !shown.contains(&text) {
                shown.push_str(": ");
                shown.push_str(&text);
            }
            source = s.source();
        }
        f.write_str(&shown)
    }
}

impl std::fmt::Debug for TaskError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Display::fmt(self, f)
    }
}

/// Periodic work. `tick` runs once per release; it must not block.
pub trait Task {
    /// One release. An error ends the run.
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError>;

    /// Called by the executor right after each tick with that tick's timing (for telemetry).
    /// Not part of the tick's measured execution time.
    fn observe(&mut self, _record: &TickRecord) {}

    /// Called once on the task's own thread, before its next tick, when another task of the
    /// run has failed (returned an error or panicked) and the run is stopping. A task that
    /// drives actuators must go to a safe state here (the PD loop latches damping); the rest
    /// keep ticking until they are stopped, lowest priority first.
    fn run_failing(&mut self) {}

    /// Called once on the task's own thread after its last tick, in shutdown order.
    fn finish(&mut self) -> Result<(), TaskError> {
        Ok(())
    }

    /// After [`Task::finish`]: hand what the task measured to the run's summaries (the
    /// monitor's robot summary, a recording's losses, the backend's statistics). The
    /// runtime's task wrapper calls it; most tasks have nothing to hand over.
    fn report(&mut self, _out: &doggy_observe::Summaries) {}
}

/// A boxed task (a user's kind, built behind a trait object) is a task.
impl<T: Task + ?Sized> Task for Box<T> {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        (**self).tick(ctx)
    }
    fn observe(&mut self, record: &TickRecord) {
        (**self).observe(record);
    }
    fn run_failing(&mut self) {
        (**self).run_failing();
    }
    fn finish(&mut self) -> Result<(), TaskError> {
        (**self).finish()
    }
    fn report(&mut self, out: &doggy_observe::Summaries) {
        (**self).report(out);
    }
}

/// Builds a task on the thread that will run it, so thread-bound resources (shared-memory
/// ports, GL contexts) are created where they are used, and start-up allocation happens
/// before the first release.
pub type TaskFactory = Box<dyn FnOnce() -> Result<Box<dyn Task>, TaskError> + Send>;

/// How long a run lasts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunLimit {
    /// Duration in ns of executor time; `None` runs until the stop flag is raised.
    pub duration_ns: Option<u64>,
}

impl RunLimit {
    /// Run for `seconds` of executor time.
    pub fn duration_s(seconds: f64) -> Self {
        Self {
            duration_ns: Some((seconds * 1e9).round() as u64),
        }
    }
    /// Run until stopped.
    pub fn until_stopped() -> Self {
        Self { duration_ns: None }
    }
    /// Number of releases a task with this phase and period gets within the limit.
    pub fn releases(&self, phase_ns: u64, period_ns: u64) -> Option<u64> {
        self.duration_ns.map(|d| {
            if d <= phase_ns {
                0
            } else {
                (d - phase_ns).div_ceil(period_ns)
            }
        })
    }
}

/// A flag that stops a run early (Ctrl-C, SIGTERM, a failing task). Cheap to clone.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag that is not raised.
    pub fn new() -> Self {
        Self::default()
    }
    /// Raise it.
    pub fn raise(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    /// Is it raised?
    pub fn is_raised(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
    /// The shared flag, for signal handlers.
    pub fn as_atomic(&self) -> Arc<AtomicBool> {
        self.0.clone()
    }
}
