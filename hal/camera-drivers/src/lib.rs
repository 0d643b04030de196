//! Real cameras for doggy-rt: the hardware side of the contract's `CameraFrame`, as the
//! MuJoCo renderer is the simulated side. A driver writes colour, depth aligned to colour,
//! the device's intrinsics and depth scale and its stamps (capture on the runtime clock,
//! arrival) into a frame the caller owns — a loaned shared-memory sample, so the SDK's
//! buffer is copied once, into the bus. Drivers know nothing of the bus or the schedule:
//! `doggy-rt camera` (`doggy_tools::camera`) publishes what they give.
//!
//! - [`realsense`]: an Intel RealSense (DoggyBot's D435i) or a RealSense recording, through
//!   librealsense2 loaded at run time.
//! - [`v4l2`]: any UVC colour camera (plus an optional registered depth node) through
//!   OpenCV's V4L2 backend, intrinsics from `[v4l2]`.
//! - [`clock`]: device time onto the runtime clock.
//!
//! ```no_run
//! use doggy_camera_drivers::realsense::{RealSense, RealSenseConfig};
//! use doggy_camera_drivers::Next;
//! # fn now_ns() -> u64 { 0 }
//! let mut camera = RealSense::open(&RealSenseConfig::default(), None, now_ns)?;
//! let mut frame: Box<doggy_contract::CameraFrame> = bytemuck::zeroed_box();
//! while camera.next_into(&mut frame, std::time::Duration::from_millis(500))? != Next::Ended {
//!     // publish it
//! }
//! # Ok::<(), doggy_camera_drivers::CameraError>(())
//! ```

pub mod clock;
mod error;
pub mod realsense;
pub mod v4l2;

pub use error::CameraError;

/// What one wait for a camera's next frame gave (every driver's `next_into`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// A frame was written.
    Frame,
    /// None arrived within the timeout.
    Pending,
    /// A recording has played to its end.
    Ended,
}
