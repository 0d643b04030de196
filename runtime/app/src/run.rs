//! `doggy-rt start`: build the backend, wire the services to the schedule, run, report.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::{bail, Context, Result};
use doggy_bus::Trace;
use doggy_graph::Graph;
use doggy_sched::{Mode, RunLimit, RunStats, Schedule, StopFlag, TaskError, TaskFactory};

use crate::config::RuntimeConfig;
use crate::monitor::{MonitorReport, MonitorTask, RobotSummary};
use crate::wiring::{resolve_graph, wired, ExtraTask, RunWiring, TaskKinds, MCAP_TASK};

/// Robot backends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// MuJoCo 2.2.2 simulation of the Go2 with gripper, camera and ball.
    Mujoco,
    /// A real Go2 over unitree_sdk2's DDS protocol.
    Go2,
}

impl Backend {
    /// Name in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Mujoco => "mujoco",
            Backend::Go2 => "go2",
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
    /// Task kinds beyond the built-in ones, for `[graph.tasks.X] kind = "..."`.
    pub kinds: TaskKinds,
}

/// What produces the `Target` topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PerceptionMode {
    /// Rendered RGB-D frames through the HSV detector (the real robot's path).
    #[default]
    Camera,
    /// The simulator's ground truth through the modelled camera: field of view, in-order
    /// latency, noise, dropouts (`[truth_perception]`). What the trainer trains on.
    Truth,
}

impl PerceptionMode {
    /// Name in reports.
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
    start_impl(opts, stop, None, Vec::new())
}

/// [`start`] with more tasks of the caller's, each in the schedule slot of its name (which
/// the config must enable): how `doggy-rt eval` adds its referee.
pub fn start_with(
    opts: &StartOptions,
    stop: &StopFlag,
    extra: Vec<ExtraTask>,
) -> Result<RunOutcome> {
    start_impl(opts, stop, None, extra)
}

/// [`start`] with the policy and perception tasks in supervised child processes
/// (`--isolate`, real time only; see `supervisor`).
pub fn start_isolated(
    opts: &StartOptions,
    stop: &StopFlag,
    iso: &crate::supervisor::IsolateOptions,
) -> Result<RunOutcome> {
    start_impl(opts, stop, Some(iso), Vec::new())
}

/// What a run of `opts` will be, before anything is opened: the configuration as the
/// options amend it, the learned policy's spec, the schedule, the operator commands.
struct Plan {
    config: RuntimeConfig,
    policy_spec: Option<doggy_policy::PolicySpec>,
    schedule: Schedule,
    commands: doggy_operator::CommandSchedule,
    truth_perception: bool,
    /// The run's task graph, checked before any backend opens.
    graph: Graph,
}

/// `extra`: the kinds of the caller's own tasks ([`ExtraTask`]) by slot.
fn plan(
    opts: &StartOptions,
    isolated: bool,
    extra: &[(&'static str, (&'static str, doggy_bus::TaskPorts))],
) -> Result<Plan> {
    let mut config = opts.config.clone();
    // A learned policy runs at the period it was trained at: the spec decides the slot's rate.
    let policy_spec = match &opts.policy {
        Some(path) => {
            let spec = doggy_policy::PolicySpec::load(path)
                .with_context(|| format!("--policy {}", path.display()))?;
            if let Some(slot) = config.schedule.get_mut("policy") {
                slot.rate_hz = 1e9 / spec.period_ns() as f64;
            }
            Some(spec)
        }
        None => None,
    };
    if opts.record_video.is_some() {
        if opts.no_camera && config.video.needs_camera() {
            bail!("--record-video with [video] view = robot or pip needs the camera; drop --no-camera");
        }
        if let Some(recorder) = config.schedule.get_mut("recorder") {
            recorder.enabled = true;
        }
    }
    if opts.record.is_some() {
        if let Some(slot) = config.schedule.get_mut(MCAP_TASK) {
            slot.enabled = true;
        }
    }
    if opts.backend == Backend::Go2 {
        config
            .schedule
            .entry("remote".into())
            .or_insert_with(crate::go2_sim::remote_task_config);
    }
    config.stand.validate()?;
    let mut schedule = Schedule::from_configs(config.schedule.iter().map(|(k, v)| (k.as_str(), v)))
        .with_context(|| format!("schedule in {}", opts.config_source))?;
    schedule
        .check_cores(&usable_cores())
        .with_context(|| format!("schedule in {}", opts.config_source))?;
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
            .with_context(|| format!("[[command]] in {}", opts.config_source))?,
    };
    if commands.is_empty() && schedule.task("command").is_some() {
        schedule = schedule.without("command")?;
    }
    let truth_perception = opts.perception == PerceptionMode::Truth;
    if truth_perception {
        if opts.backend != Backend::Mujoco {
            bail!("--perception truth needs the simulator's ground truth (--backend mujoco); on a robot the camera is the only perception");
        }
        config
            .truth_perception
            .validate()
            .with_context(|| format!("[truth_perception] in {}", opts.config_source))?;
        if isolated {
            bail!("--perception truth runs in the runtime's process; it cannot be combined with --isolate");
        }
    }
    // The camera renders only on the simulator, and only for the detector.
    if (opts.no_camera || truth_perception || opts.backend == Backend::Go2)
        && schedule.task("camera").is_some()
    {
        schedule = schedule.without("camera")?;
    }
    let graph = resolve_graph(
        &config,
        &schedule,
        &opts.kinds,
        extra,
        policy_spec.is_some(),
        truth_perception,
    )
    .with_context(|| format!("graph in {}", opts.config_source))?;
    if opts.record.is_some() {
        crate::record::check_taps(&graph)
            .with_context(|| format!("graph in {}", opts.config_source))?;
    }
    Ok(Plan {
        config,
        policy_spec,
        schedule,
        commands,
        truth_perception,
        graph,
    })
}

/// The task graph `doggy-rt start` would run with `opts` (on the MuJoCo backend with its
/// camera unless `--no-camera` or truth perception): what `doggy-rt graph` prints.
pub fn planned_graph(opts: &StartOptions) -> Result<Graph> {
    Ok(plan(opts, false, &[])?.graph)
}

fn start_impl(
    opts: &StartOptions,
    stop: &StopFlag,
    iso: Option<&crate::supervisor::IsolateOptions>,
    extra: Vec<ExtraTask>,
) -> Result<RunOutcome> {
    if iso.is_some() && opts.lockstep {
        bail!("--isolate runs tasks as separate real-time processes; it cannot be combined with --lockstep (one thread, virtual time): drop one of them");
    }
    // One live runtime per instance; then remove what crashed runs left in shared memory.
    doggy_bus::check_instance(&opts.instance)?;
    let _instance_lock = crate::instance_lock::InstanceLock::acquire(&opts.instance)?;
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
    let Plan {
        config,
        policy_spec,
        mut schedule,
        commands,
        truth_perception,
        graph,
    } = plan(
        opts,
        iso.is_some(),
        &extra.iter().map(|e| (e.name, e.kind)).collect::<Vec<_>>(),
    )?;
    let cfg = &config;
    let mut go2_sink = None;
    let mut physics_clock = None;
    let mut go2_remote = None;
    let mut camera_fov = None;
    let mut chase_parts = None;
    let (hal, camera_parts): (Box<dyn doggy_hal::RobotHal>, _) = match opts.backend {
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
            physics_clock = Some(backend.physics_wall_ns());
            let model = backend.model();
            let fovy = model
                .camera_id(backend.camera_name())
                .map_or(58.0, |c| model.cam_fovy()[c]);
            camera_fov = Some(doggy_sensor_model::CameraFov::from_fovy(
                fovy,
                cfg.camera.width,
                cfg.camera.height,
            ));
            chase_parts = Some(crate::recorder::ChaseParts {
                model: backend.model(),
                snapshots: backend.snapshots(),
                camera: backend.camera_name().to_string(),
            });
            let camera_parts = if schedule.task("camera").is_none() {
                None
            } else {
                cfg.camera.validate().context("[camera] config")?;
                let name = cfg
                    .camera
                    .camera
                    .clone()
                    .unwrap_or_else(|| backend.camera_name().to_string());
                Some((backend.model(), backend.snapshots(), name))
            };
            (Box::new(backend), camera_parts)
        }
        Backend::Go2 => {
            if opts.lockstep {
                bail!("--lockstep needs a simulator (--backend mujoco): the go2 backend runs in real time (for a robot to talk to, run `doggy-rt go2-sim`)");
            }
            let parts = crate::go2_sim::connect(cfg)?;
            go2_sink = Some(parts.stats);
            go2_remote = Some(parts.remote);
            (parts.hal, None)
        }
    };

    // Drift windows: a minute, or a quarter of a shorter run.
    let window_ns = opts
        .duration_s
        .map_or(60e9, |d| (d * 0.25e9).clamp(1e9, 60e9)) as u64;
    let wiring = RunWiring {
        graph: Arc::new(graph),
        traces: Arc::default(),
        drift: Arc::default(),
        drift_window_ns: window_ns,
    };
    let monitor_report: Arc<Mutex<MonitorReport>> = Arc::default();
    let instance = opts.instance.clone();
    let mut factories: Vec<(String, TaskFactory)> = Vec::new();
    let pd_config = cfg.pd.clone();
    let safety = cfg.safety.clone();
    let policy_period_ns = schedule
        .task("policy")
        .map_or(doggy_pd::DEFAULT_POLICY_PERIOD_NS, |t| t.period_ns);
    factories.push(wired("pd", instance.clone(), &wiring, move |i| {
        doggy_pd::PdTask::with_safety(i, hal, &pd_config, &safety, policy_period_ns)
    }));
    let stand = cfg.stand.clone();
    match policy_spec {
        Some(spec) => factories.push(wired("policy", instance.clone(), &wiring, move |i| {
            doggy_policy::PolicyTask::new(i, &spec)
        })),
        None => factories.push(wired("policy", instance.clone(), &wiring, move |i| {
            doggy_stand::StandTask::new(i, &stand)
        })),
    }
    match (truth_perception, camera_fov) {
        (true, Some(fov)) => {
            let truth = cfg.truth_perception.clone();
            let seed = opts.seed;
            factories.push(wired("perception", instance.clone(), &wiring, move |i| {
                doggy_truth_perception::TruthPerceptionTask::new(i, &truth, fov, seed)
            }));
        }
        _ => {
            let perception = cfg.perception.clone();
            factories.push(wired("perception", instance.clone(), &wiring, move |i| {
                doggy_perception::PerceptionTask::with_config(i, &perception)
            }));
        }
    }
    if !commands.is_empty() {
        factories.push(wired("command", instance.clone(), &wiring, move |i| {
            doggy_operator::CommandTask::new(i, commands)
        }));
    }
    if let Some((model, snapshots, name)) = camera_parts {
        let camera_cfg = cfg.camera.clone();
        let seed = opts.seed;
        factories.push(wired("camera", instance.clone(), &wiring, move |i| {
            let camera =
                doggy_mujoco_render::SimCamera::new(model, snapshots, &name, &camera_cfg, seed)
                    .map_err(|e| TaskError::new(format!("camera: {e}")))?;
            doggy_camera::CameraTask::new(i, Box::new(camera))
        }));
    }
    if let Some(path) = opts.record_video.clone() {
        let video = cfg.video.clone();
        factories.push(wired("recorder", instance.clone(), &wiring, move |i| {
            crate::recorder::RecorderTask::new(i, &path, &video, chase_parts)
        }));
    }
    if let Some(share) = go2_remote {
        factories.push(wired("remote", instance.clone(), &wiring, move |i| {
            crate::go2_sim::RemoteCommandTask::new(i, share)
        }));
    }
    let record_summary: doggy_record::SummarySink = Arc::default();
    if let Some(path) = opts.record.clone() {
        let core = schedule.task(MCAP_TASK).map(|t| t.core);
        factories.push(crate::record::factory(
            path,
            instance.clone(),
            opts.backend.as_str(),
            opts.backend == Backend::Mujoco,
            opts.lockstep,
            cfg,
            core,
            &wiring,
            record_summary.clone(),
        ));
    }
    let watch = cfg.robot.clone();
    let perception = cfg.perception.clone();
    let out = monitor_report.clone();
    factories.push(wired("monitor", instance.clone(), &wiring, move |i| {
        MonitorTask::new(i, &watch, &perception, out)
    }));
    for task in extra {
        let (name, factory) = (task.build)(&wiring);
        if schedule.task(&name).is_none() {
            bail!("task `{name}` has no enabled [schedule.{name}] slot");
        }
        factories.push((name, factory));
    }
    // Tasks of the user's own kinds, as the graph names them.
    for task in &wiring.graph.tasks {
        let Some(kind) = opts.kinds.get(&task.kind) else {
            continue;
        };
        if factories.iter().any(|(n, _)| *n == task.name) {
            continue;
        }
        let build = kind.build.clone();
        let params = cfg
            .graph
            .tasks
            .get(&task.name)
            .map(|w| w.params.clone())
            .unwrap_or_default();
        factories.push(wired(&task.name, instance.clone(), &wiring, move |p| {
            build(p, &params)
        }));
    }
    let full_schedule = schedule.clone();
    // --isolate: the isolated slots leave this process's schedule for child processes.
    let mut isolated = Vec::new();
    if iso.is_some() {
        for name in crate::task::ISOLATABLE {
            if let Some(spec) = schedule.task(name) {
                isolated.push(spec.clone());
                schedule = schedule.without(name)?;
            }
        }
    }
    // Tasks the config disabled are not in the schedule: drop their factories.
    factories.retain(|(name, _)| schedule.task(name).is_some());
    let supervisor = match iso {
        Some(iso) => {
            for spec in &isolated {
                crate::task::child_schedule(
                    &spec.name,
                    iso.config.as_deref(),
                    iso.policy.as_deref(),
                )?;
            }
            let sup = crate::supervisor::Supervisor::start(
                isolated,
                &instance,
                wiring.graph.bus_edge(doggy_contract::topic::TELEMETRY),
                iso,
                &cfg.isolate,
                stop,
            )?;
            sup.wait_ready(crate::supervisor::READY_TIMEOUT)?;
            Some(sup)
        }
        None => None,
    };
    let exec_stop = supervisor.as_ref().map_or(stop, |s| s.exec_stop());

    let limit = opts
        .duration_s
        .map_or(RunLimit::until_stopped(), RunLimit::duration_s);
    let rss = crate::soak::RssSampler::start(std::time::Duration::from_secs(1));
    let progress = crate::progress::Watcher::start(opts.duration_s, run_label(opts.lockstep));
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
    let mut latencies = doggy_bus::latency::take(&opts.instance);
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
        go2: go2_sink.and_then(|s| s.lock().unwrap_or_else(|p| p.into_inner()).take()),
        physics_wall_ns: physics_clock.map(|c| c.load(std::sync::atomic::Ordering::Relaxed)),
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
