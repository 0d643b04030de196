//! A V4L2 camera (any UVC colour camera, plus an optional depth node) for labs without a
//! RealSense: captured through OpenCV's V4L2 backend (Debian's OpenCV, already linked for
//! perception), which negotiates the pixel format and turns YUYV or MJPG into BGR. A UVC
//! camera reports no intrinsics: they come from `[v4l2]` (a calibration's fx, fy, cx, cy, or
//! a horizontal field of view). A depth node (`depth_device`, 16-bit, e.g. a depth camera's
//! Z16 node through uvcvideo) must already be registered to the colour image — nothing here
//! aligns it; without one, depth is 0 ("no measurement") and perception sees the ball in
//! the image but cannot place it.
//!
//! Stamps: the V4L2 buffer's timestamp (the driver's, taken at the start of the frame)
//! moved onto the runtime clock by [`ClockMap`]; arrival is when OpenCV handed the frame
//! over. OpenCV does not expose V4L2's frame counter, so frames the camera dropped are not
//! counted.
//!
//! ```no_run
//! use doggy_camera_drivers::v4l2::{V4l2Camera, V4l2Config};
//! # fn now_ns() -> u64 { 0 }
//! let mut camera = V4l2Camera::open("/dev/video0".as_ref(), &V4l2Config::default(), now_ns)?;
//! let mut frame: Box<doggy_contract::CameraFrame> = bytemuck::zeroed_box();
//! camera.next_into(&mut frame)?;
//! # Ok::<(), doggy_camera_drivers::CameraError>(())
//! ```

use std::path::{Path, PathBuf};

use doggy_contract::{CameraFrame, CAMERA_HEIGHT, CAMERA_WIDTH};
use opencv::core::{
    Mat, MatTraitConst, MatTraitConstManual, MatTraitManual, Size, CV_16UC1, CV_8UC3,
};
use opencv::prelude::{VideoCaptureTrait, VideoCaptureTraitConst};
use opencv::videoio::{self, VideoCapture};
use serde::{Deserialize, Serialize};

use crate::clock::ClockMap;
use crate::CameraError;

/// `[v4l2]`: how a V4L2 camera is opened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct V4l2Config {
    /// Requested width, pixels (the driver may pick the nearest it has; larger than the
    /// contract's 640 × 480 is scaled down).
    pub width: u32,
    /// Requested height, pixels.
    pub height: u32,
    /// Requested frames per second.
    pub fps: u32,
    /// Pixel format to ask for (`MJPG`, `YUYV`; none: the driver's default).
    pub fourcc: Option<String>,
    /// Fixed exposure in V4L2's units (`exposure_absolute`: 100 µs), auto-exposure off;
    /// none leaves the camera's own setting (docs/perception.md: the HSV thresholds want a
    /// fixed exposure).
    pub exposure: Option<f64>,
    /// Horizontal field of view, degrees, for intrinsics when `fx` is not given (69.4: a
    /// D435's colour camera).
    pub hfov_deg: f64,
    /// Focal length x at the delivered size, pixels (from a calibration).
    pub fx: Option<f64>,
    /// Focal length y, pixels (default: `fx`).
    pub fy: Option<f64>,
    /// Principal point x, pixels (default: the image centre).
    pub cx: Option<f64>,
    /// Principal point y, pixels (default: the image centre).
    pub cy: Option<f64>,
    /// A 16-bit depth node registered to the colour image (none: no depth).
    pub depth_device: Option<PathBuf>,
    /// Metres per depth unit of that node.
    pub depth_scale_m: f64,
    /// The least-delayed frame's delay from capture to arrival, ms ([`ClockMap`]).
    pub min_latency_ms: f64,
}

impl Default for V4l2Config {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            fps: 30,
            fourcc: None,
            exposure: None,
            hfov_deg: 69.4,
            fx: None,
            fy: None,
            cx: None,
            cy: None,
            depth_device: None,
            depth_scale_m: 0.001,
            min_latency_ms: 0.0,
        }
    }
}

impl V4l2Config {
    /// Refuse values no camera can take, naming the key.
    pub fn validate(&self) -> Result<(), CameraError> {
        let bad = |m: String| Err(CameraError::V4l2Config(m));
        if self.width == 0 || self.height == 0 || self.fps == 0 {
            return bad("width, height and fps must be positive".into());
        }
        if let Some(f) = &self.fourcc {
            if f.len() != 4 || !f.is_ascii() {
                return bad(format!("fourcc `{f}` is not four ASCII characters"));
            }
        }
        if !(self.hfov_deg > 1.0 && self.hfov_deg < 179.0) {
            return bad(format!("hfov_deg {} is not in (1, 179)", self.hfov_deg));
        }
        for (k, v) in [("fx", self.fx), ("fy", self.fy)] {
            if v.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
                return bad(format!("{k} must be a positive number of pixels"));
            }
        }
        if !(self.depth_scale_m.is_finite() && self.depth_scale_m > 0.0) {
            return bad("depth_scale_m must be positive".into());
        }
        if !(self.min_latency_ms.is_finite() && self.min_latency_ms >= 0.0) {
            return bad("min_latency_ms must be ≥ 0".into());
        }
        Ok(())
    }

    /// Intrinsics (fx, fy, cx, cy) at `width` × `height`, the delivered size.
    pub fn intrinsics(&self, width: u32, height: u32) -> [f64; 4] {
        let fx = self
            .fx
            .unwrap_or_else(|| (width as f64 / 2.0) / (self.hfov_deg.to_radians() / 2.0).tan());
        [
            fx,
            self.fy.unwrap_or(fx),
            self.cx.unwrap_or((width as f64 - 1.0) / 2.0),
            self.cy.unwrap_or((height as f64 - 1.0) / 2.0),
        ]
    }
}

fn cv(what: &str) -> impl Fn(opencv::Error) -> CameraError + '_ {
    move |e| CameraError::Unsupported(format!("V4L2 {what}: {e}"))
}

/// An open V4L2 camera.
pub struct V4l2Camera {
    color: VideoCapture,
    depth: Option<VideoCapture>,
    config: V4l2Config,
    device: PathBuf,
    clock: ClockMap,
    now_ns: fn() -> u64,
    seq: u64,
    color_mat: Mat,
    depth_mat: Mat,
    scaled: Mat,
}

fn open_node(path: &Path, what: &str) -> Result<VideoCapture, CameraError> {
    if !path.exists() {
        return Err(CameraError::NoV4l2Device(path.to_path_buf()));
    }
    let name = path
        .to_str()
        .ok_or_else(|| CameraError::V4l2Config(format!("{} is not UTF-8", path.display())))?;
    let cap = VideoCapture::from_file(name, videoio::CAP_V4L2).map_err(cv(what))?;
    if !cap.is_opened().map_err(cv(what))? {
        return Err(CameraError::Unsupported(format!(
            "{} cannot be opened as a V4L2 capture device (is it a video node this user may read: `v4l2-ctl -d {} --all`?)",
            path.display(),
            path.display()
        )));
    }
    Ok(cap)
}

/// Ask a node for `[v4l2]`'s width, height and rate (the driver picks the nearest it has).
fn request_size(
    cap: &mut VideoCapture,
    config: &V4l2Config,
    what: &str,
) -> Result<(), CameraError> {
    for (prop, v) in [
        (videoio::CAP_PROP_FRAME_WIDTH, config.width as f64),
        (videoio::CAP_PROP_FRAME_HEIGHT, config.height as f64),
        (videoio::CAP_PROP_FPS, config.fps as f64),
    ] {
        cap.set(prop, v).map_err(cv(what))?;
    }
    Ok(())
}

impl V4l2Camera {
    /// Open `device` (and `[v4l2] depth_device`) as `config` asks; `now_ns` is the runtime
    /// clock the stamps are mapped onto.
    pub fn open(
        device: &Path,
        config: &V4l2Config,
        now_ns: fn() -> u64,
    ) -> Result<Self, CameraError> {
        config.validate()?;
        let mut color = open_node(device, "colour")?;
        if let Some(f) = &config.fourcc {
            let c: Vec<char> = f.chars().collect();
            let code =
                videoio::VideoWriter::fourcc(c[0], c[1], c[2], c[3]).map_err(cv("fourcc"))?;
            color
                .set(videoio::CAP_PROP_FOURCC, f64::from(code))
                .map_err(cv("fourcc"))?;
        }
        request_size(&mut color, config, "size")?;
        if let Some(e) = config.exposure {
            // V4L2's V4L2_EXPOSURE_MANUAL is 1 (OpenCV passes the value through).
            color
                .set(videoio::CAP_PROP_AUTO_EXPOSURE, 1.0)
                .map_err(cv("auto-exposure"))?;
            color
                .set(videoio::CAP_PROP_EXPOSURE, e)
                .map_err(cv("exposure"))?;
        }
        let depth = match &config.depth_device {
            None => None,
            Some(path) => {
                let mut d = open_node(path, "depth")?;
                // The 16-bit values as they are, not turned into colour.
                d.set(videoio::CAP_PROP_CONVERT_RGB, 0.0)
                    .map_err(cv("depth format"))?;
                request_size(&mut d, config, "depth size")?;
                Some(d)
            }
        };
        Ok(Self {
            color,
            depth,
            config: config.clone(),
            device: device.to_path_buf(),
            clock: ClockMap::new((config.min_latency_ms * 1e6) as u64),
            now_ns,
            seq: 0,
            color_mat: Mat::default(),
            depth_mat: Mat::default(),
            scaled: Mat::default(),
        })
    }

    /// What is streaming, for the log.
    pub fn description(&self) -> String {
        let w = self.color.get(videoio::CAP_PROP_FRAME_WIDTH).unwrap_or(0.0);
        let h = self
            .color
            .get(videoio::CAP_PROP_FRAME_HEIGHT)
            .unwrap_or(0.0);
        let fps = self.color.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
        let depth = match &self.config.depth_device {
            Some(d) => format!(", depth {}", d.display()),
            None => ", no depth".into(),
        };
        format!("V4L2 {} {w}×{h} @ {fps} fps{depth}", self.device.display())
    }

    /// Wait for the next frame (V4L2 delivers at the camera's rate) and write it into
    /// `frame`: colour (scaled down to fit the contract if larger), depth or zeros, the
    /// configured intrinsics, `seq` counting from 1, capture and arrival stamps.
    pub fn next_into(&mut self, frame: &mut CameraFrame) -> Result<(), CameraError> {
        if !self.color.read(&mut self.color_mat).map_err(cv("read"))? {
            return Err(CameraError::Unsupported(format!(
                "{} gave no frame (unplugged?)",
                self.device.display()
            )));
        }
        let arrival_ns = (self.now_ns)();
        let device_ms = self
            .color
            .get(videoio::CAP_PROP_POS_MSEC)
            .map_err(cv("timestamp"))?;
        let depth = match &mut self.depth {
            Some(d) => {
                if !d.read(&mut self.depth_mat).map_err(cv("depth read"))? {
                    return Err(CameraError::Unsupported(
                        "the depth node gave no frame".into(),
                    ));
                }
                Some(&self.depth_mat)
            }
            None => None,
        };
        fill_frame(
            &self.color_mat,
            depth,
            &self.config,
            &mut self.scaled,
            frame,
        )?;
        self.seq += 1;
        let h = &mut frame.header;
        h.seq = self.seq;
        h.capture_ns = if device_ms > 0.0 {
            self.clock.capture_ns((device_ms * 1e6) as u64, arrival_ns)
        } else {
            arrival_ns
        };
        h.ready_ns = arrival_ns;
        Ok(())
    }
}

/// Write a BGR colour image and an optional 16-bit depth image (same size) into `frame`
/// with the intrinsics `config` gives for that size; an image larger than the contract's
/// 640 × 480 is scaled down to fit (keeping its aspect, intrinsics scaled alike), using
/// `scratch`. Stamps and `seq` are left to the caller.
pub fn fill_frame(
    color: &Mat,
    depth: Option<&Mat>,
    config: &V4l2Config,
    scratch: &mut Mat,
    frame: &mut CameraFrame,
) -> Result<(), CameraError> {
    if color.typ() != CV_8UC3 {
        return Err(CameraError::Unsupported(format!(
            "the colour image is OpenCV type {}, not 8-bit BGR",
            color.typ()
        )));
    }
    let (w, h) = (color.cols() as u32, color.rows() as u32);
    let [mut fx, mut fy, mut cx, mut cy] = config.intrinsics(w, h);
    let scale = (CAMERA_WIDTH as f64 / w as f64)
        .min(CAMERA_HEIGHT as f64 / h as f64)
        .min(1.0);
    let fit = |m: &Mat, out: &mut Mat, interpolation: i32| -> Result<(), CameraError> {
        let size = Size::new(
            ((w as f64 * scale).floor() as i32).max(1),
            ((h as f64 * scale).floor() as i32).max(1),
        );
        opencv::imgproc::resize(m, out, size, 0.0, 0.0, interpolation).map_err(cv("resize"))
    };
    let color = if scale < 1.0 {
        fit(color, scratch, opencv::imgproc::INTER_AREA)?;
        fx *= scale;
        fy *= scale;
        // Pixel centres at integer coordinates: c ↦ (c + 0.5)·s − 0.5.
        cx = (cx + 0.5) * scale - 0.5;
        cy = (cy + 0.5) * scale - 0.5;
        &*scratch
    } else {
        color
    };
    let (fw, fh) = (color.cols() as usize, color.rows() as usize);
    copy_rows(color, fw * 3, &mut frame.bgr)?;
    match depth {
        Some(d) => {
            let d16 = as_depth16(d, w as usize, h as usize)?;
            if scale < 1.0 {
                // Nearest: averaging depths across the ball's edge would invent distances.
                let mut small = Mat::default();
                fit(&d16, &mut small, opencv::imgproc::INTER_NEAREST)?;
                copy_depth(&small, fw, &mut frame.depth)?;
            } else {
                copy_depth(&d16, fw, &mut frame.depth)?;
            }
        }
        None => frame.depth[..fw * fh].fill(0),
    }
    let hd = &mut frame.header;
    hd.width = fw as u32;
    hd.height = fh as u32;
    hd.fx = fx as f32;
    hd.fy = fy as f32;
    hd.cx = cx as f32;
    hd.cy = cy as f32;
    hd.depth_scale = config.depth_scale_m as f32;
    Ok(())
}

/// Rows of `m` (`row_bytes` each) packed into `out`.
fn copy_rows(m: &Mat, row_bytes: usize, out: &mut [u8]) -> Result<(), CameraError> {
    for r in 0..m.rows() {
        let row = m.row(r).map_err(cv("row"))?;
        let bytes = row.data_bytes().map_err(cv("row"))?;
        let at = r as usize * row_bytes;
        out[at..at + row_bytes].copy_from_slice(&bytes[..row_bytes]);
    }
    Ok(())
}

fn copy_depth(m: &Mat, width: usize, out: &mut [u16]) -> Result<(), CameraError> {
    for r in 0..m.rows() {
        let row = m.row(r).map_err(cv("depth row"))?;
        let values = row.data_typed::<u16>().map_err(cv("depth row"))?;
        let at = r as usize * width;
        out[at..at + width].copy_from_slice(&values[..width]);
    }
    Ok(())
}

/// A depth node's image as 16-bit values of the colour image's size: OpenCV gives a
/// 16-bit image, or (formats it does not know) the raw buffer as bytes.
fn as_depth16(d: &Mat, w: usize, h: usize) -> Result<Mat, CameraError> {
    if d.typ() == CV_16UC1 && d.cols() as usize == w && d.rows() as usize == h {
        return d.try_clone().map_err(cv("depth"));
    }
    let bytes = d.data_bytes().map_err(cv("depth"))?;
    if d.is_continuous() && bytes.len() == w * h * 2 {
        let mut out = Mat::new_rows_cols_with_default(
            h as i32,
            w as i32,
            CV_16UC1,
            opencv::core::Scalar::all(0.0),
        )
        .map_err(cv("depth"))?;
        let dst = out.data_bytes_mut().map_err(cv("depth"))?;
        dst.copy_from_slice(bytes);
        return Ok(out);
    }
    Err(CameraError::Unsupported(format!(
        "the depth node gives {}×{} of OpenCV type {} ({} bytes), not 16-bit values of the colour image's {w}×{h}: is it registered to the colour camera?",
        d.cols(),
        d.rows(),
        d.typ(),
        bytes.len()
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Scalar, Vec3b};
    use opencv::prelude::MatTrait;

    fn image(w: i32, h: i32) -> Mat {
        let mut m = Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::all(0.0)).unwrap();
        for r in 0..h {
            for c in 0..w {
                *m.at_2d_mut::<Vec3b>(r, c).unwrap() = Vec3b::from([c as u8, r as u8, 7]);
            }
        }
        m
    }

    #[test]
    fn a_frame_the_contract_fits_is_copied_row_by_row_with_its_intrinsics() {
        let cfg = V4l2Config {
            fx: Some(400.0),
            ..V4l2Config::default()
        };
        let color = image(320, 240);
        let depth =
            Mat::new_rows_cols_with_default(240, 320, CV_16UC1, Scalar::all(1234.0)).unwrap();
        let mut frame: Box<CameraFrame> = bytemuck::zeroed_box();
        fill_frame(&color, Some(&depth), &cfg, &mut Mat::default(), &mut frame).unwrap();
        let h = frame.header;
        assert_eq!((h.width, h.height), (320, 240));
        assert_eq!((h.fx, h.fy, h.cx, h.cy), (400.0, 400.0, 159.5, 119.5));
        // Pixel (row 10, column 200): B = column, G = row, packed at width 320.
        let at = (10 * 320 + 200) * 3;
        assert_eq!(&frame.bgr[at..at + 3], &[200, 10, 7]);
        assert_eq!(frame.depth[10 * 320 + 200], 1234);
        assert_eq!(h.depth_scale, 0.001);
    }

    #[test]
    fn a_larger_frame_is_scaled_to_fit_and_its_intrinsics_with_it() {
        let cfg = V4l2Config::default();
        let color = image(1280, 720);
        let mut frame: Box<CameraFrame> = bytemuck::zeroed_box();
        fill_frame(&color, None, &cfg, &mut Mat::default(), &mut frame).unwrap();
        let h = frame.header;
        assert_eq!((h.width, h.height), (640, 360), "half size, aspect kept");
        let [fx, _, cx, _] = cfg.intrinsics(1280, 720);
        assert!((f64::from(h.fx) - fx / 2.0).abs() < 1e-3);
        assert!((f64::from(h.cx) - ((cx + 0.5) / 2.0 - 0.5)).abs() < 1e-3);
        // No depth node: no measurement anywhere.
        assert!(frame.depth[..640 * 360].iter().all(|&d| d == 0));
        // 69.4° across 640 pixels.
        assert!((f64::from(h.fx) - 320.0 / (34.7f64.to_radians().tan())).abs() < 1e-2);
    }

    #[test]
    fn a_depth_node_of_another_size_is_refused_naming_the_registration() {
        let color = image(64, 48);
        let depth = Mat::new_rows_cols_with_default(24, 32, CV_16UC1, Scalar::all(1.0)).unwrap();
        let mut frame: Box<CameraFrame> = bytemuck::zeroed_box();
        let e = fill_frame(
            &color,
            Some(&depth),
            &V4l2Config::default(),
            &mut Mat::default(),
            &mut frame,
        )
        .unwrap_err();
        assert!(e.to_string().contains("registered"), "{e}");
    }

    #[test]
    fn a_missing_device_is_one_clear_error() {
        let e = V4l2Camera::open(
            "/dev/video-doggy-none".as_ref(),
            &V4l2Config::default(),
            || 0,
        )
        .err()
        .expect("no such device");
        assert!(e.to_string().contains("/dev/video-doggy-none"), "{e}");
        assert!(!e.to_string().contains('\n'), "{e}");
    }

    #[test]
    fn bad_settings_are_refused_by_key() {
        let e = V4l2Config {
            fourcc: Some("MJPEG".into()),
            ..V4l2Config::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("fourcc"), "{e}");
    }
}
