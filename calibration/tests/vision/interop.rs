//! The files for other tools written beside a calibration: one OpenCV FileStorage and one ROS
//! camera_info file per camera, read back through OpenCV's own FileStorage reader.

use calibration::camera::{Camera, Distortion, Intrinsics};
use calibration::interop::{self, CameraExport, file_storage};
use nalgebra::{Isometry3, Point3, Vector3};

fn cameras() -> Vec<Camera> {
    calibration::synthetic::ring_rig(3, 1.8, 1280, 800, 900.0, 7)
        .into_iter()
        .map(|mut c| {
            c.intrinsics.distortion = Distortion {
                k1: -0.1,
                k2: 0.02,
                p1: 0.0003,
                p2: -0.0001,
                k3: 0.0,
            };
            c
        })
        .collect()
}

#[test]
fn every_camera_gets_both_files_and_they_read_back() -> Result<(), calibration::CalibrationError> {
    let cams = cameras();
    let dir = tempfile::tempdir().map_err(|source| calibration::CalibrationError::Io {
        path: std::env::temp_dir(),
        source,
    })?;
    let toml = dir.path().join("calibration.toml");
    let exports: Vec<CameraExport<'_>> = cams
        .iter()
        .enumerate()
        .map(|(i, camera)| CameraExport {
            camera,
            rms_px: Some(0.1 * i as f64),
            with_pose: true,
        })
        .collect();
    let written = interop::write_beside(&toml, &exports)?;
    assert_eq!(written.len(), 6);
    let point = Point3::new(0.05, -0.1, 0.3);
    for cam in &cams {
        let opencv = dir.path().join("opencv").join(format!("{}.yml", cam.name));
        let ros = dir.path().join("ros").join(format!("{}.yaml", cam.name));
        assert!(
            written.contains(&opencv) && written.contains(&ros),
            "{written:?}"
        );
        let back = file_storage::read(&opencv)?;
        assert!(back.has_pose);
        assert_eq!(back.camera.intrinsics, cam.intrinsics);
        let (a, b) = (
            back.camera.project_world(&point)?,
            cam.project_world(&point)?,
        );
        assert!((a - b).norm() < 1e-9, "{}: {a} vs {b}", cam.name);
        let text = std::fs::read_to_string(&ros).unwrap_or_default();
        assert!(
            text.contains(&format!("camera_name: \"{}\"", cam.name)),
            "{text}"
        );
        assert!(text.contains("distortion_model: plumb_bob"), "{text}");
    }
    Ok(())
}

#[test]
fn a_camera_calibrated_alone_is_written_without_a_pose() -> Result<(), calibration::CalibrationError>
{
    let camera = Camera {
        name: "wrist cam".into(),
        intrinsics: Intrinsics::ideal(640, 480, 520.0),
        t_cam_world: Isometry3::new(Vector3::x(), Vector3::zeros()),
    };
    let dir = tempfile::tempdir().map_err(|source| calibration::CalibrationError::Io {
        path: std::env::temp_dir(),
        source,
    })?;
    let toml = dir.path().join("wrist.toml");
    let exports = [CameraExport {
        camera: &camera,
        rms_px: None,
        with_pose: false,
    }];
    interop::write_beside(&toml, &exports)?;
    let back = file_storage::read(&dir.path().join("opencv/wrist_cam.yml"))?;
    assert!(!back.has_pose);
    assert_eq!(back.camera.name, "wrist cam");
    assert!(dir.path().join("ros/wrist_cam.yaml").is_file());
    // Two cameras whose names map to one file are refused, naming the camera.
    let twin = Camera {
        name: "wrist/cam".into(),
        ..camera.clone()
    };
    let both = [
        exports[0],
        CameraExport {
            camera: &twin,
            ..exports[0]
        },
    ];
    let e = interop::write_beside(&toml, &both)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("wrist/cam") && e.contains("wrist_cam"), "{e}");
    Ok(())
}
