//! An isolated task's timing, rebuilt from its `TaskTiming` telemetry across incarnations.

use doggy_contract::TaskTiming;
use doggy_sched::{TaskSpec, TaskStats};

/// Per-task timing rebuilt from `TaskTiming` samples across incarnations.
pub(super) struct Aggregate {
    /// The statistics so far.
    pub(super) stats: TaskStats,
    last_tick: Option<u64>,
    prev_start: Option<u64>,
    base_misses: u64,
    base_skipped: u64,
    cur_misses: u64,
    cur_skipped: u64,
}

impl Aggregate {
    pub(super) fn new(spec: &TaskSpec) -> Self {
        let mut stats = TaskStats::new(&spec.name, spec.period_ns, spec.core);
        stats.sched_policy = "unknown (isolated; no clean exit)".to_string();
        Self {
            stats,
            last_tick: None,
            prev_start: None,
            base_misses: 0,
            base_skipped: 0,
            cur_misses: 0,
            cur_skipped: 0,
        }
    }

    pub(super) fn add(&mut self, t: &TaskTiming) {
        // A tick number that does not grow starts a new incarnation: its counters restart,
        // and every release between the last tick of the old one and the first of the new
        // one (releases are on CLOCK_MONOTONIC in every process) was missed.
        if self.last_tick.is_some_and(|last| t.tick <= last) {
            let gap = t.release_ns.saturating_sub(self.stats.last_release_ns);
            let missed = (gap / self.stats.period_ns.max(1)).saturating_sub(1);
            self.base_misses += self.cur_misses + missed;
            self.base_skipped += self.cur_skipped;
            self.prev_start = None;
        }
        self.last_tick = Some(t.tick);
        self.cur_misses = t.deadline_misses;
        self.cur_skipped = t.skipped_releases;
        let s = &mut self.stats;
        if s.ticks == 0 {
            s.first_release_ns = t.release_ns;
        }
        s.ticks += 1;
        s.last_release_ns = t.release_ns;
        s.deadline_misses = self.base_misses + self.cur_misses;
        s.skipped_releases = self.base_skipped + self.cur_skipped;
        s.wakeup_latency
            .saturating_record(t.start_ns.saturating_sub(t.release_ns));
        s.exec_time.saturating_record(t.exec_ns);
        if let Some(p) = self.prev_start {
            s.period_jitter
                .saturating_record(t.start_ns.saturating_sub(p).abs_diff(s.period_ns));
        }
        self.prev_start = Some(t.start_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timing(tick: u64, release: u64, start: u64, misses: u64, skipped: u64) -> TaskTiming {
        let mut t = TaskTiming::default();
        t.tick = tick;
        t.release_ns = release;
        t.start_ns = start;
        t.end_ns = start + 1000;
        t.exec_ns = 1000;
        t.deadline_misses = misses;
        t.skipped_releases = skipped;
        t
    }

    #[test]
    fn telemetry_of_several_incarnations_adds_up() {
        let spec = TaskSpec::new("perception", 50.0);
        let mut agg = Aggregate::new(&spec);
        let p = 20_000_000;
        // First incarnation: 3 ticks, one skipped release at the end.
        agg.add(&timing(0, 0, 10, 0, 0));
        agg.add(&timing(1, p, p + 10, 0, 0));
        agg.add(&timing(2, 2 * p, 2 * p + 10, 2, 1));
        // Killed; the new one counts from tick 0 with its own counters.
        agg.add(&timing(0, 10 * p, 10 * p + 30, 0, 0));
        agg.add(&timing(1, 11 * p, 11 * p + 30, 1, 0));
        let s = &agg.stats;
        assert_eq!(s.ticks, 5);
        // 2 + 1 of the incarnations' own, and the 7 releases (3p … 9p) nobody ran while the
        // task was dead: a killed or frozen task does not read "0 misses".
        assert_eq!(s.deadline_misses, 2 + 1 + 7);
        assert_eq!(s.skipped_releases, 1);
        assert_eq!(s.first_release_ns, 0);
        assert_eq!(s.last_release_ns, 11 * p);
        // Jitter only within an incarnation: 3 samples, all 0 (no 8-period gap).
        assert_eq!(s.period_jitter.len(), 3);
        assert_eq!(s.period_jitter.max(), 0);
        assert_eq!(s.wakeup_latency.max(), 30);
    }
}
