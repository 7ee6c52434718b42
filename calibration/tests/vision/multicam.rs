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
fn errors_of(truth: &[Camera], estimate: &[Camera]) -> (f64, f64) {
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
    let (centre, angle) = errors_of(&truth, &result.cameras);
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
    print!("{}", calibration::report::summary(&result));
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

#[test]
fn the_camera_with_fewest_views_reports_the_largest_uncertainty() -> Result<(), CalibrationError> {
    let truth = ring_rig(8, 1.8, 1280, 800, 900.0, 7);
    let board = rig_board();
    let poses = board_motion(80, (0.4, 0.56), (1.2, 0.8), 0.8, 11);
    let all = project_views(&truth, &board.points(), &poses, 0.3, 8, 13);
    // cam05 keeps one view in six.
    let mut kept = 0;
    let views: Vec<View> = all
        .into_iter()
        .filter(|v| {
            v.camera != 5 || {
                kept += 1;
                kept % 6 == 0
            }
        })
        .collect();
    let result = calibrate(&truth, &board, &views, poses[0])?;
    for s in &result.stats {
        println!(
            "  {}: {} views, σ centre {:.3} mm, σ angle {:.4}°",
            s.name,
            s.views,
            s.sigma_centre * 1e3,
            s.sigma_angle.to_degrees()
        );
    }
    let stats = &result.stats;
    assert!(
        stats
            .iter()
            .all(|s| s.sigma_centre.is_finite() && s.sigma_angle.is_finite())
    );
    // One camera is the gauge (zero); every other has a positive σ.
    assert_eq!(stats.iter().filter(|s| s.sigma_angle <= 1e-12).count(), 1);
    let most = stats
        .iter()
        .max_by(|a, b| a.sigma_angle.total_cmp(&b.sigma_angle))
        .map(|s| s.name.as_str());
    assert_eq!(most, Some("cam05"), "{stats:?}");
    Ok(())
}

/// Renders every view of `views` (board at `poses[frame]`) into its camera, then detects.
fn rendered_views(
    cameras: &[Camera],
    board: &Board,
    poses: &[nalgebra::Isometry3<f64>],
    views: &[View],
) -> Result<Vec<View>, CalibrationError> {
    use calibration::render::{RenderSettings, Renderer, Surface};
    let settings = RenderSettings {
        blur_sigma: 0.7,
        noise_sigma: 2.0,
        ..Default::default()
    };
    let started = std::time::Instant::now();
    let images: Vec<Result<Vec<opencv::core::Mat>, CalibrationError>> =
        std::thread::scope(|scope| {
            let chunks: Vec<&[View]> = views.chunks(views.len().div_ceil(2).max(1)).collect();
            let handles: Vec<_> = chunks
                .into_iter()
                .map(|chunk| {
                    scope.spawn(move || {
                        let mut renderer = Renderer::new();
                        chunk
                            .iter()
                            .map(|v| {
                                let surface = Surface::board(board, poses[v.frame], 60, 0.02)?;
                                renderer.render(
                                    &cameras[v.camera],
                                    &[surface],
                                    &settings,
                                    (v.frame * 100 + v.camera) as u64,
                                )
                            })
                            .collect::<Result<Vec<_>, _>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Ok(Vec::new())))
                .collect()
        });
    let mut all = Vec::new();
    for chunk in images {
        all.extend(chunk?);
    }
    println!(
        "rendered {} images in {:.1} s",
        all.len(),
        started.elapsed().as_secs_f64()
    );
    let started = std::time::Instant::now();
    let detected = calibration::views::detect_board(
        board,
        &Default::default(),
        &all,
        0,
        &ProgressBar::hidden(),
    )?;
    println!("detected in {:.1} s", started.elapsed().as_secs_f64());
    Ok(views
        .iter()
        .zip(detected)
        .filter(|(_, p)| p.len() >= 8)
        .map(|(v, points)| View {
            camera: v.camera,
            frame: v.frame,
            points,
        })
        .collect())
}

#[test]
fn sixteen_cameras_from_rendered_images() -> Result<(), CalibrationError> {
    let truth = ring_rig(16, 1.8, 1280, 800, 900.0, 7);
    let board = rig_board();
    let poses = board_motion(150, (0.4, 0.56), (1.2, 0.8), 0.8, 11);
    let expected = project_views(&truth, &board.points(), &poses, 0.0, 8, 13);
    let views = rendered_views(&truth, &board, &poses, &expected)?;
    // Corner error of the detector against the truth.
    let points = board.points();
    let mut errors: Vec<f64> = Vec::new();
    for v in &views {
        for (id, px) in &v.points {
            errors.push(
                (truth[v.camera].project_world(&(poses[v.frame] * points[*id as usize]))? - px)
                    .norm(),
            );
        }
    }
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    println!(
        "{} of {} views detected; corner error median {median:.4} px, p95 {:.4} px",
        views.len(),
        expected.len(),
        errors[errors.len() * 95 / 100]
    );
    assert!(median < 0.1);
    let result = calibrate(&truth, &board, &views, poses[0])?;
    let (centre, angle) = errors_of(&truth, &result.cameras);
    println!(
        "RMS {:.4} px; worst centre {:.2} mm, orientation {:.4}°",
        result.rms,
        centre * 1e3,
        angle.to_degrees()
    );
    assert!(centre < 1e-3, "camera centres within 1 mm: {centre}");
    assert!(
        angle < 0.1f64.to_radians(),
        "orientations within 0.1°: {}",
        angle.to_degrees()
    );
    Ok(())
}

#[test]
fn a_camera_that_shares_no_view_is_named() {
    let truth = ring_rig(6, 1.8, 1280, 800, 900.0, 7);
    let board = rig_board();
    let poses = board_motion(60, (0.4, 0.56), (1.2, 0.8), 0.8, 11);
    // cam03 only sees the board at instants when no other camera does.
    let views: Vec<View> = project_views(&truth, &board.points(), &poses, 0.3, 8, 13)
        .into_iter()
        .filter(|v| (v.camera == 3) == (v.frame >= 40))
        .collect();
    let initial: Vec<_> = truth
        .iter()
        .map(|c| (c.name.clone(), c.intrinsics))
        .collect();
    let outcome = multicam::calibrate(
        &board.points(),
        &initial,
        &views,
        &Options::default(),
        &ProgressBar::hidden(),
    );
    let message = outcome.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(
        message.contains("cam03") && message.contains("share no board view"),
        "{message}"
    );
}

#[test]
fn intrinsic_outlier_views_are_left_out() -> Result<(), CalibrationError> {
    let truth = ring_rig(1, 1.8, 1280, 800, 900.0, 7);
    let board = rig_board();
    let poses = board_motion(60, (0.4, 0.56), (1.2, 0.8), 0.8, 11);
    let views = project_views(&truth, &board.points(), &poses, 0.2, 8, 13);
    let mut named: Vec<(String, _)> = views
        .iter()
        .map(|v| (format!("frame {}", v.frame), v.points.clone()))
        .collect();
    // Two views with badly located corners (a blurred frame, say): up to 3 px off each.
    for (_, points) in named.iter_mut().take(2) {
        for (id, p) in points.iter_mut() {
            p.x += 0.5 * f64::from((*id * 7919) % 13) - 3.0;
            p.y += 0.5 * f64::from((*id * 104_729) % 13) - 3.0;
        }
    }
    let report = intrinsics::calibrate(
        "cam00",
        1280,
        800,
        &board.points(),
        &named,
        &IntrinsicsOptions::default(),
    )?;
    let left_out: Vec<&str> = report
        .views
        .iter()
        .filter(|v| !v.used)
        .map(|v| v.name.as_str())
        .collect();
    assert!(
        left_out.contains(&named[0].0.as_str()) && left_out.contains(&named[1].0.as_str()),
        "{left_out:?}"
    );
    assert!(report.rms < 0.35, "RMS {}", report.rms);
    Ok(())
}
