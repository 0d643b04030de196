//! Links libEGL (libglvnd's dispatcher; Debian `libegl-dev`, with Mesa's `libegl-mesa0` as the
//! vendor). It must be loaded before `mjr_makeContext`: libmujoco's GL loader looks for an
//! already loaded EGL.
fn main() {
    println!("cargo:rustc-link-lib=dylib=EGL");
}
