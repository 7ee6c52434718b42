//! Marker and board detection against the synthetic renderer's ground truth.

use calibration::CalibrationError;
use calibration::board::{Board, CharucoBoard, Dictionary, MarkerGrid};
use calibration::camera::{Camera, Distortion, Intrinsics};
use calibration::markers::{DetectorConfig, board_points, detector};
use calibration::render::{RenderSettings, Renderer, Surface};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};

fn camera() -> Camera {
    Camera {
        name: "cam".into(),
        intrinsics: Intrinsics {
            width: 1280,
            height: 800,
            fx: 1000.0,
            fy: 1000.0,
            cx: 639.3,
            cy: 401.2,
            distortion: Distortion {
                k1: -0.12,
                k2: 0.05,
                p1: 0.0005,
                p2: -0.0003,
                k3: 0.0,
            },
        },
        t_cam_world: Isometry3::identity(),
    }
}

fn pose(x: f64, y: f64, z: f64, rx: f64, ry: f64, rz: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(rx, ry, rz),
    )
}

/// Corner RMS error (px) of every marker of `dictionary` rendered at a few poses.
fn marker_corner_rms(
    dictionary: Dictionary,
    settings: &RenderSettings,
    config: &DetectorConfig,
) -> Result<(f64, usize), CalibrationError> {
    let cam = camera();
    let mut renderer = Renderer::new();
    let mut det = detector(dictionary, config)?;
    let mut sq = 0.0;
    let mut n = 0;
    let mut found = 0;
    for (i, (x, y, z, rx, ry)) in [
        (0.0, 0.0, 0.8, 3.3, 0.2),
        (-0.25, 0.1, 1.0, 2.7, -0.3),
        (0.3, -0.15, 1.2, 3.0, 0.5),
    ]
    .into_iter()
    .enumerate()
    {
        let id = 3 + i as u32;
        let length = 0.06;
        let t = pose(x, y, z, rx, ry, 0.4 * i as f64);
        let surfaces = vec![
            Surface::plain(0.2, 0.2, 250, t * Translation3::new(0.0, 0.0, -0.001))?,
            Surface::marker(dictionary, id, length, t, 12)?,
        ];
        let image = renderer.render(&cam, &surfaces, settings, i as u64)?;
        let markers = det.detect(&image)?;
        let h = length / 2.0;
        let truth: Vec<_> = [(-h, h), (h, h), (h, -h), (-h, -h)]
            .iter()
            .map(|&(a, b)| cam.project_world(&(t * Point3::new(a, b, 0.0))))
            .collect::<Result<_, _>>()?;
        for m in &markers {
            assert_eq!(m.id, id, "{dictionary:?}: a marker with the wrong id");
            found += 1;
            for (c, t) in m.corners.iter().zip(&truth) {
                sq += (c - t).norm_squared();
                n += 1;
            }
        }
    }
    Ok(((sq / n.max(1) as f64).sqrt(), found))
}

#[test]
fn aruco_corners_are_found_within_a_tenth_of_a_pixel() -> Result<(), CalibrationError> {
    let settings = RenderSettings {
        blur_sigma: 0.8,
        noise_sigma: 2.0,
        ..Default::default()
    };
    let (rms, found) = marker_corner_rms(
        Dictionary::Dict6x6_250,
        &settings,
        &DetectorConfig::default(),
    )?;
    println!("ArUco corner RMS {rms:.4} px over {found} markers");
    assert_eq!(found, 3);
    assert!(rms < 0.1, "ArUco corner RMS {rms} px");
    Ok(())
}

#[test]
fn apriltag_corners_are_found_within_a_tenth_of_a_pixel() -> Result<(), CalibrationError> {
    let settings = RenderSettings {
        blur_sigma: 0.8,
        noise_sigma: 2.0,
        ..Default::default()
    };
    let (rms, found) =
        marker_corner_rms(Dictionary::Tag36h11, &settings, &DetectorConfig::default())?;
    println!("AprilTag corner RMS {rms:.4} px over {found} markers");
    assert_eq!(found, 3);
    assert!(rms < 0.1, "AprilTag corner RMS {rms} px");
    Ok(())
}

#[test]
fn charuco_corners_match_the_board_geometry() -> Result<(), CalibrationError> {
    let board = Board::Charuco(CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.04,
        marker_length: 0.03,
        dictionary: Dictionary::Dict6x6_250,
    });
    let cam = camera();
    let t = pose(-0.1, -0.12, 0.9, 0.3, -0.2, 0.1);
    let settings = RenderSettings {
        blur_sigma: 0.8,
        noise_sigma: 2.0,
        ..Default::default()
    };
    let image =
        Renderer::new().render(&cam, &[Surface::board(&board, t, 100, 0.01)?], &settings, 1)?;
    let markers = detector(board.dictionary(), &DetectorConfig::default())?.detect(&image)?;
    assert_eq!(markers.len(), 17);
    let points = board_points(&board, &image, &markers)?;
    assert_eq!(points.len(), 24);
    let truth = board.points();
    let mut sq = 0.0;
    for (id, px) in &points {
        let p = cam.project_world(&(t * truth[*id as usize]))?;
        sq += (px - p).norm_squared();
    }
    let rms = (sq / points.len() as f64).sqrt();
    println!("ChArUco corner RMS {rms:.4} px");
    assert!(rms < 0.1, "ChArUco corner RMS {rms} px");
    Ok(())
}

#[test]
fn an_april_grid_yields_four_points_per_tag() -> Result<(), CalibrationError> {
    let board = Board::Grid(MarkerGrid {
        markers_x: 4,
        markers_y: 3,
        marker_length: 0.04,
        marker_separation: 0.012,
        dictionary: Dictionary::Tag36h11,
        first_id: 10,
    });
    let cam = camera();
    let t = pose(-0.1, -0.08, 0.8, -0.2, 0.25, 0.05);
    let settings = RenderSettings {
        blur_sigma: 0.7,
        noise_sigma: 1.5,
        ..Default::default()
    };
    let image =
        Renderer::new().render(&cam, &[Surface::board(&board, t, 80, 0.02)?], &settings, 2)?;
    let markers = detector(board.dictionary(), &DetectorConfig::default())?.detect(&image)?;
    let points = board_points(&board, &image, &markers)?;
    assert_eq!(points.len(), 48);
    let truth = board.points();
    let worst = points
        .iter()
        .map(|(id, px)| {
            cam.project_world(&(t * truth[*id as usize]))
                .map(|p| (px - p).norm())
        })
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .fold(0.0, f64::max);
    assert!(worst < 0.3, "worst grid corner error {worst} px");
    Ok(())
}

#[test]
fn noise_images_give_no_markers() -> Result<(), CalibrationError> {
    let cam = camera();
    let settings = RenderSettings {
        blur_sigma: 0.5,
        noise_sigma: 40.0,
        background: 128,
        ..Default::default()
    };
    let mut renderer = Renderer::new();
    for dictionary in [
        Dictionary::Dict4x4_50,
        Dictionary::Dict6x6_250,
        Dictionary::Tag36h11,
        Dictionary::Tag25h9,
    ] {
        let mut det = detector(dictionary, &DetectorConfig::default())?;
        for seed in 0..3 {
            let image = renderer.render(&cam, &[], &settings, seed)?;
            let found = det.detect(&image)?;
            assert!(found.is_empty(), "{dictionary:?} found {found:?} in noise");
        }
    }
    Ok(())
}

#[test]
fn every_apriltag_family_is_found_with_opencv_corners() -> Result<(), CalibrationError> {
    let settings = RenderSettings {
        blur_sigma: 0.6,
        noise_sigma: 1.5,
        ..Default::default()
    };
    for family in [
        Dictionary::Tag16h5,
        Dictionary::Tag25h9,
        Dictionary::TagStandard41h12,
        Dictionary::AprilTag36h11,
    ] {
        let (rms, found) = marker_corner_rms(family, &settings, &DetectorConfig::default())?;
        println!("{family:?}: corner RMS {rms:.4} px over {found} markers");
        assert_eq!(found, 3, "{family:?}");
        assert!(rms < 0.15, "{family:?}: corner RMS {rms} px");
    }
    Ok(())
}

#[test]
fn an_occluder_hides_corners_without_inventing_any() -> Result<(), CalibrationError> {
    let board = Board::Charuco(CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.04,
        marker_length: 0.03,
        dictionary: Dictionary::Dict6x6_250,
    });
    let cam = camera();
    let t = pose(-0.1, -0.12, 0.9, 0.3, -0.2, 0.1);
    // A grey card 10 cm in front of the board covers its upper part.
    let card = t * Isometry3::from_parts(
        Translation3::new(0.1, 0.05, -0.1),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    );
    let settings = RenderSettings {
        blur_sigma: 0.7,
        noise_sigma: 2.0,
        ..Default::default()
    };
    let image = Renderer::new().render(
        &cam,
        &[
            Surface::board(&board, t, 100, 0.01)?,
            Surface::plain(0.3, 0.1, 120, card)?,
        ],
        &settings,
        4,
    )?;
    let markers = detector(board.dictionary(), &DetectorConfig::default())?.detect(&image)?;
    let points = board_points(&board, &image, &markers)?;
    assert!(
        points.len() >= 6 && points.len() < 24,
        "{} corners",
        points.len()
    );
    let truth = board.points();
    for (id, px) in &points {
        let p = cam.project_world(&(t * truth[*id as usize]))?;
        assert!(
            (px - p).norm() < 0.3,
            "corner {id} off by {} px",
            (px - p).norm()
        );
    }
    Ok(())
}
