#![doc = include_str!("../README.md")]

pub mod aniposelib;
mod apriltag_image;
pub mod board;
pub mod camera;
pub mod images;
pub mod interop;
pub mod intrinsics;
pub mod lie;
pub mod markers;
pub mod multicam;
pub mod pnp;
pub mod registration;
pub mod render;
pub mod report;
pub mod roi;
pub mod synthetic;
pub mod tracking;
pub mod views;
pub mod workflow;

use std::path::PathBuf;

/// Errors of the calibration crate, naming the camera, file or value at fault.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("the point {point:?} is not in front of the camera")]
    BehindCamera { point: [f64; 3] },
    #[error("the pixel {pixel:?} cannot be undistorted (the distortion does not invert there)")]
    Undistortion { pixel: [f64; 2] },
    #[error("board {what}: {detail}")]
    Board { what: String, detail: String },
    #[error("registration: {detail}")]
    Registration { detail: String },
    /// Pose pairs that cannot determine a registration, refused before solving.
    #[error("registration refused: {0}")]
    Degenerate(registration::Degenerate),
    #[error("{what}: {detail}")]
    Calibration { what: String, detail: String },
    #[error("{what}: {detail}")]
    Vision { what: String, detail: String },
    #[error("{what}: {detail}")]
    Toml { what: String, detail: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// A text file's contents; the error names the file.
pub(crate) fn read_text(path: &std::path::Path) -> Result<String, CalibrationError> {
    std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
        path: path.to_owned(),
        source,
    })
}
