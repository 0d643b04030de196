//! Drift of each task's release schedule (the soak figures). A [`DriftProbe`], fed each
//! tick's timing by the task wrapper (allocation-free), keeps a wakeup-latency histogram of
//! the first and of the most recent complete window of executor time, and checks every
//! release against the ideal grid `first_release + tick · period` — a schedule that drifts
//! shows up as a growing offset or a later-window latency shift.
//!
//! ```
//! let mut probe = doggy_sched::drift::DriftProbe::new("pd", 1_000_000_000);
//! for k in 0..3000u64 {
//!     let release_ns = 5_000_000 + k * 2_000_000;
//!     probe.observe(&doggy_sched::TickRecord {
//!         tick: k, release_ns, start_ns: release_ns + 20_000, ..Default::default()
//!     });
//! }
//! let s = probe.summary().1;
//! assert_eq!(s.release_offset_max_ns, 0);
//! assert_eq!(s.first_window.ticks, 500);
//! assert!((s.last_window.wakeup_p99_us - 20.0).abs() < 0.1);
//! ```

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::TickRecord;

/// Wakeup latency within one window of executor time.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct WindowStats {
    /// Executor time the window starts at, s after the task's first release.
    pub from_s: f64,
    /// Ticks in the window.
    pub ticks: u64,
    /// Mean wakeup latency, µs.
    pub wakeup_mean_us: f64,
    /// Median, µs.
    pub wakeup_p50_us: f64,
    /// 99th percentile, µs.
    pub wakeup_p99_us: f64,
    /// Largest, µs.
    pub wakeup_max_us: f64,
}

/// Drift of one task's release schedule over the run.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct DriftSummary {
    /// Window length, s.
    pub window_s: f64,
    /// The first window.
    pub first_window: WindowStats,
    /// The last window that is (nearly: ≥ 90 % of the first window's ticks) complete; the
    /// partial one if the run was shorter than two windows.
    pub last_window: WindowStats,
    /// `last_window.wakeup_p99_us − first_window.wakeup_p99_us`.
    pub wakeup_p99_change_us: f64,
    /// Largest |release − (first release + tick · period)|, ns: 0 for a schedule that never
    /// drifts (releases are absolute).
    pub release_offset_max_ns: u64,
}

/// Allocation-free per-tick drift bookkeeping (see the module docs).
pub struct DriftProbe {
    name: String,
    window_ns: u64,
    period_ns: u64,
    first_release: Option<u64>,
    prev: Option<(u64, u64)>,
    offset_max: u64,
    first: Histogram<u64>,
    current: Histogram<u64>,
    current_from: u64,
    last: Histogram<u64>,
    last_from: u64,
}

fn hist() -> Histogram<u64> {
    crate::stats::latency_histogram()
}

fn window_stats(h: &Histogram<u64>, from_ns: u64) -> WindowStats {
    let us = |v: u64| v as f64 / 1e3;
    WindowStats {
        from_s: from_ns as f64 * 1e-9,
        ticks: h.len(),
        wakeup_mean_us: if h.is_empty() { 0.0 } else { h.mean() / 1e3 },
        wakeup_p50_us: us(h.value_at_quantile(0.5)),
        wakeup_p99_us: us(h.value_at_quantile(0.99)),
        wakeup_max_us: us(h.max()),
    }
}

impl DriftProbe {
    /// A probe for task `name` with windows of `window_ns` executor time.
    pub fn new(name: &str, window_ns: u64) -> Self {
        Self {
            name: name.to_string(),
            window_ns: window_ns.max(1),
            period_ns: 0,
            first_release: None,
            prev: None,
            offset_max: 0,
            first: hist(),
            current: hist(),
            current_from: 0,
            last: hist(),
            last_from: 0,
        }
    }

    /// One finished tick. Never allocates.
    pub fn observe(&mut self, r: &TickRecord) {
        let first = *self.first_release.get_or_insert(r.release_ns);
        // The period is learnt from the first two consecutive ticks.
        if self.period_ns == 0 {
            if let Some((tick, release)) = self.prev {
                if r.tick > tick {
                    self.period_ns = (r.release_ns - release) / (r.tick - tick);
                }
            }
        }
        self.prev = Some((r.tick, r.release_ns));
        if self.period_ns > 0 {
            let ideal = first + r.tick * self.period_ns;
            self.offset_max = self.offset_max.max(r.release_ns.abs_diff(ideal));
        }
        let wake = r.start_ns.saturating_sub(r.release_ns);
        let t = r.release_ns - first;
        if t < self.window_ns {
            self.first.saturating_record(wake);
        }
        let window = t / self.window_ns * self.window_ns;
        if window != self.current_from {
            std::mem::swap(&mut self.last, &mut self.current);
            self.last_from = self.current_from;
            self.current.reset();
            self.current_from = window;
        }
        self.current.saturating_record(wake);
    }

    /// (task name, summary).
    pub fn summary(&self) -> (String, DriftSummary) {
        let first = window_stats(&self.first, 0);
        // The window still open at the end counts if it is as full as a whole window.
        let current_full = self.current.len() * 10 >= self.first.len() * 9;
        let last = if self.last.is_empty() || current_full {
            window_stats(&self.current, self.current_from)
        } else {
            window_stats(&self.last, self.last_from)
        };
        (
            self.name.clone(),
            DriftSummary {
                window_s: self.window_ns as f64 * 1e-9,
                wakeup_p99_change_us: last.wakeup_p99_us - first.wakeup_p99_us,
                first_window: first,
                last_window: last,
                release_offset_max_ns: self.offset_max,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_slowly_rising_latency_shows_as_a_later_window_shift() {
        let mut p = DriftProbe::new("t", 1_000_000_000);
        for k in 0..5000u64 {
            let release_ns = k * 2_000_000;
            p.observe(&TickRecord {
                tick: k,
                release_ns,
                start_ns: release_ns + 10_000 + k * 10,
                ..Default::default()
            });
        }
        let s = p.summary().1;
        assert!(s.wakeup_p99_change_us > 30.0, "{s:?}");
        assert_eq!(
            s.last_window.ticks, 500,
            "the last window, 9–10 s, is complete"
        );
        assert!((s.last_window.from_s - 9.0).abs() < 1e-9);
    }

    #[test]
    fn a_partial_last_window_is_not_compared() {
        let mut p = DriftProbe::new("t", 1_000_000_000);
        for k in 0..2100u64 {
            let release_ns = k * 2_000_000;
            p.observe(&TickRecord {
                tick: k,
                release_ns,
                start_ns: release_ns + if k >= 2000 { 1_000_000 } else { 5_000 },
                ..Default::default()
            });
        }
        let s = p.summary().1;
        assert!((s.last_window.from_s - 3.0).abs() < 1e-9, "{s:?}");
        assert!(s.wakeup_p99_change_us.abs() < 1.0, "{s:?}");
    }

    #[test]
    fn a_release_off_the_grid_is_caught() {
        let mut p = DriftProbe::new("t", 1_000_000_000);
        for k in 0..100u64 {
            let release_ns = k * 2_000_000 + if k == 50 { 7_000 } else { 0 };
            p.observe(&TickRecord {
                tick: k,
                release_ns,
                start_ns: release_ns,
                ..Default::default()
            });
        }
        assert_eq!(p.summary().1.release_offset_max_ns, 7_000);
    }
}
