//! Timing statistics of a run: every sample in an HDR histogram, nothing filtered.

use hdrhistogram::Histogram;

/// Highest value a timing histogram holds, ns (10 s); larger samples saturate to it and are
/// still counted.
const HIST_MAX_NS: u64 = 10_000_000_000;

/// An empty histogram of ns latencies, 1 ns to 10 s at 3 significant digits (the bounds of
/// every timing figure of a run).
pub(crate) fn latency_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, HIST_MAX_NS, 3).expect("static histogram bounds are valid")
}

/// Wakeup-latency samples kept as a time series per task (for spike plots); later ticks are
/// only in the histograms.
pub const LATENCY_SERIES_MAX: usize = 100_000;

/// Timing of one task over a run.
#[derive(Debug, Clone)]
pub struct TaskStats {
    /// Task name.
    pub name: String,
    /// Period, ns.
    pub period_ns: u64,
    /// Core the task was pinned to (or would be, in lockstep).
    pub core: usize,
    /// Scheduling policy actually obtained, e.g. `SCHED_FIFO/80`, or `SCHED_OTHER` with why.
    pub sched_policy: String,
    /// Whether pinning to `core` succeeded.
    pub pinned: bool,
    /// Ticks executed.
    pub ticks: u64,
    /// Ticks that finished after their deadline.
    pub deadline_misses: u64,
    /// Releases skipped because an earlier tick ran past them (each also a deadline miss).
    pub skipped_releases: u64,
    /// Release → start, ns.
    pub wakeup_latency: Histogram<u64>,
    /// Start → end, ns (wall clock, in both modes).
    pub exec_time: Histogram<u64>,
    /// |start_k − start_{k−1} − period|, ns.
    pub period_jitter: Histogram<u64>,
    /// First ticks' wakeup latency, ns, in tick order (capped at [`LATENCY_SERIES_MAX`]).
    pub wakeup_series: Vec<u32>,
    /// Executor time of the first and last release, ns.
    pub first_release_ns: u64,
    /// See `first_release_ns`.
    pub last_release_ns: u64,
}

impl TaskStats {
    /// Empty statistics of a task (no ticks yet), its histograms pre-sized.
    pub fn new(name: &str, period_ns: u64, core: usize) -> Self {
        let hist = latency_histogram;
        Self {
            name: name.to_string(),
            period_ns,
            core,
            sched_policy: String::new(),
            pinned: false,
            ticks: 0,
            deadline_misses: 0,
            skipped_releases: 0,
            wakeup_latency: hist(),
            exec_time: hist(),
            period_jitter: hist(),
            wakeup_series: Vec::with_capacity(LATENCY_SERIES_MAX),
            first_release_ns: 0,
            last_release_ns: 0,
        }
    }

    /// Record one tick. Allocation-free: histograms are preallocated for their whole range.
    pub(crate) fn record(&mut self, wakeup_ns: u64, exec_ns: u64, jitter_ns: Option<u64>) {
        self.wakeup_latency.saturating_record(wakeup_ns);
        self.exec_time.saturating_record(exec_ns);
        if let Some(j) = jitter_ns {
            self.period_jitter.saturating_record(j);
        }
        if self.wakeup_series.len() < self.wakeup_series.capacity() {
            self.wakeup_series
                .push(wakeup_ns.min(u32::MAX as u64) as u32);
        }
    }

    /// Achieved release rate, Hz: ticks over the span from first to last release.
    pub fn rate_hz(&self) -> f64 {
        if self.ticks < 2 {
            return 0.0;
        }
        (self.ticks - 1) as f64 * 1e9 / (self.last_release_ns - self.first_release_ns) as f64
    }
}

/// Everything a run measured.
#[derive(Debug, Clone)]
pub struct RunStats {
    /// Which executor ran.
    pub mode: crate::Mode,
    /// Executor time from start to the end of the run, ns.
    pub duration_ns: u64,
    /// Wall-clock time the run took, ns.
    pub wall_ns: u64,
    /// Per task, in schedule order.
    pub tasks: Vec<TaskStats>,
    /// True when the run ended on the stop flag rather than its duration.
    pub stopped_early: bool,
}

impl RunStats {
    /// A task's stats by name.
    pub fn task(&self, name: &str) -> Option<&TaskStats> {
        self.tasks.iter().find(|t| t.name == name)
    }
}
