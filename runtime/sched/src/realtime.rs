//! The real-time executor: a pinned thread per task, absolute-time releases.
//!
//! Each task thread is pinned to its core, asks for `SCHED_FIFO` at its priority (falling
//! back to `SCHED_OTHER` with a one-line warning saying why), sets its timer slack to 1 ns,
//! builds its task, and then sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`
//! until each release `start + phase + k·period`. Releases are computed from the start time,
//! never from the previous wakeup, so the schedule cannot drift. A tick that ends after its
//! deadline is a deadline miss; releases it ran past are skipped and counted.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::Duration;

use crate::{
    pair_factories, Mode, RunError, RunLimit, RunStats, Schedule, StopFlag, TaskFactory, TaskSpec,
    TaskStats, TickContext, TickRecord,
};

/// Time between the last task becoming ready and the first release: lets every thread reach
/// its first sleep before anything is due.
const START_DELAY_NS: u64 = 50_000_000;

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

/// Lock all current and future pages in memory, so no page fault stalls a hot loop.
/// Returns a warning message when the OS refuses.
pub fn lock_memory() -> Result<(), String> {
    // SAFETY: mlockall takes flags only.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "mlockall failed ({}); pages may fault in the hot loops (run as root or raise RLIMIT_MEMLOCK)",
            std::io::Error::last_os_error()
        ))
    }
}

/// Make the calling thread real-time: pin, FIFO priority, 1 ns timer slack.
/// Returns (pinned, policy description, warnings).
fn make_realtime(spec: &TaskSpec) -> (bool, String, Vec<String>) {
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
    (pinned, policy, warnings)
}

struct Shared {
    ready: AtomicUsize,
    start_ns: AtomicU64,
    run_stop: StopFlag,
    failure: Mutex<Option<RunError>>,
}

impl Shared {
    fn fail(&self, err: RunError) {
        let mut slot = self.failure.lock().unwrap_or_else(|p| p.into_inner());
        slot.get_or_insert(err);
        self.run_stop.raise();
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
    let paired = pair_factories(schedule, factories)?;
    let n = paired.len();
    if let Err(w) = lock_memory() {
        tracing::warn!("{w}");
    }
    let shared = Arc::new(Shared {
        ready: AtomicUsize::new(0),
        start_ns: AtomicU64::new(0),
        run_stop: StopFlag::new(),
        failure: Mutex::new(None),
    });
    let task_stops: Vec<StopFlag> = (0..n).map(|_| StopFlag::new()).collect();
    let mut handles = Vec::with_capacity(n);
    for ((spec, factory), task_stop) in paired.into_iter().zip(task_stops.iter().cloned()) {
        let shared = shared.clone();
        let name = spec.name.clone();
        let handle = thread::Builder::new()
            .name(format!("doggy-{}", spec.name))
            .spawn(move || task_thread(spec, factory, limit, shared, task_stop))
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
            shared.fail(RunError::Panicked(name.clone()));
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
    let mut stats: Vec<Option<TaskStats>> = (0..n).map(|_| None).collect();
    for i in (0..n).rev() {
        task_stops[i].raise();
        let (name, handle) = &mut handles[i];
        if let Some(h) = handle.take() {
            match h.join() {
                Ok(s) => stats[i] = Some(s),
                Err(_) => shared.fail(RunError::Panicked(name.clone())),
            }
        }
    }
    let end_ns = monotonic_ns();
    if let Some(err) = shared
        .failure
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .take()
    {
        return Err(err);
    }
    let duration_ns = limit.duration_ns.unwrap_or(end_ns.saturating_sub(start_ns));
    Ok(RunStats {
        mode: Mode::Realtime,
        duration_ns,
        wall_ns: end_ns.saturating_sub(start_ns),
        tasks: stats.into_iter().flatten().collect(),
        stopped_early,
    })
}

fn task_thread(
    spec: TaskSpec,
    factory: TaskFactory,
    limit: RunLimit,
    shared: Arc<Shared>,
    stop: StopFlag,
) -> TaskStats {
    let mut stats = TaskStats::new(&spec.name, spec.period_ns, spec.core);
    let (pinned, policy, warnings) = make_realtime(&spec);
    for w in warnings {
        tracing::warn!("{w}");
    }
    stats.pinned = pinned;
    stats.sched_policy = policy;
    let task = factory();
    shared.ready.fetch_add(1, Ordering::SeqCst);
    let mut task = match task {
        Ok(t) => t,
        Err(error) => {
            shared.fail(RunError::Start {
                task: spec.name.clone(),
                error,
            });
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
    // Only this task's own flag stops it early: the main thread raises them lowest priority
    // first, so a failing task or an operator stop still shuts down in order.
    while releases.is_none_or(|n| k < n) && !stop.is_raised() {
        let release_ns = start_ns + spec.release_ns(k);
        sleep_until_ns(release_ns);
        let now_ns = monotonic_ns();
        if stop.is_raised() {
            break;
        }
        let ctx = TickContext {
            tick: k,
            release_ns,
            now_ns,
            period_ns: spec.period_ns,
            mode: Mode::Realtime,
        };
        let result = task.tick(&ctx);
        let end_ns = monotonic_ns();
        if stats.ticks == 0 {
            stats.first_release_ns = release_ns;
        }
        stats.last_release_ns = release_ns;
        stats.ticks += 1;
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
        task.observe(&TickRecord {
            tick: k,
            release_ns,
            start_ns: now_ns,
            end_ns,
            exec_ns: end_ns - now_ns,
            deadline_misses: stats.deadline_misses,
            skipped_releases: stats.skipped_releases,
        });
        if let Err(error) = result {
            shared.fail(RunError::Tick {
                task: spec.name.clone(),
                tick: k,
                error,
            });
            break;
        }
        k = next;
    }
    if let Err(error) = task.finish() {
        shared.fail(RunError::Finish {
            task: spec.name.clone(),
            error,
        });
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
        assert_eq!(err.to_string(), "task `bad` panicked");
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
        assert_eq!(
            err.to_string(),
            "task `policy` failed at tick 5: sensor lost"
        );
        let order = order.lock().unwrap().clone();
        // The failing task ends first by itself; the rest stop lowest priority first.
        assert_eq!(order, ["policy", "perception", "pd"]);
    }
}
