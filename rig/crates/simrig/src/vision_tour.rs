//! The vision step of `rig demo`: a ring of eight synthetic cameras calibrated from rendered
//! board images (the path `rig calibrate cameras` takes), then the marker cube tracked with the
//! result, each figure against the rendering's truth.

use std::io::Write;

use calibration::workflow::RigOptions;
use nalgebra::Vector3;

use crate::Result;
use crate::calibration_bench::CalibrationBenchConfig;

/// Synthetic cameras: calibrate a ring of eight from rendered board images (the same path as
/// `rig calibrate cameras`), then track the marker cube with the result.
pub fn vision(out: &mut dyn Write) -> Result<()> {
    use calibration::render::{RenderSettings, Renderer};
    use calibration::tracking::{ObjectModel, Track, TrackerOptions};
    let dir = std::env::temp_dir().join(format!("rig-demo-vision-{}", std::process::id()));
    let result = (|| -> Result<()> {
        // Eight cameras, the board carried over the whole table and up to 1 m above it (far
        // enough out in every camera's image to tell its principal point from its
        // orientation): `rig bench calibration`'s capture, smaller.
        let capture = crate::calibration_bench::render_capture(
            &CalibrationBenchConfig {
                cameras: 8,
                poses: 40,
                ..CalibrationBenchConfig::default()
            },
            &dir,
        )?;
        let truth = &capture.truth[..];
        writeln!(
            out,
            "Vision: {} synthetic 1280 × 800 images of {} from 8 cameras on a 1.8 m ring, rendered in {:.1} s; calibrating:",
            capture.images,
            capture
                .board_file
                .file_name()
                .map(|n| n.to_string_lossy())
                .unwrap_or_default(),
            capture.render_s
        )?;
        let calibration_file = dir.join("calibration.toml");
        let options = capture.rig_options(RigOptions::SEED_INTRINSICS_VIEWS);
        let run = calibration::workflow::calibrate_rig(
            &capture.board,
            &capture.images_dir,
            &options,
            &calibration_file,
            &mut |line| tracing::info!("{line}"),
        )?;
        let summary = calibration::report::summary(&run.calibration);
        if let Some(line) = summary.lines().find(|l| l.starts_with("reprojection RMS")) {
            writeln!(out, "  {line}")?;
        }
        let (cameras, _) = calibration::aniposelib::load(&calibration_file)?;
        let worst = cameras
            .iter()
            .zip(truth)
            .map(|(c, t)| (c.centre() - t.centre()).norm())
            .fold(0.0, f64::max);
        let worst_angle = cameras
            .iter()
            .zip(truth)
            .map(|(c, t)| c.t_cam_world.rotation.angle_to(&t.t_cam_world.rotation))
            .fold(0.0, f64::max);
        writeln!(
            out,
            "  camera centres within {:.2} mm and orientations within {:.3}° of the truth",
            worst * 1e3,
            worst_angle.to_degrees()
        )?;
        // Track the marker cube along a path over the table with the calibrated cameras.
        let model = ObjectModel::from_toml(
            include_str!("../../../../assets/objects/marker_cube.toml"),
            "marker_cube.toml",
        )?;
        let mut det = calibration::markers::detector(model.dictionary, &Default::default())?;
        let mut renderer = Renderer::new();
        let mut errors = Vec::new();
        let mut previous = None;
        let started = std::time::Instant::now();
        for frame in 0..10 {
            let s = frame as f64 * 0.3;
            let pose = nalgebra::Isometry3::new(
                Vector3::new(0.25 * s.sin(), 0.15 * s.cos(), 0.2),
                Vector3::new(0.2 * s, 0.1, 0.4 * s),
            );
            let scene = calibration::synthetic::object_surfaces(&model, 0.1, &pose)?;
            let mut detections = Vec::new();
            for cam in truth {
                detections.push(det.detect(&renderer.render(
                    cam,
                    &scene,
                    &RenderSettings::default(),
                    frame,
                )?)?);
            }
            if let Track::Tracked { t_world_object, .. } = calibration::tracking::track(
                &cameras,
                &model,
                &detections,
                previous.as_ref(),
                &TrackerOptions::default(),
            )? {
                errors.push((t_world_object.translation.vector - pose.translation.vector).norm());
                previous = Some(t_world_object);
            }
        }
        errors.sort_by(f64::total_cmp);
        writeln!(
            out,
            "  tracked the marker cube in {} of 10 frame-sets (render + detect + track {:.1} s): median position error {:.2} mm\n",
            errors.len(),
            started.elapsed().as_secs_f64(),
            errors.get(errors.len() / 2).copied().unwrap_or(f64::NAN) * 1e3
        )?;
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
