//! `doggy-rt start`: build the backend, wire the services to the schedule, run, report.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use doggy_bus::Trace;
use doggy_graph::Graph;
use doggy_sched::{Mode, RunLimit, RunStats, Schedule, StopFlag};

use crate::config::RuntimeConfig;
use crate::kinds::{RecordPlan, RunParts};
use crate::monitor::{MonitorReport, RobotSummary};
use crate::wiring::{resolve_graph, RunWiring};

/// Robot backends (`mujoco`, `go2`: [`Backend::NAMES`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// MuJoCo 2.2.2 simulation of the Go2 with gripper, camera and ball.
    Mujoco,
    /// A real Go2 over unitree_sdk2's DDS protocol.
    Go2,
}

impl Backend {
    /// Every backend's name, as `--backend` takes it.
    pub const NAMES: [&'static str; 2] = ["mujoco", "go2"];

    /// Name in reports and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Mujoco => "mujoco",
            Backend::Go2 => "go2",
        }
    }
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "mujoco" => Ok(Backend::Mujoco),
            "go2" => Ok(Backend::Go2),
            _ => Err(format!("unknown backend '{s}' (expected mujoco or go2)")),
        }
    }
}

/// Everything `start` needs, from the command line.
#[derive(Debug, Clone)]
pub struct StartOptions {
    /// Backend.
    pub backend: Backend,
    /// Configuration (already loaded).
    pub config: RuntimeConfig,
    /// Where the configuration came from, for the report.
    pub config_source: String,
    /// Executor time to run, s; `None` until Ctrl-C / SIGTERM.
    pub duration_s: Option<f64>,
    /// Lockstep (virtual time) instead of real time.
    pub lockstep: bool,
    /// Seed for every random choice (scenario, camera latency).
    pub seed: u64,
    /// Run without camera rendering.
    pub no_camera: bool,
    /// Instance prefix of every service name.
    pub instance: String,
    /// Directory for `report.json`.
    pub report_dir: Option<PathBuf>,
    /// Record every topic to this MCAP file (`--record`).
    pub record: Option<PathBuf>,
    /// Write the camera's frames to this video file.
    pub record_video: Option<PathBuf>,
    /// Policy spec (TOML beside its ONNX file); `None` runs the stand policy.
    pub policy: Option<PathBuf>,
    /// What fills the perception slot: the camera detector or the ground-truth perception.
    pub perception: PerceptionMode,
    /// `--command`: one operator command held for the run (replaces the config's
    /// `[[command]]` schedule).
    pub command: Option<doggy_operator::OperatorCommand>,
    /// The task kinds the run's slots may name (`[graph.tasks.X] kind = "..."`): the
    /// runtime's own ([`crate::kinds::Registry::builtin`]) and the caller's.
    pub kinds: crate::kinds::Registry,
}

/// What produces the `Target` topic (`camera`, `truth`: [`PerceptionMode::NAMES`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PerceptionMode {
    /// Rendered RGB-D frames through the HSV detector (the real robot's path).
    #[default]
    Camera,
    /// The simulator's ground truth through the modelled camera: field of view, in-order
    /// latency, noise, dropouts (`[truth_perception]`). What the trainer trains on.
    Truth,
}

impl std::str::FromStr for PerceptionMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "camera" => Ok(PerceptionMode::Camera),
            "truth" => Ok(PerceptionMode::Truth),
            _ => Err(format!(
                "unknown perception '{s}' (expected camera or truth)"
            )),
        }
    }
}

impl PerceptionMode {
    /// Every mode's name, as `--perception` takes it.
    pub const NAMES: [&'static str; 2] = ["camera", "truth"];

    /// Name in reports and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            PerceptionMode::Camera => "camera",
            PerceptionMode::Truth => "truth",
        }
    }
}

/// The outcome of a run.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Executor statistics.
    pub stats: RunStats,
    /// Robot summary from the monitor.
    pub robot: RobotSummary,
    /// Perception scored against ground truth.
    pub perception: doggy_perception::evaluate::PerceptionSummary,
    /// Safety trips from the PD loop's supervisor.
    pub safety: crate::monitor::SafetySummary,
    /// Every publisher's trace, by topic.
    pub traces: Vec<(String, Trace)>,
    /// Hash over all traces.
    pub trace_hash: u64,
    /// The schedule that ran.
    pub schedule: Schedule,
    /// `--isolate`: restarts per isolated task (empty without it).
    pub restarts: std::collections::BTreeMap<String, u64>,
    /// Go2 backend statistics (LowCmd rate, round trip, CRC drops, phases).
    pub go2: Option<doggy_go2::Go2Stats>,
    /// Send → receive latency of every sample per service and receiving task, and the PD
    /// loop's end-to-end probes (`<instance>/e2e/…`), from the bus.
    pub latencies: Vec<doggy_bus::latency::Latency>,
    /// Resident memory sampled during the run (soak figures).
    pub memory: crate::soak::MemorySummary,
    /// Release-schedule drift per task (soak figures).
    pub drift: Vec<(String, crate::soak::DriftSummary)>,
    /// `--record`: what the MCAP recording wrote and lost.
    pub record: Option<doggy_record::RecordSummary>,
    /// The robot's time series (height, tilt, velocity, …) for the report's plots.
    pub robot_series: crate::track::RobotSeries,
    /// The task whose error or panic stopped the run (the statistics above run to the stop).
    pub failure: Option<doggy_sched::TaskFailure>,
    /// MuJoCo backend: wall time spent inside MuJoCo's step functions, ns (the physics floor
    /// of this run's own trajectory).
    pub physics_wall_ns: Option<u64>,
}

/// Cores this process may run on.
pub fn usable_cores() -> Vec<usize> {
    let mut ids: Vec<usize> = core_affinity::get_core_ids()
        .unwrap_or_default()
        .into_iter()
        .map(|c| c.id)
        .collect();
    ids.sort_unstable();
    ids
}

/// Longest `--duration` a run takes, s.
pub const MAX_DURATION_S: f64 = 30.0 * 86_400.0;

/// Run the runtime until the duration ends or `stop` is raised.
pub fn start(opts: &StartOptions, stop: &StopFlag) -> Result<RunOutcome> {
    start_impl(opts, stop, None)
}

/// [`start`] with the isolatable slots (policy, perception) in supervised child processes
/// (`--isolate`, real time only; see `supervisor`).
pub fn start_isolated(
    opts: &StartOptions,
    stop: &StopFlag,
    iso: &crate::supervisor::IsolateOptions,
) -> Result<RunOutcome> {
    start_impl(opts, stop, Some(iso))
}

/// What a run of `opts` will be, before anything is opened: the configuration as the
/// options amend it (slots enabled, slot kinds set), the learned policy's spec, the
/// schedule, the operator commands and the task graph.
struct Plan {
    config: RuntimeConfig,
    policy_spec: Option<doggy_policy::PolicySpec>,
    schedule: Schedule,
    commands: doggy_operator::CommandSchedule,
    /// The run's task graph, checked before any backend opens.
    graph: Graph,
}

/// Set slot `slot`'s kind (a command-line flag overwrites the configuration's).
fn set_kind(config: &mut RuntimeConfig, slot: &str, kind: &str) {
    config.graph.tasks.entry(slot.to_string()).or_default().kind = Some(kind.to_string());
}

/// Enable slot `slot` if the configuration has it.
fn enable(config: &mut RuntimeConfig, slot: &str) {
    if let Some(s) = config.schedule.get_mut(slot) {
        s.enabled = true;
    }
}

/// The options' amendments to the configuration: a learned policy's rate and kind, the
/// truth perception's kind, the slots that flags turn on.
fn amend(opts: &StartOptions) -> Result<(RuntimeConfig, Option<doggy_policy::PolicySpec>)> {
    let mut config = opts.config.clone();
    // A learned policy runs at the period it was trained at: the spec decides the slot's rate.
    let policy_spec = match &opts.policy {
        Some(path) => {
            let spec = doggy_policy::PolicySpec::load(path)
                .with_context(|| format!("--policy {}", path.display()))?;
            if let Some(slot) = config.schedule.get_mut("policy") {
                slot.rate_hz = 1e9 / spec.period_ns() as f64;
            }
            set_kind(&mut config, "policy", "learned_policy");
            Some(spec)
        }
        None => None,
    };
    if opts.perception == PerceptionMode::Truth {
        if opts.backend != Backend::Mujoco {
            bail!("--perception truth needs the simulator's ground truth (--backend mujoco); on a robot the camera is the only perception");
        }
        config
            .truth_perception
            .validate()
            .with_context(|| format!("[truth_perception] in {}", opts.config_source))?;
        set_kind(&mut config, "perception", "truth_perception");
    }
    if opts.record_video.is_some() {
        if opts.no_camera && config.video.needs_camera() {
            bail!("--record-video with [video] view = robot or pip needs the camera; drop --no-camera");
        }
        enable(&mut config, "recorder");
    }
    if opts.record.is_some() {
        enable(&mut config, crate::record::TASK);
    }
    if opts.backend == Backend::Go2 {
        enable(&mut config, "remote");
    }
    config.stand.validate()?;
    Ok((config, policy_spec))
}

fn plan(opts: &StartOptions) -> Result<Plan> {
    let (config, policy_spec) = amend(opts)?;
    let source = &opts.config_source;
    let mut schedule = Schedule::from_configs(config.schedule.iter().map(|(k, v)| (k.as_str(), v)))
        .with_context(|| format!("schedule in {source}"))?;
    schedule
        .check_cores(&usable_cores())
        .with_context(|| format!("schedule in {source}"))?;
    if let Some(d) = opts.duration_s {
        // Thirty days at most: beyond ~584 years the nanosecond clock wraps, and well before
        // that a typo (1e11) would silently become "for ever".
        if !(d.is_finite() && d > 0.0 && d <= MAX_DURATION_S) {
            bail!("--duration must be in (0, {MAX_DURATION_S}] seconds (30 days), got {d}");
        }
    }
    let commands = match opts.command {
        Some(c) => doggy_operator::CommandSchedule::hold(c),
        None => doggy_operator::CommandSchedule::from_entries(&config.command)
            .with_context(|| format!("[[command]] in {source}"))?,
    };
    if commands.is_empty() && schedule.task("command").is_some() {
        schedule = schedule.without("command")?;
    }
    // The camera renders only on the simulator, and only for the detector.
    let detector = crate::wiring::slot_kind(&config, "perception").ok() == Some("hsv_detector");
    if (opts.no_camera || !detector || opts.backend == Backend::Go2)
        && schedule.task("camera").is_some()
    {
        schedule = schedule.without("camera")?;
    }
    let graph = resolve_graph(&config, &schedule, &opts.kinds)
        .with_context(|| format!("graph in {source}"))?;
    if opts.record.is_some() {
        crate::record::check_taps(&graph).with_context(|| format!("graph in {source}"))?;
    }
    Ok(Plan {
        config,
        policy_spec,
        schedule,
        commands,
        graph,
    })
}

/// The task graph `doggy-rt start` would run with `opts` (on the MuJoCo backend with its
/// camera unless `--no-camera` or truth perception): what `doggy-rt graph` prints.
pub fn planned_graph(opts: &StartOptions) -> Result<Graph> {
    Ok(plan(opts)?.graph)
}

/// The simulated camera's field of view as truth perception models it: the model camera's
/// vertical field of view `fovy_deg` at the `[camera]` image size.
pub fn camera_fov(fovy_deg: f64, cfg: &RuntimeConfig) -> doggy_sensor_model::CameraFov {
    doggy_sensor_model::CameraFov::from_fovy(fovy_deg, cfg.camera.width, cfg.camera.height)
}

/// What the backend gives the run besides the task parts.
#[derive(Default)]
struct BackendTaps {
    /// Go2 statistics, read at the end.
    go2: Option<doggy_go2::StatsSink>,
    /// Wall time inside MuJoCo's step functions, read at the end.
    physics_clock: Option<Arc<std::sync::atomic::AtomicU64>>,
    /// The simulated camera's vertical field of view, degrees (for an isolated truth
    /// perception, which has no model of its own).
    camera_fovy_deg: Option<f64>,
}

/// Open the backend: the robot (and on the simulator, its camera, chase view and field of
/// view) into `parts`.
fn open_backend(
    opts: &StartOptions,
    cfg: &RuntimeConfig,
    schedule: &Schedule,
    parts: &mut RunParts,
) -> Result<BackendTaps> {
    let mut taps = BackendTaps::default();
    match opts.backend {
        Backend::Mujoco => {
            let backend = doggy_mujoco::MujocoBackend::open(&cfg.mujoco, opts.seed)
                .context("MuJoCo backend")?;
            // A physics step longer than a PD tick would hold one torque over several ticks
            // and make simulated time run ahead of the schedule.
            if let Some(pd) = cfg.schedule.get("pd") {
                let step_s = backend.model().timestep();
                if step_s > 1.0 / pd.rate_hz + 1e-9 {
                    anyhow::bail!(
                        "[mujoco] timestep_s {step_s} s is longer than the PD period ({} s at {} Hz): \
                         the runtime needs at least one physics step per PD tick",
                        1.0 / pd.rate_hz,
                        pd.rate_hz
                    );
                }
            }
            if let (Some(path), false) = (&cfg.mujoco.mjcf, backend.additions().is_empty()) {
                eprintln!(
                    "note: {} lacks what doggy-rt needs; added {}",
                    path.display(),
                    backend.additions().describe()
                );
            }
            taps.physics_clock = Some(backend.physics_wall_ns());
            let model = backend.model();
            let fovy = model
                .camera_id(backend.camera_name())
                .map_or(58.0, |c| model.cam_fovy()[c]);
            taps.camera_fovy_deg = Some(fovy);
            parts.camera_fov = Some(camera_fov(fovy, cfg));
            parts.chase = Some(crate::recorder::ChaseParts {
                model: backend.model(),
                snapshots: backend.snapshots(),
                camera: backend.camera_name().to_string(),
            });
            if schedule.task("camera").is_some() {
                cfg.camera.validate().context("[camera] config")?;
                let name = cfg
                    .camera
                    .camera
                    .clone()
                    .unwrap_or_else(|| backend.camera_name().to_string());
                parts.camera = Some((backend.model(), backend.snapshots(), name));
            }
            parts.hal = Some(Box::new(backend));
        }
        Backend::Go2 => {
            if opts.lockstep {
                bail!("--lockstep needs a simulator (--backend mujoco): the go2 backend runs in real time (for a robot to talk to, run `doggy-rt go2-sim`)");
            }
            let go2 = crate::go2_sim::connect(cfg)?;
            taps.go2 = Some(go2.stats);
            parts.go2_remote = Some(go2.remote);
            parts.hal = Some(go2.hal);
        }
    }
    Ok(taps)
}

/// One live runtime per instance; then remove what crashed runs left in shared memory.
fn claim_instance(instance: &str) -> Result<crate::instance_lock::InstanceLock> {
    doggy_bus::check_instance(instance)?;
    let lock = crate::instance_lock::InstanceLock::acquire(instance)?;
    let cleaned = doggy_bus::cleanup_dead_nodes();
    if cleaned.cleaned > 0 || cleaned.failed > 0 {
        tracing::warn!(
            "removed the shared-memory leftovers of {} dead iceoryx2 node(s) (crashed runs){}",
            cleaned.cleaned,
            if cleaned.failed > 0 {
                format!("; {} could not be removed", cleaned.failed)
            } else {
                String::new()
            }
        );
    }
    Ok(lock)
}

/// `--isolate`: the isolatable slots leave `schedule` for supervised child processes, each
/// told its slot's kind; the supervisor is up once every child is ready.
fn isolate(
    schedule: &mut Schedule,
    plan_graph: &Graph,
    opts: &StartOptions,
    iso: &crate::supervisor::IsolateOptions,
    cfg: &RuntimeConfig,
    camera_fovy_deg: Option<f64>,
    stop: &StopFlag,
) -> Result<crate::supervisor::Supervisor> {
    let mut isolated = Vec::new();
    for name in crate::task::ISOLATABLE {
        if let Some(spec) = schedule.task(name) {
            let kind = plan_graph
                .task(name)
                .map_or_else(String::new, |t| t.kind.clone());
            isolated.push((spec.clone(), kind));
            *schedule = schedule.without(name)?;
        }
    }
    // A child checks the same before it starts: fail here, once, not in a restart loop.
    for (spec, kind) in &isolated {
        crate::task::child_schedule(&crate::task::TaskOptions {
            name: spec.name.clone(),
            kind: kind.clone(),
            instance: opts.instance.clone(),
            config: iso.config.clone(),
            policy: iso.policy.clone(),
            seed: opts.seed,
            camera_fovy_deg,
            stats: None,
            parent_pid: None,
        })?;
    }
    let sup = crate::supervisor::Supervisor::start(
        isolated,
        &opts.instance,
        plan_graph.bus_edge(doggy_contract::topic::TELEMETRY),
        iso,
        crate::supervisor::ChildArgs {
            seed: opts.seed,
            camera_fovy_deg,
        },
        &cfg.isolate,
        stop,
    )?;
    sup.wait_ready(crate::supervisor::READY_TIMEOUT)?;
    Ok(sup)
}

fn start_impl(
    opts: &StartOptions,
    stop: &StopFlag,
    iso: Option<&crate::supervisor::IsolateOptions>,
) -> Result<RunOutcome> {
    if iso.is_some() && opts.lockstep {
        bail!("--isolate runs tasks as separate real-time processes; it cannot be combined with --lockstep (one thread, virtual time): drop one of them");
    }
    let _instance_lock = claim_instance(&opts.instance)?;
    let Plan {
        config,
        policy_spec,
        mut schedule,
        commands,
        graph,
    } = plan(opts)?;
    let cfg = &config;
    let mut parts = RunParts {
        policy_period_ns: schedule
            .task("policy")
            .map_or(doggy_pd::DEFAULT_POLICY_PERIOD_NS, |t| t.period_ns),
        policy_spec,
        commands: Some(commands),
        video: opts.record_video.clone(),
        ..RunParts::default()
    };
    let taps = open_backend(opts, cfg, &schedule, &mut parts)?;
    let record_summary: doggy_record::SummarySink = Arc::default();
    parts.record = opts.record.clone().map(|path| RecordPlan {
        path,
        backend: opts.backend.as_str(),
        truth: opts.backend == Backend::Mujoco,
        lockstep: opts.lockstep,
        summary: record_summary.clone(),
    });
    let monitor_report = parts.monitor_out.clone();
    // Drift windows: a minute, or a quarter of a shorter run.
    let window_ns = opts
        .duration_s
        .map_or(60e9, |d| (d * 0.25e9).clamp(1e9, 60e9)) as u64;
    let full_schedule = schedule.clone();
    let supervisor = match iso {
        Some(iso) => Some(isolate(
            &mut schedule,
            &graph,
            opts,
            iso,
            cfg,
            taps.camera_fovy_deg,
            stop,
        )?),
        None => None,
    };
    let wiring = RunWiring::new(graph, window_ns);
    let factories = crate::wiring::factories(
        &opts.kinds,
        cfg,
        &schedule,
        opts.seed,
        &opts.instance,
        &wiring,
        &mut parts,
    )?;
    let exec_stop = supervisor.as_ref().map_or(stop, |s| s.exec_stop());
    let limit = opts
        .duration_s
        .map_or(RunLimit::until_stopped(), RunLimit::duration_s);
    let rss = crate::soak::RssSampler::start(std::time::Duration::from_secs(1));
    let progress = crate::progress::Watcher::start(
        opts.duration_s,
        run_label(opts.lockstep),
        wiring.pd_release.clone(),
    );
    let result = if opts.lockstep {
        doggy_sched::lockstep::run_until(&schedule, factories, limit, stop)
    } else {
        doggy_sched::realtime::run(&schedule, factories, limit, exec_stop)
    };
    // A task that failed mid-run still gets its report: the run up to the stop, and why.
    let (mut stats, failure) = match result {
        Ok(stats) => (stats, None),
        Err(doggy_sched::RunError::Failed { failure, stats }) => (*stats, Some(failure)),
        Err(e) => return Err(e.into()),
    };
    drop(progress);
    let memory = rss.finish();
    let mut traces = std::mem::take(&mut *wiring.traces.lock().unwrap_or_else(|p| p.into_inner()));
    let mut drift = std::mem::take(&mut *wiring.drift.lock().unwrap_or_else(|p| p.into_inner()));
    drift.sort_by(|a, b| a.0.cmp(&b.0));
    let mut restarts = std::collections::BTreeMap::new();
    let mut child_latencies = Vec::new();
    if let Some(sup) = supervisor {
        let iso = sup.finish();
        stats.tasks.extend(iso.tasks);
        traces.extend(iso.traces);
        child_latencies = iso.latencies;
        restarts = iso.restarts;
        // An operator stop reached the executor through the supervisor.
        stats.stopped_early |= stop.is_raised();
    }
    // Every in-process task (and so every subscriber) has been dropped: their latencies are
    // collected. Isolated tasks' subscribers measured in their own processes (same
    // CLOCK_MONOTONIC) and sent theirs in their stats files.
    let mut latencies = wiring.latencies.take();
    latencies.extend(child_latencies);
    latencies.sort_by(|a, b| (&a.service, &a.owner).cmp(&(&b.service, &b.owner)));
    let trace_hash = doggy_bus::combine_traces(&traces);
    let record = record_summary
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .take();
    let MonitorReport {
        robot,
        perception,
        safety,
        series: robot_series,
    } = monitor_report
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    Ok(RunOutcome {
        stats,
        robot,
        perception,
        safety,
        traces,
        trace_hash,
        schedule: full_schedule,
        restarts,
        go2: taps
            .go2
            .and_then(|s| s.lock().unwrap_or_else(|p| p.into_inner()).take()),
        physics_wall_ns: taps
            .physics_clock
            .map(|c| c.load(std::sync::atomic::Ordering::Relaxed)),
        latencies,
        memory,
        drift,
        record,
        robot_series,
        failure,
    })
}

fn run_label(lockstep: bool) -> &'static str {
    if lockstep {
        "lockstep"
    } else {
        "real time"
    }
}

/// The mode name for reports.
pub fn mode_name(lockstep: bool) -> &'static str {
    if lockstep {
        Mode::Lockstep.as_str()
    } else {
        Mode::Realtime.as_str()
    }
}
