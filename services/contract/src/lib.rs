//! The message contract of doggy-rt: every payload that crosses a service boundary.
//!
//! This crate is the only place a message type is defined. HAL backends, services, the
//! runtime's report collector and external tools all use these types, so they agree byte for
//! byte. Every payload is `#[repr(C)]` plain old data ([`bytemuck::Pod`]) and a [`Message`]:
//! an explicit type name, so a subscriber in another process (or another crate) matches it,
//! and the topic it travels on by default. The contract knows nothing of the transport:
//! `doggy-bus` adds what iceoryx2 needs (its `ZeroCopySend` marker, service sizing), and the
//! runtime's graph decides which topic each task's port is wired to.
//!
//! Joint order is fixed: [`JOINT_NAMES`] (FL, FR, RL, RR; hip, thigh, calf each — the
//! URDF/legged_gym order). Backends and policies with another order map **by name** at the
//! edge, never by position.
//!
//! ```
//! use doggy_contract::{LowState, JointTargets, joint_index, NUM_JOINTS};
//! let mut targets = JointTargets::default();
//! targets.q[joint_index("FR_calf").unwrap()] = -1.5;
//! assert_eq!(targets.q.len(), NUM_JOINTS);
//! assert_eq!(LowState::default().imu.quat, [1.0, 0.0, 0.0, 0.0]);
//! ```
#![forbid(unsafe_code)]

use bytemuck::{Pod, Zeroable};

/// Bumped whenever any payload's layout or meaning changes. Services are opened with this
/// value as a required attribute, so a runtime and a tool built from different contracts
/// refuse to talk instead of misreading each other's bytes.
pub const CONTRACT_VERSION: u32 = 4;

/// Number of actuated joints of the Go2.
pub const NUM_JOINTS: usize = 12;
/// Number of feet.
pub const NUM_FEET: usize = 4;

/// The contract's joint order. Index `i` of every per-joint array means `JOINT_NAMES[i]`.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "FL_hip", "FL_thigh", "FL_calf", "FR_hip", "FR_thigh", "FR_calf", "RL_hip", "RL_thigh",
    "RL_calf", "RR_hip", "RR_thigh", "RR_calf",
];

/// The contract's foot order (same leg order as the joints).
pub const FOOT_NAMES: [&str; NUM_FEET] = ["FL", "FR", "RL", "RR"];

/// Index of a joint in the contract order, by its name.
pub fn joint_index(name: &str) -> Option<usize> {
    JOINT_NAMES.iter().position(|n| *n == name)
}

/// Topics of the runtime. The service name is `<instance>/<topic>`.
pub mod topic {
    /// [`crate::LowState`], published by the PD service every PD tick.
    pub const LOW_STATE: &str = "low_state";
    /// [`crate::JointTargets`], published by the policy task.
    pub const JOINT_TARGETS: &str = "joint_targets";
    /// [`crate::CameraFrame`], published by the camera side of the HAL.
    pub const CAMERA_FRAME: &str = "camera_frame";
    /// [`crate::Target`], published by perception.
    pub const TARGET: &str = "target";
    /// [`crate::Command`], published by an operator or remote.
    pub const COMMAND: &str = "command";
    /// [`crate::TaskTiming`], one sample per task tick.
    pub const TELEMETRY: &str = "telemetry";
    /// [`crate::GroundTruth`], simulation only; read by tests and reports, never by a policy.
    pub const GROUND_TRUTH: &str = "ground_truth";
    /// [`crate::SafetyStatus`], published by the PD service when its safety state changes.
    pub const SAFETY_STATUS: &str = "safety_status";
    /// [`crate::SafetyReset`], published by an operator to clear a latched safety trip.
    pub const SAFETY_RESET: &str = "safety_reset";
}

/// IMU reading in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct Imu {
    /// Orientation of the base in the world, quaternion (w, x, y, z).
    pub quat: [f32; 4],
    /// Angular velocity, body frame, rad/s.
    pub gyro: [f32; 3],
    /// Specific force (accelerometer), body frame, m/s² (≈ +9.81 z at rest).
    pub accel: [f32; 3],
}

impl Default for Imu {
    fn default() -> Self {
        Self {
            quat: [1.0, 0.0, 0.0, 0.0],
            gyro: [0.0; 3],
            accel: [0.0; 3],
        }
    }
}

/// The robot's proprioceptive state, published by the PD service once per PD tick.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct LowState {
    /// Sequence number of this message on its service (starts at 1).
    pub seq: u64,
    /// PD tick that produced this state.
    pub tick: u64,
    /// Time the state was read from the robot, ns on the executor clock
    /// (CLOCK_MONOTONIC in real time, virtual time in lockstep).
    pub stamp_ns: u64,
    /// Joint positions, rad, contract order.
    pub q: [f32; NUM_JOINTS],
    /// Joint velocities, rad/s.
    pub dq: [f32; NUM_JOINTS],
    /// Estimated joint torques, N·m (what was applied, after clamping, in sim).
    pub tau_est: [f32; NUM_JOINTS],
    /// IMU.
    pub imu: Imu,
    /// Foot contact normal force, N, [`FOOT_NAMES`] order.
    pub foot_force: [f32; NUM_FEET],
    /// Base linear velocity in the body frame, m/s, when the backend can estimate it.
    pub base_lin_vel: [f32; 3],
    /// 1 when `base_lin_vel` is meaningful (simulation, or a state estimator), else 0.
    pub base_lin_vel_valid: u8,
    /// What the PD loop did with the joints in the tick that published this state:
    /// - `0` following the policy's joint targets;
    /// - `1` damping (kp 0, kd from `[safety] damping_kd`, or `[pd] idle_kd` before the first
    ///   targets): a safety trip or watchdog (latched until a [`SafetyReset`]; the cause is in
    ///   the latest [`SafetyStatus`]), or no targets received yet (cause [`SafetyCause::None`]);
    /// - `2` holding the last targets because they went stale (fresh targets resume `0`).
    pub damping: u8,
    _pad: [u8; 2],
}

/// What the PD loop should track, published by the policy task.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct JointTargets {
    /// Sequence number on this service (starts at 1).
    pub seq: u64,
    /// Time the targets were published, executor clock, ns.
    pub stamp_ns: u64,
    /// `LowState::seq` of the state the targets were computed from (0: none yet).
    pub state_seq: u64,
    /// `LowState::stamp_ns` of that state.
    pub state_stamp_ns: u64,
    /// `Target::capture_ns` of the newest target observation used (0: none).
    pub target_capture_ns: u64,
    /// `Target::publish_ns` of that observation (0: none).
    pub target_publish_ns: u64,
    /// Desired joint positions q*, rad.
    pub q: [f32; NUM_JOINTS],
    /// Desired joint velocities, rad/s (usually 0).
    pub dq: [f32; NUM_JOINTS],
    /// Position gain per joint, N·m/rad.
    pub kp: [f32; NUM_JOINTS],
    /// Velocity gain per joint, N·m·s/rad.
    pub kd: [f32; NUM_JOINTS],
    /// Feed-forward torque, N·m.
    pub tau_ff: [f32; NUM_JOINTS],
}

/// Width of [`CameraFrame`] images.
pub const CAMERA_WIDTH: usize = 640;
/// Height of [`CameraFrame`] images.
pub const CAMERA_HEIGHT: usize = 480;
/// Pixels per frame.
pub const CAMERA_PIXELS: usize = CAMERA_WIDTH * CAMERA_HEIGHT;

/// Geometry and time of one RGB-D frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct CameraHeader {
    /// Sequence number on this service (starts at 1).
    pub seq: u64,
    /// When the scene was captured (exposure), executor clock, ns.
    pub capture_ns: u64,
    /// Earliest time a consumer may use the frame, executor clock, ns: capture plus the
    /// modelled camera latency in simulation (consumers must not look earlier), the arrival
    /// time for a real camera.
    pub ready_ns: u64,
    /// When the frame was actually sent on the bus, executor clock, ns.
    pub publish_ns: u64,
    /// Valid width in pixels (≤ [`CAMERA_WIDTH`]).
    pub width: u32,
    /// Valid height in pixels (≤ [`CAMERA_HEIGHT`]).
    pub height: u32,
    /// Pinhole intrinsics, pixels; image x to the right, y down, optical axis z forward.
    pub fx: f32,
    /// See `fx`.
    pub fy: f32,
    /// Principal point x.
    pub cx: f32,
    /// Principal point y.
    pub cy: f32,
    /// Metres per depth unit (0.001: depth in mm). Depth 0 means "no measurement".
    pub depth_scale: f32,
    _pad: u32,
}

/// Metres per depth unit of the frames doggy-rt's cameras produce: millimetres.
pub const DEPTH_SCALE_MM: f32 = 0.001;

impl CameraHeader {
    /// Geometry for a frame of `width`×`height` from a camera with vertical field of view
    /// `fovy_deg` (degrees): square pixels, principal point at the image centre with pixel
    /// centres at integer coordinates, depth in millimetres; sequence and time fields zero.
    pub fn pinhole(width: u32, height: u32, fovy_deg: f64) -> CameraHeader {
        let fy = (height as f64 / 2.0) / (fovy_deg.to_radians() / 2.0).tan();
        CameraHeader {
            width,
            height,
            fx: fy as f32,
            fy: fy as f32,
            cx: (width as f32 - 1.0) / 2.0,
            cy: (height as f32 - 1.0) / 2.0,
            depth_scale: DEPTH_SCALE_MM,
            ..CameraHeader::default()
        }
    }
}

/// One RGB-D frame, sent zero-copy (~1.5 MB). Rows are top-down; colour is BGR8, row-major;
/// depth is u16 along the optical axis, aligned to colour.
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
#[repr(C)]
pub struct CameraFrame {
    /// Geometry and timing.
    pub header: CameraHeader,
    /// BGR8 pixels, `width * height * 3` bytes used.
    pub bgr: [u8; CAMERA_PIXELS * 3],
    /// Depth, `width * height` values used, in `depth_scale` units.
    pub depth: [u16; CAMERA_PIXELS],
}

/// The ball as perception sees it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct Target {
    /// Sequence number on this service (starts at 1).
    pub seq: u64,
    /// Capture time of the frame it came from, executor clock, ns.
    pub capture_ns: u64,
    /// When perception published it, executor clock, ns.
    pub publish_ns: u64,
    /// `CameraHeader::seq` of that frame (0: no frame).
    pub frame_seq: u64,
    /// Target position in the gripper ("end-effector") frame, m: x forward, y left, z up.
    pub position: [f32; 3],
    /// Confidence in [0, 1].
    pub confidence: f32,
    /// 1 when the ball was detected in this frame (or predicted across a short gap).
    pub detected: u8,
    _pad: [u8; 7],
}

/// Operator mode carried with a [`Command`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum CommandMode {
    /// Stand and hold; the policy's velocity command is ignored.
    #[default]
    Stand = 0,
    /// Run the policy with this velocity command.
    Walk = 1,
    /// Run the policy and let it chase and catch the target.
    Catch = 2,
    /// Operator stop: go to damping.
    Stop = 3,
}

impl CommandMode {
    /// Decode a wire byte; unknown values are rejected, not guessed.
    pub fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0 => Self::Stand,
            1 => Self::Walk,
            2 => Self::Catch,
            3 => Self::Stop,
            _ => return None,
        })
    }
}

/// Operator velocity command.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct Command {
    /// Sequence number on this service (starts at 1).
    pub seq: u64,
    /// Publish time, executor clock, ns.
    pub stamp_ns: u64,
    /// Forward velocity, body frame, m/s.
    pub vx: f32,
    /// Lateral velocity, body frame, m/s.
    pub vy: f32,
    /// Yaw rate, rad/s.
    pub yaw_rate: f32,
    /// A [`CommandMode`] as u8.
    pub mode: u8,
    _pad: [u8; 3],
}

/// Which scheduled task a [`TaskTiming`] sample describes.
pub const MAX_TASK_NAME: usize = 16;

/// Timing of one task tick, published by the executor after the tick.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct TaskTiming {
    /// Tick number of the task (starts at 0).
    pub tick: u64,
    /// Scheduled release time, executor clock, ns.
    pub release_ns: u64,
    /// When the task actually started, ns (== release in lockstep).
    pub start_ns: u64,
    /// When the tick finished, ns.
    pub end_ns: u64,
    /// Wall-clock execution time of the tick, ns (measured in both modes).
    pub exec_ns: u64,
    /// Deadline misses of this task so far.
    pub deadline_misses: u64,
    /// Releases skipped so far because a tick overran past its next release.
    pub skipped_releases: u64,
    /// Task name, NUL-padded ASCII.
    pub name: [u8; MAX_TASK_NAME],
}

impl TaskTiming {
    /// The task name as text.
    pub fn name(&self) -> &str {
        let end = self
            .name
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(MAX_TASK_NAME);
        std::str::from_utf8(&self.name[..end]).unwrap_or("?")
    }
}

/// Simulation ground truth, for tests and reports only. A policy must never subscribe to it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct GroundTruth {
    /// Sequence number on this service (starts at 1).
    pub seq: u64,
    /// Executor time of the state, ns.
    pub stamp_ns: u64,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Base position in the world, m.
    pub base_pos: [f32; 3],
    /// Base orientation (w, x, y, z).
    pub base_quat: [f32; 4],
    /// Base linear velocity in the world frame, m/s.
    pub base_lin_vel_world: [f32; 3],
    /// Ball centre in the world, m.
    pub ball_pos: [f32; 3],
    /// Ball velocity in the world, m/s.
    pub ball_vel: [f32; 3],
    /// Mouth site in the world, m.
    pub mouth_pos: [f32; 3],
    /// Ball centre in the gripper frame, m (what perception should report).
    pub ball_in_gripper: [f32; 3],
    /// Ball centre in the RGB-D camera's optical frame, m: x right, y down, z forward along
    /// the optical axis (what decides whether the camera can see it).
    pub ball_in_camera: [f32; 3],
    /// 1 while the ball is held in the mouth.
    pub caught: u8,
    _pad: [u8; 3],
}

/// `LowState::damping` / `SafetyStatus::mode`: following the joint targets.
pub const MODE_FOLLOWING: u8 = 0;
/// `LowState::damping` / `SafetyStatus::mode`: damping (kp 0).
pub const MODE_DAMPING: u8 = 1;
/// `LowState::damping` / `SafetyStatus::mode`: holding the last (stale) joint targets.
pub const MODE_HOLDING: u8 = 2;

/// Why the PD loop's safety supervisor damped the joints ([`SafetyStatus::cause`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum SafetyCause {
    /// Nothing tripped.
    #[default]
    None = 0,
    /// NaN or ∞ in the robot state (joints, IMU).
    NonFiniteState = 1,
    /// NaN or ∞ in the joint targets (q, dq, kp, kd, τ_ff).
    NonFiniteTarget = 2,
    /// A joint beyond its range plus the margin; value and limit in rad.
    JointPosition = 3,
    /// |q̇| beyond the velocity limit; rad/s.
    JointVelocity = 4,
    /// |τ_est| beyond the estimated-torque limit; N·m.
    TorqueEstimate = 5,
    /// The PD law asked for a torque beyond the limit × `[safety] command_torque_factor`; N·m.
    TorqueCommand = 6,
    /// A joint target outside the joint range plus the target margin; rad.
    TargetRange = 7,
    /// A gain below 0 or above `[safety] max_kp` / `max_kd`.
    Gain = 8,
    /// Base tilt beyond `[safety] max_tilt_deg`; degrees.
    Tilt = 9,
    /// IMU quaternion far from unit length; value is its norm.
    ImuInvalid = 10,
    /// No new joint targets for `[safety] damp_after_periods` policy periods; value and
    /// limit in ms.
    TargetsStale = 11,
    /// No usable robot state: the HAL's newest state is older than `[safety]
    /// max_state_age_ms` (value and limit: its age and the limit, ms), or the read failed
    /// (value: failed reads in a row).
    StateStale = 12,
    /// The PD loop kept missing its deadline; value is the late ticks in a row.
    Overrun = 13,
    /// Another task of the run failed (returned an error or panicked) and the run is
    /// stopping: the PD loop damps from its next tick until it is stopped last.
    TaskFailed = 14,
    /// An operator sent a Stop (`doggy-rt command stop`, teleop, the robot's remote): damping
    /// until an explicit `doggy-rt reset`, whatever commands follow.
    OperatorStop = 15,
}

impl SafetyCause {
    /// Decode a wire byte; unknown values are rejected, not guessed.
    pub fn from_u8(v: u8) -> Option<Self> {
        use SafetyCause::*;
        Some(match v {
            0 => None,
            1 => NonFiniteState,
            2 => NonFiniteTarget,
            3 => JointPosition,
            4 => JointVelocity,
            5 => TorqueEstimate,
            6 => TorqueCommand,
            7 => TargetRange,
            8 => Gain,
            9 => Tilt,
            10 => ImuInvalid,
            11 => TargetsStale,
            12 => StateStale,
            13 => Overrun,
            14 => TaskFailed,
            15 => OperatorStop,
            _ => return Option::None,
        })
    }

    /// Stable snake_case name for logs and reports.
    pub fn as_str(self) -> &'static str {
        use SafetyCause::*;
        match self {
            None => "none",
            NonFiniteState => "non_finite_state",
            NonFiniteTarget => "non_finite_target",
            JointPosition => "joint_position",
            JointVelocity => "joint_velocity",
            TorqueEstimate => "torque_estimate",
            TorqueCommand => "torque_command",
            TargetRange => "target_range",
            Gain => "gain",
            Tilt => "tilt",
            ImuInvalid => "imu_invalid",
            TargetsStale => "targets_stale",
            StateStale => "state_stale",
            Overrun => "overrun",
            TaskFailed => "task_failed",
            OperatorStop => "operator_stop",
        }
    }
}

/// `SafetyStatus::joint` when the cause concerns no single joint.
pub const NO_JOINT: u8 = u8::MAX;
/// Bytes of [`SafetyStatus::detail`].
pub const SAFETY_DETAIL_LEN: usize = 64;

/// The PD loop's safety state, published whenever it changes (a trip, hold entered or left,
/// a reset). Few messages: a subscriber sees every change.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct SafetyStatus {
    /// Sequence number on this service (starts at 1).
    pub seq: u64,
    /// Executor time of the change, ns.
    pub stamp_ns: u64,
    /// PD tick of the change.
    pub tick: u64,
    /// PD tick at which the latched trip happened (0 when not latched).
    pub trip_tick: u64,
    /// The value that tripped (units per [`SafetyCause`]).
    pub value: f32,
    /// The limit it crossed.
    pub limit: f32,
    /// Trips since start.
    pub trips: u32,
    /// A [`SafetyCause`] as u8 (of the latched trip, or of the hold).
    pub cause: u8,
    /// Joint index in the contract order, [`NO_JOINT`] when none.
    pub joint: u8,
    /// What the PD loop does now: [`MODE_FOLLOWING`], [`MODE_DAMPING`] or [`MODE_HOLDING`].
    pub mode: u8,
    /// 1 while a trip is latched (damping until a [`SafetyReset`]).
    pub latched: u8,
    /// Free text detail (the HAL's error for [`SafetyCause::StateStale`]), NUL-padded UTF-8.
    pub detail: [u8; SAFETY_DETAIL_LEN],
}

impl Default for SafetyStatus {
    fn default() -> Self {
        Self {
            seq: 0,
            stamp_ns: 0,
            tick: 0,
            trip_tick: 0,
            value: 0.0,
            limit: 0.0,
            trips: 0,
            cause: 0,
            joint: NO_JOINT,
            mode: MODE_FOLLOWING,
            latched: 0,
            detail: [0; SAFETY_DETAIL_LEN],
        }
    }
}

impl SafetyStatus {
    /// The cause, decoded (unknown bytes read as `None`).
    pub fn cause(&self) -> SafetyCause {
        SafetyCause::from_u8(self.cause).unwrap_or_default()
    }

    /// The joint's name, if any.
    pub fn joint_name(&self) -> Option<&'static str> {
        JOINT_NAMES.get(self.joint as usize).copied()
    }

    /// The detail text.
    pub fn detail(&self) -> &str {
        let end = self
            .detail
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(SAFETY_DETAIL_LEN);
        match std::str::from_utf8(&self.detail[..end]) {
            Ok(s) => s,
            Err(e) => std::str::from_utf8(&self.detail[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

/// Operator reset: clears a latched safety trip in the PD loop. The PD loop acts on a reset
/// whose `seq` it has not seen; if the fault is still there it trips again in the same tick.
/// After a reset the joints stay damped until *new* joint targets arrive. A reset while
/// nothing is latched is ignored.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct SafetyReset {
    /// Sequence number on this service (starts at 1).
    pub seq: u64,
    /// Publish time, executor clock, ns.
    pub stamp_ns: u64,
}

/// How many samples of a payload a transport keeps, and for how many ends: part of the
/// contract because it follows from how the payload is used (a 25 Hz reader of a 500 Hz
/// stream must be able to lag 20 samples; a 1.5 MB frame must not be buffered 64 deep).
/// Every opener of one topic must ask for the same or less; a graph may only enlarge it
/// (tools attach with the payload's own).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sizing {
    /// Samples a subscriber can hold unread before the oldest is dropped.
    pub subscriber_buffer: usize,
    /// Samples delivered to a late-joining subscriber.
    pub history: usize,
    /// Publishers allowed at once.
    pub max_publishers: usize,
    /// Subscribers allowed at once.
    pub max_subscribers: usize,
    /// Samples a publisher may hold loaned before sending (in-flight frames, say).
    pub max_loaned: usize,
    /// Samples a subscriber may hold received at once.
    pub max_borrowed: usize,
}

impl Sizing {
    /// Small messages: a few of each, a short buffer.
    pub const DEFAULT: Self = Self {
        subscriber_buffer: 4,
        history: 1,
        max_publishers: 4,
        max_subscribers: 8,
        max_loaned: 2,
        max_borrowed: 2,
    };
    /// A stream written at the PD or perception rate: readers that drain at 25 Hz (monitor,
    /// recorder) must not lose samples of a 500 Hz writer.
    pub const STREAM: Self = Self {
        subscriber_buffer: 64,
        ..Self::DEFAULT
    };
    /// Camera frames (1.5 MB): one writer, few readers, short buffers; a reader may hold up to
    /// 4 frames received but not yet ready (their modelled latency has not elapsed).
    pub const FRAMES: Self = Self {
        subscriber_buffer: 2,
        history: 0,
        max_publishers: 1,
        max_subscribers: 4,
        max_loaned: 2,
        max_borrowed: 4,
    };
    /// Telemetry: every task publishes its own timing.
    pub const TELEMETRY: Self = Self {
        subscriber_buffer: 256,
        max_publishers: 16,
        ..Self::DEFAULT
    };
}

/// A payload type of the contract.
///
/// [`Message::TYPE_NAME`] identifies the layout across processes and languages (a transport
/// refuses to connect two ends that disagree); [`Message::TOPIC`] is the topic the built-in
/// graph carries it on (a graph may wire a port to another topic, say a filter between
/// perception and the policy, but the payload stays the same, and so does its
/// [`Message::SIZING`]).
pub trait Message: Pod + std::fmt::Debug + 'static {
    /// Cross-process type name, `doggy::<Type>`.
    const TYPE_NAME: &'static str;
    /// Default topic (see [`topic`]).
    const TOPIC: &'static str;
    /// How a transport sizes any topic that carries it.
    const SIZING: Sizing = Sizing::DEFAULT;
    /// Contract version the type belongs to; a transport refuses peers of another.
    const VERSION: u32 = CONTRACT_VERSION;
}

macro_rules! messages {
    ($($ty:ident on $topic:expr, sized $sizing:expr;)*) => {
        $(impl Message for $ty {
            const TYPE_NAME: &'static str = concat!("doggy::", stringify!($ty));
            const TOPIC: &'static str = $topic;
            const SIZING: Sizing = $sizing;
        })*

        /// The sizing of the payload a contract topic carries by default ([`Message::TOPIC`]);
        /// `None` for a topic of no contract type.
        pub fn sizing_of_topic(topic: &str) -> Option<Sizing> {
            $(if topic == $topic {
                return Some($sizing);
            })*
            None
        }
    };
}

messages! {
    LowState on topic::LOW_STATE, sized Sizing::STREAM;
    JointTargets on topic::JOINT_TARGETS, sized Sizing::DEFAULT;
    CameraFrame on topic::CAMERA_FRAME, sized Sizing::FRAMES;
    Target on topic::TARGET, sized Sizing::STREAM;
    Command on topic::COMMAND, sized Sizing::DEFAULT;
    TaskTiming on topic::TELEMETRY, sized Sizing::TELEMETRY;
    GroundTruth on topic::GROUND_TRUTH, sized Sizing::STREAM;
    SafetyStatus on topic::SAFETY_STATUS, sized Sizing::STREAM;
    SafetyReset on topic::SAFETY_RESET, sized Sizing::DEFAULT;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_names_are_unique_and_indexable() {
        for (i, name) in JOINT_NAMES.iter().enumerate() {
            assert_eq!(joint_index(name), Some(i));
        }
        assert_eq!(joint_index("FL_knee"), None);
    }

    #[test]
    fn layouts_have_no_hidden_padding() {
        // Payloads are hashed byte for byte (trace_hash) and read by other processes:
        // every padding byte is an explicit, zeroed field.
        assert_eq!(
            std::mem::size_of::<LowState>(),
            8 * 3 + 4 * (12 * 3 + 10 + 4 + 3) + 4
        );
        assert_eq!(std::mem::size_of::<JointTargets>(), 8 * 6 + 4 * 12 * 5);
        assert_eq!(std::mem::size_of::<Target>(), 8 * 4 + 4 * 4 + 8);
        assert_eq!(std::mem::size_of::<Command>(), 8 * 2 + 4 * 3 + 4);
        assert_eq!(std::mem::size_of::<CameraHeader>(), 8 * 4 + 4 * 8);
        assert_eq!(
            std::mem::size_of::<CameraFrame>(),
            std::mem::size_of::<CameraHeader>() + CAMERA_PIXELS * 5
        );
        assert_eq!(std::mem::size_of::<GroundTruth>(), 8 * 3 + 4 * 25 + 4);
        assert_eq!(
            std::mem::size_of::<SafetyStatus>(),
            8 * 4 + 4 * 3 + 4 + SAFETY_DETAIL_LEN
        );
        assert_eq!(std::mem::size_of::<SafetyReset>(), 16);
    }

    #[test]
    fn command_mode_rejects_unknown_bytes() {
        assert_eq!(CommandMode::from_u8(2), Some(CommandMode::Catch));
        assert_eq!(CommandMode::from_u8(9), None);
    }

    #[test]
    fn safety_causes_round_trip_and_unknown_bytes_are_rejected() {
        for v in 0..=15u8 {
            let c = SafetyCause::from_u8(v).unwrap();
            assert_eq!(c as u8, v);
            assert!(!c.as_str().is_empty());
        }
        assert_eq!(SafetyCause::from_u8(16), None);
        let mut s = SafetyStatus::default();
        assert_eq!(s.joint_name(), None);
        s.joint = 2;
        assert_eq!(s.joint_name(), Some("FL_calf"));
        s.detail[..4].copy_from_slice(b"link");
        assert_eq!(s.detail(), "link");
    }

    #[test]
    fn type_names_are_the_wire_names() {
        // Changing one breaks every running tool and recording of the other build.
        assert_eq!(LowState::TYPE_NAME, "doggy::LowState");
        assert_eq!(SafetyReset::TYPE_NAME, "doggy::SafetyReset");
        assert_eq!(TaskTiming::TOPIC, "telemetry");
    }

    #[test]
    fn task_name_round_trips() {
        let mut t = TaskTiming::default();
        t.name[..2].copy_from_slice(b"pd");
        assert_eq!(t.name(), "pd");
    }
}
