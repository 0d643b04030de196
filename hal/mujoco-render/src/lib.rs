//! Headless RGB-D rendering of a MuJoCo 2.2.2 camera into doggy-rt [`CameraFrame`]s.
//!
//! This is the simulated camera of the MuJoCo backend: it renders the model's fixed camera
//! (the Go2's `depth_camera`, on its back looking forward over the mouth gripper) from a state
//! snapshot, offscreen, with no display — an EGL context on Mesa's *surfaceless* platform
//! (llvmpipe when there is no GPU). Output is exactly what the contract asks for: 640×480,
//! BGR8, rows top-down, depth as u16 millimetres along the optical axis (0 = no measurement).
//!
//! - [`Renderer`] owns its own copy of the model (with the offscreen buffer forced to at least
//!   640×480, no multisampling), an `mjData`, the MuJoCo scene and GPU context, and scratch
//!   buffers allocated once. [`Renderer::render`] writes into the caller's frame in place.
//! - [`SimCamera`] is the [`doggy_hal::CameraHal`] of the MuJoCo backend: it reads the newest
//!   snapshot from the physics thread and renders it; it also models camera latency.
//! - the camera's latency is [`doggy_sensor_model::InOrderLatency`]: one seeded latency per run,
//!   optional in-order jitter, frames never overtake each other.
//! - [`VideoRecorder`] pipes frames into `ffmpeg` to write a video file (for recording runs).
//!
//! The OpenGL context is created lazily on the first render, made current for each frame and
//! released after it, so a renderer (`Send`, not `Sync`) may render from any thread, one
//! frame at a time; in practice it lives on the camera task's thread.
//!
//! Pixel convention: pixel `(u, v)` has its centre at integer coordinates (OpenCV's), so the
//! principal point is `cx = (W − 1)/2`, `cy = (H − 1)/2`; `fx = fy = (H/2)/tan(fovy/2)`.
//!
//! ```
//! use doggy_hal::CameraHal;
//! use doggy_mujoco::{MujocoBackend, MujocoConfig};
//! use doggy_mujoco_render::{CameraConfig, SimCamera};
//!
//! let sim = MujocoBackend::open(&MujocoConfig::default(), 7)?;
//! let mut camera = SimCamera::for_backend(&sim, &CameraConfig::default(), 7)?;
//! // A CameraFrame is 1.5 MB: in the runtime it is a shared-memory sample written in place.
//! let mut frame = doggy_mujoco_render::new_boxed_frame();
//! camera.capture(&mut frame)?; // header geometry, BGR8 and depth (mm) are filled
//! assert_eq!((frame.header.width, frame.header.height), (640, 480));
//! assert!(camera.modelled_ready_ns(0) >= 30_000_000);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]
#![deny(unsafe_op_in_unsafe_fn)]
#![warn(clippy::undocumented_unsafe_blocks)]

pub mod chase;
mod egl;
mod gl;
mod sim_camera;
mod video;

pub use sim_camera::SimCamera;
pub use video::{VideoError, VideoOptions, VideoRecorder};

use std::ffi::CString;
use std::mem::MaybeUninit;

use doggy_contract::{CameraFrame, CameraHeader, CAMERA_HEIGHT, CAMERA_WIDTH};
use mujoco_sys as mj;
use serde::Deserialize;

/// What went wrong setting up or running the renderer.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The configuration is not usable.
    #[error("invalid camera config: {0}")]
    Config(String),
    /// The model has no camera of that name.
    #[error("the model has no camera named {0:?}")]
    UnknownCamera(String),
    /// The model could not be copied or is unusable for rendering.
    #[error("model: {0}")]
    Model(String),
    /// An EGL call failed.
    #[error("{call} failed with EGL error 0x{code:04x}")]
    Egl {
        /// The failing call.
        call: &'static str,
        /// `eglGetError()` right after it.
        code: u32,
    },
    /// Headless OpenGL is unavailable (missing extension, no config).
    #[error("headless OpenGL unavailable: {0}")]
    Headless(String),
    /// MuJoCo's renderer or OpenGL reported an error.
    #[error("rendering failed: {0}")]
    Gl(String),
    /// The state handed to the renderer does not fit the model.
    #[error("bad state: {0}")]
    BadState(String),
}

/// Configuration of the simulated camera (`[camera]` in the runtime config).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image width; only 640 (the contract's) is supported for now.
    pub width: u32,
    /// Image height; only 480 is supported for now.
    pub height: u32,
    /// Smallest modelled latency from capture to delivery, s.
    pub latency_min_s: f64,
    /// Largest modelled latency, s: one latency uniform in `[latency_min_s, latency_max_s]`
    /// is drawn per run (per episode), so frames keep their order.
    pub latency_max_s: f64,
    /// Extra per-frame delay uniform in `[0, this]`, s; frames still arrive in order.
    pub latency_jitter_s: f64,
    /// Depth beyond this is reported as 0 ("no measurement"), m (at most 65.535).
    pub max_depth_m: f64,
    /// Camera name in the model; `None` uses the backend's camera (`depth_camera`).
    pub camera: Option<String>,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: CAMERA_WIDTH as u32,
            height: CAMERA_HEIGHT as u32,
            // The paper's best camera latency band.
            latency_min_s: 0.03,
            latency_max_s: 0.08,
            latency_jitter_s: 0.0,
            max_depth_m: 10.0,
            camera: None,
        }
    }
}

impl CameraConfig {
    /// Checks every field; the renderer and [`SimCamera`] call this before anything else.
    pub fn validate(&self) -> Result<(), RenderError> {
        if self.width as usize != CAMERA_WIDTH || self.height as usize != CAMERA_HEIGHT {
            return Err(RenderError::Config(format!(
                "{}x{} requested; only {CAMERA_WIDTH}x{CAMERA_HEIGHT} (the CameraFrame size) \
                 is supported",
                self.width, self.height
            )));
        }
        let (lo, hi) = (self.latency_min_s, self.latency_max_s);
        if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && hi >= lo && hi <= 1.0) {
            return Err(RenderError::Config(format!(
                "latency range [{lo}, {hi}] s must be finite with 0 <= min <= max <= 1"
            )));
        }
        let j = self.latency_jitter_s;
        if !(j.is_finite() && (0.0..=0.1).contains(&j)) {
            return Err(RenderError::Config(format!(
                "latency_jitter_s {j} must be in 0..=0.1 s"
            )));
        }
        let d = self.max_depth_m;
        if !(d.is_finite() && d > 0.0 && d <= u16::MAX as f64 * 0.001) {
            return Err(RenderError::Config(format!(
                "max_depth_m {d} must be in (0, 65.535] (u16 millimetres)"
            )));
        }
        if let Some(name) = &self.camera {
            if name.is_empty() || name.contains('\0') {
                return Err(RenderError::Config(format!("bad camera name {name:?}")));
            }
        }
        Ok(())
    }
}

/// A zeroed [`CameraFrame`] on the heap (1.5 MB: never on the stack), for tests and tools;
/// the runtime writes into shared-memory samples instead.
pub fn new_boxed_frame() -> Box<CameraFrame> {
    // Zeroed on the heap directly: `Box::new(CameraFrame::zeroed())` would build it on the
    // stack first.
    bytemuck::zeroed_box()
}

/// Converts an OpenGL window depth `d` in [0, 1] into metric distance along the optical axis
/// for a perspective projection with clip planes `near`/`far` (m). `d == 1` is the far plane.
#[inline]
pub fn linearize_depth(d: f32, near: f64, far: f64) -> f64 {
    near / (1.0 - d as f64 * (1.0 - near / far))
}

/// Where the time of the last [`Renderer::render`] went, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RenderTimings {
    /// Kinematics and `mjv_updateScene` (CPU).
    pub scene_ns: u64,
    /// `mjr_render` (the GL driver; llvmpipe rasterises here or at readout).
    pub render_ns: u64,
    /// Readout of colour and depth (`glReadPixels`; llvmpipe finishes rasterising here).
    pub readout_ns: u64,
    /// Row flip, RGB→BGR and depth linearisation into the frame.
    pub convert_ns: u64,
}

/// Everything that needs the OpenGL context: created on the rendering thread.
struct GlState {
    scene: Box<mj::mjvScene>,
    con: Box<mj::mjrContext>,
    opt: mj::mjvOption,
    cam: mj::mjvCamera,
    pert: mj::mjvPerturb,
    readout: gl::GlReadout,
    // Dropped last (fields drop in order): the MuJoCo objects above are freed in Drop first.
    egl: egl::GlContext,
}

impl Drop for GlState {
    fn drop(&mut self) {
        // SAFETY: scene/con were initialised by mjv_makeScene/mjr_makeContext and are freed
        // once here. GL objects are freed only with our context current; if it cannot be made
        // current (current on another thread), they go away when the context is destroyed.
        unsafe {
            if self.egl.make_current().is_ok() {
                mj::mjr_freeContext(&mut *self.con);
            }
            mj::mjv_freeScene(&mut *self.scene);
        }
    }
}

/// Renders one fixed camera of a MuJoCo model into [`CameraFrame`]s.
pub struct Renderer {
    /// Our own copy of the model (see [`Renderer::from_raw_model`]); owned, freed in Drop.
    model: *mut mj::mjModel,
    /// Our own mjData for `model`; owned, freed in Drop.
    data: *mut mj::mjData,
    cam_id: i32,
    header: CameraHeader,
    near: f64,
    far: f64,
    max_depth_m: f64,
    /// Readout scratch, allocated once: BGRA bytes and packed depth24/stencil8, bottom-up.
    bgra: Vec<u8>,
    zs: Vec<u32>,
    gl: Option<GlState>,
    timings: RenderTimings,
    /// Start of the frame being rendered (for [`RenderTimings::scene_ns`]).
    frame_start: Option<std::time::Instant>,
    /// A free camera instead of the fixed one ([`Renderer::set_free_camera`]).
    free: Option<chase::FreeCamera>,
    /// Text drawn over the image: (grid position, left column, right column).
    overlay: Vec<(i32, CString, CString)>,
    /// The model carries mesh visuals (`[mujoco] visual_meshes`).
    dressed: bool,
}

// SAFETY: the model and data pointers are owned exclusively by the renderer (never shared),
// and MuJoCo objects carry no thread affinity. The OpenGL context is only used between
// `make_current` on the calling thread (which EGL refuses while it is current on another
// thread) and `release` at the end of the same frame, so moving a renderer between threads
// cannot race on GL state; `&mut self` on every GL path rules out concurrent use.
unsafe impl Send for Renderer {}

impl Renderer {
    /// Prepares a renderer for camera `camera` of `model` (see [`Renderer::from_raw_model`]).
    pub fn new(
        model: &doggy_mujoco::Model,
        camera: &str,
        config: &CameraConfig,
    ) -> Result<Self, RenderError> {
        // SAFETY: a `Model` owns a valid compiled mjModel for as long as it is borrowed here.
        unsafe { Self::from_raw_model(model.as_ptr(), camera, config) }
    }

    /// Prepares a renderer for camera `camera` of `model` (no GL yet: that is created on the
    /// first [`Renderer::render`]).
    ///
    /// The model is deep-copied, and the copy's visual settings are changed for speed and
    /// size: offscreen buffer at least `config.width`×`config.height`, no multisampling.
    ///
    /// # Safety
    /// `model` must point to a valid, fully loaded `mjModel` for the duration of this call
    /// (it is not referenced afterwards).
    pub unsafe fn from_raw_model(
        model: *const mj::mjModel,
        camera: &str,
        config: &CameraConfig,
    ) -> Result<Self, RenderError> {
        config.validate()?;
        // MuJoCo's own error handler would wait on stdin and exit: make sure doggy-mujoco's
        // (report and abort) is installed before any MuJoCo call that can fail.
        doggy_mujoco::init().map_err(|e| RenderError::Model(e.to_string()))?;
        if model.is_null() {
            return Err(RenderError::Model("null model".into()));
        }
        let cname = CString::new(camera).map_err(|_| RenderError::UnknownCamera(camera.into()))?;
        // SAFETY: the caller guarantees `model` is valid; mj_copyModel with a null destination
        // allocates a fresh, independent model.
        let m = unsafe { mj::mj_copyModel(std::ptr::null_mut(), model) };
        if m.is_null() {
            return Err(RenderError::Model("mj_copyModel failed".into()));
        }
        // From here on `m` is ours; wrap it so every early return frees it.
        let mut r = Renderer {
            model: m,
            data: std::ptr::null_mut(),
            cam_id: -1,
            header: CameraHeader::default(),
            near: 0.0,
            far: 0.0,
            max_depth_m: config.max_depth_m,
            bgra: Vec::new(),
            zs: Vec::new(),
            gl: None,
            timings: RenderTimings::default(),
            frame_start: None,
            free: None,
            overlay: Vec::new(),
            dressed: false,
        };
        // Dressed by doggy-mujoco (its mesh assets), not a model whose own meshes use the
        // groups (Menagerie's: visuals 2, collision 3).
        let first = CString::new(format!("{}0", doggy_mujoco::MESH_VISUAL_PREFIX))
            .map_err(|_| RenderError::Model("mesh prefix".into()))?;
        // SAFETY: `m` is a valid model we own exclusively; the name is NUL-terminated.
        r.dressed =
            unsafe { mj::mj_name2id(m, mj::mjtObj::mjOBJ_MESH as i32, first.as_ptr()) } >= 0;
        // SAFETY: `m` is a valid model we own exclusively; the name is NUL-terminated.
        let cam_id = unsafe { mj::mj_name2id(m, mj::mjtObj::mjOBJ_CAMERA as i32, cname.as_ptr()) };
        if cam_id < 0 {
            return Err(RenderError::UnknownCamera(camera.into()));
        }
        r.cam_id = cam_id;
        // SAFETY: `m` is valid and ours; cam_id < ncam (returned by mj_name2id), so the
        // cam_fovy read is in bounds; vis/stat are plain fields.
        let (fovy, znear, zfar, extent) = unsafe {
            let mm = &mut *m;
            mm.vis.global.offwidth = mm.vis.global.offwidth.max(config.width as i32);
            mm.vis.global.offheight = mm.vis.global.offheight.max(config.height as i32);
            mm.vis.quality.offsamples = 0;
            (
                *mm.cam_fovy.add(cam_id as usize),
                mm.vis.map.znear as f64,
                mm.vis.map.zfar as f64,
                mm.stat.extent,
            )
        };
        if !(fovy.is_finite() && fovy > 0.0 && fovy < 180.0) {
            return Err(RenderError::Model(format!(
                "camera {camera:?} has fovy {fovy}"
            )));
        }
        r.near = znear * extent;
        r.far = zfar * extent;
        if !(r.near.is_finite() && r.far.is_finite() && r.near > 0.0 && r.far > r.near) {
            return Err(RenderError::Model(format!(
                "bad clip planes: near {} far {} (vis.map.znear/zfar × stat.extent)",
                r.near, r.far
            )));
        }
        r.header = CameraHeader::pinhole(config.width, config.height, fovy);
        // SAFETY: `m` is valid; mj_makeData returns null on failure.
        r.data = unsafe { mj::mj_makeData(m) };
        if r.data.is_null() {
            return Err(RenderError::Model("mj_makeData failed".into()));
        }
        let n = config.width as usize * config.height as usize;
        r.bgra = vec![0; n * 4];
        r.zs = vec![0; n];
        Ok(r)
    }

    /// Frame geometry (width, height, intrinsics, depth scale); seq and times are zero.
    pub fn header(&self) -> CameraHeader {
        self.header
    }

    /// Where the time of the last successful render went.
    pub fn last_timings(&self) -> RenderTimings {
        self.timings
    }

    /// Near and far clip planes, m.
    pub fn clip_planes(&self) -> (f64, f64) {
        (self.near, self.far)
    }

    /// Number of position coordinates the model expects in [`Renderer::render`].
    pub fn nq(&self) -> usize {
        // SAFETY: the model is valid and owned by self.
        unsafe { (*self.model).nq as usize }
    }

    /// The camera's world pose from the last rendered state: position and row-major rotation
    /// whose columns are the camera axes (MuJoCo's: x right, y up, looking along −z).
    pub fn camera_pose(&self) -> ([f64; 3], [f64; 9]) {
        let i = self.cam_id as usize;
        let mut p = [0.0; 3];
        let mut r = [0.0; 9];
        // SAFETY: data is valid and owned; cam_xpos/cam_xmat hold ncam×3 / ncam×9 values and
        // cam_id < ncam.
        unsafe {
            let d = &*self.data;
            p.copy_from_slice(std::slice::from_raw_parts(d.cam_xpos.add(3 * i), 3));
            r.copy_from_slice(std::slice::from_raw_parts(d.cam_xmat.add(9 * i), 9));
        }
        (p, r)
    }

    /// World position of body `name` in the last rendered state.
    pub fn body_position(&self, name: &str) -> Option<[f64; 3]> {
        let cname = CString::new(name).ok()?;
        // SAFETY: model/data valid and owned; id checked before indexing xpos (nbody×3).
        unsafe {
            let id = mj::mj_name2id(self.model, mj::mjtObj::mjOBJ_BODY as i32, cname.as_ptr());
            if id < 0 {
                return None;
            }
            let xp = (*self.data).xpos.add(3 * id as usize);
            Some([*xp, *xp.add(1), *xp.add(2)])
        }
    }

    /// World pose of body `name` in the state set last: position and orientation
    /// quaternion (w, x, y, z).
    pub fn body_pose(&self, name: &str) -> Option<([f64; 3], [f64; 4])> {
        let cname = CString::new(name).ok()?;
        // SAFETY: model/data valid and owned; id checked before indexing xpos (nbody×3) and
        // xquat (nbody×4).
        unsafe {
            let id = mj::mj_name2id(self.model, mj::mjtObj::mjOBJ_BODY as i32, cname.as_ptr());
            if id < 0 {
                return None;
            }
            let xp = (*self.data).xpos.add(3 * id as usize);
            let xq = (*self.data).xquat.add(4 * id as usize);
            Some((
                [*xp, *xp.add(1), *xp.add(2)],
                [*xq, *xq.add(1), *xq.add(2), *xq.add(3)],
            ))
        }
    }

    /// Look from a free camera (the chase view) instead of the model's fixed camera; `None`
    /// goes back to the fixed camera. Takes effect at the next [`Renderer::draw`].
    pub fn set_free_camera(&mut self, camera: Option<chase::FreeCamera>) {
        self.free = camera;
    }

    /// Text to draw over the next frames: `(left, right)` columns at the top left and at the
    /// bottom left of the image (newlines separate lines; empty strings draw nothing).
    pub fn set_overlay(&mut self, top: (&str, &str), bottom: (&str, &str)) {
        let c = |s: &str| CString::new(s.replace('\0', "")).unwrap_or_default();
        self.overlay.clear();
        for (pos, (l, r)) in [
            (mj::mjtGridPos::mjGRID_TOPLEFT, top),
            (mj::mjtGridPos::mjGRID_BOTTOMLEFT, bottom),
        ] {
            if !l.is_empty() || !r.is_empty() {
                self.overlay.push((pos as i32, c(l), c(r)));
            }
        }
    }

    /// Has the GL context been created (by a render or [`Renderer::warm_up`])?
    pub fn is_warm(&self) -> bool {
        self.gl.is_some()
    }

    /// Do the first render's one-time work now: create the EGL context and GL objects and
    /// let the driver compile its shaders, by rendering the model's initial pose twice into
    /// `frame`. Call it at start-up on the rendering thread, so that the first scheduled
    /// capture costs what every other capture costs.
    pub fn warm_up(&mut self, frame: &mut CameraFrame) -> Result<(), RenderError> {
        let nq = self.nq();
        // SAFETY: data is valid and owned; it holds nq qpos values (qpos0 until a render).
        let qpos0 = unsafe { std::slice::from_raw_parts((*self.data).qpos, nq).to_vec() };
        for _ in 0..2 {
            self.render(&qpos0, 0.0, frame)?;
        }
        Ok(())
    }

    fn ensure_gl(&mut self) -> Result<(), RenderError> {
        if self.gl.is_none() {
            let egl = egl::GlContext::create_current()?;
            let readout = gl::GlReadout::load()?;
            let m = self.model as *const mj::mjModel;
            // SAFETY: all four structs are plain C data, initialised by their mj*_default*
            // functions before use. mjr_makeContext runs with our EGL context current (MuJoCo
            // loads its GL entry points through the already loaded EGL) and `m` is valid.
            let state = unsafe {
                let mut scene: Box<mj::mjvScene> = Box::new(MaybeUninit::zeroed().assume_init());
                let mut con: Box<mj::mjrContext> = Box::new(MaybeUninit::zeroed().assume_init());
                let mut opt: mj::mjvOption = MaybeUninit::zeroed().assume_init();
                let mut cam: mj::mjvCamera = MaybeUninit::zeroed().assume_init();
                let mut pert: mj::mjvPerturb = MaybeUninit::zeroed().assume_init();
                mj::mjv_defaultScene(&mut *scene);
                mj::mjv_makeScene(m, &mut *scene, 2000);
                mj::mjv_defaultOption(&mut opt);
                mj::mjv_defaultCamera(&mut cam);
                mj::mjv_defaultPerturb(&mut pert);
                cam.type_ = mj::mjtCamera::mjCAMERA_FIXED as i32;
                cam.fixedcamid = self.cam_id;
                mj::mjr_defaultContext(&mut *con);
                mj::mjr_makeContext(m, &mut *con, mj::mjtFontScale::mjFONTSCALE_100 as i32);
                mj::mjr_setBuffer(mj::mjtFramebuffer::mjFB_OFFSCREEN as i32, &mut *con);
                GlState {
                    scene,
                    con,
                    opt,
                    cam,
                    pert,
                    readout,
                    egl,
                }
            };
            let (w, h) = (self.header.width as i32, self.header.height as i32);
            if state.con.offFBO == 0 || state.con.offWidth < w || state.con.offHeight < h {
                return Err(RenderError::Gl(format!(
                    "offscreen buffer {}x{} (fbo {}) cannot hold {w}x{h}",
                    state.con.offWidth, state.con.offHeight, state.con.offFBO
                )));
            }
            if state.con.currentBuffer != mj::mjtFramebuffer::mjFB_OFFSCREEN as i32 {
                return Err(RenderError::Gl(
                    "could not select the offscreen buffer".into(),
                ));
            }
            self.gl = Some(state);
        }
        match &self.gl {
            Some(gl) => gl.egl.make_current(),
            None => Err(RenderError::Gl("no GL state".into())),
        }
    }

    /// Renders the model at positions `qpos` (simulated time `time`, s) into `frame`: header
    /// geometry, BGR8 colour (rows top-down) and depth in millimetres. Sequence and time
    /// fields of the header are left as they are (the caller's business).
    pub fn render(
        &mut self,
        qpos: &[f64],
        time: f64,
        frame: &mut CameraFrame,
    ) -> Result<(), RenderError> {
        self.set_state(qpos, time)?;
        self.draw(frame)
    }

    /// First half of [`Renderer::render`]: take the state and compute its kinematics (body
    /// poses are then readable with [`Renderer::body_pose`], to aim a free camera).
    pub fn set_state(&mut self, qpos: &[f64], time: f64) -> Result<(), RenderError> {
        let nq = self.nq();
        if qpos.len() != nq {
            return Err(RenderError::BadState(format!(
                "qpos has {} values, the model {nq}",
                qpos.len()
            )));
        }
        if let Some(i) = qpos.iter().position(|q| !q.is_finite()) {
            return Err(RenderError::BadState(format!(
                "qpos[{i}] = {} is not finite",
                qpos[i]
            )));
        }
        let t0 = std::time::Instant::now();
        // SAFETY: data is valid and owned; qpos holds exactly nq values (checked above).
        // mj_kinematics/comPos/camlight only read the model and write the data.
        unsafe {
            let d = &mut *self.data;
            std::slice::from_raw_parts_mut(d.qpos, nq).copy_from_slice(qpos);
            d.time = time;
            mj::mj_kinematics(self.model, self.data);
            mj::mj_comPos(self.model, self.data);
            mj::mj_camlight(self.model, self.data);
        }
        self.frame_start = Some(t0);
        Ok(())
    }

    /// Second half of [`Renderer::render`]: draw the state set last into `frame`.
    pub fn draw(&mut self, frame: &mut CameraFrame) -> Result<(), RenderError> {
        let t0 = self
            .frame_start
            .take()
            .ok_or_else(|| RenderError::BadState("draw without set_state".into()))?;
        let (w, h) = (self.header.width, self.header.height);
        let (m, d) = (self.model as *const mj::mjModel, self.data);
        self.ensure_gl()?;
        let Some(gl) = self.gl.as_mut() else {
            return Err(RenderError::Gl("no GL state".into()));
        };
        let viewport = mj::mjrRect {
            left: 0,
            bottom: 0,
            width: w as i32,
            height: h as i32,
        };
        // SAFETY: our context is current on this thread (ensure_gl); scene/con/opt/cam/pert
        // were initialised for this model, whose data `d` was just updated (the same holds
        // for the next two blocks).
        unsafe {
            // Speed on llvmpipe (shadows and reflections cost ~10x; haze, skybox and fog
            // another ~25%): none of them helps perception.
            for f in [
                mj::mjtRndFlag::mjRND_SHADOW,
                mj::mjtRndFlag::mjRND_REFLECTION,
                mj::mjtRndFlag::mjRND_HAZE,
                mj::mjtRndFlag::mjRND_SKYBOX,
                mj::mjtRndFlag::mjRND_FOG,
            ] {
                gl.scene.flags[f as usize] = 0;
            }
            // The robot's mesh visuals (a dressed model) in the chase view only, the
            // primitives under them hidden there: the robot's own camera sees what it always
            // saw.
            if self.dressed {
                let chase = self.free.is_some();
                gl.opt.geomgroup[doggy_mujoco::MESH_VISUAL_GROUP] = u8::from(chase);
                gl.opt.geomgroup[doggy_mujoco::DRESSED_PRIMITIVE_GROUP] = u8::from(!chase);
            }
            match &self.free {
                Some(c) => {
                    gl.cam.type_ = mj::mjtCamera::mjCAMERA_FREE as i32;
                    gl.cam.lookat = c.lookat;
                    gl.cam.distance = c.distance;
                    gl.cam.azimuth = c.azimuth_deg;
                    gl.cam.elevation = c.elevation_deg;
                }
                None => {
                    gl.cam.type_ = mj::mjtCamera::mjCAMERA_FIXED as i32;
                    gl.cam.fixedcamid = self.cam_id;
                }
            }
            mj::mjv_updateScene(
                m,
                d,
                &gl.opt,
                &gl.pert,
                &mut gl.cam,
                mj::mjtCatBit::mjCAT_ALL as i32,
                &mut *gl.scene,
            );
        }
        let t1 = std::time::Instant::now();
        // SAFETY: see above.
        unsafe {
            mj::mjr_setBuffer(mj::mjtFramebuffer::mjFB_OFFSCREEN as i32, &mut *gl.con);
            mj::mjr_render(viewport, &mut *gl.scene, &*gl.con);
            for (pos, left, right) in &self.overlay {
                mj::mjr_overlay(
                    mj::mjtFont::mjFONT_NORMAL as i32,
                    *pos,
                    viewport,
                    left.as_ptr(),
                    right.as_ptr(),
                    &*gl.con,
                );
            }
        }
        let t2 = std::time::Instant::now();
        let (wu, hu) = (w as usize, h as usize);
        // SAFETY: see above; offFBO is MuJoCo's complete offscreen framebuffer (colour +
        // depth-stencil), checked at creation to be at least w×h.
        let read = unsafe {
            gl.readout
                .read(gl.con.offFBO, wu, hu, &mut self.bgra, &mut self.zs)
        };
        // Leave no context current: the next frame may come from another thread.
        gl.egl.release();
        read?;
        let t3 = std::time::Instant::now();
        self.convert(frame);
        let ns = |a: std::time::Instant, b: std::time::Instant| (b - a).as_nanos() as u64;
        self.timings = RenderTimings {
            scene_ns: ns(t0, t1),
            render_ns: ns(t1, t2),
            readout_ns: ns(t2, t3),
            convert_ns: ns(t3, std::time::Instant::now()),
        };
        Ok(())
    }

    /// Flips rows, swaps RGB to BGR and linearises depth into the frame.
    fn convert(&self, frame: &mut CameraFrame) {
        let (w, h) = (self.header.width as usize, self.header.height as usize);
        let mut header = self.header;
        header.seq = frame.header.seq;
        header.capture_ns = frame.header.capture_ns;
        header.publish_ns = frame.header.publish_ns;
        frame.header = header;
        let (near, far) = (self.near, self.far);
        let max_mm = self.max_depth_m * 1000.0;
        let k = 1.0 - near / far;
        const FAR_PLANE: u32 = 0x00ff_ffff;
        let inv = 1.0 / FAR_PLANE as f64;
        let near_mm = 1000.0 * near;
        for row in 0..h {
            let src = (h - 1 - row) * w; // GL's rows are bottom-up.
            let dst = row * w;
            let bgra = &self.bgra[src * 4..(src + w) * 4];
            let bgr = &mut frame.bgr[dst * 3..(dst + w) * 3];
            for (o, i) in bgr.chunks_exact_mut(3).zip(bgra.chunks_exact(4)) {
                o.copy_from_slice(&i[..3]);
            }
            let zsrc = &self.zs[src..src + w];
            let ddst = &mut frame.depth[dst..dst + w];
            for (o, &zs) in ddst.iter_mut().zip(zsrc) {
                // Depth is the top 24 bits of each word (GL_UNSIGNED_INT_24_8).
                let di = zs >> 8;
                let mm = near_mm / (1.0 - di as f64 * inv * k);
                *o = if di < FAR_PLANE && mm <= max_mm {
                    (mm + 0.5) as u16
                } else {
                    0
                };
            }
        }
    }
}

impl Drop for Renderer {
    fn drop(&mut self) {
        // GL state first (it may reference nothing of the model, but keep the natural order).
        self.gl = None;
        // SAFETY: data and model were allocated by mj_makeData/mj_copyModel, are owned by
        // self and freed exactly once here; null is skipped.
        unsafe {
            if !self.data.is_null() {
                mj::mj_deleteData(self.data);
            }
            if !self.model.is_null() {
                mj::mj_deleteModel(self.model);
            }
        }
    }
}
