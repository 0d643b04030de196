//! The perception task: reads camera frames in place from shared memory and publishes the
//! ball as a [`Target`] in the gripper frame, stamped with the frame's capture time.
//!
//! Frames are received without a copy, held until their `ready_ns` (the modelled camera
//! latency) has passed, and the newest ready frame is used. The [`Pipeline`] then runs the
//! paper's detector on the frame in place ([`detector`]: HSV threshold, biggest contour,
//! near-half median of the valid depths inside it), deprojects the ball with the frame's
//! intrinsics ([`geometry`]), filters depth jumps ([`track`]) and maps the result to the
//! gripper frame with the configured camera→gripper transform ([`config`]).
//!
//! ```no_run
//! let ports = doggy_bus::Ports::open("doggy").unwrap();
//! let task = doggy_perception::PerceptionTask::new(&ports).unwrap();
//! let cfg: doggy_perception::PerceptionConfig = toml::from_str("search_window_px = 200").unwrap();
//! let tuned = doggy_perception::PerceptionTask::with_config(&ports, &cfg).unwrap();
//! # let _ = (task, tuned);
//! ```

use std::collections::VecDeque;

use doggy_bus::{PortDecl, Ports, Publisher, Sample, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{topic, CameraFrame, Target};
use doggy_sched::{Task, TaskError, TickContext};

pub mod calibrate;
pub mod config;
pub mod detector;
mod error;
pub mod evaluate;
pub mod geometry;
pub mod pipeline;
pub mod track;

pub use config::{DepthStatistic, PerceptionConfig};
pub use error::PerceptionError;
pub use pipeline::{Output, Pipeline, PipelineStats};

/// Frames received but not yet ready, at most (the service's borrow limit).
const MAX_PENDING: usize = 4;

/// The perception task.
pub struct PerceptionTask {
    frames_in: Subscriber<CameraFrame>,
    target_out: Publisher<Target>,
    pending: VecDeque<Sample<CameraFrame>>,
    target: Target,
    pipeline: Pipeline,
    frames_used: u64,
    frames_dropped: u64,
}

impl PerceptionTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[PortDecl::of::<CameraFrame>(topic::CAMERA_FRAME)],
        outputs: &[PortDecl::of::<Target>(topic::TARGET)],
    };

    /// Open the [`PerceptionTask::PORTS`], with the default [`PerceptionConfig`].
    pub fn new(ports: &Ports) -> Result<Self, TaskError> {
        Self::with_config(ports, &PerceptionConfig::default())
    }

    /// Open the [`PerceptionTask::PORTS`]; the detector and filter as `config` says (validated
    /// here; its working images are allocated here, not per frame).
    pub fn with_config(ports: &Ports, config: &PerceptionConfig) -> Result<Self, TaskError> {
        let pipeline = Pipeline::new(config)?;
        if config.opencv_threads > 0 {
            opencv::core::set_num_threads(config.opencv_threads)
                .map_err(|e| TaskError::new(format!("opencv: {e}")))?;
        }
        Ok(Self {
            // Frames may come from a camera driver in another process: geometry outside the
            // fixed buffers would make the detector read past them.
            frames_in: ports
                .subscriber(topic::CAMERA_FRAME)?
                .checked(|f: &CameraFrame| {
                    doggy_safety::wire::check_camera_header(&f.header).is_ok()
                }),
            target_out: ports.publisher(topic::TARGET)?,
            pending: VecDeque::with_capacity(MAX_PENDING),
            target: Target::default(),
            pipeline,
            frames_used: 0,
            frames_dropped: 0,
        })
    }

    /// Frames processed and frames dropped unprocessed (superseded by a newer ready frame, or
    /// more in flight than can be held).
    pub fn frame_counts(&self) -> (u64, u64) {
        (self.frames_used, self.frames_dropped)
    }

    /// The pipeline's counters (blobs, reported, bad/stale frames, window use).
    pub fn stats(&self) -> PipelineStats {
        self.pipeline.stats()
    }
}

impl Task for PerceptionTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        while let Some(frame) = self.frames_in.receive()? {
            if self.pending.len() == MAX_PENDING {
                self.pending.pop_front();
                self.frames_dropped += 1;
            }
            self.pending.push_back(frame);
        }
        // The newest frame whose modelled latency has elapsed; older ready ones are stale.
        let mut ready = None;
        while self
            .pending
            .front()
            .is_some_and(|f| f.payload().header.ready_ns <= ctx.now_ns)
        {
            if ready.is_some() {
                self.frames_dropped += 1;
            }
            ready = self.pending.pop_front();
        }
        let Some(frame) = ready else { return Ok(()) };
        self.frames_used += 1;
        self.target.seq += 1;
        // In place: the detector reads the sample's shared memory.
        self.pipeline
            .fill_target(frame.payload(), ctx.now_ns, &mut self.target);
        drop(frame);
        self.target.publish_ns = ctx.clock_ns();
        Ok(self.target_out.publish(&self.target)?)
    }
}

impl Traced for PerceptionTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        vec![(self.target_out.topic().to_string(), self.target_out.trace())]
    }
}
