//! Intrinsic calibration from 30 rendered ChArUco views with known truth.

use calibration::CalibrationError;
use calibration::board::{Board, CharucoBoard, Dictionary};
use calibration::camera::{Camera, Distortion, Intrinsics};
use calibration::intrinsics::{IntrinsicsOptions, calibrate};
use calibration::markers::{DetectorConfig, board_points, detector};
use calibration::render::{RenderSettings, Renderer, Surface};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

#[test]
fn thirty_views_recover_focal_length_and_principal_point() -> Result<(), CalibrationError> {
    let truth = Intrinsics {
        width: 1280,
        height: 800,
        fx: 910.0,
        fy: 912.5,
        cx: 644.2,
        cy: 396.7,
        distortion: Distortion {
            k1: -0.11,
            k2: 0.035,
            p1: 0.0004,
            p2: -0.0002,
            k3: 0.0,
        },
    };
    let camera = Camera {
        name: "cam00".into(),
        intrinsics: truth,
        t_cam_world: Isometry3::identity(),
    };
    let board = Board::Charuco(CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.04,
        marker_length: 0.03,
        dictionary: Dictionary::Dict6x6_250,
    });
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut renderer = Renderer::new();
    let mut det = detector(board.dictionary(), &DetectorConfig::default())?;
    let settings = RenderSettings {
        blur_sigma: 0.7,
        noise_sigma: 2.0,
        ..Default::default()
    };
    let centre = Vector3::new(0.1, 0.14, 0.0);
    let mut views = Vec::new();
    let mut k = 0;
    while views.len() < 30 {
        k += 1;
        // Boards over the whole image, 0.4 to 0.8 m away, tilted up to 45°.
        let z = rng.random_range(0.4..0.8);
        let (u, v) = (
            rng.random_range(100.0..1180.0),
            rng.random_range(80.0..720.0),
        );
        let position = Vector3::new(
            (u - truth.cx) / truth.fx * z,
            (v - truth.cy) / truth.fy * z,
            z,
        );
        let tilt = UnitQuaternion::from_euler_angles(
            rng.random_range(-0.8..0.8),
            rng.random_range(-0.8..0.8),
            rng.random_range(-3.1..3.1),
        );
        // Board z points away from the camera (printed side towards it).
        let rotation = tilt;
        let pose =
            Isometry3::from_parts(Translation3::from(position - rotation * centre), rotation);
        let image = renderer.render(
            &camera,
            &[Surface::board(&board, pose, 80, 0.01)?],
            &settings,
            k,
        )?;
        let markers = det.detect(&image)?;
        let points = board_points(&board, &image, &markers)?;
        if points.len() >= 12 {
            views.push((format!("view {k}"), points));
        }
    }
    let report = calibrate(
        "cam00",
        1280,
        800,
        &board.points(),
        &views,
        &IntrinsicsOptions::default(),
    )?;
    let got = report.intrinsics;
    println!(
        "fx {:.2} ({:+.3} %), fy {:.2} ({:+.3} %), cx {:.2} ({:+.2} px), cy {:.2} ({:+.2} px), RMS {:.4} px, {} views used",
        got.fx,
        100.0 * (got.fx / truth.fx - 1.0),
        got.fy,
        100.0 * (got.fy / truth.fy - 1.0),
        got.cx,
        got.cx - truth.cx,
        got.cy,
        got.cy - truth.cy,
        report.rms,
        report.views.iter().filter(|v| v.used).count()
    );
    assert!((got.fx / truth.fx - 1.0).abs() < 0.002);
    assert!((got.fy / truth.fy - 1.0).abs() < 0.002);
    assert!((got.cx - truth.cx).abs() < 0.5);
    assert!((got.cy - truth.cy).abs() < 0.5);
    Ok(())
}

#[test]
fn too_few_views_name_the_camera() {
    let board = Board::Charuco(CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.04,
        marker_length: 0.03,
        dictionary: Dictionary::Dict6x6_250,
    });
    let err = calibrate(
        "cam07",
        1280,
        800,
        &board.points(),
        &[],
        &IntrinsicsOptions::default(),
    );
    let message = err
        .map(|_| ())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        message.contains("cam07") && message.contains("usable board views"),
        "{message}"
    );
}
