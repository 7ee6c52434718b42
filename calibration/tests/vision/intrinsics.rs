//! Intrinsic calibration from 30 rendered ChArUco views with known truth.

use calibration::CalibrationError;
use calibration::board::{Board, CharucoBoard, Dictionary};
use calibration::camera::{Camera, Distortion, Intrinsics};
use calibration::intrinsics::{IntrinsicsOptions, calibrate};
use calibration::markers::{DetectorConfig, board_points, detector};
use calibration::render::{RenderSettings, Renderer, Surface};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

/// A 1280 × 800 camera with a little barrel distortion and no k3.
fn desk_camera() -> Camera {
    Camera {
        name: "cam00".into(),
        intrinsics: Intrinsics {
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
        },
        t_cam_world: Isometry3::identity(),
    }
}

/// The desk-size board of `assets/boards/charuco_5x7_40mm.toml`.
fn desk_board() -> Board {
    Board::Charuco(CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.04,
        marker_length: 0.03,
        dictionary: Dictionary::Dict6x6_250,
    })
}

#[test]
fn thirty_views_recover_focal_length_and_principal_point() -> Result<(), CalibrationError> {
    let (camera, board) = (desk_camera(), desk_board());
    let truth = camera.intrinsics;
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
    let board = desk_board();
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

/// Renders `count` views of `board` on `camera`, the board's centre within `spread` of the
/// image centre (a share of the half-width and half-height), 0.5 to 0.7 m away, tilted up to
/// `tilt` rad; views with fewer than 12 points are skipped.
fn views_within(
    camera: &Camera,
    board: &Board,
    count: usize,
    spread: f64,
    tilt: f64,
    seed: u64,
) -> Result<Vec<(String, calibration::markers::BoardPoints)>, CalibrationError> {
    let truth = &camera.intrinsics;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut renderer = Renderer::new();
    let mut det = detector(board.dictionary(), &DetectorConfig::default())?;
    let centre = Vector3::new(0.1, 0.14, 0.0);
    let (half_w, half_h) = (f64::from(truth.width) / 2.0, f64::from(truth.height) / 2.0);
    let mut views = Vec::new();
    let mut k = 0;
    while views.len() < count {
        k += 1;
        let z = rng.random_range(0.5..0.7);
        let (u, v) = (
            half_w * (1.0 + rng.random_range(-spread..spread)),
            half_h * (1.0 + rng.random_range(-spread..spread)),
        );
        let position = Vector3::new(
            (u - truth.cx) / truth.fx * z,
            (v - truth.cy) / truth.fy * z,
            z,
        );
        let rotation = UnitQuaternion::from_euler_angles(
            rng.random_range(-tilt..tilt),
            rng.random_range(-tilt..tilt),
            rng.random_range(-3.1..3.1),
        );
        let pose =
            Isometry3::from_parts(Translation3::from(position - rotation * centre), rotation);
        let image = renderer.render(
            camera,
            &[Surface::board(board, pose, 80, 0.01)?],
            &RenderSettings {
                blur_sigma: 0.7,
                noise_sigma: 2.0,
                ..Default::default()
            },
            k,
        )?;
        let points = board_points(board, &image, &det.detect(&image)?)?;
        if points.len() >= 12 {
            views.push((format!("view {k}"), points));
        }
    }
    Ok(views)
}

#[test]
fn views_that_stay_in_the_middle_hold_k3_at_zero_and_say_so() -> Result<(), CalibrationError> {
    let (camera, board) = (desk_camera(), desk_board());
    let truth = camera.intrinsics;
    // Twelve views whose boards stay near the middle: no corner near the image's corners.
    let views = views_within(&camera, &board, 12, 0.25, 0.6, 11)?;
    let report = calibrate(
        "cam00",
        1280,
        800,
        &board.points(),
        &views,
        &Default::default(),
    )?;
    let (got, sigma) = (report.intrinsics, report.sigma);
    println!(
        "reach {:.2}, {} of {} cells; model: {}; fx {:.2} ± {:.2} ({:+.3} %), cy {:.2} ± {:.2}; k3 {:.4}; warnings {:?}",
        report.coverage.reach,
        report.coverage.cells,
        report.coverage.of_cells,
        report.model.reason,
        got.fx,
        sigma.fx,
        100.0 * (got.fx / truth.fx - 1.0),
        got.cy,
        sigma.cy,
        got.distortion.k3,
        report.warnings
    );
    assert!(report.coverage.reach < 0.7, "{:?}", report.coverage);
    assert!(!report.model.k3, "{}", report.model.reason);
    assert_eq!(got.distortion.k3, 0.0);
    assert!(report.model.reason.contains("k3 held at zero"));
    assert!(
        report.warnings.iter().any(|w| w.contains("extrapolated")),
        "{:?}",
        report.warnings
    );
    assert!((got.fx / truth.fx - 1.0).abs() < 0.01);
    assert!((got.fx - truth.fx).abs() < 3.0 * sigma.fx.max(0.5));
    // Free, the same views would have k3 to fit the noise with.
    let free = calibrate(
        "cam00",
        1280,
        800,
        &board.points(),
        &views,
        &IntrinsicsOptions {
            follow_evidence: false,
            ..Default::default()
        },
    )?;
    println!(
        "free: fx {:.2} ± {:.2}, k3 {:.4} ± {:.4}",
        free.intrinsics.fx, free.sigma.fx, free.intrinsics.distortion.k3, free.sigma.k3
    );
    assert!(free.model.k3 && free.sigma.k3 > 0.0);
    // Where the corners never went, the held model extrapolates better than the free one.
    let held_px = corner_error(&got, &truth);
    let free_px = corner_error(&free.intrinsics, &truth);
    println!("at the image's corners: held {held_px:.2} px off the truth, free {free_px:.2} px");
    assert!(held_px < free_px, "held {held_px} px, free {free_px} px");
    Ok(())
}

/// The largest error at the image's four corners, in pixels at the true focal length: how far
/// the ray `estimate` undistorts there is from the true one (infinite where it cannot invert).
fn corner_error(estimate: &Intrinsics, truth: &Intrinsics) -> f64 {
    let (w, h) = (f64::from(truth.width - 1), f64::from(truth.height - 1));
    [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
        .iter()
        .map(|&(u, v)| {
            let pixel = nalgebra::Point2::new(u, v);
            match (estimate.undistort(&pixel), truth.undistort(&pixel)) {
                (Ok(a), Ok(b)) => (a - b).norm() * truth.fx,
                _ => f64::INFINITY,
            }
        })
        .fold(0.0, f64::max)
}

/// The published calibration of the camera that took the four photos
/// (`tests/data/opencv-charuco-tutorial/README.md`).
const PUBLISHED: [f64; 4] = [452.5107, 456.7671, 317.7030, 277.7516];

#[test]
fn four_real_photos_agree_with_their_published_calibration_within_the_reported_sigma()
-> Result<(), CalibrationError> {
    let data =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/opencv-charuco-tutorial");
    let board = Board::load(&data.join("board.toml"))?;
    let dir = tempfile::tempdir().map_err(|source| CalibrationError::Io {
        path: std::env::temp_dir(),
        source,
    })?;
    // The folder of the output does not exist yet: it is made first.
    let out = dir.path().join("intrinsics").join("calibration.toml");
    let run = calibration::workflow::calibrate_intrinsics(&board, &data, &data, "phone", &out)?;
    println!("{run}");
    let (k, s) = (run.report.intrinsics, run.report.sigma);
    let got = [k.fx, k.fy, k.cx, k.cy];
    let sigma = [s.fx, s.fy, s.cx, s.cy];
    for ((name, got), (published, sigma)) in ["fx", "fy", "cx", "cy"]
        .iter()
        .zip(got)
        .zip(PUBLISHED.iter().zip(sigma))
    {
        println!(
            "{name}: {got:.2} ± {sigma:.2}, published {published:.2} ({:+.2} σ)",
            (got - published) / sigma
        );
        assert!(
            (got - published).abs() <= 2.0 * sigma,
            "{name} {got} ± {sigma} against {published}"
        );
    }
    assert!(run.report.rms < 0.3, "RMS {}", run.report.rms);
    // Four near-frontal views cannot pin the focal length, and the report says so ...
    assert!(s.fx / k.fx > 0.01, "σ fx {}", s.fx);
    let text = run.to_string();
    assert!(text.contains("the focal length is uncertain"), "{text}");
    assert!(text.contains("extrapolated"), "{text}");
    // ... and keeps the full model, since holding k3 would leave fx less certain still.
    assert!(run.report.model.k3, "{}", run.report.model.reason);
    assert!(out.is_file() && out.with_extension("coverage.png").is_file());
    Ok(())
}
