//! Camera sources (a video file through OpenCV's VideoCapture, an image folder, synthetic
//! cameras) and frame-set assembly driven by the trigger box emulator.

use std::time::{Duration, Instant};

use calibration::render::{RenderSettings, Surface};
use drivers::capture::sync::{Assembler, Frame, SyncConfig};
use drivers::capture::{
    Device, DeviceSettings, FolderSource, FrameSource, SyntheticSource, VideoCaptureSource,
};
use drivers::trigger::driver::{PulseEvent, TriggerBox};
use drivers::trigger::emulator::TriggerEmulator;
use nalgebra::{Isometry3, Vector3};
use opencv::prelude::*;

fn synthetic(camera: calibration::camera::Camera, frames: Option<u64>) -> SyntheticSource {
    SyntheticSource::new(camera, RenderSettings::default(), 30.0, frames, 7, |t| {
        let s = t.as_secs_f64();
        let pose = Isometry3::new(Vector3::new(0.1 * s, 0.0, 0.2), Vector3::new(0.0, 0.0, s));
        vec![
            Surface::marker(
                calibration::board::Dictionary::Dict4x4_50,
                3,
                0.08,
                pose,
                10,
            )
            .unwrap_or_else(|e| panic!("{e}")),
        ]
    })
}

#[test]
fn a_video_file_replays_through_videocapture() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("cam00.avi");
    let cameras = calibration::synthetic::ring_rig(1, 1.2, 320, 240, 250.0, 1);
    let mut source = synthetic(cameras[0].clone(), Some(12));
    let fourcc =
        opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap_or_else(|e| panic!("{e}"));
    let mut writer = opencv::videoio::VideoWriter::new(
        &path,
        fourcc,
        30.0,
        opencv::core::Size::new(320, 240),
        false,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        writer.is_opened().unwrap_or(false),
        "OpenCV cannot write MJPG AVI here"
    );
    while let Some(frame) = source.next_frame().unwrap_or_else(|e| panic!("{e}")) {
        writer.write(&frame.image).unwrap_or_else(|e| panic!("{e}"));
    }
    writer.release().unwrap_or_else(|e| panic!("{e}"));
    let mut replay = VideoCaptureSource::open(
        "cam00",
        &Device::Url(path.display().to_string()),
        &DeviceSettings::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let mut count = 0;
    let mut last = None;
    while let Some(frame) = replay.next_frame().unwrap_or_else(|e| panic!("{e}")) {
        assert_eq!(frame.sequence, count);
        assert_eq!((frame.image.cols(), frame.image.rows()), (320, 240));
        if let (Some(previous), Some(t)) = (last, frame.device_time) {
            assert!(t > previous, "{t:?} after {previous:?}");
        }
        last = frame.device_time;
        count += 1;
    }
    assert_eq!(count, 12);
    let missing = VideoCaptureSource::open(
        "cam09",
        &Device::Url(dir.path().join("none.avi").display().to_string()),
        &DeviceSettings::default(),
    );
    let message = missing.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(
        message.contains("cam09") && message.contains("none.avi"),
        "{message}"
    );
}

#[test]
fn an_image_folder_replays_in_name_order() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let cameras = calibration::synthetic::ring_rig(1, 1.2, 320, 240, 250.0, 1);
    let mut source = synthetic(cameras[0].clone(), Some(5));
    while let Some(frame) = source.next_frame().unwrap_or_else(|e| panic!("{e}")) {
        calibration::images::save(
            &dir.path().join(format!("{:04}.png", frame.sequence)),
            &frame.image,
        )
        .unwrap_or_else(|e| panic!("{e}"));
    }
    let mut replay =
        FolderSource::open("cam00", dir.path(), 30.0).unwrap_or_else(|e| panic!("{e}"));
    let mut times = Vec::new();
    while let Some(frame) = replay.next_frame().unwrap_or_else(|e| panic!("{e}")) {
        times.push(frame.device_time.map(|t| t.as_secs_f64()).unwrap_or(-1.0));
    }
    assert_eq!(times.len(), 5);
    assert!((times[4] - 4.0 / 30.0).abs() < 1e-9);
    let empty = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let message = FolderSource::open("cam01", empty.path(), 30.0)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        message.contains("cam01") && message.contains("no images"),
        "{message}"
    );
}

/// Four synthetic cameras exposed by the emulated trigger box: each pulse takes one frame per
/// camera, tagged with the pulse number; the assembler delivers every pulse as one full set.
#[test]
fn trigger_pulses_assemble_full_frame_sets() {
    let emulator = TriggerEmulator::start(4).unwrap_or_else(|e| panic!("{e}"));
    let (mut trigger, _) =
        TriggerBox::open(&emulator.path().to_string_lossy()).unwrap_or_else(|e| panic!("{e}"));
    let pulses = trigger
        .take_pulses()
        .unwrap_or_else(|| panic!("no pulse stream"));
    let mut cameras: Vec<SyntheticSource> =
        calibration::synthetic::ring_rig(4, 1.2, 320, 240, 250.0, 1)
            .into_iter()
            .map(|c| synthetic(c, None))
            .collect();
    let mut assembler: Assembler<Mat> = Assembler::new(4, SyncConfig::default());
    trigger.start(30.0).unwrap_or_else(|e| panic!("{e}"));
    let mut sets = Vec::new();
    let mut seen = 0;
    while seen < 15 {
        let pulse = match pulses.recv_timeout(Duration::from_secs(5)) {
            Ok(PulseEvent::Pulse(p)) => p,
            other => panic!("{other:?}"),
        };
        seen += 1;
        for (c, camera) in cameras.iter_mut().enumerate() {
            let frame = camera
                .next_frame()
                .unwrap_or_else(|e| panic!("{e}"))
                .unwrap_or_else(|| panic!("no frame"));
            sets.extend(assembler.push(Frame {
                camera: c,
                sequence: frame.sequence,
                pulse: Some(pulse.id),
                device_time: frame.device_time,
                received: Instant::now(),
                payload: frame.image,
            }));
        }
    }
    trigger.stop().unwrap_or_else(|e| panic!("{e}"));
    sets.extend(assembler.finish());
    assert_eq!(sets.len(), 15);
    assert!(sets.iter().all(|s| !s.is_partial()));
    assert!(sets.windows(2).all(|w| w[1].key == w[0].key + 1));
    assert!(
        assembler
            .counts()
            .iter()
            .all(|c| c.delivered == 15 && c.late == 0 && c.missing == 0)
    );
}

/// The live pipeline on the simulated rig, every pulse processed: full sets, the bottle, the
/// bowl and the book tracked, the glove's hand at every set.
#[test]
fn the_simulated_capture_tracks_every_frame_set() {
    let config = simrig::pipeline::SimCaptureConfig {
        cameras: 8,
        seconds: 2.0,
        ..simrig::pipeline::SimCaptureConfig::default()
    };
    let report =
        simrig::pipeline::run_sim(&config, None, &mut |_| capture::pipeline::Control::Continue)
            .unwrap_or_else(|e| panic!("{e:#}"));
    let mut out = Vec::new();
    capture::pipeline::print(&config.title(), &report, &mut out).unwrap_or_else(|e| panic!("{e}"));
    println!("{}", String::from_utf8_lossy(&out));
    assert_eq!(report.sets, 60);
    assert_eq!(report.partial_sets, 0);
    assert!(report.worker_drops.iter().all(|&d| d == 0) && report.result_drops == 0);
    assert_eq!(report.objects.len(), 3);
    assert_eq!(report.task_object().name, "bottle");
    for object in &report.objects {
        assert!(
            object.tracked >= 57,
            "{}: lost {}",
            object.name,
            object.lost
        );
        let mut errors = object.position_errors.clone();
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        assert!(
            median < 3e-3,
            "{}: median position error {median} m",
            object.name
        );
    }
    // 120 Hz glove samples decoded through the MVN codec, one hand per frame-set.
    assert!(report.glove_samples >= 235, "{}", report.glove_samples);
    assert_eq!(report.hands, 60);
    assert!(report.max_queue <= 4 * 8);
}

/// A stepped capture processes every pulse however slow its consumer: cameras that render faster
/// than the frame-sets are tracked and logged wait for them instead of overrunning the results
/// queue (which drops the oldest).
#[test]
fn a_stepped_capture_waits_for_a_slow_consumer() {
    let config = simrig::pipeline::SimCaptureConfig {
        cameras: 2,
        width: 320,
        height: 240,
        seconds: 1.0,
        ..simrig::pipeline::SimCaptureConfig::default()
    };
    // A consumer far slower than the cameras: each frame-set takes 40 ms to "log".
    let report = simrig::pipeline::run_sim(&config, None, &mut |_| {
        std::thread::sleep(Duration::from_millis(40));
        capture::pipeline::Control::Continue
    })
    .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(report.result_drops, 0, "{report:?}");
    assert!(report.worker_drops.iter().all(|&d| d == 0), "{report:?}");
    assert_eq!(report.sets, 30, "{report:?}");
    assert_eq!(report.partial_sets, 0);
}

/// The demonstrator's gloved hand and forearm are in the cameras' views of a task demo: while
/// the hand carries the bottle they hide some of its markers from some of the six cameras, and
/// not all of them.
#[test]
fn the_demonstrators_hand_hides_markers_it_is_in_front_of() {
    let demo = simrig::scene::Demonstration::for_task(sim::objects::ObjectKind::Bottle, 200, 10.0);
    let cameras = simrig::pipeline::sim_cameras(6, 640, 480);
    let settings = RenderSettings::default();
    let mut renderer = calibration::render::Renderer::new();
    let mut detector = calibration::markers::detector(
        calibration::board::Dictionary::Dict4x4_50,
        &calibration::markers::DetectorConfig::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let (mut with_hand, mut without) = (0, 0);
    let held: Vec<f64> = (0..20)
        .map(|k| f64::from(k) * 0.5)
        .filter(|&t| demo.grip(t) > 0.99)
        .collect();
    assert!(held.len() >= 4, "the bottle is held at {held:?} s");
    for &t in &held {
        let objects: Vec<Surface> = demo
            .object_poses(t)
            .iter()
            .zip(&demo.scene.objects)
            .flat_map(|(pose, o)| o.surfaces(pose))
            .collect();
        let everything = demo.surfaces(t);
        assert!(everything.len() > objects.len() + 60, "no hand drawn");
        for (c, camera) in cameras.iter().enumerate() {
            let mut seen = |surfaces: &[Surface]| {
                let image = renderer
                    .render(camera, surfaces, &settings, c as u64)
                    .unwrap_or_else(|e| panic!("{e}"));
                detector
                    .detect(&image)
                    .unwrap_or_else(|e| panic!("{e}"))
                    .iter()
                    .filter(|m| m.id < 5)
                    .count()
            };
            with_hand += seen(&everything);
            without += seen(&objects);
        }
    }
    assert!(
        with_hand < without && with_hand > 0,
        "the bottle's markers seen {with_hand} times with the hand in view, {without} without"
    );
}

/// A stepped simulated capture runs on simulated time: the same task demo recorded twice gives
/// the same episode, byte for byte (metadata, log and every camera's video).
#[test]
fn a_stepped_task_capture_is_byte_identical_when_recorded_twice() {
    let config = simrig::pipeline::SimCaptureConfig {
        cameras: 3,
        seconds: 1.0,
        task: Some((sim::objects::ObjectKind::Bottle, 5)),
        ..simrig::pipeline::SimCaptureConfig::default()
    };
    let roots = [(); 2].map(|()| tempfile::tempdir().unwrap_or_else(|e| panic!("{e}")));
    let files: Vec<Vec<(String, Vec<u8>)>> = roots
        .iter()
        .map(|root| {
            let settings = capture::pipeline::RecordSettings {
                root: root.path().to_owned(),
                name: "bottle-mocap-0005".into(),
                min_free_bytes: 0,
                outcome: None,
                video_codec: Default::default(),
                log_images: None,
            };
            let report = simrig::pipeline::run_sim(&config, Some(&settings), &mut |_| {
                capture::pipeline::Control::Continue
            })
            .unwrap_or_else(|e| panic!("{e:#}"));
            assert_eq!(report.episode.map(|m| m.frame_sets), Some(30));
            let dir = root.path().join("bottle-mocap-0005");
            let mut names: Vec<String> = std::fs::read_dir(&dir)
                .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
                .map(|entry| {
                    let entry = entry.unwrap_or_else(|e| panic!("{e}"));
                    entry.file_name().to_string_lossy().into_owned()
                })
                .collect();
            names.sort();
            names
                .into_iter()
                .map(|name| {
                    let bytes =
                        std::fs::read(dir.join(&name)).unwrap_or_else(|e| panic!("{name}: {e}"));
                    (name, bytes)
                })
                .collect()
        })
        .collect();
    let names: Vec<&str> = files[0].iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "cam00.avi",
            "cam01.avi",
            "cam02.avi",
            "episode.json",
            "log.mcap"
        ]
    );
    assert_eq!(files[0].len(), files[1].len());
    for ((name, a), (_, b)) in files[0].iter().zip(&files[1]) {
        assert!(!a.is_empty(), "{name} is empty");
        assert!(
            a == b,
            "{name} differs between two recordings of the same seed ({} and {} bytes)",
            a.len(),
            b.len()
        );
    }
}

/// Paced by the trigger emulator, a machine that cannot keep up drops frames, and every pulse of
/// every camera is still accounted for: delivered, late or dropped; the glove streams over UDP.
#[test]
fn the_paced_capture_accounts_for_every_frame() {
    let config = simrig::pipeline::SimCaptureConfig {
        cameras: 4,
        seconds: 1.5,
        realtime: true,
        ..simrig::pipeline::SimCaptureConfig::default()
    };
    let report =
        simrig::pipeline::run_sim(&config, None, &mut |_| capture::pipeline::Control::Continue)
            .unwrap_or_else(|e| panic!("{e:#}"));
    let accounted: u64 = report
        .counts
        .iter()
        .zip(&report.worker_drops)
        .map(|(c, d)| c.delivered + c.late + d)
        .sum::<u64>()
        + report.result_drops;
    assert_eq!(accounted, report.pulses * 4, "{report:?}");
    assert!(report.task_object().tracked > 0);
    assert!(report.glove_samples > 0, "no glove sample arrived over UDP");
}
