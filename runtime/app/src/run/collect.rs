//! The outcome of a finished run: what the executor measured, what the isolated children
//! sent back, and what every task and backend filed in the run's `Summaries` as it ended.

use doggy_monitor::MonitorReport;
use doggy_sched::{RunStats, Schedule};

use super::RunOutcome;
use crate::wiring::RunWiring;

/// What a finished run leaves to collect its outcome from.
pub(super) struct Finished {
    pub(super) stats: RunStats,
    pub(super) failure: Option<doggy_sched::TaskFailure>,
    pub(super) memory: doggy_sched::memory::MemorySummary,
    pub(super) wiring: RunWiring,
    pub(super) supervisor: Option<crate::supervisor::Supervisor>,
    pub(super) operator_stopped: bool,
    pub(super) schedule: Schedule,
}

/// The outcome of a finished run: the executor's statistics with the isolated children's,
/// every trace, latency and summary the tasks handed over as they ended.
pub(super) fn collect(f: Finished) -> RunOutcome {
    let Finished {
        mut stats,
        failure,
        memory,
        wiring,
        supervisor,
        operator_stopped,
        schedule,
    } = f;
    let summaries = &wiring.summaries;
    let mut traces: Vec<(String, doggy_bus::Trace)> =
        summaries.take(crate::wiring::TRACES).unwrap_or_default();
    let mut drift: Vec<(String, doggy_sched::drift::DriftSummary)> =
        summaries.take(crate::wiring::DRIFT).unwrap_or_default();
    drift.sort_by(|a, b| a.0.cmp(&b.0));
    let mut restarts = std::collections::BTreeMap::new();
    let mut child_latencies = Vec::new();
    if let Some(sup) = supervisor {
        let iso = sup.finish();
        stats.tasks.extend(iso.tasks);
        traces.extend(iso.traces);
        child_latencies = iso.latencies;
        restarts = iso.restarts;
        // An operator stop reached the executor through the supervisor.
        stats.stopped_early |= operator_stopped;
    }
    // Every in-process task (and so every subscriber) has been dropped: their latencies are
    // collected. Isolated tasks' subscribers measured in their own processes (same
    // CLOCK_MONOTONIC) and sent theirs in their stats files.
    let mut latencies = wiring.latencies.take();
    latencies.extend(child_latencies);
    latencies.sort_by(|a, b| (&a.service, &a.owner).cmp(&(&b.service, &b.owner)));
    let trace_hash = doggy_bus::combine_traces(&traces);
    let record = summaries.take(doggy_record::SUMMARY);
    let live_view = summaries.take(doggy_record::LIVE_SUMMARY);
    let MonitorReport {
        robot,
        perception,
        safety,
        series: robot_series,
    } = summaries.take(doggy_monitor::SUMMARY).unwrap_or_default();
    RunOutcome {
        stats,
        robot,
        perception,
        safety,
        traces,
        trace_hash,
        schedule,
        restarts,
        // The Go2 HAL hands its statistics over when dropped (after its exit damping),
        // which the executor has done by now.
        go2: summaries.take(doggy_go2::STATS_SUMMARY),
        physics_wall_ns: summaries.take(doggy_mujoco::PHYSICS_WALL_SUMMARY),
        latencies,
        memory,
        drift,
        record,
        live_view,
        robot_series,
        failure,
    }
}
