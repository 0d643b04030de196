//! `doggy-rt start`, in steps: [`amend`] the configuration with the options (slot kinds,
//! slots turned on), [`plan`] the schedule, commands and graph, claim the instance, open the
//! backend (the robot and the simulator's parts), start the `--isolate` children, build
//! every task of the graph through the kind registry ([`crate::wiring::factories`]), run the
//! executor, [`collect`] the outcome (`collect.rs`).

use anyhow::{bail, Context, Result};
use doggy_graph::Graph;
use doggy_sched::{Mode, RunLimit, Schedule, StopFlag};

use crate::config::RuntimeConfig;
use crate::kinds::{RecordPlan, RunParts};
use crate::wiring::{resolve_graph, RunWiring};

mod collect;
mod options;

use collect::{collect, Finished};

pub use options::{Backend, PerceptionMode, RunOutcome, StartOptions};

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

/// Load the learned policy of `--policy` into `config`'s policy slot: its kind, and its rate
/// (a learned policy runs at the period it was trained at: the spec decides). The runtime and
/// an isolated policy child amend their configurations the same way.
pub(crate) fn load_policy(
    path: &std::path::Path,
    config: &mut RuntimeConfig,
) -> Result<doggy_policy::PolicySpec> {
    let spec = doggy_policy::PolicySpec::load(path)
        .with_context(|| format!("--policy {}", path.display()))?;
    if let Some(slot) = config.schedule.get_mut("policy") {
        slot.rate_hz = 1e9 / spec.period_ns() as f64;
    }
    set_kind(config, "policy", "learned_policy");
    Ok(spec)
}

/// The options' amendments to the configuration: a learned policy's rate and kind, the
/// truth perception's kind, the slots that flags turn on.
fn amend(opts: &StartOptions) -> Result<(RuntimeConfig, Option<doggy_policy::PolicySpec>)> {
    let mut config = opts.config.clone();
    let policy_spec = match &opts.policy {
        Some(path) => Some(load_policy(path, &mut config)?),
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
        dress_the_chase_view(&mut config);
    }
    if opts.record.is_some() {
        enable(&mut config, crate::mcap::TASK);
    }
    if opts.foxglove.is_some() {
        enable(&mut config, crate::mcap::LIVE_TASK);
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
    // The camera renders only on the simulator, and only for a perception kind that reads
    // frames (the HSV detector, a user's detector; not truth perception).
    let reads_frames = crate::wiring::slot_kind(&config, "perception")
        .ok()
        .and_then(|kind| opts.kinds.get(kind))
        .is_some_and(|k| {
            k.ports.inputs.iter().any(|p| {
                p.type_name == <doggy_contract::CameraFrame as doggy_contract::Message>::TYPE_NAME
            })
        });
    // The simulator's camera has no scene to render on a robot; a real one (kind
    // `realsense`) runs on either backend.
    let simulated_camera =
        crate::wiring::slot_kind(&config, "camera").is_ok_and(|kind| kind == "camera");
    if opts.lockstep && !opts.no_camera {
        if let Ok(kind @ ("realsense" | "v4l2")) =
            crate::wiring::slot_kind(&config, "camera").as_deref()
        {
            bail!("[graph.tasks.camera] kind = \"{kind}\" delivers frames in real time: --lockstep runs on simulated time (play a recording with `doggy-rt camera --source realsense:FILE` or `mcap:FILE` into a real-time run, or give --no-camera)");
        }
    }
    if (opts.no_camera || !reads_frames || (opts.backend == Backend::Go2 && simulated_camera))
        && schedule.task("camera").is_some()
    {
        schedule = schedule.without("camera")?;
    }
    let graph = resolve_graph(&config, &schedule, &opts.kinds)
        .with_context(|| format!("graph in {source}"))?;
    for (on, slot) in [
        (opts.record.is_some(), crate::mcap::TASK),
        (opts.foxglove.is_some(), crate::mcap::LIVE_TASK),
    ] {
        if on {
            crate::mcap::check_taps(&graph, slot).with_context(|| format!("graph in {source}"))?;
        }
    }
    Ok(Plan {
        config,
        policy_spec,
        schedule,
        commands,
        graph,
    })
}

/// A chase view draws the Go2's meshes on the built-in model when they are installed, and says
/// so when they are not.
fn dress_the_chase_view(config: &mut RuntimeConfig) {
    if config.video.view == crate::video::View::Robot
        || config.mujoco.mjcf.is_some()
        || config.mujoco.visual_meshes.is_some()
    {
        return;
    }
    let dir = crate::viewer::go2_meshes_dir();
    if dir.join("visuals.toml").is_file() {
        config.mujoco.visual_meshes = Some(dir);
    } else {
        eprintln!(
            "note: the chase view draws the model's primitives: no Go2 meshes in {} (./scripts/setup.sh converts Unitree's)",
            dir.display()
        );
    }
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

/// Open the backend: the robot (and on the simulator, its camera, chase view and field of
/// view) into `parts`; its end-of-run figures go to `summaries`. Returns the simulated
/// camera's vertical field of view, degrees (for an isolated truth perception, which has no
/// model of its own).
fn open_backend(
    opts: &StartOptions,
    cfg: &RuntimeConfig,
    schedule: &Schedule,
    parts: &mut RunParts,
    summaries: &doggy_observe::Summaries,
) -> Result<Option<f64>> {
    let mut camera_fovy_deg = None;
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
            let model = backend.model();
            let fovy = model
                .camera_id(backend.camera_name())
                .map_or(58.0, |c| model.cam_fovy()[c]);
            camera_fovy_deg = Some(fovy);
            parts.camera_fov = Some(camera_fov(fovy, cfg));
            parts.chase = Some(crate::video::recorder::ChaseParts {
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
            let go2 = crate::go2::connect(cfg, summaries.clone())?;
            parts.go2_remote = Some(go2.remote);
            parts.hal = Some(go2.hal);
        }
    }
    Ok(camera_fovy_deg)
}

/// One live runtime per instance; then remove what crashed runs left in shared memory.
fn claim_instance(instance: &str) -> Result<doggy_bus::instance_lock::InstanceLock> {
    doggy_bus::check_instance(instance)?;
    let lock = doggy_bus::instance_lock::InstanceLock::acquire(instance)?;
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

/// The run's parts that come from the options and the plan (the backend adds the robot's).
fn options_parts(
    opts: &StartOptions,
    schedule: &Schedule,
    policy_spec: Option<doggy_policy::PolicySpec>,
    commands: doggy_operator::CommandSchedule,
) -> RunParts {
    RunParts {
        policy_period_ns: schedule
            .task("policy")
            .map_or(doggy_pd::DEFAULT_POLICY_PERIOD_NS, |t| t.period_ns),
        policy_spec,
        commands: Some(commands),
        video: opts.record_video.clone(),
        record: opts.record.clone().map(|path| RecordPlan {
            to: doggy_record::Destination::File(path),
            backend: opts.backend.as_str(),
            truth: opts.backend == Backend::Mujoco,
            lockstep: opts.lockstep,
        }),
        live: opts.foxglove.map(|addr| RecordPlan {
            to: doggy_record::Destination::Live(addr),
            backend: opts.backend.as_str(),
            truth: opts.backend == Backend::Mujoco,
            lockstep: opts.lockstep,
        }),
        ..RunParts::default()
    }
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
    let mut parts = options_parts(opts, &schedule, policy_spec, commands);
    let summaries = doggy_observe::Summaries::default();
    let camera_fovy_deg = open_backend(opts, cfg, &schedule, &mut parts, &summaries)?;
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
            camera_fovy_deg,
            stop,
        )?),
        None => None,
    };
    let wiring = RunWiring::new(graph, window_ns, summaries);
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
    let rss = doggy_sched::memory::RssSampler::start(std::time::Duration::from_secs(1));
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
    let (stats, failure) = match result {
        Ok(stats) => (stats, None),
        Err(doggy_sched::RunError::Failed { failure, stats }) => (*stats, Some(failure)),
        Err(e) => return Err(e.into()),
    };
    drop(progress);
    Ok(collect(Finished {
        stats,
        failure,
        memory: rss.finish(),
        wiring,
        supervisor,
        operator_stopped: stop.is_raised(),
        schedule: full_schedule,
    }))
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
