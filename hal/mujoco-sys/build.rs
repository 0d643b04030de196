//! Links Debian's libmujoco. Bindings are committed (see `regenerate-bindings.sh`), so this
//! script never runs bindgen: a clean build of this crate takes seconds.
fn main() {
    println!("cargo:rustc-link-lib=dylib=mujoco");
    if let Ok(dir) = std::env::var("MUJOCO_LIB_DIR") {
        println!("cargo:rustc-link-search=native={dir}");
    }
    println!("cargo:rerun-if-env-changed=MUJOCO_LIB_DIR");
}
