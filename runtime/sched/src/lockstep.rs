//! The lockstep executor: one thread, a virtual clock, a fixed release order.
//!
//! Virtual time jumps from one release to the next; at each instant the released tasks run
//! in the schedule's fixed order (priority, then configuration order). Nothing sleeps, so a
//! run goes as fast as the CPU allows, and given the same tasks and inputs it is the same run
//! every time: the basis of `trace_hash`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Instant;

use crate::{
    pair_factories, panic_message, FailurePhase, Mode, RunError, RunLimit, RunStats, Schedule,
    StopFlag, TaskError, TaskFailure, TaskStats, TickContext, TickRecord,
};

/// An error or a caught panic as (panicked, message).
fn guarded(f: impl FnOnce() -> Result<(), TaskError>) -> Result<(), (bool, String)> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err((false, e.to_string())),
        Err(p) => Err((true, panic_message(p.as_ref()))),
    }
}

/// Run `schedule` to `limit` on this thread.
pub fn run(
    schedule: &Schedule,
    factories: Vec<(String, crate::TaskFactory)>,
    limit: RunLimit,
) -> Result<RunStats, RunError> {
    run_until(schedule, factories, limit, &StopFlag::new())
}

/// Like [`run`], also stopping when `stop` is raised (checked at every release).
pub fn run_until(
    schedule: &Schedule,
    factories: Vec<(String, crate::TaskFactory)>,
    limit: RunLimit,
    stop: &StopFlag,
) -> Result<RunStats, RunError> {
    let paired = pair_factories(schedule, factories)?;
    let mut tasks = Vec::with_capacity(paired.len());
    let mut stats = Vec::with_capacity(paired.len());
    for (spec, factory) in paired {
        let task = match catch_unwind(AssertUnwindSafe(factory)) {
            Ok(t) => t,
            Err(p) => Err(TaskError::new(format!(
                "panicked: {}",
                panic_message(p.as_ref())
            ))),
        }
        .map_err(|error| RunError::Start {
            task: spec.name.clone(),
            error,
        })?;
        let mut s = TaskStats::new(&spec.name, spec.period_ns, spec.core);
        s.sched_policy = "lockstep (virtual time, one thread)".to_string();
        stats.push(s);
        tasks.push((spec, task));
    }
    let releases: Vec<Option<u64>> = tasks
        .iter()
        .map(|(spec, _)| limit.releases(spec.phase_ns, spec.period_ns))
        .collect();
    let mut next_tick = vec![0u64; tasks.len()];
    let wall_start = Instant::now();
    let mut stopped_early = false;
    let mut failure = None;

    loop {
        // The next release: earliest time, ties to the earlier task in schedule order.
        let mut chosen: Option<(usize, u64)> = None;
        for (i, (spec, _)) in tasks.iter().enumerate() {
            if releases[i].is_some_and(|n| next_tick[i] >= n) {
                continue;
            }
            let t = spec.release_ns(next_tick[i]);
            if chosen.is_none_or(|(_, best)| t < best) {
                chosen = Some((i, t));
            }
        }
        let Some((i, release_ns)) = chosen else { break };
        if stop.is_raised() {
            stopped_early = true;
            break;
        }
        let (spec, task) = &mut tasks[i];
        let tick = next_tick[i];
        let ctx = TickContext {
            tick,
            release_ns,
            now_ns: release_ns,
            period_ns: spec.period_ns,
            mode: Mode::Lockstep,
        };
        // The bus and the probes stamp in virtual time while the task runs.
        let _now = crate::clock::VirtualNow::at(release_ns);
        let started = Instant::now();
        let result = guarded(|| task.tick(&ctx));
        let exec_ns = started.elapsed().as_nanos() as u64;
        let s = &mut stats[i];
        if tick == 0 {
            s.first_release_ns = release_ns;
        }
        s.last_release_ns = release_ns;
        s.ticks += 1;
        s.record(0, exec_ns, (tick > 0).then_some(0));
        let record = TickRecord {
            tick,
            release_ns,
            start_ns: release_ns,
            end_ns: release_ns,
            exec_ns,
            deadline_misses: 0,
            skipped_releases: 0,
        };
        let result = result.and_then(|()| {
            guarded(|| {
                task.observe(&record);
                Ok(())
            })
        });
        next_tick[i] += 1;
        if let Err((panicked, message)) = result {
            failure = Some(TaskFailure {
                task: spec.name.clone(),
                tick: Some(tick),
                phase: FailurePhase::Tick,
                panicked,
                message,
                at_ns: release_ns,
            });
            break;
        }
    }
    let last_release = stats.iter().map(|s| s.last_release_ns).max().unwrap_or(0);
    let duration_ns = match (&failure, limit.duration_ns) {
        (None, Some(d)) => d,
        _ => last_release,
    };
    // Shut down lowest priority first: the PD loop keeps the robot safe to the end.
    for (i, (spec, task)) in tasks.iter_mut().enumerate().rev() {
        // A last drain happens at the task's last tick, in virtual time.
        let _now = crate::clock::VirtualNow::at(stats[i].last_release_ns);
        if let Err((panicked, message)) = guarded(|| task.finish()) {
            failure.get_or_insert(TaskFailure {
                task: spec.name.clone(),
                tick: next_tick[i].checked_sub(1),
                phase: FailurePhase::Finish,
                panicked,
                message,
                at_ns: duration_ns,
            });
        }
    }
    let stats = RunStats {
        mode: Mode::Lockstep,
        duration_ns,
        wall_ns: wall_start.elapsed().as_nanos() as u64,
        tasks: stats,
        stopped_early,
    };
    match failure {
        None => Ok(stats),
        Some(failure) => Err(RunError::Failed {
            failure,
            stats: Box::new(stats),
        }),
    }
}

#[cfg(test)]
mod tests {
    use std::cell::RefCell;
    use std::rc::Rc;
    use std::sync::{Arc, Mutex};

    use super::*;
    use crate::{Task, TaskError, TaskFactory, TaskSpec};

    struct Log {
        name: &'static str,
        log: Arc<Mutex<Vec<(u64, &'static str)>>>,
        fail_at: Option<u64>,
    }
    impl Task for Log {
        fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
            self.log.lock().unwrap().push((ctx.now_ns, self.name));
            if self.fail_at == Some(ctx.tick) {
                return Err(TaskError::new("boom"));
            }
            Ok(())
        }
    }

    fn factory(
        name: &'static str,
        log: &Arc<Mutex<Vec<(u64, &'static str)>>>,
        fail_at: Option<u64>,
    ) -> (String, TaskFactory) {
        let log = log.clone();
        (
            name.to_string(),
            Box::new(move || Ok(Box::new(Log { name, log, fail_at }) as Box<dyn Task>)),
        )
    }

    fn schedule() -> Schedule {
        Schedule::new(vec![
            TaskSpec::new("pd", 500.0).priority(80),
            TaskSpec::new("policy", 50.0)
                .priority(70)
                .phase_us(500)
                .core(0),
            TaskSpec::new("perception", 30.0)
                .priority(60)
                .phase_us(1000)
                .core(0),
        ])
        .unwrap()
    }

    #[test]
    fn exact_tick_counts_and_release_order() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let f = vec![
            factory("perception", &log, None),
            factory("pd", &log, None),
            factory("policy", &log, None),
        ];
        let run = run(&schedule(), f, RunLimit::duration_s(2.0)).unwrap();
        assert_eq!(run.task("pd").unwrap().ticks, 1000);
        assert_eq!(run.task("policy").unwrap().ticks, 100);
        assert_eq!(run.task("perception").unwrap().ticks, 60);
        let log = log.lock().unwrap();
        // Time never goes backwards, and every release is at its ideal virtual time.
        assert!(log.windows(2).all(|w| w[0].0 <= w[1].0));
        assert_eq!(log[0], (0, "pd"));
        assert_eq!(log[1], (500_000, "policy"));
        assert_eq!(log[2], (1_000_000, "perception"));
        let third_perception = log.iter().filter(|e| e.1 == "perception").nth(2).unwrap();
        assert_eq!(third_perception.0, 1_000_000 + 2 * 33_333_333);
    }

    #[test]
    fn same_instant_releases_run_in_priority_order() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let s = Schedule::new(vec![
            TaskSpec::new("low", 10.0).priority(10).core(1),
            TaskSpec::new("high", 10.0).priority(90).core(0),
        ])
        .unwrap();
        run(
            &s,
            vec![factory("low", &log, None), factory("high", &log, None)],
            RunLimit::duration_s(0.3),
        )
        .unwrap();
        let names: Vec<_> = log.lock().unwrap().iter().map(|e| e.1).collect();
        assert_eq!(names, ["high", "low", "high", "low", "high", "low"]);
    }

    #[test]
    fn a_failing_task_stops_the_run_and_is_named() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let f = vec![
            factory("perception", &log, None),
            factory("pd", &log, None),
            factory("policy", &log, Some(3)),
        ];
        let err = run(&schedule(), f, RunLimit::duration_s(2.0)).unwrap_err();
        assert_eq!(err.to_string(), "task `policy` failed at tick 3: boom");
    }

    #[test]
    fn a_panicking_task_stops_the_run_with_its_tick_message_and_the_stats_so_far() {
        struct Boom;
        impl Task for Boom {
            fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
                assert!(ctx.tick < 7, "tick {} is one too many", ctx.tick);
                Ok(())
            }
        }
        let log = Arc::new(Mutex::new(Vec::new()));
        let f = vec![
            factory("perception", &log, None),
            factory("pd", &log, None),
            (
                "policy".to_string(),
                Box::new(|| Ok(Box::new(Boom) as Box<dyn Task>)) as TaskFactory,
            ),
        ];
        let err = run(&schedule(), f, RunLimit::duration_s(2.0)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "task `policy` panicked at tick 7: tick 7 is one too many"
        );
        let RunError::Failed { failure, stats } = err else {
            panic!("not a task failure")
        };
        assert_eq!(failure.at_ns, 500_000 + 7 * 20_000_000);
        assert_eq!(stats.task("policy").unwrap().ticks, 8);
        assert_eq!(stats.duration_ns, failure.at_ns);
    }

    #[test]
    fn missing_and_extra_factories_are_wiring_errors() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let err = run(
            &schedule(),
            vec![factory("pd", &log, None)],
            RunLimit::duration_s(1.0),
        )
        .unwrap_err();
        assert!(err.to_string().contains("nothing implements it"), "{err}");
        let f = vec![
            factory("perception", &log, None),
            factory("pd", &log, None),
            factory("policy", &log, None),
            factory("extra", &log, None),
        ];
        let err = run(&schedule(), f, RunLimit::duration_s(1.0)).unwrap_err();
        assert!(err.to_string().contains("`extra`"), "{err}");
    }

    #[test]
    fn finish_runs_lowest_priority_first() {
        struct Fin(&'static str, Rc<RefCell<Vec<&'static str>>>);
        impl Task for Fin {
            fn tick(&mut self, _: &TickContext) -> Result<(), TaskError> {
                Ok(())
            }
            fn finish(&mut self) -> Result<(), TaskError> {
                self.1.borrow_mut().push(self.0);
                Ok(())
            }
        }
        // Factories run on this thread in lockstep, so an Rc is fine inside them; the
        // factory itself must be Send, hence the thread-local.
        thread_local!(static ORDER: Rc<RefCell<Vec<&'static str>>> = Rc::new(RefCell::new(Vec::new())));
        let mk = |n: &'static str| -> (String, TaskFactory) {
            (
                n.into(),
                Box::new(move || Ok(Box::new(Fin(n, ORDER.with(|o| o.clone()))) as Box<dyn Task>)),
            )
        };
        run(
            &schedule(),
            vec![mk("pd"), mk("policy"), mk("perception")],
            RunLimit::duration_s(0.1),
        )
        .unwrap();
        assert_eq!(
            ORDER.with(|o| o.borrow().clone()),
            ["perception", "policy", "pd"]
        );
    }
}
