//! The hardware abstraction layer: what a robot backend offers the services.
//!
//! A backend is split in two halves at start-up, so each can live on its own thread:
//! - [`RobotHal`], owned by the PD service: read the state, apply torques or PD set-points,
//!   advance (a simulator steps physics here; a robot does nothing), report capabilities;
//! - [`CameraHal`], owned by the camera task: capture an RGB-D frame into a buffer the caller
//!   provides (a shared-memory sample, so frames are never copied).
//!
//! Nothing here knows about any particular simulator or SDK, nor about the schedule: the
//! backend is told how long to advance, never when.
//!
//! ```
//! use doggy_hal::{Actuation, RobotHal};
//! use doggy_contract::{LowState, NUM_JOINTS};
//!
//! // One PD tick, written against the trait only.
//! fn pd_tick(hal: &mut dyn RobotHal, state: &mut LowState, tau: &[f32; NUM_JOINTS])
//!     -> Result<(), doggy_hal::HalError> {
//!     // Every backend says how old the state is; 100 ms is too old to control with.
//!     hal.read_state(state)?.check(100_000_000)?;
//!     hal.apply(Actuation::Torque(tau))?;
//!     hal.advance(2_000_000)
//! }
//!
//! // The fake backend of the tests: a frozen state source goes stale in robot time.
//! let mut fake = doggy_hal::fake::FakeRobot::new();
//! let mut state = LowState::default();
//! assert!(pd_tick(&mut fake, &mut state, &[0.0; NUM_JOINTS]).is_ok());
//! fake.freeze(true);
//! for _ in 0..51 {
//!     fake.advance(2_000_000).unwrap();
//! }
//! let err = pd_tick(&mut fake, &mut state, &[0.0; NUM_JOINTS]).unwrap_err();
//! assert!(matches!(err, doggy_hal::HalError::StateStale { .. }), "{err}");
//! ```
#![forbid(unsafe_code)]

use doggy_contract::{CameraFrame, CameraHeader, GroundTruth, JointTargets, LowState, NUM_JOINTS};

pub mod fake;

/// What went wrong talking to the robot. Backends give the detail in the message.
#[derive(Debug, thiserror::Error)]
pub enum HalError {
    /// The robot or simulator could not be brought up (bad model, missing names, no link).
    #[error("backend setup failed: {0}")]
    Setup(String),
    /// No fresh state could be read (link down, timeout, simulator diverged).
    #[error("robot state unavailable: {0}")]
    StateUnavailable(String),
    /// The newest state is older than allowed (the robot stopped publishing, a simulator was
    /// paused). Carries numbers only, so that building it never allocates on the hot path.
    #[error("robot state stale: the newest is {:.1} ms old (limit {:.1} ms)", *age_ns as f64 * 1e-6, *limit_ns as f64 * 1e-6)]
    StateStale {
        /// Age of the newest state, ns of robot time.
        age_ns: u64,
        /// The limit it broke, ns.
        limit_ns: u64,
    },
    /// The command was refused (wrong actuation kind for this backend, non-finite values).
    #[error("command rejected: {0}")]
    CommandRejected(String),
    /// The simulator reported an error while advancing.
    #[error("simulation error: {0}")]
    Simulation(String),
    /// A camera frame could not be produced.
    #[error("camera error: {0}")]
    Camera(String),
}

/// How torques reach the joints.
#[derive(Debug, Clone, Copy)]
pub enum Actuation<'a> {
    /// Joint torques in N·m, contract order. The backend clamps to its torque limits.
    Torque(&'a [f32; NUM_JOINTS]),
    /// Position/velocity set-points with gains, for backends whose motor drivers run the PD
    /// (the Go2's do, at a higher rate than the PD service).
    PdSetpoints(&'a JointTargets),
}

/// Static facts about a backend, reported once.
#[derive(Debug, Clone, PartialEq)]
pub struct Capabilities {
    /// Backend name as given on the command line (`mujoco`, `go2`).
    pub backend: &'static str,
    /// True for simulators: `advance` moves time, and ground truth exists.
    pub simulated: bool,
    /// True when a [`CameraHal`] is available.
    pub has_camera: bool,
    /// True when [`Actuation::PdSetpoints`] is accepted.
    pub accepts_pd_setpoints: bool,
    /// The PD law runs in the motor drivers: the PD loop sends set-points (q*, kp, kd, τ_ff)
    /// rather than a torque, so that a host that dies or freezes leaves its last command as a
    /// position hold, not a stale torque (the Go2 with `actuation = "pd_setpoints"`). Implies
    /// `accepts_pd_setpoints`.
    pub pd_on_motors: bool,
    /// Torque limit per joint, N·m (the smaller of the motor's and any configured cap).
    pub torque_limit: [f32; NUM_JOINTS],
    /// Joint position range per joint, rad (lower, upper).
    pub joint_range: [(f32, f32); NUM_JOINTS],
    /// Joint velocity limit per joint, rad/s.
    pub velocity_limit: [f32; NUM_JOINTS],
}

/// How fresh a state from [`RobotHal::read_state`] is, on the backend's robot clock
/// (simulated time for a simulator; the backend's monotonic clock for a real robot).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Freshness {
    /// When the robot measured this state, ns on the robot clock. Grows with every new
    /// measurement; equal to the previous read's when nothing new arrived.
    pub measured_ns: u64,
    /// Robot time between that measurement and this read, ns.
    pub age_ns: u64,
}

impl Freshness {
    /// A state measured just now, at `now_ns`.
    pub fn fresh(now_ns: u64) -> Self {
        Self {
            measured_ns: now_ns,
            age_ns: 0,
        }
    }

    /// [`HalError::StateStale`] when the state is older than `limit_ns`.
    pub fn check(self, limit_ns: u64) -> Result<Self, HalError> {
        if self.age_ns > limit_ns {
            Err(HalError::StateStale {
                age_ns: self.age_ns,
                limit_ns,
            })
        } else {
            Ok(self)
        }
    }
}

/// The robot side of a backend. Owned by the PD service, called once per PD tick.
///
/// Implementations must not allocate or block in these calls once running: they are on the
/// 500 Hz hot path.
pub trait RobotHal: Send {
    /// Static facts about the robot.
    fn capabilities(&self) -> &Capabilities;

    /// Fill the proprioceptive fields of `state` (q, dq, tau_est, imu, foot_force,
    /// base_lin_vel) from the newest measurement, and say when it was measured and how old it
    /// is now. A backend whose source went quiet returns the last measurement with its true,
    /// growing age — never as fresh: the caller judges the age against its limit
    /// ([`Freshness::check`]; the PD loop's `[safety] max_state_age_ms`). Sequence numbers and
    /// the executor's stamps are the caller's business.
    fn read_state(&mut self, state: &mut LowState) -> Result<Freshness, HalError>;

    /// Set what the joints should do until the next call.
    fn apply(&mut self, actuation: Actuation<'_>) -> Result<(), HalError>;

    /// Let `dt_ns` of robot time pass. A simulator steps physics here; a real robot returns
    /// at once (its time passes by itself).
    fn advance(&mut self, dt_ns: u64) -> Result<(), HalError>;

    /// Simulation ground truth, where the backend has it. Returns false on a real robot.
    fn ground_truth(&self, _truth: &mut GroundTruth) -> bool {
        false
    }

    /// The PD loop's safety supervisor, every tick before [`RobotHal::apply`]: the cause of
    /// the latched trip, or `None`. The damping command that follows already reaches the
    /// joints of a backend that applies what it is given, so the default does nothing; a
    /// backend with phases of its own (the Go2's deploy machine stands the robot up by itself)
    /// must damp in every phase while this is `Some`.
    fn safety_latched(&mut self, _cause: Option<doggy_contract::SafetyCause>) {}

    /// At the end of the run (from the PD task's `Task::report`, before the backend
    /// is dropped): hand what the backend measured to the run's summaries (the simulator's
    /// physics time). A backend that measures on until it is dropped (the Go2's exit damping)
    /// hands its figures over then instead.
    fn report(&mut self, _out: &doggy_observe::Summaries) {}
}

/// The camera side of a backend. Owned by the camera task, on its own thread.
pub trait CameraHal: Send {
    /// The frame geometry this camera produces (width, height, intrinsics, depth scale);
    /// sequence and time fields are zero.
    fn header(&self) -> CameraHeader;

    /// Capture the scene as it is now into `frame` (header geometry, colour and depth).
    /// A simulator renders the newest state snapshot; a real camera returns its newest frame.
    /// Returns the capture time on the executor clock if the backend knows it better than the
    /// caller (a real camera's exposure time), else `None`.
    fn capture(&mut self, frame: &mut CameraFrame) -> Result<Option<u64>, HalError>;

    /// Whether a frame is there to capture this tick: a simulator renders one whenever asked;
    /// a real camera has one only when a new frame has arrived since the last capture (the
    /// camera task then skips the tick rather than send the old one again).
    fn frame_ready(&mut self) -> Result<bool, HalError> {
        Ok(true)
    }

    /// When the frame just captured at `capture_ns` may be delivered (capture plus the
    /// modelled transport and processing latency), ns on the executor clock. Ready times
    /// never decrease from one frame to the next: a camera pipeline delivers frames in order.
    /// A real camera returns `capture_ns` (its latency is real).
    fn modelled_ready_ns(&mut self, capture_ns: u64) -> u64 {
        capture_ns
    }

    /// Do the expensive one-time work of the first capture (driver contexts, shader
    /// compilation, a real camera's stream start) now, at start-up on the capturing thread,
    /// so that the schedule never pays it. The default does nothing.
    fn warm_up(&mut self) -> Result<(), HalError> {
        Ok(())
    }
}
