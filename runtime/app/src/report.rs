//! The run report: a terminal table, `report.json`, the raw HDR histograms
//! (`latency.hlog`, an HdrHistogram interval log), the wakeup time series
//! (`wakeup_series.json`) and `report.html` rendered from those files.
//!
//! [`Saved::load`] reads a report directory back, so `doggy-rt report DIR` re-renders it and
//! `doggy-rt report A B` compares two runs.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use doggy_sched::TaskStats;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::monitor::RobotSummary;
use crate::run::{RunOutcome, StartOptions};
use crate::soak::{DriftSummary, MemorySummary};

/// File names inside a report directory.
pub const REPORT_JSON: &str = "report.json";
/// Every histogram of the run, HdrHistogram interval-log format (V2, compressed, tagged).
pub const HDR_LOG: &str = "latency.hlog";
/// Per-task wakeup latency of the first ticks, ns, in tick order.
pub const WAKEUP_SERIES: &str = "wakeup_series.json";
/// The self-contained HTML report.
pub const REPORT_HTML: &str = "report.html";
/// The robot's time series (path, height, tilt, velocity, …) the robot plots are drawn from.
pub const ROBOT_SERIES: &str = "robot_series.json";

/// Which task's receive latency a hop's headline figure is (the control consumer).
pub const HOP_RECEIVERS: [(&str, &str); 4] = [
    ("low_state", "policy"),
    ("joint_targets", "pd"),
    ("target", "policy"),
    ("camera_frame", "perception"),
];

/// Percentiles of a histogram of ns samples, in µs. Every sample counts: no filtering.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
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

    /// `None` for an empty histogram: no samples, no figures (never zeros).
    pub fn from_ns_nonempty(h: &Histogram<u64>) -> Option<Self> {
        (!h.is_empty()).then(|| Self::from_ns(h))
    }
}

/// One iceoryx2 hop: send → receive latency of every sample.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct HopReport {
    /// The receiving task the headline figure is from.
    pub receiver: String,
    /// `monotonic` (real time) or `virtual` (lockstep: virtual time, i.e. rate quantisation
    /// only).
    pub clock: String,
    /// Send → receive of every sample the receiver took, µs (`null`: none).
    pub latency_us: Option<Percentiles>,
    /// The same for every task that subscribes to the topic.
    pub by_receiver: BTreeMap<String, Percentiles>,
    /// Samples each receiving task refused as implausible (its subscriber's check, see
    /// `docs/isolation.md`, "Trust boundaries"); only receivers that refused any.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub refused: BTreeMap<String, u64>,
}

/// Configured modelled camera latency (simulation).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct LatencyRange {
    /// Smallest, ms.
    pub min: f64,
    /// Largest, ms.
    pub max: f64,
}

/// Camera capture → torque applied, per observation (see `doggy_pd::timing`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EndToEndReport {
    /// `monotonic` or `virtual`.
    pub clock: String,
    /// Observations that reached the PD loop.
    pub samples: u64,
    /// Capture → torque applied, µs.
    pub total: Option<Percentiles>,
    /// Policy and PD work on the way, µs.
    pub processing: Option<Percentiles>,
    /// Waiting for the policy's and the PD loop's next release (rate quantisation), µs.
    pub waiting: Option<Percentiles>,
    /// Capture → target published: modelled camera latency, perception's wait, detection, µs.
    pub capture_to_target: Option<Percentiles>,
    /// The configured modelled camera latency (`null` without a simulated camera).
    pub camera_latency_ms: Option<LatencyRange>,
}

/// One task's line of the report.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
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
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ServiceTrace {
    /// Samples published.
    pub sent: u64,
    /// Hash of everything published, hex.
    pub hash: String,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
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
    pub tasks: BTreeMap<String, TaskReport>,
    /// Per iceoryx2 topic: send → receive latency.
    pub hops: BTreeMap<String, HopReport>,
    /// Camera capture → torque applied.
    pub end_to_end_us: EndToEndReport,
    /// Resident memory over the run.
    pub memory: MemorySummary,
    /// Per task: drift of the release schedule, first vs last window.
    pub drift: BTreeMap<String, DriftSummary>,
    /// Robot summary.
    pub robot: RobotSummary,
    /// Perception against ground truth (simulation), as `doggy_perception` scores it.
    pub perception: serde_json::Value,
    /// Per service: how many messages and their hash.
    pub services: BTreeMap<String, ServiceTrace>,
    /// `--isolate`: restarts per isolated task (empty without it).
    #[serde(default)]
    pub restarts: BTreeMap<String, u64>,
    /// Go2 backend: LowCmd rate, round trip, CRC drops, phases (docs/go2.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub go2: Option<doggy_go2::Go2Stats>,
    /// Safety supervisor: trips with their causes and values, holds, resets.
    #[serde(default)]
    pub safety: crate::monitor::SafetySummary,
    /// `--record`: the MCAP file, messages per channel, what was lost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub record: Option<doggy_record::RecordSummary>,
    /// The task whose error or panic stopped the run (`None`: no task failed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<FailureReport>,
}

/// A task that failed mid-run and stopped it (`report.json` → `failure`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FailureReport {
    /// Task name.
    pub task: String,
    /// Its tick that failed (for `finish`: its last tick).
    pub tick: Option<u64>,
    /// `tick` or `finish`.
    pub phase: String,
    /// True for a panic, false for an error the task returned.
    pub panicked: bool,
    /// The error text or the panic message.
    pub message: String,
    /// When it was seen, s after the run's first release.
    pub time_s: f64,
}

impl FailureReport {
    fn new(f: &doggy_sched::TaskFailure, stats: &doggy_sched::RunStats) -> Self {
        let start = stats
            .tasks
            .iter()
            .filter(|t| t.ticks > 0)
            .map(|t| t.first_release_ns)
            .min()
            .unwrap_or(f.at_ns);
        Self {
            task: f.task.clone(),
            tick: f.tick,
            phase: match f.phase {
                doggy_sched::FailurePhase::Tick => "tick",
                doggy_sched::FailurePhase::Finish => "finish",
            }
            .to_string(),
            panicked: f.panicked,
            message: f.message.clone(),
            time_s: f.at_ns.saturating_sub(start) as f64 * 1e-9,
        }
    }
}

/// Every histogram of a run by tag (`task.<name>.<wakeup_latency|exec_time|period_jitter>`,
/// `hop.<topic>.<receiver>`, `e2e.<part>`), ns.
pub type Histograms = Vec<(String, Histogram<u64>)>;

/// Per-task wakeup latency series, ns.
pub type Series = BTreeMap<String, Vec<u32>>;

/// The histograms of a run, tagged.
pub fn histograms(run: &RunOutcome) -> Histograms {
    let mut out = Histograms::new();
    for t in &run.stats.tasks {
        out.push((
            format!("task.{}.wakeup_latency", t.name),
            t.wakeup_latency.clone(),
        ));
        out.push((format!("task.{}.exec_time", t.name), t.exec_time.clone()));
        out.push((
            format!("task.{}.period_jitter", t.name),
            t.period_jitter.clone(),
        ));
    }
    for l in &run.latencies {
        let name = l
            .service
            .split_once('/')
            .map_or(l.service.as_str(), |(_, n)| n);
        let tag = match name.strip_prefix("e2e/") {
            Some(part) => format!("e2e.{part}"),
            None => format!(
                "hop.{name}.{}",
                if l.owner.is_empty() { "?" } else { &l.owner }
            ),
        };
        out.push((tag, l.histogram.clone()));
    }
    out
}

/// The wakeup series of a run.
pub fn series(run: &RunOutcome) -> Series {
    run.stats
        .tasks
        .iter()
        .map(|t| (t.name.clone(), t.wakeup_series.clone()))
        .collect()
}

fn hops_from(hists: &Histograms, clock: &str) -> BTreeMap<String, HopReport> {
    let mut hops: BTreeMap<String, HopReport> = BTreeMap::new();
    for (tag, h) in hists {
        let Some(rest) = tag.strip_prefix("hop.") else {
            continue;
        };
        let Some((topic, receiver)) = rest.rsplit_once('.') else {
            continue;
        };
        let Some(p) = Percentiles::from_ns_nonempty(h) else {
            continue;
        };
        let hop = hops.entry(topic.to_string()).or_insert_with(|| HopReport {
            receiver: String::new(),
            clock: clock.to_string(),
            latency_us: None,
            by_receiver: BTreeMap::new(),
            refused: BTreeMap::new(),
        });
        hop.by_receiver.insert(receiver.to_string(), p);
    }
    for (topic, hop) in &mut hops {
        let primary = HOP_RECEIVERS
            .iter()
            .find(|(t, _)| t == topic)
            .map(|(_, r)| *r)
            .filter(|r| hop.by_receiver.contains_key(*r));
        // Otherwise the receiver that took the most samples.
        let receiver = primary.map(str::to_string).or_else(|| {
            hop.by_receiver
                .iter()
                .max_by_key(|(_, p)| p.count)
                .map(|(r, _)| r.clone())
        });
        if let Some(r) = receiver {
            hop.latency_us = hop.by_receiver.get(&r).cloned();
            hop.receiver = r;
        }
    }
    hops
}

/// Add what each hop's receivers refused ([`doggy_bus::latency::Latency::refused`]).
fn with_refused(
    mut hops: BTreeMap<String, HopReport>,
    latencies: &[doggy_bus::latency::Latency],
    clock: &str,
) -> BTreeMap<String, HopReport> {
    for l in latencies.iter().filter(|l| l.refused > 0) {
        let topic = l
            .service
            .split_once('/')
            .map_or(l.service.as_str(), |(_, n)| n);
        let owner = if l.owner.is_empty() { "?" } else { &l.owner };
        let hop = hops.entry(topic.to_string()).or_insert_with(|| HopReport {
            receiver: owner.to_string(),
            clock: clock.to_string(),
            latency_us: None,
            by_receiver: BTreeMap::new(),
            refused: BTreeMap::new(),
        });
        *hop.refused.entry(owner.to_string()).or_default() += l.refused;
    }
    hops
}

fn e2e_from(hists: &Histograms, clock: &str, camera: Option<LatencyRange>) -> EndToEndReport {
    let part = |name: &str| {
        hists
            .iter()
            .find(|(t, _)| t == &format!("e2e.{name}"))
            .and_then(|(_, h)| Percentiles::from_ns_nonempty(h))
    };
    let total = part("total");
    EndToEndReport {
        clock: clock.to_string(),
        samples: total.as_ref().map_or(0, |p| p.count),
        total,
        processing: part("processing"),
        waiting: part("waiting"),
        capture_to_target: part("capture_to_target"),
        camera_latency_ms: camera,
    }
}

impl Report {
    /// Build from a run.
    pub fn new(opts: &StartOptions, run: &RunOutcome) -> Self {
        let hists = histograms(run);
        let clock = if run.stats.mode == doggy_sched::Mode::Lockstep {
            "virtual"
        } else {
            "monotonic"
        };
        let has_camera = run.stats.task("camera").is_some();
        let camera = has_camera.then_some(LatencyRange {
            min: opts.config.camera.latency_min_s * 1e3,
            max: opts.config.camera.latency_max_s * 1e3,
        });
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
            hops: with_refused(hops_from(&hists, clock), &run.latencies, clock),
            end_to_end_us: e2e_from(&hists, clock, camera),
            memory: run.memory.clone(),
            drift: run.drift.iter().cloned().collect(),
            robot: run.robot.clone(),
            perception: serde_json::to_value(&run.perception).unwrap_or_default(),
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
            record: run.record.clone(),
            failure: run
                .failure
                .as_ref()
                .map(|f| FailureReport::new(f, &run.stats)),
        }
    }

    /// Write `dir/report.json`, creating `dir`.
    pub fn write(&self, dir: &Path) -> Result<std::path::PathBuf> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create report directory {}", dir.display()))?;
        let path = dir.join(REPORT_JSON);
        let json = serde_json::to_string_pretty(self)?;
        std::fs::write(&path, json + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    }

    /// The headline figures of two runs side by side, with B/A ratios.
    pub fn compare(a: &Report, b: &Report, name_a: &str, name_b: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "A: {name_a} ({} {}, {:.1} s)",
            a.mode, a.backend, a.duration_s
        );
        let _ = writeln!(
            s,
            "B: {name_b} ({} {}, {:.1} s)",
            b.mode, b.backend, b.duration_s
        );
        let _ = writeln!(
            s,
            "{:<44} {:>11} {:>11} {:>7}",
            "figure (µs)", "A", "B", "B/A"
        );
        let mut line = |label: String, x: Option<f64>, y: Option<f64>| {
            let f = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.1}"));
            let ratio = match (x, y) {
                (Some(x), Some(y)) if x > 0.0 => format!("{:.2}", y / x),
                _ => "—".to_string(),
            };
            let _ = writeln!(s, "{label:<44} {:>11} {:>11} {ratio:>7}", f(x), f(y));
        };
        let pick = |p: Option<&Percentiles>| {
            [
                p.map(|p| p.p50),
                p.map(|p| p.p99),
                p.map(|p| p.p999),
                p.map(|p| p.max),
            ]
        };
        let names = ["p50", "p99", "p99.9", "max"];
        let tasks: std::collections::BTreeSet<&String> =
            a.tasks.keys().chain(b.tasks.keys()).collect();
        for t in tasks {
            for (metric, get) in [
                (
                    "wakeup",
                    (|r: &TaskReport| &r.wakeup_latency_us) as fn(&TaskReport) -> &Percentiles,
                ),
                ("exec", |r: &TaskReport| &r.exec_time_us),
            ] {
                let x = pick(a.tasks.get(t).map(get));
                let y = pick(b.tasks.get(t).map(get));
                for i in [1, 3] {
                    line(format!("{t} {metric} {}", names[i]), x[i], y[i]);
                }
            }
            let misses = |r: &Report| r.tasks.get(t).map(|x| x.deadline_misses as f64);
            line(format!("{t} deadline misses (count)"), misses(a), misses(b));
        }
        let hops: std::collections::BTreeSet<&String> =
            a.hops.keys().chain(b.hops.keys()).collect();
        for h in hops {
            let x = pick(a.hops.get(h).and_then(|p| p.latency_us.as_ref()));
            let y = pick(b.hops.get(h).and_then(|p| p.latency_us.as_ref()));
            for i in [0, 1, 3] {
                line(format!("hop {h} {}", names[i]), x[i], y[i]);
            }
        }
        for (part, get) in [
            (
                "total",
                (|e: &EndToEndReport| e.total.as_ref())
                    as fn(&EndToEndReport) -> Option<&Percentiles>,
            ),
            ("processing", |e: &EndToEndReport| e.processing.as_ref()),
        ] {
            let x = pick(get(&a.end_to_end_us));
            let y = pick(get(&b.end_to_end_us));
            for i in [0, 1, 3] {
                line(format!("end-to-end {part} {}", names[i]), x[i], y[i]);
            }
        }
        let kb = |r: &Report| (r.memory.samples > 0).then_some(r.memory.max_kb as f64);
        line("max RSS (kB)".to_string(), kb(a), kb(b));
        s
    }

    /// The terminal summary.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "doggy-rt {} run, backend {}, {:.1} s ({:.2} s wall), seed {}, trace_hash {}",
            self.mode, self.backend, self.duration_s, self.wall_time_s, self.seed, self.trace_hash
        );
        if let Some(f) = &self.failure {
            let _ = writeln!(
                s,
                "FAILED: task `{}` {} {} at {:.3} s: {} — the run was stopped, the PD loop damping",
                f.task,
                if f.panicked { "panicked" } else { "failed" },
                f.tick
                    .map_or(format!("in {}", f.phase), |t| format!("in {} {t}", f.phase)),
                f.time_s,
                f.message
            );
        }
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
        for (topic, h) in &self.hops {
            if let Some(p) = &h.latency_us {
                let _ = writeln!(
                    s,
                    "hop {:<14} → {:<11} p50 {:>8.1}µs  p99 {:>8.1}µs  p99.9 {:>8.1}µs  max {:>8.1}µs  ({} samples{})",
                    topic,
                    h.receiver,
                    p.p50,
                    p.p99,
                    p.p999,
                    p.max,
                    p.count,
                    if h.clock == "virtual" { ", virtual time" } else { "" }
                );
            }
            for (receiver, n) in &h.refused {
                let _ = writeln!(
                    s,
                    "hop {topic:<14} → {receiver:<11} REFUSED {n} implausible samples (not used)"
                );
            }
        }
        let e = &self.end_to_end_us;
        if let (Some(t), Some(p)) = (&e.total, &e.processing) {
            let _ = writeln!(
                s,
                "end to end (capture → torque, {} observations{}): total p50 {:.1} ms p99 {:.1} ms max {:.1} ms; processing p50 {:.1}µs p99 {:.1}µs{}",
                e.samples,
                if e.clock == "virtual" { ", virtual time" } else { "" },
                t.p50 / 1e3,
                t.p99 / 1e3,
                t.max / 1e3,
                p.p50,
                p.p99,
                e.camera_latency_ms
                    .as_ref()
                    .map_or(String::new(), |c| format!("; modelled camera latency {:.0}–{:.0} ms", c.min, c.max))
            );
        } else {
            let _ = writeln!(
                s,
                "end to end: no observation reached the PD loop (the stand policy uses none; run a learned policy with the camera)"
            );
        }
        let m = &self.memory;
        if m.samples > 0 {
            let _ = writeln!(
                s,
                "memory: RSS {} kB after warm-up, {} kB at the end ({:+} kB), max {} kB, {} samples",
                m.start_kb, m.end_kb, m.growth_kb, m.max_kb, m.samples
            );
        }
        if let Some(d) = self.drift.get("pd") {
            let _ = writeln!(
                s,
                "pd schedule drift: wakeup p99 {:.1}µs in the first {:.0} s, {:.1}µs in the last ({:+.1}µs); largest release offset from the grid {} ns",
                d.first_window.wakeup_p99_us,
                d.window_s,
                d.last_window.wakeup_p99_us,
                d.wakeup_p99_change_us,
                d.release_offset_max_ns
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
        if let Some(line) = crate::track::summary_line(&r.track) {
            let _ = writeln!(s, "{line}");
        }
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
        let num = |path: &[&str]| {
            let mut v = p;
            for k in path {
                v = v.get(k)?;
            }
            v.as_f64()
        };
        let frames = num(&["frames"]).unwrap_or(0.0);
        if frames > 0.0 {
            let _ = writeln!(
                s,
                "perception: {} frames, {} with the ball in view, detection rate {}, false positives {}, error p50 {} p90 {} max {}",
                frames,
                num(&["in_view"]).unwrap_or(0.0),
                f(num(&["detection_rate"]), ""),
                f(num(&["false_positive_rate"]), ""),
                f(num(&["position_error_m", "p50"]), " m"),
                f(num(&["position_error_m", "p90"]), " m"),
                f(num(&["position_error_m", "max"]), " m"),
            );
        }
        for t in &self.safety.trips {
            let _ = writeln!(
                s,
                "safety trip: {} on {} (value {:.3}, limit {:.3}) at PD tick {} ({:.3} s){}",
                t.cause,
                t.joint
                    .as_deref()
                    .map_or("the whole robot".to_string(), |j| format!("joint {j}")),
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

/// A report directory read back: the report, its histograms and series.
pub struct Saved {
    /// `report.json`.
    pub report: Report,
    /// `latency.hlog`.
    pub histograms: Histograms,
    /// `wakeup_series.json`.
    pub series: Series,
    /// `robot_series.json` (empty for a run without ground truth, or an older report).
    pub robot_series: crate::track::RobotSeries,
}

impl Saved {
    /// Everything of a finished run.
    pub fn from_run(opts: &StartOptions, run: &RunOutcome) -> Self {
        Self {
            report: Report::new(opts, run),
            histograms: histograms(run),
            series: series(run),
            robot_series: run.robot_series.clone(),
        }
    }

    /// Read a report directory.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(REPORT_JSON);
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "cannot read {} (is {} a report directory?)",
                path.display(),
                dir.display()
            )
        })?;
        let report: Report = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a doggy-rt report", path.display()))?;
        let histograms = read_hdr_log(&dir.join(HDR_LOG))?;
        let series_path = dir.join(WAKEUP_SERIES);
        let series = match std::fs::read_to_string(&series_path) {
            Ok(t) => serde_json::from_str(&t)
                .with_context(|| format!("{} is malformed", series_path.display()))?,
            Err(_) => Series::new(),
        };
        let robot_path = dir.join(ROBOT_SERIES);
        let robot_series = match std::fs::read_to_string(&robot_path) {
            Ok(t) => serde_json::from_str(&t)
                .with_context(|| format!("{} is malformed", robot_path.display()))?,
            Err(_) => crate::track::RobotSeries::default(),
        };
        Ok(Self {
            report,
            histograms,
            series,
            robot_series,
        })
    }
}

/// Write histograms as an HdrHistogram interval log, one tagged interval each
/// (readable by HdrHistogram's `HistogramLogProcessor` and by [`read_hdr_log`]).
pub fn write_hdr_log(path: &Path, hists: &Histograms) -> Result<()> {
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    use hdrhistogram::serialization::V2DeflateSerializer;
    let mut out = Vec::new();
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut w = IntervalLogWriterBuilder::new()
            .add_comment("doggy-rt latency histograms, values in ns")
            .with_max_value_divisor(1000.0)
            .begin_log_with(&mut out, &mut serializer)
            .map_err(|e| anyhow::anyhow!("hdr log: {e:?}"))?;
        for (tag, h) in hists {
            let tag = Tag::new(tag).with_context(|| format!("bad histogram tag `{tag}`"))?;
            w.write_histogram(
                h,
                std::time::Duration::ZERO,
                std::time::Duration::ZERO,
                Some(tag),
            )
            .map_err(|e| anyhow::anyhow!("hdr log: {e:?}"))?;
        }
    }
    std::fs::write(path, out).with_context(|| format!("cannot write {}", path.display()))
}

/// Read back what [`write_hdr_log`] wrote (a missing file gives no histograms).
pub fn read_hdr_log(path: &Path) -> Result<Histograms> {
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    use hdrhistogram::serialization::Deserializer;
    let Ok(bytes) = std::fs::read(path) else {
        return Ok(Histograms::new());
    };
    let mut out = Histograms::new();
    let mut d = Deserializer::new();
    for entry in IntervalLogIterator::new(&bytes) {
        let entry = entry.map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))?;
        if let LogEntry::Interval(h) = entry {
            let raw = base64_decode(h.encoded_histogram())
                .with_context(|| format!("{}: bad base64", path.display()))?;
            let hist: Histogram<u64> = d
                .deserialize(&mut raw.as_slice())
                .map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))?;
            let tag = h.tag().map_or(String::new(), |t| t.as_str().to_string());
            out.push((tag, hist));
        }
    }
    Ok(out)
}

fn base64_decode(s: &str) -> Option<Vec<u8>> {
    fn val(c: u8) -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    }
    let bytes: Vec<u8> = s
        .bytes()
        .filter(|c| *c != b'=' && !c.is_ascii_whitespace())
        .collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let mut acc = 0u32;
        for (i, c) in chunk.iter().enumerate() {
            acc |= val(*c)? << (18 - 6 * i);
        }
        let n = chunk.len() * 6 / 8;
        for i in 0..n {
            out.push((acc >> (16 - 8 * i)) as u8);
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hdr_log_round_trips_every_histogram() {
        let mut a = doggy_bus::latency::histogram();
        for v in [1_000u64, 2_000, 3_000_000, 9_999_999_999] {
            a.record(v).unwrap();
        }
        let b = doggy_bus::latency::histogram();
        let hists = vec![
            ("task.pd.wakeup_latency".to_string(), a.clone()),
            ("e2e.total".to_string(), b),
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(HDR_LOG);
        write_hdr_log(&path, &hists).unwrap();
        let back = read_hdr_log(&path).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].0, "task.pd.wakeup_latency");
        assert_eq!(back[0].1, a);
        assert_eq!(back[1].1.len(), 0);
    }

    #[test]
    fn base64_decodes_padded_input() {
        assert_eq!(base64_decode("aGVsbG8=").unwrap(), b"hello");
        assert_eq!(base64_decode("aGk=").unwrap(), b"hi");
        assert!(base64_decode("a$==").is_none());
    }
}
