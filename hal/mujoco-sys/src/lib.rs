//! Raw bindings to MuJoCo 2.2.2 (`/usr/include/mujoco/mujoco.h`, Debian's `libmujoco-dev`).
//!
//! Generated once by `regenerate-bindings.sh` and committed. Nothing here is safe to call
//! casually: use the `doggy-mujoco` crate's wrapper, which keeps every `unsafe` inside it.
//!
//! ```no_run
//! // The header these bindings came from; the wrapper checks the library agrees at run time.
//! assert_eq!(mujoco_sys::mjVERSION_HEADER, 222);
//! let linked = unsafe { mujoco_sys::mj_version() };
//! assert_eq!(linked, 222);
//! ```
#![allow(
    missing_docs, // generated from mujoco.h: its comments document it
    non_upper_case_globals,
    non_camel_case_types,
    non_snake_case,
    dead_code,
    clippy::all
)]

include!("bindings.rs");
