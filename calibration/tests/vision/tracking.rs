//! Multi-view tracking of a marker cube moving over the table, seen by 16 rendered cameras.

use calibration::CalibrationError;
use calibration::board::Dictionary;
use calibration::markers::{DetectorConfig, detector};
use calibration::render::{RenderSettings, Renderer};
use calibration::synthetic::{marker_cube, object_surfaces, ring_rig};
use calibration::tracking::{ObjectModel, Track, TrackerOptions, track};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

#[test]
fn a_moving_cube_is_tracked_within_a_millimetre() -> Result<(), CalibrationError> {
    let cameras = ring_rig(16, 1.8, 1280, 800, 900.0, 7);
    let (side, length) = (0.1, 0.07);
    let model = marker_cube(side, length, Dictionary::Dict4x4_50, 1);
    let settings = RenderSettings {
        blur_sigma: 0.7,
        noise_sigma: 2.0,
        ..Default::default()
    };
    let mut renderer = Renderer::new();
    let mut det = detector(model.dictionary, &DetectorConfig::default())?;
    let mut position_errors = Vec::new();
    let mut angle_errors = Vec::new();
    let mut previous = None;
    for frame in 0..30 {
        let t = frame as f64 * 0.2;
        let truth = Isometry3::from_parts(
            Translation3::new(0.3 * t.sin(), 0.2 * t.cos(), 0.15 + 0.1 * (2.0 * t).sin()),
            UnitQuaternion::from_euler_angles(0.3 * t.cos(), 0.2 * t.sin(), 0.5 * t),
        );
        let scene = object_surfaces(&model, side, &truth)?;
        let mut detections = Vec::new();
        for (c, camera) in cameras.iter().enumerate() {
            let image = renderer.render(camera, &scene, &settings, (frame * 16 + c) as u64)?;
            detections.push(det.detect(&image)?);
        }
        match track(
            &cameras,
            &model,
            &detections,
            previous.as_ref(),
            &TrackerOptions::default(),
        )? {
            Track::Tracked {
                t_world_object,
                rms,
                cameras: used,
                ..
            } => {
                position_errors
                    .push((t_world_object.translation.vector - truth.translation.vector).norm());
                angle_errors.push(t_world_object.rotation.angle_to(&truth.rotation));
                assert!(
                    used.len() >= 8,
                    "frame {frame}: only {} cameras used",
                    used.len()
                );
                assert!(rms < 1.0, "frame {frame}: RMS {rms}");
                previous = Some(t_world_object);
            }
            Track::Lost { reason } => panic!("frame {frame} lost: {reason}"),
        }
    }
    position_errors.sort_by(f64::total_cmp);
    angle_errors.sort_by(f64::total_cmp);
    let (p, a) = (position_errors[15], angle_errors[15]);
    println!(
        "median position error {:.3} mm (worst {:.3}), median orientation error {:.4}° (worst {:.4})",
        p * 1e3,
        position_errors[29] * 1e3,
        a.to_degrees(),
        angle_errors[29].to_degrees()
    );
    assert!(p < 1e-3);
    assert!(a < 0.2f64.to_radians());
    Ok(())
}

#[test]
fn an_unseen_object_is_lost_not_guessed() -> Result<(), CalibrationError> {
    let cameras = ring_rig(4, 1.8, 1280, 800, 900.0, 7);
    let model = marker_cube(0.1, 0.07, Dictionary::Dict4x4_50, 1);
    let previous = Isometry3::identity();
    let outcome = track(
        &cameras,
        &model,
        &vec![Vec::new(); 4],
        Some(&previous),
        &TrackerOptions::default(),
    )?;
    assert!(matches!(outcome, Track::Lost { .. }), "{outcome:?}");
    Ok(())
}

#[test]
fn the_shipped_cube_model_is_the_synthetic_cube() -> Result<(), CalibrationError> {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/objects/marker_cube.toml");
    let shipped = ObjectModel::load(&path)?;
    let cube = marker_cube(0.1, 0.07, Dictionary::Dict4x4_50, 1);
    assert_eq!(shipped.markers.len(), cube.markers.len());
    for (a, b) in shipped.markers.iter().zip(&cube.markers) {
        assert_eq!((a.id, a.length), (b.id, b.length));
        assert!(
            (a.t_object_marker.translation.vector - b.t_object_marker.translation.vector).norm()
                < 1e-12
        );
        assert!(
            a.t_object_marker
                .rotation
                .angle_to(&b.t_object_marker.rotation)
                < 1e-9,
            "marker {}",
            a.id
        );
    }
    Ok(())
}
