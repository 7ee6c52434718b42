//! A calibration written by the rig loads in aniposelib (`pip install aniposelib` in a virtualenv
//! under the target folder, once) and projects points exactly as the rig's camera model does.

use std::process::Command;

use calibration::aniposelib::{Metadata, save};
use calibration::camera::{Camera, Distortion, Intrinsics};
use nalgebra::{Isometry3, Point3, Vector3};
use rig_tests::{python_venv, workspace_root};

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
    let points: Vec<Point3<f64>> = vec![
        Point3::new(0.0, 0.0, 0.3),
        Point3::new(0.1, -0.05, 0.4),
        Point3::new(-0.12, 0.08, 0.25),
    ];
    let mut pixels = Vec::new();
    for cam in &cameras {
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
    let expected = dir.path().join("expected.json");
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
        .arg(&toml)
        .arg(&expected)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("4 passed, 0 failed"), "{stdout}");
}
