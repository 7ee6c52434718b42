//! One camera as OpenCV FileStorage YAML, written and read by OpenCV's own `cv::FileStorage`.
//!
//! The keys are those of OpenCV's calibration samples (`calibration.cpp`,
//! `camera_calibration.cpp`): `image_width`, `image_height`, `camera_matrix` (3 × 3),
//! `distortion_coefficients` (5 × 1: k1, k2, p1, p2, k3) and `avg_reprojection_error`; besides
//! them `camera_name`, and the camera's pose in the world frame as `rvec` (3 × 1 Rodrigues),
//! `tvec` (3 × 1, metres) and `R` (3 × 3), world → camera: x_cam = R x_world + tvec, the
//! arguments `cv::projectPoints` takes. A camera calibrated alone has no pose keys.
//!
//! ```text
//! %YAML:1.0
//! ---
//! # OpenCV calibration of one camera, written by the rig (calibration::interop).
//! # rvec, tvec, R: world -> camera (x_cam = R x_world + tvec), as cv::projectPoints takes them.
//! image_width: 1280
//! image_height: 800
//! camera_name: cam03
//! camera_matrix: !!opencv-matrix
//!    rows: 3
//!    cols: 3
//!    dt: d
//!    data: [ 9.0125000000000000e+02, 0., 643., 0., 9.0125000000000000e+02,
//!        3.9950000000000000e+02, 0., 0., 1. ]
//! distortion_coefficients: !!opencv-matrix
//!    rows: 5
//!    cols: 1
//!    dt: d
//!    data: [ -1.2000000000000000e-01, 3.1000000000000000e-02, ...
//! avg_reprojection_error: 2.3449999999999999e-01
//! rvec: !!opencv-matrix
//!    rows: 3
//!    cols: 1
//!    ...
//! ```
//!
//! Doubles are written with 17 significant digits, so a file reads back bit for bit.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{CV_64F, FileStorage, FileStorage_Mode, Mat};
use opencv::prelude::*;

use crate::CalibrationError;
use crate::camera::{Camera, Distortion, Intrinsics};
use crate::markers::cv_error;

/// The camera as FileStorage YAML text; `rms_px` becomes `avg_reprojection_error`, and the pose
/// is written when `with_pose` is set. Refuses non-finite values, naming the camera.
pub fn to_string(
    camera: &Camera,
    rms_px: Option<f64>,
    with_pose: bool,
) -> Result<String, CalibrationError> {
    check_finite(camera, rms_px)?;
    let what = format!("camera {}: FileStorage", camera.name);
    let cv = cv_error(&what);
    let k = &camera.intrinsics;
    let flags = FileStorage_Mode::WRITE as i32
        | FileStorage_Mode::MEMORY as i32
        | FileStorage_Mode::FORMAT_YAML as i32;
    let mut fs = FileStorage::new(".yml", flags, "").map_err(&cv)?;
    fs.write_comment(
        "OpenCV calibration of one camera, written by the rig (calibration::interop).",
        false,
    )
    .map_err(&cv)?;
    if with_pose {
        fs.write_comment(
            "rvec, tvec, R: world -> camera (x_cam = R x_world + tvec), as cv::projectPoints takes them.",
            false,
        )
        .map_err(&cv)?;
    }
    fs.write_i32("image_width", to_i32(k.width, camera)?)
        .map_err(&cv)?;
    fs.write_i32("image_height", to_i32(k.height, camera)?)
        .map_err(&cv)?;
    fs.write_str("camera_name", &camera.name).map_err(&cv)?;
    let matrix = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
        .map_err(&cv)?;
    fs.write_mat("camera_matrix", &matrix).map_err(&cv)?;
    let d = k.distortion.to_array().map(|v| [v]);
    let dist = Mat::from_slice_2d(&d).map_err(&cv)?;
    fs.write_mat("distortion_coefficients", &dist)
        .map_err(&cv)?;
    if let Some(rms) = rms_px {
        fs.write_f64("avg_reprojection_error", rms).map_err(&cv)?;
    }
    if with_pose {
        let r = camera.t_cam_world.rotation.scaled_axis();
        let t = camera.t_cam_world.translation.vector;
        let rvec = Mat::from_slice_2d(&[[r.x], [r.y], [r.z]]).map_err(&cv)?;
        let tvec = Mat::from_slice_2d(&[[t.x], [t.y], [t.z]]).map_err(&cv)?;
        let rmat = Mat::from_slice_2d(&rotation_rows(&camera.t_cam_world)).map_err(&cv)?;
        fs.write_mat("rvec", &rvec).map_err(&cv)?;
        fs.write_mat("tvec", &tvec).map_err(&cv)?;
        fs.write_mat("R", &rmat).map_err(&cv)?;
    }
    fs.release_and_get_string().map_err(&cv)
}

/// Writes the camera's FileStorage YAML to `path` (see [`to_string`]).
pub fn write(
    path: &Path,
    camera: &Camera,
    rms_px: Option<f64>,
    with_pose: bool,
) -> Result<(), CalibrationError> {
    let text = to_string(camera, rms_px, with_pose)?;
    std::fs::write(path, text).map_err(|source| CalibrationError::Io {
        path: path.to_owned(),
        source,
    })
}

/// What a FileStorage calibration file holds.
#[derive(Debug, Clone, PartialEq)]
pub struct FileStorageCamera {
    /// The camera; its name is `camera_name`, or `fallback_name` of [`from_string`]; its pose
    /// the identity when the file has none.
    pub camera: Camera,
    /// Whether the file had `rvec` and `tvec`.
    pub has_pose: bool,
    /// `avg_reprojection_error`, px.
    pub rms_px: Option<f64>,
}

/// Reads a camera from FileStorage YAML text (ours or OpenCV's samples'); `what` names the
/// source in errors. Refuses a skewed camera matrix, distortion models other than OpenCV's five
/// coefficients (more are accepted when the extra ones are zero) and non-finite values.
pub fn from_string(
    text: &str,
    what: &str,
    fallback_name: &str,
) -> Result<FileStorageCamera, CalibrationError> {
    let cv = cv_error(what);
    let bad = |detail: String| CalibrationError::Calibration {
        what: what.to_owned(),
        detail,
    };
    let flags = FileStorage_Mode::READ as i32
        | FileStorage_Mode::MEMORY as i32
        | FileStorage_Mode::FORMAT_YAML as i32;
    let fs = FileStorage::new(text, flags, "").map_err(&cv)?;
    if !fs.is_opened().map_err(&cv)? {
        return Err(bad("not a FileStorage YAML file".into()));
    }
    let size = |key: &str| -> Result<u32, CalibrationError> {
        let node = fs.get(key).map_err(&cv)?;
        let value = node.real().map_err(&cv)?;
        let valid = node.is_int().map_err(&cv)? && value >= 1.0 && value <= f64::from(u16::MAX);
        if !valid {
            return Err(bad(format!(
                "{key} must be a positive integer, found {value}"
            )));
        }
        Ok(value as u32)
    };
    let (width, height) = (size("image_width")?, size("image_height")?);
    let name_node = fs.get("camera_name").map_err(&cv)?;
    let name = if name_node.is_string().map_err(&cv)? {
        name_node.string().map_err(&cv)?
    } else {
        fallback_name.to_owned()
    };
    let k = matrix(&fs, "camera_matrix", (3, 3), what)?
        .ok_or_else(|| bad("no camera_matrix".into()))?;
    let off_diagonal = [k[1], k[3], k[6], k[7]];
    if off_diagonal.iter().any(|v| *v != 0.0) || k[8] != 1.0 {
        return Err(bad(format!(
            "camera_matrix {k:?} is not [fx 0 cx; 0 fy cy; 0 0 1] (a skewed camera cannot be represented)"
        )));
    }
    let distortion = distortion(&fs, what)?;
    let intrinsics = Intrinsics {
        width,
        height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        distortion,
    };
    let rvec = matrix(&fs, "rvec", (3, 1), what)?;
    let tvec = matrix(&fs, "tvec", (3, 1), what)?;
    let (t_cam_world, has_pose) = match (rvec, tvec) {
        (Some(r), Some(t)) => (
            Isometry3::from_parts(
                Translation3::new(t[0], t[1], t[2]),
                UnitQuaternion::from_scaled_axis(Vector3::new(r[0], r[1], r[2])),
            ),
            true,
        ),
        (None, None) => (Isometry3::identity(), false),
        _ => return Err(bad("rvec and tvec must come together".into())),
    };
    let rms_node = fs.get("avg_reprojection_error").map_err(&cv)?;
    let rms_px = if rms_node.is_real().map_err(&cv)? || rms_node.is_int().map_err(&cv)? {
        Some(rms_node.real().map_err(&cv)?)
    } else {
        None
    };
    let camera = Camera {
        name,
        intrinsics,
        t_cam_world,
    };
    check_finite(&camera, rms_px)?;
    if !(intrinsics.fx > 0.0 && intrinsics.fy > 0.0) {
        return Err(bad(format!(
            "the focal lengths ({}, {}) must be positive",
            intrinsics.fx, intrinsics.fy
        )));
    }
    Ok(FileStorageCamera {
        camera,
        has_pose,
        rms_px,
    })
}

/// Reads a FileStorage YAML file (see [`from_string`]); a camera without `camera_name` is named
/// after the file.
pub fn read(path: &Path) -> Result<FileStorageCamera, CalibrationError> {
    let text = crate::read_text(path)?;
    let stem = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    from_string(&text, &path.display().to_string(), &stem)
}

/// `distortion_coefficients`: OpenCV's k1, k2, p1, p2, k3 (4 or 5 of them, or more when the
/// ones past k3 are zero).
fn distortion(fs: &FileStorage, what: &str) -> Result<Distortion, CalibrationError> {
    let cv = cv_error(what);
    let d = fs
        .get("distortion_coefficients")
        .map_err(&cv)?
        .mat()
        .map_err(&cv)?;
    let d = values(&d, what)?;
    let mut five = [0.0; 5];
    for (slot, v) in five.iter_mut().zip(&d) {
        *slot = *v;
    }
    if !matches!(d.len(), 4 | 5 | 8 | 12 | 14) || d.iter().skip(5).any(|v| *v != 0.0) {
        return Err(CalibrationError::Calibration {
            what: what.to_owned(),
            detail: format!(
                "distortion_coefficients {d:?}: only OpenCV's k1, k2, p1, p2, k3 model is supported"
            ),
        });
    }
    Ok(Distortion::from_array(five))
}

/// The matrix under `key` with the given shape (rows, cols), row-major, or None when absent;
/// a vector's orientation (3 × 1 or 1 × 3) does not matter.
fn matrix(
    fs: &FileStorage,
    key: &str,
    shape: (i32, i32),
    what: &str,
) -> Result<Option<Vec<f64>>, CalibrationError> {
    let cv = cv_error(what);
    let node = fs.get(key).map_err(&cv)?;
    if node.empty().map_err(&cv)? || node.is_none().map_err(&cv)? {
        return Ok(None);
    }
    let m = node.mat().map_err(&cv)?;
    let (rows, cols) = (m.rows(), m.cols());
    let fits = (rows, cols) == shape || (shape.1 == 1 && (rows, cols) == (shape.1, shape.0));
    if !fits {
        return Err(CalibrationError::Calibration {
            what: what.to_owned(),
            detail: format!(
                "{key} is {rows} × {cols}, expected {} × {}",
                shape.0, shape.1
            ),
        });
    }
    values(&m, what).map(Some)
}

/// A one-channel matrix's entries as f64, row-major.
fn values(m: &Mat, what: &str) -> Result<Vec<f64>, CalibrationError> {
    let cv = cv_error(what);
    let mut d = Mat::default();
    m.convert_to(&mut d, CV_64F, 1.0, 0.0).map_err(&cv)?;
    let mut out = Vec::with_capacity(d.total());
    for r in 0..d.rows() {
        for c in 0..d.cols() {
            out.push(*d.at_2d::<f64>(r, c).map_err(&cv)?);
        }
    }
    Ok(out)
}

fn to_i32(v: u32, camera: &Camera) -> Result<i32, CalibrationError> {
    i32::try_from(v).map_err(|_| CalibrationError::Calibration {
        what: format!("camera {}", camera.name),
        detail: format!("image size {v} does not fit OpenCV's int"),
    })
}

/// Refuses a camera with a non-finite intrinsic, pose value or RMS.
pub(crate) fn check_finite(camera: &Camera, rms_px: Option<f64>) -> Result<(), CalibrationError> {
    let k = &camera.intrinsics;
    let t = camera.t_cam_world.translation.vector;
    let q = camera.t_cam_world.rotation.quaternion();
    let named = [
        ("fx", k.fx),
        ("fy", k.fy),
        ("cx", k.cx),
        ("cy", k.cy),
        ("k1", k.distortion.k1),
        ("k2", k.distortion.k2),
        ("p1", k.distortion.p1),
        ("p2", k.distortion.p2),
        ("k3", k.distortion.k3),
        ("tx", t.x),
        ("ty", t.y),
        ("tz", t.z),
        ("qx", q.i),
        ("qy", q.j),
        ("qz", q.k),
        ("qw", q.w),
        ("reprojection RMS", rms_px.unwrap_or(0.0)),
    ];
    match named.iter().find(|(_, v)| !v.is_finite()) {
        Some((name, v)) => Err(CalibrationError::Calibration {
            what: format!("camera {}", camera.name),
            detail: format!("{name} is {v}: a calibration file takes finite values only"),
        }),
        None => Ok(()),
    }
}

/// The rotation matrix of a pose, row-major.
fn rotation_rows(t_cam_world: &Isometry3<f64>) -> [[f64; 3]; 3] {
    let m: Matrix3<f64> = Rotation3::from(t_cam_world.rotation).into_inner();
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Camera {
        let mut k = Intrinsics::ideal(1280, 800, 901.25);
        k.cx += 3.5;
        k.distortion = Distortion {
            k1: -0.12,
            k2: 0.031,
            p1: 0.0004,
            p2: -0.0002,
            k3: 1e-7,
        };
        Camera {
            name: "cam03".into(),
            intrinsics: k,
            t_cam_world: Isometry3::new(Vector3::new(0.4, -1.2, 2.1), Vector3::new(2.0, -0.3, 0.7)),
        }
    }

    #[test]
    fn a_camera_survives_opencv_s_writer_and_reader_exactly() -> Result<(), CalibrationError> {
        let cam = camera();
        let text = to_string(&cam, Some(0.2345), true)?;
        println!("{text}");
        assert!(text.starts_with("%YAML:1.0"), "{text}");
        for key in [
            "image_width: 1280",
            "image_height: 800",
            "camera_name: cam03",
            "camera_matrix: !!opencv-matrix",
            "distortion_coefficients: !!opencv-matrix",
            "avg_reprojection_error:",
            "rvec: !!opencv-matrix",
            "tvec: !!opencv-matrix",
            "R: !!opencv-matrix",
        ] {
            assert!(text.contains(key), "{key} missing:\n{text}");
        }
        let back = from_string(&text, "test", "x")?;
        assert!(back.has_pose);
        assert_eq!(back.rms_px, Some(0.2345));
        assert_eq!(back.camera.name, "cam03");
        assert_eq!(back.camera.intrinsics, cam.intrinsics);
        let (a, b) = (back.camera.t_cam_world, cam.t_cam_world);
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-15);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
        Ok(())
    }

    #[test]
    fn a_camera_calibrated_alone_has_no_pose() -> Result<(), CalibrationError> {
        let text = to_string(&camera(), None, false)?;
        assert!(!text.contains("rvec") && !text.contains("avg_reprojection_error"));
        let back = from_string(&text, "test", "x")?;
        assert!(!back.has_pose && back.rms_px.is_none());
        assert_eq!(back.camera.t_cam_world, Isometry3::identity());
        Ok(())
    }

    #[test]
    fn non_finite_values_are_refused_naming_the_value() {
        let mut cam = camera();
        cam.intrinsics.distortion.k2 = f64::NAN;
        let e = to_string(&cam, None, true)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("cam03") && e.contains("k2 is NaN"), "{e}");
        let e = to_string(&camera(), Some(f64::INFINITY), true)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("reprojection RMS"), "{e}");
    }

    /// A file as OpenCV's `calibration.cpp` sample writes it (8 coefficients, floats, no name).
    #[test]
    fn a_file_of_opencv_s_sample_reads() -> Result<(), CalibrationError> {
        let text = "%YAML:1.0\n---\ncalibration_time: \"Tue 22 Dec 2026\"\nimage_width: 640\nimage_height: 480\nflags: 0\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: f\n   data: [ 500., 0., 319.5, 0., 501., 239.5, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 8\n   dt: d\n   data: [ -0.1, 0.01, 0., 0., 0.001, 0., 0., 0. ]\navg_reprojection_error: 0.25\n";
        let back = from_string(text, "sample.yml", "sample")?;
        assert_eq!(back.camera.name, "sample");
        assert_eq!(back.camera.intrinsics.width, 640);
        assert_eq!(back.camera.intrinsics.fy, 501.0);
        assert_eq!(back.camera.intrinsics.distortion.k3, 0.001);
        let rational = text.replace("0.001, 0., 0., 0.", "0.001, 0.2, 0., 0.");
        let e = from_string(&rational, "sample.yml", "sample")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("sample.yml") && e.contains("distortion"), "{e}");
        let skewed = text.replace("[ 500., 0., 319.5", "[ 500., 2., 319.5");
        assert!(from_string(&skewed, "sample.yml", "sample").is_err());
        Ok(())
    }
}
