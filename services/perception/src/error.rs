//! Errors of the perception crate.

/// What can go wrong in perception. Bad frames are not errors (they give "not detected");
/// these are configuration mistakes and failures inside OpenCV.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    /// A configuration value is out of range or inconsistent.
    #[error("perception config: {0}")]
    Config(String),
    /// OpenCV reported an error.
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
}
