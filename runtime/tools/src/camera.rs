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
//! - `realsense` — Intel's librealsense2 (loaded at run time: the binary builds and runs
//!   without it): the device is looked for, and its absence is one clear line.
//! - `v4l2:DEVICE` — a UVC camera: the device is checked.
//!
//! Frames are written straight into a loaned shared-memory sample (one copy, from the
//! recording's decoded message), sent, and counted; frames that find no free sample (the
//! readers hold them all) are counted as dropped.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{bail, Context, Result};
use doggy_contract::CameraFrame;
use doggy_sched::realtime::{monotonic_ns, sleep_until_ns};
use doggy_sched::StopFlag;

/// Where the frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// An Intel RealSense (D435i on DoggyBot) through librealsense2.
    RealSense,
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
            _ => Err(format!(
                "unknown camera source `{s}` (expected realsense, v4l2:DEVICE or mcap:PATH)"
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
}

impl std::fmt::Display for CameraSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "published {} frames, dropped {}",
            self.published, self.dropped
        )
    }
}

/// Run `source` into `instance` until it ends (a recording) or `stop` is raised.
pub fn run(instance: &str, source: &Source, stop: &StopFlag) -> Result<CameraSummary> {
    match source {
        Source::Mcap(path) => play(instance, path, stop),
        Source::RealSense => {
            let devices = realsense::device_count()?;
            if devices == 0 {
                bail!("no RealSense device found (librealsense2 sees none): is the camera plugged into a USB 3 port, and do its udev rules let this user open it?");
            }
            bail!("{devices} RealSense device(s) found, but streaming from one is not built into this doggy-rt yet; record with realsense-viewer and play it back with --source mcap: after converting, or use the simulator")
        }
        Source::V4l2(dev) => {
            if !dev.exists() {
                bail!(
                    "no V4L2 device {}: is the camera plugged in (`ls /dev/video*`)?",
                    dev.display()
                );
            }
            bail!(
                "V4L2 capture from {} is not built into this doggy-rt yet",
                dev.display()
            )
        }
    }
}

/// Play a recording's whole frames into `instance` at their recorded rate.
fn play(instance: &str, path: &Path, stop: &StopFlag) -> Result<CameraSummary> {
    let recording = doggy_record::read::Recording::open(path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let bus = doggy_bus::Bus::open(instance)?;
    let mut frames = bus
        .publisher::<CameraFrame>()
        .with_context(|| format!("cannot publish camera frames on instance `{instance}` (is its own camera running? start it with --no-camera)"))?;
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

/// Intel's librealsense2, loaded when asked for: its C API, as much as finding a device takes.
mod realsense {
    use anyhow::{bail, Result};

    /// Where a pip-installed `pyrealsense2` (which ships the library) or Intel's packages put
    /// it, besides the loader's own search path.
    fn candidates() -> Vec<std::path::PathBuf> {
        let mut out = vec!["librealsense2.so".into(), "librealsense2.so.2".into()];
        if let Ok(dir) = std::env::var("DOGGY_REALSENSE_LIB") {
            out.insert(0, dir.into());
        }
        let venv = std::env::var("DOGGY_REALSENSE_VENV")
            .unwrap_or_else(|_| "/var/cache/doggy-rt/venv-realsense".into());
        for py in std::fs::read_dir(format!("{venv}/lib"))
            .into_iter()
            .flatten()
            .flatten()
        {
            let dir = py.path().join("site-packages/pyrealsense2");
            for f in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
                // The wheel links librealsense2 into its extension module, which exports
                // the C API (rs2_*); older wheels ship the library beside it.
                let name = f.file_name().to_string_lossy().to_string();
                if name.starts_with("librealsense2.so")
                    || (name.starts_with("pyrealsense2.") && name.ends_with(".so"))
                {
                    out.insert(0, f.path());
                }
            }
        }
        out
    }

    type Error = *mut std::ffi::c_void;

    /// The wheel's extension module leaves Python's own symbols to the interpreter that
    /// imports it: outside one, the venv's libpython must be loaded first, globally.
    fn load_python_for(path: &std::path::Path) -> Option<libloading::os::unix::Library> {
        let venv = path.ancestors().find(|p| p.join("pyvenv.cfg").exists())?;
        let cfg = std::fs::read_to_string(venv.join("pyvenv.cfg")).ok()?;
        let home = cfg.lines().find_map(|l| {
            let (k, v) = l.split_once('=')?;
            (k.trim() == "home").then(|| std::path::PathBuf::from(v.trim()))
        })?;
        let libdir = home.parent()?.join("lib");
        let names = ["libpython3.11.so.1.0", "libpython3.so"];
        let mut paths: Vec<std::path::PathBuf> = names.iter().map(|n| libdir.join(n)).collect();
        paths.extend(names.iter().map(std::path::PathBuf::from));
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

    /// Devices librealsense2 sees.
    pub(super) fn device_count() -> Result<i32> {
        let mut tried = Vec::new();
        let mut _python = None;
        for path in candidates() {
            if path.to_string_lossy().contains("pyrealsense2.") {
                _python = load_python_for(&path);
            }
            // SAFETY: loading librealsense2 runs its static initialisers, which only set up
            // the library's own state.
            let lib = match unsafe { libloading::Library::new(&path) } {
                Ok(lib) => lib,
                Err(_) => {
                    tried.push(path.display().to_string());
                    continue;
                }
            };
            // SAFETY: the signatures are librealsense2's C API (rs.h, rs_context.h,
            // rs_device.h); every call passes the error out-parameter it documents, and the
            // list and context are deleted with the library's own functions.
            unsafe {
                let get_api: libloading::Symbol<unsafe extern "C" fn(*mut Error) -> i32> =
                    lib.get(b"rs2_get_api_version\0")?;
                let create: libloading::Symbol<
                    unsafe extern "C" fn(i32, *mut Error) -> *mut std::ffi::c_void,
                > = lib.get(b"rs2_create_context\0")?;
                let query: libloading::Symbol<
                    unsafe extern "C" fn(
                        *const std::ffi::c_void,
                        *mut Error,
                    ) -> *mut std::ffi::c_void,
                > = lib.get(b"rs2_query_devices\0")?;
                let count: libloading::Symbol<
                    unsafe extern "C" fn(*const std::ffi::c_void, *mut Error) -> i32,
                > = lib.get(b"rs2_get_device_count\0")?;
                let delete_list: libloading::Symbol<unsafe extern "C" fn(*mut std::ffi::c_void)> =
                    lib.get(b"rs2_delete_device_list\0")?;
                let delete_context: libloading::Symbol<
                    unsafe extern "C" fn(*mut std::ffi::c_void),
                > = lib.get(b"rs2_delete_context\0")?;
                let mut err: Error = std::ptr::null_mut();
                let version = get_api(&mut err);
                let ctx = create(version, &mut err);
                if ctx.is_null() || !err.is_null() {
                    bail!(
                        "librealsense2 ({}) could not create a context",
                        path.display()
                    );
                }
                let list = query(ctx, &mut err);
                let n = if list.is_null() {
                    0
                } else {
                    count(list, &mut err)
                };
                if !list.is_null() {
                    delete_list(list);
                }
                delete_context(ctx);
                return Ok(n);
            }
        }
        bail!(
            "librealsense2 not found (tried {}): install Intel's RealSense SDK — `./scripts/setup.sh` puts the pyrealsense2 wheel, which ships it, in /var/cache/doggy-rt/venv-realsense — or set DOGGY_REALSENSE_LIB to the library",
            tried.join(", ")
        )
    }
}
