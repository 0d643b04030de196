//! The camera service: one RGB-D frame per release, captured by the HAL's camera side
//! directly into a loaned shared-memory sample and sent without a copy.
//!
//! Each frame carries three stamps: `capture_ns` (the scene instant), `ready_ns` (capture
//! plus the backend's modelled latency, in frame order: the simulator's stand-in for a real
//! camera's transport delay; consumers must not use a frame before it) and `publish_ns` (when it was
//! actually sent). Rendering never runs on the PD thread: the simulator renders a state
//! snapshot here, on the camera task's own thread.
//!
//! ```
//! // Built on the camera task's own thread, from the backend's camera half.
//! // Its ports come from the run's graph; outside one, `Ports::open` puts each on the topic
//! // of its own name.
//! fn start(
//!     ports: &doggy_bus::Ports,
//!     camera: Box<dyn doggy_hal::CameraHal>,
//! ) -> Result<doggy_camera::CameraTask, doggy_sched::TaskError> {
//!     doggy_camera::CameraTask::new(ports, camera)
//! }
//! ```

use doggy_bus::{PortDecl, Ports, Publisher, TaskPorts, Trace, Traced};
use doggy_contract::{topic, CameraFrame};
use doggy_hal::CameraHal;
use doggy_sched::{Task, TaskError, TickContext};

/// The camera task.
pub struct CameraTask {
    camera: Box<dyn CameraHal>,
    frames_out: Publisher<CameraFrame>,
    seq: u64,
}

impl CameraTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[],
        outputs: &[PortDecl::of::<CameraFrame>(topic::CAMERA_FRAME)],
    };

    /// Open the frame publisher ([`CameraTask::PORTS`]) and warm the camera up (see
    /// [`CameraHal::warm_up`]); build it on the thread that runs it.
    pub fn new(ports: &Ports, mut camera: Box<dyn CameraHal>) -> Result<Self, TaskError> {
        camera
            .warm_up()
            .map_err(|e| TaskError::new(format!("camera warm-up: {e}")))?;
        let frames_out = ports.publisher(topic::CAMERA_FRAME)?;
        Ok(Self {
            camera,
            frames_out,
            seq: 0,
        })
    }
}

impl Task for CameraTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        if !self.camera.frame_ready()? {
            return Ok(());
        }
        let mut loan = self.frames_out.loan_zeroed()?;
        let frame = loan.payload_mut();
        let capture_ns = self.camera.capture(frame)?.unwrap_or(ctx.now_ns);
        let ready_ns = self.camera.modelled_ready_ns(capture_ns);
        // A real camera numbers its frames (a gap is a frame it lost); a simulator leaves it
        // to the task. Either way the numbers only rise.
        self.seq = frame.header.seq.max(self.seq + 1);
        let publish_ns = ctx.clock_ns();
        let h = &mut frame.header;
        h.seq = self.seq;
        h.capture_ns = capture_ns;
        h.publish_ns = publish_ns;
        h.ready_ns = ready_ns.max(publish_ns);
        Ok(self.frames_out.send(loan)?)
    }
}

impl Traced for CameraTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        vec![(self.frames_out.topic().to_string(), self.frames_out.trace())]
    }
}
