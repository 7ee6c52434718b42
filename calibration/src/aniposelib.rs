//! Camera calibrations in aniposelib's `calibration.toml` layout, which anipose, Pose2Sim and
//! FreeMoCap read: one table per camera with `name`, `size = [w, h]`, `matrix` (3 × 3),
//! `distortions = [k1, k2, p1, p2, k3]`, `rotation` (Rodrigues vector of world → camera) and
//! `translation` (world → camera), plus a `[metadata]` table. Every matrix entry is written as a
//! float (`0.0`, `1.0`): aniposelib's TOML reader refuses arrays that mix integers and floats.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::CalibrationError;
use crate::camera::{Camera, Distortion, Intrinsics};

#[derive(Debug, Serialize, Deserialize)]
struct CameraTable {
    name: String,
    size: [u32; 2],
    matrix: [[f64; 3]; 3],
    distortions: [f64; 5],
    rotation: [f64; 3],
    translation: [f64; 3],
}

/// The `[metadata]` table.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Metadata {
    /// True after a bundle adjustment.
    pub adjusted: bool,
    /// Reprojection RMS, pixels.
    pub error: f64,
}

/// Writes cameras (tables `cam_0`, `cam_1`, … in order) and metadata as TOML text.
pub fn to_toml(cameras: &[Camera], metadata: &Metadata) -> Result<String, CalibrationError> {
    let mut tables: BTreeMap<String, toml::Value> = BTreeMap::new();
    for (i, cam) in cameras.iter().enumerate() {
        let k = &cam.intrinsics;
        let r = cam.t_cam_world.rotation.scaled_axis();
        let t = cam.t_cam_world.translation.vector;
        let table = CameraTable {
            name: cam.name.clone(),
            size: [k.width, k.height],
            matrix: [[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]],
            distortions: k.distortion.to_array(),
            rotation: [r.x, r.y, r.z],
            translation: [t.x, t.y, t.z],
        };
        let value = toml::Value::try_from(table).map_err(|e| CalibrationError::Toml {
            what: format!("camera {}", cam.name),
            detail: e.to_string(),
        })?;
        // Zero-padded so that the tables sort in camera order.
        tables.insert(format!("cam_{i:02}"), value);
    }
    let meta = toml::Value::try_from(metadata.clone()).map_err(|e| CalibrationError::Toml {
        what: "metadata".into(),
        detail: e.to_string(),
    })?;
    tables.insert("metadata".into(), meta);
    toml::to_string(&tables).map_err(|e| CalibrationError::Toml {
        what: "calibration".into(),
        detail: e.to_string(),
    })
}

/// Reads cameras (every table but `metadata`, in table-name order) and the metadata.
pub fn from_toml(text: &str, what: &str) -> Result<(Vec<Camera>, Metadata), CalibrationError> {
    let bad = |detail: String| CalibrationError::Toml {
        what: what.to_owned(),
        detail,
    };
    let tables: BTreeMap<String, toml::Value> =
        toml::from_str(text).map_err(|e| bad(e.to_string()))?;
    let mut cameras = Vec::new();
    let mut metadata = Metadata::default();
    for (key, value) in tables {
        if key == "metadata" {
            metadata = value
                .try_into()
                .map_err(|e: toml::de::Error| bad(format!("[metadata]: {e}")))?;
            continue;
        }
        let t: CameraTable = value
            .try_into()
            .map_err(|e: toml::de::Error| bad(format!("[{key}]: {e}")))?;
        let m = t.matrix;
        let rotation = UnitQuaternion::from_scaled_axis(Vector3::from(t.rotation));
        cameras.push(Camera {
            name: t.name,
            intrinsics: Intrinsics {
                width: t.size[0],
                height: t.size[1],
                fx: m[0][0],
                fy: m[1][1],
                cx: m[0][2],
                cy: m[1][2],
                distortion: Distortion::from_array(t.distortions),
            },
            t_cam_world: Isometry3::from_parts(
                Translation3::from(Vector3::from(t.translation)),
                rotation,
            ),
        });
    }
    Ok((cameras, metadata))
}

pub fn save(path: &Path, cameras: &[Camera], metadata: &Metadata) -> Result<(), CalibrationError> {
    let text = to_toml(cameras, metadata)?;
    std::fs::write(path, text).map_err(|source| CalibrationError::Io {
        path: path.to_owned(),
        source,
    })
}

pub fn load(path: &Path) -> Result<(Vec<Camera>, Metadata), CalibrationError> {
    let text = crate::read_text(path)?;
    from_toml(&text, &path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig() -> Vec<Camera> {
        (0..3)
            .map(|i| {
                let angle = i as f64 * 2.0;
                let t_world_cam = Isometry3::new(
                    Vector3::new(1.8 * angle.cos(), 1.8 * angle.sin(), 1.2),
                    Vector3::new(0.3, -1.2 + 0.1 * i as f64, 0.4),
                );
                Camera {
                    name: format!("cam{i}"),
                    intrinsics: Intrinsics::ideal(1280, 800, 900.0),
                    t_cam_world: t_world_cam.inverse(),
                }
            })
            .collect()
    }

    #[test]
    fn round_trip_keeps_every_camera() -> Result<(), CalibrationError> {
        let cams = rig();
        let text = to_toml(
            &cams,
            &Metadata {
                adjusted: true,
                error: 0.31,
            },
        )?;
        let (back, meta) = from_toml(&text, "test")?;
        assert_eq!(
            meta,
            Metadata {
                adjusted: true,
                error: 0.31
            }
        );
        assert_eq!(back.len(), 3);
        for (a, b) in back.iter().zip(&cams) {
            assert_eq!(a.name, b.name);
            assert_eq!(a.intrinsics, b.intrinsics);
            assert!((a.centre() - b.centre()).norm() < 1e-12);
            assert!(a.t_cam_world.rotation.angle_to(&b.t_cam_world.rotation) < 1e-12);
        }
        Ok(())
    }

    #[test]
    fn matrices_are_written_as_floats() -> Result<(), CalibrationError> {
        let text = to_toml(&rig(), &Metadata::default())?;
        assert!(
            text.contains("[cam_00]") && text.contains("[metadata]"),
            "{text}"
        );
        let matrix_line = text
            .lines()
            .find(|l| l.starts_with("matrix"))
            .unwrap_or_default();
        assert!(
            matrix_line.contains("0.0") && matrix_line.contains("1.0"),
            "{matrix_line}"
        );
        // No bare integers inside the float arrays.
        for key in ["matrix", "distortions", "rotation", "translation"] {
            let line = text
                .lines()
                .find(|l| l.starts_with(key))
                .unwrap_or_default();
            let numbers = line
                .split(['[', ']', ',', '='])
                .map(str::trim)
                .filter(|t| t.parse::<f64>().is_ok());
            for n in numbers {
                assert!(n.contains('.') || n.contains('e'), "{key}: {n} in {line}");
            }
        }
        Ok(())
    }

    #[test]
    fn bad_files_name_the_table() {
        let err = from_toml("[cam_0]\nname = \"a\"\n", "calib.toml")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains("calib.toml") && err.contains("[cam_0]"),
            "{err}"
        );
    }
}
