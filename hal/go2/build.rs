//! Generates the C types and topic descriptors from `idl/unitree_go.idl` (low-level messages)
//! and `idl/unitree_api.idl` (request/response of the SDK's RPC) with Cyclone's `idlc`
//! (Debian's `cyclonedds-tools`; a host tool, also when cross-compiling), compiles them with
//! the small C shim, and links Debian's `libddsc` (CycloneDDS 0.10.2, `cyclonedds-dev`).

use std::path::PathBuf;
use std::process::Command;

fn main() {
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"));
    println!("cargo:rerun-if-changed=src/shim.c");
    println!("cargo:rerun-if-env-changed=IDLC");
    let idlc = std::env::var("IDLC").unwrap_or_else(|_| "idlc".into());
    for idl in ["idl/unitree_go.idl", "idl/unitree_api.idl"] {
        println!("cargo:rerun-if-changed={idl}");
        let status = Command::new(&idlc)
            // No type information in the descriptors: endpoints match by type name, and a
            // newer peer's XTypes type objects never reach 0.10.2's type resolver, which
            // crashed (SIGSEGV) on those of Cyclone 11 (PyPI's binding) in the interop test.
            .arg("-t")
            .arg("-o")
            .arg(&out)
            .arg(idl)
            .status()
            .unwrap_or_else(|e| {
                panic!("cannot run `{idlc}` ({e}): install cyclonedds-tools (scripts/setup.sh)")
            });
        assert!(status.success(), "`{idlc} {idl}` failed");
    }
    // Debian's multiarch headers: the target's own (`dds/features.h`) before the shared ones,
    // so a cross build (scripts/cross-aarch64.sh) compiles against the target's Cyclone.
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    cc::Build::new()
        .file(out.join("unitree_go.c"))
        .file(out.join("unitree_api.c"))
        .file("src/shim.c")
        .include(&out)
        .include(format!("/usr/include/{arch}-linux-gnu"))
        .include("/usr/include")
        .warnings(false)
        .compile("doggy_go2_types");
    println!("cargo:rustc-link-lib=ddsc");
}
