//! The monitor task: watches simulation ground truth for the run's robot summary (height,
//! tilt, falls, catches, the path and its velocity tracking: [`track`]), scores perception's
//! targets against it, and keeps the latched safety trips. It only reads topics; when the run
//! ends it files its [`MonitorReport`] under [`SUMMARY`].
//!
//! ```
//! let watch = doggy_monitor::RobotWatch::default();
//! assert!(watch.fell_height_m < 0.2 && watch.settle_s > 0.0);
//! ```

use doggy_bus::{PortDecl, Ports, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{topic, CameraFrame, Command, GroundTruth, SafetyCause, SafetyStatus, Target};
use doggy_perception::evaluate::{PerceptionSummary, Scorer};
use doggy_sched::{Task, TaskError, TickContext};
use serde::Serialize;

pub mod track;

use track::{RobotSeries, Tracker};

/// Robot watch settings (`[robot]`): what counts as a fall.
#[derive(Debug, Clone, serde::Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RobotWatch {
    /// Time from start after which the robot must be standing, s.
    pub settle_s: f64,
    /// A base lower than this after settling is a fall, m.
    pub fell_height_m: f64,
    /// A base tilted more than this after settling is a fall, degrees.
    pub fell_tilt_deg: f64,
}

impl Default for RobotWatch {
    fn default() -> Self {
        Self {
            settle_s: 2.5,
            fell_height_m: 0.15,
            fell_tilt_deg: 45.0,
        }
    }
}

/// What the robot did during the run (simulation: from ground truth).
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct RobotSummary {
    /// Ground-truth samples seen.
    pub samples: u64,
    /// Lowest base height after settling, m (`null` before any sample after settling).
    pub base_height_min_m: Option<f64>,
    /// Base height at the end, m.
    pub base_height_final_m: Option<f64>,
    /// Largest |pitch| after settling, degrees.
    pub pitch_max_deg: Option<f64>,
    /// Largest tilt (angle between body z and world z) after settling, degrees.
    pub tilt_max_deg: Option<f64>,
    /// True if the base went below the fall height or beyond the fall tilt after settling.
    pub fell: bool,
    /// Simulated seconds with the ball held in the mouth.
    pub caught_s: f64,
    /// Where it went: path, final pose, velocity tracking, catches.
    #[serde(flatten)]
    pub track: track::TrackSummary,
}

/// One latched safety trip, as the PD loop published it.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct SafetyTrip {
    /// Rule that tripped (`SafetyCause::as_str`).
    pub cause: String,
    /// Joint name, if the rule concerns one joint.
    pub joint: Option<String>,
    /// The value that tripped (units per cause: rad, rad/s, N·m, degrees, ms, count).
    pub value: f64,
    /// The limit it crossed.
    pub limit: f64,
    /// PD tick of the trip.
    pub tick: u64,
    /// Time of the trip from the PD loop's first tick, s.
    pub time_s: f64,
    /// Detail text (the HAL's error for a stale state).
    pub detail: String,
}

/// The PD loop's safety supervisor during the run (`report.json` `safety`).
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct SafetySummary {
    /// Every latched trip, in order.
    pub trips: Vec<SafetyTrip>,
    /// Times the PD loop started holding stale targets.
    pub holds: u64,
    /// Operator resets seen (latched → unlatched).
    pub resets: u64,
    /// Mode at the end: "following", "damping" or "holding".
    pub final_mode: String,
    /// True if a trip was still latched at the end.
    pub latched_at_end: bool,
}

fn mode_name(mode: u8) -> &'static str {
    match mode {
        doggy_contract::MODE_FOLLOWING => "following",
        doggy_contract::MODE_HOLDING => "holding",
        _ => "damping",
    }
}

/// What the monitor hands back at the end of a run.
#[derive(Debug, Clone, Default)]
pub struct MonitorReport {
    /// The robot.
    pub robot: RobotSummary,
    /// Perception against ground truth.
    pub perception: PerceptionSummary,
    /// Safety trips.
    pub safety: SafetySummary,
    /// Time series for the report's robot plots.
    pub series: RobotSeries,
}

/// Reads every ground-truth sample and target (the services buffer 64, the monitor drains at
/// 25 Hz).
pub struct MonitorTask {
    truth_in: Subscriber<GroundTruth>,
    targets_in: Subscriber<Target>,
    frames_in: Subscriber<CameraFrame>,
    safety_in: Subscriber<SafetyStatus>,
    command_in: Subscriber<Command>,
    tracker: Tracker,
    safety: SafetySummary,
    last_status: Option<SafetyStatus>,
    first_status_ns: Option<u64>,
    /// For the reset command the trip log line names.
    instance: String,
    scorer: Scorer,
    watch: RobotWatch,
    summary: RobotSummary,
    /// The summaries of the finished run, for [`Task::report`].
    report: Option<MonitorReport>,
    first_ns: Option<u64>,
    last_caught_ns: Option<u64>,
}

/// The name of the [`MonitorReport`] in the run's summaries.
pub const SUMMARY: &str = "monitor";

impl MonitorTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[
            PortDecl::of::<GroundTruth>(topic::GROUND_TRUTH),
            PortDecl::of::<Target>(topic::TARGET),
            PortDecl::of::<CameraFrame>(topic::CAMERA_FRAME),
            PortDecl::of::<SafetyStatus>(topic::SAFETY_STATUS),
            PortDecl::of::<Command>(topic::COMMAND),
        ],
        outputs: &[],
    };

    /// Subscribe on `instance`; when the task finishes, its [`MonitorReport`] goes to the
    /// run's summaries as [`SUMMARY`] ([`Task::report`]).
    pub fn new(
        ports: &Ports,
        watch: &RobotWatch,
        perception: &doggy_perception::PerceptionConfig,
    ) -> Result<Self, TaskError> {
        Ok(Self {
            truth_in: ports.subscriber(topic::GROUND_TRUTH)?,
            targets_in: ports.subscriber(topic::TARGET)?,
            frames_in: ports.subscriber(topic::CAMERA_FRAME)?,
            safety_in: ports.subscriber(topic::SAFETY_STATUS)?,
            command_in: ports.subscriber(topic::COMMAND)?,
            tracker: Tracker::new(watch.settle_s),
            safety: SafetySummary::default(),
            last_status: None,
            first_status_ns: None,
            instance: ports.instance().to_string(),
            scorer: Scorer::new(perception)
                .map_err(|e| TaskError::new(format!("[perception] {e}")))?,
            watch: watch.clone(),
            summary: RobotSummary::default(),
            report: None,
            first_ns: None,
            last_caught_ns: None,
        })
    }

    /// One line per change that matters: a trip (warn; error for a lost robot state), a
    /// hold entered, a reset.
    fn observe_safety(&mut self, s: &SafetyStatus) {
        let prev = self.last_status.replace(*s);
        self.tracker.safety_mode(s.mode);
        // The PD loop publishes its first status at its first tick: the run's start.
        let start_ns = *self.first_status_ns.get_or_insert(s.stamp_ns);
        let was_latched = prev.is_some_and(|p| p.latched != 0);
        let was_holding = prev.is_some_and(|p| p.mode == doggy_contract::MODE_HOLDING);
        self.safety.final_mode = mode_name(s.mode).to_string();
        self.safety.latched_at_end = s.latched != 0;
        let on = s
            .joint_name()
            .map_or("the whole robot".to_string(), |j| format!("joint {j}"));
        if s.latched != 0 && (!was_latched || prev.is_some_and(|p| p.trips != s.trips)) {
            let trip = SafetyTrip {
                cause: s.cause().as_str().to_string(),
                joint: s.joint_name().map(str::to_string),
                value: s.value as f64,
                limit: s.limit as f64,
                tick: s.trip_tick,
                time_s: s.stamp_ns.saturating_sub(start_ns) as f64 * 1e-9,
                detail: s.detail().to_string(),
            };
            if s.cause() == SafetyCause::StateStale {
                tracing::error!(
                    "safety trip: robot state unavailable ({}), joints damped and latched at PD tick {}; `doggy-rt reset --instance {}` to resume",
                    trip.detail,
                    trip.tick,
                    self.instance
                );
            } else {
                tracing::warn!(
                    "safety trip: {} on {on} (value {}, limit {}) at PD tick {}: damping latched until `doggy-rt reset --instance {}`",
                    trip.cause,
                    trip.value,
                    trip.limit,
                    trip.tick,
                    self.instance
                );
            }
            self.safety.trips.push(trip);
        } else if was_latched && s.latched == 0 {
            self.safety.resets += 1;
            tracing::warn!(
                "safety reset at PD tick {}: damping until new targets",
                s.tick
            );
        } else if s.mode == doggy_contract::MODE_HOLDING && !was_holding {
            self.safety.holds += 1;
            tracing::warn!(
                "safety: joint targets {:.0} ms old at PD tick {}, holding the last targets",
                s.value,
                s.tick
            );
        }
    }

    fn observe_truth(&mut self, t: &GroundTruth) {
        let s = &mut self.summary;
        s.samples += 1;
        let first = *self.first_ns.get_or_insert(t.stamp_ns);
        let z = t.base_pos[2] as f64;
        s.base_height_final_m = Some(z);
        if t.caught != 0 {
            if let Some(prev) = self.last_caught_ns {
                s.caught_s += (t.stamp_ns - prev) as f64 * 1e-9;
            }
            self.last_caught_ns = Some(t.stamp_ns);
        } else {
            self.last_caught_ns = None;
        }
        if (t.stamp_ns - first) as f64 * 1e-9 < self.watch.settle_s {
            return;
        }
        let [w, x, y, zq] = t.base_quat.map(|v| v as f64);
        // Pitch about body y; tilt from the body z axis's world z component.
        let pitch = (2.0 * (w * y - zq * x))
            .clamp(-1.0, 1.0)
            .asin()
            .to_degrees();
        let tilt = doggy_safety::tilt_deg(t.base_quat);
        s.base_height_min_m = Some(s.base_height_min_m.map_or(z, |m| m.min(z)));
        s.pitch_max_deg = Some(s.pitch_max_deg.map_or(pitch.abs(), |m| m.max(pitch.abs())));
        s.tilt_max_deg = Some(s.tilt_max_deg.map_or(tilt, |m| m.max(tilt)));
        if z < self.watch.fell_height_m || tilt > self.watch.fell_tilt_deg {
            s.fell = true;
        }
    }
}

impl Task for MonitorTask {
    fn tick(&mut self, _ctx: &TickContext) -> Result<(), TaskError> {
        // Only the header is read: the frame stays in shared memory.
        if let Some(frame) = self.frames_in.latest_sample()? {
            self.scorer.set_camera(&frame.payload().header);
        }
        while let Some(sample) = self.command_in.receive()? {
            self.tracker.command(sample.payload());
        }
        while let Some(sample) = self.safety_in.receive()? {
            let status = *sample.payload();
            self.observe_safety(&status);
        }
        while let Some(sample) = self.truth_in.receive()? {
            let truth = *sample.payload();
            self.observe_truth(&truth);
            self.tracker.truth(&truth);
            self.scorer.add_truth(&truth);
        }
        while let Some(sample) = self.targets_in.receive()? {
            self.scorer.add_target(sample.payload());
            self.tracker.detection(sample.payload().detected != 0);
        }
        self.scorer.score();
        Ok(())
    }

    fn finish(&mut self) -> Result<(), TaskError> {
        // Samples published after the last tick (the PD loop stops after the monitor).
        self.tick(&TickContext::final_drain())?;
        let mut robot = self.summary.clone();
        robot.track = self.tracker.summary.clone();
        self.report = Some(MonitorReport {
            robot,
            perception: self.scorer.summary(),
            safety: self.safety.clone(),
            series: std::mem::take(&mut self.tracker.series),
        });
        Ok(())
    }

    fn report(&mut self, out: &doggy_observe::Summaries) {
        if let Some(report) = self.report.take() {
            out.put(SUMMARY, report);
        }
    }
}

impl Traced for MonitorTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(t_s: f64, z: f32, quat: [f32; 4]) -> GroundTruth {
        let mut g = GroundTruth::default();
        g.stamp_ns = (t_s * 1e9) as u64;
        g.base_pos = [0.0, 0.0, z];
        g.base_quat = quat;
        g
    }

    fn monitor(tag: &str) -> MonitorTask {
        MonitorTask::new(
            &doggy_bus::Ports::open(&format!("montest-{tag}-{}", std::process::id())).unwrap(),
            &RobotWatch::default(),
            &Default::default(),
        )
        .unwrap()
    }

    #[test]
    fn the_finished_summary_reaches_the_runs_summaries_once() {
        let mut m = monitor("report");
        m.observe_truth(&truth(0.0, 0.05, [1.0, 0.0, 0.0, 0.0]));
        m.observe_truth(&truth(3.0, 0.28, [1.0, 0.0, 0.0, 0.0]));
        m.finish().unwrap();
        let run = doggy_observe::Summaries::default();
        m.report(&run);
        let r = run.take::<MonitorReport>(SUMMARY).expect("reported");
        assert_eq!(r.robot.base_height_min_m, Some(0.28f32 as f64));
        m.report(&run);
        assert!(
            run.take::<MonitorReport>(SUMMARY).is_none(),
            "reported once"
        );
    }

    #[test]
    fn low_base_after_settling_is_a_fall_but_not_before() {
        let mut m = monitor("fall");
        m.observe_truth(&truth(0.0, 0.05, [1.0, 0.0, 0.0, 0.0]));
        m.observe_truth(&truth(3.0, 0.28, [1.0, 0.0, 0.0, 0.0]));
        assert!(!m.summary.fell);
        assert_eq!(m.summary.base_height_min_m, Some(0.28f32 as f64));
        m.observe_truth(&truth(4.0, 0.10, [1.0, 0.0, 0.0, 0.0]));
        assert!(m.summary.fell);
    }

    #[test]
    fn safety_trips_holds_and_resets_are_summarised() {
        let mut m = monitor("safety");
        let mut s = SafetyStatus::default();
        m.observe_safety(&s);
        s.mode = doggy_contract::MODE_HOLDING;
        m.observe_safety(&s);
        s.mode = doggy_contract::MODE_DAMPING;
        s.latched = 1;
        s.trips = 1;
        s.cause = SafetyCause::TargetsStale as u8;
        s.value = 302.0;
        s.limit = 300.0;
        s.trip_tick = 151;
        m.observe_safety(&s);
        // Unchanged status again: no second trip.
        m.observe_safety(&s);
        assert_eq!(m.safety.trips.len(), 1);
        assert_eq!(m.safety.holds, 1);
        assert_eq!(m.safety.trips[0].cause, "targets_stale");
        assert_eq!(m.safety.trips[0].tick, 151);
        assert!(m.safety.latched_at_end);
        s.latched = 0;
        m.observe_safety(&s);
        assert_eq!(m.safety.resets, 1);
        assert_eq!(m.safety.final_mode, "damping");
        assert!(!m.safety.latched_at_end);
    }

    #[test]
    fn pitch_and_tilt_from_the_quaternion() {
        let mut m = monitor("pitch");
        let half = (10.0f64.to_radians() / 2.0) as f32;
        // 10° nose-down pitch about body y.
        m.observe_truth(&truth(0.0, 0.3, [1.0, 0.0, 0.0, 0.0]));
        m.observe_truth(&truth(3.0, 0.3, [half.cos(), 0.0, half.sin(), 0.0]));
        assert!((m.summary.pitch_max_deg.unwrap() - 10.0).abs() < 1e-3);
        assert!((m.summary.tilt_max_deg.unwrap() - 10.0).abs() < 1e-3);
        // Upside down is a fall at any height.
        m.observe_truth(&truth(4.0, 0.3, [0.0, 1.0, 0.0, 0.0]));
        assert!(m.summary.fell);
    }
}
