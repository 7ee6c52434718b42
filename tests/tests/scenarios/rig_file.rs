//! A capture described by a rig file, as on a real rig: cameras from image folders (the replay
//! source, image k of every folder one frame-set), the calibration from an aniposelib file, the
//! object from its TOML model. The episode's poses are checked against the path the
//! images were rendered along.

use std::fmt::Write as _;
use std::path::Path;

use calibration::render::{RenderSettings, Renderer};
use calibration::tracking::ObjectModel;
use capture::pipeline::{Control, RecordSettings};
use episode::Episode;
use nalgebra::{Isometry3, Vector3};
use rig_tests::asset;

const FRAMES: usize = 12;
const FPS: f64 = 30.0;

fn path(t: f64) -> Isometry3<f64> {
    Isometry3::new(
        Vector3::new(0.1 * t, -0.05 * t, 0.12),
        Vector3::new(0.2, 0.1 * t, 0.4 * t),
    )
}

fn write_rig(dir: &Path, extra: &str) -> std::path::PathBuf {
    let cameras = calibration::synthetic::ring_rig(5, 1.8, 640, 480, 450.0, 3);
    calibration::aniposelib::save(
        &dir.join("calibration.toml"),
        &cameras,
        &calibration::aniposelib::Metadata {
            adjusted: true,
            error: 0.1,
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let model_path = asset("objects/marker_cube.toml");
    let model = ObjectModel::load(&model_path).unwrap_or_else(|e| panic!("{e}"));
    let mut renderer = Renderer::new();
    let mut file = format!(
        "calibration = \"calibration.toml\"\nobjects = [{:?}]\ntask = \"move the cube\"\nfps = {FPS}\n{extra}\n",
        model_path.display().to_string()
    );
    for camera in &cameras {
        let folder = dir.join("images").join(&camera.name);
        for k in 0..FRAMES {
            let surfaces =
                calibration::synthetic::object_surfaces(&model, 0.1, &path(k as f64 / FPS))
                    .unwrap_or_else(|e| panic!("{e}"));
            let image = renderer
                .render(camera, &surfaces, &RenderSettings::default(), k as u64)
                .unwrap_or_else(|e| panic!("{e}"));
            calibration::images::save(&folder.join(format!("{k:03}.png")), &image)
                .unwrap_or_else(|e| panic!("{e}"));
        }
        let _ = write!(
            file,
            "\n[[cameras]]\nname = \"{}\"\nsource = \"folder:images/{}\"\n",
            camera.name, camera.name
        );
    }
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, file).unwrap_or_else(|e| panic!("{e}"));
    rig
}

#[test]
fn a_rig_file_of_replayed_cameras_records_the_object_it_saw() {
    let report = record_replay("", "replayed in step");
    assert_eq!(report.partial_sets, 0);
}

/// Each folder at its rate, as free-running cameras: frames grouped by their timestamps. On a
/// loaded machine a camera may miss a set's latency budget: its frame is counted late, and the
/// set leaves without it.
#[test]
fn a_realtime_replay_is_grouped_by_timestamp() {
    let report = record_replay("replay = \"realtime\"", "free-running");
    for counts in &report.counts {
        assert_eq!(counts.delivered + counts.late, FRAMES as u64, "{counts:?}");
    }
}

fn record_replay(extra: &str, mode: &str) -> capture::pipeline::CaptureReport {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let rig_file = write_rig(dir.path(), extra);
    let pipeline = rigfile::load(&rig_file, None).unwrap_or_else(|e| panic!("{e:#}"));
    let title = capture::pipeline::pipeline_title(&pipeline);
    assert!(title.contains(mode), "{title}");
    let settings = RecordSettings {
        root: dir.path().join("episodes"),
        name: "replayed".into(),
        min_free_bytes: 0,
        outcome: None,
        video_codec: Default::default(),
        log_images: None,
    };
    let report = capture::pipeline::run(pipeline, Some(&settings), &mut |_| Control::Continue)
        .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(report.sets, FRAMES as u64, "{report:?}");
    let episode =
        Episode::load(&dir.path().join("episodes/replayed")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(episode.meta.task, "move the cube");
    assert!(!episode.meta.simulated && episode.truth.is_empty());
    assert_eq!(episode.objects.len(), FRAMES);
    let mut tracked = 0;
    for (k, objects) in episode.objects.iter().enumerate() {
        // The replay's timestamps are k / fps: the set's time is its frames' time.
        assert!(
            (objects.t - k as f64 / FPS).abs() < 1e-9,
            "set {k} at {}",
            objects.t
        );
        let Some(pose) = objects.objects[0].pose else {
            continue;
        };
        tracked += 1;
        // One small marker in one camera leaves the depth poorly determined: judge poses that
        // two or more cameras saw.
        if objects.objects[0].cameras < 2 {
            continue;
        }
        let error =
            (pose.isometry().translation.vector - path(k as f64 / FPS).translation.vector).norm();
        assert!(
            error < 3e-3,
            "frame-set {k}: {error} m off; its frames {:?}, seen by {} cameras",
            episode.frame_sets[k]
                .frames
                .iter()
                .map(|f| f.as_ref().map(|f| f.video_frame))
                .collect::<Vec<_>>(),
            objects.objects[0].cameras
        );
    }
    // A partial set may lose the cube; a complete one does not.
    assert!(
        tracked as u64 + report.partial_sets >= FRAMES as u64,
        "tracked {tracked}"
    );
    report
}

#[test]
fn a_rig_file_naming_a_camera_the_calibration_lacks_is_refused() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let rig_file = write_rig(dir.path(), "");
    let text = std::fs::read_to_string(&rig_file).unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(
        &rig_file,
        text.replace("name = \"cam04\"", "name = \"cam17\""),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let error = rigfile::load(&rig_file, None)
        .err()
        .unwrap_or_else(|| panic!("cam17 is not calibrated"));
    let message = format!("{error:#}");
    assert!(
        message.contains("cam17") && message.contains("calibration"),
        "{message}"
    );
}

#[test]
fn a_rig_file_with_a_robot_records_a_teleop_episode() {
    // The arm: its emulator over TCP; the hand: the Allegro emulator (no CAN on this machine);
    // the glove: its emulator streaming to the rig file's address.
    let robot = rig_tests::EmulatedRobot::start();
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let rig_file = write_rig(
        dir.path(),
        &format!("replay = \"realtime\"\n{}", robot.sections("emulated")),
    );
    let mut args = rig::cli::RecordTeleopArgs::simulated(
        dir.path().join("episodes"),
        Some("teleop".into()),
        1.0,
    );
    args.sim = false;
    args.config = Some(rig_file);
    args.teleop.deadman = Some(rig::cli_values::DeadmanArg::None);
    let mut out = Vec::new();
    rig::commands::record::teleop(&args, &mut out).unwrap_or_else(|e| panic!("{e:#}"));
    let text = String::from_utf8_lossy(&out);
    println!("{text}");
    assert!(text.contains("arm errors 0"), "{text}");
    let episode =
        Episode::load(&dir.path().join("episodes/teleop")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(episode.meta.kind, episode::EpisodeKind::Teleop);
    assert!(!episode.meta.simulated);
    assert_eq!(episode.frame_sets.len(), FRAMES);
    // The folders replay 0.4 s at 30 Hz: the actions sent meanwhile, at 250 Hz.
    let span = episode.frame_sets.last().map(|s| s.t).unwrap_or(0.0);
    let during = episode.actions.iter().filter(|a| a.t <= span).count();
    assert!(during as f64 > 150.0 * span, "{during} actions in {span} s");
    assert!(!episode.arm_states.is_empty() && !episode.hand_states.is_empty());
    assert!(episode.objects.iter().any(|o| o.objects[0].pose.is_some()));
}
