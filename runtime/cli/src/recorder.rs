//! The recorder task: every camera frame it receives, read in place, piped to a video file.

use std::path::{Path, PathBuf};

use doggy_bus::{Bus, Subscriber, Trace, Traced};
use doggy_contract::CameraFrame;
use doggy_mujoco_render::{VideoOptions, VideoRecorder};
use doggy_sched::{Task, TaskError, TickContext};

/// Writes frames to a video; lowest priority, never on a control thread.
pub struct RecorderTask {
    frames_in: Subscriber<CameraFrame>,
    video: Option<VideoRecorder>,
    path: PathBuf,
    _bus: Bus,
}

impl RecorderTask {
    /// Subscribe to frames on `instance` and start the encoder for `path`.
    pub fn new(instance: &str, path: &Path) -> Result<Self, TaskError> {
        let bus = Bus::open(instance).map_err(|e| TaskError::new(e.to_string()))?;
        let video = VideoRecorder::for_frames(path, &VideoOptions::default())
            .map_err(|e| TaskError::new(format!("--record-video {}: {e}", path.display())))?;
        Ok(Self {
            frames_in: bus
                .subscriber()
                .map_err(|e| TaskError::new(e.to_string()))?,
            video: Some(video),
            path: path.to_path_buf(),
            _bus: bus,
        })
    }
}

impl Task for RecorderTask {
    fn tick(&mut self, _ctx: &TickContext) -> Result<(), TaskError> {
        let Some(video) = self.video.as_mut() else {
            return Ok(());
        };
        while let Some(frame) = self
            .frames_in
            .receive()
            .map_err(|e| TaskError::new(e.to_string()))?
        {
            video
                .write_frame(frame.payload())
                .map_err(|e| TaskError::new(e.to_string()))?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), TaskError> {
        if let Some(video) = self.video.take() {
            let frames = video.finish().map_err(|e| TaskError::new(e.to_string()))?;
            eprintln!(
                "doggy-rt: recorded {frames} frames to {}",
                self.path.display()
            );
        }
        Ok(())
    }
}

impl Traced for RecorderTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        Vec::new()
    }
}
