//! Resident memory over a run: a plain (non-real-time) thread reads `/proc/self/statm` every
//! second. A runtime that allocates nothing after start-up keeps RSS flat: the summary gives
//! the first sample after warm-up, the last, the largest and the growth (the soak figures).
//!
//! ```
//! let sampler = doggy_sched::memory::RssSampler::start(std::time::Duration::from_millis(10));
//! std::thread::sleep(std::time::Duration::from_millis(50));
//! let m = sampler.finish();
//! assert!(m.samples >= 1 && m.end_kb > 0);
//! ```

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

/// Resident memory over a run, kB.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct MemorySummary {
    /// Samples taken.
    pub samples: usize,
    /// Seconds between samples.
    pub interval_s: f64,
    /// RSS at the first sample after warm-up (5 s, or the first sample of a shorter run), kB.
    pub start_kb: u64,
    /// RSS at the last sample, kB.
    pub end_kb: u64,
    /// Largest RSS seen after warm-up, kB.
    pub max_kb: u64,
    /// `end_kb − start_kb` (negative: shrank), kB.
    pub growth_kb: i64,
    /// (seconds since start, kB) of every sample.
    pub series: Vec<(f64, u64)>,
}

/// Samples RSS on its own thread until [`RssSampler::finish`].
pub struct RssSampler {
    stop: Arc<AtomicBool>,
    series: Arc<Mutex<Vec<(f64, u64)>>>,
    interval: Duration,
    handle: Option<JoinHandle<()>>,
}

/// Warm-up before the "start" RSS is taken: start-up allocations are done by then.
const WARMUP_S: f64 = 5.0;

/// Resident set size of this process, kB (`/proc/self/statm`), if readable.
pub fn rss_kb() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    Some(pages * page.max(1) as u64 / 1024)
}

impl RssSampler {
    /// Start sampling every `interval`.
    pub fn start(interval: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let series: Arc<Mutex<Vec<(f64, u64)>>> = Arc::default();
        let (s, out) = (stop.clone(), series.clone());
        let handle = std::thread::Builder::new()
            .name("rss-sampler".into())
            .spawn(move || {
                let t0 = Instant::now();
                let mut next = t0;
                while !s.load(Ordering::Relaxed) {
                    if let Some(kb) = rss_kb() {
                        out.lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push((t0.elapsed().as_secs_f64(), kb));
                    }
                    next += interval;
                    // `finish` unparks: it never waits for a nap to end (an eval trial is
                    // half a second; a 20 ms nap there was 2 % of its wall time).
                    while !s.load(Ordering::Relaxed) && Instant::now() < next {
                        std::thread::park_timeout(next.saturating_duration_since(Instant::now()));
                    }
                }
            })
            .ok();
        Self {
            stop,
            series,
            interval,
            handle,
        }
    }

    /// Stop and summarise. Call it when the run ends: the last sample is then at most one
    /// interval old and was taken while the tasks still ran (what shutdown frees is not
    /// counted as shrinkage).
    pub fn finish(mut self) -> MemorySummary {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            h.thread().unpark();
            let _ = h.join();
        }
        let series = std::mem::take(&mut *self.series.lock().unwrap_or_else(|p| p.into_inner()));
        summarise(series, self.interval.as_secs_f64())
    }
}

fn summarise(series: Vec<(f64, u64)>, interval_s: f64) -> MemorySummary {
    let warm = series.iter().position(|(t, _)| *t >= WARMUP_S).unwrap_or(0);
    let after = &series[warm.min(series.len())..];
    let start_kb = after.first().map_or(0, |s| s.1);
    let end_kb = series.last().map_or(0, |s| s.1);
    MemorySummary {
        samples: series.len(),
        interval_s,
        start_kb,
        end_kb,
        max_kb: after.iter().map(|s| s.1).max().unwrap_or(0),
        growth_kb: end_kb as i64 - start_kb as i64,
        series,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_summary_skips_warm_up() {
        let s = summarise(vec![(0.0, 100), (4.0, 500), (6.0, 600), (9.0, 650)], 1.0);
        assert_eq!(
            (s.start_kb, s.end_kb, s.max_kb, s.growth_kb),
            (600, 650, 650, 50)
        );
        let short = summarise(vec![(0.0, 100), (1.0, 120)], 1.0);
        assert_eq!(
            short.start_kb, 100,
            "a run shorter than the warm-up starts at its first sample"
        );
    }

    #[test]
    fn rss_is_readable() {
        assert!(rss_kb().unwrap() > 0);
    }
}
