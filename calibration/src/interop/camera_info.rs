//! One camera's intrinsics as ROS `camera_info` YAML, in the layout ROS's
//! `camera_calibration_parsers` writes and reads (`camera_info_manager` loads it for a camera
//! driver, which then publishes `sensor_msgs/CameraInfo`):
//!
//! ```text
//! image_width: 1280
//! image_height: 800
//! camera_name: "cam00"
//! camera_matrix:
//!   rows: 3
//!   cols: 3
//!   data: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
//! distortion_model: plumb_bob
//! distortion_coefficients:
//!   rows: 1
//!   cols: 5
//!   data: [k1, k2, p1, p2, k3]
//! rectification_matrix:
//!   rows: 3
//!   cols: 3
//!   data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
//! projection_matrix:
//!   rows: 3
//!   cols: 4
//!   data: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
//! ```
//!
//! Matrices are row-major. Our cameras are monocular with OpenCV's five coefficients, so the
//! model is always `plumb_bob`, the rectification the identity and the projection [K | 0]
//! (`image_proc`'s rectified image keeps the camera matrix). The pose is not part of
//! `camera_info`: it is in the OpenCV file and in `calibration.toml`.
//!
//! Written by a small serializer of our own rather than a YAML crate (the tree has none, and the
//! file is eight fixed keys): every number of a matrix is written with a decimal point and a
//! signed exponent (`1.0e-7`), the form YAML 1.1 readers such as PyYAML take as a float.

use std::fmt::Write as _;
use std::path::Path;

use super::file_storage::check_finite;
use crate::CalibrationError;
use crate::camera::Camera;

/// The camera's `camera_info` YAML. Refuses non-finite values, naming the camera.
pub fn to_yaml(camera: &Camera) -> Result<String, CalibrationError> {
    check_finite(camera, None)?;
    let k = &camera.intrinsics;
    let matrix = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
    let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let projection = [
        k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
    ];
    let mut out = String::new();
    // Writing to a String cannot fail.
    let _ = writeln!(out, "image_width: {}", k.width);
    let _ = writeln!(out, "image_height: {}", k.height);
    let _ = writeln!(out, "camera_name: {}", quoted(&camera.name));
    block(&mut out, "camera_matrix", 3, 3, &matrix);
    let _ = writeln!(out, "distortion_model: plumb_bob");
    block(
        &mut out,
        "distortion_coefficients",
        1,
        5,
        &k.distortion.to_array(),
    );
    block(&mut out, "rectification_matrix", 3, 3, &identity);
    block(&mut out, "projection_matrix", 3, 4, &projection);
    Ok(out)
}

/// Writes the camera's `camera_info` YAML to `path` (see [`to_yaml`]).
pub fn write(path: &Path, camera: &Camera) -> Result<(), CalibrationError> {
    let text = to_yaml(camera)?;
    std::fs::write(path, text).map_err(|source| CalibrationError::Io {
        path: path.to_owned(),
        source,
    })
}

fn block(out: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]) {
    let numbers: Vec<String> = data.iter().map(|v| float(*v)).collect();
    let _ = writeln!(out, "{key}:");
    let _ = writeln!(out, "  rows: {rows}");
    let _ = writeln!(out, "  cols: {cols}");
    let _ = writeln!(out, "  data: [{}]", numbers.join(", "));
}

/// A finite float in its shortest round-trip form, with a decimal point and, where there is an
/// exponent, a signed one: `900.0`, `-0.12`, `1.0e-7`, `1.5e+16`.
fn float(v: f64) -> String {
    let text = format!("{v:?}");
    let (mantissa, exponent) = match text.split_once('e') {
        Some((m, e)) => (m.to_owned(), Some(e.to_owned())),
        None => (text, None),
    };
    let mantissa = if mantissa.contains('.') {
        mantissa
    } else {
        format!("{mantissa}.0")
    };
    match exponent {
        Some(e) if e.starts_with('-') => format!("{mantissa}e{e}"),
        Some(e) => format!("{mantissa}e+{e}"),
        None => mantissa,
    }
}

/// A YAML double-quoted scalar.
fn quoted(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 2);
    out.push('"');
    for c in text.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04x}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Vector3};

    use super::*;
    use crate::camera::{Distortion, Intrinsics};

    fn camera() -> Camera {
        let mut k = Intrinsics::ideal(640, 480, 500.5);
        k.distortion = Distortion {
            k1: -0.25,
            k2: 0.07,
            p1: 1e-7,
            p2: 0.0,
            k3: 0.0,
        };
        Camera {
            name: "cam \"07\"".into(),
            intrinsics: k,
            t_cam_world: Isometry3::new(Vector3::new(0.1, 0.2, 0.3), Vector3::zeros()),
        }
    }

    #[test]
    fn floats_always_read_as_floats() {
        assert_eq!(float(0.0), "0.0");
        assert_eq!(float(900.0), "900.0");
        assert_eq!(float(-0.12), "-0.12");
        assert_eq!(float(1e-7), "1.0e-7");
        assert_eq!(float(-2.5e-12), "-2.5e-12");
        assert_eq!(float(1.5e16), "1.5e+16");
        for v in [0.1, 1.0 / 3.0, 1e-300, 6.02e23, -319.5] {
            assert_eq!(float(v).parse::<f64>().ok(), Some(v), "{v}");
        }
    }

    #[test]
    fn the_layout_is_camera_calibration_parsers() -> Result<(), CalibrationError> {
        let text = to_yaml(&camera())?;
        let expected = "image_width: 640\n\
image_height: 480\n\
camera_name: \"cam \\\"07\\\"\"\n\
camera_matrix:\n  rows: 3\n  cols: 3\n  data: [500.5, 0.0, 319.5, 0.0, 500.5, 239.5, 0.0, 0.0, 1.0]\n\
distortion_model: plumb_bob\n\
distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.25, 0.07, 1.0e-7, 0.0, 0.0]\n\
rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n\
projection_matrix:\n  rows: 3\n  cols: 4\n  data: [500.5, 0.0, 319.5, 0.0, 0.0, 500.5, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]\n";
        assert_eq!(text, expected);
        Ok(())
    }

    #[test]
    fn non_finite_intrinsics_are_refused() {
        let mut cam = camera();
        cam.intrinsics.cy = f64::INFINITY;
        let e = to_yaml(&cam)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("cy is inf"), "{e}");
    }
}
