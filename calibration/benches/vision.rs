//! Detection per 1280 × 800 frame (ArUco ChArUco board, AprilTag grid), the 16-camera
//! calibration from detected corners (intrinsics starts and bundle adjustment), and tracking per
//! frame-set of 16 views.

use std::hint::black_box;

use calibration::board::{Board, CharucoBoard, Dictionary, MarkerGrid};
use calibration::camera::{Camera, Distortion, Intrinsics};
use calibration::intrinsics::{self, IntrinsicsOptions};
use calibration::markers::{DetectorConfig, board_points, detector};
use calibration::multicam::{self, Options};
use calibration::render::{RenderSettings, Renderer, Surface};
use calibration::synthetic::{board_motion, project_views, ring_rig};
use calibration::tracking::{TrackerOptions, track};
use criterion::{Criterion, criterion_group, criterion_main};
use indicatif::ProgressBar;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn camera() -> Camera {
    Camera {
        name: "cam".into(),
        intrinsics: Intrinsics {
            width: 1280,
            height: 800,
            fx: 900.0,
            fy: 900.0,
            cx: 640.0,
            cy: 400.0,
            distortion: Distortion {
                k1: -0.1,
                k2: 0.03,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
        },
        t_cam_world: Isometry3::identity(),
    }
}

fn frame(board: &Board) -> opencv::core::Mat {
    let pose = Isometry3::from_parts(
        Translation3::new(-0.1, -0.12, 0.7),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.1),
    );
    let surface = Surface::board(board, pose, 60, 0.02).unwrap_or_else(|e| panic!("{e}"));
    Renderer::new()
        .render(&camera(), &[surface], &RenderSettings::default(), 1)
        .unwrap_or_else(|e| panic!("{e}"))
}

fn detection(c: &mut Criterion) {
    let charuco = Board::Charuco(CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.04,
        marker_length: 0.03,
        dictionary: Dictionary::Dict6x6_250,
    });
    let image = frame(&charuco);
    let mut aruco = detector(Dictionary::Dict6x6_250, &DetectorConfig::default())
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(aruco.detect(&image).map(|m| m.len()).unwrap_or(0), 17);
    c.bench_function("detect ArUco 6x6, 17 markers, 1280x800", |b| {
        b.iter(|| black_box(aruco.detect(black_box(&image))))
    });
    c.bench_function(
        "detect ChArUco board (markers + 24 corners), 1280x800",
        |b| {
            b.iter(|| {
                let markers = aruco.detect(&image).unwrap_or_default();
                black_box(board_points(&charuco, &image, &markers))
            })
        },
    );
    let grid = Board::Grid(MarkerGrid {
        markers_x: 4,
        markers_y: 3,
        marker_length: 0.04,
        marker_separation: 0.012,
        dictionary: Dictionary::Tag36h11,
        first_id: 0,
    });
    let image = frame(&grid);
    let mut april = detector(Dictionary::Tag36h11, &DetectorConfig::default())
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(april.detect(&image).map(|m| m.len()).unwrap_or(0), 12);
    c.bench_function(
        "detect AprilTag 36h11, 12 tags, 1280x800, decimate 1",
        |b| b.iter(|| black_box(april.detect(black_box(&image)))),
    );
    let mut fast = detector(
        Dictionary::Tag36h11,
        &DetectorConfig {
            decimation: 2.0,
            ..DetectorConfig::default()
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    c.bench_function(
        "detect AprilTag 36h11, 12 tags, 1280x800, decimate 2",
        |b| b.iter(|| black_box(fast.detect(black_box(&image)))),
    );
}

fn calibration_16(c: &mut Criterion) {
    let truth = ring_rig(16, 1.8, 1280, 800, 900.0, 7);
    let board = Board::Charuco(CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.08,
        marker_length: 0.06,
        dictionary: Dictionary::Dict4x4_50,
    });
    let points = board.points();
    let poses = board_motion(150, (0.4, 0.56), (1.2, 0.8), 0.8, 11);
    let views = project_views(&truth, &points, &poses, 0.3, 8, 13);
    let mut group = c.benchmark_group("calibration");
    group.sample_size(10);
    group.bench_function(
        "16 cameras, 150 board poses: intrinsics starts (2 threads) + bundle adjustment",
        |b| {
            b.iter(|| {
                let jobs: Vec<_> = truth
                    .iter()
                    .enumerate()
                    .map(|(i, cam)| {
                        let own: Vec<(String, _)> = views
                            .iter()
                            .filter(|v| v.camera == i)
                            .map(|v| (String::new(), v.points.clone()))
                            .collect();
                        (cam.name.clone(), (1280, 800), own)
                    })
                    .collect();
                let options = IntrinsicsOptions {
                    max_views: 25,
                    ..IntrinsicsOptions::default()
                };
                let initial: Vec<_> = intrinsics::calibrate_many(&jobs, &points, &options, 0)
                    .into_iter()
                    .zip(&truth)
                    .map(|(r, cam)| {
                        (
                            cam.name.clone(),
                            r.unwrap_or_else(|e| panic!("{e}")).intrinsics,
                        )
                    })
                    .collect();
                black_box(
                    multicam::calibrate(
                        &points,
                        &initial,
                        &views,
                        &Options::default(),
                        &ProgressBar::hidden(),
                    )
                    .unwrap_or_else(|e| panic!("{e}")),
                )
            })
        },
    );
    let initial: Vec<_> = truth
        .iter()
        .map(|c| (c.name.clone(), c.intrinsics))
        .collect();
    group.bench_function(
        "16 cameras, 150 board poses: bundle adjustment alone",
        |b| {
            b.iter(|| {
                black_box(
                    multicam::calibrate(
                        &points,
                        &initial,
                        &views,
                        &Options::default(),
                        &ProgressBar::hidden(),
                    )
                    .unwrap_or_else(|e| panic!("{e}")),
                )
            })
        },
    );
    group.finish();
}

fn tracking(c: &mut Criterion) {
    let cameras = ring_rig(16, 1.8, 1280, 800, 900.0, 7);
    let model = calibration::synthetic::marker_cube(0.1, 0.07, Dictionary::Dict4x4_50, 1);
    let pose = Isometry3::new(Vector3::new(0.1, -0.05, 0.2), Vector3::new(0.2, 0.1, 0.7));
    let scene = calibration::synthetic::object_surfaces(&model, 0.1, &pose)
        .unwrap_or_else(|e| panic!("{e}"));
    let mut renderer = Renderer::new();
    let mut det =
        detector(model.dictionary, &DetectorConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    let detections: Vec<_> = cameras
        .iter()
        .map(|cam| {
            det.detect(
                &renderer
                    .render(cam, &scene, &RenderSettings::default(), 3)
                    .unwrap_or_else(|e| panic!("{e}")),
            )
            .unwrap_or_default()
        })
        .collect();
    let seen: usize = detections.iter().map(Vec::len).sum();
    assert!(seen >= 16, "{seen} markers seen");
    c.bench_function(
        &format!("track a cube in 16 views ({seen} markers), cold start"),
        |b| {
            b.iter(|| {
                black_box(track(
                    &cameras,
                    &model,
                    &detections,
                    None,
                    &TrackerOptions::default(),
                ))
            })
        },
    );
    c.bench_function(
        &format!("track a cube in 16 views ({seen} markers), from the previous pose"),
        |b| {
            b.iter(|| {
                black_box(track(
                    &cameras,
                    &model,
                    &detections,
                    Some(&pose),
                    &TrackerOptions::default(),
                ))
            })
        },
    );
}

criterion_group!(benches, detection, calibration_16, tracking);
criterion_main!(benches);
