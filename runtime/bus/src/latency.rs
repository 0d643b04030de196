//! Send → receive latency of every sample, measured by the bus itself.
//!
//! Each sample carries a [`Stamp`] (iceoryx2 user header) written by the publisher right
//! before the send. Each subscriber owns a [`Recorder`]: on every received sample it records
//! `now − sent` into a pre-sized HDR histogram (auto-resize off, so recording never
//! allocates). When a recorder is dropped — when the task owning it ends — its histogram is
//! merged into a process-wide collection keyed by (service, owner), which the runtime takes
//! with [`take`] after the run.
//!
//! The clock is the executor's ([`doggy_sched::clock`]): `CLOCK_MONOTONIC`, or virtual time
//! while the lockstep executor runs a task on this thread — then both the stamp and the
//! receive time are virtual, and latencies are in virtual time.
//!
//! ```
//! use doggy_bus::latency;
//! latency::set_owner("example");
//! let mut r = latency::Recorder::new("doc-latency/example");
//! r.record(1_500);
//! drop(r);
//! let got = latency::take("doc-latency");
//! assert_eq!(got[0].owner, "example");
//! assert_eq!(got[0].histogram.len(), 1);
//! ```

use std::sync::Mutex;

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

thread_local! {
    static OWNER: std::cell::RefCell<String> = const { std::cell::RefCell::new(String::new()) };
}

/// Name recorders created on this thread from now on are filed under (the task that builds
/// its ports here).
pub fn set_owner(owner: &str) {
    OWNER.with(|o| {
        let mut o = o.borrow_mut();
        o.clear();
        o.push_str(owner);
    });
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

static COLLECTED: Mutex<Vec<Latency>> = Mutex::new(Vec::new());

/// Records latencies into its own histogram; hands it to the collection when dropped.
pub struct Recorder {
    service: String,
    owner: String,
    histogram: Histogram<u64>,
    refused: u64,
}

impl Recorder {
    /// A recorder filed under `service` and this thread's current owner ([`set_owner`]).
    pub fn new(service: &str) -> Self {
        OWNER.with(|o| Self::owned_by(service, &o.borrow()))
    }

    /// A recorder filed under `service` and task `owner`.
    pub fn owned_by(service: &str, owner: &str) -> Self {
        Self {
            service: service.to_string(),
            owner: owner.to_string(),
            histogram: histogram(),
            refused: 0,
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
        if self.histogram.is_empty() && self.refused == 0 {
            return;
        }
        let mut all = COLLECTED.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(l) = all
            .iter_mut()
            .find(|l| l.service == self.service && l.owner == self.owner)
        {
            // Same bounds on both sides: the add cannot fail.
            let _ = l.histogram.add(&self.histogram);
            l.refused += self.refused;
            return;
        }
        all.push(Latency {
            service: std::mem::take(&mut self.service),
            owner: self.owner.to_string(),
            histogram: std::mem::replace(&mut self.histogram, Histogram::new(1).expect("1 sigfig")),
            refused: self.refused,
        });
    }
}

/// Take every collected latency of `instance` (services named `<instance>/…`) out of the
/// collection, sorted by service then owner.
pub fn take(instance: &str) -> Vec<Latency> {
    let prefix = format!("{instance}/");
    let mut all = COLLECTED.lock().unwrap_or_else(|p| p.into_inner());
    let (mine, rest): (Vec<Latency>, Vec<Latency>) =
        all.drain(..).partition(|l| l.service.starts_with(&prefix));
    *all = rest;
    let mut mine = mine;
    mine.sort_by(|a, b| (&a.service, &a.owner).cmp(&(&b.service, &b.owner)));
    mine
}
