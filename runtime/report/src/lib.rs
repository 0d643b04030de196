//! The run report, made from one plain record of a finished run ([`RunOutcome`] and its
//! [`RunMeta`]): a terminal table, `report.json`, the raw HDR histograms (`latency.hlog`, an
//! HdrHistogram interval log), the wakeup time series (`wakeup_series.json`), the robot's
//! series and `report.html` rendered from those files. It runs nothing: the application fills
//! the record, this crate renders and reads it back.
//!
//! [`Saved::load`] reads a report directory back, so `doggy-rt report DIR` re-renders it and
//! `doggy-rt report A B` compares two runs. The report and its figures are here; the
//! terminal table and the comparison in `text`, the saved directory and its HDR log in
//! `saved`, the HTML page in `html` and `robot_html`.
//!
//! ```
//! use doggy_report::{Report, RunMeta, RunOutcome, Saved};
//! // What `doggy-rt start --report-dir DIR` does with a finished run.
//! fn save(meta: &RunMeta, run: &RunOutcome, dir: &std::path::Path) -> anyhow::Result<String> {
//!     let saved = Saved::from_run(meta, run);
//!     saved.write(dir)?;
//!     Ok(saved.report.table())
//! }
//! // And `doggy-rt report A B`.
//! fn compare(a: &std::path::Path, b: &std::path::Path) -> anyhow::Result<String> {
//!     let (a, b) = (Saved::load(a)?, Saved::load(b)?);
//!     Ok(Report::compare(&a.report, &b.report, "A", "B"))
//! }
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use doggy_sched::TaskStats;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use doggy_monitor::RobotSummary;
use doggy_sched::drift::DriftSummary;
use doggy_sched::memory::MemorySummary;

mod chart;
pub mod html;
mod robot_html;
mod saved;
mod text;

pub use saved::{read_hdr_log, write_hdr_log, Saved};

/// What a report says of the run beside its outcome: how it was started.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunMeta {
    /// Backend name (`mujoco`, `go2`).
    pub backend: String,
    /// The run's seed.
    pub seed: u64,
    /// Instance name.
    pub instance: String,
    /// Where the configuration came from (a path, or the built-in default).
    pub config_source: String,
    /// The simulated camera's latency range, s (min, max), shown beside the end-to-end
    /// figures of a run with a camera.
    pub camera_latency_s: (f64, f64),
}

/// Everything a finished run measured: the plain record the report is made from.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Executor statistics.
    pub stats: doggy_sched::RunStats,
    /// Robot summary from the monitor.
    pub robot: RobotSummary,
    /// Perception scored against ground truth.
    pub perception: doggy_perception::evaluate::PerceptionSummary,
    /// Safety trips from the PD loop's supervisor.
    pub safety: doggy_monitor::SafetySummary,
    /// Every publisher's trace, by topic.
    pub traces: Vec<(String, doggy_bus::Trace)>,
    /// Hash over all traces.
    pub trace_hash: u64,
    /// The schedule that ran.
    pub schedule: doggy_sched::Schedule,
    /// `--isolate`: restarts per isolated task (empty without it).
    pub restarts: BTreeMap<String, u64>,
    /// Go2 backend statistics (LowCmd rate, round trip, CRC drops, phases).
    pub go2: Option<doggy_go2::Go2Stats>,
    /// Send → receive latency of every sample per service and receiving task, and the PD
    /// loop's end-to-end probes (`<instance>/e2e/…`), from the bus.
    pub latencies: Vec<doggy_bus::latency::Latency>,
    /// Resident memory sampled during the run (soak figures).
    pub memory: MemorySummary,
    /// Release-schedule drift per task (soak figures).
    pub drift: Vec<(String, DriftSummary)>,
    /// `--record`: what the MCAP recording wrote and lost.
    pub record: Option<doggy_record::RecordSummary>,
    /// `--foxglove`: what the live view sent and lost.
    pub live_view: Option<doggy_record::RecordSummary>,
    /// The robot's time series (height, tilt, velocity, …) for the report's plots.
    pub robot_series: doggy_monitor::track::RobotSeries,
    /// The task whose error or panic stopped the run (the statistics above run to the stop).
    pub failure: Option<doggy_sched::TaskFailure>,
    /// MuJoCo backend: wall time spent inside MuJoCo's step functions, ns (the physics floor
    /// of this run's own trajectory).
    pub physics_wall_ns: Option<u64>,
}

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
    pub safety: doggy_monitor::SafetySummary,
    /// `--record`: the MCAP file, messages per channel, what was lost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub record: Option<doggy_record::RecordSummary>,
    /// `--foxglove`: the live view's address, messages sent per channel, what was lost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub live_view: Option<doggy_record::RecordSummary>,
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
    pub fn new(meta: &RunMeta, run: &RunOutcome) -> Self {
        let hists = histograms(run);
        let clock = if run.stats.mode == doggy_sched::Mode::Lockstep {
            "virtual"
        } else {
            "monotonic"
        };
        let has_camera = run.stats.task("camera").is_some();
        let camera = has_camera.then_some(LatencyRange {
            min: meta.camera_latency_s.0 * 1e3,
            max: meta.camera_latency_s.1 * 1e3,
        });
        Self {
            backend: meta.backend.clone(),
            mode: run.stats.mode.as_str().to_string(),
            duration_s: run.stats.duration_ns as f64 * 1e-9,
            wall_time_s: run.stats.wall_ns as f64 * 1e-9,
            seed: meta.seed,
            instance: meta.instance.clone(),
            config: meta.config_source.clone(),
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
            live_view: run.live_view.clone(),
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
}
