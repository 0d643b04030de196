//! Timing baselines for doggy-rt's jitter tests and benchmarks.
//!
//! A real-time claim only means something next to what the machine itself can do. This crate
//! measures that floor the way `cyclictest` does — a thread pinned to a core, at a FIFO
//! priority, sleeping to absolute `CLOCK_MONOTONIC` release times and recording how late it
//! woke — with the same release mechanism the runtime's executor uses, so a test can compare
//! the PD loop's wakeup latency against it in the same run.
//!
//! [`check_pd_jitter`] is the one jitter assertion the CI tests make (and that a disturbed PD
//! loop must fail); the bounds and why they are what they are: docs/timing.md.
//!
//! ```
//! let floor = doggy_latency_tests::cyclic_floor(0, 10, 2_000_000, 200_000_000);
//! assert_eq!(floor.samples.len(), 100);
//! assert!(floor.percentile_ns(0.5) < 200_000_000);
//! ```

use doggy_sched::TaskStats;
use hdrhistogram::Histogram;

/// Absolute slack added to every ratio bound, ns: one host-level hiccup on a shared vCPU.
pub const SLACK_NS: u64 = 100_000;
/// PD wakeup p99 may be this many times the floor's p99 (plus [`SLACK_NS`]).
pub const WAKEUP_FACTOR: u64 = 3;
/// PD period-jitter p99 may be this many times the floor's p99 (plus 2 × [`SLACK_NS`]).
pub const JITTER_FACTOR: u64 = 4;
/// Deadline misses (skipped releases included) allowed, per mille of releases, on top of
/// [`MISS_FACTOR`] × the floor's own fraction of wakeups later than half a period.
pub const MISS_PER_MILLE: u64 = 10;
/// See [`MISS_PER_MILLE`].
pub const MISS_FACTOR: f64 = 3.0;

/// What the jitter check measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JitterFigures {
    /// Floor p99, ns.
    pub floor_p99_ns: u64,
    /// PD wakeup p99, ns.
    pub wakeup_p99_ns: u64,
    /// PD |start-to-start − period| p99, ns.
    pub jitter_p99_ns: u64,
    /// Deadline misses.
    pub misses: u64,
    /// Releases due.
    pub releases: u64,
    /// Fraction of the floor's wakeups later than half a period.
    pub floor_late: f64,
}

impl JitterFigures {
    /// PD wakeup p99 over the floor p99.
    pub fn wakeup_ratio(&self) -> f64 {
        self.wakeup_p99_ns as f64 / self.floor_p99_ns.max(1) as f64
    }
    /// PD period-jitter p99 over the floor p99.
    pub fn jitter_ratio(&self) -> f64 {
        self.jitter_p99_ns as f64 / self.floor_p99_ns.max(1) as f64
    }
}

impl std::fmt::Display for JitterFigures {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "floor p99 {:.1} µs ({:.2}% later than half a period); PD wakeup p99 {:.1} µs (×{:.2}), period jitter p99 {:.1} µs (×{:.2}), misses {}/{}",
            self.floor_p99_ns as f64 / 1e3,
            self.floor_late * 100.0,
            self.wakeup_p99_ns as f64 / 1e3,
            self.wakeup_ratio(),
            self.jitter_p99_ns as f64 / 1e3,
            self.jitter_ratio(),
            self.misses,
            self.releases
        )
    }
}

/// The PD jitter assertion: every one of `releases` releases accounted for (run or counted as
/// skipped), wakeup p99 ≤ [`WAKEUP_FACTOR`] × floor p99 + [`SLACK_NS`], period-jitter p99 ≤
/// [`JITTER_FACTOR`] × floor p99 + 2 × [`SLACK_NS`], deadline misses ≤ [`MISS_PER_MILLE`] ‰ +
/// [`MISS_FACTOR`] × the floor's fraction of wakeups later than half a period.
/// `Err` says which bound failed, with every figure.
pub fn check_pd_jitter(
    floor: &Floor,
    pd: &TaskStats,
    releases: u64,
) -> Result<JitterFigures, String> {
    let floor_p99_ns = floor.percentile_ns(0.99);
    let floor_late = floor.fraction_above(pd.period_ns / 2);
    let fig = JitterFigures {
        floor_p99_ns,
        floor_late,
        wakeup_p99_ns: pd.wakeup_latency.value_at_quantile(0.99),
        jitter_p99_ns: pd.period_jitter.value_at_quantile(0.99),
        misses: pd.deadline_misses,
        releases,
    };
    let mut failed = Vec::new();
    if pd.ticks + pd.skipped_releases != releases {
        failed.push(format!(
            "{} ticks + {} skipped ≠ {releases} releases",
            pd.ticks, pd.skipped_releases
        ));
    }
    let wake_bound = WAKEUP_FACTOR * floor_p99_ns + SLACK_NS;
    if fig.wakeup_p99_ns > wake_bound {
        failed.push(format!(
            "wakeup p99 above {:.1} µs",
            wake_bound as f64 / 1e3
        ));
    }
    let jitter_bound = JITTER_FACTOR * floor_p99_ns + 2 * SLACK_NS;
    if fig.jitter_p99_ns > jitter_bound {
        failed.push(format!(
            "period jitter p99 above {:.1} µs",
            jitter_bound as f64 / 1e3
        ));
    }
    let allowed = releases as f64 * (MISS_PER_MILLE as f64 / 1000.0 + MISS_FACTOR * floor_late);
    if fig.misses as f64 > allowed {
        failed.push(format!("more than {allowed:.0} deadline misses"));
    }
    if failed.is_empty() {
        Ok(fig)
    } else {
        Err(format!("{}: {fig}", failed.join(", ")))
    }
}

/// Wakeup latencies of a cyclic loop.
#[derive(Debug, Clone)]
pub struct Floor {
    /// Every wakeup latency, ns.
    pub samples: Histogram<u64>,
    /// Scheduling policy obtained (`SCHED_FIFO/<prio>` or `SCHED_OTHER`).
    pub policy: String,
}

impl Floor {
    /// Latency at quantile `q` (0..=1), ns.
    pub fn percentile_ns(&self, q: f64) -> u64 {
        self.samples.value_at_quantile(q)
    }

    /// Fraction of wakeups later than `ns`.
    pub fn fraction_above(&self, ns: u64) -> f64 {
        let n = self.samples.len();
        if n == 0 {
            return 0.0;
        }
        (n - self.samples.count_between(0, ns)) as f64 / n as f64
    }
}

/// Run a cyclictest-style loop on `core` at FIFO `priority` (SCHED_OTHER if refused) with
/// period `period_ns` for `duration_ns`, on a new thread, and return its wakeup latencies.
pub fn cyclic_floor(core: usize, priority: i32, period_ns: u64, duration_ns: u64) -> Floor {
    std::thread::spawn(move || {
        let _ = core_affinity::set_for_current(core_affinity::CoreId { id: core });
        // SAFETY: plain syscalls on the calling thread with valid arguments.
        let policy = unsafe {
            libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
            let param = libc::sched_param {
                sched_priority: priority,
            };
            if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 {
                format!("SCHED_FIFO/{priority}")
            } else {
                "SCHED_OTHER".to_string()
            }
        };
        let mut samples = Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("static bounds");
        let start = doggy_sched::realtime::monotonic_ns() + 10_000_000;
        let n = duration_ns / period_ns;
        for k in 0..n {
            let release = start + k * period_ns;
            doggy_sched::realtime::sleep_until_ns(release);
            let late = doggy_sched::realtime::monotonic_ns().saturating_sub(release);
            samples.saturating_record(late.max(1));
        }
        Floor { samples, policy }
    })
    .join()
    .expect("the floor thread does not panic")
}
