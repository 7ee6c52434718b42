//! Calibration files for other tools, and OpenCV's own solver for the registration.
//!
//! [`write_beside`] writes, next to a `calibration.toml` (aniposelib's layout, see
//! [`crate::aniposelib`]), one file per camera for OpenCV and one for ROS:
//!
//! ```text
//! calibration.toml
//! opencv/cam00.yml   OpenCV FileStorage YAML (cv::FileStorage, cv2.FileStorage)
//! ros/cam00.yaml     ROS camera_info YAML (camera_calibration_parsers, camera_info_manager)
//! ```
//!
//! - [`file_storage`]: written and read through OpenCV's own `cv::FileStorage`, with the key names
//!   of OpenCV's calibration samples (`camera_matrix`, `distortion_coefficients`, `image_width`,
//!   `image_height`, `avg_reprojection_error`) and the camera's pose as `rvec`, `tvec` and `R`
//!   (world → camera, as `cv::projectPoints` takes them).
//! - [`camera_info`]: the layout of ROS's `camera_calibration_parsers` (`image_width`,
//!   `image_height`, `camera_name`, `camera_matrix`, `distortion_model`,
//!   `distortion_coefficients`, `rectification_matrix`, `projection_matrix`), intrinsics only.
//! - [`hand_eye`]: AX = YB through OpenCV's `calibrateRobotWorldHandEye`, the cross-check of
//!   [`crate::registration`].

pub mod camera_info;
pub mod file_storage;
pub mod hand_eye;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use crate::CalibrationError;
use crate::camera::Camera;

/// One camera to export.
#[derive(Debug, Clone, Copy)]
pub struct CameraExport<'a> {
    pub camera: &'a Camera,
    /// This camera's reprojection RMS, px (written as `avg_reprojection_error`).
    pub rms_px: Option<f64>,
    /// Whether the camera's pose is a result: false for one camera calibrated alone, whose
    /// world frame is the camera itself (no `rvec`, `tvec`, `R` then).
    pub with_pose: bool,
}

/// The file name (without extension) of a camera: its name, with every character that is not
/// an ASCII letter, digit, `-`, `_` or `.` replaced by `_`.
pub fn file_stem(name: &str) -> Result<String, CalibrationError> {
    let stem: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if stem.is_empty() || stem.chars().all(|c| c == '.') {
        return Err(CalibrationError::Calibration {
            what: format!("camera {name:?}"),
            detail: "its name cannot name a file".into(),
        });
    }
    Ok(stem)
}

/// Writes `opencv/NAME.yml` and `ros/NAME.yaml` for every camera in the folder of
/// `calibration_file`, creating both folders; returns the paths written, OpenCV's first.
pub fn write_beside(
    calibration_file: &Path,
    cameras: &[CameraExport<'_>],
) -> Result<Vec<PathBuf>, CalibrationError> {
    let folder = calibration_file
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    let mut stems = BTreeSet::new();
    let mut named = Vec::with_capacity(cameras.len());
    for export in cameras {
        let stem = file_stem(&export.camera.name)?;
        if !stems.insert(stem.clone()) {
            return Err(CalibrationError::Calibration {
                what: format!("camera {:?}", export.camera.name),
                detail: format!("another camera's files are also named {stem}"),
            });
        }
        named.push((stem, export));
    }
    let opencv = folder.join("opencv");
    let ros = folder.join("ros");
    for dir in [&opencv, &ros] {
        std::fs::create_dir_all(dir).map_err(|source| CalibrationError::Io {
            path: dir.clone(),
            source,
        })?;
    }
    let mut written = Vec::with_capacity(2 * cameras.len());
    for (stem, export) in &named {
        let path = opencv.join(format!("{stem}.yml"));
        file_storage::write(&path, export.camera, export.rms_px, export.with_pose)?;
        written.push(path);
    }
    for (stem, export) in &named {
        let path = ros.join(format!("{stem}.yaml"));
        camera_info::write(&path, export.camera)?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_names_become_safe_file_names() -> Result<(), CalibrationError> {
        assert_eq!(file_stem("cam00")?, "cam00");
        assert_eq!(file_stem("left cam/2")?, "left_cam_2");
        assert!(file_stem("").is_err());
        assert!(file_stem("..").is_err());
        Ok(())
    }
}
