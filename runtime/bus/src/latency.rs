//! Send → receive latency of every sample, measured by the bus itself.
//!
//! Each sample carries a [`Stamp`] (iceoryx2 user header) written by the publisher right
//! before the send. Each subscriber owns a [`Recorder`]: on every received sample it records
//! `now − sent` into a pre-sized HDR histogram (auto-resize off, so recording never
//! allocates). A recorder made for a run ([`Latencies::recorder`]; a task's `Ports` carry the
//! run's [`Latencies`]) hands its histogram to that run's collection, keyed by (service,
//! owner), when it is dropped — when the task owning it ends; the run takes the collection
//! after it ([`Latencies::take`]). No process-wide state: two runs in one process (eval's
//! parallel trials) never mix their figures.
//!
//! The clock is the executor's ([`doggy_sched::clock`]): `CLOCK_MONOTONIC`, or virtual time
//! while the lockstep executor runs a task on this thread — then both the stamp and the
//! receive time are virtual, and latencies are in virtual time.
//!
//! ```
//! use doggy_bus::latency::Latencies;
//! let run = Latencies::default();
//! let mut r = run.recorder("doc-latency/example", "example");
//! r.record(1_500);
//! drop(r);
//! let got = run.take();
//! assert_eq!(got[0].owner, "example");
//! assert_eq!(got[0].histogram.len(), 1);
//! assert!(run.take().is_empty(), "taken once");
//! ```

use std::sync::{Arc, Mutex};

use hdrhistogram::Histogram;
use iceoryx2::prelude::ZeroCopySend;

/// Highest latency a histogram holds, ns (10 s); larger samples saturate and still count.
pub const MAX_NS: u64 = 10_000_000_000;

/// Bus-level header of every sample: when the publisher sent it, ns on the bus clock.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("doggy::bus::Stamp")]
pub struct Stamp {
    /// Send time, ns (`CLOCK_MONOTONIC`, or virtual time under lockstep).
    pub sent_ns: u64,
}

/// The bus clock, ns: the executor's ([`doggy_sched::clock::now_ns`]).
#[inline]
pub fn now_ns() -> u64 {
    doggy_sched::clock::now_ns()
}

/// A fresh histogram for nanosecond latencies: 3 significant digits, 1 ns … 10 s, allocated
/// in full here, never resized.
pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_NS, 3).expect("static histogram bounds are valid")
}

/// Latencies of one (service, owner), collected after a run.
#[derive(Debug, Clone)]
pub struct Latency {
    /// Full service name (`<instance>/<topic>`) or probe name.
    pub service: String,
    /// Task that owned the recorder ("" when none was set).
    pub owner: String,
    /// Every sample, ns.
    pub histogram: Histogram<u64>,
    /// Samples the receiver's check refused ([`crate::Subscriber::checked`]): not handed out,
    /// not in `histogram`.
    pub refused: u64,
}

/// One run's latency collection: every recorder made from it hands its histogram here when
/// dropped. Cheap to clone (all clones are the one collection); its lock is taken only when
/// a recorder is dropped and when the run takes the collection, never per sample.
#[derive(Debug, Clone, Default)]
pub struct Latencies(Arc<Mutex<Vec<Latency>>>);

impl Latencies {
    /// A recorder for `service`, filed under task `owner` in this collection.
    pub fn recorder(&self, service: &str, owner: &str) -> Recorder {
        let mut r = Recorder::unfiled(service, owner);
        r.sink = Some(self.clone());
        r
    }

    /// Take everything collected so far, sorted by service then owner.
    pub fn take(&self) -> Vec<Latency> {
        let mut all = std::mem::take(&mut *self.0.lock().unwrap_or_else(|p| p.into_inner()));
        all.sort_by(|a, b| (&a.service, &a.owner).cmp(&(&b.service, &b.owner)));
        all
    }

    fn file(&self, service: String, owner: &str, histogram: Histogram<u64>, refused: u64) {
        let mut all = self.0.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(l) = all
            .iter_mut()
            .find(|l| l.service == service && l.owner == owner)
        {
            // Same bounds on both sides: the add cannot fail.
            let _ = l.histogram.add(&histogram);
            l.refused += refused;
            return;
        }
        all.push(Latency {
            service,
            owner: owner.to_string(),
            histogram,
            refused,
        });
    }
}

/// Records latencies into its own histogram; hands it to its run's [`Latencies`] when
/// dropped (an unfiled one keeps it to itself: a tool's subscriber).
pub struct Recorder {
    service: String,
    owner: String,
    histogram: Histogram<u64>,
    refused: u64,
    sink: Option<Latencies>,
}

impl Recorder {
    /// A recorder for `service` and task `owner` that belongs to no run: it records (see
    /// [`Recorder::histogram`]) and its figures end with it.
    pub fn unfiled(service: &str, owner: &str) -> Self {
        Self {
            service: service.to_string(),
            owner: owner.to_string(),
            histogram: histogram(),
            refused: 0,
            sink: None,
        }
    }

    /// Count one refused sample.
    #[inline]
    pub fn refuse(&mut self) {
        self.refused += 1;
    }

    /// Samples refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Record one latency, ns. Never allocates.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.histogram.saturating_record(ns);
    }

    /// What was recorded so far.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.histogram
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let Some(sink) = self.sink.take() else {
            return;
        };
        if self.histogram.is_empty() && self.refused == 0 {
            return;
        }
        let histogram =
            std::mem::replace(&mut self.histogram, Histogram::new(1).expect("1 sigfig"));
        sink.file(
            std::mem::take(&mut self.service),
            &self.owner,
            histogram,
            self.refused,
        );
    }
}
