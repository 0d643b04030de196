//! The recording task: at each release, drain every topic of the instance and copy each
//! sample (with its bus send stamp) into the writer's queue. Camera frames are read in place:
//! their header always, their pixels (downscaled) at the configured image rate.

use std::collections::BTreeMap;
use std::path::Path;

use doggy_bus::{BusError, Message, PortDecl, Ports, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{
    topic, CameraFrame, Command, GroundTruth, JointTargets, LowState, SafetyReset, SafetyStatus,
    Target, TaskTiming, CAMERA_HEIGHT, CAMERA_WIDTH,
};
use doggy_sched::{Task, TaskError, TickContext};

use crate::foxglove::CameraMount;
use crate::writer::{Item, Payload, Sink, SinkOptions, TransformSource};
use crate::{RecordConfig, RecordError, RecordSummary, SummarySink};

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
}

/// Records every topic of an instance to an MCAP file.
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
    sink: Sink,
    gaps: BTreeMap<&'static str, Gaps>,
    telemetry_gaps: TelemetryGaps,
    image_period_ns: u64,
    next_image_ns: u64,
    scale: usize,
    image_skips: u64,
    writer_stopped: bool,
    summary: RecordSummary,
    out: Option<SummarySink>,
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

    /// Subscribe to every topic ([`RecordTask::PORTS`]) and start writing `path`. The summary is put
    /// into `out` (if given) when the task finishes.
    pub fn new(
        ports: &Ports,
        path: &Path,
        options: &RecordOptions,
        out: Option<SummarySink>,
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
        let sink = Sink::start(SinkOptions {
            path,
            config: &options.config,
            mount: options.mount,
            tf_source: options.tf_source,
            lossless: options.lossless,
            core: options.core,
            metadata,
            image_bytes: w * h * 3,
        })?;
        let image_period_ns = if options.config.image_hz > 0.0 {
            (1e9 / options.config.image_hz) as u64
        } else {
            u64::MAX
        };
        Ok(Self {
            low_state: ports.subscriber(topic::LOW_STATE)?,
            joint_targets: ports.subscriber(topic::JOINT_TARGETS)?,
            target: ports.subscriber(topic::TARGET)?,
            command: ports.subscriber(topic::COMMAND)?,
            telemetry: ports.subscriber(topic::TELEMETRY)?,
            ground_truth: ports.subscriber(topic::GROUND_TRUTH)?,
            safety_status: ports.subscriber(topic::SAFETY_STATUS)?,
            safety_reset: ports.subscriber(topic::SAFETY_RESET)?,
            frames: ports.subscriber(topic::CAMERA_FRAME)?,
            sink,
            gaps: BTreeMap::new(),
            telemetry_gaps: TelemetryGaps::default(),
            image_period_ns,
            next_image_ns: 0,
            scale,
            image_skips: 0,
            writer_stopped: false,
            summary: RecordSummary {
                path: path.display().to_string(),
                ..RecordSummary::default()
            },
            out,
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
    /// behind the state of its tick.
    pub fn drain_all(&mut self) -> Result<(), RecordError> {
        let mut items: Vec<(u64, Payload, &'static str, u64)> = Vec::new();
        macro_rules! take {
            ($sub:ident, $variant:ident, $topic:expr, $seq:expr) => {
                Self::drain(&mut self.$sub, |sent, m| {
                    let seq = $seq(&m);
                    items.push((sent, Payload::$variant(m), $topic, seq));
                })?;
            };
        }
        use doggy_contract::topic as t;
        take!(
            ground_truth,
            GroundTruth,
            t::GROUND_TRUTH,
            |m: &GroundTruth| m.seq
        );
        take!(low_state, LowState, t::LOW_STATE, |m: &LowState| m.seq);
        take!(
            joint_targets,
            JointTargets,
            t::JOINT_TARGETS,
            |m: &JointTargets| m.seq
        );
        take!(target, Target, t::TARGET, |m: &Target| m.seq);
        take!(command, Command, t::COMMAND, |m: &Command| m.seq);
        take!(
            safety_status,
            SafetyStatus,
            t::SAFETY_STATUS,
            |m: &SafetyStatus| m.seq
        );
        take!(
            safety_reset,
            SafetyReset,
            t::SAFETY_RESET,
            |m: &SafetyReset| m.seq
        );
        take!(telemetry, TaskTiming, t::TELEMETRY, |_m: &TaskTiming| 0);
        for (sent_ns, payload, topic, seq) in items {
            *self.summary.received.entry(topic.to_string()).or_default() += 1;
            if let Payload::TaskTiming(tt) = &payload {
                self.telemetry_gaps.see(tt);
            } else {
                self.gaps.entry(topic).or_default().see(seq);
            }
            self.push(Item::Sample { sent_ns, payload });
        }
        while let Some(frame) = self.frames.receive()? {
            let sent_ns = frame.stamp().sent_ns;
            let f = frame.payload();
            let header = f.header;
            *self
                .summary
                .received
                .entry(doggy_contract::topic::CAMERA_FRAME.to_string())
                .or_default() += 1;
            self.gaps
                .entry(doggy_contract::topic::CAMERA_FRAME)
                .or_default()
                .see(header.seq);
            self.push(Item::Sample {
                sent_ns,
                payload: Payload::CameraHeader(header),
            });
            // Images on a grid of the image period (a frame up to 1 ms early counts), so
            // 5 Hz out of 30 Hz frames is every 6th frame, not every 7th.
            let due = header.capture_ns.saturating_add(IMAGE_SLACK_NS);
            if self.image_period_ns != u64::MAX && due >= self.next_image_ns {
                match self.sink.image_buffer() {
                    Some(mut bgr) => {
                        let (w, h) = downscale(f, self.scale, &mut bgr);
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
        if let Some(out) = &self.out {
            *out.lock().unwrap_or_else(|p| p.into_inner()) = Some(summary);
        }
        Ok(())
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
