//! The stand policy: what every real deployment runs first.
//!
//! On its first tick with a robot state it records the joints' initial pose, then ramps the
//! joint targets linearly to the default pose over `ramp_s` seconds and holds it. It runs in
//! the policy slot (50 Hz) and publishes [`JointTargets`] carrying the stamps of the state it
//! used, like any policy.
//!
//! The pose and its ramp are [`doggy_control::stand`]'s (a learned policy's start-up stand
//! uses the same).
//!
//! ```
//! // Reads the robot state (and the target, to pass its stamps on); writes joint targets.
//! let ports = doggy_stand::StandTask::PORTS;
//! assert_eq!(ports.inputs[0].name, doggy_contract::topic::LOW_STATE);
//! assert_eq!(ports.outputs[0].name, doggy_contract::topic::JOINT_TARGETS);
//! ```

use doggy_bus::{PortDecl, Ports, Publisher, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{topic, JointTargets, LowState, Target, NUM_JOINTS};
use doggy_control::stand::{stand_targets, StandConfig};
use doggy_sched::{Task, TaskError, TickContext};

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
