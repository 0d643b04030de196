//! The writing side: a thread of its own (ordinary scheduling, pinned where asked) that turns
//! copied samples into JSON, images into JPEG, and both into MCAP records — or into the live
//! view's WebSocket messages ([`Destination::Live`]), the same channels and schemas. The recording task
//! only copies samples into a bounded queue; in real time a full queue drops (and counts) a
//! sample instead of waiting, in lockstep it waits, so a lockstep recording is complete.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Instant;

use base64::Engine as _;
use doggy_contract::{
    CameraHeader, Command, GroundTruth, JointTargets, LowState, SafetyReset, SafetyStatus, Target,
    TaskTiming,
};
use mcap::records::MessageHeader;
use serde_json::Value;

use crate::foxglove::{self, CameraMount, RobotModel};
use crate::json::JsonRecord;
use crate::{RecordConfig, RecordError, RecordSummary};

/// One copied sample, with the bus's send stamp.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Payload {
    LowState(LowState),
    JointTargets(JointTargets),
    Target(Target),
    Command(Command),
    TaskTiming(TaskTiming),
    GroundTruth(GroundTruth),
    SafetyStatus(SafetyStatus),
    SafetyReset(SafetyReset),
    CameraHeader(CameraHeader),
}

/// What the task hands the writer.
// Samples are most items, and boxing them would add an allocation per sample; an image
// item wastes the difference instead.
#[allow(clippy::large_enum_variant)]
pub(crate) enum Item {
    /// A message, recorded on channel `/<topic>`; frame transforms come only from the
    /// recorder's own state port, never from a tapped extra topic (`tapped`).
    Sample {
        sent_ns: u64,
        payload: Payload,
        topic: Arc<str>,
        tapped: bool,
    },
    /// A whole camera frame's bytes (a pooled buffer, returned after writing).
    Frame {
        sent_ns: u64,
        capture_ns: u64,
        bytes: Vec<u8>,
    },
    /// A downscaled BGR image (a pooled buffer, returned after encoding).
    Image {
        sent_ns: u64,
        header: CameraHeader,
        width: u32,
        height: u32,
        bgr: Vec<u8>,
    },
}

/// Where a recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Destination {
    /// An MCAP file.
    File(PathBuf),
    /// A Foxglove WebSocket server on this address: the live view (port 0: any free port).
    Live(std::net::SocketAddr),
}

impl std::fmt::Display for Destination {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Destination::File(p) => write!(f, "{}", p.display()),
            Destination::Live(a) => write!(f, "ws://{a}"),
        }
    }
}

/// The encoded messages' way out.
enum Out {
    Mcap(Box<mcap::Writer<BufWriter<File>>>),
    Live(crate::live::LiveServer),
}

impl Out {
    /// A channel of raw contract bytes (no schema), files only.
    fn add_raw_channel(&mut self, topic: &str, encoding: &str) -> Result<Option<u16>, RecordError> {
        match self {
            Out::Mcap(out) => Ok(Some(out.add_channel(
                0,
                topic,
                encoding,
                &BTreeMap::new(),
            )?)),
            Out::Live(_) => Ok(None),
        }
    }

    fn add_channel(
        &mut self,
        topic: &str,
        schema: &str,
        text: Vec<u8>,
    ) -> Result<u16, RecordError> {
        match self {
            Out::Mcap(out) => {
                let sid = out.add_schema(schema, "jsonschema", &text)?;
                Ok(out.add_channel(sid, topic, "json", &BTreeMap::new())?)
            }
            Out::Live(live) => live.add_channel(topic, schema, text),
        }
    }

    /// Whether a message on channel `id` goes anywhere (a file takes all; the live view only
    /// what a client subscribed to, so nothing else is encoded).
    fn wants(&self, id: u16) -> bool {
        match self {
            Out::Mcap(_) => true,
            Out::Live(live) => live.wants(id),
        }
    }

    fn write(&mut self, header: &MessageHeader, data: &[u8]) -> Result<(), RecordError> {
        match self {
            Out::Mcap(out) => Ok(out.write_to_known_channel(header, data)?),
            Out::Live(live) => {
                live.log(header.channel_id, header.log_time, data);
                Ok(())
            }
        }
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        match self {
            Out::Mcap(out) => Ok(out.flush()?),
            Out::Live(_) => Ok(()),
        }
    }

    fn finish(&mut self) -> Result<(), RecordError> {
        match self {
            Out::Mcap(out) => {
                out.finish()?;
                Ok(())
            }
            Out::Live(live) => {
                live.finish();
                Ok(())
            }
        }
    }
}

/// Where the frame transforms come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransformSource {
    /// Simulation ground truth (base, camera, mouth, ball).
    GroundTruth,
    /// The robot state (base orientation from the IMU, camera).
    LowState,
}

/// Channel names in the file: `/<topic>` for contract messages.
pub const TF_TOPIC: &str = "/tf";
/// Compressed camera images.
pub const IMAGE_TOPIC: &str = "/camera/image";
/// Camera intrinsics beside each image.
pub const CALIBRATION_TOPIC: &str = "/camera/calibration";
/// The robot's meshes (a `foxglove.SceneUpdate`): once at the start of a file, to each
/// live client as it subscribes.
pub const ROBOT_TOPIC: &str = "/robot";
/// Whole camera frames (`[record] rgbd`).
pub const RGBD_TOPIC: &str = "/camera/rgbd";
/// Their message encoding: the contract's `CameraFrame`, its bytes as they are in shared
/// memory (`#[repr(C)]`, little-endian), one message per frame; no schema.
pub const RGBD_ENCODING: &str = "doggy.CameraFrame";

/// The topic of a contract message in the file.
pub fn channel_topic(t: &str) -> String {
    format!("/{t}")
}

struct Channels {
    ids: BTreeMap<String, u16>,
    counts: BTreeMap<String, u64>,
}

struct Encoder {
    out: Out,
    channels: Channels,
    mount: CameraMount,
    tf_source: TransformSource,
    tf_every: u64,
    tf_seen: u64,
    /// The legs' frames and meshes, when the robot is drawn.
    robot: Option<Arc<RobotModel>>,
    joint_tf_seen: u64,
    scene_written: bool,
    scale: u32,
    quality: u8,
    jpeg: Vec<u8>,
    seq: u32,
}

impl Encoder {
    /// The channel of `topic`, advertised with its schema the first time.
    fn channel(
        &mut self,
        topic: &str,
        schema: &str,
        doc: fn() -> Value,
    ) -> Result<u16, RecordError> {
        if let Some(id) = self.channels.ids.get(topic) {
            return Ok(*id);
        }
        let text = serde_json::to_vec(&doc()).map_err(|e| RecordError::Encode(e.to_string()))?;
        let id = self.out.add_channel(topic, schema, text)?;
        self.channels.ids.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Write `msg()` on `topic`; `msg` is only called (encoded) when the message goes
    /// somewhere.
    fn write(
        &mut self,
        topic: &str,
        schema: &str,
        doc: fn() -> Value,
        log_ns: u64,
        publish_ns: u64,
        msg: impl FnOnce() -> Value,
    ) -> Result<(), RecordError> {
        let id = self.channel(topic, schema, doc)?;
        if !self.out.wants(id) {
            return Ok(());
        }
        let data = serde_json::to_vec(&msg()).map_err(|e| RecordError::Encode(e.to_string()))?;
        self.seq = self.seq.wrapping_add(1);
        self.out.write(
            &MessageHeader {
                channel_id: id,
                sequence: self.seq,
                log_time: log_ns,
                publish_time: publish_ns,
            },
            &data,
        )?;
        *self.channels.counts.entry(topic.to_string()).or_default() += 1;
        Ok(())
    }

    fn record<M: JsonRecord>(
        &mut self,
        name: &str,
        sent_ns: u64,
        m: &M,
    ) -> Result<(), RecordError> {
        let stamp = match m.stamp_ns() {
            0 => sent_ns,
            s => s,
        };
        self.write(
            &channel_topic(name),
            M::SCHEMA_NAME,
            M::json_schema,
            sent_ns,
            stamp,
            || m.record_json(),
        )
    }

    /// Write frame transforms every `tf_every`-th call counted by `seen` (the base's frames
    /// and the legs' keep counts of their own).
    fn transforms(
        &mut self,
        legs: bool,
        sent_ns: u64,
        stamp_ns: u64,
        doc: impl FnOnce() -> Value,
    ) -> Result<(), RecordError> {
        let seen = if legs {
            &mut self.joint_tf_seen
        } else {
            &mut self.tf_seen
        };
        *seen += 1;
        if !(*seen - 1).is_multiple_of(self.tf_every) {
            return Ok(());
        }
        self.write(
            TF_TOPIC,
            foxglove::FRAME_TRANSFORMS,
            foxglove::frame_transforms_schema,
            sent_ns,
            stamp_ns,
            doc,
        )
    }

    /// The legs' frames from a robot state (at the transforms' rate), and in a file the
    /// robot's meshes once, before the first of them.
    fn robot(&mut self, sent_ns: u64, m: &LowState) -> Result<(), RecordError> {
        let Some(robot) = self.robot.clone() else {
            return Ok(());
        };
        if !self.scene_written && matches!(self.out, Out::Mcap(_)) {
            self.scene_written = true;
            let r = robot.clone();
            self.write(
                ROBOT_TOPIC,
                foxglove::SCENE_UPDATE,
                foxglove::scene_update_schema,
                sent_ns,
                m.stamp_ns,
                || foxglove::robot_scene(m.stamp_ns, &r),
            )?;
        }
        self.transforms(true, sent_ns, m.stamp_ns, || {
            foxglove::joint_transforms(m.stamp_ns, &m.q, &robot)
        })
    }

    fn item(&mut self, item: &Item) -> Result<(), RecordError> {
        match item {
            Item::Frame {
                sent_ns,
                capture_ns,
                bytes,
            } => {
                let id = match self.channels.ids.get(RGBD_TOPIC) {
                    Some(id) => *id,
                    None => match self.out.add_raw_channel(RGBD_TOPIC, RGBD_ENCODING)? {
                        Some(id) => {
                            self.channels.ids.insert(RGBD_TOPIC.to_string(), id);
                            id
                        }
                        None => return Ok(()),
                    },
                };
                self.seq = self.seq.wrapping_add(1);
                self.out.write(
                    &MessageHeader {
                        channel_id: id,
                        sequence: self.seq,
                        log_time: *sent_ns,
                        publish_time: *capture_ns,
                    },
                    bytes,
                )?;
                *self
                    .channels
                    .counts
                    .entry(RGBD_TOPIC.to_string())
                    .or_default() += 1;
            }
            Item::Sample {
                sent_ns,
                payload,
                topic,
                tapped,
            } => {
                let (t, transforms) = (*sent_ns, self.tf_source);
                match payload {
                    Payload::LowState(m) => {
                        self.record(topic, t, m)?;
                        if !tapped {
                            self.robot(t, m)?;
                        }
                        if !tapped && transforms == TransformSource::LowState {
                            let mount = self.mount;
                            self.transforms(false, t, m.stamp_ns, || {
                                foxglove::transforms_from_state(m.stamp_ns, m, &mount)
                            })?;
                        }
                    }
                    Payload::GroundTruth(m) => {
                        self.record(topic, t, m)?;
                        if !tapped && transforms == TransformSource::GroundTruth {
                            let mount = self.mount;
                            self.transforms(false, t, m.stamp_ns, || {
                                foxglove::transforms_from_truth(m.stamp_ns, m, &mount)
                            })?;
                        }
                    }
                    Payload::JointTargets(m) => self.record(topic, t, m)?,
                    Payload::Target(m) => self.record(topic, t, m)?,
                    Payload::Command(m) => self.record(topic, t, m)?,
                    Payload::TaskTiming(m) => self.record(topic, t, m)?,
                    Payload::SafetyStatus(m) => self.record(topic, t, m)?,
                    Payload::SafetyReset(m) => self.record(topic, t, m)?,
                    Payload::CameraHeader(m) => self.record(topic, t, m)?,
                }
            }
            Item::Image {
                sent_ns,
                header,
                width,
                height,
                bgr,
            } => {
                let image = self.channel(
                    IMAGE_TOPIC,
                    foxglove::COMPRESSED_IMAGE,
                    foxglove::compressed_image_schema,
                )?;
                let calibration = self.channel(
                    CALIBRATION_TOPIC,
                    foxglove::CAMERA_CALIBRATION,
                    foxglove::camera_calibration_schema,
                )?;
                if !self.out.wants(image) && !self.out.wants(calibration) {
                    return Ok(());
                }
                self.jpeg.clear();
                jpeg_encoder::Encoder::new(&mut self.jpeg, self.quality)
                    .encode(
                        bgr,
                        *width as u16,
                        *height as u16,
                        jpeg_encoder::ColorType::Bgr,
                    )
                    .map_err(|e| RecordError::Encode(format!("jpeg: {e}")))?;
                let ns = header.capture_ns;
                let jpeg = &self.jpeg;
                let msg = serde_json::json!({
                    "timestamp": foxglove::time(ns),
                    "frame_id": "camera",
                    "data": base64::engine::general_purpose::STANDARD.encode(jpeg),
                    "format": "jpeg",
                });
                self.write(
                    IMAGE_TOPIC,
                    foxglove::COMPRESSED_IMAGE,
                    foxglove::compressed_image_schema,
                    *sent_ns,
                    ns,
                    || msg,
                )?;
                let scale = self.scale;
                self.write(
                    CALIBRATION_TOPIC,
                    foxglove::CAMERA_CALIBRATION,
                    foxglove::camera_calibration_schema,
                    *sent_ns,
                    ns,
                    || foxglove::camera_calibration(ns, header, scale),
                )?;
            }
        }
        Ok(())
    }
}

/// The task's end of the writer: a bounded queue, a pool of image buffers, the thread.
pub(crate) struct Sink {
    tx: Option<SyncSender<Item>>,
    pool: Receiver<Vec<u8>>,
    lossless: bool,
    pub(crate) queue_drops: u64,
    thread: Option<std::thread::JoinHandle<Result<WriterOutcome, RecordError>>>,
    destination: Destination,
}

pub(crate) struct WriterOutcome {
    pub(crate) counts: BTreeMap<String, u64>,
    pub(crate) images: u64,
}

/// A channel known before the first message: the live view advertises these before it
/// accepts a client (a file adds its channels as messages come).
pub(crate) struct ChannelDecl {
    topic: String,
    schema: &'static str,
    doc: fn() -> Value,
}

impl ChannelDecl {
    /// The channel contract messages of type `M` on `topic` are written to.
    pub(crate) fn of<M: JsonRecord>(topic: &str) -> Self {
        Self {
            topic: channel_topic(topic),
            schema: M::SCHEMA_NAME,
            doc: M::json_schema,
        }
    }

    /// The channels the writer makes up itself: transforms, and the camera image with its
    /// intrinsics when images are written.
    pub(crate) fn own(images: bool) -> Vec<Self> {
        let mut own = vec![Self {
            topic: TF_TOPIC.into(),
            schema: foxglove::FRAME_TRANSFORMS,
            doc: foxglove::frame_transforms_schema,
        }];
        if images {
            own.push(Self {
                topic: IMAGE_TOPIC.into(),
                schema: foxglove::COMPRESSED_IMAGE,
                doc: foxglove::compressed_image_schema,
            });
            own.push(Self {
                topic: CALIBRATION_TOPIC.into(),
                schema: foxglove::CAMERA_CALIBRATION,
                doc: foxglove::camera_calibration_schema,
            });
        }
        own
    }
}

/// Everything the writer thread needs.
pub(crate) struct SinkOptions<'a> {
    pub(crate) destination: &'a Destination,
    pub(crate) config: &'a RecordConfig,
    pub(crate) mount: CameraMount,
    pub(crate) tf_source: TransformSource,
    pub(crate) lossless: bool,
    pub(crate) core: Option<usize>,
    pub(crate) metadata: BTreeMap<String, String>,
    pub(crate) image_bytes: usize,
    /// The channels the live view advertises before it listens.
    pub(crate) channels: Vec<ChannelDecl>,
    /// The robot to draw (its legs' frames and meshes), if any.
    pub(crate) robot: Option<Arc<RobotModel>>,
}

impl Sink {
    pub(crate) fn start(o: SinkOptions<'_>) -> Result<Self, RecordError> {
        let out = match o.destination {
            Destination::File(path) => Out::Mcap(Box::new(open_mcap(path, o.config, o.metadata)?)),
            Destination::Live(addr) => Out::Live(crate::live::LiveServer::new(*addr, o.core)?),
        };
        let (tx, rx) = mpsc::sync_channel::<Item>(o.config.queue);
        let (pool_tx, pool) = mpsc::channel::<Vec<u8>>();
        for _ in 0..o.config.image_buffers {
            let _ = pool_tx.send(vec![0u8; o.image_bytes]);
        }
        let mut enc = Encoder {
            out,
            channels: Channels {
                ids: BTreeMap::new(),
                counts: BTreeMap::new(),
            },
            mount: o.mount,
            tf_source: o.tf_source,
            tf_every: o.config.tf_every.max(1) as u64,
            tf_seen: 0,
            robot: o.robot.clone(),
            joint_tf_seen: 0,
            scene_written: false,
            scale: o.config.image_downscale.max(1),
            quality: o.config.jpeg_quality,
            jpeg: Vec::with_capacity(256 << 10),
            seq: 0,
        };
        let mut destination = o.destination.clone();
        if let Out::Live(_) = enc.out {
            for c in &o.channels {
                enc.channel(&c.topic, c.schema, c.doc)?;
            }
        }
        if let (Out::Live(live), Some(robot)) = (&mut enc.out, &o.robot) {
            // A client that connects later must still get the meshes: the server sends the
            // scene to each client as it subscribes.
            let enc_err = |e: serde_json::Error| RecordError::Encode(e.to_string());
            let schema = serde_json::to_vec(&foxglove::scene_update_schema()).map_err(enc_err)?;
            let scene = serde_json::to_vec(&foxglove::robot_scene(0, robot)).map_err(enc_err)?;
            live.add_latched_channel(ROBOT_TOPIC, foxglove::SCENE_UPDATE, schema, scene)?;
        }
        if let Out::Live(live) = &mut enc.out {
            live.listen()?;
            destination = Destination::Live(live.addr());
        }
        let core = o.core;
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || writer_loop(enc, rx, pool_tx, core))
            .map_err(|e| RecordError::Io {
                path: PathBuf::from("<thread>"),
                reason: e.to_string(),
            })?;
        Ok(Self {
            tx: Some(tx),
            pool,
            lossless: o.lossless,
            queue_drops: 0,
            thread: Some(thread),
            destination,
        })
    }

    /// Where it writes (a live view's address with the port it got).
    pub(crate) fn destination(&self) -> &Destination {
        &self.destination
    }

    /// Queue an item; in real time a full queue drops it (counted), in lockstep it waits.
    /// `false` when the writer has stopped (an error it reports at [`Sink::finish`]).
    pub(crate) fn push(&mut self, item: Item) -> bool {
        let Some(tx) = &self.tx else { return false };
        if self.lossless {
            return tx.send(item).is_ok();
        }
        match tx.try_send(item) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.queue_drops += 1;
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }

    /// An image buffer from the pool, if one is free (otherwise the image is skipped).
    pub(crate) fn image_buffer(&mut self) -> Option<Vec<u8>> {
        if self.lossless {
            // Lockstep waits for a buffer, as it waits for the queue.
            return self.pool.recv().ok();
        }
        self.pool.try_recv().ok()
    }

    /// Close the queue, wait for the writer to flush and finish the file.
    pub(crate) fn finish(&mut self) -> Result<(WriterOutcome, u64), RecordError> {
        drop(self.tx.take());
        let thread = self
            .thread
            .take()
            .ok_or_else(|| RecordError::Encode("recording already finished".into()))?;
        let outcome = thread.join().map_err(|_| RecordError::Io {
            path: self.destination.to_string().into(),
            reason: "the MCAP writer thread panicked".into(),
        })??;
        let bytes = match &self.destination {
            Destination::File(path) => std::fs::metadata(path).map(|m| m.len()).unwrap_or(0),
            Destination::Live(_) => 0,
        };
        Ok((outcome, bytes))
    }
}

fn open_mcap(
    path: &Path,
    config: &RecordConfig,
    metadata: BTreeMap<String, String>,
) -> Result<mcap::Writer<BufWriter<File>>, RecordError> {
    let file = File::create(path).map_err(|e| RecordError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let compression = config.zstd.then_some(mcap::Compression::Zstd);
    let mut out = mcap::WriteOptions::new()
        .compression(compression)
        // One thread: the writer's own (zstd would otherwise start one per core, the PD
        // loop's included).
        .compression_threads(0)
        .profile("")
        .library(concat!("doggy-record ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::with_capacity(1 << 20, file))?;
    out.write_metadata(&mcap::records::Metadata {
        name: "doggy-rt".into(),
        metadata,
    })?;
    Ok(out)
}

/// How often the writer closes its chunk and flushes the file.
const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_millis(500);

fn writer_loop(
    mut enc: Encoder,
    rx: Receiver<Item>,
    pool: mpsc::Sender<Vec<u8>>,
    core: Option<usize>,
) -> Result<WriterOutcome, RecordError> {
    if let Some(id) = core {
        core_affinity::set_for_current(core_affinity::CoreId { id });
    }
    // Below every other thread of the machine's ordinary ones: the writer only has to keep up
    // on average.
    // SAFETY: setpriority on this thread (who = 0 with PRIO_PROCESS names the calling thread
    // on Linux); it touches no memory.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, 10);
    }
    let mut images = 0;
    let mut result = Ok(());
    let mut flushed = Instant::now();
    loop {
        let item = match rx.recv_timeout(FLUSH_EVERY) {
            Ok(item) => Some(item),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        if let Some(item) = item {
            if result.is_ok() {
                result = enc.item(&item);
            }
            match item {
                Item::Image { bgr, .. } => {
                    images += 1;
                    let _ = pool.send(bgr);
                }
                Item::Frame { bytes, .. } => {
                    let _ = pool.send(bytes);
                }
                Item::Sample { .. } => {}
            }
        }
        // Close the chunk and hand it to the OS every FLUSH_EVERY: a run that is killed
        // loses at most that much of its recording (the reader stops at the last complete
        // record of a file that was never closed).
        if result.is_ok() && flushed.elapsed() >= FLUSH_EVERY {
            result = enc.out.flush();
            flushed = Instant::now();
        }
        if result.is_err() {
            // Stop taking items: the task sees a closed queue and reports at the end.
            break;
        }
    }
    result?;
    enc.out.finish()?;
    Ok(WriterOutcome {
        counts: enc.channels.counts,
        images,
    })
}

impl RecordSummary {
    pub(crate) fn fill_from(&mut self, outcome: WriterOutcome, bytes: u64) {
        self.messages = outcome.counts;
        self.images = outcome.images;
        self.bytes = bytes;
    }
}
