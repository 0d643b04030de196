//! The real-time executor: a pinned thread per task, absolute-time releases.
//!
//! Each task thread is pinned to its core, sets its timer slack to 1 ns, builds its task
//! (start-up work at normal priority, on its own core), asks for `SCHED_FIFO` at its priority
//! (falling back to `SCHED_OTHER` with a one-line warning saying why), and then sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`
//! until each release `start + phase + k·period`. Releases are computed from the start time,
//! never from the previous wakeup, so the schedule cannot drift. A tick that ends after its
//! deadline is a deadline miss; releases it ran past are skipped and counted.
//!
//! No task dies silently. A tick (or `observe`, `finish`, the factory) that returns an error
//! or panics is caught on its own thread; the failing task is dropped there at once (a PD
//! task's HAL sends its exit damping), every other task is told before its next tick
//! ([`crate::Task::run_failing`]: the PD loop latches damping) and gets up to 100 ms to tick
//! once in that state, then the run stops lowest priority first and [`run`] returns
//! [`RunError::Failed`] naming the task, the tick and the message, with the statistics so far.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::Duration;

use std::panic::{catch_unwind, AssertUnwindSafe};

use crate::{
    pair_factories, panic_message, FailurePhase, Mode, RunError, RunLimit, RunStats, Schedule,
    StopFlag, TaskError, TaskFactory, TaskFailure, TaskSpec, TaskStats, TickContext, TickRecord,
};

/// Time between the last task becoming ready and the first release: lets every thread reach
/// its first sleep before anything is due.
const START_DELAY_NS: u64 = 50_000_000;

/// After a task failed, how long the others get to tick once in their safe state (told by
/// [`crate::Task::run_failing`]) before they are stopped.
const FAILING_GRACE_NS: u64 = 100_000_000;

/// A task thread's flags: its own stop, and "ticked in the safe state" after a failure.
struct Flags {
    stop: StopFlag,
    safe: StopFlag,
}

/// Now on CLOCK_MONOTONIC, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until `deadline_ns` on CLOCK_MONOTONIC (absolute), retrying on signals.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// How [`run_with`] locks the process's memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LockMemory {
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: every mapped page is faulted in and locked now
    /// (the runtime process, before its PD loop starts).
    #[default]
    Populate,
    /// `… | MCL_ONFAULT`: pages are locked as they are first touched, never all at once. For a
    /// process that starts while a PD loop runs (a restarted `--isolate` child): populating its
    /// whole mapped binary — hundreds of MB of libraries it never touches — is a burst of
    /// kernel work and page-cache traffic the PD loop would feel.
    OnFault,
}

/// Lock all current and future pages in memory, so no page fault stalls a hot loop.
/// Returns a warning message when the OS refuses.
pub fn lock_memory() -> Result<(), String> {
    lock_memory_with(LockMemory::Populate)
}

/// [`lock_memory`] in the given mode.
pub fn lock_memory_with(mode: LockMemory) -> Result<(), String> {
    let mut flags = libc::MCL_CURRENT | libc::MCL_FUTURE;
    if mode == LockMemory::OnFault {
        flags |= libc::MCL_ONFAULT;
    }
    // SAFETY: mlockall takes flags only.
    let rc = unsafe { libc::mlockall(flags) };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "mlockall failed ({}); pages may fault in the hot loops (run as root or raise RLIMIT_MEMLOCK)",
            std::io::Error::last_os_error()
        ))
    }
}

/// Pin the calling thread to `spec.core` and give it 1 ns timer slack; (pinned, warnings).
/// Done before the task is built, so its start-up work runs on its own core.
fn pin(spec: &TaskSpec) -> (bool, Vec<String>) {
    let mut warnings = Vec::new();
    let pinned = core_affinity::set_for_current(core_affinity::CoreId { id: spec.core });
    if !pinned {
        warnings.push(format!(
            "task `{}`: could not pin to core {}; it floats",
            spec.name, spec.core
        ));
    }
    // SAFETY: PR_SET_TIMERSLACK takes an integer argument; it only affects this thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    (pinned, warnings)
}

/// Give the calling thread its FIFO priority (after the task was built at normal priority:
/// a model load or optimisation must not starve the other real-time tasks of its core).
/// Returns (policy description, warnings).
fn make_fifo(spec: &TaskSpec) -> (String, Vec<String>) {
    let mut warnings = Vec::new();
    let param = libc::sched_param {
        sched_priority: spec.priority,
    };
    // SAFETY: `param` is valid; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    let policy = if rc == 0 {
        format!("SCHED_FIFO/{}", spec.priority)
    } else {
        let why = std::io::Error::last_os_error();
        warnings.push(format!(
            "task `{}`: SCHED_FIFO priority {} refused ({why}); running SCHED_OTHER with 1 ns timer slack instead (needs root or CAP_SYS_NICE)",
            spec.name, spec.priority
        ));
        "SCHED_OTHER".to_string()
    };
    (policy, warnings)
}

/// Why the run stopped early: a task that could not start, or one that failed mid-run.
enum Stop {
    Start(RunError),
    Failed(TaskFailure),
}

struct Shared {
    ready: AtomicUsize,
    start_ns: AtomicU64,
    /// Raised by the first failure: every task thread sees it before its next tick.
    run_stop: StopFlag,
    failure: Mutex<Option<Stop>>,
}

impl Shared {
    fn fail(&self, why: Stop) {
        let mut slot = self.failure.lock().unwrap_or_else(|p| p.into_inner());
        slot.get_or_insert(why);
        self.run_stop.raise();
    }

    fn failed(&self, task: &str, tick: Option<u64>, phase: FailurePhase, outcome: Outcome) {
        let (panicked, message) = match outcome {
            Outcome::Error(e) => (false, e.to_string()),
            Outcome::Panic(m) => (true, m),
        };
        self.fail(Stop::Failed(TaskFailure {
            task: task.to_string(),
            tick,
            phase,
            panicked,
            message,
            at_ns: monotonic_ns(),
        }));
    }
}

/// A task call that did not succeed.
enum Outcome {
    Error(TaskError),
    Panic(String),
}

/// Run `f`, turning an error or a panic into an [`Outcome`]. Unwinding stops here, on the
/// task's own thread: the other tasks keep their threads, and the run is stopped in order.
fn guarded<T>(f: impl FnOnce() -> Result<T, TaskError>) -> Result<T, Outcome> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(Outcome::Error(e)),
        Err(payload) => Err(Outcome::Panic(panic_message(payload.as_ref()))),
    }
}

/// Run `schedule` on pinned threads until `limit` or until `stop` is raised.
///
/// Shutdown goes lowest priority first, each task's thread joined before the next is told to
/// stop, so the highest-priority task (the PD loop) keeps running until everything that feeds
/// it has ended.
pub fn run(
    schedule: &Schedule,
    factories: Vec<(String, TaskFactory)>,
    limit: RunLimit,
    stop: &StopFlag,
) -> Result<RunStats, RunError> {
    run_with(schedule, factories, limit, stop, LockMemory::Populate)
}

/// [`run`], locking memory as `lock` says.
pub fn run_with(
    schedule: &Schedule,
    factories: Vec<(String, TaskFactory)>,
    limit: RunLimit,
    stop: &StopFlag,
    lock: LockMemory,
) -> Result<RunStats, RunError> {
    let paired = pair_factories(schedule, factories)?;
    let n = paired.len();
    if let Err(w) = lock_memory_with(lock) {
        tracing::warn!("{w}");
    }
    let shared = Arc::new(Shared {
        ready: AtomicUsize::new(0),
        start_ns: AtomicU64::new(0),
        run_stop: StopFlag::new(),
        failure: Mutex::new(None),
    });
    let task_stops: Vec<StopFlag> = (0..n).map(|_| StopFlag::new()).collect();
    // Raised by a task once it has ticked after being told that the run is failing.
    let safe: Vec<StopFlag> = (0..n).map(|_| StopFlag::new()).collect();
    let mut handles = Vec::with_capacity(n);
    for (((spec, factory), task_stop), safe) in paired
        .into_iter()
        .zip(task_stops.iter().cloned())
        .zip(safe.iter().cloned())
    {
        let shared = shared.clone();
        let name = spec.name.clone();
        let flags = Flags {
            stop: task_stop,
            safe,
        };
        let handle = thread::Builder::new()
            .name(format!("doggy-{}", spec.name))
            .spawn(move || task_thread(spec, factory, limit, shared, flags))
            .map_err(|e| RunError::Spawn(name.clone(), e))?;
        handles.push((name, Some(handle)));
    }
    // Wait for every task to be built. A thread that died while building (a panicking
    // factory) never reports ready: notice it instead of waiting forever.
    while shared.ready.load(Ordering::SeqCst) < n {
        if let Some((name, _)) = handles
            .iter()
            .find(|(_, h)| h.as_ref().is_some_and(|h| h.is_finished()))
        {
            shared.fail(Stop::Start(RunError::Start {
                task: name.clone(),
                error: TaskError::new("its thread ended while building the task"),
            }));
            break;
        }
        thread::sleep(Duration::from_millis(1));
    }
    let start_ns = monotonic_ns() + START_DELAY_NS;
    shared.start_ns.store(start_ns, Ordering::SeqCst);

    // Wait for the run to end by itself, or for a stop (operator or failing task).
    let mut stopped_early = false;
    loop {
        if handles
            .iter()
            .all(|(_, h)| h.as_ref().is_some_and(|h| h.is_finished()))
        {
            break;
        }
        if stop.is_raised() || shared.run_stop.is_raised() {
            stopped_early = stop.is_raised();
            break;
        }
        thread::sleep(Duration::from_millis(5));
    }
    if shared.run_stop.is_raised() {
        // A task failed: before anything is stopped, every other task ticks once in its safe
        // state (the PD loop damping), or `FAILING_GRACE` passes.
        let deadline = monotonic_ns() + FAILING_GRACE_NS;
        while monotonic_ns() < deadline
            && handles.iter().zip(&safe).any(|((_, h), safe)| {
                h.as_ref().is_some_and(|h| !h.is_finished()) && !safe.is_raised()
            })
        {
            thread::sleep(Duration::from_micros(500));
        }
    }
    let mut stats: Vec<Option<TaskStats>> = (0..n).map(|_| None).collect();
    for i in (0..n).rev() {
        task_stops[i].raise();
        let (name, handle) = &mut handles[i];
        if let Some(h) = handle.take() {
            match h.join() {
                Ok(s) => stats[i] = Some(s),
                // Task code runs under `guarded`; this is a panic in the executor's own code.
                Err(p) => shared.failed(
                    name,
                    None,
                    FailurePhase::Tick,
                    Outcome::Panic(panic_message(p.as_ref())),
                ),
            }
        }
    }
    let end_ns = monotonic_ns();
    let failure = shared
        .failure
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .take();
    let duration_ns = match (&failure, limit.duration_ns) {
        (None, Some(d)) => d,
        _ => end_ns.saturating_sub(start_ns),
    };
    let stats = RunStats {
        mode: Mode::Realtime,
        duration_ns,
        wall_ns: end_ns.saturating_sub(start_ns),
        tasks: stats.into_iter().flatten().collect(),
        stopped_early,
    };
    match failure {
        None => Ok(stats),
        Some(Stop::Start(e)) => Err(e),
        Some(Stop::Failed(failure)) => Err(RunError::Failed {
            failure,
            stats: Box::new(stats),
        }),
    }
}

fn task_thread(
    spec: TaskSpec,
    factory: TaskFactory,
    limit: RunLimit,
    shared: Arc<Shared>,
    flags: Flags,
) -> TaskStats {
    let stop = flags.stop;
    let mut stats = TaskStats::new(&spec.name, spec.period_ns, spec.core);
    let (pinned, warnings) = pin(&spec);
    for w in warnings {
        tracing::warn!("{w}");
    }
    stats.pinned = pinned;
    let task = guarded(factory);
    let (policy, warnings) = make_fifo(&spec);
    for w in warnings {
        tracing::warn!("{w}");
    }
    stats.sched_policy = policy;
    shared.ready.fetch_add(1, Ordering::SeqCst);
    let mut task = match task {
        Ok(t) => t,
        Err(outcome) => {
            let error = match outcome {
                Outcome::Error(e) => e,
                Outcome::Panic(m) => TaskError::new(format!("panicked: {m}")),
            };
            shared.fail(Stop::Start(RunError::Start {
                task: spec.name.clone(),
                error,
            }));
            return stats;
        }
    };
    let start_ns = loop {
        let s = shared.start_ns.load(Ordering::SeqCst);
        if s != 0 {
            break s;
        }
        if stop.is_raised() {
            return stats;
        }
        thread::sleep(Duration::from_micros(200));
    };
    let releases = limit.releases(spec.phase_ns, spec.period_ns);
    let mut k = 0u64;
    let mut prev_start = None;
    let mut last_tick = None;
    let mut told_failing = false;
    // Only this task's own flag stops it early: the main thread raises them lowest priority
    // first, so a failing task or an operator stop still shuts down in order.
    while releases.is_none_or(|n| k < n) && !stop.is_raised() {
        let release_ns = start_ns + spec.release_ns(k);
        sleep_until_ns(release_ns);
        let now_ns = monotonic_ns();
        if stop.is_raised() {
            break;
        }
        if !told_failing && shared.run_stop.is_raised() {
            // Another task failed: this tick already runs in the safe state.
            told_failing = true;
            if let Err(outcome) = guarded(|| {
                task.run_failing();
                Ok(())
            }) {
                shared.failed(&spec.name, Some(k), FailurePhase::Tick, outcome);
                return stats;
            }
        }
        let ctx = TickContext {
            tick: k,
            release_ns,
            now_ns,
            period_ns: spec.period_ns,
            mode: Mode::Realtime,
        };
        let result = guarded(|| task.tick(&ctx));
        let end_ns = monotonic_ns();
        if told_failing {
            flags.safe.raise();
        }
        if stats.ticks == 0 {
            stats.first_release_ns = release_ns;
        }
        stats.last_release_ns = release_ns;
        stats.ticks += 1;
        last_tick = Some(k);
        let jitter = prev_start.map(|p: u64| (now_ns - p).abs_diff(spec.period_ns));
        prev_start = Some(now_ns);
        stats.record(now_ns.saturating_sub(release_ns), end_ns - now_ns, jitter);
        if end_ns > release_ns + spec.deadline_ns {
            stats.deadline_misses += 1;
        }
        // Skip releases this tick ran past: each is counted, none is run late in a burst.
        let mut next = k + 1;
        while start_ns + spec.release_ns(next) < end_ns && releases.is_none_or(|n| next < n) {
            next += 1;
            stats.skipped_releases += 1;
            stats.deadline_misses += 1;
        }
        let record = TickRecord {
            tick: k,
            release_ns,
            start_ns: now_ns,
            end_ns,
            exec_ns: end_ns - now_ns,
            deadline_misses: stats.deadline_misses,
            skipped_releases: stats.skipped_releases,
        };
        let result = result.and_then(|()| {
            guarded(|| {
                task.observe(&record);
                Ok(())
            })
        });
        if let Err(outcome) = result {
            shared.failed(&spec.name, Some(k), FailurePhase::Tick, outcome);
            // Finish and drop the task here, on its own thread and at once: a PD task's HAL
            // sends its exit damping now, not after the other threads have been stopped. (A
            // second failure in `finish` changes nothing: the first one is reported.)
            let _ = guarded(|| task.finish());
            drop(task);
            return stats;
        }
        k = next;
    }
    if let Err(outcome) = guarded(|| task.finish()) {
        shared.failed(&spec.name, last_tick, FailurePhase::Finish, outcome);
    }
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Task, TaskError};

    struct Sleepy {
        busy_ns: u64,
        every: u64,
    }
    impl Task for Sleepy {
        fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
            if self.every > 0 && ctx.tick % self.every == self.every - 1 {
                sleep_until_ns(monotonic_ns() + self.busy_ns);
            }
            Ok(())
        }
    }

    #[test]
    fn releases_are_exact_in_count_and_overruns_are_counted() {
        let s = Schedule::new(vec![
            TaskSpec::new("fast", 200.0).priority(80).core(0),
            TaskSpec::new("slow", 20.0)
                .priority(70)
                .core(0)
                .phase_us(1000),
        ])
        .unwrap();
        let f: Vec<(String, TaskFactory)> = vec![
            (
                "fast".into(),
                Box::new(|| {
                    Ok(Box::new(Sleepy {
                        busy_ns: 0,
                        every: 0,
                    }) as Box<dyn Task>)
                }),
            ),
            // Every 5th tick sleeps 2.5 periods: it misses its deadline and skips 2 releases.
            (
                "slow".into(),
                Box::new(|| {
                    Ok(Box::new(Sleepy {
                        busy_ns: 125_000_000,
                        every: 5,
                    }) as Box<dyn Task>)
                }),
            ),
        ];
        let run = run(&s, f, RunLimit::duration_s(1.0), &StopFlag::new()).unwrap();
        let fast = run.task("fast").unwrap();
        // Every release is ticked or counted as skipped (a host stall may skip a few).
        assert_eq!(fast.ticks + fast.skipped_releases, 200, "{fast:?}");
        assert!(fast.ticks >= 180, "{fast:?}");
        let slow = run.task("slow").unwrap();
        // 20 releases: ticks 0..4 run, tick 4 overruns past releases 5 and 6, and so on.
        assert_eq!(slow.ticks + slow.skipped_releases, 20);
        assert!(slow.skipped_releases >= 4, "{slow:?}");
        assert!(slow.deadline_misses >= slow.skipped_releases + 2);
    }

    #[test]
    fn stop_flag_ends_an_unbounded_run() {
        let s = Schedule::new(vec![TaskSpec::new("t", 100.0).priority(10)]).unwrap();
        let stop = StopFlag::new();
        let stopper = stop.clone();
        let t = thread::spawn(move || {
            thread::sleep(Duration::from_millis(300));
            stopper.raise();
        });
        let f: Vec<(String, TaskFactory)> = vec![(
            "t".into(),
            Box::new(|| {
                Ok(Box::new(Sleepy {
                    busy_ns: 0,
                    every: 0,
                }) as Box<dyn Task>)
            }),
        )];
        let run = run(&s, f, RunLimit::until_stopped(), &stop).unwrap();
        t.join().unwrap();
        assert!(run.stopped_early);
        let ticks = run.task("t").unwrap().ticks;
        assert!((10..=40).contains(&ticks), "{ticks}");
    }

    #[test]
    fn start_failure_is_reported_with_the_task_name() {
        let s = Schedule::new(vec![TaskSpec::new("t", 100.0).priority(10)]).unwrap();
        let f: Vec<(String, TaskFactory)> =
            vec![("t".into(), Box::new(|| Err(TaskError::new("no robot"))))];
        let err = run(&s, f, RunLimit::duration_s(1.0), &StopFlag::new()).unwrap_err();
        assert_eq!(err.to_string(), "task `t` failed to start: no robot");
    }

    #[test]
    fn a_panicking_factory_is_reported_not_waited_for() {
        let s = Schedule::new(vec![
            TaskSpec::new("ok", 100.0).priority(20).core(0),
            TaskSpec::new("bad", 100.0)
                .priority(10)
                .core(0)
                .phase_us(1000),
        ])
        .unwrap();
        let f: Vec<(String, TaskFactory)> = vec![
            (
                "ok".into(),
                Box::new(|| {
                    Ok(Box::new(Sleepy {
                        busy_ns: 0,
                        every: 0,
                    }) as Box<dyn Task>)
                }),
            ),
            ("bad".into(), Box::new(|| panic!("factory bug"))),
        ];
        let err = run(&s, f, RunLimit::until_stopped(), &StopFlag::new()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "task `bad` failed to start: panicked: factory bug"
        );
    }

    /// (task, event, tick) in the order they happened.
    type Events = Vec<(&'static str, &'static str, u64)>;

    /// Records, per task, the tick at which it was told the run is failing and the ticks it
    /// ran; `panic_at` panics in that tick.
    struct Watch {
        name: &'static str,
        panic_at: Option<u64>,
        log: Arc<Mutex<Events>>,
        tick: u64,
    }
    impl Task for Watch {
        fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
            self.tick = ctx.tick;
            self.log.lock().unwrap().push((self.name, "tick", ctx.tick));
            if self.panic_at == Some(ctx.tick) {
                panic!("injected fault in {} at tick {}", self.name, ctx.tick);
            }
            Ok(())
        }
        fn run_failing(&mut self) {
            self.log
                .lock()
                .unwrap()
                .push((self.name, "failing", self.tick));
        }
    }
    impl Drop for Watch {
        fn drop(&mut self) {
            self.log
                .lock()
                .unwrap()
                .push((self.name, "dropped", self.tick));
        }
    }

    fn watched(panicking: &'static str, at: u64) -> (Result<RunStats, RunError>, Events) {
        let log = Arc::new(Mutex::new(Vec::new()));
        let mk = |name: &'static str| -> (String, TaskFactory) {
            let log = log.clone();
            let panic_at = (name == panicking).then_some(at);
            (
                name.into(),
                Box::new(move || {
                    Ok(Box::new(Watch {
                        name,
                        panic_at,
                        log,
                        tick: 0,
                    }) as Box<dyn Task>)
                }),
            )
        };
        let s = Schedule::new(vec![
            TaskSpec::new("pd", 500.0).priority(80).core(0),
            TaskSpec::new("policy", 50.0)
                .priority(70)
                .core(0)
                .phase_us(500),
        ])
        .unwrap();
        let r = run(
            &s,
            vec![mk("pd"), mk("policy")],
            RunLimit::until_stopped(),
            &StopFlag::new(),
        );
        let log = log.lock().unwrap().clone();
        (r, log)
    }

    #[test]
    fn a_panicking_task_ends_the_run_at_once_and_is_named_with_tick_and_message() {
        let (r, log) = watched("policy", 3);
        let err = r.unwrap_err();
        assert_eq!(
            err.to_string(),
            "task `policy` panicked at tick 3: injected fault in policy at tick 3"
        );
        let RunError::Failed { failure, stats } = err else {
            panic!("not a task failure")
        };
        assert!(failure.panicked);
        assert_eq!((failure.task.as_str(), failure.tick), ("policy", Some(3)));
        // The statistics until the stop come with the error, for the report.
        assert_eq!(stats.task("policy").unwrap().ticks, 4);
        assert!(stats.task("pd").unwrap().ticks >= 30);
        // The PD task was told before its next tick, and ticked on until it was stopped last.
        let told = log
            .iter()
            .position(|e| *e == ("pd", "failing", e.2))
            .expect("pd told");
        let died = log
            .iter()
            .position(|e| e.0 == "policy" && e.1 == "dropped")
            .unwrap();
        assert!(died < told, "{log:?}");
        assert_eq!(log[told + 1].0, "pd", "{log:?}");
        assert_eq!(log[told + 1].1, "tick", "{log:?}");
        assert_eq!(log.last().unwrap().1, "dropped");
        assert_eq!(log.last().unwrap().0, "pd");
    }

    #[test]
    fn a_panicking_pd_task_is_dropped_on_its_own_thread_at_once() {
        let (r, log) = watched("pd", 10);
        let err = r.unwrap_err();
        let f = err.failure().unwrap();
        assert_eq!(
            (f.task.as_str(), f.tick, f.panicked),
            ("pd", Some(10), true)
        );
        // Dropped (its HAL's exit damping) right after the panicking tick, before anything else
        // happened on the PD thread.
        let i = log.iter().position(|e| *e == ("pd", "tick", 10)).unwrap();
        assert_eq!(
            log[i + 1..].iter().find(|e| e.0 == "pd"),
            Some(&("pd", "dropped", 10))
        );
    }

    #[test]
    fn a_failing_task_stops_the_others_lowest_priority_first() {
        use std::sync::{Arc, Mutex};
        struct Rec(&'static str, Option<u64>, Arc<Mutex<Vec<&'static str>>>);
        impl Task for Rec {
            fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
                if self.1 == Some(ctx.tick) {
                    return Err(TaskError::new("sensor lost"));
                }
                Ok(())
            }
            fn finish(&mut self) -> Result<(), TaskError> {
                self.2.lock().unwrap().push(self.0);
                Ok(())
            }
        }
        let order = Arc::new(Mutex::new(Vec::new()));
        let mk = |name: &'static str, fail: Option<u64>| -> (String, TaskFactory) {
            let order = order.clone();
            (
                name.into(),
                Box::new(move || Ok(Box::new(Rec(name, fail, order)) as Box<dyn Task>)),
            )
        };
        let s = Schedule::new(vec![
            TaskSpec::new("pd", 200.0).priority(80).core(0),
            TaskSpec::new("policy", 50.0)
                .priority(70)
                .core(0)
                .phase_us(500),
            TaskSpec::new("perception", 30.0)
                .priority(60)
                .core(0)
                .phase_us(1500),
        ])
        .unwrap();
        let f = vec![
            mk("pd", None),
            mk("policy", Some(5)),
            mk("perception", None),
        ];
        let err = run(&s, f, RunLimit::until_stopped(), &StopFlag::new()).unwrap_err();
        assert!(!err.failure().unwrap().panicked);
        assert_eq!(
            err.to_string(),
            "task `policy` failed at tick 5: sensor lost"
        );
        let order = order.lock().unwrap().clone();
        // The failing task ends first by itself; the rest stop lowest priority first.
        assert_eq!(order, ["policy", "perception", "pd"]);
    }
}
