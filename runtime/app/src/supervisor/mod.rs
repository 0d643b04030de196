//! Process isolation for `doggy-rt start --isolate`: the policy and perception tasks each run
//! in a child process (`doggy-rt task NAME`), spawned, watched and restarted from here.
//!
//! - Children are started before the in-process executor, and the run starts only once each
//!   has ticked (its first `TaskTiming` sample arrived) — a child that exits before that
//!   fails the start with its exit status.
//! - A child that exits later is logged with its status and restarted after a backoff
//!   (`[isolate] restart_backoff_ms`; each further exit sooner than [`STABLE_AFTER`] after a
//!   restart doubles it, up to `restart_backoff_max_ms`); every restart is logged and counted.
//! - Children die with the runtime: `PR_SET_PDEATHSIG(SIGKILL)`, set by the child itself first
//!   thing (then it checks that its parent is still the runtime, `--parent-pid`), tied to the
//!   supervisor thread that spawned them, which lives until they are stopped; and their own
//!   process group, so a terminal's Ctrl-C reaches only the runtime, which then stops them in
//!   order.
//! - A restart must not disturb the PD loop: the supervisor thread is confined to the
//!   isolated tasks' cores, spawns with posix_spawn (no fork of this mlock'ed process), and
//!   the child pins itself to its slot's core before any start-up work and locks its memory
//!   on fault rather than all at once (`doggy-rt task`).
//! - On an operator stop the children are stopped first, lowest priority first (SIGTERM,
//!   SIGKILL after [`STOP_TIMEOUT`]), and only then the in-process tasks (PD last).
//! - A child that stops releasing ticks while its process lives (SIGSTOP, a deadlock, an
//!   endless loop) is frozen: no `TaskTiming` sample for `[isolate] frozen_after_ms` (or five
//!   periods, if longer) → logged, killed (SIGKILL) and restarted like a child that exited.
//! - Their timing comes from their `TaskTiming` telemetry, aggregated here over every
//!   incarnation (so a killed child's ticks still count, and the releases it missed while
//!   frozen, dead or restarting count as deadline misses); the scheduling policy and traces
//!   come from the stats file the last incarnation writes when it stops cleanly.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Child;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use doggy_bus::{Bus, Edge, Trace};
use doggy_contract::TaskTiming;
use doggy_sched::{StopFlag, TaskSpec, TaskStats};

use crate::config::IsolateConfig;
use crate::task::{confine_to, ChildStats};

mod aggregate;
mod launch;

use aggregate::Aggregate;
use launch::{describe, stop_child, Launcher};

/// A child that ran at least this long before exiting resets the backoff.
pub const STABLE_AFTER: Duration = Duration::from_secs(5);
/// How long a child gets to stop after SIGTERM before SIGKILL.
pub const STOP_TIMEOUT: Duration = Duration::from_secs(2);
/// How long the children get to start and tick once.
pub const READY_TIMEOUT: Duration = Duration::from_secs(30);
/// How often the supervisor looks at its children and drains telemetry.
const POLL: Duration = Duration::from_millis(5);
/// What a restarted child gets to load its model and tick once before it counts as frozen.
const STARTUP_GRACE: Duration = Duration::from_secs(10);

/// What `--isolate` needs besides the run's options.
#[derive(Debug, Clone)]
pub struct IsolateOptions {
    /// The `doggy-rt` executable the children run.
    pub exe: PathBuf,
    /// The runtime's `--config` file (the children read the same one).
    pub config: Option<PathBuf>,
    /// The runtime's `--policy` spec.
    pub policy: Option<PathBuf>,
}

/// What the runtime tells every child besides its config and policy: the run's seed and,
/// on the simulator, the camera's vertical field of view (for truth perception).
#[derive(Debug, Clone, Copy)]
pub struct ChildArgs {
    /// The run's `--seed`.
    pub seed: u64,
    /// The simulated camera's vertical field of view, degrees.
    pub camera_fovy_deg: Option<f64>,
}

/// What the supervisor measured, for the report.
#[derive(Debug, Clone, Default)]
pub struct IsolationReport {
    /// Timing of each isolated task over all its incarnations.
    pub tasks: Vec<TaskStats>,
    /// Restarts per isolated task.
    pub restarts: BTreeMap<String, u64>,
    /// Publisher traces of each task's last incarnation (when it stopped cleanly).
    pub traces: Vec<(String, Trace)>,
    /// Bus receive latencies measured in each task's last incarnation.
    pub latencies: Vec<doggy_bus::latency::Latency>,
}

/// One supervised child.
struct Slot {
    spec: TaskSpec,
    child: Option<Child>,
    started: Instant,
    restart_at: Option<Instant>,
    backoff: Duration,
    restarts: u64,
    ready: bool,
    agg: Aggregate,
    /// When its last `TaskTiming` sample arrived.
    last_seen: Instant,
    /// Killed for being frozen; waiting for the exit to be reaped.
    killed_frozen: bool,
}

struct Shared {
    /// Raised by [`Supervisor::finish`]: stop the children and end.
    finish: StopFlag,
    /// Set when a child could not start.
    failure: Mutex<Option<String>>,
    /// Names of the children that have ticked at least once.
    ready: Mutex<Vec<String>>,
}

/// Spawns the isolated tasks and keeps them running until [`Supervisor::finish`].
pub struct Supervisor {
    shared: Arc<Shared>,
    exec_stop: StopFlag,
    expected: usize,
    thread: Option<JoinHandle<IsolationReport>>,
}

impl Supervisor {
    /// Spawn one child per task in `tasks` (schedule specs of the isolated slots, each with
    /// the kind it runs), with what the parent knows that a child needs (`args`).
    /// `telemetry` is the run's telemetry edge (its graph sizing: the children open it so).
    /// `operator_stop` is the run's Ctrl-C/SIGTERM flag: when it is raised the children are
    /// stopped first and then [`Supervisor::exec_stop`] is raised for the in-process tasks.
    pub fn start(
        tasks: Vec<(TaskSpec, String)>,
        instance: &str,
        telemetry: Edge,
        iso: &IsolateOptions,
        args: ChildArgs,
        restart: &IsolateConfig,
        operator_stop: &StopFlag,
    ) -> Result<Self> {
        restart.validate()?;
        // In the user's private runtime directory, itself private: a child's stats file is
        // never written through a symlink another user planted.
        let stats_dir = doggy_bus::instance_lock::lock_dir()?.join(format!("{instance}.children"));
        doggy_bus::runtime_dir::private_dir(&stats_dir)?;
        let launcher = Launcher {
            exe: iso.exe.clone(),
            instance: instance.to_string(),
            config: iso.config.clone(),
            policy: iso.policy.clone(),
            args,
            kinds: tasks
                .iter()
                .map(|(t, kind)| (t.name.clone(), kind.clone()))
                .collect(),
            stats_dir,
        };
        let tasks: Vec<TaskSpec> = tasks.into_iter().map(|(t, _)| t).collect();
        for spec in &tasks {
            let _ = std::fs::remove_file(launcher.stats_file(&spec.name));
        }
        let shared = Arc::new(Shared {
            finish: StopFlag::new(),
            failure: Mutex::new(None),
            ready: Mutex::new(Vec::new()),
        });
        let exec_stop = StopFlag::new();
        let expected = tasks.len();
        let backoff = Duration::from_millis(restart.restart_backoff_ms);
        let backoff_max = Duration::from_millis(restart.restart_backoff_max_ms);
        let frozen_after = Duration::from_millis(restart.frozen_after_ms);
        // Lowest priority first: the order of spawning, and of stopping.
        let mut tasks = tasks;
        tasks.sort_by_key(|t| t.priority);
        let thread = {
            let shared = shared.clone();
            let exec_stop = exec_stop.clone();
            let operator_stop = operator_stop.clone();
            let instance = instance.to_string();
            std::thread::Builder::new()
                .name("doggy-supervisor".into())
                .spawn(move || {
                    supervise(
                        tasks,
                        &instance,
                        &telemetry,
                        launcher,
                        backoff,
                        backoff_max,
                        frozen_after,
                        shared,
                        operator_stop,
                        exec_stop,
                    )
                })
                .context("cannot spawn the supervisor thread")?
        };
        Ok(Self {
            shared,
            exec_stop,
            expected,
            thread: Some(thread),
        })
    }

    /// Wait until every child has ticked once, or fail with why one did not.
    pub fn wait_ready(&self, timeout: Duration) -> Result<()> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(why) = self
                .shared
                .failure
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone()
            {
                bail!("{why}");
            }
            let ready = self.shared.ready.lock().unwrap_or_else(|p| p.into_inner());
            // An operator stop during start-up: the children are already stopped and the
            // executor will see its stop flag raised at once.
            if ready.len() >= self.expected || self.exec_stop.is_raised() {
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!(
                    "isolated tasks did not start within {timeout:?} (ready: {})",
                    if ready.is_empty() {
                        "none".to_string()
                    } else {
                        ready.join(", ")
                    }
                );
            }
            drop(ready);
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The stop flag the in-process executor must run with: raised after the children
    /// stopped on an operator stop.
    pub fn exec_stop(&self) -> &StopFlag {
        &self.exec_stop
    }

    /// Stop the children (lowest priority first) and return what was measured.
    pub fn finish(mut self) -> IsolationReport {
        self.join()
    }

    fn join(&mut self) -> IsolationReport {
        self.shared.finish.raise();
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        if self.thread.is_some() {
            self.join();
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn supervise(
    tasks: Vec<TaskSpec>,
    instance: &str,
    telemetry_edge: &Edge,
    launcher: Launcher,
    backoff: Duration,
    backoff_max: Duration,
    frozen_after: Duration,
    shared: Arc<Shared>,
    operator_stop: StopFlag,
    exec_stop: StopFlag,
) -> IsolationReport {
    let fail = |why: String| {
        shared
            .failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get_or_insert(why);
    };
    // This thread spawns the children: keep it (and so their start-up) on their own cores.
    let mut cores: Vec<usize> = tasks.iter().map(|t| t.core).collect();
    cores.sort_unstable();
    cores.dedup();
    if !confine_to(&cores) {
        tracing::warn!("supervisor: could not confine itself to cores {cores:?}; restarts may run on the PD core");
    }
    // The bus lives on this thread (an iceoryx2 node belongs to the thread that made it).
    let bus = match Bus::open(instance) {
        Ok(b) => b,
        Err(e) => {
            fail(format!("supervisor: {e}"));
            return IsolationReport::default();
        }
    };
    let mut telemetry = match bus.subscriber_on::<TaskTiming>(telemetry_edge) {
        Ok(s) => s,
        Err(e) => {
            fail(format!("supervisor: {e}"));
            return IsolationReport::default();
        }
    };
    let now = Instant::now();
    let mut slots: Vec<Slot> = tasks
        .into_iter()
        .map(|spec| Slot {
            agg: Aggregate::new(&spec),
            spec,
            child: None,
            started: now,
            restart_at: Some(now),
            backoff,
            restarts: 0,
            ready: false,
            last_seen: now,
            killed_frozen: false,
        })
        .collect();
    let mut stopping = false;
    loop {
        let _ = telemetry.drain(|t| {
            if let Some(slot) = slots.iter_mut().find(|s| s.spec.name == t.name()) {
                slot.agg.add(t);
                slot.last_seen = Instant::now();
                if !slot.ready {
                    slot.ready = true;
                    shared
                        .ready
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .push(slot.spec.name.clone());
                }
            }
        });
        if shared.finish.is_raised() || operator_stop.is_raised() {
            if !stopping {
                stopping = true;
                for slot in &mut slots {
                    if let Some(child) = &mut slot.child {
                        stop_child(&slot.spec.name, child);
                    }
                    slot.child = None;
                }
                exec_stop.raise();
            }
            if shared.finish.is_raised() {
                break;
            }
            std::thread::sleep(POLL);
            continue;
        }
        for slot in &mut slots {
            let name = slot.spec.name.clone();
            if let Some(child) = &mut slot.child {
                let pid = child.id();
                let status = match child.try_wait() {
                    Ok(Some(status)) => status,
                    _ => {
                        let silent = slot.last_seen.elapsed();
                        let limit = frozen_after.max(Duration::from_nanos(slot.spec.period_ns * 5));
                        if slot.ready && !slot.killed_frozen && silent > limit {
                            tracing::warn!(
                                "isolated task `{name}` (pid {pid}) released no tick for {} ms (> {} ms) while its process lives (stopped, deadlocked or looping): killing it",
                                silent.as_millis(),
                                limit.as_millis()
                            );
                            // SAFETY: a signal to our own child, which has not been reaped
                            // (its pid is still ours).
                            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
                            slot.killed_frozen = true;
                        }
                        continue;
                    }
                };
                slot.child = None;
                slot.killed_frozen = false;
                if !slot.ready {
                    fail(format!(
                        "isolated task `{name}` (pid {pid}) {} before it ticked once (its error is above)",
                        describe(status)
                    ));
                    continue;
                }
                let lived = slot.started.elapsed();
                slot.backoff = if lived >= STABLE_AFTER {
                    backoff
                } else if slot.restarts == 0 {
                    slot.backoff
                } else {
                    slot.backoff.saturating_mul(2).min(backoff_max)
                };
                tracing::warn!(
                    "isolated task `{name}` (pid {pid}) {} after {:.2} s; restarting in {} ms",
                    describe(status),
                    lived.as_secs_f64(),
                    slot.backoff.as_millis()
                );
                slot.restart_at = Some(Instant::now() + slot.backoff);
            } else if let Some(at) = slot.restart_at {
                if Instant::now() < at {
                    continue;
                }
                slot.restart_at = None;
                match launcher.spawn(&name) {
                    Ok(child) => {
                        if slot.ready {
                            slot.restarts += 1;
                            tracing::warn!(
                                "isolated task `{name}` restarted (pid {}, restart {})",
                                child.id(),
                                slot.restarts
                            );
                        } else {
                            tracing::info!("isolated task `{name}` started (pid {})", child.id());
                        }
                        slot.started = Instant::now();
                        // A fresh incarnation gets the start-up allowance again.
                        slot.last_seen = Instant::now() + STARTUP_GRACE;
                        slot.child = Some(child);
                    }
                    Err(e) => {
                        if !slot.ready {
                            fail(format!(
                                "cannot start isolated task `{name}` ({}): {e}",
                                launcher.exe.display()
                            ));
                        } else {
                            tracing::warn!(
                                "cannot restart isolated task `{name}`: {e}; retrying in {} ms",
                                slot.backoff.as_millis()
                            );
                            slot.restart_at = Some(Instant::now() + slot.backoff);
                        }
                    }
                }
            }
        }
        std::thread::sleep(POLL);
    }
    // Samples the children published before they stopped.
    let _ = telemetry.drain(|t| {
        if let Some(slot) = slots.iter_mut().find(|s| s.spec.name == t.name()) {
            slot.agg.add(t);
        }
    });
    let mut report = IsolationReport::default();
    for slot in slots {
        let mut stats = slot.agg.stats;
        let file = launcher.stats_file(&slot.spec.name);
        if let Some(mut child) = std::fs::read_to_string(&file)
            .ok()
            .and_then(|text| serde_json::from_str::<ChildStats>(&text).ok())
        {
            report.latencies.extend(child.take_latencies());
            stats.sched_policy = child.sched_policy;
            stats.pinned = child.pinned;
            report.traces.extend(
                child
                    .traces
                    .into_iter()
                    .map(|(topic, sent, hash)| (topic, Trace { sent, hash })),
            );
        }
        let _ = std::fs::remove_file(&file);
        report
            .restarts
            .insert(slot.spec.name.clone(), slot.restarts);
        report.tasks.push(stats);
    }
    let _ = std::fs::remove_dir(&launcher.stats_dir);
    report
}
