//! The log's Foxglove messages validate against Foxglove's published schemas: read with the
//! stock Python `mcap` reader (`pip install mcap jsonschema` in a virtualenv under the target
//! folder, once) and checked against the JSON Schemas of the `@foxglove/schemas` npm package
//! (`npm pack`, once), by `tests/python/check_foxglove_log.py`.

use std::path::{Path, PathBuf};
use std::process::Command;

use calibration::camera::{Camera, Intrinsics};
use episode::{
    ActionRecord, ArmStateRecord, CameraFrameRecord, EpisodeKind, EpisodeMeta, EpisodeStatus,
    EpisodeWriter, EventRecord, FrameSetRecord, HandStateRecord, ImageOptions, MarkerRecord,
    ObjectPoseRecord, ObjectsRecord, PoseRecord, Topic, TruthRecord, VideoRecorder,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use opencv::prelude::*;
use rig_tests::{profile_dir, run, workspace_root};

/// The published schemas' package version the log's vendored copies come from.
const SCHEMAS: &str = "@foxglove/schemas@2.1.0";
const REQUIREMENTS: [&str; 2] = ["mcap", "jsonschema"];

/// A virtualenv with the stock MCAP reader and a JSON Schema validator, made once.
fn python() -> PathBuf {
    static MAKING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _making = MAKING
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let venv = profile_dir().join("python").join("foxglove-check");
    let python = venv.join("bin").join("python");
    let marker = venv.join(".installed");
    let wanted = REQUIREMENTS.join(" ");
    if !std::fs::read_to_string(&marker).is_ok_and(|r| r == wanted) {
        run(
            Command::new("python3")
                .args(["-m", "venv", "--clear"])
                .arg(&venv),
            "python3 -m venv",
        );
        run(
            Command::new(&python)
                .args(["-m", "pip", "install", "--quiet"])
                .args(REQUIREMENTS),
            "pip install mcap jsonschema",
        );
        std::fs::write(&marker, &wanted).unwrap_or_else(|e| panic!("{e}"));
    }
    python
}

/// `@foxglove/schemas` as published, fetched once with npm.
fn published_schemas() -> PathBuf {
    static FETCHING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _fetching = FETCHING
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = profile_dir().join("npm");
    let tarball = dir.join("foxglove-schemas-2.1.0.tgz");
    if !tarball.is_file() {
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        run(
            Command::new("npm")
                .args(["pack", "--silent", SCHEMAS, "--pack-destination"])
                .arg(&dir),
            "npm pack @foxglove/schemas (needs npm: scripts/setup.sh)",
        );
    }
    tarball
}

/// What the checker says of each log, one JSON object per log.
fn check(logs: &[&Path]) -> Vec<serde_json::Value> {
    let output = Command::new(python())
        .arg(workspace_root().join("tests/python/check_foxglove_log.py"))
        .arg(published_schemas())
        .args(logs)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python: {e}"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "the Foxglove check failed: {stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

fn meta() -> EpisodeMeta {
    EpisodeMeta {
        name: "teleop-foxglove".into(),
        kind: EpisodeKind::Teleop,
        task: "pick up the bottle".into(),
        objects: vec!["bottle".into()],
        cameras: vec!["cam00".into(), "cam01".into()],
        fps: 30.0,
        width: 320,
        height: 240,
        started_unix_ms: 0,
        status: EpisodeStatus::Recording,
        outcome: None,
        frame_sets: 0,
        duration_s: 0.0,
        simulated: false,
        t_world_pelvis: None,
        notes: Vec::new(),
    }
}

fn pose(x: f64, angle: f64) -> PoseRecord {
    PoseRecord::from_isometry(&Isometry3::from_parts(
        Translation3::new(x, 0.1, 0.4),
        UnitQuaternion::from_euler_angles(0.0, 0.0, angle),
    ))
}

fn cameras() -> Vec<Camera> {
    (0..2)
        .map(|i| {
            let mut intrinsics = Intrinsics::ideal(320, 240, 300.0 + 10.0 * i as f64);
            intrinsics.distortion.k1 = -0.1;
            Camera {
                name: format!("cam{i:02}"),
                intrinsics,
                t_cam_world: Isometry3::from_parts(
                    Translation3::new(0.3 * i as f64, 0.0, 1.5),
                    UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
                ),
            }
        })
        .collect()
}

fn gradient(k: u64) -> Mat {
    let mut image = Mat::new_rows_cols_with_default(
        240,
        320,
        opencv::core::CV_8UC3,
        opencv::core::Scalar::all(0.0),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    opencv::imgproc::circle(
        &mut image,
        opencv::core::Point::new(40 + 4 * k as i32, 120),
        30,
        opencv::core::Scalar::new(40.0, 200.0, 90.0, 0.0),
        -1,
        opencv::imgproc::LINE_8,
        0,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    image
}

/// The arm, the hand and the action sent at `t`, as the teleop loop records them.
fn write_robot(writer: &mut EpisodeWriter, tr: f64) {
    let arm = ArmStateRecord {
        t: tr,
        joints: [0.1, 0.2 + tr, 0.3, 0.4, 0.5, 0.6],
        tcp: pose(0.4, tr),
    };
    writer
        .write(Topic::ArmState, tr, &arm)
        .unwrap_or_else(|e| panic!("{e}"));
    let action = ActionRecord {
        t: tr,
        wrist: pose(0.4, tr),
        hand: vec![0.1 * tr; 16],
        clamped: false,
    };
    writer
        .write(Topic::Action, tr, &action)
        .unwrap_or_else(|e| panic!("{e}"));
    let hand = HandStateRecord {
        t: tr,
        positions: vec![0.1 * tr; 16],
        velocities: vec![0.1; 16],
    };
    writer
        .write(Topic::HandState, tr, &hand)
        .unwrap_or_else(|e| panic!("{e}"));
}

/// A teleop episode with every record the rig writes, cameras' calibrations, the robot's base
/// and images at 10 Hz, on the wall clock; returns its directory.
fn teleop_episode(root: &Path) -> PathBuf {
    let mut writer =
        EpisodeWriter::create(root, meta(), 0).unwrap_or_else(|e| panic!("create: {e}"));
    let dir = writer.dir().to_owned();
    writer
        .write_cameras(&cameras())
        .unwrap_or_else(|e| panic!("{e}"));
    writer
        .write_robot_base(&Isometry3::translation(0.0, -0.5, 0.0))
        .unwrap_or_else(|e| panic!("{e}"));
    let sink = writer
        .image_sink(ImageOptions {
            rate_hz: 10.0,
            jpeg_quality: 80,
        })
        .unwrap_or_else(|e| panic!("{e}"));
    let mut videos: Vec<VideoRecorder> = ["cam00", "cam01"]
        .iter()
        .map(|c| {
            VideoRecorder::create(&episode::video_path(&dir, c), 30.0, 320, 240)
                .unwrap_or_else(|e| panic!("{e}"))
                .with_images(sink.clone(), c)
        })
        .collect();
    for k in 0..30u64 {
        let t = k as f64 / 30.0;
        // The robot at 240 Hz between frame-sets.
        for j in 0..8 {
            write_robot(&mut writer, t + j as f64 / 240.0);
        }
        let frames = videos
            .iter_mut()
            .map(|v| {
                let video_frame = v.write(&gradient(k)).unwrap_or_else(|e| panic!("{e}"));
                Some(CameraFrameRecord {
                    video_frame,
                    received_s: t,
                    markers: vec![MarkerRecord {
                        id: 5,
                        corners: [[20.0, 20.0], [60.0, 20.0], [60.0, 60.0], [20.0, 60.0]],
                    }],
                })
            })
            .collect();
        let set = FrameSetRecord {
            index: k,
            pulse: k,
            t,
            frames,
        };
        writer
            .write(Topic::FrameSet, t, &set)
            .unwrap_or_else(|e| panic!("{e}"));
        let objects = ObjectsRecord {
            index: k,
            t,
            objects: vec![ObjectPoseRecord {
                name: "bottle".into(),
                pose: (k % 10 != 9).then(|| pose(0.2 + 0.01 * k as f64, 0.0)),
                cameras: 2,
                rms_px: Some(0.4),
                lost_reason: None,
            }],
        };
        writer
            .write(Topic::Objects, t, &objects)
            .unwrap_or_else(|e| panic!("{e}"));
        let truth = TruthRecord {
            index: k,
            t,
            objects: vec![pose(0.2 + 0.01 * k as f64, 0.0)],
        };
        writer
            .write(Topic::Truth, t, &truth)
            .unwrap_or_else(|e| panic!("{e}"));
        writer.maybe_flush().unwrap_or_else(|e| panic!("{e}"));
    }
    let event = EventRecord {
        t: 0.9,
        text: "deadman released: holding".into(),
    };
    writer
        .write(Topic::Event, 0.9, &event)
        .unwrap_or_else(|e| panic!("{e}"));
    for v in videos {
        v.finish().unwrap_or_else(|e| panic!("{e}"));
    }
    writer
        .finish(EpisodeStatus::Complete, None, Vec::new())
        .unwrap_or_else(|e| panic!("finish: {e}"));
    dir
}

fn count(summary: &serde_json::Value, topic: &str, schema: &str) -> u64 {
    let entry = &summary["topics"][topic];
    assert_eq!(entry[0], schema, "{topic} in {summary}");
    entry[1].as_u64().unwrap_or(0)
}

#[test]
fn every_foxglove_message_validates_against_the_published_schemas() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let teleop = teleop_episode(root.path());
    // And a recording of the simulated rig as `rig record mocap --sim` makes it (its own
    // clock: the stepped capture is computed, not captured).
    let config = simrig::pipeline::SimCaptureConfig {
        cameras: 3,
        seconds: 1.0,
        task: Some((sim::objects::ObjectKind::Bottle, 5)),
        ..simrig::pipeline::SimCaptureConfig::default()
    };
    let settings = capture::pipeline::RecordSettings {
        root: root.path().to_owned(),
        name: "mocap-sim".into(),
        min_free_bytes: 0,
        outcome: None,
        video_codec: Default::default(),
        log_images: None,
    };
    simrig::pipeline::run_sim(&config, Some(&settings), &mut |_| {
        capture::pipeline::Control::Continue
    })
    .unwrap_or_else(|e| panic!("{e:#}"));
    let mocap = root.path().join("mocap-sim");
    let summaries = check(&[&teleop.join("log.mcap"), &mocap.join("log.mcap")]);
    for summary in &summaries {
        eprintln!("{summary}");
    }
    let teleop = &summaries[0];
    let fox = |topic, schema| count(teleop, topic, schema);
    assert_eq!(
        fox("/cameras/cam00/calibration", "foxglove.CameraCalibration"),
        1
    );
    assert_eq!(
        fox("/cameras/cam01/calibration", "foxglove.CameraCalibration"),
        1
    );
    assert_eq!(fox("/tf/cameras", "foxglove.FrameTransforms"), 1);
    assert_eq!(fox("/tf/robot_base", "foxglove.FrameTransforms"), 1);
    // 1 s at 10 Hz per camera, each with its markers.
    assert_eq!(fox("/cameras/cam01/image", "foxglove.CompressedImage"), 10);
    assert_eq!(
        fox("/cameras/cam01/markers", "foxglove.ImageAnnotations"),
        10
    );
    // 27 of 30 frame-sets tracked the bottle.
    assert_eq!(fox("/objects/bottle/pose", "foxglove.PoseInFrame"), 27);
    assert_eq!(fox("/tf/objects", "foxglove.FrameTransforms"), 27);
    assert_eq!(fox("/truth/poses", "foxglove.PosesInFrame"), 30);
    // The robot at 240 Hz for 1 s, in Foxglove at 50 Hz (every 5th report: 48).
    for topic in [
        "/robot/arm/joints",
        "/robot/hand/joints",
        "/robot/action/hand",
    ] {
        let n = fox(topic, "foxglove.JointStates");
        assert!((45..=51).contains(&n), "{topic}: {n}");
    }
    assert!(fox("/tf/robot", "foxglove.FrameTransforms") >= 45);
    assert!(fox("/robot/action/flange", "foxglove.PoseInFrame") >= 45);
    assert_eq!(fox("/log", "foxglove.Log"), 1);
    // Real start time: the wall clock, this century.
    let started = teleop["first_log_time_ns"].as_u64().unwrap_or(0);
    assert!(started > 1_700_000_000_000_000_000, "{teleop}");
    assert!(
        teleop["metadata"]["episode"]["clock"]
            .as_str()
            .is_some_and(|c| c.starts_with("wall")),
        "{teleop}"
    );
    // The simulated capture: its objects and truth in Foxglove's schemas, its own clock said so.
    let mocap = &summaries[1];
    assert!(
        count(mocap, "/truth/poses", "foxglove.PosesInFrame") > 0,
        "{mocap}"
    );
    assert!(
        count(mocap, "/tf/objects", "foxglove.FrameTransforms") > 0,
        "{mocap}"
    );
    assert!(
        mocap["metadata"]["episode"]["clock"]
            .as_str()
            .is_some_and(|c| c.starts_with("simulated")),
        "{mocap}"
    );
}
