//! The recording task: at each release, drain every topic of the instance and copy each
//! sample (with its bus send stamp) into the writer's queue. Camera frames are read in place:
//! their header always, their pixels (downscaled) at the configured image rate.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use doggy_bus::{BusError, Edge, Message, PortDecl, Ports, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{
    topic, CameraFrame, CameraHeader, Command, GroundTruth, JointTargets, LowState, SafetyReset,
    SafetyStatus, Target, TaskTiming, CAMERA_HEIGHT, CAMERA_WIDTH,
};
use doggy_sched::{Task, TaskError, TickContext};

use crate::foxglove::CameraMount;
use crate::writer::{ChannelDecl, Destination, Item, Payload, Sink, SinkOptions, TransformSource};
use crate::{RecordConfig, RecordError, RecordSummary, LIVE_SUMMARY, SUMMARY};

/// How early a frame may be and still count for the image due at a grid instant, ns.
const IMAGE_SLACK_NS: u64 = 1_000_000;

/// Counts samples lost before the recorder saw them, from gaps in a per-publisher sequence.
#[derive(Debug, Default, Clone, Copy)]
struct Gaps {
    last: Option<u64>,
    lost: u64,
}

impl Gaps {
    fn see(&mut self, seq: u64) {
        if let Some(last) = self.last {
            if seq > last + 1 {
                self.lost += seq - last - 1;
            }
        }
        self.last = Some(seq);
    }
}

/// One drained sample on its way to the writer.
struct Sampled {
    sent_ns: u64,
    seq: u64,
    payload: Payload,
    topic: Arc<str>,
    tapped: bool,
}

/// Telemetry gaps per task: a missing tick that was not a skipped release was lost.
#[derive(Debug, Default)]
struct TelemetryGaps {
    last: BTreeMap<[u8; doggy_contract::MAX_TASK_NAME], (u64, u64)>,
    lost: u64,
}

impl TelemetryGaps {
    fn see(&mut self, t: &TaskTiming) {
        if let Some((tick, skipped)) = self.last.insert(t.name, (t.tick, t.skipped_releases)) {
            let expected = t.tick.saturating_sub(tick + 1);
            let skipped_now = t.skipped_releases.saturating_sub(skipped);
            self.lost += expected.saturating_sub(skipped_now);
        }
    }
}

/// How a [`RecordTask`] is set up.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// Sampling of images, transforms, queue.
    pub config: RecordConfig,
    /// Where the frame transforms come from.
    pub tf_source: TransformSource,
    /// Camera optical frame in the base frame.
    pub mount: CameraMount,
    /// Lockstep: wait for the writer instead of dropping (complete, deterministic content).
    pub lossless: bool,
    /// Core for the writer thread (the recording task's own).
    pub core: Option<usize>,
    /// Key/values for the file's `doggy-rt` metadata record (instance, clock, config…).
    pub metadata: BTreeMap<String, String>,
    /// Edges of the run's graph beyond the task's own ports (a user's filter output, a
    /// rewired state), each recorded on a channel of its own: `(edge, Message::TYPE_NAME)`,
    /// of a type [`recordable`] says yes to.
    pub extra: Vec<(Edge, &'static str)>,
    /// The robot to draw in the 3-D panel: its legs' frames from each state on `/tf`, its
    /// meshes on `/robot`. `None`: the base, camera, mouth and ball frames only.
    pub robot: Option<Arc<crate::foxglove::RobotModel>>,
}

/// Whether an extra topic of type `type_name` can be recorded: every contract message but
/// camera frames (their pixels are recorded from the camera port only) and telemetry (one
/// topic for all tasks).
pub fn recordable(type_name: &str) -> bool {
    tap_edge("", type_name).is_some()
}

/// How to tap a topic found on a running instance (`doggy_bus::topics`): its edge, sized as
/// its type's own topic (as the runtime sizes an edge the config made up), and the type's
/// name; `None` for a type the recorder cannot record.
pub fn tap_edge(topic: &str, type_name: &str) -> Option<(Edge, &'static str)> {
    fn of<T: Message>(topic: &str) -> (Edge, &'static str) {
        (Edge::of::<T>(topic), T::TYPE_NAME)
    }
    Some(match type_name {
        LowState::TYPE_NAME => of::<LowState>(topic),
        JointTargets::TYPE_NAME => of::<JointTargets>(topic),
        Target::TYPE_NAME => of::<Target>(topic),
        Command::TYPE_NAME => of::<Command>(topic),
        GroundTruth::TYPE_NAME => of::<GroundTruth>(topic),
        SafetyStatus::TYPE_NAME => of::<SafetyStatus>(topic),
        SafetyReset::TYPE_NAME => of::<SafetyReset>(topic),
        _ => return None,
    })
}

/// A subscriber to an extra topic, by its type.
enum Tap {
    LowState(Subscriber<LowState>),
    JointTargets(Subscriber<JointTargets>),
    Target(Subscriber<Target>),
    Command(Subscriber<Command>),
    GroundTruth(Subscriber<GroundTruth>),
    SafetyStatus(Subscriber<SafetyStatus>),
    SafetyReset(Subscriber<SafetyReset>),
}

impl Tap {
    /// The channel its messages are written to.
    fn channel(&self) -> ChannelDecl {
        match self {
            Tap::LowState(s) => ChannelDecl::of::<LowState>(s.topic()),
            Tap::JointTargets(s) => ChannelDecl::of::<JointTargets>(s.topic()),
            Tap::Target(s) => ChannelDecl::of::<Target>(s.topic()),
            Tap::Command(s) => ChannelDecl::of::<Command>(s.topic()),
            Tap::GroundTruth(s) => ChannelDecl::of::<GroundTruth>(s.topic()),
            Tap::SafetyStatus(s) => ChannelDecl::of::<SafetyStatus>(s.topic()),
            Tap::SafetyReset(s) => ChannelDecl::of::<SafetyReset>(s.topic()),
        }
    }

    fn open(ports: &Ports, edge: &Edge, type_name: &str) -> Result<Self, RecordError> {
        // `/<topic>` must not land on a channel the recorder writes itself (`/tf`).
        let channel = crate::channel_topic(&edge.topic);
        if [
            crate::TF_TOPIC,
            crate::IMAGE_TOPIC,
            crate::CALIBRATION_TOPIC,
        ]
        .contains(&channel.as_str())
        {
            return Err(RecordError::ReservedChannel(edge.topic.clone()));
        }
        Ok(match type_name {
            LowState::TYPE_NAME => Tap::LowState(ports.tap(edge)?),
            JointTargets::TYPE_NAME => Tap::JointTargets(ports.tap(edge)?),
            Target::TYPE_NAME => Tap::Target(ports.tap(edge)?),
            Command::TYPE_NAME => Tap::Command(ports.tap(edge)?),
            GroundTruth::TYPE_NAME => Tap::GroundTruth(ports.tap(edge)?),
            SafetyStatus::TYPE_NAME => Tap::SafetyStatus(ports.tap(edge)?),
            SafetyReset::TYPE_NAME => Tap::SafetyReset(ports.tap(edge)?),
            other => {
                return Err(RecordError::Unrecordable {
                    topic: edge.topic.clone(),
                    type_name: other.to_string(),
                })
            }
        })
    }
}

/// Records every topic of an instance to an MCAP file, or serves it live to Foxglove.
pub struct RecordTask {
    low_state: Subscriber<LowState>,
    joint_targets: Subscriber<JointTargets>,
    target: Subscriber<Target>,
    command: Subscriber<Command>,
    telemetry: Subscriber<TaskTiming>,
    ground_truth: Subscriber<GroundTruth>,
    safety_status: Subscriber<SafetyStatus>,
    safety_reset: Subscriber<SafetyReset>,
    frames: Subscriber<CameraFrame>,
    taps: Vec<Tap>,
    sink: Sink,
    gaps: BTreeMap<Arc<str>, Gaps>,
    telemetry_gaps: TelemetryGaps,
    image_period_ns: u64,
    next_image_ns: u64,
    scale: usize,
    image_skips: u64,
    frames_refused: u64,
    /// `[record] rgbd` on a file: every frame whole.
    rgbd: bool,
    writer_stopped: bool,
    summary: RecordSummary,
    /// The name its summary is filed under ([`SUMMARY`], [`LIVE_SUMMARY`]).
    summary_name: &'static str,
    /// What the finished recording wrote and lost, for [`Task::report`].
    finished: Option<RecordSummary>,
}

impl RecordTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[
            PortDecl::of::<LowState>(topic::LOW_STATE),
            PortDecl::of::<JointTargets>(topic::JOINT_TARGETS),
            PortDecl::of::<Target>(topic::TARGET),
            PortDecl::of::<Command>(topic::COMMAND),
            PortDecl::of::<TaskTiming>(topic::TELEMETRY),
            PortDecl::of::<GroundTruth>(topic::GROUND_TRUTH),
            PortDecl::of::<SafetyStatus>(topic::SAFETY_STATUS),
            PortDecl::of::<SafetyReset>(topic::SAFETY_RESET),
            PortDecl::of::<CameraFrame>(topic::CAMERA_FRAME),
        ],
        outputs: &[],
    };

    /// Subscribe to every topic ([`RecordTask::PORTS`]) and start writing `path`. When the
    /// task finishes, its summary goes to the run's summaries as [`SUMMARY`] ([`Task::report`]).
    pub fn new(ports: &Ports, path: &Path, options: &RecordOptions) -> Result<Self, RecordError> {
        Self::open(ports, &Destination::File(path.to_path_buf()), options)
    }

    /// Subscribe to every topic and serve them to Foxglove on `addr` (the live view), with
    /// the recording's channels and schemas; only what a client subscribes to is encoded.
    /// Its summary is filed as [`LIVE_SUMMARY`] (`messages`: what was sent to clients).
    pub fn live(
        ports: &Ports,
        addr: std::net::SocketAddr,
        options: &RecordOptions,
    ) -> Result<Self, RecordError> {
        Self::open(ports, &Destination::Live(addr), options)
    }

    /// Where it writes: the file, or the live view's address (with the port it got).
    pub fn destination(&self) -> &Destination {
        self.sink.destination()
    }

    fn open(
        ports: &Ports,
        destination: &Destination,
        options: &RecordOptions,
    ) -> Result<Self, RecordError> {
        options.config.validate()?;
        let scale = options.config.image_downscale.max(1) as usize;
        let (w, h) = (CAMERA_WIDTH / scale, CAMERA_HEIGHT / scale);
        let mut metadata = options.metadata.clone();
        metadata.insert("instance".into(), ports.instance().to_string());
        metadata.insert(
            "contract_version".into(),
            doggy_contract::CONTRACT_VERSION.to_string(),
        );
        let taps = options
            .extra
            .iter()
            .map(|(edge, type_name)| Tap::open(ports, edge, type_name))
            .collect::<Result<Vec<_>, _>>()?;
        let low_state = ports.subscriber(topic::LOW_STATE)?;
        let joint_targets = ports.subscriber(topic::JOINT_TARGETS)?;
        let target = ports.subscriber(topic::TARGET)?;
        let command = ports.subscriber(topic::COMMAND)?;
        let telemetry = ports.subscriber(topic::TELEMETRY)?;
        let ground_truth = ports.subscriber(topic::GROUND_TRUTH)?;
        let safety_status = ports.subscriber(topic::SAFETY_STATUS)?;
        let safety_reset = ports.subscriber(topic::SAFETY_RESET)?;
        let frames = ports.subscriber(topic::CAMERA_FRAME)?;
        let mut channels = vec![
            ChannelDecl::of::<LowState>(low_state.topic()),
            ChannelDecl::of::<JointTargets>(joint_targets.topic()),
            ChannelDecl::of::<Target>(target.topic()),
            ChannelDecl::of::<Command>(command.topic()),
            ChannelDecl::of::<TaskTiming>(telemetry.topic()),
            ChannelDecl::of::<GroundTruth>(ground_truth.topic()),
            ChannelDecl::of::<SafetyStatus>(safety_status.topic()),
            ChannelDecl::of::<SafetyReset>(safety_reset.topic()),
            ChannelDecl::of::<CameraHeader>(frames.topic()),
        ];
        channels.extend(taps.iter().map(Tap::channel));
        channels.extend(ChannelDecl::own(options.config.image_hz > 0.0));
        let sink = Sink::start(SinkOptions {
            destination,
            config: &options.config,
            mount: options.mount,
            tf_source: options.tf_source,
            lossless: options.lossless,
            core: options.core,
            metadata,
            // With whole frames recorded, one pool of buffers big enough for either.
            image_bytes: if options.config.rgbd {
                (w * h * 3).max(std::mem::size_of::<CameraFrame>())
            } else {
                w * h * 3
            },
            channels,
            robot: options.robot.clone(),
        })?;
        let served = sink.destination().clone();
        let image_period_ns = if options.config.image_hz > 0.0 {
            (1e9 / options.config.image_hz) as u64
        } else {
            u64::MAX
        };
        Ok(Self {
            low_state,
            joint_targets,
            target,
            command,
            telemetry,
            ground_truth,
            safety_status,
            safety_reset,
            frames,
            taps,
            sink,
            gaps: BTreeMap::new(),
            telemetry_gaps: TelemetryGaps::default(),
            image_period_ns,
            next_image_ns: 0,
            scale,
            image_skips: 0,
            frames_refused: 0,
            rgbd: options.config.rgbd && matches!(destination, Destination::File(_)),
            writer_stopped: false,
            summary: RecordSummary {
                path: served.to_string(),
                ..RecordSummary::default()
            },
            summary_name: match destination {
                Destination::File(_) => SUMMARY,
                Destination::Live(_) => LIVE_SUMMARY,
            },
            finished: None,
        })
    }

    fn push(&mut self, item: Item) {
        if !self.writer_stopped && !self.sink.push(item) {
            self.writer_stopped = true;
        }
    }

    fn drain<T: Message + Copy>(
        sub: &mut Subscriber<T>,
        mut each: impl FnMut(u64, T),
    ) -> Result<usize, BusError> {
        let mut n = 0;
        while let Some(s) = sub.receive()? {
            each(s.stamp().sent_ns, *s.payload());
            n += 1;
        }
        Ok(n)
    }

    /// Drain every topic once. Ground truth before the robot state, so a transform is never
    /// behind the state of its tick. Each sample goes on the channel of the topic it came
    /// from (the graph may have wired a port elsewhere).
    pub fn drain_all(&mut self) -> Result<(), RecordError> {
        let mut items: Vec<Sampled> = Vec::new();
        macro_rules! take {
            ($sub:expr, $variant:ident, $tapped:expr) => {{
                let sub = $sub;
                let topic: Arc<str> = sub.topic().into();
                Self::drain(sub, |sent_ns, m| {
                    items.push(Sampled {
                        sent_ns,
                        seq: m.seq,
                        payload: Payload::$variant(m),
                        topic: topic.clone(),
                        tapped: $tapped,
                    });
                })?;
            }};
        }
        take!(&mut self.ground_truth, GroundTruth, false);
        take!(&mut self.low_state, LowState, false);
        take!(&mut self.joint_targets, JointTargets, false);
        take!(&mut self.target, Target, false);
        take!(&mut self.command, Command, false);
        take!(&mut self.safety_status, SafetyStatus, false);
        take!(&mut self.safety_reset, SafetyReset, false);
        for tap in &mut self.taps {
            match tap {
                Tap::LowState(s) => take!(s, LowState, true),
                Tap::JointTargets(s) => take!(s, JointTargets, true),
                Tap::Target(s) => take!(s, Target, true),
                Tap::Command(s) => take!(s, Command, true),
                Tap::GroundTruth(s) => take!(s, GroundTruth, true),
                Tap::SafetyStatus(s) => take!(s, SafetyStatus, true),
                Tap::SafetyReset(s) => take!(s, SafetyReset, true),
            }
        }
        let telemetry: Arc<str> = self.telemetry.topic().into();
        Self::drain(&mut self.telemetry, |sent_ns, m: TaskTiming| {
            items.push(Sampled {
                sent_ns,
                seq: 0,
                payload: Payload::TaskTiming(m),
                topic: telemetry.clone(),
                tapped: false,
            });
        })?;
        for it in items {
            *self
                .summary
                .received
                .entry(it.topic.to_string())
                .or_default() += 1;
            if let Payload::TaskTiming(tt) = &it.payload {
                self.telemetry_gaps.see(tt);
            } else {
                self.gaps.entry(it.topic.clone()).or_default().see(it.seq);
            }
            self.push(Item::Sample {
                sent_ns: it.sent_ns,
                payload: it.payload,
                topic: it.topic,
                tapped: it.tapped,
            });
        }
        let frames_topic: Arc<str> = self.frames.topic().into();
        while let Some(frame) = self.frames.receive()? {
            let sent_ns = frame.stamp().sent_ns;
            let f = frame.payload();
            let header = f.header;
            *self
                .summary
                .received
                .entry(frames_topic.to_string())
                .or_default() += 1;
            self.gaps
                .entry(frames_topic.clone())
                .or_default()
                .see(header.seq);
            self.push(Item::Sample {
                sent_ns,
                payload: Payload::CameraHeader(header),
                topic: frames_topic.clone(),
                tapped: false,
            });
            // Images on a grid of the image period (a frame up to 1 ms early counts), so
            // 5 Hz out of 30 Hz frames is every 6th frame, not every 7th.
            let due = header.capture_ns.saturating_add(IMAGE_SLACK_NS);
            // Another process wrote this header: its size must fit the fixed buffer before a
            // pixel is indexed by it.
            let fits = (1..=CAMERA_WIDTH).contains(&(header.width as usize))
                && (1..=CAMERA_HEIGHT).contains(&(header.height as usize));
            if !fits {
                self.frames_refused += 1;
                continue;
            }
            if self.rgbd {
                match self.sink.image_buffer() {
                    Some(mut bytes) => {
                        let raw = bytemuck::bytes_of(f);
                        bytes.clear();
                        bytes.extend_from_slice(raw);
                        self.push(Item::Frame {
                            sent_ns,
                            capture_ns: header.capture_ns,
                            bytes,
                        });
                    }
                    None => self.image_skips += 1,
                }
            }
            if self.image_period_ns != u64::MAX && due >= self.next_image_ns {
                match self.sink.image_buffer() {
                    Some(mut bgr) => {
                        let (w, h) = downscale(f, self.scale, &mut bgr);
                        bgr.truncate(w as usize * h as usize * 3);
                        if self.next_image_ns == 0 {
                            self.next_image_ns = header.capture_ns;
                        }
                        while self.next_image_ns <= due {
                            self.next_image_ns += self.image_period_ns;
                        }
                        self.push(Item::Image {
                            sent_ns,
                            header,
                            width: w,
                            height: h,
                            bgr,
                        });
                    }
                    None => self.image_skips += 1,
                }
            }
        }
        Ok(())
    }

    /// Stop: last drain, flush, finish the file; the summary.
    pub fn finish_recording(&mut self) -> Result<RecordSummary, RecordError> {
        let drained = self.drain_all();
        let finished = self.sink.finish();
        drained?;
        let (outcome, bytes) = finished?;
        let s = &mut self.summary;
        s.fill_from(outcome, bytes);
        s.lost_upstream = self
            .gaps
            .iter()
            .map(|(k, g)| (k.to_string(), g.lost))
            .collect();
        if self.telemetry_gaps.lost > 0 {
            s.lost_upstream.insert(
                doggy_contract::topic::TELEMETRY.to_string(),
                self.telemetry_gaps.lost,
            );
        }
        s.lost_upstream.retain(|_, n| *n > 0);
        s.dropped_queue = self.sink.queue_drops;
        s.images_skipped = self.image_skips;
        s.frames_refused = self.frames_refused;
        Ok(s.clone())
    }
}

/// Box-filter `f` down by `scale` into `out` (BGR, rows top-down); returns the size.
fn downscale(f: &CameraFrame, scale: usize, out: &mut [u8]) -> (u32, u32) {
    let (w, h) = (f.header.width as usize, f.header.height as usize);
    let (ow, oh) = (w / scale, h / scale);
    let n = (scale * scale) as u32;
    for oy in 0..oh {
        for ox in 0..ow {
            let mut acc = [0u32; 3];
            for dy in 0..scale {
                let row = (oy * scale + dy) * w;
                for dx in 0..scale {
                    let i = (row + ox * scale + dx) * 3;
                    acc[0] += f.bgr[i] as u32;
                    acc[1] += f.bgr[i + 1] as u32;
                    acc[2] += f.bgr[i + 2] as u32;
                }
            }
            let o = (oy * ow + ox) * 3;
            if let Some(px) = out.get_mut(o..o + 3) {
                for (p, a) in px.iter_mut().zip(acc) {
                    *p = (a / n) as u8;
                }
            }
        }
    }
    (ow as u32, oh as u32)
}

impl Task for RecordTask {
    fn tick(&mut self, _ctx: &TickContext) -> Result<(), TaskError> {
        Ok(self.drain_all()?)
    }

    fn finish(&mut self) -> Result<(), TaskError> {
        let summary = self
            .finish_recording()
            .map_err(|e| TaskError::new(format!("--record {}: {e}", self.summary.path)))?;
        self.finished = Some(summary);
        Ok(())
    }

    fn report(&mut self, out: &doggy_observe::Summaries) {
        if let Some(summary) = self.finished.take() {
            out.put(self.summary_name, summary);
        }
    }
}

impl Traced for RecordTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A lockstep recording's options, transforms from the robot state.
    fn lossless(
        config: RecordConfig,
        extra: Vec<(Edge, &'static str)>,
        robot: Option<Arc<crate::foxglove::RobotModel>>,
    ) -> RecordOptions {
        RecordOptions {
            config,
            tf_source: TransformSource::LowState,
            mount: CameraMount::builtin(),
            lossless: true,
            core: None,
            metadata: BTreeMap::new(),
            extra,
            robot,
        }
    }

    #[test]
    fn an_extra_topic_on_the_transforms_channel_is_refused_by_name() {
        let instance = format!("record-tf-{}", std::process::id());
        let dir = tempfile::tempdir().unwrap();
        let options = lossless(
            RecordConfig::default(),
            vec![(Edge::of::<LowState>("tf"), LowState::TYPE_NAME)],
            None,
        );
        let ports = Ports::open(&instance).unwrap();
        let e = RecordTask::new(&ports, &dir.path().join("r.mcap"), &options)
            .err()
            .expect("refused");
        assert!(
            matches!(&e, RecordError::ReservedChannel(t) if t == "tf"),
            "{e}"
        );
        assert!(e.to_string().contains("rename the topic"), "{e}");
    }

    #[test]
    fn a_frame_header_claiming_a_huge_image_is_refused_not_indexed() {
        let instance = format!("record-frame-{}", std::process::id());
        let dir = tempfile::tempdir().unwrap();
        let options = lossless(
            RecordConfig {
                image_hz: 30.0,
                ..RecordConfig::default()
            },
            vec![],
            None,
        );
        let ports = Ports::open(&instance).unwrap();
        let mut task = RecordTask::new(&ports, &dir.path().join("f.mcap"), &options).unwrap();
        let bus = doggy_bus::Bus::open(&instance).unwrap();
        let mut camera = bus.publisher::<CameraFrame>().unwrap();
        for (k, (w, h)) in [(640, 480), (u32::MAX, 480), (640, 100_000), (320, 240)]
            .into_iter()
            .enumerate()
        {
            let mut loan = camera.loan_zeroed().unwrap();
            let f = loan.payload_mut();
            f.header.seq = k as u64 + 1;
            f.header.capture_ns = (k as u64 + 1) * 100_000_000;
            (f.header.width, f.header.height) = (w, h);
            camera.send(loan).unwrap();
            task.drain_all().unwrap();
        }
        let s = task.finish_recording().unwrap();
        assert_eq!(s.frames_refused, 2, "{s:?}");
        assert_eq!(s.images, 2, "the good frames are still recorded: {s:?}");
    }

    #[test]
    fn a_recording_draws_the_robot_its_meshes_once_and_its_legs_at_every_state() {
        use crate::foxglove::{ModelJoint, ModelMesh, RobotModel};
        use glam::{DQuat, DVec3};
        let instance = format!("record-robot-{}", std::process::id());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("robot.mcap");
        let hip = ModelJoint {
            joint: 3,
            parent: "base".into(),
            child: "FL_hip".into(),
            offset: DVec3::new(0.19, 0.05, 0.0),
            rest: DQuat::IDENTITY,
            axis: DVec3::X,
            anchor: DVec3::ZERO,
        };
        let robot = RobotModel {
            joints: vec![hip],
            meshes: vec![ModelMesh {
                frame: "FL_hip".into(),
                position: DVec3::ZERO,
                rotation: DQuat::IDENTITY,
                stl: vec![7u8; 84],
            }],
        };
        let options = lossless(RecordConfig::default(), vec![], Some(Arc::new(robot)));
        let ports = Ports::open(&instance).unwrap();
        let mut task = RecordTask::new(&ports, &path, &options).unwrap();
        let bus = doggy_bus::Bus::open(&instance).unwrap();
        let mut publisher = bus.publisher::<LowState>().unwrap();
        for seq in 1..=4u64 {
            let mut s = LowState::default();
            s.seq = seq;
            s.stamp_ns = seq * 2_000_000;
            s.q[3] = 0.1 * seq as f32;
            publisher.publish(&s).unwrap();
        }
        task.finish_recording().unwrap();
        let rec = crate::read::Recording::open(&path).unwrap();
        let scenes = rec.json(crate::ROBOT_TOPIC).unwrap();
        assert_eq!(scenes.len(), 1, "the meshes once");
        let model = &scenes[0]["entities"][0]["models"][0];
        assert_eq!(scenes[0]["entities"][0]["frame_id"], "FL_hip");
        assert_eq!(model["media_type"], "model/stl");
        assert_eq!(
            model["data"].as_str().unwrap().len(),
            112,
            "84 bytes in base64"
        );
        // Each state: the base's frames and the legs' frames, the hip turned by its q.
        let transforms = rec.json(crate::TF_TOPIC).unwrap();
        let legs: Vec<&serde_json::Value> = transforms
            .iter()
            .filter(|m| m["transforms"][0]["child_frame_id"] == "FL_hip")
            .collect();
        assert_eq!(legs.len(), 4);
        let r = &legs[3]["transforms"][0]["rotation"];
        let angle = 2.0 * r["x"].as_f64().unwrap().atan2(r["w"].as_f64().unwrap());
        assert!((angle - 0.4).abs() < 1e-6, "the hip at q = 0.4: {angle}");
        assert!(
            (legs[3]["transforms"][0]["translation"]["x"]
                .as_f64()
                .unwrap()
                - 0.19)
                .abs()
                < 1e-12
        );
    }

    #[test]
    fn sequence_gaps_count_lost_samples() {
        let mut g = Gaps::default();
        for s in [5, 6, 9, 10] {
            g.see(s);
        }
        assert_eq!(g.lost, 2);
        let mut t = TelemetryGaps::default();
        let mut tt = TaskTiming::default();
        tt.tick = 1;
        t.see(&tt);
        // Ticks 2 and 3 were skipped releases (counted by the executor), 4 was lost.
        tt.tick = 5;
        tt.skipped_releases = 2;
        t.see(&tt);
        assert_eq!(t.lost, 1);
    }
}
