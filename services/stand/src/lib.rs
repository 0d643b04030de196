//! The stand policy: what every real deployment runs first.
//!
//! On its first tick with a robot state it records the joints' initial pose, then ramps the
//! joint targets linearly to the default pose over `ramp_s` seconds and holds it. It runs in
//! the policy slot (50 Hz) and publishes [`JointTargets`] carrying the stamps of the state it
//! used, like any policy.
//!
//! ```
//! use doggy_stand::{StandConfig, stand_targets};
//! let config = StandConfig::default();
//! let start = [0.0f32; 12];
//! let halfway = stand_targets(&config, &start, 1.0);
//! assert!((halfway[1] - config.default_pose()[1] / 2.0).abs() < 1e-6);
//! assert_eq!(stand_targets(&config, &start, 5.0), config.default_pose());
//! ```

use doggy_bus::{PortDecl, Ports, Publisher, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{topic, JointTargets, LowState, Target, JOINT_NAMES, NUM_JOINTS};
use doggy_sched::{Task, TaskError, TickContext};
use serde::Deserialize;
use std::collections::BTreeMap;

/// Stand policy settings (`[stand]` in the runtime config).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct StandConfig {
    /// Ramp duration, s.
    pub ramp_s: f32,
    /// Position gain, N·m/rad (the paper's 35).
    pub kp: f32,
    /// Velocity gain, N·m·s/rad (the paper's 0.6).
    pub kd: f32,
    /// Hip (abduction) angle of the left legs, rad; right legs get the negative.
    pub hip: f32,
    /// Thigh angle of the front legs, rad.
    pub front_thigh: f32,
    /// Thigh angle of the rear legs, rad.
    pub rear_thigh: f32,
    /// Calf angle, rad.
    pub calf: f32,
    /// Per-joint overrides by contract joint name, rad.
    pub pose: BTreeMap<String, f32>,
}

impl Default for StandConfig {
    fn default() -> Self {
        // legged_gym's Go2 default pose.
        Self {
            ramp_s: 2.0,
            kp: 35.0,
            kd: 0.6,
            hip: 0.1,
            front_thigh: 0.8,
            rear_thigh: 1.0,
            calf: -1.5,
            pose: BTreeMap::new(),
        }
    }
}

/// A stand config that makes no sense.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StandError {
    /// A pose override names a joint the contract does not have.
    #[error("[stand.pose]: unknown joint `{0}`; joints are {JOINT_NAMES:?}")]
    UnknownJoint(String),
    /// A negative or non-finite number.
    #[error("[stand] {0} must be a finite number ≥ 0, got {1}")]
    Bad(&'static str, f32),
}

impl StandConfig {
    /// Check the values.
    pub fn validate(&self) -> Result<(), StandError> {
        for (name, v) in [("ramp_s", self.ramp_s), ("kp", self.kp), ("kd", self.kd)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(StandError::Bad(name, v));
            }
        }
        if let Some(bad) = self
            .pose
            .keys()
            .find(|k| !JOINT_NAMES.contains(&k.as_str()))
        {
            return Err(StandError::UnknownJoint(bad.clone()));
        }
        Ok(())
    }

    /// The default pose in contract order.
    pub fn default_pose(&self) -> [f32; NUM_JOINTS] {
        let mut pose = [0.0; NUM_JOINTS];
        for (i, name) in JOINT_NAMES.iter().enumerate() {
            pose[i] = match (name.as_bytes()[0], name.as_bytes()[1], &name[3..]) {
                (_, b'L', "hip") => self.hip,
                (_, _, "hip") => -self.hip,
                (b'F', _, "thigh") => self.front_thigh,
                (_, _, "thigh") => self.rear_thigh,
                _ => self.calf,
            };
            if let Some(v) = self.pose.get(*name) {
                pose[i] = *v;
            }
        }
        pose
    }
}

/// Joint targets `elapsed_s` after the ramp started from `start`.
pub fn stand_targets(
    config: &StandConfig,
    start: &[f32; NUM_JOINTS],
    elapsed_s: f32,
) -> [f32; NUM_JOINTS] {
    doggy_control::ramp(start, &config.default_pose(), elapsed_s, config.ramp_s)
}

/// The stand policy task.
pub struct StandTask {
    config: StandConfig,
    state_in: Subscriber<LowState>,
    target_in: Subscriber<Target>,
    targets_out: Publisher<JointTargets>,
    state: LowState,
    target: Target,
    have_state: bool,
    start_pose: [f32; NUM_JOINTS],
    start_ns: u64,
    targets: JointTargets,
}

impl StandTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[
            PortDecl::of::<LowState>(topic::LOW_STATE),
            PortDecl::of::<Target>(topic::TARGET),
        ],
        outputs: &[PortDecl::of::<JointTargets>(topic::JOINT_TARGETS)],
    };

    /// Open the [`StandTask::PORTS`].
    pub fn new(ports: &Ports, config: &StandConfig) -> Result<Self, TaskError> {
        config.validate()?;
        let mut targets = JointTargets::default();
        targets.kp = [config.kp; NUM_JOINTS];
        targets.kd = [config.kd; NUM_JOINTS];
        Ok(Self {
            config: config.clone(),
            state_in: ports.subscriber(topic::LOW_STATE)?,
            target_in: ports.subscriber(topic::TARGET)?,
            targets_out: ports.publisher(topic::JOINT_TARGETS)?,
            state: LowState::default(),
            target: Target::default(),
            have_state: false,
            start_pose: [0.0; NUM_JOINTS],
            start_ns: 0,
            targets,
        })
    }
}

impl Task for StandTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        if self.state_in.latest_into(&mut self.state)? && !self.have_state {
            self.have_state = true;
            self.start_pose = self.state.q;
            self.start_ns = ctx.now_ns;
        }
        // The stand pose ignores the ball, but the newest target is still this tick's input:
        // its stamps ride on the joint targets, so end-to-end latency (capture → torque) is
        // measured with the stand policy in the slot too.
        self.target_in.latest_into(&mut self.target)?;
        if !self.have_state {
            return Ok(()); // no robot yet: the PD loop damps until targets arrive
        }
        let elapsed_s = (ctx.now_ns - self.start_ns) as f32 * 1e-9;
        self.targets.q = stand_targets(&self.config, &self.start_pose, elapsed_s);
        self.targets.seq += 1;
        self.targets.stamp_ns = ctx.now_ns;
        self.targets.state_seq = self.state.seq;
        self.targets.state_stamp_ns = self.state.stamp_ns;
        self.targets.target_capture_ns = self.target.capture_ns;
        self.targets.target_publish_ns = self.target.publish_ns;
        Ok(self.targets_out.publish(&self.targets)?)
    }
}

impl Traced for StandTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        vec![(
            self.targets_out.topic().to_string(),
            self.targets_out.trace(),
        )]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use doggy_contract::joint_index;

    #[test]
    fn default_pose_is_legged_gyms_with_mirrored_hips() {
        let p = StandConfig::default().default_pose();
        assert_eq!(p[joint_index("FL_hip").unwrap()], 0.1);
        assert_eq!(p[joint_index("FR_hip").unwrap()], -0.1);
        assert_eq!(p[joint_index("RL_thigh").unwrap()], 1.0);
        assert_eq!(p[joint_index("FR_thigh").unwrap()], 0.8);
        assert_eq!(p[joint_index("RR_calf").unwrap()], -1.5);
    }

    #[test]
    fn ramp_is_linear_then_holds() {
        let c = StandConfig::default();
        let start = [0.5; NUM_JOINTS];
        let goal = c.default_pose();
        let q = stand_targets(&c, &start, 0.5);
        for i in 0..NUM_JOINTS {
            assert!((q[i] - (0.5 + 0.25 * (goal[i] - 0.5))).abs() < 1e-6);
        }
        assert_eq!(stand_targets(&c, &start, 0.0), start);
        assert_eq!(stand_targets(&c, &start, 100.0), goal);
    }

    #[test]
    fn overrides_and_bad_values() {
        let c: StandConfig = toml::from_str("kp = 40.0\n[pose]\nFL_calf = -1.6\n").unwrap();
        assert_eq!(c.default_pose()[joint_index("FL_calf").unwrap()], -1.6);
        assert_eq!(c.kp, 40.0);
        let c: StandConfig = toml::from_str("[pose]\nFL_knee = -1.6\n").unwrap();
        assert_eq!(
            c.validate(),
            Err(StandError::UnknownJoint("FL_knee".into()))
        );
        let c: StandConfig = toml::from_str("kd = -1.0").unwrap();
        assert!(c.validate().is_err());
    }
}
