//! Sixteen cameras on a ring around a table, calibrated from board views with known truth.

use calibration::CalibrationError;
use calibration::board::{Board, CharucoBoard, Dictionary};
use calibration::camera::Camera;
use calibration::intrinsics::{self, IntrinsicsOptions};
use calibration::multicam::{self, Options, View};
use calibration::synthetic::{align, board_motion, project_views, ring_rig};
use indicatif::ProgressBar;
use nalgebra::Point3;

pub fn rig_board() -> Board {
    Board::Charuco(CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.08,
        marker_length: 0.06,
        dictionary: Dictionary::Dict4x4_50,
    })
}

/// Per-camera intrinsics from each camera's own views, then the joint calibration.
fn calibrate(
    cameras: &[Camera],
    board: &Board,
    views: &[View],
    t_world_board0: nalgebra::Isometry3<f64>,
) -> Result<multicam::Calibration, CalibrationError> {
    let points = board.points();
    let mut initial = Vec::new();
    for (c, cam) in cameras.iter().enumerate() {
        let own: Vec<(String, _)> = views
            .iter()
            .filter(|v| v.camera == c)
            .map(|v| (format!("frame {}", v.frame), v.points.clone()))
            .collect();
        let k = &cam.intrinsics;
        let options = IntrinsicsOptions {
            max_views: 25,
            ..IntrinsicsOptions::default()
        };
        let report = intrinsics::calibrate(&cam.name, k.width, k.height, &points, &own, &options)?;
        initial.push((cam.name.clone(), report.intrinsics));
    }
    let options = Options {
        world_frame: 0,
        t_world_board: t_world_board0,
        ..Options::default()
    };
    multicam::calibrate(&points, &initial, views, &options, &ProgressBar::hidden())
}

/// (worst centre error m, worst orientation error rad) after the best rigid alignment.
fn errors(truth: &[Camera], estimate: &[Camera]) -> (f64, f64) {
    let t: Vec<Point3<f64>> = truth.iter().map(Camera::centre).collect();
    let e: Vec<Point3<f64>> = estimate.iter().map(Camera::centre).collect();
    let gauge = align(&e, &t);
    let mut worst = (0.0f64, 0.0f64);
    for (a, b) in truth.iter().zip(estimate) {
        let aligned = b.t_cam_world * gauge.inverse();
        worst.0 = worst.0.max((a.centre() - gauge * b.centre()).norm());
        worst.1 = worst
            .1
            .max(a.t_cam_world.rotation.angle_to(&aligned.rotation));
    }
    worst
}

#[test]
fn sixteen_cameras_from_noisy_corners() -> Result<(), CalibrationError> {
    let truth = ring_rig(16, 1.8, 1280, 800, 900.0, 7);
    let board = rig_board();
    let poses = board_motion(150, (0.4, 0.56), (1.2, 0.8), 0.8, 11);
    let noise = 0.3;
    let views = project_views(&truth, &board.points(), &poses, noise, 8, 13);
    let result = calibrate(&truth, &board, &views, poses[0])?;
    let (centre, angle) = errors(&truth, &result.cameras);
    let floor = noise * std::f64::consts::SQRT_2;
    println!(
        "{} views; start RMS {:.3} px, final {:.4} px (floor {floor:.4}); worst centre {:.2} mm, orientation {:.4}°; {} iterations",
        views.len(),
        result.initial_rms,
        result.rms,
        centre * 1e3,
        angle.to_degrees(),
        result.iterations
    );
    for s in &result.stats {
        println!(
            "  {}: {} views, {} points, {} outliers, RMS {:.4}",
            s.name, s.views, s.observations, s.outliers, s.rms
        );
    }
    assert!(centre < 3e-3, "camera centres within 3 mm: {centre}");
    assert!(
        angle < 0.2f64.to_radians(),
        "orientations within 0.2°: {}",
        angle.to_degrees()
    );
    assert!(
        (result.rms - floor).abs() < 0.1 * floor,
        "RMS {} vs floor {floor}",
        result.rms
    );
    Ok(())
}
