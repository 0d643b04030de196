//! The safe wrapper over `mujoco-sys`. Every `unsafe` block of the crate lives in this module.
//!
//! # Error handling and why it is sound
//!
//! MuJoCo 2.2 reports fatal errors through `mju_error`, which calls `mju_user_error` and
//! expects it **not to return**; its default handler prints, waits on stdin and exits. A Rust
//! panic must never unwind through C, and 2.2 has no `setjmp`-free way back. So:
//!
//! * **Load time.** `mj_loadXML` catches its own parse and compile errors internally and
//!   reports them through its `error` buffer (it returns NULL): [`Model::from_xml_file`] and
//!   [`Model::from_xml_string`] turn that buffer into [`MujocoError::Load`]. Our handler is not
//!   involved (verified by the `broken_mjcf_*` tests, which would otherwise exit the process).
//! * **Run time.** The backend validates what it feeds MuJoCo (finite, clamped controls and
//!   forces, model sizes fixed at load), so `mj_step` has no input that makes it call
//!   `mju_error`. What remains (an allocation failure inside MuJoCo) cannot be recovered: the
//!   installed handler records the message, prints it to stderr with a clear prefix and calls
//!   `std::process::abort()` — it never returns into MuJoCo, never unwinds, never reads stdin.
//! * **Warnings** (`mju_warning`: e.g. "Nan, Inf or huge value in QACC") are recorded and
//!   counted and the step continues; the backend additionally compares `mjData.warning`
//!   counters after every step and turns instability warnings into `HalError::Simulation`.

use std::ffi::{CStr, CString};
use std::os::raw::{c_char, c_int};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Once, OnceLock};

use mujoco_sys as sys;

use crate::MujocoError;

/// The MuJoCo version this crate was written and tested against (2.2.2).
pub const REQUIRED_MUJOCO_VERSION: i32 = 222;

static INIT: Once = Once::new();
static VERSION: OnceLock<i32> = OnceLock::new();
static WARNINGS: AtomicU64 = AtomicU64::new(0);
static LAST_WARNING: Mutex<String> = Mutex::new(String::new());

unsafe extern "C" fn on_mujoco_error(msg: *const c_char) {
    // Never unwind and never return (MuJoCo 2.2 expects the handler to not return).
    let text = if msg.is_null() {
        String::from("(no message)")
    } else {
        // SAFETY: MuJoCo passes a NUL-terminated string valid for this call.
        unsafe { CStr::from_ptr(msg) }
            .to_string_lossy()
            .into_owned()
    };
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "doggy-mujoco: fatal MuJoCo error: {text}\n\
         doggy-mujoco: MuJoCo cannot continue after an error; aborting the process"
    );
    std::process::abort();
}

unsafe extern "C" fn on_mujoco_warning(msg: *const c_char) {
    let text = if msg.is_null() {
        String::new()
    } else {
        // SAFETY: as above.
        unsafe { CStr::from_ptr(msg) }
            .to_string_lossy()
            .into_owned()
    };
    WARNINGS.fetch_add(1, Ordering::Relaxed);
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "doggy-mujoco: MuJoCo warning: {text}");
    if let Ok(mut last) = LAST_WARNING.lock() {
        *last = text;
    }
}

/// Initialise the MuJoCo wrapper: check the linked library is 2.2.2 and install error and
/// warning handlers (MuJoCo's defaults wait on stdin and exit). Idempotent and thread-safe;
/// every constructor of this crate calls it.
pub fn init() -> Result<(), MujocoError> {
    INIT.call_once(|| {
        // SAFETY: plain C call without arguments.
        let v = unsafe { sys::mj_version() };
        let _ = VERSION.set(v);
        if v == REQUIRED_MUJOCO_VERSION {
            // SAFETY: the handler globals are written once, here, before any model exists
            // (Once guarantees no concurrent writer).
            unsafe {
                sys::mju_user_error = Some(on_mujoco_error);
                sys::mju_user_warning = Some(on_mujoco_warning);
            }
        }
    });
    match VERSION.get().copied() {
        Some(REQUIRED_MUJOCO_VERSION) => Ok(()),
        Some(found) => Err(MujocoError::Version {
            found,
            required: REQUIRED_MUJOCO_VERSION,
        }),
        None => Err(MujocoError::Version {
            found: -1,
            required: REQUIRED_MUJOCO_VERSION,
        }),
    }
}

/// Number of MuJoCo warnings seen by this process, and the newest message.
pub fn warning_stats() -> (u64, String) {
    let last = LAST_WARNING.lock().map(|s| s.clone()).unwrap_or_default();
    (WARNINGS.load(Ordering::Relaxed), last)
}

/// Kinds of named objects that can be looked up with [`Model::name_to_id`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjType {
    /// `<body>`.
    Body,
    /// `<joint>` (including `<freejoint>`).
    Joint,
    /// `<geom>`.
    Geom,
    /// `<site>`.
    Site,
    /// `<camera>`.
    Camera,
    /// Actuators.
    Actuator,
    /// Sensors.
    Sensor,
}

impl ObjType {
    fn raw(self) -> c_int {
        use sys::mjtObj_::*;
        (match self {
            ObjType::Body => mjOBJ_BODY,
            ObjType::Joint => mjOBJ_JOINT,
            ObjType::Geom => mjOBJ_GEOM,
            ObjType::Site => mjOBJ_SITE,
            ObjType::Camera => mjOBJ_CAMERA,
            ObjType::Actuator => mjOBJ_ACTUATOR,
            ObjType::Sensor => mjOBJ_SENSOR,
        }) as c_int
    }
}

/// A compiled MuJoCo model (`mjModel`), freed on drop.
///
/// Read-only once built (the only mutation, [`Model::neutralise_actuator`], takes `&mut self`
/// before the model is shared), hence `Send + Sync`.
pub struct Model {
    ptr: *mut sys::mjModel,
}

// SAFETY: the mjModel is exclusively owned and only mutated through `&mut self`; MuJoCo only
// reads it during mj_step/mj_forward/rendering, so shared references across threads are fine.
unsafe impl Send for Model {}
// SAFETY: see above.
unsafe impl Sync for Model {}

impl Drop for Model {
    fn drop(&mut self) {
        // SAFETY: ptr came from mj_loadXML and is freed exactly once.
        unsafe { sys::mj_deleteModel(self.ptr) }
    }
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("nq", &self.nq())
            .field("nv", &self.nv())
            .field("nu", &self.nu())
            .field("nbody", &self.nbody())
            .finish()
    }
}

/// A heap-allocated mjVFS (2 MB, never on the stack), deleted on drop.
struct Vfs {
    ptr: *mut sys::mjVFS,
}

impl Vfs {
    fn new() -> Self {
        let layout = std::alloc::Layout::new::<sys::mjVFS>();
        // SAFETY: non-zero layout; zeroed memory is a valid (empty) mjVFS, and
        // mj_defaultVFS initialises it anyway.
        let ptr = unsafe { std::alloc::alloc_zeroed(layout) } as *mut sys::mjVFS;
        if ptr.is_null() {
            std::alloc::handle_alloc_error(layout);
        }
        // SAFETY: ptr is a valid, exclusively owned mjVFS.
        unsafe { sys::mj_defaultVFS(ptr) };
        Vfs { ptr }
    }

    fn add(&mut self, name: &CStr, bytes: &[u8]) -> Result<(), MujocoError> {
        let len = c_int::try_from(bytes.len())
            .map_err(|_| MujocoError::Load(String::from("MJCF text too large")))?;
        // SAFETY: valid vfs and NUL-terminated name.
        let r = unsafe { sys::mj_makeEmptyFileVFS(self.ptr, name.as_ptr(), len) };
        if r != 0 {
            return Err(MujocoError::Load(format!(
                "could not add {name:?} to the MuJoCo VFS ({r})"
            )));
        }
        // SAFETY: the new file is the last one; MuJoCo allocated `len` bytes for it.
        unsafe {
            let idx = ((*self.ptr).nfile - 1) as usize;
            let dst = (*self.ptr).filedata[idx] as *mut u8;
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), dst, bytes.len());
        }
        Ok(())
    }
}

impl Drop for Vfs {
    fn drop(&mut self) {
        // SAFETY: ptr is valid; mj_deleteVFS frees file buffers, then we free the struct.
        unsafe {
            sys::mj_deleteVFS(self.ptr);
            std::alloc::dealloc(self.ptr as *mut u8, std::alloc::Layout::new::<sys::mjVFS>());
        }
    }
}

fn load(filename: &CStr, vfs: Option<&Vfs>) -> Result<Model, MujocoError> {
    init()?;
    let mut err = vec![0 as c_char; 2048];
    let vfs_ptr = vfs.map_or(std::ptr::null(), |v| v.ptr as *const sys::mjVFS);
    // SAFETY: valid NUL-terminated filename, valid or null vfs, error buffer of the given size.
    let ptr = unsafe {
        sys::mj_loadXML(
            filename.as_ptr(),
            vfs_ptr,
            err.as_mut_ptr(),
            err.len() as c_int,
        )
    };
    if ptr.is_null() {
        // MuJoCo NUL-terminates the message within the buffer; make sure anyway.
        if let Some(last) = err.last_mut() {
            *last = 0;
        }
        // SAFETY: the buffer ends with a NUL (just written), so the C string ends inside it.
        let msg = unsafe { CStr::from_ptr(err.as_ptr()) }
            .to_string_lossy()
            .trim()
            .to_string();
        let msg = if msg.is_empty() {
            String::from("mj_loadXML failed without a message")
        } else {
            msg
        };
        return Err(MujocoError::Load(msg));
    }
    Ok(Model { ptr })
}

fn slice<'a, T>(ptr: *const T, len: usize) -> &'a [T] {
    if ptr.is_null() || len == 0 {
        &[]
    } else {
        // SAFETY: callers pass a MuJoCo array pointer and its documented length.
        unsafe { std::slice::from_raw_parts(ptr, len) }
    }
}

fn slice_mut<'a, T>(ptr: *mut T, len: usize) -> &'a mut [T] {
    if ptr.is_null() || len == 0 {
        &mut []
    } else {
        // SAFETY: callers pass a MuJoCo array pointer, its length, and hold `&mut` of its owner.
        unsafe { std::slice::from_raw_parts_mut(ptr, len) }
    }
}

macro_rules! model_count {
    ($($(#[$doc:meta])* $name:ident),* $(,)?) => {
        $( $(#[$doc])* pub fn $name(&self) -> usize { self.raw().$name.max(0) as usize } )*
    };
}

macro_rules! model_array {
    ($($(#[$doc:meta])* $name:ident : $ty:ty = $count:ident * $w:expr),* $(,)?) => {
        $( $(#[$doc])* pub fn $name(&self) -> &[$ty] { slice(self.raw().$name, self.$count() * $w) } )*
    };
}

impl Model {
    /// Load and compile an MJCF file. Errors carry MuJoCo's message.
    pub fn from_xml_file(path: &Path) -> Result<Model, MujocoError> {
        if !path.is_file() {
            return Err(MujocoError::Load(format!(
                "MJCF file {} does not exist",
                path.display()
            )));
        }
        let c = CString::new(path.as_os_str().as_encoded_bytes())
            .map_err(|_| MujocoError::Load(format!("path {} contains NUL", path.display())))?;
        load(&c, None)
    }

    /// Compile MJCF text. `base_dir`, when given, is where relative `file=`/`meshdir` paths
    /// and `<include>`s resolve (the text is loaded as a virtual file in that directory).
    pub fn from_xml_string(xml: &str, base_dir: Option<&Path>) -> Result<Model, MujocoError> {
        let mut vfs = Vfs::new();
        let name = CString::new("doggy_model.xml").map_err(|_| MujocoError::Load("name".into()))?;
        vfs.add(&name, xml.as_bytes())?;
        let full = match base_dir {
            Some(dir) => {
                let p = dir.join("doggy_model.xml");
                CString::new(p.as_os_str().as_encoded_bytes())
                    .map_err(|_| MujocoError::Load(format!("path {} contains NUL", p.display())))?
            }
            None => name,
        };
        load(&full, Some(&vfs))
    }

    /// A deep copy (`mj_copyModel`): compiling the MJCF again costs milliseconds, a copy
    /// microseconds.
    pub fn try_clone(&self) -> Result<Model, MujocoError> {
        // SAFETY: self.ptr is a valid model; a NULL destination makes MuJoCo allocate the
        // copy, which the new Model owns and frees once.
        let ptr = unsafe { sys::mj_copyModel(std::ptr::null_mut(), self.ptr) };
        if ptr.is_null() {
            return Err(MujocoError::Load(
                "mj_copyModel failed (out of memory)".into(),
            ));
        }
        Ok(Model { ptr })
    }

    /// Move geom `g` to visibility group `group`: what a renderer draws, nothing the
    /// physics reads.
    pub(crate) fn set_geom_group(&mut self, g: usize, group: i32) {
        assert!(g < self.ngeom(), "geom {g} of {}", self.ngeom());
        // SAFETY: ptr is a valid model owned by self (`&mut self`: no other reference), and
        // geom_group holds ngeom entries.
        unsafe { *(*self.ptr).geom_group.add(g) = group };
    }

    /// The raw pointer, for other doggy-rt crates that call MuJoCo directly (rendering).
    /// The model stays valid as long as `self` lives; do not mutate it.
    pub fn as_ptr(&self) -> *const sys::mjModel {
        self.ptr
    }

    fn raw(&self) -> &sys::mjModel {
        // SAFETY: ptr is valid for the lifetime of self.
        unsafe { &*self.ptr }
    }

    /// Id of a named object, `None` if absent.
    pub fn name_to_id(&self, kind: ObjType, name: &str) -> Option<usize> {
        let c = CString::new(name).ok()?;
        // SAFETY: valid model, valid NUL-terminated name.
        let id = unsafe { sys::mj_name2id(self.ptr, kind.raw(), c.as_ptr()) };
        (id >= 0).then_some(id as usize)
    }

    /// Name of object `id` of `kind` (`None` if out of range or unnamed).
    pub fn name_of(&self, kind: ObjType, id: usize) -> Option<String> {
        let id = c_int::try_from(id).ok()?;
        // SAFETY: valid model; MuJoCo returns NULL for a bad id, else a NUL-terminated
        // string inside the model, copied before `self` can go.
        let p = unsafe { sys::mj_id2name(self.ptr, kind.raw(), id) };
        if p.is_null() {
            return None;
        }
        // SAFETY: non-null, NUL-terminated (above).
        let name = unsafe { std::ffi::CStr::from_ptr(p) }
            .to_string_lossy()
            .into_owned();
        (!name.is_empty()).then_some(name)
    }

    /// Joint id by name.
    pub fn joint_id(&self, name: &str) -> Option<usize> {
        self.name_to_id(ObjType::Joint, name)
    }
    /// Actuator id by name.
    pub fn actuator_id(&self, name: &str) -> Option<usize> {
        self.name_to_id(ObjType::Actuator, name)
    }
    /// Sensor id by name.
    pub fn sensor_id(&self, name: &str) -> Option<usize> {
        self.name_to_id(ObjType::Sensor, name)
    }
    /// Site id by name.
    pub fn site_id(&self, name: &str) -> Option<usize> {
        self.name_to_id(ObjType::Site, name)
    }
    /// Body id by name.
    pub fn body_id(&self, name: &str) -> Option<usize> {
        self.name_to_id(ObjType::Body, name)
    }
    /// Geom id by name.
    pub fn geom_id(&self, name: &str) -> Option<usize> {
        self.name_to_id(ObjType::Geom, name)
    }
    /// Camera id by name.
    pub fn camera_id(&self, name: &str) -> Option<usize> {
        self.name_to_id(ObjType::Camera, name)
    }

    model_count!(
        /// Number of generalized coordinates.
        nq,
        /// Degrees of freedom.
        nv,
        /// Actuators.
        nu,
        /// Bodies (including the world).
        nbody,
        /// Joints.
        njnt,
        /// Geoms.
        ngeom,
        /// Sites.
        nsite,
        /// Cameras.
        ncam,
        /// Sensors.
        nsensor,
        /// Length of `sensordata`.
        nsensordata,
    );

    model_array!(
        /// Joint type (`mjtJoint`).
        jnt_type: c_int = njnt * 1,
        /// First qpos address of each joint.
        jnt_qposadr: c_int = njnt * 1,
        /// First dof address of each joint.
        jnt_dofadr: c_int = njnt * 1,
        /// Body of each joint.
        jnt_bodyid: c_int = njnt * 1,
        /// Joint range (lower, upper) pairs.
        jnt_range: f64 = njnt * 2,
        /// Joint limited flags.
        jnt_limited: u8 = njnt * 1,
        /// Transmission type of each actuator (`mjtTrn`).
        actuator_trntype: c_int = nu * 1,
        /// Transmission targets (id, id2).
        actuator_trnid: c_int = nu * 2,
        /// Gain type (`mjtGain`).
        actuator_gaintype: c_int = nu * 1,
        /// Bias type (`mjtBias`).
        actuator_biastype: c_int = nu * 1,
        /// Gear (6 per actuator).
        actuator_gear: f64 = nu * 6,
        /// Control range pairs.
        actuator_ctrlrange: f64 = nu * 2,
        /// Control limited flags.
        actuator_ctrllimited: u8 = nu * 1,
        /// Sensor type (`mjtSensor`).
        sensor_type: c_int = nsensor * 1,
        /// Sensor dimension.
        sensor_dim: c_int = nsensor * 1,
        /// Sensor address in `sensordata`.
        sensor_adr: c_int = nsensor * 1,
        /// Body mass.
        body_mass: f64 = nbody * 1,
        /// Parent of each body.
        body_parentid: c_int = nbody * 1,
        /// Position of each body's frame in its parent's.
        body_pos: f64 = nbody * 3,
        /// Orientation (w, x, y, z) of each body's frame in its parent's.
        body_quat: f64 = nbody * 4,
        /// Joint axis in its body's frame.
        jnt_axis: f64 = njnt * 3,
        /// Joint anchor in its body's frame.
        jnt_pos: f64 = njnt * 3,
        /// Body of each geom.
        geom_bodyid: c_int = ngeom * 1,
        /// Geom type (`mjtGeom`).
        geom_type: c_int = ngeom * 1,
        /// Geom visibility group (0–5; drawing only).
        geom_group: c_int = ngeom * 1,
        /// Geom sizes (3 per geom).
        geom_size: f64 = ngeom * 3,
        /// Vertical field of view of each camera, degrees.
        cam_fovy: f64 = ncam * 1,
        /// Body each camera is attached to.
        cam_bodyid: c_int = ncam * 1,
    );

    /// Simulation timestep, s.
    pub fn timestep(&self) -> f64 {
        self.raw().opt.timestep
    }

    /// Gravity vector, m/s².
    pub fn gravity(&self) -> [f64; 3] {
        self.raw().opt.gravity
    }

    /// Set the physics timestep, s (before any `Data` is made from this model).
    pub fn set_timestep(&mut self, seconds: f64) {
        // SAFETY: ptr is valid and exclusively borrowed through `&mut self`.
        unsafe { (*self.ptr).opt.timestep = seconds }
    }

    /// Is the friction cone elliptic (else pyramidal)?
    pub fn cone_is_elliptic(&self) -> bool {
        self.raw().opt.cone == sys::mjtCone_::mjCONE_ELLIPTIC as i32
    }

    /// The ratio of frictional to normal constraint impedance.
    pub fn impratio(&self) -> f64 {
        self.raw().opt.impratio
    }

    /// Contact dimensionality of each geom (1, 3, 4 or 6).
    pub fn geom_condim(&self) -> &[i32] {
        slice(self.raw().geom_condim, self.ngeom())
    }

    /// Legged-RL contacts: a pyramidal friction cone, impratio 1 and no geom above condim 3
    /// (sliding friction only; torsional and rolling friction dropped). With the built-in
    /// model these cut the constraint solver's cost per step about 2.8× (docs/physics.md).
    pub fn use_fast_contacts(&mut self) {
        let n = self.ngeom();
        // SAFETY: ptr is valid and exclusively borrowed through `&mut self`.
        unsafe {
            (*self.ptr).opt.cone = sys::mjtCone_::mjCONE_PYRAMIDAL as i32;
            (*self.ptr).opt.impratio = 1.0;
        }
        for c in slice_mut(self.raw().geom_condim, n) {
            if *c > 3 {
                *c = 3;
            }
        }
    }

    /// Make actuator `id` produce no force (zero gain and bias). Used when a user model has
    /// position actuators on joints the backend drives by torque through `qfrc_applied`.
    pub fn neutralise_actuator(&mut self, id: usize) {
        if id >= self.nu() {
            return;
        }
        let n = sys::mjNGAIN as usize;
        let m = self.raw();
        let gain = slice_mut(m.actuator_gainprm, self.nu() * n);
        gain[id * n..(id + 1) * n].fill(0.0);
        let nb = sys::mjNBIAS as usize;
        let bias = slice_mut(m.actuator_biasprm, self.nu() * nb);
        bias[id * nb..(id + 1) * nb].fill(0.0);
    }
}

/// Simulation state (`mjData`) of one [`Model`], freed on drop. `Send`, not `Sync`.
pub struct Data {
    ptr: *mut sys::mjData,
    model: Arc<Model>,
}

// SAFETY: mjData is exclusively owned; moving it between threads is fine.
unsafe impl Send for Data {}

impl Drop for Data {
    fn drop(&mut self) {
        // SAFETY: ptr came from mj_makeData and is freed once; the model outlives it (Arc).
        unsafe { sys::mj_deleteData(self.ptr) }
    }
}

macro_rules! data_array {
    ($($(#[$doc:meta])* $name:ident, $name_mut:ident : $count:ident * $w:expr),* $(,)?) => {
        $(
            $(#[$doc])* pub fn $name(&self) -> &[f64] {
                slice(self.raw().$name, self.model.$count() * $w)
            }
            $(#[$doc])* pub fn $name_mut(&mut self) -> &mut [f64] {
                slice_mut(self.raw().$name, self.model.$count() * $w)
            }
        )*
    };
}

impl Data {
    /// Allocate state for `model` (reset to the model's defaults, kinematics not computed).
    pub fn new(model: &Arc<Model>) -> Result<Data, MujocoError> {
        init()?;
        // SAFETY: valid model.
        let ptr = unsafe { sys::mj_makeData(model.ptr) };
        if ptr.is_null() {
            return Err(MujocoError::Load(String::from("mj_makeData returned NULL")));
        }
        Ok(Data {
            ptr,
            model: Arc::clone(model),
        })
    }

    /// The model this state belongs to.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    fn raw(&self) -> &sys::mjData {
        // SAFETY: valid for the lifetime of self.
        unsafe { &*self.ptr }
    }

    /// Raw pointer (for rendering crates); valid while `self` lives.
    pub fn as_ptr(&self) -> *const sys::mjData {
        self.ptr
    }

    /// Reset to the model's default state.
    pub fn reset(&mut self) {
        // SAFETY: matching model and data.
        unsafe { sys::mj_resetData(self.model.ptr, self.ptr) }
    }

    /// Full step (`mj_step`).
    pub fn step(&mut self) {
        // SAFETY: matching model and data.
        unsafe { sys::mj_step(self.model.ptr, self.ptr) }
    }

    /// First half of a step: position and velocity stages (kinematics, collisions, pos/vel
    /// sensors). Set controls and applied forces after this, then call [`Data::step2`].
    pub fn step1(&mut self) {
        // SAFETY: matching model and data.
        unsafe { sys::mj_step1(self.model.ptr, self.ptr) }
    }

    /// Second half of a step: forces, acceleration, acc sensors, integration.
    pub fn step2(&mut self) {
        // SAFETY: matching model and data.
        unsafe { sys::mj_step2(self.model.ptr, self.ptr) }
    }

    /// Forward dynamics without integration (`mj_forward`).
    pub fn forward(&mut self) {
        // SAFETY: matching model and data.
        unsafe { sys::mj_forward(self.model.ptr, self.ptr) }
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.raw().time
    }

    /// Set simulated time, s.
    pub fn set_time(&mut self, t: f64) {
        // SAFETY: exclusive access through &mut self.
        unsafe { (*self.ptr).time = t }
    }

    /// Number of contacts found by the last collision stage.
    pub fn ncon(&self) -> usize {
        self.raw().ncon.max(0) as usize
    }

    /// The geoms of contact `i` (`None` if out of range).
    pub fn contact_geoms(&self, i: usize) -> Option<(usize, usize)> {
        if i >= self.ncon() {
            return None;
        }
        // SAFETY: i < ncon, contact has ncon valid entries.
        let c = unsafe { &*self.raw().contact.add(i) };
        Some((c.geom1.max(0) as usize, c.geom2.max(0) as usize))
    }

    /// Contact force of contact `i` in its contact frame (normal first), after the
    /// constraint stage. Zeros if out of range.
    pub fn contact_force(&self, i: usize) -> [f64; 6] {
        let mut f = [0.0; 6];
        if i < self.ncon() {
            // SAFETY: valid model/data, i < ncon, output buffer of 6.
            unsafe { sys::mj_contactForce(self.model.ptr, self.ptr, i as c_int, f.as_mut_ptr()) };
        }
        f
    }

    /// 6-D velocity (angular, linear) of a site in the world frame (from `cvel`: valid after
    /// the velocity stage). Zeros if `site` is out of range.
    pub fn site_velocity(&self, site: usize) -> [f64; 6] {
        let mut v = [0.0; 6];
        if site < self.model.nsite() {
            // SAFETY: valid ids and output buffer of 6.
            unsafe {
                sys::mj_objectVelocity(
                    self.model.ptr,
                    self.ptr,
                    sys::mjtObj_::mjOBJ_SITE as c_int,
                    site as c_int,
                    v.as_mut_ptr(),
                    0,
                )
            };
        }
        v
    }

    /// Warning counters (`mjData.warning[i].number`), indexed by `mjtWarning`.
    pub fn warning_counts(&self) -> [i32; 8] {
        let mut out = [0; 8];
        for (o, w) in out.iter_mut().zip(self.raw().warning.iter()) {
            *o = w.number;
        }
        out
    }

    /// Clear the warning counters.
    pub fn clear_warnings(&mut self) {
        // SAFETY: exclusive access.
        unsafe {
            for w in (*self.ptr).warning.iter_mut() {
                w.number = 0;
                w.lastinfo = 0;
            }
        }
    }

    data_array!(
        /// Generalized positions (nq).
        qpos, qpos_mut: nq * 1,
        /// Generalized velocities (nv).
        qvel, qvel_mut: nv * 1,
        /// Generalized accelerations (nv).
        qacc, qacc_mut: nv * 1,
        /// Actuator controls (nu).
        ctrl, ctrl_mut: nu * 1,
        /// Applied generalized forces (nv).
        qfrc_applied, qfrc_applied_mut: nv * 1,
        /// Applied Cartesian wrenches at body CoMs, world frame (force, torque) × nbody.
        xfrc_applied, xfrc_applied_mut: nbody * 6,
        /// Actuator forces in joint space (nv).
        qfrc_actuator, qfrc_actuator_mut: nv * 1,
        /// Sensor readings (nsensordata).
        sensordata, sensordata_mut: nsensordata * 1,
        /// Body frame positions (nbody × 3).
        xpos, xpos_mut: nbody * 3,
        /// Body frame orientations (nbody × 4, w x y z).
        xquat, xquat_mut: nbody * 4,
        /// Body CoM positions (nbody × 3).
        xipos, xipos_mut: nbody * 3,
        /// Body CoM-based velocities (nbody × 6, rot then lin).
        cvel, cvel_mut: nbody * 6,
        /// Site positions (nsite × 3).
        site_xpos, site_xpos_mut: nsite * 3,
        /// Site orientations (nsite × 9, row-major).
        site_xmat, site_xmat_mut: nsite * 9,
        /// Camera positions (ncam × 3).
        cam_xpos, cam_xpos_mut: ncam * 3,
        /// Camera orientations (ncam × 9, row-major; the camera looks along its −z, +y up).
        cam_xmat, cam_xmat_mut: ncam * 9,
    );
}

impl std::fmt::Debug for Data {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Data").field("time", &self.time()).finish()
    }
}
