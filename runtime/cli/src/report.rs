//! The run report: a terminal table and `report.json`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use doggy_sched::TaskStats;
use hdrhistogram::Histogram;
use serde::Serialize;

use crate::monitor::RobotSummary;
use crate::run::{RunOutcome, StartOptions};

/// Percentiles of a histogram of ns samples, in µs. Every sample counts: no filtering.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Percentiles {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest sample.
    pub max: f64,
}

impl Percentiles {
    /// From a histogram of nanoseconds.
    pub fn from_ns(h: &Histogram<u64>) -> Self {
        let us = |v: u64| v as f64 / 1000.0;
        Self {
            count: h.len(),
            p50: us(h.value_at_quantile(0.5)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
        }
    }
}

/// One task's line of the report.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TaskReport {
    /// Achieved release rate, Hz.
    pub rate_hz: f64,
    /// Configured rate, Hz.
    pub nominal_rate_hz: f64,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that ended after their deadline, plus skipped releases.
    pub deadline_misses: u64,
    /// Releases skipped because a tick overran.
    pub skipped_releases: u64,
    /// Core the task ran on.
    pub core: usize,
    /// Whether the pin succeeded (lockstep: false, one thread).
    pub pinned: bool,
    /// Scheduling policy actually obtained.
    pub sched_policy: String,
    /// Release → start, µs.
    pub wakeup_latency_us: Percentiles,
    /// Start → end, µs.
    pub exec_time_us: Percentiles,
    /// |start-to-start − period|, µs.
    pub period_jitter_us: Percentiles,
}

impl TaskReport {
    fn from_stats(s: &TaskStats) -> Self {
        Self {
            rate_hz: s.rate_hz(),
            nominal_rate_hz: 1e9 / s.period_ns as f64,
            ticks: s.ticks,
            deadline_misses: s.deadline_misses,
            skipped_releases: s.skipped_releases,
            core: s.core,
            pinned: s.pinned,
            sched_policy: s.sched_policy.clone(),
            wakeup_latency_us: Percentiles::from_ns(&s.wakeup_latency),
            exec_time_us: Percentiles::from_ns(&s.exec_time),
            period_jitter_us: Percentiles::from_ns(&s.period_jitter),
        }
    }
}

/// Trace of one service.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ServiceTrace {
    /// Samples published.
    pub sent: u64,
    /// Hash of everything published, hex.
    pub hash: String,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Report {
    /// Backend name.
    pub backend: String,
    /// "realtime" or "lockstep".
    pub mode: String,
    /// Executor time covered, s.
    pub duration_s: f64,
    /// Wall-clock time the run took, s.
    pub wall_time_s: f64,
    /// Seed.
    pub seed: u64,
    /// Runtime instance.
    pub instance: String,
    /// Where the configuration came from.
    pub config: String,
    /// True if the run ended on Ctrl-C / SIGTERM.
    pub stopped_early: bool,
    /// Hash over every message published (hex); equal runs have equal hashes.
    pub trace_hash: String,
    /// Per task.
    pub tasks: std::collections::BTreeMap<String, TaskReport>,
    /// Robot summary.
    pub robot: RobotSummary,
    /// Perception against ground truth (simulation).
    pub perception: doggy_perception::evaluate::PerceptionSummary,
    /// Per service: how many messages and their hash.
    pub services: std::collections::BTreeMap<String, ServiceTrace>,
    /// `--isolate`: restarts per isolated task (empty without it).
    pub restarts: std::collections::BTreeMap<String, u64>,
    /// Go2 backend: LowCmd rate, round trip, CRC drops, phases (docs/go2.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub go2: Option<doggy_go2::Go2Stats>,
    /// Safety supervisor: trips with their causes and values, holds, resets.
    pub safety: crate::monitor::SafetySummary,
}

impl Report {
    /// Build from a run.
    pub fn new(opts: &StartOptions, run: &RunOutcome) -> Self {
        Self {
            backend: opts.backend.as_str().to_string(),
            mode: run.stats.mode.as_str().to_string(),
            duration_s: run.stats.duration_ns as f64 * 1e-9,
            wall_time_s: run.stats.wall_ns as f64 * 1e-9,
            seed: opts.seed,
            instance: opts.instance.clone(),
            config: opts.config_source.clone(),
            stopped_early: run.stats.stopped_early,
            trace_hash: format!("{:016x}", run.trace_hash),
            tasks: run
                .stats
                .tasks
                .iter()
                .map(|s| (s.name.clone(), TaskReport::from_stats(s)))
                .collect(),
            robot: run.robot.clone(),
            perception: run.perception.clone(),
            services: run
                .traces
                .iter()
                .map(|(name, t)| {
                    (
                        name.clone(),
                        ServiceTrace {
                            sent: t.sent,
                            hash: format!("{:016x}", t.hash),
                        },
                    )
                })
                .collect(),
            restarts: run.restarts.clone(),
            go2: run.go2.clone(),
            safety: run.safety.clone(),
        }
    }

    /// Write `dir/report.json`, creating `dir`.
    pub fn write(&self, dir: &Path) -> Result<std::path::PathBuf> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create report directory {}", dir.display()))?;
        let path = dir.join("report.json");
        let json = serde_json::to_string_pretty(self)?;
        std::fs::write(&path, json + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    }

    /// The terminal summary.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "doggy-rt {} run, backend {}, {:.1} s ({:.2} s wall), seed {}, trace_hash {}",
            self.mode, self.backend, self.duration_s, self.wall_time_s, self.seed, self.trace_hash
        );
        let _ = writeln!(
            s,
            "{:<11} {:>8} {:>7} {:>4} {:<14} {:>9} {:>9} {:>9} {:>9} {:>10} {:>7}",
            "task",
            "rate Hz",
            "ticks",
            "core",
            "policy",
            "wake p50",
            "wake p99",
            "p99.9",
            "wake max",
            "exec p99",
            "misses"
        );
        for (name, t) in &self.tasks {
            let _ = writeln!(
                s,
                "{:<11} {:>8.2} {:>7} {:>4} {:<14} {:>7.1}µs {:>7.1}µs {:>7.1}µs {:>7.1}µs {:>8.1}µs {:>7}",
                name,
                t.rate_hz,
                t.ticks,
                t.core,
                short_policy(&t.sched_policy),
                t.wakeup_latency_us.p50,
                t.wakeup_latency_us.p99,
                t.wakeup_latency_us.p999,
                t.wakeup_latency_us.max,
                t.exec_time_us.p99,
                t.deadline_misses
            );
        }
        let r = &self.robot;
        let f =
            |v: Option<f64>, unit: &str| v.map_or("n/a".to_string(), |v| format!("{v:.3}{unit}"));
        let _ = writeln!(
            s,
            "robot: min base height {} (final {}), max |pitch| {}, fell: {}",
            f(r.base_height_min_m, " m"),
            f(r.base_height_final_m, " m"),
            f(r.pitch_max_deg, "°"),
            if r.fell { "YES" } else { "no" }
        );
        if !self.restarts.is_empty() {
            let list: Vec<String> = self
                .restarts
                .iter()
                .map(|(task, n)| format!("{task} {n}"))
                .collect();
            let _ = writeln!(s, "isolated tasks, restarts: {}", list.join(", "));
        }
        if let Some(g) = &self.go2 {
            let _ = writeln!(
                s,
                "go2: {} on {}, LowCmd {} at {:.1} Hz, round trip p50 {:.0} µs p99 {:.0} µs ({} samples), LowState {} (bad CRC {}), phases {}, fault {}",
                if g.live { "live" } else { "dry run" },
                g.lowcmd_topic,
                g.lowcmd_sent,
                g.lowcmd_rate_hz,
                g.round_trip_p50_us,
                g.round_trip_p99_us,
                g.round_trip_samples,
                g.lowstate_received,
                g.lowstate_crc_drops,
                g.phases.join(" → "),
                g.fault.as_deref().unwrap_or("none")
            );
        }
        let p = &self.perception;
        if p.frames > 0 {
            let _ = writeln!(
                s,
                "perception: {} frames, {} with the ball in view, detection rate {}, false positives {}, error p50 {} p90 {} max {}",
                p.frames,
                p.in_view,
                f(p.detection_rate, ""),
                f(p.false_positive_rate, ""),
                f(p.position_error_m.p50, " m"),
                f(p.position_error_m.p90, " m"),
                f(p.position_error_m.max, " m"),
            );
        }
        for t in &self.safety.trips {
            let _ = writeln!(
                s,
                "safety trip: {} joint {} value {:.3} limit {:.3} at PD tick {} ({:.3} s){}",
                t.cause,
                t.joint.as_deref().unwrap_or("-"),
                t.value,
                t.limit,
                t.tick,
                t.time_s,
                if t.detail.is_empty() {
                    String::new()
                } else {
                    format!(": {}", t.detail)
                }
            );
        }
        s
    }
}

fn short_policy(p: &str) -> &str {
    if p.starts_with("lockstep") {
        "lockstep"
    } else {
        p
    }
}
