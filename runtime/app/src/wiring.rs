//! How the tasks of a run are wired: the run's graph resolved from each slot's kind (the
//! `[graph.tasks.<slot>] kind` of the configuration, looked up in the [`Registry`]), the
//! factories that build every task of the graph, and the wrapper every task runs in (ports
//! from the graph, telemetry, traces, drift, progress).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::{anyhow, Result};
use doggy_bus::{Bus, Ports, Publisher, Traced};
use doggy_contract::{TaskTiming, MAX_TASK_NAME};
use doggy_graph::{Graph, TaskNode};
use doggy_sched::{Schedule, Task, TaskError, TaskFactory, TickContext, TickRecord};

use crate::config::RuntimeConfig;
use crate::kinds::{BuildContext, Registry, RunParts};

/// A task as a kind's builder returns it.
pub trait UserTask: Task + Traced {}
impl<T: Task + Traced> UserTask for T {}

/// The kind slot `slot` runs (`[graph.tasks.<slot>] kind`; `default.toml` names one for
/// every slot it schedules, `--policy` and `--perception` overwrite theirs).
pub fn slot_kind<'a>(config: &'a RuntimeConfig, slot: &str) -> Result<&'a str> {
    config
        .graph
        .tasks
        .get(slot)
        .and_then(|w| w.kind.as_deref())
        .ok_or_else(|| {
            anyhow!("[schedule.{slot}] has no task kind: add [graph.tasks.{slot}] kind = \"...\"")
        })
}

/// The graph node of every slot of `schedule`, by its kind's declared ports.
fn nodes(config: &RuntimeConfig, schedule: &Schedule, kinds: &Registry) -> Result<Vec<TaskNode>> {
    schedule
        .tasks()
        .iter()
        .map(|spec| {
            let slot = spec.name.as_str();
            let kind = slot_kind(config, slot)?;
            let k = kinds.get(kind).ok_or_else(|| {
                anyhow!(
                    "[graph.tasks.{slot}] kind = \"{kind}\" is not a task kind of this build (kinds: {})",
                    kinds.names().join(", ")
                )
            })?;
            Ok(TaskNode::new(slot, kind, k.ports))
        })
        .collect()
}

/// The graph of a run with `schedule`: each slot's kind wired as `config.graph` says.
pub fn resolve_graph(
    config: &RuntimeConfig,
    schedule: &Schedule,
    kinds: &Registry,
) -> Result<Graph> {
    let nodes = nodes(config, schedule, kinds)?;
    // The section of a slot this run leaves out (`camera` with --no-camera, `command`
    // without commands, a disabled slot) is not a typo; one for a slot no schedule names is.
    let mut graph = config.graph.clone();
    graph
        .tasks
        .retain(|name, _| schedule.task(name).is_some() || !config.schedule.contains_key(name));
    Ok(Graph::resolve(&graph, &nodes)?)
}

/// The wiring of the one task of `slot` (an isolated child's process): the same ports the
/// parent's [`resolve_graph`] gives it, without the whole graph's checks (the parent made
/// them).
pub fn resolve_task_graph(
    config: &RuntimeConfig,
    slot: &Schedule,
    kinds: &Registry,
) -> Result<Graph> {
    Ok(Graph::resolve_part(
        &config.graph,
        &nodes(config, slot, kinds)?,
    )?)
}

/// The factory of every task of `wiring`'s graph that `schedule` runs, in graph order, each
/// built by its kind from `parts` (what the run has: the robot, the simulator's camera, …).
pub fn factories(
    kinds: &Registry,
    config: &RuntimeConfig,
    schedule: &Schedule,
    seed: u64,
    instance: &str,
    wiring: &RunWiring,
    parts: &mut RunParts,
) -> Result<Vec<(String, TaskFactory)>> {
    let mut out = Vec::new();
    for task in &wiring.graph.tasks {
        let Some(spec) = schedule.task(&task.name) else {
            continue;
        };
        let empty = toml::Table::new();
        let params = config
            .graph
            .tasks
            .get(&task.name)
            .map_or(&empty, |w| &w.params);
        let mut cx = BuildContext {
            slot: &task.name,
            core: spec.core,
            params,
            config,
            seed,
            graph: &wiring.graph,
            parts,
        };
        let job = kinds.job(&task.kind, &mut cx)?;
        out.push(wired(&task.name, instance.to_string(), wiring, job));
    }
    Ok(out)
}

/// Every publisher's trace (topic, trace) in the run's summaries.
pub const TRACES: &str = "traces";
/// Every task's release drift (task, summary) in the run's summaries.
pub const DRIFT: &str = "drift";

/// What every task of a run is wired with: the run's graph (its ports) and where it hands
/// what it measured when it finishes (the run's summaries: its own, its traces and drift).
#[derive(Clone)]
pub struct RunWiring {
    /// The run's task graph.
    pub graph: Arc<Graph>,
    /// The run's summaries: every task's report, its traces ([`TRACES`]) and drift
    /// ([`DRIFT`]).
    pub summaries: doggy_observe::Summaries,
    /// Drift window, ns.
    pub drift_window_ns: u64,
    /// Release time of the PD loop's newest tick plus one, ns (0: none yet): the run's
    /// progress, as [`crate::progress::Watcher`] shows it.
    pub pd_release: Arc<AtomicU64>,
    /// Send → receive latencies of every task's subscribers and probes, collected as the
    /// tasks end.
    pub latencies: doggy_bus::latency::Latencies,
}

impl RunWiring {
    /// The wiring of a run of `graph` with drift windows of `drift_window_ns`.
    pub fn new(graph: Graph, drift_window_ns: u64, summaries: doggy_observe::Summaries) -> Self {
        Self {
            graph: Arc::new(graph),
            summaries,
            drift_window_ns,
            pd_release: Arc::default(),
            latencies: Default::default(),
        }
    }
}

/// Wraps a service: publishes its per-tick timing as telemetry and hands its publishers'
/// traces to the run when it finishes.
struct Wired<T: Task + Traced> {
    inner: T,
    telemetry: Publisher<TaskTiming>,
    timing: TaskTiming,
    summaries: doggy_observe::Summaries,
    drift: doggy_sched::drift::DriftProbe,
    /// The run's progress clock, for the PD loop (the task that sets simulated time).
    progress: Option<Arc<AtomicU64>>,
}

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
            summaries: wiring.summaries,
            drift: doggy_sched::drift::DriftProbe::new(name, wiring.drift_window_ns),
            progress: (name == "pd").then_some(wiring.pd_release),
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
        if let Some(p) = &self.progress {
            // One relaxed store: no allocation, no lock.
            p.store(r.release_ns + 1, Ordering::Relaxed);
        }
        // Telemetry is best effort: a full buffer never stops a control task.
        let _ = self.telemetry.publish(&self.timing);
    }

    fn finish(&mut self) -> Result<(), TaskError> {
        self.inner.finish()?;
        // The one path of a task's results to the run: its report, traces and drift.
        self.inner.report(&self.summaries);
        self.summaries.extend(TRACES, self.inner.traces());
        self.summaries.extend(DRIFT, vec![self.drift.summary()]);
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
        let ports = wiring
            .graph
            .ports(&instance, name)?
            .with_latencies(wiring.latencies.clone());
        let inner = build(&ports)?;
        let task = Box::new(Wired::new(name, &instance, inner, wiring)?) as Box<dyn Task>;
        Ok(crate::fault_inject::wrap(name, task))
    });
    (name.to_string(), factory)
}
