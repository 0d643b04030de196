//! Direct readout of MuJoCo's offscreen framebuffer in the driver's native formats.
//!
//! `mjr_readPixels` asks for packed RGB bytes and float depth, both of which make Mesa's
//! llvmpipe convert every pixel. Reading BGRA bytes and packed 24/8 depth-stencil words is a
//! plain copy; the renderer then does the (cheap) conversion itself while flipping rows.

use std::ffi::c_void;

use crate::egl::proc_address;
use crate::RenderError;

type GLenum = u32;
type GLint = i32;
type GLuint = u32;
type GLsizei = i32;

const GL_BGRA: GLenum = 0x80E1;
const GL_UNSIGNED_BYTE: GLenum = 0x1401;
const GL_DEPTH_STENCIL: GLenum = 0x84F9;
const GL_UNSIGNED_INT_24_8: GLenum = 0x84FA;
const GL_PACK_ALIGNMENT: GLenum = 0x0D05;
const GL_READ_FRAMEBUFFER: GLenum = 0x8CA8;
const GL_COLOR_ATTACHMENT0: GLenum = 0x8CE0;

type ReadPixels = unsafe extern "C" fn(
    x: GLint,
    y: GLint,
    w: GLsizei,
    h: GLsizei,
    format: GLenum,
    ty: GLenum,
    data: *mut c_void,
);
type BindFramebuffer = unsafe extern "C" fn(target: GLenum, fbo: GLuint);
type ReadBuffer = unsafe extern "C" fn(mode: GLenum);
type PixelStorei = unsafe extern "C" fn(name: GLenum, value: GLint);
type GetError = unsafe extern "C" fn() -> GLenum;

/// The handful of GL entry points used for readout.
pub(crate) struct GlReadout {
    read_pixels: ReadPixels,
    bind_framebuffer: BindFramebuffer,
    read_buffer: ReadBuffer,
    pixel_storei: PixelStorei,
    get_error: GetError,
}

macro_rules! load {
    ($name:literal, $ty:ty) => {{
        let p = proc_address($name);
        if p.is_null() {
            return Err(RenderError::Headless(format!(
                "GL entry point {:?} missing",
                $name
            )));
        }
        // SAFETY: a non-null address returned for this name is that GL function, whose C
        // signature is the one `$ty` spells out (OpenGL 3.0 core).
        unsafe { std::mem::transmute::<*mut c_void, $ty>(p) }
    }};
}

impl GlReadout {
    /// Resolves the entry points (the context need not be current for EGL 1.5).
    pub(crate) fn load() -> Result<Self, RenderError> {
        Ok(Self {
            read_pixels: load!(c"glReadPixels", ReadPixels),
            bind_framebuffer: load!(c"glBindFramebuffer", BindFramebuffer),
            read_buffer: load!(c"glReadBuffer", ReadBuffer),
            pixel_storei: load!(c"glPixelStorei", PixelStorei),
            get_error: load!(c"glGetError", GetError),
        })
    }

    /// Reads `w`×`h` pixels at the origin of framebuffer `fbo` as BGRA bytes and packed
    /// depth24/stencil8 words (rows bottom-up, as GL has them).
    ///
    /// # Safety
    /// The GL context these entry points belong to must be current on this thread, `fbo`
    /// must be a complete framebuffer with colour attachment 0 and a depth-stencil
    /// attachment, at least `w`×`h`.
    pub(crate) unsafe fn read(
        &self,
        fbo: u32,
        w: usize,
        h: usize,
        bgra: &mut [u8],
        depth_stencil: &mut [u32],
    ) -> Result<(), RenderError> {
        if bgra.len() < w * h * 4 || depth_stencil.len() < w * h {
            return Err(RenderError::Gl("readout buffers too small".into()));
        }
        // SAFETY: the caller guarantees a current context and a suitable fbo; the buffers
        // hold at least w×h pixels of 4 bytes each, which is exactly what is written with
        // pack alignment 4.
        unsafe {
            while (self.get_error)() != 0 {}
            (self.bind_framebuffer)(GL_READ_FRAMEBUFFER, fbo);
            (self.read_buffer)(GL_COLOR_ATTACHMENT0);
            (self.pixel_storei)(GL_PACK_ALIGNMENT, 4);
            let (wi, hi) = (w as GLsizei, h as GLsizei);
            (self.read_pixels)(
                0,
                0,
                wi,
                hi,
                GL_BGRA,
                GL_UNSIGNED_BYTE,
                bgra.as_mut_ptr().cast(),
            );
            (self.read_pixels)(
                0,
                0,
                wi,
                hi,
                GL_DEPTH_STENCIL,
                GL_UNSIGNED_INT_24_8,
                depth_stencil.as_mut_ptr().cast(),
            );
            let e = (self.get_error)();
            if e != 0 {
                return Err(RenderError::Gl(format!("glReadPixels: GL error 0x{e:04x}")));
            }
        }
        Ok(())
    }
}
