//! Generates the C types and topic descriptors from `idl/unitree_go.idl` with Cyclone's
//! `idlc` (Debian's `cyclonedds-tools`), compiles them with the small C shim, and links
//! Debian's `libddsc` (CycloneDDS 0.10.2, `cyclonedds-dev`).

use std::path::PathBuf;
use std::process::Command;

fn main() {
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"));
    let idl = "idl/unitree_go.idl";
    println!("cargo:rerun-if-changed={idl}");
    println!("cargo:rerun-if-changed=src/shim.c");
    let idlc = std::env::var("IDLC").unwrap_or_else(|_| "idlc".into());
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
    cc::Build::new()
        .file(out.join("unitree_go.c"))
        .file("src/shim.c")
        .include(&out)
        .include("/usr/include")
        .warnings(false)
        .compile("doggy_go2_types");
    println!("cargo:rustc-link-lib=ddsc");
}
