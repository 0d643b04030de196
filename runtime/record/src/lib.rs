//! Recording a doggy-rt instance to [MCAP](https://mcap.dev), the log format Foxglove (and
//! the ROS 2 tooling) reads, and reading a recording back.
//!
//! - Every topic of the contract gets a channel `/<topic>` with a JSON Schema
//!   (`doggy.LowState`, …), every sample one message: `log_time` is the bus send stamp
//!   (`doggy_bus::Stamp`), `publish_time` the payload's own stamp. The JSON form restores the
//!   exact bytes ([`json::JsonRecord`]), which `doggy-rt replay` relies on.
//! - Foxglove's own schemas make the run visible: `/tf` (`foxglove.FrameTransforms`: world →
//!   base, base → camera, base → mouth, world → ball) every [`RecordConfig::tf_every`]-th PD
//!   tick, `/camera/image` (`foxglove.CompressedImage`, JPEG, downscaled) with
//!   `/camera/calibration` at [`RecordConfig::image_hz`].
//! - Off the real-time path: [`RecordTask`] is the lowest-priority task of the schedule (or
//!   the loop of `doggy-rt record`, a process of its own). Each release it only copies
//!   samples into a bounded queue; a writer thread (nice 10) encodes and writes. In real time a
//!   full queue drops the sample and counts it; samples lost before the recorder saw them are
//!   counted from gaps in their sequence numbers ([`RecordSummary`]).
//!
//! ```
//! use doggy_record::{read, RecordConfig, RecordOptions, RecordTask, TransformSource};
//! use doggy_contract::{LowState, Message};
//!
//! let instance = format!("record-doc-{}", std::process::id());
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("run.mcap");
//! let options = RecordOptions {
//!     config: RecordConfig::default(),
//!     tf_source: TransformSource::LowState,
//!     mount: doggy_record::foxglove::CameraMount::builtin(),
//!     lossless: true,
//!     core: None,
//!     metadata: Default::default(),
//!     // A topic of the graph beyond the task's own ports: a channel of its own.
//!     extra: vec![(doggy_bus::Edge::of::<LowState>("state_raw"), LowState::TYPE_NAME)],
//!     // No robot drawn: the base, camera, mouth and ball frames only.
//!     robot: None,
//! };
//! let mut task = RecordTask::new(&doggy_bus::Ports::open(&instance)?, &path, &options)?;
//! let bus = doggy_bus::Bus::open(&instance)?;
//! let mut publisher = bus.publisher::<LowState>()?;
//! let mut raw = bus.publisher_on::<LowState>(&doggy_bus::Edge::of::<LowState>("state_raw"))?;
//! for seq in 1..=3 {
//!     let mut s = LowState::default();
//!     s.seq = seq;
//!     publisher.publish(&s)?;
//!     raw.publish(&s)?;
//! }
//! let summary = task.finish_recording()?;
//! assert_eq!(summary.messages["/low_state"], 3);
//! assert_eq!(summary.messages["/state_raw"], 3);
//! assert_eq!(summary.messages["/tf"], 3); // from the task's own state port only
//! let states: Vec<LowState> = read::Recording::open(&path)?.messages("/low_state")?;
//! assert_eq!(states[2].seq, 3);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod foxglove;
pub mod json;
mod live;
pub mod read;
mod task;
mod writer;

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use live::CLIENT_BACKLOG;
pub use task::{recordable, tap_edge, RecordOptions, RecordTask};
pub use writer::{
    channel_topic, Destination, TransformSource, CALIBRATION_TOPIC, IMAGE_TOPIC, RGBD_ENCODING,
    RGBD_TOPIC, ROBOT_TOPIC, TF_TOPIC,
};

/// `[record]` in the runtime configuration: what a recording samples.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Camera images per second in `/camera/image` (0: none; every frame header is recorded
    /// on `/camera_frame` regardless).
    pub image_hz: f64,
    /// Images are shrunk by this factor (box filter) before JPEG encoding: 1, 2 or 4.
    pub image_downscale: u32,
    /// JPEG quality, 1–100.
    pub jpeg_quality: u8,
    /// One `/tf` message every this many robot states (PD ticks); 1: every tick.
    pub tf_every: u32,
    /// Samples the queue to the writer holds; in real time a full queue drops (counted).
    pub queue: usize,
    /// Image buffers in flight between the task and the writer.
    pub image_buffers: usize,
    /// zstd-compress the MCAP chunks.
    pub zstd: bool,
    /// Also record every camera frame whole — colour, depth, intrinsics, stamps: the
    /// contract's `CameraFrame` bytes, 1.5 MB a frame — on [`RGBD_TOPIC`], so a recording can
    /// be played back as a camera (`doggy-rt camera --source mcap:FILE`). Files only (the
    /// live view never sends them).
    pub rgbd: bool,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            image_hz: 10.0,
            image_downscale: 2,
            jpeg_quality: 80,
            tf_every: 1,
            queue: 16_384,
            image_buffers: 4,
            zstd: true,
            rgbd: false,
        }
    }
}

impl RecordConfig {
    /// Check every field.
    pub fn validate(&self) -> Result<(), RecordError> {
        let bad = |m: String| Err(RecordError::Config(m));
        if !(self.image_hz.is_finite() && (0.0..=1000.0).contains(&self.image_hz)) {
            return bad(format!(
                "[record] image_hz {} not in [0, 1000]",
                self.image_hz
            ));
        }
        if ![1, 2, 4].contains(&self.image_downscale) {
            return bad(format!(
                "[record] image_downscale {} must be 1, 2 or 4",
                self.image_downscale
            ));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return bad(format!(
                "[record] jpeg_quality {} not in 1..=100",
                self.jpeg_quality
            ));
        }
        if self.tf_every == 0 {
            return bad("[record] tf_every must be at least 1".into());
        }
        if !(16..=1 << 22).contains(&self.queue) {
            return bad(format!("[record] queue {} not in 16..=4194304", self.queue));
        }
        if !(1..=64).contains(&self.image_buffers) {
            return bad(format!(
                "[record] image_buffers {} not in 1..=64",
                self.image_buffers
            ));
        }
        Ok(())
    }
}

/// What a recording wrote and what it lost (`report.json` `record`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct RecordSummary {
    /// The MCAP file (`ws://ADDR` for the live view).
    pub path: String,
    /// Its size, bytes (0 for the live view).
    pub bytes: u64,
    /// Samples taken from the bus, per topic.
    pub received: BTreeMap<String, u64>,
    /// Messages written, per MCAP channel (the live view: sent to subscribed clients).
    pub messages: BTreeMap<String, u64>,
    /// Samples that never reached the recorder (its subscriber buffer overflowed), per topic,
    /// from gaps in their sequence numbers.
    pub lost_upstream: BTreeMap<String, u64>,
    /// Samples dropped because the writer's queue was full (real time only).
    pub dropped_queue: u64,
    /// Images written.
    pub images: u64,
    /// Images skipped because no image buffer was free (real time only).
    pub images_skipped: u64,
    /// Frames whose header claims an image larger than the frame's buffer (a broken or
    /// hostile writer): their header is recorded, their pixels are never read.
    #[serde(default)]
    pub frames_refused: u64,
}

impl RecordSummary {
    /// Everything lost, from every cause.
    pub fn total_lost(&self) -> u64 {
        self.lost_upstream.values().sum::<u64>() + self.dropped_queue
    }
}

/// The name of a recording's [`RecordSummary`] in the run's summaries.
pub const SUMMARY: &str = "record";
/// The name of the live view's [`RecordSummary`] in the run's summaries.
pub const LIVE_SUMMARY: &str = "live_view";

/// Why recording or reading a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A `[record]` value out of range.
    #[error("{0}")]
    Config(String),
    /// The file could not be created, read or written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The MCAP library refused a record.
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    /// Subscribing failed.
    #[error(transparent)]
    Bus(#[from] doggy_bus::BusError),
    /// A message could not be encoded or decoded.
    #[error("encoding: {0}")]
    Encode(String),
    /// A topic whose channel would be one the recorder writes itself.
    #[error(
        "topic `{0}` would share the recording's /{0} channel (frame transforms): rename the topic"
    )]
    ReservedChannel(String),
    /// An extra topic of a type the recorder has no channel schema for.
    #[error("topic `{topic}` carries {type_name}, which the recorder cannot record")]
    Unrecordable {
        /// The topic.
        topic: String,
        /// Its type.
        type_name: String,
    },
}
