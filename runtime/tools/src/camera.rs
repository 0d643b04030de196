//! `doggy-rt camera --source SOURCE --instance NAME`: a camera driver beside a running
//! instance, publishing the contract's `CameraFrame`s (colour, depth aligned to it,
//! intrinsics, stamps) into it, so perception runs unchanged on frames that are not the
//! simulator's.
//!
//! Sources:
//! - `mcap:PATH` — a recording made with `[record] rgbd = true`, played as if live at its
//!   recorded rate: every frame's capture time is moved onto this machine's clock keeping
//!   the recorded spacing, its ready time keeps the recorded latency, its sequence number is
//!   the recorded one (so targets can be matched with the original run's).
//! - `realsense` — DoggyBot's D435i through Intel's librealsense2 (loaded at run time: the
//!   binary builds and runs without it; `doggy_camera_drivers::realsense`), streaming as
//!   `[realsense]` says; `realsense:PATH` plays a RealSense recording (`.bag`, `.db3`) through
//!   the same pipeline at its recorded rate.
//! - `v4l2:DEVICE` — a UVC colour camera (and `[v4l2] depth_device`, a depth node registered
//!   to it) through OpenCV's V4L2 backend, intrinsics from `[v4l2]`
//!   (`doggy_camera_drivers::v4l2`).
//!
//! Frames are written straight into a loaned shared-memory sample (one copy, from the
//! recording's decoded message or the SDK's buffer), sent, and counted; frames that find no
//! free sample (the readers hold them all) are counted as dropped, frames the camera
//! numbered but never delivered as lost.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use doggy_camera_drivers::realsense::{RealSense, RealSenseConfig};
use doggy_camera_drivers::v4l2::{V4l2Camera, V4l2Config};
use doggy_camera_drivers::{CameraError, Next};
use doggy_contract::CameraFrame;
use doggy_sched::realtime::{monotonic_ns, sleep_until_ns};
use doggy_sched::StopFlag;

/// Where the frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// An Intel RealSense (D435i on DoggyBot) through librealsense2.
    RealSense,
    /// A RealSense recording (`.bag`, `.db3`), played through librealsense2.
    RealSenseRecording(PathBuf),
    /// A V4L2 device (`/dev/video0`).
    V4l2(PathBuf),
    /// A recording with whole frames (`[record] rgbd`).
    Mcap(PathBuf),
}

impl FromStr for Source {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.split_once(':') {
            None if s == "realsense" => Ok(Source::RealSense),
            Some(("v4l2", dev)) if !dev.is_empty() => Ok(Source::V4l2(dev.into())),
            Some(("mcap", path)) if !path.is_empty() => Ok(Source::Mcap(path.into())),
            Some(("realsense", path)) if !path.is_empty() => {
                Ok(Source::RealSenseRecording(path.into()))
            }
            _ => Err(format!(
                "unknown camera source `{s}` (expected realsense, realsense:RECORDING, v4l2:DEVICE or mcap:PATH)"
            )),
        }
    }
}

/// What a camera driver did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CameraSummary {
    /// Frames published.
    pub published: u64,
    /// Frames dropped: no free shared-memory sample (every one held by readers).
    pub dropped: u64,
    /// Frames the camera numbered but never delivered.
    pub lost: u64,
}

impl std::fmt::Display for CameraSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "published {} frames, dropped {}, lost by the camera {}",
            self.published, self.dropped, self.lost
        )
    }
}

/// How each source's settings are given (`[realsense]`, `[v4l2]`).
#[derive(Debug, Clone, Default)]
pub struct Settings {
    /// A RealSense's.
    pub realsense: RealSenseConfig,
    /// A V4L2 camera's.
    pub v4l2: V4l2Config,
}

/// A camera the streaming loop can run: a frame at a time.
trait LiveCamera {
    /// Wait up to `timeout` for the next frame and write it into `frame`.
    fn next_into(
        &mut self,
        frame: &mut CameraFrame,
        timeout: Duration,
    ) -> Result<Next, CameraError>;
    /// Frames the camera numbered but never delivered.
    fn lost(&self) -> u64;
    /// What streams, for the log.
    fn describe(&self) -> String;
}

impl LiveCamera for RealSense {
    fn next_into(
        &mut self,
        frame: &mut CameraFrame,
        timeout: Duration,
    ) -> Result<Next, CameraError> {
        RealSense::next_into(self, frame, timeout)
    }
    fn lost(&self) -> u64 {
        RealSense::lost(self)
    }
    fn describe(&self) -> String {
        format!("{} ({})", self.description(), self.library().display())
    }
}

impl LiveCamera for V4l2Camera {
    fn next_into(
        &mut self,
        frame: &mut CameraFrame,
        timeout: Duration,
    ) -> Result<Next, CameraError> {
        V4l2Camera::next_into(self, frame, timeout)
    }
    fn lost(&self) -> u64 {
        V4l2Camera::lost(self)
    }
    fn describe(&self) -> String {
        self.description()
    }
}

/// Run `source` into `instance` until it ends (a recording) or `stop` is raised.
pub fn run(
    instance: &str,
    source: &Source,
    settings: &Settings,
    stop: &StopFlag,
) -> Result<CameraSummary> {
    let realsense = &settings.realsense;
    match source {
        Source::Mcap(path) => play(instance, path, stop),
        Source::RealSense => stream(
            instance,
            RealSense::open(realsense, None, monotonic_ns)?,
            stop,
        ),
        Source::RealSenseRecording(path) => stream(
            instance,
            RealSense::open(realsense, Some(path), monotonic_ns)
                .with_context(|| format!("cannot play {}", path.display()))?,
            stop,
        ),
        Source::V4l2(dev) => stream(
            instance,
            V4l2Camera::open(dev, &settings.v4l2, monotonic_ns)?,
            stop,
        ),
    }
}

/// How long one wait for a camera frame lasts: `stop` is looked at between waits.
const FRAME_WAIT: std::time::Duration = std::time::Duration::from_millis(200);

/// Publish a camera's frames into `instance` until its recording ends or `stop`.
fn stream(instance: &str, mut camera: impl LiveCamera, stop: &StopFlag) -> Result<CameraSummary> {
    let bus = doggy_bus::Bus::open(instance)?;
    let mut frames = publisher(&bus, instance)?;
    eprintln!("camera: {}", camera.describe());
    // Where a frame goes when every sample is held: read (so the camera's queue moves on)
    // and dropped.
    let mut scratch: Box<CameraFrame> = bytemuck::zeroed_box();
    let mut summary = CameraSummary::default();
    while !stop.is_raised() {
        let mut loan = frames.loan_zeroed().ok();
        let frame = match loan.as_mut() {
            Some(l) => l.payload_mut(),
            None => &mut *scratch,
        };
        match camera.next_into(frame, FRAME_WAIT)? {
            Next::Ended => break,
            Next::Pending => continue,
            Next::Frame => {}
        }
        let Some(mut loan) = loan else {
            summary.dropped += 1;
            continue;
        };
        loan.payload_mut().header.publish_ns = monotonic_ns();
        frames
            .send(loan)
            .map_err(|e| anyhow::anyhow!("cannot send a camera frame: {e}"))?;
        summary.published += 1;
    }
    summary.lost = camera.lost();
    Ok(summary)
}

fn publisher(bus: &doggy_bus::Bus, instance: &str) -> Result<doggy_bus::Publisher<CameraFrame>> {
    bus.publisher::<CameraFrame>()
        .with_context(|| format!("cannot publish camera frames on instance `{instance}` (is its own camera running? start it with --no-camera)"))
}

/// Play a recording's whole frames into `instance` at their recorded rate.
fn play(instance: &str, path: &Path, stop: &StopFlag) -> Result<CameraSummary> {
    let recording = doggy_record::read::Recording::open(path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let bus = doggy_bus::Bus::open(instance)?;
    let mut frames = publisher(&bus, instance)?;
    let mut scratch: Box<CameraFrame> = bytemuck::zeroed_box();
    let mut summary = CameraSummary::default();
    let mut origin: Option<(u64, u64)> = None; // (recorded capture, local capture) of the first frame
    let n = recording.each_frame(&mut scratch, |_, recorded| {
        if stop.is_raised() {
            return Ok(false);
        }
        let h = recorded.header;
        let (rec0, local0) = *origin.get_or_insert((h.capture_ns, monotonic_ns()));
        let capture_ns = local0 + h.capture_ns.saturating_sub(rec0);
        let ready_ns = capture_ns + h.ready_ns.saturating_sub(h.capture_ns);
        sleep_until_ns(capture_ns);
        let Ok(mut loan) = frames.loan_zeroed() else {
            summary.dropped += 1;
            return Ok(true);
        };
        let frame = loan.payload_mut();
        *frame = *recorded;
        let publish_ns = monotonic_ns();
        frame.header.capture_ns = capture_ns;
        frame.header.ready_ns = ready_ns.max(publish_ns);
        frame.header.publish_ns = publish_ns;
        frames
            .send(loan)
            .map_err(|e| doggy_record::RecordError::Encode(e.to_string()))?;
        summary.published += 1;
        Ok(true)
    })?;
    if n == 0 {
        bail!(
            "{} holds no whole camera frames ({}): record with `[record] rgbd = true`",
            path.display(),
            doggy_record::RGBD_TOPIC
        );
    }
    Ok(summary)
}
