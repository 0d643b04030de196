//! How the tasks of a run are wired: the kinds a slot can run (built-in, an extra task's,
//! a user's), the run's graph resolved from them, and the wrapper every task runs in
//! (ports from the graph, telemetry, traces, drift).

use std::sync::{Arc, Mutex};

use anyhow::{bail, Result};
use doggy_bus::{Bus, Ports, Publisher, TaskPorts, Trace, Traced};
use doggy_contract::{TaskTiming, MAX_TASK_NAME};
use doggy_graph::{Graph, TaskNode};
use doggy_sched::{Schedule, Task, TaskError, TaskFactory, TickContext, TickRecord};

use crate::config::RuntimeConfig;

/// Name of the MCAP recording task in the schedule (`start --record`).
pub const MCAP_TASK: &str = "mcap";

/// A task of a kind of the user's, as its builder returns it.
pub trait UserTask: Task + Traced {}
impl<T: Task + Traced> UserTask for T {}

/// Builds a task of a user's kind from its ports and its `[graph.tasks.X.params]`.
pub type KindBuilder =
    Arc<dyn Fn(&Ports, &toml::Table) -> Result<Box<dyn UserTask>, TaskError> + Send + Sync>;

/// A task kind of the user's: its declared ports and its builder.
#[derive(Clone)]
pub struct TaskKind {
    /// What it reads and writes.
    pub ports: TaskPorts,
    /// How to build it (on its own thread).
    pub build: KindBuilder,
}

/// The task kinds a run may use beyond the built-in slots (a user's estimator, a filter):
/// adding one is a crate, one [`TaskKinds::register`] line where the binary is made, and a
/// `[graph.tasks.X]` line in the config.
#[derive(Clone, Default)]
pub struct TaskKinds(std::collections::BTreeMap<String, TaskKind>);

impl std::fmt::Debug for TaskKinds {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.0.keys()).finish()
    }
}

impl TaskKinds {
    /// The kinds shipped with doggy-rt: the example `target_filter`.
    pub fn shipped() -> Self {
        let mut kinds = Self::default();
        kinds.register(
            doggy_target_filter::KIND,
            doggy_target_filter::TargetFilterTask::PORTS,
            |ports, params| {
                Ok(Box::new(doggy_target_filter::TargetFilterTask::new(
                    ports, params,
                )?))
            },
        );
        kinds
    }

    /// Add (or replace) kind `name`.
    pub fn register(
        &mut self,
        name: &str,
        ports: TaskPorts,
        build: impl Fn(&Ports, &toml::Table) -> Result<Box<dyn UserTask>, TaskError>
            + Send
            + Sync
            + 'static,
    ) {
        self.0.insert(
            name.to_string(),
            TaskKind {
                ports,
                build: Arc::new(build),
            },
        );
    }

    /// Kind `name`.
    pub fn get(&self, name: &str) -> Option<&TaskKind> {
        self.0.get(name)
    }

    /// Their names, for errors.
    pub fn names(&self) -> Vec<&str> {
        self.0.keys().map(String::as_str).collect()
    }
}

/// Where tasks hand their publishers' traces (topic, trace) when they finish.
pub type TraceSink = Arc<Mutex<Vec<(String, Trace)>>>;

/// What every task of a run is wired with: the run's graph (its ports) and where it hands
/// its traces and drift when it finishes.
#[derive(Clone)]
pub struct RunWiring {
    /// The run's task graph.
    pub graph: Arc<Graph>,
    /// Traces of every publisher.
    pub traces: TraceSink,
    /// Release drift of every task.
    pub drift: DriftSink,
    /// Drift window, ns.
    pub drift_window_ns: u64,
}

/// Wraps a service: publishes its per-tick timing as telemetry and hands its publishers'
/// traces to the run when it finishes.
struct Wired<T: Task + Traced> {
    inner: T,
    telemetry: Publisher<TaskTiming>,
    timing: TaskTiming,
    sink: TraceSink,
    drift: crate::soak::DriftProbe,
    drift_sink: DriftSink,
}

/// Where tasks hand their release-schedule drift (task, summary) when they finish.
pub type DriftSink = Arc<Mutex<Vec<(String, crate::soak::DriftSummary)>>>;

impl<T: Task + Traced> Wired<T> {
    fn new(name: &str, instance: &str, inner: T, wiring: RunWiring) -> Result<Self, TaskError> {
        let telemetry = Bus::open(instance)?
            .publisher_on(&wiring.graph.bus_edge(doggy_contract::topic::TELEMETRY))?;
        let mut timing = TaskTiming::default();
        let n = name.len().min(MAX_TASK_NAME);
        timing.name[..n].copy_from_slice(&name.as_bytes()[..n]);
        Ok(Self {
            inner,
            telemetry,
            timing,
            sink: wiring.traces,
            drift: crate::soak::DriftProbe::new(name, wiring.drift_window_ns),
            drift_sink: wiring.drift,
        })
    }
}

impl<T: Task + Traced> Task for Wired<T> {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        self.inner.tick(ctx)
    }

    fn run_failing(&mut self) {
        self.inner.run_failing();
    }

    fn observe(&mut self, r: &TickRecord) {
        self.inner.observe(r);
        let t = &mut self.timing;
        t.tick = r.tick;
        t.release_ns = r.release_ns;
        t.start_ns = r.start_ns;
        t.end_ns = r.end_ns;
        t.exec_ns = r.exec_ns;
        t.deadline_misses = r.deadline_misses;
        t.skipped_releases = r.skipped_releases;
        self.drift.observe(r);
        crate::progress::observe(&self.timing.name, r.release_ns);
        // Telemetry is best effort: a full buffer never stops a control task.
        let _ = self.telemetry.publish(&self.timing);
    }

    fn finish(&mut self) -> Result<(), TaskError> {
        self.inner.finish()?;
        self.sink
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .extend(self.inner.traces());
        self.drift_sink
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(self.drift.summary());
        Ok(())
    }
}

/// Task `name`'s factory: on its thread, its ports as the run's graph wired them, the task
/// `build` makes of them, wrapped with telemetry, trace and drift collection.
pub(crate) fn wired<T: Task + Traced + 'static>(
    name: &str,
    instance: String,
    wiring: &RunWiring,
    build: impl FnOnce(&Ports) -> Result<T, TaskError> + Send + 'static,
) -> (String, TaskFactory) {
    let wiring = wiring.clone();
    let owned = name.to_string();
    let factory: TaskFactory = Box::new(move || {
        let name = owned.as_str();
        // The ports file this task's receive latencies under its name; so does the bus for
        // what the task opens itself (the PD loop's end-to-end probes).
        let ports = wiring.graph.ports(&instance, name)?;
        doggy_bus::latency::set_owner(name);
        let inner = build(&ports);
        doggy_bus::latency::set_owner("");
        let task = Box::new(Wired::new(name, &instance, inner?, wiring)?) as Box<dyn Task>;
        Ok(crate::fault_inject::wrap(name, task))
    });
    (name.to_string(), factory)
}

/// A task of the caller's for [`start_with`], wired like the runtime's own (ports from the
/// graph, telemetry, traces, drift) once the run's wiring exists. Build it
/// with [`wired_factory`]; its schedule slot must be enabled and its kind's ports given.
pub struct ExtraTask {
    /// Schedule slot.
    pub name: &'static str,
    /// Its kind's name and ports, for the graph.
    pub kind: (&'static str, TaskPorts),
    pub(crate) build: BuildExtra,
}

/// How an [`ExtraTask`] makes its factory once the run's wiring exists.
type BuildExtra = Box<dyn FnOnce(&RunWiring) -> (String, TaskFactory) + Send>;

/// An [`ExtraTask`] in slot `name`, of a kind with `ports`, built on the run's thread by
/// `build`.
pub fn wired_factory<T: Task + Traced + 'static>(
    name: &'static str,
    kind: (&'static str, TaskPorts),
    instance: String,
    build: impl FnOnce(&Ports) -> Result<T, TaskError> + Send + 'static,
) -> ExtraTask {
    ExtraTask {
        name,
        kind,
        build: Box::new(move |wiring| wired(name, instance, wiring, build)),
    }
}

/// The kind that runs in built-in slot `slot` of a run (`--policy`, `--perception` and the
/// backend choose some), with its ports; `None` for a slot of the user's own.
fn builtin_kind(
    slot: &str,
    learned_policy: bool,
    truth_perception: bool,
) -> Option<(&'static str, TaskPorts)> {
    Some(match slot {
        "pd" => ("pd", doggy_pd::PdTask::PORTS),
        "policy" if learned_policy => ("learned_policy", doggy_policy::PolicyTask::PORTS),
        "policy" => ("stand", doggy_stand::StandTask::PORTS),
        "perception" if truth_perception => (
            "truth_perception",
            doggy_truth_perception::TruthPerceptionTask::PORTS,
        ),
        "perception" => ("hsv_detector", doggy_perception::PerceptionTask::PORTS),
        "camera" => ("camera", doggy_camera::CameraTask::PORTS),
        "command" => ("command_schedule", doggy_operator::CommandTask::PORTS),
        "monitor" => ("monitor", crate::monitor::MonitorTask::PORTS),
        "recorder" => ("video", crate::recorder::RecorderTask::PORTS),
        "remote" => ("go2_remote", crate::go2_sim::RemoteCommandTask::PORTS),
        MCAP_TASK => ("mcap", doggy_record::RecordTask::PORTS),
        _ => return None,
    })
}

/// The graph of a run with `schedule`: each slot's kind (built-in, an extra task's, or the
/// `[graph.tasks.X] kind` of the user's) wired as `config.graph` says.
pub fn resolve_graph(
    config: &RuntimeConfig,
    schedule: &Schedule,
    kinds: &TaskKinds,
    extra: &[(&'static str, (&'static str, TaskPorts))],
    learned_policy: bool,
    truth_perception: bool,
) -> Result<Graph> {
    let mut nodes = Vec::new();
    for spec in schedule.tasks() {
        let slot = spec.name.as_str();
        let asked = config.graph.tasks.get(slot).and_then(|w| w.kind.as_deref());
        let builtin = builtin_kind(slot, learned_policy, truth_perception)
            .or_else(|| extra.iter().find(|(n, _)| *n == slot).map(|(_, k)| *k));
        let (kind, ports) = match (builtin, asked) {
            (Some((kind, ports)), None) => (kind.to_string(), ports),
            (Some((kind, ports)), Some(asked)) if asked == kind => (kind.to_string(), ports),
            (Some((kind, _)), Some(asked)) => bail!(
                "[graph.tasks.{slot}] kind = \"{asked}\": the {slot} slot runs `{kind}` in this run (its kind follows --policy, --perception and the backend); give your task a slot of its own"
            ),
            (None, Some(asked)) => match kinds.get(asked) {
                Some(k) => (asked.to_string(), k.ports),
                None => bail!(
                    "[graph.tasks.{slot}] kind = \"{asked}\" is not a task kind of this build (kinds of your own: {})",
                    kinds.names().join(", ")
                ),
            },
            (None, None) => bail!(
                "[schedule.{slot}] has no task kind: add [graph.tasks.{slot}] kind = \"...\""
            ),
        };
        nodes.push(TaskNode::new(slot, &kind, ports));
    }
    // A section for a built-in slot this run does not use (`camera` with --no-camera,
    // `command` without commands) is not a typo.
    let mut graph = config.graph.clone();
    graph.tasks.retain(|name, _| {
        schedule.task(name).is_some() || !crate::config::KNOWN_TASKS.contains(&name.as_str())
    });
    Ok(Graph::resolve(&graph, &nodes)?)
}

/// The wiring of the one task of `slot` (an isolated child's process): the same ports the
/// parent's [`resolve_graph`] gives it, without the whole graph's checks (the parent made
/// them).
pub fn resolve_task_graph(
    config: &RuntimeConfig,
    slot: &Schedule,
    learned_policy: bool,
) -> Result<Graph> {
    let nodes: Vec<TaskNode> = slot
        .tasks()
        .iter()
        .filter_map(|spec| {
            builtin_kind(&spec.name, learned_policy, false)
                .map(|(kind, ports)| TaskNode::new(&spec.name, kind, ports))
        })
        .collect();
    Ok(Graph::resolve_part(&config.graph, &nodes)?)
}
