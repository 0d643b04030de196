//! `doggy-rt task NAME` (hidden): one schedule slot in a process of its own, for
//! `doggy-rt start --isolate`.
//!
//! The child builds the same task the in-process runtime would (same config, same spec, same
//! `Wired` telemetry) and runs it with the real-time executor on the instance's iceoryx2
//! services. It runs until SIGTERM/SIGINT, then writes what only it knows (the scheduling
//! policy it got, its publishers' traces) to `--stats FILE` for the parent's report. It sets
//! `PR_SET_PDEATHSIG` itself first thing (`--parent-pid`), so it dies with the runtime.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use doggy_policy::PolicySpec;
use doggy_sched::{RunLimit, Schedule, StopFlag};
use serde::{Deserialize, Serialize};

use crate::config::RuntimeConfig;
use crate::kinds::{Registry, RunParts};
use crate::wiring::RunWiring;

/// Tasks that can run in a process of their own.
pub const ISOLATABLE: [&str; 2] = ["policy", "perception"];

/// What a child reports when it ends cleanly.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ChildStats {
    /// Scheduling policy the child's task thread obtained.
    pub sched_policy: String,
    /// Whether its pin succeeded.
    pub pinned: bool,
    /// (topic, samples sent, hash) of its publishers, this incarnation only.
    pub traces: Vec<(String, u64, u64)>,
    /// Its bus receivers' send → receive latencies and refusals, this incarnation only: the
    /// parent's report shows the hops into the child.
    #[serde(default)]
    pub latencies: Vec<ChildLatency>,
}

/// One receiver's [`doggy_bus::latency::Latency`], as a child writes it.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ChildLatency {
    /// Service name.
    pub service: String,
    /// Receiving task.
    pub owner: String,
    /// The histogram, HdrHistogram V2 bytes.
    pub histogram: Vec<u8>,
    /// Samples the receiver's check refused.
    pub refused: u64,
}

impl ChildStats {
    /// The latencies as the bus collects them in-process.
    pub fn take_latencies(&mut self) -> Vec<doggy_bus::latency::Latency> {
        let mut reader = hdrhistogram::serialization::Deserializer::new();
        std::mem::take(&mut self.latencies)
            .into_iter()
            .filter_map(|l| {
                let histogram = reader.deserialize(&mut l.histogram.as_slice()).ok()?;
                Some(doggy_bus::latency::Latency {
                    service: l.service,
                    owner: l.owner,
                    histogram,
                    refused: l.refused,
                })
            })
            .collect()
    }
}

/// Serialize `latencies` for [`ChildStats::latencies`].
fn serialize_latencies(latencies: Vec<doggy_bus::latency::Latency>) -> Result<Vec<ChildLatency>> {
    use hdrhistogram::serialization::Serializer;
    let mut writer = hdrhistogram::serialization::V2Serializer::new();
    latencies
        .into_iter()
        .map(|l| {
            let mut bytes = Vec::new();
            writer
                .serialize(&l.histogram, &mut bytes)
                .map_err(|e| anyhow::anyhow!("latency histogram of {}: {e:?}", l.service))?;
            Ok(ChildLatency {
                service: l.service,
                owner: l.owner,
                histogram: bytes,
                refused: l.refused,
            })
        })
        .collect()
}

/// Everything `doggy-rt task` needs.
#[derive(Debug, Clone)]
pub struct TaskOptions {
    /// `policy` or `perception`.
    pub name: String,
    /// The kind the slot runs (the parent's graph says which); empty: the configuration's.
    pub kind: String,
    /// Runtime instance.
    pub instance: String,
    /// The runtime's `--config` file, if any.
    pub config: Option<PathBuf>,
    /// The runtime's `--policy` spec, if any.
    pub policy: Option<PathBuf>,
    /// The runtime's `--seed`.
    pub seed: u64,
    /// The simulated camera's vertical field of view, degrees (truth perception).
    pub camera_fovy_deg: Option<f64>,
    /// Where to write [`ChildStats`] at the end.
    pub stats: Option<PathBuf>,
    /// The runtime that spawned this child: die with it (`PR_SET_PDEATHSIG`), and refuse to
    /// start if it is already gone.
    pub parent_pid: Option<i32>,
}

/// Die with the process that spawned us (SIGKILL when its spawning thread ends); fail if
/// `parent` is no longer our parent (it died before we could ask).
fn die_with(parent: i32) -> Result<()> {
    // SAFETY: prctl with PR_SET_PDEATHSIG takes a signal number; getppid has no preconditions.
    unsafe {
        if libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0,
            0,
            0,
        ) != 0
        {
            bail!(
                "cannot tie this task to its runtime (PR_SET_PDEATHSIG): {}",
                std::io::Error::last_os_error()
            );
        }
        if libc::getppid() != parent {
            bail!("the runtime (pid {parent}) that started this task is gone");
        }
    }
    Ok(())
}

/// What a child runs: its configuration (with the slot's kind), the single-slot schedule,
/// the policy spec and the slot's graph. The parent checks the same before it spawns
/// anything, so a bad config fails once, in the parent.
pub fn child_schedule(
    opts: &TaskOptions,
) -> Result<(
    RuntimeConfig,
    Schedule,
    Option<doggy_policy::PolicySpec>,
    doggy_graph::Graph,
)> {
    let name = opts.name.as_str();
    if !ISOLATABLE.contains(&name) {
        bail!(
            "task `{name}` cannot run in its own process (isolatable: {})",
            ISOLATABLE.join(", ")
        );
    }
    let (mut cfg, source) = match &opts.config {
        Some(path) => (RuntimeConfig::load(path)?, path.display().to_string()),
        None => (
            RuntimeConfig::default_config(),
            "<built-in default>".to_string(),
        ),
    };
    let spec = match &opts.policy {
        Some(path) => Some(crate::run::load_policy(path, &mut cfg)?),
        None => None,
    };
    if !opts.kind.is_empty() {
        cfg.graph.tasks.entry(name.to_string()).or_default().kind = Some(opts.kind.clone());
    }
    let full = Schedule::from_configs(cfg.schedule.iter().map(|(k, v)| (k.as_str(), v)))
        .with_context(|| format!("schedule in {source}"))?;
    let Some(slot) = full.task(name) else {
        bail!("task `{name}` is not enabled in the schedule of {source}");
    };
    let schedule = Schedule::new(vec![slot.clone()])?;
    let graph = crate::wiring::resolve_task_graph(&cfg, &schedule, &Registry::builtin())
        .with_context(|| format!("graph in {source}"))?;
    Ok((cfg, schedule, spec, graph))
}

/// What a child has of the run's resources: the policy spec and, on the simulator, the
/// camera's field of view. Never the robot.
fn child_parts(opts: &TaskOptions, cfg: &RuntimeConfig, spec: Option<PolicySpec>) -> RunParts {
    RunParts {
        policy_spec: spec,
        camera_fov: opts
            .camera_fovy_deg
            .map(|fovy| crate::run::camera_fov(fovy, cfg)),
        ..RunParts::default()
    }
}

/// Run one isolated task until `stop` is raised (the binary raises it on SIGTERM/SIGINT).
pub fn run_task(opts: &TaskOptions, stop: &StopFlag) -> Result<()> {
    if let Some(parent) = opts.parent_pid {
        die_with(parent)?;
    }
    let (cfg, schedule, spec, graph) = child_schedule(opts)?;
    // Before any start-up work (model load and optimisation, page locking): onto the slot's
    // core, off the PD loop's.
    if let Some(slot) = schedule.tasks().first() {
        confine_to(&[slot.core]);
    }
    // The whole run's graph (this child's ports are wired as the parent's are); drift
    // windows of a minute, as a soak run of the runtime uses (see `doggy_sched::drift`).
    let wiring = RunWiring::new(graph, 60_000_000_000, Default::default());
    let mut parts = child_parts(opts, &cfg, spec);
    let factories = crate::wiring::factories(
        &Registry::builtin(),
        &cfg,
        &schedule,
        opts.seed,
        &opts.instance,
        &wiring,
        &mut parts,
    )?;
    // Pages are locked as they are touched, not all at once: this process may start while the
    // PD loop runs (a restart).
    let stats = doggy_sched::realtime::run_with(
        &schedule,
        factories,
        RunLimit::until_stopped(),
        stop,
        doggy_sched::realtime::LockMemory::OnFault,
    )
    .with_context(|| format!("isolated task `{}`", opts.name))?;
    if let Some(path) = &opts.stats {
        let task = stats.tasks.first();
        let out = ChildStats {
            sched_policy: task.map(|t| t.sched_policy.clone()).unwrap_or_default(),
            pinned: task.is_some_and(|t| t.pinned),
            traces: wiring
                .summaries
                .take::<Vec<(String, doggy_bus::Trace)>>(crate::wiring::TRACES)
                .unwrap_or_default()
                .iter()
                .map(|(topic, t)| (topic.clone(), t.sent, t.hash))
                .collect(),
            // The task and its subscribers are dropped: their recorders are collected.
            latencies: serialize_latencies(wiring.latencies.take())?,
        };
        use std::io::Write;
        doggy_bus::runtime_dir::open_private_file(path, true)?
            .write_all(serde_json::to_string(&out)?.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// Keep the calling thread (and what it spawns) off every core but `cores`: the
/// supervisor's own work, the spawn and the child's start-up then never run on the PD loop's
/// core. Returns false if the OS refused.
pub fn confine_to(cores: &[usize]) -> bool {
    if cores.is_empty() {
        return false;
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it for ids below
    // CPU_SETSIZE; sched_setaffinity(0, ..) affects the calling thread only.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cores {
            if c < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(c, &mut set);
            }
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}
