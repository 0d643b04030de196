//! The ground-truth perception task (simulation only): in the perception slot of the
//! schedule it reads the newest [`GroundTruth`] the PD loop published and passes it through
//! [`doggy_sensor_model::TruthPerception`] — the camera's field of view, an in-order latency
//! drawn once per run, noise and dropouts — and publishes what comes out as [`Target`], the
//! same topic and frame (gripper) the camera detector publishes. The policy cannot tell which
//! one it gets, apart from the detector's own errors. It is what `doggy-rt eval --perception
//! truth` and `doggy-rt start --perception truth` run, and what doggy-train trains on.
//!
//! ```no_run
//! use doggy_sensor_model::{CameraFov, TruthPerceptionConfig};
//! let ports = doggy_bus::Ports::open("doggy")?;
//! let task = doggy_truth_perception::TruthPerceptionTask::new(
//!     &ports, &TruthPerceptionConfig::default(), CameraFov::from_fovy(58.0, 640, 480), 7)?;
//! # Ok::<(), doggy_sched::TaskError>(())
//! ```
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use doggy_bus::{PortDecl, Ports, Publisher, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{topic, GroundTruth, Target};
use doggy_sched::{Task, TaskError, TickContext};
use doggy_sensor_model::{CameraFov, TruthCounters, TruthPerception, TruthPerceptionConfig};

/// The task: `GroundTruth` in, `Target` out.
pub struct TruthPerceptionTask {
    model: TruthPerception,
    truth_in: Subscriber<GroundTruth>,
    target_out: Publisher<Target>,
    truth: GroundTruth,
    have_truth: bool,
    target: Target,
}

impl TruthPerceptionTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[PortDecl::of::<GroundTruth>(topic::GROUND_TRUTH)],
        outputs: &[PortDecl::of::<Target>(topic::TARGET)],
    };

    /// Open the [`TruthPerceptionTask::PORTS`]; `fov` is the simulated camera's, `seed` the run's.
    pub fn new(
        ports: &Ports,
        cfg: &TruthPerceptionConfig,
        fov: CameraFov,
        seed: u64,
    ) -> Result<Self, TaskError> {
        let model = TruthPerception::new(cfg, fov, seed)
            .map_err(|e| TaskError::new(format!("[perception.truth]: {e}")))?;
        Ok(Self {
            model,
            truth_in: ports.subscriber(topic::GROUND_TRUTH)?,
            target_out: ports.publisher(topic::TARGET)?,
            truth: GroundTruth::default(),
            have_truth: false,
            target: Target::default(),
        })
    }

    /// Frames captured, delivered, skipped and detected so far.
    pub fn counters(&self) -> TruthCounters {
        self.model.counters()
    }
}

impl Task for TruthPerceptionTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        if self.truth_in.latest_into(&mut self.truth)? {
            self.have_truth = true;
        }
        if !self.have_truth {
            return Ok(()); // no simulator state yet
        }
        if self.model.tick(ctx.now_ns, &self.truth, &mut self.target) {
            self.target_out.publish(&self.target)?;
        }
        Ok(())
    }
}

impl Traced for TruthPerceptionTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        vec![(self.target_out.topic().to_string(), self.target_out.trace())]
    }
}
