//! The recorder task of `--record-video`: one video frame per release (30 Hz, simulated time
//! in lockstep), piped to ffmpeg. What the frame shows is `[video] view`: the chase camera
//! (rendered here from the physics snapshot), the robot's camera frames (read in place from
//! the bus), or both (see `video`).

use std::path::{Path, PathBuf};

use doggy_bus::{PortDecl, Ports, Subscriber, TaskPorts, Trace, Traced};
use doggy_contract::{topic, CameraFrame, Command, GroundTruth};
use doggy_mujoco_render::{VideoOptions, VideoRecorder};
use doggy_sched::{Task, TaskError, TickContext};

use super::{ChaseView, OverlayState, View};

/// Where the chase view comes from (MuJoCo backend only).
pub struct ChaseParts {
    /// The backend's model.
    pub model: std::sync::Arc<doggy_mujoco::Model>,
    /// The backend's state snapshots.
    pub snapshots: doggy_mujoco::SnapshotReader,
    /// A camera of the model (for the frame size and GL setup).
    pub camera: String,
}

/// Writes frames to a video; lowest priority, never on a control thread.
pub struct RecorderTask {
    view: View,
    frames_in: Option<Subscriber<CameraFrame>>,
    commands_in: Subscriber<Command>,
    truth_in: Subscriber<GroundTruth>,
    chase: Option<ChaseView>,
    /// The robot camera's newest frame (picture-in-picture).
    inset: Option<Box<CameraFrame>>,
    overlay: OverlayState,
    video: Option<VideoRecorder>,
    path: PathBuf,
}

impl RecorderTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[
            PortDecl::of::<CameraFrame>(topic::CAMERA_FRAME),
            PortDecl::of::<Command>(topic::COMMAND),
            PortDecl::of::<GroundTruth>(topic::GROUND_TRUTH),
        ],
        outputs: &[],
    };

    /// Subscribe on `instance` and start the encoder for `path`. `chase` is needed for the
    /// chase and picture-in-picture views.
    pub fn new(
        ports: &Ports,
        path: &Path,
        config: &super::VideoConfig,
        chase: Option<ChaseParts>,
    ) -> Result<Self, TaskError> {
        let chase = match (config.view, chase) {
            (View::Robot, _) => None,
            (_, Some(p)) => Some(
                ChaseView::new(p.model, p.snapshots, &p.camera, config.overlay)
                    .map_err(|e| TaskError::new(format!("--record-video chase view: {e}")))?,
            ),
            (_, None) => {
                return Err(TaskError::new(
                    "--record-video: the chase view needs the MuJoCo backend; set [video] view = \"robot\"",
                ))
            }
        };
        let video = VideoRecorder::for_frames(path, &VideoOptions::default())
            .map_err(|e| TaskError::new(format!("--record-video {}: {e}", path.display())))?;
        Ok(Self {
            view: config.view,
            frames_in: if config.needs_camera() {
                Some(ports.subscriber(topic::CAMERA_FRAME)?)
            } else {
                None
            },
            commands_in: ports.subscriber(topic::COMMAND)?,
            truth_in: ports.subscriber(topic::GROUND_TRUTH)?,
            chase,
            inset: (config.view == View::Pip).then(doggy_mujoco_render::new_boxed_frame),
            overlay: OverlayState::default(),
            video: Some(video),
            path: path.to_path_buf(),
        })
    }

    fn update_overlay(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        let mut c = Command::default();
        if self.commands_in.latest_into(&mut c)? {
            self.overlay.command = Some(c);
        }
        while let Some(s) = self.truth_in.receive()? {
            let g = s.payload();
            let held = g.caught != 0;
            if held && !self.overlay.holding {
                self.overlay.catches += 1;
                self.overlay.last_catch_s = Some(g.sim_time_s);
            }
            self.overlay.holding = held;
        }
        // The chase view draws the snapshot's simulated time.
        self.overlay.time_s = ctx.now_ns as f64 * 1e-9;
        Ok(())
    }
}

impl Task for RecorderTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        if self.video.is_none() {
            return Ok(());
        }
        self.update_overlay(ctx)?;
        match self.view {
            View::Robot => {
                let Some(frames) = self.frames_in.as_mut() else {
                    return Ok(());
                };
                while let Some(frame) = frames.receive()? {
                    if let Some(video) = self.video.as_mut() {
                        video.write_frame(frame.payload())?;
                    }
                }
            }
            View::Chase | View::Pip => {
                if let (Some(frames), Some(inset)) = (self.frames_in.as_mut(), self.inset.as_mut())
                {
                    if let Some(f) = frames.latest_sample()? {
                        inset.header = f.payload().header;
                        inset.bgr.copy_from_slice(&f.payload().bgr);
                    }
                }
                let Some(chase) = self.chase.as_mut() else {
                    return Ok(());
                };
                let rendered = chase
                    .render(&self.overlay)
                    .map_err(|e| TaskError::new(format!("chase view: {e}")))?
                    .is_some();
                if !rendered {
                    return Ok(());
                }
                if let Some(inset) = &self.inset {
                    if inset.header.width > 0 {
                        super::picture_in_picture(chase.frame_mut(), inset);
                    }
                }
                if let Some(video) = self.video.as_mut() {
                    video.write_frame(chase.frame_mut())?;
                }
            }
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), TaskError> {
        if let Some(video) = self.video.take() {
            let frames = video.finish()?;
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
