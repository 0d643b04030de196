//! Fault injection on the MuJoCo backend: a broken or silent policy, a lost robot state, a
//! PD loop that overruns, camera targets that stop. The real PD task and supervisor run with
//! the MuJoCo HAL wrapped in a recording HAL that sees every state read and every command.
//! Each test asserts: no torque beyond the HAL's limit at any tick, damping (or hold) entered
//! at the stated tick, the PD deadline kept (real-time tests), the cause published and
//! summarised by the monitor (what `report.json` shows and the log prints).

// Per-joint arrays side by side: joint-indexed loops read like the equations.
#![allow(clippy::needless_range_loop)]

use std::ops::Range;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use doggy_bus::{Bus, Publisher, Subscriber, Trace, Traced};
use doggy_contract::{
    GroundTruth, JointTargets, LowState, SafetyCause, SafetyReset, SafetyStatus, Target,
    MODE_DAMPING, MODE_FOLLOWING, MODE_HOLDING, NUM_JOINTS,
};
use doggy_hal::{Actuation, Capabilities, Freshness, HalError, RobotHal};
use doggy_monitor::{MonitorReport, MonitorTask, SafetySummary};
use doggy_safety::{cos_tilt, SafetyConfig};
use doggy_sched::{
    lockstep, realtime, RunLimit, RunStats, Schedule, StopFlag, Task, TaskError, TaskFactory,
    TaskSpec, TickContext,
};

const PD_PERIOD_NS: u64 = 2_000_000;
const POLICY_PERIOD_NS: u64 = 20_000_000;
/// Policy releases are 0.5 ms after the PD's: targets published at policy tick `k` reach the
/// PD at its tick `10k + 1`.
fn first_pd_tick_after_policy_tick(k: u64) -> u64 {
    10 * k + 1
}

/// What the PD loop sent to the HAL in one tick, with the state it read.
#[derive(Debug, Clone, Copy)]
struct Rec {
    /// PD tick (= read_state calls so far).
    tick: u64,
    /// The state read, if the read succeeded.
    state: Option<LowState>,
    /// Torques applied, N·m (zeros for a set-point command).
    tau: [f32; NUM_JOINTS],
    /// `Some((kp, kd))` (max over joints) if PD set-points were sent instead of torques.
    setpoints: Option<(f32, f32)>,
    /// When the state was read (wall clock).
    at: Instant,
}

#[derive(Clone, Default)]
struct Faults {
    /// PD ticks whose state read fails.
    fail_reads: Option<Range<u64>>,
    /// PD ticks whose `advance` sleeps this long (real time only).
    slow_advance: Option<(Range<u64>, Duration)>,
}

struct RecordingHal {
    inner: Box<dyn RobotHal>,
    log: Arc<Mutex<Vec<Rec>>>,
    faults: Faults,
    tick: u64,
    current: Rec,
}

impl RecordingHal {
    fn new(faults: Faults, log: Arc<Mutex<Vec<Rec>>>) -> Self {
        let config = doggy_app::config::RuntimeConfig::default_config();
        let inner = doggy_mujoco::MujocoBackend::open(&config.mujoco, 1).unwrap();
        log.lock().unwrap().reserve(20_000);
        Self {
            inner: Box::new(inner),
            log,
            faults,
            tick: 0,
            current: Rec {
                tick: 0,
                state: None,
                tau: [0.0; NUM_JOINTS],
                setpoints: None,
                at: Instant::now(),
            },
        }
    }
}

impl RobotHal for RecordingHal {
    fn capabilities(&self) -> &Capabilities {
        self.inner.capabilities()
    }
    fn read_state(&mut self, state: &mut LowState) -> Result<Freshness, HalError> {
        self.current = Rec {
            tick: self.tick,
            state: None,
            tau: [0.0; NUM_JOINTS],
            setpoints: None,
            at: Instant::now(),
        };
        self.tick += 1;
        if self
            .faults
            .fail_reads
            .as_ref()
            .is_some_and(|r| r.contains(&self.current.tick))
        {
            return Err(HalError::StateUnavailable("injected: link down".into()));
        }
        let fresh = self.inner.read_state(state)?;
        self.current.state = Some(*state);
        Ok(fresh)
    }
    fn apply(&mut self, actuation: Actuation<'_>) -> Result<(), HalError> {
        match actuation {
            Actuation::Torque(t) => self.current.tau = *t,
            Actuation::PdSetpoints(t) => {
                let max = |v: &[f32; NUM_JOINTS]| v.iter().fold(f32::MIN, |a, b| a.max(*b));
                self.current.setpoints = Some((max(&t.kp), max(&t.kd)));
            }
        }
        self.log.lock().unwrap().push(self.current);
        self.inner.apply(actuation)
    }
    fn advance(&mut self, dt_ns: u64) -> Result<(), HalError> {
        if let Some((ticks, d)) = &self.faults.slow_advance {
            if ticks.contains(&self.current.tick) {
                std::thread::sleep(*d);
            }
        }
        self.inner.advance(dt_ns)
    }
    fn ground_truth(&self, truth: &mut GroundTruth) -> bool {
        self.inner.ground_truth(truth)
    }
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Misbehave {
    None,
    /// From the fault tick on, joint 0's target is NaN.
    NanAction,
    /// From the fault tick on, joint 1's target is 50 rad.
    FarOutside,
    /// From the fault tick on, nothing is published.
    Silent,
    /// At the fault tick, sleep this long inside the tick, then carry on.
    Block(Duration),
    /// From the fault tick on, nothing is published for this many policy ticks; then the
    /// stand pose again.
    Pause(u64),
}

/// A policy that holds the default stand pose (kp 35, kd 0.6) and misbehaves on cue.
struct TestPolicy {
    out: Publisher<JointTargets>,
    targets: JointTargets,
    misbehave: Misbehave,
    from_tick: u64,
}

impl TestPolicy {
    fn new(instance: &str, misbehave: Misbehave, from_tick: u64) -> Result<Self, TaskError> {
        let bus = Bus::open(instance)?;
        let mut targets = JointTargets::default();
        targets.q = doggy_control::stand::StandConfig::default().default_pose();
        targets.kp = [35.0; NUM_JOINTS];
        targets.kd = [0.6; NUM_JOINTS];
        Ok(Self {
            out: bus.publisher()?,
            targets,
            misbehave,
            from_tick,
        })
    }
}

impl Task for TestPolicy {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        let mut t = self.targets;
        if ctx.tick >= self.from_tick {
            match self.misbehave {
                Misbehave::None => {}
                Misbehave::NanAction => t.q[0] = f32::NAN,
                Misbehave::FarOutside => t.q[1] = 50.0,
                Misbehave::Silent => return Ok(()),
                Misbehave::Pause(n) if ctx.tick < self.from_tick + n => return Ok(()),
                Misbehave::Pause(_) => {}
                Misbehave::Block(d) => {
                    if ctx.tick == self.from_tick {
                        std::thread::sleep(d);
                    }
                }
            }
        }
        t.seq = ctx.tick + 1;
        t.stamp_ns = ctx.now_ns;
        Ok(self.out.publish(&t)?)
    }
}

/// Fake perception: a detected target every 33 ms until `stop_ns`, then nothing (the camera
/// stopped delivering frames).
struct FakePerception {
    out: Publisher<Target>,
    stop_ns: u64,
    seq: u64,
}

impl Task for FakePerception {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        if ctx.now_ns >= self.stop_ns {
            return Ok(());
        }
        self.seq += 1;
        let mut t = Target::default();
        t.seq = self.seq;
        t.frame_seq = self.seq;
        t.capture_ns = ctx.now_ns;
        t.publish_ns = ctx.now_ns;
        t.position = [0.5, 0.0, 0.2];
        t.confidence = 1.0;
        t.detected = 1;
        Ok(self.out.publish(&t)?)
    }
}

/// Everything the observer saw.
#[derive(Default, Clone)]
struct Seen {
    /// (PD tick, `LowState::damping`) for every state published.
    modes: Vec<(u64, u8)>,
    statuses: Vec<SafetyStatus>,
    targets: Vec<JointTargets>,
}

/// Drains LowState, SafetyStatus and JointTargets; publishes a SafetyReset at `reset_ns`.
struct Observer {
    states: Subscriber<LowState>,
    statuses: Subscriber<SafetyStatus>,
    targets: Subscriber<JointTargets>,
    reset_out: Publisher<SafetyReset>,
    reset_ns: Option<u64>,
    seen: Arc<Mutex<Seen>>,
}

impl Task for Observer {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        let mut seen = self.seen.lock().unwrap();
        while let Some(s) = self.states.receive()? {
            seen.modes.push((s.payload().tick, s.payload().damping));
        }
        while let Some(s) = self.statuses.receive()? {
            seen.statuses.push(*s.payload());
        }
        while let Some(s) = self.targets.receive()? {
            seen.targets.push(*s.payload());
        }
        if self.reset_ns.is_some_and(|t| ctx.now_ns >= t) {
            self.reset_ns = None;
            let mut r = SafetyReset::default();
            r.seq = 1;
            r.stamp_ns = ctx.now_ns;
            self.reset_out.publish(&r)?;
        }
        Ok(())
    }
    fn finish(&mut self) -> Result<(), TaskError> {
        self.tick(&TickContext::final_drain())
    }
}

/// Task wrapper so the scheduler can own tasks that are not `Traced`-aware.
struct Plain<T: Task>(T);
impl<T: Task> Task for Plain<T> {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        self.0.tick(ctx)
    }
    fn observe(&mut self, r: &doggy_sched::TickRecord) {
        self.0.observe(r)
    }
    fn finish(&mut self) -> Result<(), TaskError> {
        self.0.finish()
    }
}
impl<T: Task> Traced for Plain<T> {
    fn traces(&self) -> Vec<(String, Trace)> {
        Vec::new()
    }
}

/// A task that hands its report to `out` when it finishes, as the runtime's wrapper does.
struct Reporting<T: Task>(T, doggy_observe::Summaries);
impl<T: Task> Task for Reporting<T> {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        self.0.tick(ctx)
    }
    fn finish(&mut self) -> Result<(), TaskError> {
        self.0.finish()?;
        self.0.report(&self.1);
        Ok(())
    }
}

fn factory<T: Task + 'static>(
    name: &str,
    build: impl FnOnce() -> Result<T, TaskError> + Send + 'static,
) -> (String, TaskFactory) {
    (
        name.to_string(),
        Box::new(move || Ok(Box::new(Plain(build()?)) as Box<dyn Task>)),
    )
}

/// A scenario to run.
struct Scenario {
    tag: &'static str,
    realtime: bool,
    duration_s: f64,
    misbehave: Misbehave,
    fault_policy_tick: u64,
    faults: Faults,
    reset_at_s: Option<f64>,
    /// Use the learned GRU policy and a fake perception stopping at this time instead.
    learned_with_targets_until_s: Option<f64>,
}

impl Scenario {
    fn new(tag: &'static str) -> Self {
        Self {
            tag,
            realtime: false,
            duration_s: 3.0,
            misbehave: Misbehave::None,
            fault_policy_tick: u64::MAX,
            faults: Faults::default(),
            reset_at_s: None,
            learned_with_targets_until_s: None,
        }
    }
}

struct Outcome {
    log: Vec<Rec>,
    seen: Seen,
    safety: SafetySummary,
    stats: RunStats,
    caps: Capabilities,
}

impl Outcome {
    /// The torque limit held at every tick, whatever was commanded.
    fn assert_torque_within_limits(&self) {
        assert!(!self.log.is_empty());
        for r in &self.log {
            for i in 0..NUM_JOINTS {
                assert!(
                    r.tau[i].is_finite() && r.tau[i].abs() <= self.caps.torque_limit[i],
                    "tick {}: joint {i} got {} N·m (limit {})",
                    r.tick,
                    r.tau[i],
                    self.caps.torque_limit[i]
                );
            }
            if let Some((kp, kd)) = r.setpoints {
                assert_eq!(kp, 0.0, "tick {}: set-points must only damp", r.tick);
                assert!(kd <= 0.5 + 1e-6);
            }
        }
    }

    fn mode_at(&self, tick: u64) -> u8 {
        self.seen
            .modes
            .iter()
            .find(|(t, _)| *t == tick)
            .unwrap_or_else(|| panic!("no state published at PD tick {tick}"))
            .1
    }

    fn first_tick_in_mode(&self, mode: u8, after: u64) -> Option<u64> {
        self.seen
            .modes
            .iter()
            .find(|(t, m)| *t > after && *m == mode)
            .map(|(t, _)| *t)
    }

    /// The only latched trip and its status message.
    fn single_trip(&self, cause: SafetyCause) -> SafetyStatus {
        let latched: Vec<_> = self
            .seen
            .statuses
            .iter()
            .filter(|s| s.latched != 0)
            .collect();
        assert!(!latched.is_empty(), "no trip published");
        let s = *latched[0];
        assert_eq!(s.cause(), cause, "{s:?}");
        assert!(
            latched.iter().all(|l| l.trip_tick == s.trip_tick),
            "{:#?}",
            self.seen.statuses
        );
        // The monitor (binary edge: log line, report.json) saw the same trip.
        assert_eq!(self.safety.trips.len(), 1, "{:?}", self.safety);
        assert_eq!(self.safety.trips[0].cause, cause.as_str());
        assert_eq!(self.safety.trips[0].tick, s.trip_tick);
        s
    }

    /// Did the PD loop only damp in this record (τ = clamp(−0.5·q̇))?
    fn damped(&self, r: &Rec) -> bool {
        r.state.is_some_and(|s| {
            (0..NUM_JOINTS).all(|i| {
                r.tau[i] == doggy_safety::clamp_torque(-0.5 * s.dq[i], self.caps.torque_limit[i])
            })
        })
    }

    /// After `tick` the PD loop only damped: τ = clamp(−kd·q̇) with kd = 0.5, or set-points.
    fn assert_damping_from(&self, tick: u64) {
        self.assert_damping_in(tick..u64::MAX);
    }

    fn assert_damping_in(&self, ticks: Range<u64>) {
        let lim = self.caps.torque_limit;
        let mut checked = 0;
        for r in self.log.iter().filter(|r| ticks.contains(&r.tick)) {
            if let Some(s) = r.state {
                for i in 0..NUM_JOINTS {
                    let want = doggy_safety::clamp_torque(-0.5 * s.dq[i], lim[i]);
                    assert_eq!(r.tau[i], want, "tick {}: joint {i} not damped", r.tick);
                }
                checked += 1;
            }
        }
        assert!(checked > 0);
    }
}

/// Real-time runs one at a time: they share two cores with everything else.
static REALTIME: Mutex<()> = Mutex::new(());

fn run(sc: Scenario) -> Outcome {
    let _one_at_a_time = sc
        .realtime
        .then(|| REALTIME.lock().unwrap_or_else(|p| p.into_inner()));
    let instance = format!("faults-{}-{}", sc.tag, std::process::id());
    let log: Arc<Mutex<Vec<Rec>>> = Arc::default();
    let seen: Arc<Mutex<Seen>> = Arc::default();
    let summaries = doggy_observe::Summaries::default();
    let caps = RecordingHal::new(Faults::default(), Arc::default())
        .capabilities()
        .clone();

    let core_pd = if sc.realtime { 1 } else { 0 };
    let mut specs = vec![
        TaskSpec::new("pd", 500.0).core(core_pd).priority(80),
        TaskSpec::new("policy", 50.0)
            .core(0)
            .priority(70)
            .phase_us(500),
        TaskSpec::new("observer", 50.0)
            .core(0)
            .priority(20)
            .phase_us(1000),
        TaskSpec::new("monitor", 25.0)
            .core(0)
            .priority(10)
            .phase_us(3000),
    ];
    if sc.learned_with_targets_until_s.is_some() {
        specs.push(
            TaskSpec::new("perception", 30.0)
                .core(0)
                .priority(60)
                .phase_us(1500),
        );
    }
    let schedule = Schedule::new(specs).unwrap();
    let mut factories = Vec::new();
    {
        let (i, log, faults) = (instance.clone(), log.clone(), sc.faults.clone());
        factories.push(factory("pd", move || {
            doggy_pd::PdTask::with_safety(
                &doggy_bus::Ports::open(&i).unwrap(),
                Box::new(RecordingHal::new(faults, log)),
                &doggy_pd::PdConfig::default(),
                &SafetyConfig::default(),
                POLICY_PERIOD_NS,
            )
        }));
    }
    match sc.learned_with_targets_until_s {
        None => {
            let (i, m, k) = (instance.clone(), sc.misbehave, sc.fault_policy_tick);
            factories.push(factory("policy", move || TestPolicy::new(&i, m, k)));
        }
        Some(until_s) => {
            let i = instance.clone();
            factories.push(factory("policy", move || {
                let spec = doggy_policy::PolicySpec::load(
                    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                        .join("../../policies/doggybot_gru.toml"),
                )?;
                doggy_policy::PolicyTask::new(&doggy_bus::Ports::open(&i).unwrap(), &spec)
            }));
            let i = instance.clone();
            factories.push(factory("perception", move || {
                let bus = Bus::open(&i)?;
                Ok(FakePerception {
                    out: bus.publisher()?,
                    stop_ns: (until_s * 1e9) as u64,
                    seq: 0,
                })
            }));
        }
    }
    {
        let (i, seen) = (instance.clone(), seen.clone());
        let reset_ns = sc.reset_at_s.map(|s| (s * 1e9) as u64);
        factories.push(factory("observer", move || {
            let bus = Bus::open(&i)?;
            Ok(Observer {
                states: bus.subscriber()?,
                statuses: bus.subscriber()?,
                targets: bus.subscriber()?,
                reset_out: bus.publisher()?,
                reset_ns,
                seen,
            })
        }));
    }
    {
        let (i, out) = (instance.clone(), summaries.clone());
        factories.push(factory("monitor", move || {
            let monitor = MonitorTask::new(
                &doggy_bus::Ports::open(&i).unwrap(),
                &Default::default(),
                &Default::default(),
            )?;
            Ok(Reporting(monitor, out))
        }));
    }
    let limit = RunLimit::duration_s(sc.duration_s);
    let stats = if sc.realtime {
        realtime::run(&schedule, factories, limit, &StopFlag::new()).unwrap()
    } else {
        lockstep::run(&schedule, factories, limit).unwrap()
    };
    let log = std::mem::take(&mut *log.lock().unwrap());
    let seen = seen.lock().unwrap().clone();
    let safety = summaries
        .take::<MonitorReport>(doggy_monitor::SUMMARY)
        .expect("the monitor reported")
        .safety;
    Outcome {
        log,
        seen,
        safety,
        stats,
        caps,
    }
}

#[test]
fn a_clean_run_follows_the_targets_and_never_trips() {
    let o = run(Scenario::new("clean"));
    o.assert_torque_within_limits();
    assert!(o.safety.trips.is_empty(), "{:?}", o.safety);
    // Damping (no targets) until the first targets, then following to the end.
    assert_eq!(o.mode_at(0), MODE_DAMPING);
    assert_eq!(o.mode_at(1), MODE_FOLLOWING);
    assert!(o
        .seen
        .modes
        .iter()
        .skip(1)
        .all(|(_, m)| *m == MODE_FOLLOWING));
    assert_eq!(o.safety.final_mode, "following");
}

#[test]
fn a_nan_action_damps_in_the_same_pd_tick_and_stays_latched() {
    let mut sc = Scenario::new("nan");
    sc.misbehave = Misbehave::NanAction;
    sc.fault_policy_tick = 50; // t = 1.0005 s
    let o = run(sc);
    o.assert_torque_within_limits();
    let arrive = first_pd_tick_after_policy_tick(50);
    assert_eq!(o.mode_at(arrive - 1), MODE_FOLLOWING);
    assert_eq!(
        o.mode_at(arrive),
        MODE_DAMPING,
        "damping in the tick the NaN arrived"
    );
    let s = o.single_trip(SafetyCause::NonFiniteTarget);
    assert_eq!((s.trip_tick, s.joint_name()), (arrive, Some("FL_hip")));
    assert!(s.value.is_nan());
    o.assert_damping_from(arrive);
    assert!(o
        .seen
        .modes
        .iter()
        .all(|(t, m)| *t < arrive || *m == MODE_DAMPING));
    assert!(o.safety.latched_at_end);
}

#[test]
fn an_action_far_outside_the_joint_range_damps_in_the_same_tick() {
    let mut sc = Scenario::new("far");
    sc.misbehave = Misbehave::FarOutside;
    sc.fault_policy_tick = 40;
    let o = run(sc);
    o.assert_torque_within_limits();
    let arrive = first_pd_tick_after_policy_tick(40);
    assert_eq!(o.mode_at(arrive - 1), MODE_FOLLOWING);
    assert_eq!(o.mode_at(arrive), MODE_DAMPING);
    let s = o.single_trip(SafetyCause::TargetRange);
    assert_eq!((s.trip_tick, s.joint_name()), (arrive, Some("FL_thigh")));
    assert_eq!(s.value, 50.0);
    assert!((s.limit - (3.4907 + 0.1)).abs() < 0.01, "{}", s.limit);
    o.assert_damping_from(arrive);
}

#[test]
fn a_policy_that_stops_publishing_is_held_then_damped_on_time() {
    let mut sc = Scenario::new("silent");
    sc.misbehave = Misbehave::Silent;
    sc.fault_policy_tick = 50;
    let o = run(sc);
    o.assert_torque_within_limits();
    let cfg = SafetyConfig::default();
    // The last targets (policy tick 49) reached the PD at this tick.
    let last_rx = first_pd_tick_after_policy_tick(49);
    let ticks_per_period = POLICY_PERIOD_NS / PD_PERIOD_NS;
    // Hold once the targets are *older* than 3 periods, damp once older than 15.
    let hold_at = last_rx + cfg.hold_after_periods as u64 * ticks_per_period + 1;
    let damp_at = last_rx + cfg.damp_after_periods as u64 * ticks_per_period + 1;
    assert_eq!(o.mode_at(hold_at - 1), MODE_FOLLOWING);
    assert_eq!(o.first_tick_in_mode(MODE_HOLDING, 0), Some(hold_at));
    assert_eq!(o.mode_at(damp_at - 1), MODE_HOLDING);
    assert_eq!(o.mode_at(damp_at), MODE_DAMPING);
    // Holding means the last targets, PD law and all: the robot still stands.
    let held = o.log.iter().find(|r| r.tick == damp_at - 1).unwrap();
    assert!(held.tau.iter().map(|t| t.abs()).sum::<f32>() > 1.0);
    let s = o.single_trip(SafetyCause::TargetsStale);
    assert_eq!(s.trip_tick, damp_at);
    assert!(s.value > 300.0 && s.limit == 300.0, "{s:?}");
    assert_eq!(o.safety.holds, 1);
    o.assert_damping_from(damp_at);
}

#[test]
fn a_lost_robot_state_damps_at_once_and_an_operator_reset_resumes() {
    let mut sc = Scenario::new("stale");
    sc.faults.fail_reads = Some(600..610);
    sc.reset_at_s = Some(1.25);
    let o = run(sc);
    o.assert_torque_within_limits();
    // No state: the failing ticks damp through the drivers (kp 0), nothing is published.
    for r in o.log.iter().filter(|r| (600..610).contains(&r.tick)) {
        assert!(r.state.is_none());
        assert_eq!(r.setpoints, Some((0.0, 0.5)), "tick {}", r.tick);
    }
    assert_eq!(o.mode_at(599), MODE_FOLLOWING);
    assert!(o.seen.modes.iter().all(|(t, _)| !(600..610).contains(t)));
    let s = o.single_trip(SafetyCause::StateStale);
    assert_eq!(s.trip_tick, 600);
    assert!(s.detail().contains("link down"), "{}", s.detail());
    assert!(o.safety.trips[0].detail.contains("link down"));
    // The state came back at 610, but the trip stays latched until the operator reset.
    let reset_tick = o
        .seen
        .statuses
        .iter()
        .find(|s| s.latched == 0 && s.tick > 600)
        .expect("reset published")
        .tick;
    o.assert_damping_in(610..reset_tick);
    assert!(o
        .seen
        .modes
        .iter()
        .all(|(t, m)| *t < 610 || *t >= reset_tick || *m == MODE_DAMPING));
    // Reset at 1.25 s (sent by the observer at 1.261 s, after PD tick 630): damped until new
    // targets, which arrive within a policy period, then following again.
    assert_eq!(reset_tick, 631);
    let resumed = o.first_tick_in_mode(MODE_FOLLOWING, reset_tick).unwrap();
    assert!(resumed - reset_tick <= 10, "resumed at {resumed}");
    assert_eq!(o.safety.resets, 1);
    assert_eq!(o.safety.final_mode, "following");
    assert!(!o.safety.latched_at_end);
}

#[test]
fn after_a_reset_the_pd_loop_ramps_from_the_slumped_pose_to_the_targets_and_stands_up() {
    // The policy goes silent for 2 s: hold, then damping (latched); the robot sinks. The
    // policy comes back at 3 s with the full stand pose; the operator resets at 3.5 s. Jumping
    // straight to the stand targets from a slumped pose would throw the robot; the PD loop
    // ramps from the measured pose over `resume_ramp_s` instead.
    let mut sc = Scenario::new("resume");
    sc.duration_s = 6.0;
    sc.misbehave = Misbehave::Pause(100);
    sc.fault_policy_tick = 50;
    sc.reset_at_s = Some(3.5);
    let o = run(sc);
    o.assert_torque_within_limits();
    let trip = o.single_trip(SafetyCause::TargetsStale);
    let reset_tick = o
        .seen
        .statuses
        .iter()
        .find(|s| s.latched == 0 && s.tick > trip.trip_tick)
        .expect("reset published")
        .tick;
    let resumed = o.first_tick_in_mode(MODE_FOLLOWING, reset_tick).unwrap();
    let state_at = |tick: u64| {
        o.log
            .iter()
            .find(|r| r.tick == tick)
            .and_then(|r| r.state)
            .unwrap()
    };
    let stand = doggy_control::stand::StandConfig::default().default_pose();
    let slumped = state_at(resumed);
    let off: f32 = (0..NUM_JOINTS)
        .map(|i| (slumped.q[i] - stand[i]).abs())
        .fold(0.0, f32::max);
    assert!(
        off > 0.3,
        "the robot sank under damping: {off} rad off the stand pose"
    );
    // The first followed tick starts where the robot is: no kick.
    let first = o.log.iter().find(|r| r.tick == resumed).unwrap();
    let kick = first.tau.iter().fold(0.0f32, |a, t| a.max(t.abs()));
    assert!(kick < 3.0, "first torque after the reset: {kick} N·m");
    let min_cos = o
        .log
        .iter()
        .filter(|r| r.tick >= resumed)
        .filter_map(|r| r.state)
        .map(|s| cos_tilt(s.imu.quat))
        .fold(1.0f32, f32::min);
    println!(
        "resumed at PD tick {resumed} ({} after the reset), {off:.2} rad off the stand pose, first torque {kick:.2} N·m, max tilt after {:.1}°",
        resumed - reset_tick,
        min_cos.clamp(-1.0, 1.0).acos().to_degrees()
    );
    // Upright all the way, and standing at the end.
    for r in o.log.iter().filter(|r| r.tick >= resumed) {
        if let Some(s) = r.state {
            assert!(cos_tilt(s.imu.quat) > 0.9, "tick {}: tilted", r.tick);
        }
    }
    // As well as before the pause (kp 35 under gravity leaves the same offset).
    let off_stand = |s: LowState| {
        (0..NUM_JOINTS)
            .map(|i| (s.q[i] - stand[i]).abs())
            .fold(0.0, f32::max)
    };
    let before = off_stand(state_at(450));
    let last = o.log.iter().rev().find_map(|r| r.state).unwrap();
    let err = off_stand(last);
    assert!(
        err < before + 0.03,
        "standing at the end: {err} rad off (before the pause: {before})"
    );
    assert_eq!(o.safety.final_mode, "following");
}

#[test]
fn camera_targets_stopping_make_the_policy_see_not_detected_and_pd_keeps_following() {
    let mut sc = Scenario::new("camera");
    sc.duration_s = 5.0;
    sc.learned_with_targets_until_s = Some(4.0);
    let o = run(sc);
    o.assert_torque_within_limits();
    assert!(o.safety.trips.is_empty(), "{:?}", o.safety);
    let max_age_ns = 250_000_000u64; // target_max_age_s of doggybot_gru.toml
    let last_capture = 4_000_000_000u64 - 1;
    let learned: Vec<_> = o
        .seen
        .targets
        .iter()
        .filter(|t| t.stamp_ns > 3_050_000_000)
        .collect();
    assert!(learned.len() > 90, "{}", learned.len());
    for t in &learned {
        let age_of_last = t.stamp_ns.saturating_sub(last_capture);
        if t.stamp_ns < 4_000_000_000 {
            assert_ne!(t.target_capture_ns, 0, "target in use at {}", t.stamp_ns);
        } else if age_of_last > max_age_ns + 34_000_000 {
            // Older than the age limit (plus one frame interval): not detected.
            assert_eq!(
                t.target_capture_ns, 0,
                "stale target used at {}",
                t.stamp_ns
            );
        }
    }
    // The PD loop followed the policy throughout (after the first targets).
    let first = o.first_tick_in_mode(MODE_FOLLOWING, 0).unwrap();
    assert!(o
        .seen
        .modes
        .iter()
        .all(|(t, m)| *t < first || *m == MODE_FOLLOWING));
}

#[test]
fn a_policy_blocking_in_its_tick_in_real_time_leaves_the_pd_on_schedule_and_damped() {
    let mut sc = Scenario::new("block");
    sc.realtime = true;
    sc.duration_s = 2.0;
    sc.misbehave = Misbehave::Block(Duration::from_millis(1000));
    sc.fault_policy_tick = 25; // blocks from t ≈ 0.5 s to 1.5 s
    let o = run(sc);
    o.assert_torque_within_limits();
    let pd = o.stats.task("pd").unwrap();
    let policy = o.stats.task("policy").unwrap();
    // PD ticks run per ms inside the block (0.55–1.45 s) and outside it, same run.
    let t0 = o.log[0].at;
    let t = |r: &Rec| r.at.duration_since(t0).as_secs_f64();
    let inside = o
        .log
        .iter()
        .filter(|r| (0.55..1.45).contains(&t(r)))
        .count() as f64
        / 900.0;
    let outside = o
        .log
        .iter()
        .filter(|r| t(r) < 0.45 || (1.55..1.95).contains(&t(r)))
        .count() as f64
        / 850.0;
    println!(
        "pd: {} ticks, {} misses ({}, exec p99 {} µs, wake p99 {} µs), {inside:.3} ticks/ms while the policy blocked, {outside:.3} otherwise; policy: {} ticks, {} skipped",
        pd.ticks,
        pd.deadline_misses,
        pd.sched_policy,
        pd.exec_time.value_at_quantile(0.99) / 1000,
        pd.wakeup_latency.value_at_quantile(0.99) / 1000,
        policy.ticks,
        policy.skipped_releases
    );
    assert!(policy.skipped_releases >= 40, "the policy really blocked");
    // The PD loop kept its schedule while the policy was stuck: a loop stuck with it would
    // run no tick at all in that second. Against the same run's rate outside the block (this
    // shared host's noise skips releases either way; 0.34–0.45 ticks/ms seen under load, and
    // 0.87 of the outside rate once with a build and a training run on both cores: the bound
    // tells 0 from the rate, not one noisy second from another).
    assert!(
        inside >= 0.6 * outside && inside > 0.1,
        "{inside} ticks/ms while blocked vs {outside}"
    );
    // Hold once the targets were older than 60 ms, damping once older than 300 ms, each at
    // the first PD tick past the limit (one period plus wake-up jitter of slack).
    let hold = o
        .seen
        .statuses
        .iter()
        .find(|s| s.mode == MODE_HOLDING)
        .expect("held first");
    assert!(
        hold.value > 60.0 && hold.value < 60.0 + 10.0,
        "hold at {} ms",
        hold.value
    );
    let s = o.single_trip(SafetyCause::TargetsStale);
    assert!(
        s.value > 300.0 && s.value < 310.0,
        "damped at {} ms",
        s.value
    );
    assert!(s.trip_tick > hold.tick);
    // Targets resumed at 1.5 s: still damping (latched until an operator reset).
    assert!(o
        .seen
        .modes
        .iter()
        .all(|(t, m)| *t < s.trip_tick || *m == MODE_DAMPING));
    let first = o.log.iter().position(|r| t(r) > 0.9).unwrap();
    assert!(o.log[first..].iter().all(|r| o.damped(r)));
}

#[test]
fn a_pd_loop_overrunning_its_deadline_repeatedly_is_damped() {
    let mut sc = Scenario::new("overrun");
    sc.realtime = true;
    sc.duration_s = 1.5;
    // From the 300th tick, 40 ticks that take 2.5 ms of a 2 ms period: each ends late.
    sc.faults.slow_advance = Some((300..340, Duration::from_micros(2500)));
    let o = run(sc);
    o.assert_torque_within_limits();
    let s = o.single_trip(SafetyCause::Overrun);
    let misses = SafetyConfig::default().overrun_misses as usize;
    assert!(s.value >= misses as f32);
    // Before the slow ticks the loop followed; it damps from the tick after the 10th late one
    // in a row (earlier only if noise made the ticks just before late too).
    assert!(o.log[5..300].iter().all(|r| !o.damped(r)));
    let damped = o.log[300..].iter().position(|r| o.damped(r)).unwrap();
    println!("damped after {damped} slow ticks");
    assert!(
        (1..=misses).contains(&damped),
        "damped after {damped} slow ticks"
    );
    assert!(o.log[300 + damped..].iter().all(|r| o.damped(r)));
}
