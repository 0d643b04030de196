//! Recording camera frames to a video file by piping raw BGR frames into `ffmpeg`.
//!
//! Writing blocks while ffmpeg encodes: record from a thread that may block (not a
//! real-time task).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

use doggy_contract::CameraFrame;

/// What went wrong recording a video.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// The ffmpeg program could not be found.
    #[error("`{0}` not found: install ffmpeg (Debian package `ffmpeg`) to record video")]
    FfmpegMissing(String),
    /// Bad size, frame rate or frame.
    #[error("video: {0}")]
    Invalid(String),
    /// ffmpeg could not be started, fed or finished.
    #[error("ffmpeg: {0}")]
    Ffmpeg(String),
}

/// Options of a [`VideoRecorder`].
#[derive(Debug, Clone, PartialEq)]
pub struct VideoOptions {
    /// Frames per second of the output (frames are taken as evenly spaced).
    pub fps: f64,
    /// The ffmpeg program (a name on `PATH` or a path).
    pub ffmpeg: PathBuf,
}

impl Default for VideoOptions {
    fn default() -> Self {
        Self {
            fps: 30.0,
            ffmpeg: PathBuf::from("ffmpeg"),
        }
    }
}

/// Writes frames to a video file through an `ffmpeg` child process. The container and codec
/// follow the file extension (`.mp4` → H.264 when available); pixels are stored as yuv420p so
/// every player can show them.
#[derive(Debug)]
pub struct VideoRecorder {
    child: Option<Child>,
    stdin: Option<ChildStdin>,
    width: u32,
    height: u32,
    frames: u64,
    path: PathBuf,
}

impl VideoRecorder {
    /// Starts ffmpeg writing `width`×`height` frames to `path` (overwritten if it exists).
    pub fn create(
        path: &Path,
        width: u32,
        height: u32,
        options: &VideoOptions,
    ) -> Result<Self, VideoError> {
        if width == 0 || height == 0 || !width.is_multiple_of(2) || !height.is_multiple_of(2) {
            return Err(VideoError::Invalid(format!(
                "{width}x{height}: width and height must be even and non-zero (yuv420p)"
            )));
        }
        if !(options.fps.is_finite() && options.fps > 0.0 && options.fps <= 1000.0) {
            return Err(VideoError::Invalid(format!(
                "frame rate {} not in (0, 1000]",
                options.fps
            )));
        }
        let mut child = Command::new(&options.ffmpeg)
            .args(["-hide_banner", "-loglevel", "error", "-nostdin", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "bgr24"])
            .arg("-s")
            .arg(format!("{width}x{height}"))
            .arg("-r")
            .arg(format!("{}", options.fps))
            .args(["-i", "-", "-an", "-pix_fmt", "yuv420p"])
            .arg(path)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => {
                    VideoError::FfmpegMissing(options.ffmpeg.display().to_string())
                }
                _ => VideoError::Ffmpeg(format!("cannot start {}: {e}", options.ffmpeg.display())),
            })?;
        let stdin = child.stdin.take();
        Ok(Self {
            child: Some(child),
            stdin,
            width,
            height,
            frames: 0,
            path: path.to_path_buf(),
        })
    }

    /// Starts a recorder for contract-sized frames (640×480).
    pub fn for_frames(path: &Path, options: &VideoOptions) -> Result<Self, VideoError> {
        Self::create(
            path,
            doggy_contract::CAMERA_WIDTH as u32,
            doggy_contract::CAMERA_HEIGHT as u32,
            options,
        )
    }

    /// Appends one camera frame (its header must match the recorder's size).
    pub fn write_frame(&mut self, frame: &CameraFrame) -> Result<(), VideoError> {
        if frame.header.width != self.width || frame.header.height != self.height {
            return Err(VideoError::Invalid(format!(
                "frame is {}x{}, the video {}x{}",
                frame.header.width, frame.header.height, self.width, self.height
            )));
        }
        let n = self.width as usize * self.height as usize * 3;
        match frame.bgr.get(..n) {
            Some(bgr) => self.write_bgr(bgr),
            None => Err(VideoError::Invalid(
                "frame smaller than its header says".into(),
            )),
        }
    }

    /// Appends one frame of packed BGR8 pixels, rows top-down.
    pub fn write_bgr(&mut self, bgr: &[u8]) -> Result<(), VideoError> {
        let n = self.width as usize * self.height as usize * 3;
        if bgr.len() != n {
            return Err(VideoError::Invalid(format!(
                "{} bytes given, a frame is {n}",
                bgr.len()
            )));
        }
        let stdin = self
            .stdin
            .as_mut()
            .ok_or_else(|| VideoError::Ffmpeg("recorder already finished".into()))?;
        if let Err(e) = stdin.write_all(bgr) {
            // ffmpeg died (bad path, unknown container): report its own words.
            let why = self
                .finish_inner()
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            return Err(VideoError::Ffmpeg(format!("writing frame: {e}; {why}")));
        }
        self.frames += 1;
        Ok(())
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Closes the stream, waits for ffmpeg and returns the number of frames written.
    pub fn finish(mut self) -> Result<u64, VideoError> {
        self.finish_inner()?;
        Ok(self.frames)
    }

    fn finish_inner(&mut self) -> Result<(), VideoError> {
        drop(self.stdin.take()); // EOF: ffmpeg flushes and exits
        let Some(child) = self.child.take() else {
            return Ok(());
        };
        let out = child
            .wait_with_output()
            .map_err(|e| VideoError::Ffmpeg(format!("waiting for ffmpeg: {e}")))?;
        if !out.status.success() {
            return Err(VideoError::Ffmpeg(format!(
                "writing {} failed ({}): {}",
                self.path.display(),
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            )));
        }
        Ok(())
    }
}

impl Drop for VideoRecorder {
    fn drop(&mut self) {
        // Best effort: finish the file so what was recorded is playable.
        let _ = self.finish_inner();
    }
}
