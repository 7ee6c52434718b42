//! A calibration written by the rig loads in aniposelib (`pip install aniposelib` in a virtualenv
//! under the target folder, once) and projects points exactly as the rig's camera model does; its
//! OpenCV FileStorage and ROS camera_info files (`opencv/`, `ros/` beside it) load in OpenCV
//! (`opencv-python-headless`) and PyYAML, and project the same points to the same pixels through
//! `cv2.projectPoints`.

use std::process::Command;

use calibration::aniposelib::{Metadata, save};
use calibration::camera::{Camera, Distortion, Intrinsics};
use calibration::interop::{self, CameraExport};
use nalgebra::{Isometry3, Point3, Vector3};
use rig_tests::{python_venv, run, workspace_root};

/// Four cameras on a ring around the origin, looking at it, with distortion.
fn ring() -> Vec<Camera> {
    (0..4)
        .map(|i| {
            let angle = i as f64 * std::f64::consts::FRAC_PI_2;
            let centre = Vector3::new(1.8 * angle.cos(), 1.8 * angle.sin(), 1.2);
            let target = Point3::new(0.0, 0.0, 0.3);
            // Camera z toward the target, x to the right, y down.
            let look = Isometry3::look_at_rh(&Point3::from(centre), &target, &Vector3::z());
            // look_at_rh gives a view matrix with −z forward; flip to OpenCV (z forward, y down).
            let flip = Isometry3::new(
                Vector3::zeros(),
                Vector3::new(std::f64::consts::PI, 0.0, 0.0),
            );
            let mut k = Intrinsics::ideal(1280, 800, 900.0 + 10.0 * i as f64);
            k.cx += 3.5;
            k.distortion = Distortion {
                k1: -0.12,
                k2: 0.03,
                p1: 0.0004,
                p2: -0.0002,
                k3: 0.0,
            };
            Camera {
                name: format!("cam{i}"),
                intrinsics: k,
                t_cam_world: flip * look,
            }
        })
        .collect()
}

#[test]
fn aniposelib_loads_our_calibration_and_projects_like_we_do() {
    let cameras = ring();
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let toml = dir.path().join("calibration.toml");
    save(
        &toml,
        &cameras,
        &Metadata {
            adjusted: false,
            error: 0.0,
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    loads_and_projects(&cameras, &toml, dir.path());
}

/// `rig calibrate cameras` on rendered images of six cameras: the calibration it writes is close
/// to the truth and loads in aniposelib.
#[test]
fn a_rig_calibrated_from_images_loads_in_aniposelib() {
    let truth = calibration::synthetic::ring_rig(6, 1.8, 1280, 800, 900.0, 3);
    let board = calibration::board::Board::Charuco(calibration::board::CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.08,
        marker_length: 0.06,
        dictionary: calibration::board::Dictionary::Dict4x4_50,
    });
    let poses = calibration::synthetic::board_motion(40, (0.4, 0.56), (1.2, 0.8), 0.8, 5);
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let images = dir.path().join("images");
    let written = calibration::synthetic::write_board_images(
        &truth,
        &board,
        &poses,
        &calibration::render::RenderSettings::default(),
        &images,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(written > 100, "{written} images");
    let board_file = dir.path().join("board.toml");
    std::fs::write(
        &board_file,
        "kind = \"charuco\"\nsquares_x = 5\nsquares_y = 7\nsquare_length = 0.08\nmarker_length = 0.06\ndictionary = \"DICT_4X4_50\"\n",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    // In a folder that does not exist yet: it is made before the work.
    let out = dir.path().join("calibrated").join("calibration.toml");
    let board = calibration::board::Board::load(&board_file).unwrap_or_else(|e| panic!("{e}"));
    let (t, r) = (poses[0].translation.vector, poses[0].rotation.scaled_axis());
    let options = calibration::workflow::RigOptions {
        intrinsics_views: 25,
        world_frame: None,
        t_world_board: Some(Isometry3::new(t, r)),
        fix_intrinsics: false,
    };
    // What `rig calibrate cameras` runs and prints.
    let run = calibration::workflow::calibrate_rig(&board, &images, &options, &out, &mut |_| {})
        .unwrap_or_else(|e| panic!("{e}"));
    let printed = run.to_string();
    println!("{printed}");
    assert!(printed.contains("reprojection RMS"), "{printed}");
    assert!(out.with_extension("report.png").is_file());
    let (cameras, metadata) = calibration::aniposelib::load(&out).unwrap_or_else(|e| panic!("{e}"));
    assert!(metadata.adjusted && metadata.error < 0.3, "{metadata:?}");
    // The world frame is the first board, which lies at poses[0]: compare without alignment.
    for (c, t) in cameras.iter().zip(&truth) {
        let error = (c.centre() - t.centre()).norm();
        assert!(error < 3e-3, "{}: centre off by {error} m", c.name);
    }
    loads_and_projects(&cameras, &out, dir.path());
    // `rig calibrate cameras` wrote them beside calibration.toml.
    opencv_and_ros_read(&cameras, &out, dir.path());
}

#[test]
fn opencv_and_ros_read_our_calibration_files_and_project_like_we_do() {
    let cameras = ring();
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let toml = dir.path().join("calibration.toml");
    let exports: Vec<CameraExport<'_>> = cameras
        .iter()
        .map(|camera| CameraExport {
            camera,
            rms_px: Some(0.25),
            with_pose: true,
        })
        .collect();
    let written = interop::write_beside(&toml, &exports).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(written.len(), 2 * cameras.len(), "{written:?}");
    opencv_and_ros_read(&cameras, &toml, dir.path());
}

/// The Python of a virtualenv with opencv-python-headless and PyYAML.
fn opencv_python() -> std::path::PathBuf {
    static PYYAML: std::sync::OnceLock<()> = std::sync::OnceLock::new();
    let python = python_venv("opencv-headless", "opencv-python-headless");
    PYYAML.get_or_init(|| {
        run(
            Command::new(&python).args(["-m", "pip", "install", "--quiet", "pyyaml"]),
            "pip install pyyaml",
        );
    });
    python
}

/// OpenCV reads `opencv/NAME.yml` and PyYAML `ros/NAME.yaml` beside `calibration_file` for every
/// camera, and `cv2.projectPoints` with either file's intrinsics projects points around the table
/// as `cameras` do (`tests/python/opencv_ros_read_calibration.py`).
fn opencv_and_ros_read(
    cameras: &[Camera],
    calibration_file: &std::path::Path,
    dir: &std::path::Path,
) {
    let folder = calibration_file.parent().unwrap_or(dir);
    let points = [
        Point3::new(0.0, 0.0, 0.3),
        Point3::new(0.1, -0.05, 0.4),
        Point3::new(-0.12, 0.08, 0.25),
        Point3::new(0.2, 0.15, 0.0),
    ];
    let entries: Vec<serde_json::Value> = cameras
        .iter()
        .map(|cam| {
            let stem = interop::file_stem(&cam.name).unwrap_or_else(|e| panic!("{e}"));
            let pixels: Vec<[f64; 2]> = points
                .iter()
                .map(|p| {
                    let px = cam
                        .project_world(p)
                        .unwrap_or_else(|e| panic!("{}: {e}", cam.name));
                    [px.x, px.y]
                })
                .collect();
            serde_json::json!({
                "name": cam.name,
                "opencv": folder.join("opencv").join(format!("{stem}.yml")),
                "ros": folder.join("ros").join(format!("{stem}.yaml")),
                "width": cam.intrinsics.width,
                "height": cam.intrinsics.height,
                "pixels": pixels,
            })
        })
        .collect();
    let expected = dir.join("expected_opencv_ros.json");
    let json = serde_json::json!({
        "points": points.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        "cameras": entries,
    });
    std::fs::write(&expected, json.to_string()).unwrap_or_else(|e| panic!("{e}"));
    let output = Command::new(opencv_python())
        .arg(workspace_root().join("tests/python/opencv_ros_read_calibration.py"))
        .arg(&expected)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{stdout}");
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let summary = format!("{} passed, 0 failed", 2 * cameras.len());
    assert!(stdout.contains(&summary), "{stdout}");
}

/// aniposelib loads `toml` and projects points around the table as `cameras` do.
fn loads_and_projects(cameras: &[Camera], toml: &std::path::Path, dir: &std::path::Path) {
    let points: Vec<Point3<f64>> = vec![
        Point3::new(0.0, 0.0, 0.3),
        Point3::new(0.1, -0.05, 0.4),
        Point3::new(-0.12, 0.08, 0.25),
    ];
    let mut pixels = Vec::new();
    for cam in cameras {
        let per_camera: Vec<[f64; 2]> = points
            .iter()
            .map(|p| {
                let px = cam
                    .project_world(p)
                    .unwrap_or_else(|e| panic!("{}: {e}", cam.name));
                assert!(
                    cam.intrinsics.contains(&px),
                    "{} does not see {p:?}",
                    cam.name
                );
                [px.x, px.y]
            })
            .collect();
        pixels.push(per_camera);
    }
    let expected = dir.join("expected.json");
    let json = format!(
        "{{\"names\": {:?}, \"points\": {:?}, \"pixels\": {:?}}}",
        cameras.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
        points.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        pixels
    );
    std::fs::write(&expected, json).unwrap_or_else(|e| panic!("{e}"));

    let script = workspace_root().join("tests/python/aniposelib_loads_calibration.py");
    let output = Command::new(python_venv("aniposelib", "aniposelib"))
        .arg(&script)
        .arg(toml)
        .arg(&expected)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let summary = format!("{} passed, 0 failed", cameras.len());
    assert!(stdout.contains(&summary), "{stdout}");
}
