//! `rig detect`, `rig calibrate`, `rig track` and `rig board render` as a user runs them, on
//! images from the synthetic renderer.

use std::path::Path;
use std::process::{Command, Output};

use calibration::board::{Board, CharucoBoard, Dictionary};
use calibration::camera::{Camera, Distortion, Intrinsics};
use calibration::render::{RenderSettings, Renderer, Surface};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn rig(args: &[&str]) -> Output {
    match Command::new(env!("CARGO_BIN_EXE_rig")).args(args).output() {
        Ok(output) => output,
        Err(e) => panic!("cannot run rig: {e}"),
    }
}

fn ok(output: &Output) -> String {
    assert!(
        output.status.success(),
        "rig failed: {}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn fails_naming(output: &Output, names: &[&str]) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success(),
        "rig should have failed: {}",
        String::from_utf8_lossy(&output.stdout)
    );
    for name in names {
        assert!(
            stderr.contains(name),
            "the message should name {name:?}: {stderr}"
        );
    }
}

fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"))
}

fn s(path: &Path) -> &str {
    path.to_str()
        .unwrap_or_else(|| panic!("non-UTF-8 path {}", path.display()))
}

const BOARD: &str = "kind = \"charuco\"\nsquares_x = 5\nsquares_y = 7\nsquare_length = 0.04\nmarker_length = 0.03\ndictionary = \"DICT_6X6_250\"\n";

fn board() -> Board {
    Board::Charuco(CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square_length: 0.04,
        marker_length: 0.03,
        dictionary: Dictionary::Dict6x6_250,
    })
}

fn camera(name: &str) -> Camera {
    Camera {
        name: name.into(),
        intrinsics: Intrinsics {
            width: 960,
            height: 600,
            fx: 700.0,
            fy: 700.0,
            cx: 481.0,
            cy: 298.5,
            distortion: Distortion {
                k1: -0.08,
                k2: 0.02,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
        },
        t_cam_world: Isometry3::identity(),
    }
}

#[test]
fn a_rendered_board_prints_and_is_detected() {
    let dir = tempdir();
    let board_file = dir.path().join("board.toml");
    std::fs::write(&board_file, BOARD).unwrap_or_else(|e| panic!("{e}"));
    let png = dir.path().join("board.png");
    let printed = ok(&rig(&[
        "board",
        "render",
        s(&board_file),
        "--dpi",
        "100",
        "--out",
        s(&png),
    ]));
    assert!(printed.contains("at 100 dpi"), "{printed}");
    let json = ok(&rig(&[
        "detect",
        "--dictionary",
        "DICT_6X6_250",
        "--json",
        s(&png),
    ]));
    let v: serde_json::Value =
        serde_json::from_str(&json).unwrap_or_else(|e| panic!("{e}: {json}"));
    let markers = v[0]["markers"].as_array().cloned().unwrap_or_default();
    let mut ids: Vec<u64> = markers.iter().filter_map(|m| m["id"].as_u64()).collect();
    ids.sort_unstable();
    assert_eq!(ids, (0..17).collect::<Vec<_>>(), "{json}");
    assert_eq!(markers[0]["corners"].as_array().map(Vec::len), Some(4));
    assert_eq!(v[0]["image"].as_str(), Some(s(&png)));
}

#[test]
fn detect_names_an_unreadable_image() {
    let dir = tempdir();
    let bad = dir.path().join("notes.png");
    std::fs::write(&bad, "not an image").unwrap_or_else(|e| panic!("{e}"));
    fails_naming(
        &rig(&["detect", "--dictionary", "tag36h11", s(&bad)]),
        &["notes.png"],
    );
    fails_naming(
        &rig(&["detect", "--dictionary", "DICT_9X9_1", s(&bad)]),
        &["DICT_9X9_1"],
    );
}

/// 24 views of the board in front of one camera, written as PNGs into `dir`.
fn write_intrinsic_views(dir: &Path) {
    let cam = camera("left");
    let mut renderer = Renderer::new();
    let centre = Vector3::new(0.1, 0.14, 0.0);
    for k in 0..24 {
        let a = k as f64;
        let z = 0.45 + 0.1 * (a * 0.7).sin();
        let position = Vector3::new(0.12 * (a * 1.3).sin(), 0.08 * (a * 0.9).cos(), z);
        let rotation = UnitQuaternion::from_euler_angles(
            0.5 * (a * 0.8).sin(),
            0.5 * (a * 1.1).cos(),
            a * 0.4,
        );
        let pose =
            Isometry3::from_parts(Translation3::from(position - rotation * centre), rotation);
        let image = renderer
            .render(
                &cam,
                &[Surface::board(&board(), pose, 60, 0.01).unwrap_or_else(|e| panic!("{e}"))],
                &RenderSettings::default(),
                k,
            )
            .unwrap_or_else(|e| panic!("{e}"));
        calibration::images::save(&dir.join(format!("{k:03}.png")), &image)
            .unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn intrinsics_are_calibrated_from_a_folder() {
    let dir = tempdir();
    let images = dir.path().join("left");
    write_intrinsic_views(&images);
    let board_file = dir.path().join("board.toml");
    std::fs::write(&board_file, BOARD).unwrap_or_else(|e| panic!("{e}"));
    let out = dir.path().join("left.toml");
    let calibrate = [
        "calibrate",
        "intrinsics",
        "--board",
        s(&board_file),
        "--images",
        s(&images),
        "--out",
        s(&out),
    ];
    let printed = ok(&rig(&calibrate));
    assert!(printed.contains("left: fx"), "{printed}");
    let (cams, _) = calibration::aniposelib::load(&out).unwrap_or_else(|e| panic!("{e}"));
    let k = cams[0].intrinsics;
    assert_eq!(
        (cams[0].name.as_str(), k.width, k.height),
        ("left", 960, 600)
    );
    assert!(
        (k.fx / 700.0 - 1.0).abs() < 0.005 && (k.cx - 481.0).abs() < 2.0,
        "{k:?}"
    );
    // With --json: the same calibration as JSON on stdout, the files it wrote listed.
    let output = rig(&[&calibrate[..], &["--json"]].concat());
    let summary: serde_json::Value = serde_json::from_slice(&output.stdout)
        .unwrap_or_else(|e| panic!("stdout is not JSON ({e}): {}", ok(&output)));
    assert_eq!(summary["camera"]["name"], "left", "{summary}");
    assert_eq!(summary["camera"]["intrinsics"]["fx"].as_f64(), Some(k.fx));
    // The aniposelib file, the OpenCV and ROS files, the coverage map.
    assert_eq!(
        summary["files"].as_array().map(Vec::len),
        Some(4),
        "{summary}"
    );
    assert!(out.with_extension("coverage.png").is_file());
    // Each parameter with its standard deviation, and what chose the distortion model.
    let sigma_fx = summary["sigma"]["fx"].as_f64().unwrap_or(f64::NAN);
    assert!(sigma_fx > 0.0 && sigma_fx < 0.01 * k.fx, "{summary}");
    assert!(summary["model"]["reason"].is_string(), "{summary}");
    assert!(summary["warnings"].is_array(), "{summary}");
    assert!(String::from_utf8_lossy(&output.stderr).contains("left: fx"));
    // An empty folder and a folder of blank images are named.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap_or_else(|e| panic!("{e}"));
    fails_naming(
        &rig(&[
            "calibrate",
            "intrinsics",
            "--board",
            s(&board_file),
            "--images",
            s(&empty),
            "--out",
            s(&out),
        ]),
        &["empty", "no images"],
    );
    let blank = dir.path().join("blank");
    let grey = Renderer::new()
        .render(&camera("blank"), &[], &RenderSettings::default(), 1)
        .unwrap_or_else(|e| panic!("{e}"));
    for k in 0..3 {
        calibration::images::save(&blank.join(format!("{k}.png")), &grey)
            .unwrap_or_else(|e| panic!("{e}"));
    }
    fails_naming(
        &rig(&[
            "calibrate",
            "intrinsics",
            "--board",
            s(&board_file),
            "--images",
            s(&blank),
            "--out",
            s(&out),
        ]),
        &["blank", "found in none"],
    );
}

#[test]
fn calibrate_cameras_names_the_camera_with_mismatched_images() {
    let dir = tempdir();
    let images = dir.path().join("rig");
    write_intrinsic_views(&images.join("cam0"));
    write_intrinsic_views(&images.join("cam1"));
    let small = Renderer::new()
        .render(
            &Camera {
                intrinsics: Intrinsics::ideal(640, 480, 500.0),
                ..camera("small")
            },
            &[],
            &RenderSettings::default(),
            1,
        )
        .unwrap_or_else(|e| panic!("{e}"));
    calibration::images::save(&images.join("cam1").join("005.png"), &small)
        .unwrap_or_else(|e| panic!("{e}"));
    let board_file = dir.path().join("board.toml");
    std::fs::write(&board_file, BOARD).unwrap_or_else(|e| panic!("{e}"));
    let out = dir.path().join("calibration.toml");
    fails_naming(
        &rig(&[
            "calibrate",
            "cameras",
            "--board",
            s(&board_file),
            "--images",
            s(&images),
            "--out",
            s(&out),
        ]),
        &["cam1", "005.png", "640 × 480"],
    );
    let missing = dir.path().join("nowhere.toml");
    fails_naming(
        &rig(&[
            "calibrate",
            "cameras",
            "--board",
            s(&missing),
            "--images",
            s(&images),
            "--out",
            s(&out),
        ]),
        &["nowhere.toml"],
    );
}

#[test]
fn an_object_is_tracked_frame_by_frame_and_reported_lost() {
    let dir = tempdir();
    // Four cameras around a marker cube; the truth calibration is what `track` reads.
    let cameras: Vec<Camera> = calibration::synthetic::ring_rig(4, 1.2, 960, 600, 800.0, 2);
    calibration::aniposelib::save(
        &dir.path().join("calibration.toml"),
        &cameras,
        &Default::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let model = calibration::synthetic::marker_cube(0.1, 0.07, Dictionary::Dict4x4_50, 0);
    let object = dir.path().join("cube.toml");
    std::fs::write(&object, model.to_toml().unwrap_or_else(|e| panic!("{e}")))
        .unwrap_or_else(|e| panic!("{e}"));
    let truth: Vec<Isometry3<f64>> = (0..3)
        .map(|f| {
            Isometry3::new(
                Vector3::new(0.05 * f as f64, -0.03, 0.2),
                Vector3::new(0.1, 0.2, 0.3 * f as f64),
            )
        })
        .collect();
    let mut renderer = Renderer::new();
    for (f, pose) in truth.iter().enumerate() {
        let scene = calibration::synthetic::object_surfaces(&model, 0.1, pose)
            .unwrap_or_else(|e| panic!("{e}"));
        for cam in &cameras {
            let image = renderer
                .render(cam, &scene, &RenderSettings::default(), f as u64)
                .unwrap_or_else(|e| panic!("{e}"));
            calibration::images::save(
                &dir.path()
                    .join("images")
                    .join(&cam.name)
                    .join(format!("{f:03}.png")),
                &image,
            )
            .unwrap_or_else(|e| panic!("{e}"));
        }
    }
    // A fourth instant with the cube gone.
    for cam in &cameras {
        let image = renderer
            .render(cam, &[], &RenderSettings::default(), 9)
            .unwrap_or_else(|e| panic!("{e}"));
        calibration::images::save(
            &dir.path().join("images").join(&cam.name).join("003.png"),
            &image,
        )
        .unwrap_or_else(|e| panic!("{e}"));
    }
    let printed = ok(&rig(&[
        "track",
        "--calibration",
        s(&dir.path().join("calibration.toml")),
        "--object",
        s(&object),
        "--images",
        s(&dir.path().join("images")),
    ]));
    let lines: Vec<serde_json::Value> = printed
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), 4, "{printed}");
    for (line, pose) in lines.iter().zip(&truth) {
        assert_eq!(line["status"], "tracked", "{line}");
        let p: Vec<f64> = line["position"]
            .as_array()
            .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
            .unwrap_or_default();
        let error = (Vector3::new(p[0], p[1], p[2]) - pose.translation.vector).norm();
        assert!(error < 1e-3, "{line}: {error} m off");
    }
    assert_eq!(lines[3]["status"], "lost", "{}", lines[3]);
    assert!(
        lines[3]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("cube"))
    );
}
