//! A V4L2 camera (any UVC colour camera, plus an optional depth node) for labs without a
//! RealSense: captured with the kernel's V4L2 ioctls and memory-mapped buffers (the `v4l`
//! crate; no library at run time), YUYV turned into BGR by OpenCV's imgproc (linked for
//! perception anyway) and MJPG decoded in Rust (`jpeg-decoder`). A UVC camera reports no
//! intrinsics: they come from `[v4l2]` (a calibration's fx, fy, cx, cy, or
//! a horizontal field of view). A depth node (`depth_device`, 16-bit, e.g. a depth camera's
//! Z16 node through uvcvideo) must already be registered to the colour image — nothing here
//! aligns it; without one, depth is 0 ("no measurement") and perception sees the ball in
//! the image but cannot place it.
//!
//! Stamps: the V4L2 buffer's timestamp (the driver's, taken at the start of the frame)
//! moved onto the runtime clock by [`ClockMap`]; arrival is when the buffer was dequeued.
//! `seq` is V4L2's frame counter plus one, so a frame the driver dropped is a gap, counted
//! as lost.
//!
//! ```no_run
//! use doggy_camera_drivers::v4l2::{V4l2Camera, V4l2Config};
//! # fn now_ns() -> u64 { 0 }
//! let mut camera = V4l2Camera::open("/dev/video0".as_ref(), &V4l2Config::default(), now_ns)?;
//! let mut frame: Box<doggy_contract::CameraFrame> = bytemuck::zeroed_box();
//! camera.next_into(&mut frame, std::time::Duration::from_millis(200))?;
//! # Ok::<(), doggy_camera_drivers::CameraError>(())
//! ```

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use doggy_contract::{CameraFrame, CameraHeader, CAMERA_HEIGHT, CAMERA_WIDTH};
use doggy_hal::{CameraHal, HalError};
use opencv::core::{
    Mat, MatTraitConst, MatTraitConstManual, MatTraitManual, Size, CV_16UC1, CV_8UC2, CV_8UC3,
};
use serde::{Deserialize, Serialize};
use v4l::buffer::Type;
use v4l::capability::Flags;
use v4l::control::{Control, Value};
use v4l::io::traits::CaptureStream;
use v4l::prelude::{Device, MmapStream};
use v4l::video::capture::Parameters;
use v4l::video::Capture;
use v4l::FourCC;

use crate::clock::ClockMap;
use crate::CameraError;
use crate::Next;

/// `[v4l2]`: how a V4L2 camera is opened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct V4l2Config {
    /// The colour node, when the V4L2 camera is the run's own (`[graph.tasks.camera] kind =
    /// "v4l2"`); `doggy-rt camera --source v4l2:DEVICE` names it on the command line.
    pub device: Option<PathBuf>,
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
            device: None,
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

// V4L2's control ids (videodev2.h) and the manual exposure mode.
const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
const EXPOSURE_MANUAL: i64 = 1;

/// The colour formats this driver reads.
const COLOR_FORMATS: [&[u8; 4]; 4] = [b"YUYV", b"MJPG", b"BGR3", b"RGB3"];

/// One dequeued frame: its bytes in the mapped buffer, the driver's timestamp and counter.
struct Captured<'a> {
    bytes: &'a [u8],
    device_ns: u64,
    sequence: u32,
}

/// One open V4L2 node streaming into memory-mapped buffers.
struct Node {
    path: PathBuf,
    // Field order is drop order: the stream (its buffers) before the device.
    stream: MmapStream<'static>,
    device: Device,
    width: u32,
    height: u32,
    fourcc: FourCC,
}

impl Node {
    /// Open `path`, ask for `[v4l2]`'s size and rate and `fourcc` (or any of `accept`), and
    /// map its buffers.
    fn open(
        path: &Path,
        config: &V4l2Config,
        fourcc: Option<FourCC>,
        accept: &[&[u8; 4]],
    ) -> Result<Self, CameraError> {
        if !path.exists() {
            return Err(CameraError::NoV4l2Device(path.to_path_buf()));
        }
        let not_a_camera = |why: String| {
            CameraError::Unsupported(format!(
                "{} cannot be opened as a V4L2 capture device ({why}; `v4l2-ctl -d {} --all` tells what it is)",
                path.display(),
                path.display()
            ))
        };
        let device = Device::with_path(path).map_err(|e| not_a_camera(e.to_string()))?;
        let caps = device
            .query_caps()
            .map_err(|e| not_a_camera(e.to_string()))?;
        if !caps.capabilities.contains(Flags::VIDEO_CAPTURE) {
            return Err(not_a_camera(format!("{} captures no video", caps.card)));
        }
        let io = |what: &'static str| {
            move |e: std::io::Error| {
                CameraError::Unsupported(format!("{}: {what}: {e}", path.display()))
            }
        };
        let mut format = device.format().map_err(io("format"))?;
        format.width = config.width;
        format.height = config.height;
        if let Some(f) = fourcc {
            format.fourcc = f;
        }
        let format = device.set_format(&format).map_err(io("format"))?;
        if !accept.iter().any(|a| format.fourcc.repr == **a) {
            return Err(CameraError::Unsupported(format!(
                "{} streams {} here, which this driver does not read (it reads {}): set [v4l2] fourcc",
                path.display(),
                format.fourcc,
                accept
                    .iter()
                    .map(|a| String::from_utf8_lossy(*a).into_owned())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        device
            .set_params(&Parameters::with_fps(config.fps))
            .map_err(io("frame rate"))?;
        let stream =
            MmapStream::with_buffers(&device, Type::VideoCapture, 4).map_err(io("buffers"))?;
        Ok(Self {
            path: path.to_path_buf(),
            stream,
            device,
            width: format.width,
            height: format.height,
            fourcc: format.fourcc,
        })
    }

    /// The next frame, or `None` when none came within the stream's timeout.
    fn next(&mut self) -> Result<Option<Captured<'_>>, CameraError> {
        match self.stream.next() {
            Ok((bytes, meta)) => {
                let ts = meta.timestamp;
                let used = (meta.bytesused as usize).min(bytes.len());
                Ok(Some(Captured {
                    bytes: &bytes[..used],
                    device_ns: (ts.sec as u64) * 1_000_000_000 + (ts.usec as u64) * 1_000,
                    sequence: meta.sequence,
                }))
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => Ok(None),
            Err(e) => Err(CameraError::Unsupported(format!(
                "{}: no frame ({e}): unplugged?",
                self.path.display()
            ))),
        }
    }
}

/// An open V4L2 camera.
pub struct V4l2Camera {
    color: Node,
    depth: Option<Node>,
    config: V4l2Config,
    clock: ClockMap,
    now_ns: fn() -> u64,
    frame_wait: Duration,
    seq: u64,
    last_sequence: Option<u32>,
    lost: u64,
    bgr: Mat,
    depth_mat: Mat,
    scaled: Mat,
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
        let wanted = config
            .fourcc
            .as_deref()
            .map(|f| FourCC::new(&f.as_bytes().try_into().unwrap_or(*b"    ")));
        let color = Node::open(device, config, wanted, &COLOR_FORMATS)?;
        if let Some(e) = config.exposure {
            let set = |id, v| {
                color.device.set_control(Control {
                    id,
                    value: Value::Integer(v),
                })
            };
            set(CID_EXPOSURE_AUTO, EXPOSURE_MANUAL)
                .and_then(|()| set(CID_EXPOSURE_ABSOLUTE, e.round() as i64))
                .map_err(|err| {
                    CameraError::Unsupported(format!(
                        "{}: a fixed exposure of {e}: {err}",
                        device.display()
                    ))
                })?;
        }
        let depth = match &config.depth_device {
            None => None,
            Some(path) => Some(Node::open(
                path,
                config,
                Some(FourCC::new(b"Z16 ")),
                &[b"Z16 "],
            )?),
        };
        Ok(Self {
            // One frame period and a half: a camera that stopped is told from one that is slow.
            frame_wait: Duration::from_secs_f64(1.5 / f64::from(config.fps)),
            color,
            depth,
            config: config.clone(),
            clock: ClockMap::new((config.min_latency_ms * 1e6) as u64),
            now_ns,
            seq: 0,
            last_sequence: None,
            lost: 0,
            bgr: Mat::default(),
            depth_mat: Mat::default(),
            scaled: Mat::default(),
        })
    }

    /// What is streaming, for the log.
    pub fn description(&self) -> String {
        let c = &self.color;
        let depth = match &self.depth {
            Some(d) => format!(", depth {} {}×{}", d.path.display(), d.width, d.height),
            None => ", no depth".into(),
        };
        format!(
            "V4L2 {} {} {}×{} @ {} fps{depth}",
            c.path.display(),
            c.fourcc,
            c.width,
            c.height,
            self.config.fps
        )
    }

    /// Frames the driver numbered but never delivered.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Wait up to `timeout` (at least the stream's own, 1.5 frame periods) for the next
    /// frame and write it into `frame`: colour (scaled down to fit the contract if larger),
    /// depth or zeros, the configured intrinsics, `seq` from the driver's counter, capture
    /// and arrival stamps.
    pub fn next_into(
        &mut self,
        frame: &mut CameraFrame,
        timeout: Duration,
    ) -> Result<Next, CameraError> {
        let wait = timeout.max(self.frame_wait);
        self.color.stream.set_timeout(wait);
        if let Some(d) = &mut self.depth {
            // A depth node that stops must not hold the colour stream up for ever.
            d.stream.set_timeout(wait);
        }
        let (w, h, fourcc) = (self.color.width, self.color.height, self.color.fourcc);
        let Some(Captured {
            bytes,
            device_ns,
            sequence,
        }) = self.color.next()?
        else {
            return Ok(Next::Pending);
        };
        let arrival_ns = (self.now_ns)();
        to_bgr(bytes, w, h, fourcc, &mut self.bgr)?;
        if let Some(last) = self.last_sequence {
            self.lost += u64::from(sequence.wrapping_sub(last).saturating_sub(1));
        }
        self.last_sequence = Some(sequence);
        let depth = match &mut self.depth {
            Some(d) => {
                let (dw, dh) = (d.width, d.height);
                let Some(Captured { bytes, .. }) = d.next()? else {
                    return Err(CameraError::Unsupported(format!(
                        "{}: the depth node gave no frame beside the colour one",
                        d.path.display()
                    )));
                };
                depth16_from_bytes(bytes, dw, dh, &mut self.depth_mat)?;
                Some(&self.depth_mat)
            }
            None => None,
        };
        fill_frame(&self.bgr, depth, &self.config, &mut self.scaled, frame)?;
        self.seq = u64::from(sequence) + 1;
        let hd = &mut frame.header;
        hd.seq = self.seq;
        hd.capture_ns = self.clock.capture_ns(device_ns, arrival_ns);
        hd.ready_ns = arrival_ns;
        Ok(Next::Frame)
    }
}

/// A V4L2 camera as the run's camera (`[graph.tasks.camera] kind = "v4l2"`, `[v4l2]
/// device`): V4L2 blocks until the next frame, so a thread of its own waits on the driver and
/// leaves the newest frame in a slot; the camera task takes it when its tick finds one new.
pub struct V4l2RunCamera {
    shared: Arc<Slot>,
    thread: Option<std::thread::JoinHandle<()>>,
    geometry: CameraHeader,
    description: String,
    held_ready_ns: u64,
}

/// Where the capture thread leaves its newest frame.
struct Slot {
    newest: Mutex<Newest>,
    stop: AtomicBool,
}

struct Newest {
    frame: Box<CameraFrame>,
    fresh: bool,
    /// Why the capture thread stopped, if it did.
    error: Option<String>,
}

/// How long start-up waits for the first frame.
const FIRST_FRAME_WAIT: Duration = Duration::from_secs(5);

impl V4l2RunCamera {
    /// Open `[v4l2] device` (and its depth node) and start the capture thread.
    pub fn open(config: &V4l2Config, now_ns: fn() -> u64) -> Result<Self, CameraError> {
        let device = config.device.as_deref().ok_or_else(|| {
            CameraError::V4l2Config(
                "device is not set: the run's camera kind `v4l2` needs the camera's node (device = \"/dev/video0\")".into(),
            )
        })?;
        let mut camera = V4l2Camera::open(device, config, now_ns)?;
        let geometry = fitted_geometry(config, camera.color.width, camera.color.height);
        let description = camera.description();
        let shared = Arc::new(Slot {
            newest: Mutex::new(Newest {
                frame: zeroed_frame(),
                fresh: false,
                error: None,
            }),
            stop: AtomicBool::new(false),
        });
        let slot = shared.clone();
        let thread = std::thread::Builder::new()
            .name("v4l2-capture".into())
            .spawn(move || {
                let mut spare = zeroed_frame();
                while !slot.stop.load(Ordering::Relaxed) {
                    match camera.next_into(&mut spare, Duration::ZERO) {
                        Ok(Next::Frame) => {
                            let mut newest = slot.newest.lock().unwrap_or_else(|p| p.into_inner());
                            std::mem::swap(&mut newest.frame, &mut spare);
                            newest.fresh = true;
                        }
                        Ok(_) => {}
                        Err(e) => {
                            slot.newest.lock().unwrap_or_else(|p| p.into_inner()).error =
                                Some(e.to_string());
                            return;
                        }
                    }
                }
            })
            .map_err(|e| {
                CameraError::Unsupported(format!("cannot start the capture thread: {e}"))
            })?;
        Ok(Self {
            shared,
            thread: Some(thread),
            geometry,
            description,
            held_ready_ns: 0,
        })
    }

    fn newest(&self) -> std::sync::MutexGuard<'_, Newest> {
        self.shared.newest.lock().unwrap_or_else(|p| p.into_inner())
    }
}

fn zeroed_frame() -> Box<CameraFrame> {
    // 1.5 MB: built on the heap, not on the stack.
    bytemuck::zeroed_box()
}

impl Drop for V4l2RunCamera {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            // The thread wakes within 1.5 frame periods (its wait on the driver).
            let _ = t.join();
        }
    }
}

impl CameraHal for V4l2RunCamera {
    fn header(&self) -> CameraHeader {
        self.geometry
    }

    fn warm_up(&mut self) -> Result<(), HalError> {
        let deadline = std::time::Instant::now() + FIRST_FRAME_WAIT;
        loop {
            {
                let n = self.newest();
                if let Some(e) = &n.error {
                    return Err(HalError::Camera(e.clone()));
                }
                if n.fresh {
                    return Ok(());
                }
            }
            if std::time::Instant::now() > deadline {
                return Err(HalError::Camera(format!(
                    "{}: no frame within {} s",
                    self.description,
                    FIRST_FRAME_WAIT.as_secs()
                )));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn frame_ready(&mut self) -> Result<bool, HalError> {
        let n = self.newest();
        match &n.error {
            Some(e) => Err(HalError::Camera(e.clone())),
            None => Ok(n.fresh),
        }
    }

    fn capture(&mut self, frame: &mut CameraFrame) -> Result<Option<u64>, HalError> {
        {
            let mut n = self.newest();
            if !n.fresh {
                return Err(HalError::Camera("no new frame to capture".into()));
            }
            *frame = *n.frame;
            n.fresh = false;
        }
        self.held_ready_ns = frame.header.ready_ns;
        Ok(Some(frame.header.capture_ns))
    }

    fn modelled_ready_ns(&mut self, _capture_ns: u64) -> u64 {
        // The real arrival of the frame just taken, not a model.
        self.held_ready_ns
    }
}

/// A frame of `fourcc` (one of [`COLOR_FORMATS`]) as a BGR image in `out`.
fn to_bgr(bytes: &[u8], w: u32, h: u32, fourcc: FourCC, out: &mut Mat) -> Result<(), CameraError> {
    let (wi, hi) = (w as i32, h as i32);
    let short = |need: usize| {
        CameraError::Unsupported(format!(
            "a {fourcc} frame of {} bytes is short of the {need} that {w}×{h} takes",
            bytes.len()
        ))
    };
    let image = |data: &[u8], typ: i32, channels: usize| -> Result<Mat, CameraError> {
        let need = w as usize * h as usize * channels;
        if data.len() < need {
            return Err(short(need));
        }
        let mut m = Mat::new_rows_cols_with_default(hi, wi, typ, opencv::core::Scalar::all(0.0))
            .map_err(cv("frame"))?;
        m.data_bytes_mut()
            .map_err(cv("frame"))?
            .copy_from_slice(&data[..need]);
        Ok(m)
    };
    let packed = |typ: i32, channels: usize| image(bytes, typ, channels);
    let convert = |m: &Mat, code: i32, out: &mut Mat| {
        opencv::imgproc::cvt_color_def(m, out, code).map_err(cv("colour conversion"))
    };
    match &fourcc.repr {
        b"YUYV" => convert(
            &packed(CV_8UC2, 2)?,
            opencv::imgproc::COLOR_YUV2BGR_YUYV,
            out,
        ),
        b"BGR3" => {
            *out = packed(CV_8UC3, 3)?;
            Ok(())
        }
        b"RGB3" => convert(&packed(CV_8UC3, 3)?, opencv::imgproc::COLOR_RGB2BGR, out),
        b"MJPG" => {
            let mut decoder = jpeg_decoder::Decoder::new(bytes);
            let rgb = decoder
                .decode()
                .map_err(|e| CameraError::Unsupported(format!("an MJPG frame: {e}")))?;
            let info = decoder
                .info()
                .ok_or_else(|| CameraError::Unsupported("an MJPG frame without a header".into()))?;
            if info.pixel_format != jpeg_decoder::PixelFormat::RGB24
                || (u32::from(info.width), u32::from(info.height)) != (w, h)
            {
                return Err(CameraError::Unsupported(format!(
                    "an MJPG frame of {}×{} {:?}, not {w}×{h} colour",
                    info.width, info.height, info.pixel_format
                )));
            }
            convert(
                &image(&rgb, CV_8UC3, 3)?,
                opencv::imgproc::COLOR_RGB2BGR,
                out,
            )
        }
        other => Err(CameraError::Unsupported(format!(
            "pixel format {} is not read",
            String::from_utf8_lossy(other)
        ))),
    }
}

/// A Z16 frame (little-endian 16-bit values) as a 16-bit image in `out`.
fn depth16_from_bytes(bytes: &[u8], w: u32, h: u32, out: &mut Mat) -> Result<(), CameraError> {
    let need = w as usize * h as usize * 2;
    if bytes.len() < need {
        return Err(CameraError::Unsupported(format!(
            "a depth frame of {} bytes is short of the {need} that {w}×{h} takes",
            bytes.len()
        )));
    }
    *out = Mat::new_rows_cols_with_default(
        h as i32,
        w as i32,
        CV_16UC1,
        opencv::core::Scalar::all(0.0),
    )
    .map_err(cv("depth"))?;
    out.data_bytes_mut()
        .map_err(cv("depth"))?
        .copy_from_slice(&bytes[..need]);
    Ok(())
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
    let geometry = fitted_geometry(config, w, h);
    let (fw, fh) = (geometry.width as usize, geometry.height as usize);
    let scaled = (fw, fh) != (w as usize, h as usize);
    let fit = |m: &Mat, out: &mut Mat, interpolation: i32| -> Result<(), CameraError> {
        let size = Size::new(fw as i32, fh as i32);
        opencv::imgproc::resize(m, out, size, 0.0, 0.0, interpolation).map_err(cv("resize"))
    };
    let color = if scaled {
        fit(color, scratch, opencv::imgproc::INTER_AREA)?;
        &*scratch
    } else {
        color
    };
    copy_rows(color, fw * 3, &mut frame.bgr)?;
    match depth {
        Some(d) => {
            check_depth16(d, w as usize, h as usize)?;
            if scaled {
                // Nearest: averaging depths across the ball's edge would invent distances.
                let mut small = Mat::default();
                fit(d, &mut small, opencv::imgproc::INTER_NEAREST)?;
                copy_depth(&small, fw, &mut frame.depth)?;
            } else {
                copy_depth(d, fw, &mut frame.depth)?;
            }
        }
        None => frame.depth[..fw * fh].fill(0),
    }
    // Sequence and stamps zero: the caller's.
    frame.header = geometry;
    Ok(())
}

/// The frames' geometry for a camera delivering `w` × `h`: scaled down to fit the contract's
/// 640 × 480 if larger (aspect kept), the intrinsics `config` gives scaled alike; sequence
/// and time fields zero.
pub fn fitted_geometry(config: &V4l2Config, w: u32, h: u32) -> CameraHeader {
    let [fx, fy, cx, cy] = config.intrinsics(w, h);
    let scale = (CAMERA_WIDTH as f64 / w as f64)
        .min(CAMERA_HEIGHT as f64 / h as f64)
        .min(1.0);
    let mut g = CameraHeader::default();
    g.width = ((w as f64 * scale).floor() as u32).max(1);
    g.height = ((h as f64 * scale).floor() as u32).max(1);
    g.fx = (fx * scale) as f32;
    g.fy = (fy * scale) as f32;
    // Pixel centres at integer coordinates: c ↦ (c + 0.5)·s − 0.5.
    g.cx = ((cx + 0.5) * scale - 0.5) as f32;
    g.cy = ((cy + 0.5) * scale - 0.5) as f32;
    g.depth_scale = config.depth_scale_m as f32;
    g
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

/// A depth image must be 16-bit values of the colour image's size (registered to it).
fn check_depth16(d: &Mat, w: usize, h: usize) -> Result<(), CameraError> {
    if d.typ() == CV_16UC1 && d.cols() as usize == w && d.rows() as usize == h {
        return Ok(());
    }
    Err(CameraError::Unsupported(format!(
        "the depth node gives {}×{} of OpenCV type {}, not 16-bit values of the colour image's {w}×{h}: is it registered to the colour camera?",
        d.cols(),
        d.rows(),
        d.typ()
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
    fn yuyv_and_mjpg_frames_become_bgr() {
        // YUYV: a mid-grey (Y 128, U = V = 128) 4×2 frame.
        let yuyv = vec![128u8; 4 * 2 * 2];
        let mut out = Mat::default();
        to_bgr(&yuyv, 4, 2, FourCC::new(b"YUYV"), &mut out).unwrap();
        assert_eq!((out.cols(), out.rows(), out.typ()), (4, 2, CV_8UC3));
        let px = out.at_2d::<Vec3b>(1, 3).unwrap();
        assert!(px.iter().all(|&c| (126..=130).contains(&c)), "{px:?}");
        // MJPG: a 16×8 orange frame (R 240, G 120, B 20), decoded and turned into BGR.
        let rgb: Vec<u8> = [240u8, 120, 20].repeat(16 * 8);
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 95)
            .encode(&rgb, 16, 8, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        to_bgr(&jpeg, 16, 8, FourCC::new(b"MJPG"), &mut out).unwrap();
        let px = out.at_2d::<Vec3b>(4, 9).unwrap();
        for (got, want) in px.iter().zip([20u8, 120, 240]) {
            assert!(got.abs_diff(want) <= 4, "{px:?}");
        }
        // A frame of another size than the format said is refused.
        assert!(to_bgr(&jpeg, 32, 8, FourCC::new(b"MJPG"), &mut out).is_err());
        // A short buffer is refused, naming the sizes.
        let e = to_bgr(&yuyv[..10], 4, 2, FourCC::new(b"YUYV"), &mut out).unwrap_err();
        assert!(e.to_string().contains("short"), "{e}");
        // A format it does not read.
        let e = to_bgr(&yuyv, 4, 2, FourCC::new(b"NV12"), &mut out).unwrap_err();
        assert!(e.to_string().contains("NV12"), "{e}");
    }

    #[test]
    fn z16_bytes_are_little_endian_depth() {
        let mut m = Mat::default();
        depth16_from_bytes(&[0x34, 0x12, 0xff, 0x00], 2, 1, &mut m).unwrap();
        assert_eq!(*m.at_2d::<u16>(0, 0).unwrap(), 0x1234);
        assert_eq!(*m.at_2d::<u16>(0, 1).unwrap(), 255);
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
