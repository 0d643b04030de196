//! The learned-policy task of doggy-rt: any legged_gym-style ONNX policy, deployed from a
//! declarative spec (`<name>.toml` beside `<name>.onnx`, see [`PolicySpec`]), run with tract.
//!
//! - [`PolicySpec::load`] parses and validates a spec; every error names the field.
//! - [`Policy`] is the pure part: observation building ([`ObservationBuilder`]), the model
//!   ([`OnnxPolicy`], inputs and outputs bound by name, shapes checked before anything runs,
//!   recurrent state carried and reset on demand), action scaling, joint-order mapping by
//!   name, clipping and limits, and the fallback on a non-finite output.
//! - [`PolicyTask`] wires it to the bus (newest `LowState`, `Target`, `Command` in;
//!   `JointTargets` out, stamped with the inputs they came from), after the optional stand
//!   ramp of doggy-stand.
//! - [`check`] is the conformance check behind `doggy-rt check --policy SPEC`.
//!
//! ```no_run
//! // What `doggy-rt check --policy SPEC` prints:
//! let report = doggy_policy::check("policies/doggybot_gru.toml").unwrap();
//! println!("{report}");
//! // What `doggy-rt start --policy SPEC` schedules (at `spec.period_ns()`):
//! let spec = doggy_policy::PolicySpec::load("policies/doggybot_gru.toml").unwrap();
//! let ports = doggy_bus::Ports::open("my-instance").unwrap();
//! let task = doggy_policy::PolicyTask::new(&ports, &spec).unwrap();
//! ```

mod check;
mod inputs;
mod model;
mod obs;
mod spec;
mod task;

pub use check::{check, check_recorded, check_spec, CheckReport, TermRange};
/// The observation geometry, defined once in [`doggy_control`] (re-exported here for the
/// policy's users: the training env, the spec checks).
pub use doggy_control::{projected_gravity, quat_rotate, quat_rotate_inverse};
pub use inputs::{read_input_log, InputLogError, InputLogWriter, InputRecord, INPUT_LOG_MAGIC};
pub use model::{OnnxPolicy, TensorInfo};
pub use obs::{Inputs, ObservationBuilder, TargetUse};
pub use spec::{
    go2_joint_range, FaultSpec, HistoryOrder, JointLimits, ModelSpec, PerJoint, PolicySpec,
    Resolved, Scale, StandSpec, StateSpec, Term, TermKind, TermSpec,
};
pub use task::PolicyTask;

use std::path::PathBuf;

use doggy_contract::{JointTargets, NUM_JOINTS};

/// Why a policy could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The spec file could not be read.
    #[error("cannot read policy spec `{path}`: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// OS error.
        reason: String,
    },
    /// The spec is not valid TOML for a spec (unknown field, wrong type …).
    #[error("policy spec `{path}`: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (names the key and line).
        reason: String,
    },
    /// A field has a value that makes no sense.
    #[error("policy spec field `{field}`: {expected}")]
    Spec {
        /// Field path, e.g. `observation[3].scale`.
        field: String,
        /// What was expected and what was found.
        expected: String,
    },
    /// The ONNX model could not be loaded or optimised.
    #[error("policy model `{path}`: {reason}")]
    Model {
        /// The ONNX file.
        path: PathBuf,
        /// tract's message.
        reason: String,
    },
    /// The model's inputs or outputs do not match the spec.
    #[error("policy model shapes do not match the spec: {0}")]
    Shape(String),
    /// Running the model failed.
    #[error("policy model run failed: {0}")]
    Run(String),
}

impl PolicyError {
    pub(crate) fn spec(field: &str, expected: impl Into<String>) -> Self {
        PolicyError::Spec {
            field: field.to_string(),
            expected: expected.into(),
        }
    }
}

/// What one [`Policy::step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// The model produced finite actions and they were applied.
    pub ok: bool,
    /// The policy is latched in damping (too many bad steps in a row).
    pub damping: bool,
    /// What the observation used from the target stream.
    pub target: TargetUse,
}

/// Counters of a policy's life.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PolicyCounters {
    /// Steps run.
    pub steps: u64,
    /// Steps whose output was not finite (or whose run failed): targets held or damping.
    pub faults: u64,
    /// Steps whose model run returned an error (included in `faults`).
    pub run_errors: u64,
    /// Times the policy latched into damping.
    pub damping_latches: u64,
    /// Resets (on demand, at hand-over from the stand ramp).
    pub resets: u64,
}

/// A spec's model with its observation builder and action mapping: observations in,
/// [`JointTargets`] out. No bus, no clock: tests and the check drive it directly.
pub struct Policy {
    spec: PolicySpec,
    resolved: Resolved,
    builder: ObservationBuilder,
    model: OnnxPolicy,
    obs: Vec<f32>,
    action: [f32; NUM_JOINTS],
    targets: JointTargets,
    last_good: [f32; NUM_JOINTS],
    consecutive_faults: u32,
    damping: bool,
    counters: PolicyCounters,
}

impl Policy {
    /// Validate the spec and load its model (shapes checked).
    pub fn new(spec: &PolicySpec) -> Result<Self, PolicyError> {
        let resolved = spec.resolve()?;
        let builder =
            ObservationBuilder::new(&resolved, spec.observation_clip, spec.target_max_age_s);
        let model = OnnxPolicy::load(spec, resolved.obs_len)?;
        let mut targets = JointTargets::default();
        let mut last_good = [0.0; NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            let c = resolved.to_contract[j];
            targets.kp[c] = resolved.kp[j];
            targets.kd[c] = resolved.kd[j];
            last_good[c] = resolved.default_pos[j].clamp(resolved.lower[j], resolved.upper[j]);
        }
        targets.q = last_good;
        Ok(Self {
            obs: vec![0.0; resolved.obs_len],
            spec: spec.clone(),
            resolved,
            builder,
            model,
            action: [0.0; NUM_JOINTS],
            targets,
            last_good,
            consecutive_faults: 0,
            damping: false,
            counters: PolicyCounters::default(),
        })
    }

    /// Load a spec file and its model.
    pub fn load(spec_path: impl AsRef<std::path::Path>) -> Result<Self, PolicyError> {
        Self::new(&PolicySpec::load(spec_path)?)
    }

    /// The spec.
    pub fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    /// The resolved spec (policy-order arrays, terms).
    pub fn resolved(&self) -> &Resolved {
        &self.resolved
    }

    /// The model.
    pub fn model(&self) -> &OnnxPolicy {
        &self.model
    }

    /// The last observation vector.
    pub fn observation(&self) -> &[f32] {
        &self.obs
    }

    /// The last applied action (policy order, clipped, before scaling).
    pub fn action(&self) -> &[f32; NUM_JOINTS] {
        &self.action
    }

    /// The targets of the last step (q, dq, kp, kd, tau_ff in contract order; stamps of the
    /// inputs; `seq` and `stamp_ns` are the publisher's).
    pub fn targets(&self) -> &JointTargets {
        &self.targets
    }

    /// Counters.
    pub fn counters(&self) -> PolicyCounters {
        self.counters
    }

    /// (label, offset, length) of every term in the observation vector.
    pub fn layout(&self) -> Vec<(String, usize, usize)> {
        let mut off = 0;
        self.resolved
            .terms
            .iter()
            .map(|t| {
                let n = t.size * t.history;
                off += n;
                (t.label.clone(), off - n, n)
            })
            .collect()
    }

    /// Run the model `steps` times on a zero observation, then forget what it did (states,
    /// histories; counters untouched). Done at start-up on the thread that will run the
    /// policy, so that every buffer the engine needs per step exists before the first real
    /// tick (see `doggy-pool-alloc`).
    pub fn warm_up(&mut self, steps: usize) {
        self.obs.fill(0.0);
        let mut raw = [0.0f32; NUM_JOINTS];
        for _ in 0..steps {
            let _ = self.model.step(&self.obs, &mut raw);
        }
        self.model.reset();
        self.builder.reset();
    }

    /// Forget recurrent state, histories, previous action and target; leave damping.
    pub fn reset(&mut self) {
        self.builder.reset();
        self.model.reset();
        self.action = [0.0; NUM_JOINTS];
        self.consecutive_faults = 0;
        self.damping = false;
        self.counters.resets += 1;
    }

    /// One policy step from the newest inputs. Never panics on bad numbers: a non-finite
    /// output (or a failed run) holds the last good targets for `fault.hold_steps` steps, then
    /// latches damping (kp 0, kd `fault.damping_kd`) until [`Policy::reset`].
    pub fn step(&mut self, inputs: &Inputs) -> StepOutcome {
        self.counters.steps += 1;
        let target = self.builder.build(inputs, &mut self.obs);
        self.targets.state_seq = inputs.state.seq;
        self.targets.state_stamp_ns = inputs.state.stamp_ns;
        self.targets.target_capture_ns = target.capture_ns;
        self.targets.target_publish_ns = target.publish_ns;
        let mut raw = [0.0f32; NUM_JOINTS];
        let ok = if self.damping {
            false
        } else {
            match self.model.step(&self.obs, &mut raw) {
                Ok(ok) => ok,
                Err(_) => {
                    self.counters.run_errors += 1;
                    false
                }
            }
        };
        if ok {
            self.consecutive_faults = 0;
            self.resolved.apply_action(
                &raw,
                self.spec.action_clip,
                &mut self.action,
                &mut self.targets,
            );
            self.last_good = self.targets.q;
            self.builder.set_previous_action(&self.action);
        } else {
            if !self.damping {
                self.counters.faults += 1;
                self.consecutive_faults += 1;
            }
            if !self.damping && self.consecutive_faults > self.spec.fault.hold_steps {
                self.damping = true;
                self.counters.damping_latches += 1;
            }
            if self.damping {
                self.targets.q = inputs.state.q;
                self.targets.kp = [0.0; NUM_JOINTS];
                self.targets.kd = [self.spec.fault.damping_kd; NUM_JOINTS];
            } else {
                self.targets.q = self.last_good;
            }
        }
        self.targets.dq = [0.0; NUM_JOINTS];
        self.targets.tau_ff = [0.0; NUM_JOINTS];
        StepOutcome {
            ok,
            damping: self.damping,
            target,
        }
    }
}
