//! The perception task: reads camera frames in place from shared memory and publishes the
//! ball as a [`Target`] in the gripper frame, stamped with the frame's capture time.
//!
//! Frame handling is complete: frames are received without a copy, held until their
//! `ready_ns` (the modelled camera latency) has passed, and the newest ready frame is used.
//! The detector itself (HSV threshold, contours, median depth, jump filter) is the subject of
//! the perception issue; until it lands every frame is published as "not detected", which is
//! the safe answer for the policy.
//!
//! ```no_run
//! let task = doggy_perception::PerceptionTask::new("doggy").unwrap();
//! # let _ = task;
//! ```

use std::collections::VecDeque;

use doggy_bus::{Bus, Publisher, Sample, Subscriber, Trace, Traced};
use doggy_contract::{CameraFrame, Target};
use doggy_sched::{Task, TaskError, TickContext};

/// Frames received but not yet ready, at most (the service's borrow limit).
const MAX_PENDING: usize = 4;

/// The perception task.
pub struct PerceptionTask {
    frames_in: Subscriber<CameraFrame>,
    target_out: Publisher<Target>,
    pending: VecDeque<Sample<CameraFrame>>,
    target: Target,
    frames_used: u64,
    frames_dropped: u64,
    _bus: Bus,
}

impl PerceptionTask {
    /// Open the ports on `instance`.
    pub fn new(instance: &str) -> Result<Self, TaskError> {
        let bus = Bus::open(instance).map_err(|e| TaskError::new(e.to_string()))?;
        let err = |e: doggy_bus::BusError| TaskError::new(e.to_string());
        Ok(Self {
            frames_in: bus.subscriber().map_err(err)?,
            target_out: bus.publisher().map_err(err)?,
            pending: VecDeque::with_capacity(MAX_PENDING),
            target: Target::default(),
            frames_used: 0,
            frames_dropped: 0,
            _bus: bus,
        })
    }

    /// Frames processed and frames dropped unprocessed (superseded by a newer ready frame, or
    /// more in flight than can be held).
    pub fn frame_counts(&self) -> (u64, u64) {
        (self.frames_used, self.frames_dropped)
    }
}

impl Task for PerceptionTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        let err = |e: doggy_bus::BusError| TaskError::new(e.to_string());
        while let Some(frame) = self.frames_in.receive().map_err(err)? {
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
        let header = frame.payload().header;
        self.frames_used += 1;
        self.target.seq += 1;
        self.target.frame_seq = header.seq;
        self.target.capture_ns = header.capture_ns;
        self.target.detected = 0;
        self.target.confidence = 0.0;
        self.target.position = [0.0; 3];
        self.target.publish_ns = ctx.clock_ns();
        self.target_out.publish(&self.target).map_err(err)
    }
}

impl Traced for PerceptionTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        vec![(self.target_out.topic().to_string(), self.target_out.trace())]
    }
}
