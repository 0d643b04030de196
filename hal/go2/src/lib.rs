//! The Unitree Go2 backend: unitree_sdk2's low-level protocol over CycloneDDS.
//!
//! - [`wire`]: `LowCmd_`, `LowState_`, ... as C in-memory images with the SDK's CRC;
//!   [`wire::LowState::decode`] / [`wire::LowCmd::decode`] check length and CRC of raw bytes.
//! - [`remote`]: the remote controller's keys and sticks.
//! - [`joints`]: contract joint order (FL, FR, RL, RR) ↔ SDK motor order (FR, FL, RR, RL).
//! - [`dds`]: Cyclone 0.10 through FFI (participant on a domain and interface, typed
//!   readers and writers).
//! - [`deploy`]: the deployment state machine (zero torque → stand-up → hold → policy →
//!   damping), pure and driven by keys, CLI requests and faults.
//! - [`rpc`]: unitree_sdk2's request/response calls (`rt/api/<service>/request|response`).
//! - [`motion_switcher`]: release the robot's own controller (sport mode) before a live run,
//!   and the robot's side of that service for the emulator.
//! - [`hal`]: [`Go2Hal`], the `doggy_hal::RobotHal` of a real (or emulated) Go2.
//!
//! ```
//! use doggy_go2::wire::{LowCmd, crc32_mpeg2};
//! assert_eq!(crc32_mpeg2(b"123456789"), 0x0376_E6E7);
//! let mut cmd = LowCmd::new(); // head 0xFE 0xEF, level_flag 0xFF, motors stopped
//! cmd.motor_cmd[0].kp = 20.0;
//! cmd.seal();
//! assert!(LowCmd::decode(cmd.as_bytes()).is_ok());
//! let mut bad = cmd.as_bytes().to_vec();
//! bad[40] ^= 1;
//! assert!(LowCmd::decode(&bad).is_err());
//! ```

pub mod dds;
pub mod deploy;
pub mod hal;
pub mod joints;
pub mod motion_switcher;
pub mod remote;
pub mod rpc;
pub mod wire;

pub use hal::{ActuationMode, Go2Config, Go2Error, Go2Hal, Go2Stats, RemoteCommand, STATS_SUMMARY};
