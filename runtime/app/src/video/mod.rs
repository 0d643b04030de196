//! What `--record-video` films: a chase camera following the robot with the ball in view
//! (default), the robot's own camera, or the chase view with the robot's camera as a
//! picture-in-picture; with an overlay of time, command and catches. Frames are rendered at the
//! recorder task's releases — simulated 30 fps in lockstep at any speed — from the physics
//! snapshot, on the recorder's own thread and GL context (never the PD thread).

pub mod recorder;

use std::sync::Arc;

use doggy_contract::{CameraFrame, Command, CommandMode};
use doggy_mujoco::{Model, Snapshot, SnapshotReader};
use doggy_mujoco_render::chase::Chase;
use doggy_mujoco_render::{CameraConfig, RenderError, Renderer};
use serde::Deserialize;

/// Which view the video shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum View {
    /// Third-person camera following the robot, the ball in view.
    #[default]
    Chase,
    /// The robot's RGB-D camera (the frames perception gets).
    Robot,
    /// Chase view with the robot's camera in the top right corner.
    Pip,
}

/// `[video]`: what `--record-video` films.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VideoConfig {
    /// The view.
    pub view: View,
    /// Draw time, command and catches over the chase view.
    pub overlay: bool,
}

impl Default for VideoConfig {
    fn default() -> Self {
        Self {
            view: View::Chase,
            overlay: true,
        }
    }
}

impl VideoConfig {
    /// Nothing to check yet beyond the types; kept for symmetry with the other sections.
    pub fn validate(&self) -> Result<(), String> {
        Ok(())
    }

    /// Does the view need the robot's camera frames?
    pub fn needs_camera(&self) -> bool {
        matches!(self.view, View::Robot | View::Pip)
    }
}

/// What the overlay says.
#[derive(Debug, Clone, Default)]
pub struct OverlayState {
    /// Simulated (or executor) time, s.
    pub time_s: f64,
    /// The newest operator command.
    pub command: Option<Command>,
    /// Catches so far.
    pub catches: u32,
    /// Time of the last catch, s.
    pub last_catch_s: Option<f64>,
    /// The ball is in the mouth now.
    pub holding: bool,
}

impl OverlayState {
    fn lines(&self) -> ((String, String), (String, String)) {
        let cmd = match self.command {
            None => "none".to_string(),
            Some(c) => {
                let mode = match CommandMode::from_u8(c.mode) {
                    Some(CommandMode::Stand) => "stand",
                    Some(CommandMode::Walk) => "walk",
                    Some(CommandMode::Catch) => "catch",
                    Some(CommandMode::Stop) => "stop",
                    None => "?",
                };
                format!(
                    "{mode} vx {:+.2} vy {:+.2} yaw {:+.2}",
                    c.vx, c.vy, c.yaw_rate
                )
            }
        };
        let top = (
            "time\ncommand\ncatches".to_string(),
            format!("{:.2} s\n{cmd}\n{}", self.time_s, self.catches),
        );
        let recent = self
            .last_catch_s
            .is_some_and(|t| self.time_s - t < 1.5 && self.time_s >= t);
        let bottom = if self.holding || recent {
            (
                "CATCH".to_string(),
                match self.last_catch_s {
                    Some(t) => format!("at {t:.2} s"),
                    None => String::new(),
                },
            )
        } else {
            (String::new(), String::new())
        };
        (top, bottom)
    }
}

/// Renders the chase view from physics snapshots.
pub struct ChaseView {
    renderer: Renderer,
    snapshots: SnapshotReader,
    current: Snapshot,
    scratch: Snapshot,
    chase: Chase,
    overlay: bool,
    frame: Box<CameraFrame>,
    _model: Arc<Model>,
}

impl ChaseView {
    /// A chase view of `model` (rendered through its camera `camera` for the frame size).
    pub fn new(
        model: Arc<Model>,
        snapshots: SnapshotReader,
        camera: &str,
        overlay: bool,
    ) -> Result<Self, RenderError> {
        let renderer = Renderer::new(&model, camera, &CameraConfig::default())?;
        Ok(Self {
            renderer,
            snapshots,
            current: Snapshot::default(),
            scratch: Snapshot::default(),
            chase: Chase::default(),
            overlay,
            frame: doggy_mujoco_render::new_boxed_frame(),
            _model: model,
        })
    }

    /// Render the newest snapshot (the previous one again if none could be read); `None`
    /// before the first snapshot.
    pub fn render(&mut self, state: &OverlayState) -> Result<Option<&CameraFrame>, RenderError> {
        if self.snapshots.read_into(&mut self.scratch) {
            std::mem::swap(&mut self.current, &mut self.scratch);
        } else if self.current.seq == 0 {
            return Ok(None);
        }
        self.renderer
            .set_state(&self.current.qpos, self.current.time)?;
        let (base, quat) = self
            .renderer
            .body_pose("base")
            .ok_or_else(|| RenderError::Model("the model has no body `base`".into()))?;
        let [w, x, y, z] = quat;
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        let ball = self.renderer.body_pose("ball").map(|p| p.0);
        let cam = self.chase.update(base, yaw, ball);
        self.renderer.set_free_camera(Some(cam));
        if self.overlay {
            let mut s = state.clone();
            s.time_s = self.current.time;
            let (top, bottom) = s.lines();
            self.renderer.set_overlay(
                (top.0.as_str(), top.1.as_str()),
                (bottom.0.as_str(), bottom.1.as_str()),
            );
        }
        self.renderer.draw(&mut self.frame)?;
        Ok(Some(&*self.frame))
    }

    /// The frame last rendered.
    pub fn frame_mut(&mut self) -> &mut CameraFrame {
        &mut self.frame
    }
}

/// Copy `inset` shrunk by 4 into the top right corner of `frame` with a 2-pixel white
/// border (both BGR, rows top-down, contract size).
pub fn picture_in_picture(frame: &mut CameraFrame, inset: &CameraFrame) {
    let (w, h) = (frame.header.width as usize, frame.header.height as usize);
    let (iw, ih) = (inset.header.width as usize, inset.header.height as usize);
    if w == 0 || iw == 0 {
        return;
    }
    let (pw, ph) = (iw / 4, ih / 4);
    let (x0, y0) = (w.saturating_sub(pw + 8).max(2), 8usize);
    for y in 0..ph + 4 {
        for x in 0..pw + 4 {
            let (fx, fy) = (x0 + x - 2, y0 + y - 2);
            if fx >= w || fy >= h {
                continue;
            }
            let o = (fy * w + fx) * 3;
            let px = if x < 2 || y < 2 || x >= pw + 2 || y >= ph + 2 {
                [255, 255, 255]
            } else {
                let i = ((y - 2) * 4 * iw + (x - 2) * 4) * 3;
                [inset.bgr[i], inset.bgr[i + 1], inset.bgr[i + 2]]
            };
            frame.bgr[o..o + 3].copy_from_slice(&px);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_overlay_names_time_command_and_a_recent_catch() {
        let mut c = Command::default();
        c.mode = CommandMode::Walk as u8;
        c.vx = 0.5;
        let s = OverlayState {
            time_s: 3.2,
            command: Some(c),
            catches: 1,
            last_catch_s: Some(2.5),
            holding: false,
        };
        let (top, bottom) = s.lines();
        assert!(
            top.1.contains("3.20 s") && top.1.contains("walk vx +0.50"),
            "{top:?}"
        );
        assert_eq!(bottom.0, "CATCH");
        let later = OverlayState { time_s: 9.0, ..s };
        assert_eq!(later.lines().1 .0, "");
    }

    #[test]
    fn picture_in_picture_lands_in_the_top_right_corner() {
        let mut frame = doggy_mujoco_render::new_boxed_frame();
        let mut inset = doggy_mujoco_render::new_boxed_frame();
        for f in [&mut frame, &mut inset] {
            f.header.width = 640;
            f.header.height = 480;
        }
        inset.bgr.fill(100);
        picture_in_picture(&mut frame, &inset);
        let px = |x: usize, y: usize| frame.bgr[(y * 640 + x) * 3];
        assert_eq!(px(640 - 8 - 80, 8 + 60), 100, "inside the inset");
        assert_eq!(px(10, 10), 0, "top left untouched");
        assert_eq!(px(640 - 8 - 80, 7), 255, "border");
    }
}
