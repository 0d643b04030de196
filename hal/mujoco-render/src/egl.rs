//! The few EGL calls needed for a headless OpenGL context on Mesa's surfaceless platform.
//!
//! Declarations follow the EGL 1.5 specification and the `EGL_MESA_platform_surfaceless` /
//! `EGL_EXT_platform_base` extensions. libEGL is linked by `build.rs`.

use std::ffi::{c_char, c_void, CStr};
use std::sync::OnceLock;

use crate::RenderError;

type EGLDisplay = *mut c_void;
type EGLConfig = *mut c_void;
type EGLContext = *mut c_void;
type EGLSurface = *mut c_void;
type EGLint = i32;
type EGLenum = u32;
type EGLBoolean = u32;

const EGL_FALSE: EGLBoolean = 0;
const EGL_NONE: EGLint = 0x3038;
const EGL_RED_SIZE: EGLint = 0x3024;
const EGL_GREEN_SIZE: EGLint = 0x3023;
const EGL_BLUE_SIZE: EGLint = 0x3022;
const EGL_ALPHA_SIZE: EGLint = 0x3021;
const EGL_DEPTH_SIZE: EGLint = 0x3025;
const EGL_STENCIL_SIZE: EGLint = 0x3026;
const EGL_RENDERABLE_TYPE: EGLint = 0x3040;
const EGL_OPENGL_BIT: EGLint = 0x0008;
const EGL_SURFACE_TYPE: EGLint = 0x3033;
const EGL_PBUFFER_BIT: EGLint = 0x0001;
const EGL_OPENGL_API: EGLenum = 0x30A2;
const EGL_EXTENSIONS: EGLint = 0x3055;
const EGL_PLATFORM_SURFACELESS_MESA: EGLenum = 0x31DD;

const EGL_NO_CONTEXT: EGLContext = std::ptr::null_mut();
const EGL_NO_SURFACE: EGLSurface = std::ptr::null_mut();
const EGL_NO_DISPLAY: EGLDisplay = std::ptr::null_mut();
const EGL_DEFAULT_DISPLAY: *mut c_void = std::ptr::null_mut();

type GetPlatformDisplayExt = unsafe extern "C" fn(
    platform: EGLenum,
    native: *mut c_void,
    attribs: *const EGLint,
) -> EGLDisplay;

unsafe extern "C" {
    fn eglGetError() -> EGLint;
    fn eglGetProcAddress(name: *const c_char) -> *mut c_void;
    fn eglQueryString(dpy: EGLDisplay, name: EGLint) -> *const c_char;
    fn eglInitialize(dpy: EGLDisplay, major: *mut EGLint, minor: *mut EGLint) -> EGLBoolean;
    fn eglChooseConfig(
        dpy: EGLDisplay,
        attribs: *const EGLint,
        configs: *mut EGLConfig,
        size: EGLint,
        num: *mut EGLint,
    ) -> EGLBoolean;
    fn eglBindAPI(api: EGLenum) -> EGLBoolean;
    fn eglCreateContext(
        dpy: EGLDisplay,
        config: EGLConfig,
        share: EGLContext,
        attribs: *const EGLint,
    ) -> EGLContext;
    fn eglDestroyContext(dpy: EGLDisplay, ctx: EGLContext) -> EGLBoolean;
    fn eglMakeCurrent(
        dpy: EGLDisplay,
        draw: EGLSurface,
        read: EGLSurface,
        ctx: EGLContext,
    ) -> EGLBoolean;
    fn eglGetCurrentContext() -> EGLContext;
}

fn egl_error(call: &'static str) -> RenderError {
    // SAFETY: eglGetError takes no arguments and only reads thread-local EGL state.
    let code = unsafe { eglGetError() };
    RenderError::Egl {
        call,
        code: code as u32,
    }
}

/// The process-wide surfaceless display (initialised once, never terminated: other renderers
/// in the process may still use it, and eglTerminate would pull it from under them).
struct Display(EGLDisplay);
// SAFETY: an EGLDisplay is a process-wide handle; EGL calls on it are thread-safe by the spec.
unsafe impl Send for Display {}
// SAFETY: as above.
unsafe impl Sync for Display {}

static DISPLAY: OnceLock<Result<Display, String>> = OnceLock::new();

fn display() -> Result<EGLDisplay, RenderError> {
    let d = DISPLAY.get_or_init(|| {
        // SAFETY: the name is a NUL-terminated string; the result is null or the address of
        // the extension entry point with the signature EGL_EXT_platform_base gives it.
        let f = unsafe { eglGetProcAddress(c"eglGetPlatformDisplayEXT".as_ptr()) };
        if f.is_null() {
            return Err("eglGetPlatformDisplayEXT is not available (EGL_EXT_platform_base)".into());
        }
        // SAFETY: see above; a non-null pointer from eglGetProcAddress has this signature.
        let get_platform_display: GetPlatformDisplayExt = unsafe { std::mem::transmute(f) };
        // Client extensions (display NO_DISPLAY) tell whether the platform exists at all.
        // SAFETY: querying client extensions with EGL_NO_DISPLAY is defined by EGL 1.5.
        let ext = unsafe { eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS) };
        if !ext.is_null() {
            // SAFETY: eglQueryString returns a static NUL-terminated string.
            let ext = unsafe { CStr::from_ptr(ext) }.to_string_lossy();
            if !ext.contains("EGL_MESA_platform_surfaceless") {
                return Err(format!(
                    "EGL_MESA_platform_surfaceless missing (is libegl-mesa0 installed?); \
                     client extensions: {ext}"
                ));
            }
        }
        // SAFETY: platform/native display are valid per EGL_MESA_platform_surfaceless; the
        // attribute list is null (no attributes).
        let dpy = unsafe {
            get_platform_display(
                EGL_PLATFORM_SURFACELESS_MESA,
                EGL_DEFAULT_DISPLAY,
                std::ptr::null(),
            )
        };
        if dpy == EGL_NO_DISPLAY {
            return Err(egl_error("eglGetPlatformDisplayEXT").to_string());
        }
        let (mut major, mut minor) = (0, 0);
        // SAFETY: dpy is a display handle just returned; major/minor are valid out pointers.
        if unsafe { eglInitialize(dpy, &mut major, &mut minor) } == EGL_FALSE {
            return Err(egl_error("eglInitialize").to_string());
        }
        Ok(Display(dpy))
    });
    match d {
        Ok(d) => Ok(d.0),
        Err(e) => Err(RenderError::Headless(e.clone())),
    }
}

/// An OpenGL (compatibility) context on the surfaceless display, with no surface at all:
/// MuJoCo renders into its own offscreen framebuffer object.
pub(crate) struct GlContext {
    dpy: EGLDisplay,
    ctx: EGLContext,
}

impl GlContext {
    /// Creates a context and makes it current on the calling thread.
    pub(crate) fn create_current() -> Result<Self, RenderError> {
        let dpy = display()?;
        // MuJoCo renders into its own framebuffer object, so the config's own buffers do not
        // matter; ask for a full one first, then for anything that does desktop OpenGL.
        let full = [
            EGL_RED_SIZE,
            8,
            EGL_GREEN_SIZE,
            8,
            EGL_BLUE_SIZE,
            8,
            EGL_ALPHA_SIZE,
            8,
            EGL_DEPTH_SIZE,
            24,
            EGL_STENCIL_SIZE,
            8,
            EGL_RENDERABLE_TYPE,
            EGL_OPENGL_BIT,
            EGL_SURFACE_TYPE,
            EGL_PBUFFER_BIT,
            EGL_NONE,
        ];
        // EGL_SURFACE_TYPE defaults to EGL_WINDOW_BIT, which no surfaceless config has.
        let minimal = [
            EGL_RENDERABLE_TYPE,
            EGL_OPENGL_BIT,
            EGL_SURFACE_TYPE,
            EGL_PBUFFER_BIT,
            EGL_NONE,
        ];
        let mut config: EGLConfig = std::ptr::null_mut();
        let mut found = false;
        for attribs in [&full[..], &minimal[..]] {
            let mut n = 0;
            // SAFETY: attribs is EGL_NONE-terminated; config/n are valid out pointers for one
            // config.
            let ok = unsafe { eglChooseConfig(dpy, attribs.as_ptr(), &mut config, 1, &mut n) };
            if ok == EGL_FALSE {
                return Err(egl_error("eglChooseConfig"));
            }
            if n >= 1 {
                found = true;
                break;
            }
        }
        if !found {
            return Err(RenderError::Headless(
                "no EGL config supports desktop OpenGL on the surfaceless platform".into(),
            ));
        }
        // SAFETY: plain enum argument.
        if unsafe { eglBindAPI(EGL_OPENGL_API) } == EGL_FALSE {
            return Err(egl_error("eglBindAPI(EGL_OPENGL_API)"));
        }
        let ctx_attribs = [EGL_NONE];
        // SAFETY: dpy and config are valid handles from above; no share context; attribs is
        // EGL_NONE-terminated. Defaults give a compatibility context, which MuJoCo 2.2 needs.
        let ctx = unsafe { eglCreateContext(dpy, config, EGL_NO_CONTEXT, ctx_attribs.as_ptr()) };
        if ctx == EGL_NO_CONTEXT {
            return Err(egl_error("eglCreateContext"));
        }
        let gl = GlContext { dpy, ctx };
        gl.make_current()?;
        Ok(gl)
    }

    /// True when this context is current on the calling thread.
    pub(crate) fn is_current(&self) -> bool {
        // SAFETY: no arguments; reads thread-local EGL state.
        unsafe { eglGetCurrentContext() == self.ctx }
    }

    /// Makes the context current on the calling thread (fails with EGL_BAD_ACCESS if it is
    /// current on another thread).
    pub(crate) fn make_current(&self) -> Result<(), RenderError> {
        if self.is_current() {
            return Ok(());
        }
        // SAFETY: dpy/ctx are live handles owned by self; surfaceless contexts may be made
        // current with no draw/read surface (EGL_KHR_surfaceless_context, always on Mesa).
        if unsafe { eglMakeCurrent(self.dpy, EGL_NO_SURFACE, EGL_NO_SURFACE, self.ctx) }
            == EGL_FALSE
        {
            return Err(egl_error("eglMakeCurrent"));
        }
        Ok(())
    }
}

impl GlContext {
    /// Releases the context from the calling thread if it is current here, so that any
    /// thread may make it current next.
    pub(crate) fn release(&self) {
        if self.is_current() {
            // SAFETY: dpy is live; releasing (no context, no surfaces) is always valid.
            unsafe { eglMakeCurrent(self.dpy, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT) };
        }
    }
}

impl Drop for GlContext {
    fn drop(&mut self) {
        self.release();
        // SAFETY: handles are owned by self; destroying a context still current elsewhere is
        // deferred by EGL until it is released.
        unsafe { eglDestroyContext(self.dpy, self.ctx) };
    }
}

/// Address of a GL or EGL entry point (null if unknown). With EGL 1.5 (Mesa) this also
/// resolves core OpenGL functions.
pub(crate) fn proc_address(name: &CStr) -> *mut c_void {
    // SAFETY: `name` is NUL-terminated; eglGetProcAddress only reads it.
    unsafe { eglGetProcAddress(name.as_ptr()) }
}
