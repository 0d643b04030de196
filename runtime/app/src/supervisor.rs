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
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use doggy_bus::{Bus, Edge, Trace};
use doggy_contract::TaskTiming;
use doggy_sched::{StopFlag, TaskSpec, TaskStats};

use crate::config::IsolateConfig;
use crate::task::{confine_to, ChildStats};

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

/// Per-task timing rebuilt from `TaskTiming` samples across incarnations.
struct Aggregate {
    stats: TaskStats,
    last_tick: Option<u64>,
    prev_start: Option<u64>,
    base_misses: u64,
    base_skipped: u64,
    cur_misses: u64,
    cur_skipped: u64,
}

impl Aggregate {
    fn new(spec: &TaskSpec) -> Self {
        let mut stats = TaskStats::new(&spec.name, spec.period_ns, spec.core);
        stats.sched_policy = "unknown (isolated; no clean exit)".to_string();
        Self {
            stats,
            last_tick: None,
            prev_start: None,
            base_misses: 0,
            base_skipped: 0,
            cur_misses: 0,
            cur_skipped: 0,
        }
    }

    fn add(&mut self, t: &TaskTiming) {
        // A tick number that does not grow starts a new incarnation: its counters restart,
        // and every release between the last tick of the old one and the first of the new
        // one (releases are on CLOCK_MONOTONIC in every process) was missed.
        if self.last_tick.is_some_and(|last| t.tick <= last) {
            let gap = t.release_ns.saturating_sub(self.stats.last_release_ns);
            let missed = (gap / self.stats.period_ns.max(1)).saturating_sub(1);
            self.base_misses += self.cur_misses + missed;
            self.base_skipped += self.cur_skipped;
            self.prev_start = None;
        }
        self.last_tick = Some(t.tick);
        self.cur_misses = t.deadline_misses;
        self.cur_skipped = t.skipped_releases;
        let s = &mut self.stats;
        if s.ticks == 0 {
            s.first_release_ns = t.release_ns;
        }
        s.ticks += 1;
        s.last_release_ns = t.release_ns;
        s.deadline_misses = self.base_misses + self.cur_misses;
        s.skipped_releases = self.base_skipped + self.cur_skipped;
        s.wakeup_latency
            .saturating_record(t.start_ns.saturating_sub(t.release_ns));
        s.exec_time.saturating_record(t.exec_ns);
        if let Some(p) = self.prev_start {
            s.period_jitter
                .saturating_record(t.start_ns.saturating_sub(p).abs_diff(s.period_ns));
        }
        self.prev_start = Some(t.start_ns);
    }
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

fn describe(status: ExitStatus) -> String {
    if let Some(sig) = status.signal() {
        let name = match sig {
            libc::SIGKILL => " (SIGKILL)",
            libc::SIGTERM => " (SIGTERM)",
            libc::SIGSEGV => " (SIGSEGV)",
            libc::SIGABRT => " (SIGABRT)",
            libc::SIGINT => " (SIGINT)",
            _ => "",
        };
        format!("killed by signal {sig}{name}")
    } else {
        match status.code() {
            Some(0) => "exited cleanly (status 0)".to_string(),
            Some(c) => format!("exited with status {c}"),
            None => format!("ended ({status})"),
        }
    }
}

struct Launcher {
    exe: PathBuf,
    instance: String,
    config: Option<PathBuf>,
    policy: Option<PathBuf>,
    args: ChildArgs,
    /// Each isolated slot's kind, as the parent's graph resolved it.
    kinds: std::collections::BTreeMap<String, String>,
    stats_dir: PathBuf,
}

impl Launcher {
    fn stats_file(&self, name: &str) -> PathBuf {
        self.stats_dir.join(format!("{name}.json"))
    }

    fn spawn(&self, name: &str) -> std::io::Result<Child> {
        let mut cmd = Command::new(&self.exe);
        cmd.arg("task")
            .arg(name)
            .arg("--instance")
            .arg(&self.instance)
            .arg("--seed")
            .arg(self.args.seed.to_string())
            .arg("--stats")
            .arg(self.stats_file(name));
        if let Some(kind) = self.kinds.get(name) {
            cmd.arg("--kind").arg(kind);
        }
        if let Some(fovy) = self.args.camera_fovy_deg {
            cmd.arg("--camera-fovy").arg(fovy.to_string());
        }
        if let Some(c) = &self.config {
            cmd.arg("--config").arg(c);
        }
        if let Some(p) = &self.policy {
            cmd.arg("--policy").arg(p);
        }
        // The child ties its life to ours itself (PR_SET_PDEATHSIG, then a check that we are
        // still its parent): no `pre_exec` hook, so std spawns with posix_spawn (vfork, shared
        // page tables) instead of fork. A fork would copy the page tables of this whole
        // mlock'ed process under its mm lock and leave every page copy-on-write, and the PD
        // thread's next writes would fault: a restart the PD loop can feel.
        // SAFETY: getpid has no preconditions.
        let parent = unsafe { libc::getpid() };
        cmd.arg("--parent-pid").arg(parent.to_string());
        cmd.stdin(Stdio::null()).process_group(0);
        cmd.spawn()
    }
}

fn stop_child(name: &str, child: &mut Child) {
    let pid = child.id() as libc::pid_t;
    if let Ok(Some(_)) = child.try_wait() {
        return;
    }
    // SAFETY: signalling our own child, which has not been reaped (try_wait said so).
    unsafe { libc::kill(pid, libc::SIGTERM) };
    let deadline = Instant::now() + STOP_TIMEOUT;
    while Instant::now() < deadline {
        if let Ok(Some(status)) = child.try_wait() {
            tracing::info!(
                "isolated task `{name}` (pid {pid}) stopped: {}",
                describe(status)
            );
            return;
        }
        std::thread::sleep(POLL);
    }
    tracing::warn!(
        "isolated task `{name}` (pid {pid}) did not stop within {STOP_TIMEOUT:?} of SIGTERM: killing it"
    );
    let _ = child.kill();
    let _ = child.wait();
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
        let stats_dir = crate::instance_lock::lock_dir()?.join(format!("{instance}.children"));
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

#[cfg(test)]
mod tests {
    use super::*;

    fn timing(tick: u64, release: u64, start: u64, misses: u64, skipped: u64) -> TaskTiming {
        let mut t = TaskTiming::default();
        t.tick = tick;
        t.release_ns = release;
        t.start_ns = start;
        t.end_ns = start + 1000;
        t.exec_ns = 1000;
        t.deadline_misses = misses;
        t.skipped_releases = skipped;
        t
    }

    #[test]
    fn telemetry_of_several_incarnations_adds_up() {
        let spec = TaskSpec::new("perception", 50.0);
        let mut agg = Aggregate::new(&spec);
        let p = 20_000_000;
        // First incarnation: 3 ticks, one skipped release at the end.
        agg.add(&timing(0, 0, 10, 0, 0));
        agg.add(&timing(1, p, p + 10, 0, 0));
        agg.add(&timing(2, 2 * p, 2 * p + 10, 2, 1));
        // Killed; the new one counts from tick 0 with its own counters.
        agg.add(&timing(0, 10 * p, 10 * p + 30, 0, 0));
        agg.add(&timing(1, 11 * p, 11 * p + 30, 1, 0));
        let s = &agg.stats;
        assert_eq!(s.ticks, 5);
        // 2 + 1 of the incarnations' own, and the 7 releases (3p … 9p) nobody ran while the
        // task was dead: a killed or frozen task does not read "0 misses".
        assert_eq!(s.deadline_misses, 2 + 1 + 7);
        assert_eq!(s.skipped_releases, 1);
        assert_eq!(s.first_release_ns, 0);
        assert_eq!(s.last_release_ns, 11 * p);
        // Jitter only within an incarnation: 3 samples, all 0 (no 8-period gap).
        assert_eq!(s.period_jitter.len(), 3);
        assert_eq!(s.period_jitter.max(), 0);
        assert_eq!(s.wakeup_latency.max(), 30);
    }

    #[test]
    fn exit_statuses_are_described_with_the_signal() {
        assert_eq!(
            describe(ExitStatus::from_raw(9)),
            "killed by signal 9 (SIGKILL)"
        );
        assert_eq!(
            describe(ExitStatus::from_raw(1 << 8)),
            "exited with status 1"
        );
    }
}
