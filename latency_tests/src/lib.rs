//! Timing baselines for doggy-rt's jitter tests and benchmarks.
//!
//! A real-time claim only means something next to what the machine itself can do. This crate
//! measures that floor the way `cyclictest` does — a thread pinned to a core, at a FIFO
//! priority, sleeping to absolute `CLOCK_MONOTONIC` release times and recording how late it
//! woke — with the same release mechanism the runtime's executor uses, so a test can compare
//! the PD loop's wakeup latency against it in the same run.
//!
//! ```
//! let floor = doggy_latency_tests::cyclic_floor(0, 10, 2_000_000, 200_000_000);
//! assert_eq!(floor.samples.len(), 100);
//! assert!(floor.percentile_ns(0.5) < 200_000_000);
//! ```

use hdrhistogram::Histogram;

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
