//! An Intel RealSense (DoggyBot's D435i) through librealsense2's C API: a pipeline with
//! colour (BGR8) and depth (Z16) at the configured size and rate, depth aligned to colour by
//! the SDK's own `align` block, the device's intrinsics and depth scale in every frame,
//! colour auto-exposure off with a fixed exposure, and the device's time stamps mapped onto
//! the runtime clock ([`ClockMap`]). The same path plays a RealSense recording (`.bag`, or
//! `.db3` as 2.56+ records) through the SDK's playback device, at its recorded rate.
//!
//! The library is loaded at run time (`libloading`), so doggy-rt builds and runs without
//! Intel's SDK; `./scripts/setup.sh` installs the official `pyrealsense2` wheel, whose
//! extension module carries librealsense2 and exports its C API.

use std::ffi::{c_char, c_void, CStr, CString};
use std::path::{Path, PathBuf};
use std::time::Duration;

use doggy_contract::{CameraFrame, CameraHeader, CAMERA_HEIGHT, CAMERA_WIDTH};
use doggy_hal::{CameraHal, HalError};
use serde::Deserialize;

use crate::clock::ClockMap;
use crate::error::CameraError;

/// `[realsense]`: the device and how it streams.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealSenseConfig {
    /// Serial number of the camera to use (none: the first one found).
    pub serial: Option<String>,
    /// A RealSense recording (`.bag`, `.db3`) to play instead of a device, at its recorded
    /// rate (a run's camera kind `realsense` without the robot's camera).
    pub recording: Option<PathBuf>,
    /// Colour and depth width, pixels (at most the contract's 640).
    pub width: u32,
    /// Colour and depth height, pixels (at most 480).
    pub height: u32,
    /// Frames per second (the D435i streams 640×480 at 6, 15, 30, 60 or 90).
    pub fps: u32,
    /// Leave the colour camera's auto-exposure on (it shifts the ball's hue and value, so
    /// the HSV thresholds measured under a fixed exposure stop holding: off by default).
    pub auto_exposure: bool,
    /// Fixed colour exposure, µs (the D435i's colour sensor takes it in 100 µs steps,
    /// 100–1 000 000). 5 ms blurs a ball at 3 m/s over 1.5 cm.
    pub color_exposure_us: u32,
    /// Fixed colour gain (the device's units; none: leave it where it is).
    pub color_gain: Option<f32>,
    /// Fixed white balance, K (none: leave the device's setting, auto or not).
    pub white_balance_k: Option<f32>,
    /// The least-delayed frame's delay from capture to arrival, ms: the stamps cannot show
    /// it (see [`ClockMap`]); measure it once with an LED in view.
    pub min_latency_ms: f64,
}

impl Default for RealSenseConfig {
    fn default() -> Self {
        Self {
            serial: None,
            recording: None,
            width: 640,
            height: 480,
            fps: 30,
            auto_exposure: false,
            color_exposure_us: 5_000,
            color_gain: None,
            white_balance_k: None,
            min_latency_ms: 0.0,
        }
    }
}

impl RealSenseConfig {
    /// Refuse what no D400 streams or the contract cannot carry.
    pub fn validate(&self) -> Result<(), CameraError> {
        let bad = |m: String| Err(CameraError::Config(m));
        if self.width == 0 || self.width as usize > CAMERA_WIDTH {
            return bad(format!("width {} is not in 1..={CAMERA_WIDTH}", self.width));
        }
        if self.height == 0 || self.height as usize > CAMERA_HEIGHT {
            return bad(format!(
                "height {} is not in 1..={CAMERA_HEIGHT}",
                self.height
            ));
        }
        if ![6, 15, 30, 60, 90].contains(&self.fps) {
            return bad(format!("fps {} is not one of 6, 15, 30, 60, 90", self.fps));
        }
        if !(100..=1_000_000).contains(&self.color_exposure_us) {
            return bad(format!(
                "color_exposure_us {} is not in 100..=1000000",
                self.color_exposure_us
            ));
        }
        if !(self.min_latency_ms.is_finite() && (0.0..1000.0).contains(&self.min_latency_ms)) {
            return bad(format!(
                "min_latency_ms {} is not in 0..1000",
                self.min_latency_ms
            ));
        }
        for (name, v) in [
            ("color_gain", self.color_gain),
            ("white_balance_k", self.white_balance_k),
        ] {
            if v.is_some_and(|v| !v.is_finite() || v < 0.0) {
                return bad(format!("{name} must be a finite, non-negative number"));
            }
        }
        Ok(())
    }
}

pub use crate::Next;

// librealsense2's enums (rs_sensor.h, rs_option.h, rs_types.h, rs_record_playback.h).
const STREAM_DEPTH: i32 = 1;
const STREAM_COLOR: i32 = 2;
const FORMAT_Z16: i32 = 1;
const FORMAT_RGB8: i32 = 5;
const FORMAT_BGR8: i32 = 6;
const OPTION_EXPOSURE: i32 = 3;
const OPTION_GAIN: i32 = 4;
const OPTION_WHITE_BALANCE: i32 = 9;
const OPTION_ENABLE_AUTO_EXPOSURE: i32 = 10;
const OPTION_ENABLE_AUTO_WHITE_BALANCE: i32 = 11;
const EXTENSION_DEPTH_SENSOR: i32 = 7;
const EXTENSION_PLAYBACK: i32 = 16;
const EXTENSION_COLOR_SENSOR: i32 = 42;
const PLAYBACK_STOPPED: i32 = 3;
const CAMERA_INFO_NAME: i32 = 0;
const METADATA_TIME_OF_ARRIVAL: i32 = 7;

type Ptr = *mut c_void;
type Err = *mut Ptr;

/// `rs2_intrinsics`.
#[repr(C)]
#[derive(Default)]
struct Intrinsics {
    width: i32,
    height: i32,
    ppx: f32,
    ppy: f32,
    fx: f32,
    fy: f32,
    model: i32,
    coeffs: [f32; 5],
}

macro_rules! api {
    ($($name:ident: fn($($arg:ty),*) $(-> $ret:ty)?;)*) => {
        /// The C functions this driver calls, looked up once.
        #[allow(non_snake_case)]
        struct Api {
            $($name: unsafe extern "C" fn($($arg),*) $(-> $ret)?,)*
            path: PathBuf,
            // Field order is drop order: the library before the interpreter it needs.
            _lib: libloading::Library,
            _python: Option<libloading::os::unix::Library>,
        }

        impl Api {
            /// # Safety
            /// `lib` must be librealsense2 (or a module exporting its C API), whose functions
            /// have the signatures declared here.
            unsafe fn from_library(
                lib: libloading::Library,
                path: &Path,
                python: Option<libloading::os::unix::Library>,
            ) -> Result<Self, CameraError> {
                Ok(Self {
                    $($name: *lib
                        .get(concat!(stringify!($name), "\0").as_bytes())
                        .map_err(|_| CameraError::MissingSymbol {
                            path: path.display().to_string(),
                            symbol: stringify!($name).into(),
                        })?,)*
                    path: path.to_path_buf(),
                    _lib: lib,
                    _python: python,
                })
            }
        }
    };
}

api! {
    rs2_get_api_version: fn(Err) -> i32;
    rs2_get_error_message: fn(Ptr) -> *const c_char;
    rs2_get_failed_function: fn(Ptr) -> *const c_char;
    rs2_free_error: fn(Ptr);
    rs2_create_context: fn(i32, Err) -> Ptr;
    rs2_delete_context: fn(Ptr);
    rs2_query_devices: fn(Ptr, Err) -> Ptr;
    rs2_get_device_count: fn(Ptr, Err) -> i32;
    rs2_delete_device_list: fn(Ptr);
    rs2_create_pipeline: fn(Ptr, Err) -> Ptr;
    rs2_delete_pipeline: fn(Ptr);
    rs2_pipeline_stop: fn(Ptr, Err);
    rs2_create_config: fn(Err) -> Ptr;
    rs2_delete_config: fn(Ptr);
    rs2_config_enable_stream: fn(Ptr, i32, i32, i32, i32, i32, i32, Err);
    rs2_config_enable_device: fn(Ptr, *const c_char, Err);
    rs2_config_enable_device_from_file_repeat_option: fn(Ptr, *const c_char, i32, Err);
    rs2_pipeline_start_with_config: fn(Ptr, Ptr, Err) -> Ptr;
    rs2_delete_pipeline_profile: fn(Ptr);
    rs2_pipeline_profile_get_device: fn(Ptr, Err) -> Ptr;
    rs2_delete_device: fn(Ptr);
    rs2_is_device_extendable_to: fn(Ptr, i32, Err) -> i32;
    rs2_playback_device_set_real_time: fn(Ptr, i32, Err);
    rs2_playback_device_get_current_status: fn(Ptr, Err) -> i32;
    rs2_query_sensors: fn(Ptr, Err) -> Ptr;
    rs2_get_sensors_count: fn(Ptr, Err) -> i32;
    rs2_create_sensor: fn(Ptr, i32, Err) -> Ptr;
    rs2_delete_sensor: fn(Ptr);
    rs2_delete_sensor_list: fn(Ptr);
    rs2_get_sensor_info: fn(Ptr, i32, Err) -> *const c_char;
    rs2_is_sensor_extendable_to: fn(Ptr, i32, Err) -> i32;
    rs2_get_depth_scale: fn(Ptr, Err) -> f32;
    rs2_supports_option: fn(Ptr, i32, Err) -> i32;
    rs2_set_option: fn(Ptr, i32, f32, Err);
    rs2_pipeline_try_wait_for_frames: fn(Ptr, *mut Ptr, u32, Err) -> i32;
    rs2_create_align: fn(i32, Err) -> Ptr;
    rs2_delete_processing_block: fn(Ptr);
    rs2_create_frame_queue: fn(i32, Err) -> Ptr;
    rs2_delete_frame_queue: fn(Ptr);
    rs2_start_processing_queue: fn(Ptr, Ptr, Err);
    rs2_process_frame: fn(Ptr, Ptr, Err);
    rs2_try_wait_for_frame: fn(Ptr, u32, *mut Ptr, Err) -> i32;
    rs2_embedded_frames_count: fn(Ptr, Err) -> i32;
    rs2_extract_frame: fn(Ptr, i32, Err) -> Ptr;
    rs2_release_frame: fn(Ptr);
    rs2_get_frame_stream_profile: fn(Ptr, Err) -> Ptr;
    rs2_get_stream_profile_data: fn(Ptr, *mut i32, *mut i32, *mut i32, *mut i32, *mut i32, Err);
    rs2_get_video_stream_intrinsics: fn(Ptr, *mut Intrinsics, Err);
    rs2_get_frame_data: fn(Ptr, Err) -> *const c_void;
    rs2_get_frame_width: fn(Ptr, Err) -> i32;
    rs2_get_frame_height: fn(Ptr, Err) -> i32;
    rs2_get_frame_stride_in_bytes: fn(Ptr, Err) -> i32;
    rs2_get_frame_timestamp: fn(Ptr, Err) -> f64;
    rs2_get_frame_number: fn(Ptr, Err) -> u64;
    rs2_supports_frame_metadata: fn(Ptr, i32, Err) -> i32;
    rs2_get_frame_metadata: fn(Ptr, i32, Err) -> i64;
    rs2_playback_device_pause: fn(Ptr, Err);
    rs2_playback_device_resume: fn(Ptr, Err);
}

/// Where a pip-installed `pyrealsense2` (which ships the library) or Intel's packages put
/// librealsense2, besides the loader's own search path; `DOGGY_REALSENSE_LIB` first.
fn candidates() -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = vec!["librealsense2.so".into(), "librealsense2.so.2".into()];
    let venv = std::env::var("DOGGY_REALSENSE_VENV")
        .unwrap_or_else(|_| "/var/cache/doggy-rt/venv-realsense".into());
    for py in std::fs::read_dir(format!("{venv}/lib"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let dir = py.path().join("site-packages/pyrealsense2");
        for f in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            // The wheel links librealsense2 into its extension module, which exports the C
            // API (rs2_*); older wheels ship the library beside it.
            let name = f.file_name().to_string_lossy().to_string();
            if name.starts_with("librealsense2.so")
                || (name.starts_with("pyrealsense2.") && name.ends_with(".so"))
            {
                out.insert(0, f.path());
            }
        }
    }
    if let Ok(lib) = std::env::var("DOGGY_REALSENSE_LIB") {
        out.insert(0, lib.into());
    }
    out
}

/// The wheel's extension module leaves Python's own symbols to the interpreter that imports
/// it: outside one, the venv's libpython must be loaded first, globally.
fn load_python_for(path: &Path) -> Option<libloading::os::unix::Library> {
    let venv = path.ancestors().find(|p| p.join("pyvenv.cfg").exists())?;
    let cfg = std::fs::read_to_string(venv.join("pyvenv.cfg")).ok()?;
    let home = cfg.lines().find_map(|l| {
        let (k, v) = l.split_once('=')?;
        (k.trim() == "home").then(|| PathBuf::from(v.trim()))
    })?;
    let libdir = home.parent()?.join("lib");
    let names = ["libpython3.11.so.1.0", "libpython3.so"];
    let mut paths: Vec<PathBuf> = names.iter().map(|n| libdir.join(n)).collect();
    paths.extend(names.iter().map(PathBuf::from));
    paths.into_iter().find_map(|p| {
        // SAFETY: libpython's initialisers only set up its own state; nothing calls into it.
        unsafe {
            libloading::os::unix::Library::open(
                Some(&p),
                libloading::os::unix::RTLD_NOW | libloading::os::unix::RTLD_GLOBAL,
            )
        }
        .ok()
    })
}

impl Api {
    fn load() -> Result<Self, CameraError> {
        let mut tried = Vec::new();
        for path in candidates() {
            let python = if path.to_string_lossy().contains("pyrealsense2.") {
                load_python_for(&path)
            } else {
                None
            };
            // SAFETY: loading librealsense2 runs its static initialisers, which only set up
            // the library's own state.
            match unsafe { libloading::Library::new(&path) } {
                // SAFETY: the library is librealsense2 (or the wheel's module exporting its
                // C API); the declared signatures are those of its headers.
                Ok(lib) => return unsafe { Self::from_library(lib, &path, python) },
                Err(_) => tried.push(path.display().to_string()),
            }
        }
        Err(CameraError::LibraryNotFound {
            tried: tried.join(", "),
        })
    }

    /// Turn an SDK error out-parameter into a result, freeing it.
    fn check(&self, err: Ptr, what: &str) -> Result<(), CameraError> {
        if err.is_null() {
            return Ok(());
        }
        // SAFETY: `err` is an rs2_error the SDK just set; its strings live until it is freed,
        // and they are copied before.
        let (function, message) = unsafe {
            let text = |p: *const c_char| {
                if p.is_null() {
                    String::new()
                } else {
                    CStr::from_ptr(p).to_string_lossy().into_owned()
                }
            };
            let out = (
                text((self.rs2_get_failed_function)(err)),
                text((self.rs2_get_error_message)(err)),
            );
            (self.rs2_free_error)(err);
            out
        };
        Err(CameraError::Sdk {
            function: if function.is_empty() {
                what.to_string()
            } else {
                function
            },
            message,
        })
    }
}

/// Call an SDK function with a trailing error out-parameter and check it.
macro_rules! call {
    ($api:expr, $f:ident($($arg:expr),*)) => {{
        let mut err: Ptr = std::ptr::null_mut();
        // SAFETY: the arguments are live handles this driver created (or plain values) of the
        // types the C API takes; the error out-parameter is checked at once.
        let out = unsafe { ($api.$f)($($arg,)* &mut err) };
        $api.check(err, stringify!($f)).map(|()| out)
    }};
}

/// How many RealSense devices librealsense2 sees.
pub fn device_count() -> Result<i32, CameraError> {
    let api = Api::load()?;
    let version = call!(api, rs2_get_api_version())?;
    let ctx = call!(api, rs2_create_context(version))?;
    let n = call!(api, rs2_query_devices(ctx)).and_then(|list| {
        let n = call!(api, rs2_get_device_count(list));
        // SAFETY: `list` came from rs2_query_devices and is deleted once.
        unsafe { (api.rs2_delete_device_list)(list) };
        n
    });
    // SAFETY: `ctx` came from rs2_create_context and is deleted once.
    unsafe { (api.rs2_delete_context)(ctx) };
    n
}

/// A streaming RealSense, or a RealSense recording playing.
pub struct RealSense {
    // Handles, deleted in Drop in the reverse order of creation.
    ctx: Ptr,
    pipeline: Ptr,
    config: Ptr,
    profile: Ptr,
    device: Ptr,
    align: Ptr,
    queue: Ptr,
    api: Api,
    playback: bool,
    depth_scale: f32,
    clock: ClockMap,
    now_ns: fn() -> u64,
    last_number: Option<u64>,
    lost: u64,
    /// The last frame's geometry (time fields zero).
    geometry: CameraHeader,
    /// A frame set waiting for `take_into` (null: none), its colour number and arrival.
    held: Ptr,
    held_number: u64,
    held_arrival_ns: u64,
    /// A recording paused after its first frame until frames are asked for again.
    paused: bool,
    description: String,
}

/// An open RealSense's colour and aligned depth frames, as borrowed from the SDK.
struct Pair {
    depth: Ptr,
    color: Ptr,
}

impl RealSense {
    /// Open the camera (`recording`: none) or a recording made with Intel's tools, and
    /// start streaming. `now_ns` is the runtime clock frames are stamped on.
    pub fn open(
        config: &RealSenseConfig,
        recording: Option<&Path>,
        now_ns: fn() -> u64,
    ) -> Result<Self, CameraError> {
        config.validate()?;
        if let Some(path) = recording {
            if !path.is_file() {
                return Err(CameraError::Unsupported(format!(
                    "no RealSense recording at {}",
                    path.display()
                )));
            }
        }
        let api = Api::load()?;
        let version = call!(api, rs2_get_api_version())?;
        let ctx = call!(api, rs2_create_context(version))?;
        let mut rs = RealSense {
            ctx,
            pipeline: std::ptr::null_mut(),
            config: std::ptr::null_mut(),
            profile: std::ptr::null_mut(),
            device: std::ptr::null_mut(),
            align: std::ptr::null_mut(),
            queue: std::ptr::null_mut(),
            playback: recording.is_some(),
            depth_scale: 0.0,
            clock: ClockMap::new((config.min_latency_ms * 1e6) as u64),
            now_ns,
            last_number: None,
            lost: 0,
            geometry: CameraHeader::default(),
            held: std::ptr::null_mut(),
            held_number: 0,
            held_arrival_ns: 0,
            paused: false,
            description: String::new(),
            api,
        };
        rs.start(config, recording)?;
        Ok(rs)
    }

    fn start(
        &mut self,
        config: &RealSenseConfig,
        recording: Option<&Path>,
    ) -> Result<(), CameraError> {
        let api = &self.api;
        if recording.is_none() {
            let list = call!(api, rs2_query_devices(self.ctx))?;
            let n = call!(api, rs2_get_device_count(list));
            // SAFETY: `list` came from rs2_query_devices and is deleted once.
            unsafe { (api.rs2_delete_device_list)(list) };
            if n? == 0 {
                return Err(CameraError::NoDevice);
            }
        }
        self.pipeline = call!(api, rs2_create_pipeline(self.ctx))?;
        self.config = call!(api, rs2_create_config())?;
        match recording {
            Some(path) => {
                let file = c_string(&path.to_string_lossy())?;
                call!(
                    api,
                    rs2_config_enable_device_from_file_repeat_option(self.config, file.as_ptr(), 0)
                )?;
            }
            None => {
                if let Some(serial) = &config.serial {
                    let serial = c_string(serial)?;
                    call!(api, rs2_config_enable_device(self.config, serial.as_ptr()))?;
                }
                let (w, h, fps) = (config.width as i32, config.height as i32, config.fps as i32);
                call!(
                    api,
                    rs2_config_enable_stream(self.config, STREAM_COLOR, 0, w, h, FORMAT_BGR8, fps)
                )?;
                call!(
                    api,
                    rs2_config_enable_stream(self.config, STREAM_DEPTH, 0, w, h, FORMAT_Z16, fps)
                )?;
            }
        }
        self.profile = call!(
            api,
            rs2_pipeline_start_with_config(self.pipeline, self.config)
        )?;
        self.device = call!(api, rs2_pipeline_profile_get_device(self.profile))?;
        if self.playback {
            if call!(
                api,
                rs2_is_device_extendable_to(self.device, EXTENSION_PLAYBACK)
            )? == 0
            {
                return Err(CameraError::Unsupported(
                    "the recording did not open as a playback device".into(),
                ));
            }
            // At the recorded rate, as a live camera would deliver it.
            call!(api, rs2_playback_device_set_real_time(self.device, 1))?;
        }
        self.configure_sensors(config)?;
        let api = &self.api;
        if self.depth_scale <= 0.0 || !self.depth_scale.is_finite() {
            return Err(CameraError::Unsupported(
                "no depth sensor with a depth scale (a RealSense recording needs its depth stream)"
                    .into(),
            ));
        }
        self.align = call!(api, rs2_create_align(STREAM_COLOR))?;
        self.queue = call!(api, rs2_create_frame_queue(1))?;
        call!(api, rs2_start_processing_queue(self.align, self.queue))?;
        self.description = match recording {
            Some(path) => format!("RealSense recording {}", path.display()),
            None => format!(
                "RealSense {}×{} at {} Hz, colour exposure {}",
                config.width,
                config.height,
                config.fps,
                if config.auto_exposure {
                    "auto".to_string()
                } else {
                    format!("{} µs", config.color_exposure_us)
                }
            ),
        };
        Ok(())
    }

    /// Find the depth scale; on a live camera, fix the colour exposure (and gain, white
    /// balance) as configured. A recording's sensors are read-only.
    fn configure_sensors(&mut self, config: &RealSenseConfig) -> Result<(), CameraError> {
        let api = &self.api;
        let list = call!(api, rs2_query_sensors(self.device))?;
        let result = (|| {
            let n = call!(api, rs2_get_sensors_count(list))?;
            for i in 0..n {
                let sensor = call!(api, rs2_create_sensor(list, i))?;
                let r = (|| {
                    if call!(
                        api,
                        rs2_is_sensor_extendable_to(sensor, EXTENSION_DEPTH_SENSOR)
                    )? != 0
                    {
                        self.depth_scale = call!(api, rs2_get_depth_scale(sensor))?;
                    }
                    let color = call!(
                        api,
                        rs2_is_sensor_extendable_to(sensor, EXTENSION_COLOR_SENSOR)
                    )? != 0;
                    if color && !self.playback {
                        set_color_options(api, sensor, config)?;
                    }
                    Ok(())
                })();
                // SAFETY: `sensor` came from rs2_create_sensor and is deleted once.
                unsafe { (api.rs2_delete_sensor)(sensor) };
                r?;
            }
            Ok(())
        })();
        // SAFETY: `list` came from rs2_query_sensors and is deleted once.
        unsafe { (api.rs2_delete_sensor_list)(list) };
        result
    }

    /// What is streaming, in a line.
    pub fn description(&self) -> &str {
        &self.description
    }

    /// Frames the camera numbered but never delivered, after the first one delivered (gaps
    /// in its frame counter).
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Wait up to `timeout` for the next frame and write it into `frame`: colour, depth
    /// aligned to colour (the SDK's `align`, in the device's depth units), the colour
    /// stream's intrinsics, `seq` the camera's frame counter plus one (it counts from 0 when
    /// streaming starts; a gap is a frame lost), `capture_ns` the device stamp on the
    /// runtime clock, `ready_ns` the arrival. `publish_ns` is the caller's.
    pub fn next_into(
        &mut self,
        frame: &mut CameraFrame,
        timeout: Duration,
    ) -> Result<Next, CameraError> {
        match self.wait(timeout, false)? {
            Next::Frame => {
                self.take_into(frame)?;
                Ok(Next::Frame)
            }
            other => Ok(other),
        }
    }

    /// Wait up to `timeout` for a new frame and hold it (unaligned, not copied) for
    /// [`RealSense::take_into`]; with `newest`, every frame already queued is taken and
    /// only the newest kept. `Frame` when one is held.
    pub fn wait(&mut self, timeout: Duration, newest: bool) -> Result<Next, CameraError> {
        if self.paused {
            self.paused = false;
            call!(self.api, rs2_playback_device_resume(self.device))?;
        }
        // One deadline for the whole call, however many sets are turned away.
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if !self.held.is_null() && !newest {
                return Ok(Next::Frame);
            }
            let ms = deadline
                .saturating_duration_since(std::time::Instant::now())
                .as_millis()
                .min(u128::from(u32::MAX)) as u32;
            let api = &self.api;
            let mut set: Ptr = std::ptr::null_mut();
            let got = call!(
                api,
                rs2_pipeline_try_wait_for_frames(self.pipeline, &mut set, ms)
            )?;
            if got == 0 || set.is_null() {
                if !self.held.is_null() {
                    return Ok(Next::Frame);
                }
                if self.playback
                    && call!(api, rs2_playback_device_get_current_status(self.device))?
                        == PLAYBACK_STOPPED
                {
                    return Ok(Next::Ended);
                }
                return Ok(Next::Pending);
            }
            let polled_ns = (self.now_ns)();
            let seen = self.extract(set).and_then(|pair| {
                let r = self.pairing(&pair, polled_ns);
                // SAFETY: both came from rs2_extract_frame and are released once.
                unsafe {
                    (self.api.rs2_release_frame)(pair.depth);
                    (self.api.rs2_release_frame)(pair.color);
                }
                r
            });
            let (number, paired, arrival_ns) = match seen {
                Ok(seen) => seen,
                Err(e) => {
                    // SAFETY: `set` came from the pipeline and is released once.
                    unsafe { (self.api.rs2_release_frame)(set) };
                    return Err(e);
                }
            };
            let after = if self.held.is_null() {
                self.last_number
            } else {
                Some(self.held_number)
            };
            if after.is_some_and(|last| number < last) {
                // The counter went back: the SDK restarted the stream (a reconnect, a
                // hardware reset). Start over, clock mapping included.
                self.release_held();
                self.last_number = None;
                self.clock = ClockMap::new(self.clock.min_latency_ns());
            } else if after.is_some_and(|last| number == last) {
                // The same colour frame again, paired with a newer depth frame.
                // SAFETY: `set` came from the pipeline and is released once.
                unsafe { (self.api.rs2_release_frame)(set) };
                continue;
            }
            if !paired {
                // SAFETY: `set` came from the pipeline and is released once.
                unsafe { (self.api.rs2_release_frame)(set) };
                continue;
            }
            self.release_held();
            (self.held, self.held_number, self.held_arrival_ns) = (set, number, arrival_ns);
        }
    }

    /// Write the held frame into `frame` (see [`RealSense::next_into`]); false when none
    /// is held.
    pub fn take_into(&mut self, frame: &mut CameraFrame) -> Result<bool, CameraError> {
        if self.held.is_null() {
            return Ok(false);
        }
        let (set, arrival_ns) = (self.held, self.held_arrival_ns);
        self.held = std::ptr::null_mut();
        let api = &self.api;
        // The frame set goes to the align block (which takes it) and comes back aligned.
        call!(api, rs2_process_frame(self.align, set))?;
        let mut aligned: Ptr = std::ptr::null_mut();
        if call!(api, rs2_try_wait_for_frame(self.queue, 1000, &mut aligned))? == 0 {
            return Err(CameraError::Unsupported(
                "the align block gave no frame set".into(),
            ));
        }
        let result = self.extract(aligned).and_then(|pair| {
            let r = self.fill(&pair, frame, arrival_ns);
            // SAFETY: both came from rs2_extract_frame and are released once.
            unsafe {
                (self.api.rs2_release_frame)(pair.depth);
                (self.api.rs2_release_frame)(pair.color);
            }
            r
        });
        // SAFETY: `aligned` came from the frame queue and is released once.
        unsafe { (self.api.rs2_release_frame)(aligned) };
        result.map(|()| true)
    }

    fn release_held(&mut self) {
        if !self.held.is_null() {
            // SAFETY: the held set came from the pipeline and is released once.
            unsafe { (self.api.rs2_release_frame)(self.held) };
            self.held = std::ptr::null_mut();
        }
    }

    /// A set's colour frame number, whether its depth frame is of the same instant (within
    /// half a frame period: the SDK hands out a set each time either stream delivers, the new
    /// frame with the other stream's newest), and the colour frame's arrival on the runtime
    /// clock (the SDK's time of arrival when it records one, else `polled_ns`).
    fn pairing(&self, pair: &Pair, polled_ns: u64) -> Result<(u64, bool, u64), CameraError> {
        let api = &self.api;
        let number = call!(api, rs2_get_frame_number(pair.color))?;
        let (_, _, fps) = self.stream_of(pair.color)?;
        let half_period_ms = 500.0 / f64::from(fps.max(1));
        let color_ms = call!(api, rs2_get_frame_timestamp(pair.color))?;
        let depth_ms = call!(api, rs2_get_frame_timestamp(pair.depth))?;
        let arrival_ns = if call!(
            api,
            rs2_supports_frame_metadata(pair.color, METADATA_TIME_OF_ARRIVAL)
        )? != 0
        {
            // Wall-clock ms when the SDK received the frame, onto the runtime clock.
            let toa_ms = call!(
                api,
                rs2_get_frame_metadata(pair.color, METADATA_TIME_OF_ARRIVAL)
            )?;
            let wall_now_ns = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as i128);
            let since = wall_now_ns - i128::from(toa_ms) * 1_000_000;
            // A wall clock stepped back or forth: the poll time is the better guess.
            if (0..1_000_000_000).contains(&since) {
                (i128::from(polled_ns) - since) as u64
            } else {
                polled_ns
            }
        } else {
            polled_ns
        };
        Ok((
            number,
            (color_ms - depth_ms).abs() < half_period_ms,
            arrival_ns,
        ))
    }

    /// A frame's stream, format and rate.
    fn stream_of(&self, frame: Ptr) -> Result<(i32, i32, i32), CameraError> {
        let api = &self.api;
        let profile = call!(api, rs2_get_frame_stream_profile(frame))?;
        let (mut stream, mut format, mut index, mut uid, mut fps) = (0, 0, 0, 0, 0);
        call!(
            api,
            rs2_get_stream_profile_data(
                profile,
                &mut stream,
                &mut format,
                &mut index,
                &mut uid,
                &mut fps
            )
        )?;
        Ok((stream, format, fps))
    }

    /// The colour and depth frames of a set (each to be released).
    fn extract(&self, set: Ptr) -> Result<Pair, CameraError> {
        let api = &self.api;
        let release = |frames: &[Ptr]| {
            for &f in frames {
                if !f.is_null() {
                    // SAFETY: each came from rs2_extract_frame and is released once.
                    unsafe { (api.rs2_release_frame)(f) };
                }
            }
        };
        let n = call!(api, rs2_embedded_frames_count(set))?;
        let (mut depth, mut color): (Ptr, Ptr) = (std::ptr::null_mut(), std::ptr::null_mut());
        for i in 0..n {
            let f = match call!(api, rs2_extract_frame(set, i)) {
                Ok(f) => f,
                Err(e) => {
                    release(&[depth, color]);
                    return Err(e);
                }
            };
            match self
                .stream_of(f)
                .map(|(stream, format, _)| (stream, format))
            {
                Ok((STREAM_DEPTH, FORMAT_Z16)) if depth.is_null() => depth = f,
                Ok((STREAM_COLOR, FORMAT_BGR8 | FORMAT_RGB8)) if color.is_null() => color = f,
                Ok(_) => release(&[f]),
                Err(e) => {
                    release(&[f, depth, color]);
                    return Err(e);
                }
            }
        }
        if depth.is_null() || color.is_null() {
            release(&[depth, color]);
            return Err(CameraError::Unsupported(
                "a frame set without both colour (BGR8/RGB8) and depth (Z16)".into(),
            ));
        }
        Ok(Pair { depth, color })
    }

    fn fill(
        &mut self,
        pair: &Pair,
        frame: &mut CameraFrame,
        arrival_ns: u64,
    ) -> Result<(), CameraError> {
        let api = &self.api;
        let (_, format, _) = self.stream_of(pair.color)?;
        let profile = call!(api, rs2_get_frame_stream_profile(pair.color))?;
        let mut intr = Intrinsics::default();
        call!(api, rs2_get_video_stream_intrinsics(profile, &mut intr))?;
        let w = call!(api, rs2_get_frame_width(pair.color))?;
        let h = call!(api, rs2_get_frame_height(pair.color))?;
        let (dw, dh) = (
            call!(api, rs2_get_frame_width(pair.depth))?,
            call!(api, rs2_get_frame_height(pair.depth))?,
        );
        if !(1..=CAMERA_WIDTH as i32).contains(&w)
            || !(1..=CAMERA_HEIGHT as i32).contains(&h)
            || (dw, dh) != (w, h)
        {
            return Err(CameraError::Unsupported(format!(
                "colour {w}×{h} with aligned depth {dw}×{dh}: the contract carries up to {CAMERA_WIDTH}×{CAMERA_HEIGHT}, depth aligned to colour"
            )));
        }
        let (w, h) = (w as usize, h as usize);
        let color_stride = call!(api, rs2_get_frame_stride_in_bytes(pair.color))? as usize;
        let depth_stride = call!(api, rs2_get_frame_stride_in_bytes(pair.depth))? as usize;
        let color = call!(api, rs2_get_frame_data(pair.color))? as *const u8;
        let depth = call!(api, rs2_get_frame_data(pair.depth))? as *const u8;
        if color.is_null() || depth.is_null() || color_stride < w * 3 || depth_stride < w * 2 {
            return Err(CameraError::Unsupported(
                "a frame without pixel data".into(),
            ));
        }
        // SAFETY: the SDK's frames hold `height` rows of `stride` bytes each; they stay
        // alive (not released) while borrowed here.
        let (color, depth) = unsafe {
            (
                std::slice::from_raw_parts(color, color_stride * h),
                std::slice::from_raw_parts(depth, depth_stride * h),
            )
        };
        for y in 0..h {
            let src = &color[y * color_stride..y * color_stride + w * 3];
            let dst = &mut frame.bgr[y * w * 3..(y + 1) * w * 3];
            if format == FORMAT_BGR8 {
                dst.copy_from_slice(src);
            } else {
                for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(3)) {
                    d.copy_from_slice(&[s[2], s[1], s[0]]);
                }
            }
            let src = &depth[y * depth_stride..y * depth_stride + w * 2];
            for (d, s) in frame.depth[y * w..(y + 1) * w]
                .iter_mut()
                .zip(src.chunks_exact(2))
            {
                *d = u16::from_le_bytes([s[0], s[1]]);
            }
        }
        let number = call!(api, rs2_get_frame_number(pair.color))?;
        if let Some(last) = self.last_number {
            self.lost += number.saturating_sub(last + 1);
        }
        self.last_number = Some(number);
        let device_ms = call!(api, rs2_get_frame_timestamp(pair.color))?;
        let device_ns = (device_ms.max(0.0) * 1e6) as u64;
        let h_ = &mut frame.header;
        h_.seq = number.saturating_add(1);
        h_.capture_ns = self.clock.capture_ns(device_ns, arrival_ns);
        h_.ready_ns = arrival_ns;
        h_.width = w as u32;
        h_.height = h as u32;
        h_.fx = intr.fx;
        h_.fy = intr.fy;
        h_.cx = intr.ppx;
        h_.cy = intr.ppy;
        h_.depth_scale = self.depth_scale;
        self.geometry = *h_;
        (
            self.geometry.seq,
            self.geometry.capture_ns,
            self.geometry.ready_ns,
            self.geometry.publish_ns,
        ) = (0, 0, 0, 0);
        Ok(())
    }

    /// The library in use.
    pub fn library(&self) -> &Path {
        &self.api.path
    }
}

fn set_color_options(api: &Api, sensor: Ptr, config: &RealSenseConfig) -> Result<(), CameraError> {
    let name = match call!(api, rs2_get_sensor_info(sensor, CAMERA_INFO_NAME)) {
        // SAFETY: a NUL-terminated string the SDK owns for the sensor's life, copied here.
        Ok(p) if !p.is_null() => unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned(),
        _ => "colour sensor".to_string(),
    };
    let set = |option: i32, label: &str, value: f32| -> Result<(), CameraError> {
        if call!(api, rs2_supports_option(sensor, option))? == 0 {
            return Err(CameraError::Unsupported(format!(
                "the {name} has no {label} control"
            )));
        }
        call!(api, rs2_set_option(sensor, option, value))
    };
    if config.auto_exposure {
        set(OPTION_ENABLE_AUTO_EXPOSURE, "auto-exposure", 1.0)?;
    } else {
        set(OPTION_ENABLE_AUTO_EXPOSURE, "auto-exposure", 0.0)?;
        // The colour sensor's exposure is in 100 µs units.
        set(
            OPTION_EXPOSURE,
            "exposure",
            (config.color_exposure_us as f32 / 100.0).round().max(1.0),
        )?;
    }
    if let Some(gain) = config.color_gain {
        set(OPTION_GAIN, "gain", gain)?;
    }
    if let Some(k) = config.white_balance_k {
        set(OPTION_ENABLE_AUTO_WHITE_BALANCE, "auto white balance", 0.0)?;
        set(OPTION_WHITE_BALANCE, "white balance", k)?;
    }
    Ok(())
}

fn c_string(s: &str) -> Result<CString, CameraError> {
    CString::new(s).map_err(|_| CameraError::Config(format!("`{s}` holds a NUL byte")))
}

impl Drop for RealSense {
    fn drop(&mut self) {
        self.release_held();
        let api = &self.api;
        // SAFETY: every handle came from its creating function and is deleted once, in the
        // reverse order of creation; a null one was never created.
        unsafe {
            if !self.profile.is_null() {
                let mut err: Ptr = std::ptr::null_mut();
                (api.rs2_pipeline_stop)(self.pipeline, &mut err);
                if !err.is_null() {
                    (api.rs2_free_error)(err);
                }
            }
            for (p, delete) in [
                (self.queue, api.rs2_delete_frame_queue),
                (self.align, api.rs2_delete_processing_block),
                (self.device, api.rs2_delete_device),
                (self.profile, api.rs2_delete_pipeline_profile),
                (self.config, api.rs2_delete_config),
                (self.pipeline, api.rs2_delete_pipeline),
                (self.ctx, api.rs2_delete_context),
            ] {
                if !p.is_null() {
                    delete(p);
                }
            }
        }
    }
}

// SAFETY: the SDK's handles are used only through `&mut self`, so from one thread at a time;
// librealsense2's pipeline, device and processing blocks may be used from any thread.
unsafe impl Send for RealSense {}

/// How long a run's camera waits at start-up for its first frame.
const FIRST_FRAME_WAIT: Duration = Duration::from_secs(5);

fn hal_error(e: CameraError) -> HalError {
    HalError::Camera(e.to_string())
}

/// The run's camera (kind `realsense`): each tick takes the newest frame, if a new one came.
impl CameraHal for RealSense {
    fn header(&self) -> CameraHeader {
        self.geometry
    }

    fn warm_up(&mut self) -> Result<(), HalError> {
        match self.wait(FIRST_FRAME_WAIT, false).map_err(hal_error)? {
            Next::Frame => {
                // A recording plays in real time from its start: hold it at the first frame
                // until the schedule asks, so start-up does not eat its frames.
                if self.playback {
                    call!(self.api, rs2_playback_device_pause(self.device)).map_err(hal_error)?;
                    self.paused = true;
                }
                Ok(())
            }
            Next::Pending => Err(HalError::Camera(format!(
                "{}: no frame within {} s",
                self.description,
                FIRST_FRAME_WAIT.as_secs()
            ))),
            Next::Ended => Err(HalError::Camera(format!(
                "{}: the recording holds no colour and depth frames",
                self.description
            ))),
        }
    }

    fn frame_ready(&mut self) -> Result<bool, HalError> {
        Ok(self.wait(Duration::ZERO, true).map_err(hal_error)? == Next::Frame)
    }

    fn capture(&mut self, frame: &mut CameraFrame) -> Result<Option<u64>, HalError> {
        if !self.take_into(frame).map_err(hal_error)? {
            return Err(HalError::Camera("no new frame to capture".into()));
        }
        Ok(Some(frame.header.capture_ns))
    }

    fn modelled_ready_ns(&mut self, _capture_ns: u64) -> u64 {
        // The real arrival of the frame just taken, not a model.
        self.held_arrival_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_config_streams_what_the_contract_carries_with_a_fixed_exposure() {
        let c = RealSenseConfig::default();
        c.validate().unwrap();
        assert_eq!((c.width, c.height, c.fps), (640, 480, 30));
        assert!(!c.auto_exposure);
    }

    #[test]
    fn a_config_the_camera_or_contract_cannot_meet_is_refused_by_name() {
        let parse = |s: &str| toml::from_str::<RealSenseConfig>(s).unwrap().validate();
        for (text, field) in [
            ("width = 1280", "width"),
            ("height = 0", "height"),
            ("fps = 25", "fps"),
            ("color_exposure_us = 50", "color_exposure_us"),
            ("min_latency_ms = -1.0", "min_latency_ms"),
            ("color_gain = -3.0", "color_gain"),
        ] {
            let err = parse(text).unwrap_err().to_string();
            assert!(err.contains(field), "{text}: {err}");
        }
        assert!(toml::from_str::<RealSenseConfig>("exposure = 3").is_err());
    }
}
