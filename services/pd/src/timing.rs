//! What the PD loop measures about timing at the moment it applies joint targets, and a
//! test-only disturbance.
//!
//! **End to end**: for each camera observation, at the first PD tick that applies joint targets
//! computed from it, with the stamps the contract carries:
//!
//! ```text
//! capture ──(camera latency + perception)──► target published ──wait──► policy tick start
//!   ──policy──► joint targets sent ──wait──► PD tick start ──PD──► torque applied
//! ```
//!
//! `total` = applied − capture; `waiting` = the two waits for the next consumer release
//! (rate quantisation); `processing` = policy and PD work; `capture_to_target` = the rest
//! (the camera's modelled latency, perception's wait and detection), so
//! total = capture_to_target + waiting + processing.
//!
//! ```
//! use doggy_bus::{latency::Latencies, Ports};
//! use doggy_pd::timing::EndToEnd;
//! let run = Latencies::default();
//! let mut e2e = EndToEnd::new(&Ports::open("doc-e2e").unwrap().with_latencies(run.clone()));
//! let mut t = doggy_contract::JointTargets::default();
//! (t.target_capture_ns, t.target_publish_ns, t.stamp_ns) = (1_000, 40_000, 45_000);
//! e2e.record(&t, 46_000, 50_000, 50_100);
//! drop(e2e);
//! let parts = run.take();
//! assert_eq!(parts.len(), 4);
//! assert_eq!(parts[0].service, "doc-e2e/e2e/capture_to_target");
//! ```

use doggy_bus::latency::Recorder;
use doggy_contract::JointTargets;
use serde::Deserialize;

/// Test-only: sleep inside every `every`-th PD tick for `sleep_us` (`[pd.test_stall]`).
/// Exists so the jitter tests can show they fail on a disturbed PD loop. 0 (default): off.
#[derive(Debug, Clone, Copy, Default, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields, default)]
pub struct TestStall {
    /// Stall every this many ticks (0: never).
    pub every: u64,
    /// Length of the stall, µs.
    pub sleep_us: u64,
}

impl TestStall {
    /// Sleep if tick `tick` is one to stall.
    pub fn apply(&self, tick: u64) {
        if self.every > 0 && self.sleep_us > 0 && tick % self.every == self.every - 1 {
            std::thread::sleep(std::time::Duration::from_micros(self.sleep_us));
        }
    }
}

/// End-to-end latency recorders, filed as `<instance>/e2e/<part>` (see the module docs).
pub struct EndToEnd {
    total: Recorder,
    processing: Recorder,
    waiting: Recorder,
    capture_to_target: Recorder,
    last_target_publish_ns: u64,
}

impl EndToEnd {
    /// Recorders of the task with `ports`, filed like its subscribers (allocated here, never
    /// on the hot path).
    pub fn new(ports: &doggy_bus::Ports) -> Self {
        let r = |part: &str| ports.latency_recorder(&format!("e2e/{part}"));
        Self {
            total: r("total"),
            processing: r("processing"),
            waiting: r("waiting"),
            capture_to_target: r("capture_to_target"),
            last_target_publish_ns: 0,
        }
    }

    /// Joint targets `t`, sent at `sent_ns`, were applied at `applied_ns` by the PD tick that
    /// started at `pd_start_ns`. Counted once per observation (its first application); targets
    /// that carry no observation are not counted.
    pub fn record(&mut self, t: &JointTargets, sent_ns: u64, pd_start_ns: u64, applied_ns: u64) {
        if t.target_capture_ns == 0 || t.target_publish_ns == self.last_target_publish_ns {
            return;
        }
        self.last_target_publish_ns = t.target_publish_ns;
        let policy_start = t.stamp_ns;
        self.total
            .record(applied_ns.saturating_sub(t.target_capture_ns));
        self.capture_to_target
            .record(t.target_publish_ns.saturating_sub(t.target_capture_ns));
        self.waiting.record(
            policy_start.saturating_sub(t.target_publish_ns) + pd_start_ns.saturating_sub(sent_ns),
        );
        self.processing
            .record(sent_ns.saturating_sub(policy_start) + applied_ns.saturating_sub(pd_start_ns));
    }
}
