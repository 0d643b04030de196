//! What can go wrong with a camera.

use thiserror::Error;

/// A camera driver's error.
#[derive(Debug, Error)]
pub enum CameraError {
    /// Intel's library is not installed where doggy-rt looks.
    #[error("librealsense2 not found (tried {tried}): install Intel's RealSense SDK — `./scripts/setup.sh` puts the pyrealsense2 wheel, which ships it, in /var/cache/doggy-rt/venv-realsense — or set DOGGY_REALSENSE_LIB to the library")]
    LibraryNotFound {
        /// The paths tried, comma-separated.
        tried: String,
    },
    /// The library lacks a function this driver needs (an SDK older than 2.50).
    #[error("{path} has no {symbol}: librealsense2 2.50 or newer is needed")]
    MissingSymbol {
        /// The library loaded.
        path: String,
        /// The function looked for.
        symbol: String,
    },
    /// No device attached.
    #[error("no RealSense device found (librealsense2 sees none): is the camera plugged into a USB 3 port, and do its udev rules let this user open it?")]
    NoDevice,
    /// A call into the SDK failed.
    #[error("librealsense2: {function}: {message}")]
    Sdk {
        /// The SDK function that failed.
        function: String,
        /// Its message.
        message: String,
    },
    /// A stream the contract cannot carry, or a recording without the streams needed.
    #[error("{0}")]
    Unsupported(String),
    /// A bad value in the configuration.
    #[error("[realsense] {0}")]
    Config(String),
    /// A bad value in `[v4l2]`.
    #[error("[v4l2] {0}")]
    V4l2Config(String),
    /// The V4L2 device named does not exist.
    #[error("no V4L2 device {}: is the camera plugged in (`ls /dev/video*`)?", .0.display())]
    NoV4l2Device(std::path::PathBuf),
}
