//! The policy task on the bus.

use doggy_bus::{PortDecl, Ports, Publisher, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{topic, Command, CommandMode, JointTargets, LowState, Target, NUM_JOINTS};
use doggy_control::stand::stand_targets;
use doggy_safety::wire;
use doggy_sched::{Task, TaskError, TickContext};

use crate::{Inputs, Policy, PolicySpec};

/// Model runs at start-up before the first tick (see [`Policy::warm_up`]).
pub const WARM_UP_STEPS: usize = 20;

/// Which controller produces the targets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// doggy-stand's ramp and hold.
    Stand,
    /// The learned policy.
    Learned,
}

/// The learned-policy task: newest `LowState`, `Target` and `Command` in, `JointTargets`
/// out, once per release (the spec's `period_s`). With `[stand]` in the spec it first runs
/// doggy-stand's ramp for `stand.config.ramp_s` and holds for `stand.hold_s`, then resets the
/// policy and hands over. A `Command` in Stop mode publishes damping (kp 0, kd
/// `fault.damping_kd`) in any phase; leaving Stop resets the policy.
pub struct PolicyTask {
    policy: Policy,
    state_in: Subscriber<LowState>,
    target_in: Subscriber<Target>,
    command_in: Subscriber<Command>,
    targets_out: Publisher<JointTargets>,
    state: LowState,
    target: Target,
    have_target: bool,
    command: Command,
    have_state: bool,
    start_pose: [f32; NUM_JOINTS],
    start_ns: u64,
    phase: Phase,
    stand_targets: JointTargets,
    seq: u64,
    stopped: bool,
    /// The policy thread's allocations come from recycled pools (tract allocates per run).
    _pool: doggy_pool_alloc::PoolGuard,
}

impl PolicyTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[
            PortDecl::of::<LowState>(topic::LOW_STATE),
            PortDecl::of::<Target>(topic::TARGET),
            PortDecl::of::<Command>(topic::COMMAND),
        ],
        outputs: &[PortDecl::of::<JointTargets>(topic::JOINT_TARGETS)],
    };

    /// Load the spec's model (shapes checked) and open the ports on `instance`.
    pub fn new(ports: &Ports, spec: &PolicySpec) -> Result<Self, TaskError> {
        let policy = Policy::new(spec)?;
        Self::with_policy(ports, policy)
    }

    /// Open the [`PolicyTask::PORTS`] for an already loaded policy.
    pub fn with_policy(ports: &Ports, mut policy: Policy) -> Result<Self, TaskError> {
        // From here on this thread's allocations are pooled; the warm-up grows the pools to
        // the engine's per-step working set, so real ticks only recycle blocks.
        let pool = doggy_pool_alloc::pool_this_thread();
        policy.warm_up(WARM_UP_STEPS);
        let mut stand_targets = JointTargets::default();
        if let Some(stand) = &policy.spec().stand {
            stand_targets.kp = [stand.config.kp; NUM_JOINTS];
            stand_targets.kd = [stand.config.kd; NUM_JOINTS];
        }
        let phase = if policy.spec().stand.is_some() {
            Phase::Stand
        } else {
            Phase::Learned
        };
        Ok(Self {
            policy,
            // This task may run in its own process (`--isolate`) and its inputs come from
            // others: implausible samples are refused and counted, never fed to the network.
            state_in: ports
                .subscriber(topic::LOW_STATE)?
                .checked(|s: &LowState| wire::check_low_state(s).is_ok()),
            target_in: ports
                .subscriber(topic::TARGET)?
                .checked(|t: &Target| wire::check_target(t).is_ok()),
            command_in: ports
                .subscriber(topic::COMMAND)?
                .checked(|c: &Command| wire::check_command(c).is_ok()),
            targets_out: ports.publisher(topic::JOINT_TARGETS)?,
            state: LowState::default(),
            target: Target::default(),
            have_target: false,
            command: Command::default(),
            have_state: false,
            start_pose: [0.0; NUM_JOINTS],
            start_ns: 0,
            phase,
            stand_targets,
            seq: 0,
            stopped: false,
            _pool: pool,
        })
    }

    /// The policy (counters, last observation, spec).
    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// Reset the policy's recurrent state, histories and fault latch on the next tick's input.
    pub fn reset(&mut self) {
        self.policy.reset();
    }

    /// True once the learned policy produces the targets.
    pub fn is_learned(&self) -> bool {
        self.phase == Phase::Learned
    }
}

impl Task for PolicyTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        if ctx.tick == 0 {
            // Histories, decays and gains are tuned for one rate: refuse another.
            let want = self.policy.spec().period_ns();
            if ctx.period_ns.abs_diff(want) * 100 > want {
                return Err(TaskError::new(format!(
                    "policy `{}` is specified for a {} ms period (period_s) but is scheduled every {} ms",
                    self.policy.spec().name,
                    want as f64 * 1e-6,
                    ctx.period_ns as f64 * 1e-6
                )));
            }
        }
        if self.state_in.latest_into(&mut self.state)? && !self.have_state {
            self.have_state = true;
            self.start_pose = self.state.q;
            self.start_ns = ctx.now_ns;
        }
        if self.target_in.latest_into(&mut self.target)? {
            self.have_target = true;
        }
        self.command_in.latest_into(&mut self.command)?;
        if !self.have_state {
            return Ok(()); // no robot yet: the PD loop damps until targets arrive
        }
        self.seq += 1;
        if self.command.mode == CommandMode::Stop as u8 {
            // Operator stop: damping, and a fresh policy when the operator resumes.
            self.stopped = true;
            let mut t = JointTargets::default();
            t.q = self.state.q;
            t.kd = [self.policy.spec().fault.damping_kd; NUM_JOINTS];
            t.seq = self.seq;
            t.stamp_ns = ctx.now_ns;
            t.state_seq = self.state.seq;
            t.state_stamp_ns = self.state.stamp_ns;
            return Ok(self.targets_out.publish(&t)?);
        }
        if self.stopped {
            self.stopped = false;
            self.policy.reset();
        }
        if self.phase == Phase::Stand {
            let stand = self.policy.spec().stand.as_ref().expect("stand phase");
            let elapsed_s = ctx.now_ns.saturating_sub(self.start_ns) as f32 * 1e-9;
            if elapsed_s < stand.config.ramp_s + stand.hold_s {
                let t = &mut self.stand_targets;
                t.q = stand_targets(&stand.config, &self.start_pose, elapsed_s);
                t.seq = self.seq;
                t.stamp_ns = ctx.now_ns;
                t.state_seq = self.state.seq;
                t.state_stamp_ns = self.state.stamp_ns;
                return Ok(self.targets_out.publish(t)?);
            }
            self.phase = Phase::Learned;
            self.policy.reset();
        }
        let inputs = Inputs {
            state: &self.state,
            target: self.have_target.then_some(&self.target),
            command: &self.command,
            now_ns: ctx.now_ns,
        };
        self.policy.step(&inputs);
        let mut targets = *self.policy.targets();
        targets.seq = self.seq;
        targets.stamp_ns = ctx.now_ns;
        Ok(self.targets_out.publish(&targets)?)
    }
}

impl Traced for PolicyTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        vec![(
            self.targets_out.topic().to_string(),
            self.targets_out.trace(),
        )]
    }
}
