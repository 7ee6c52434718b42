//! Recorded episodes exported as a LeRobot v3 dataset (validated with pyarrow against the v3
//! layout, its statistics against LeRobot 0.7's quantiles, its videos' keyframes with ffprobe)
//! and as the O / H arrays the learned retargeter trains on (read back and compared with the
//! simulated truth).

use std::path::Path;

use arrow_array::{Array, BooleanArray, FixedSizeListArray, Float32Array};
use capture::{Control, RecordSettings};
use episode::{Episode, Outcome};
use opencv::prelude::*;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rig_tests::{check_lerobot_dataset, check_with_pyarrow};
use simrig::pipeline::{SimCaptureConfig, run_sim};

fn record(root: &Path, name: &str, object: &str, outcome: Option<Outcome>) {
    let config = SimCaptureConfig {
        cameras: 6,
        seconds: 1.5,
        object: object.into(),
        ..SimCaptureConfig::default()
    };
    let settings = RecordSettings {
        root: root.to_owned(),
        name: name.into(),
        min_free_bytes: 0,
        outcome,
        video_codec: Default::default(),
        log_images: None,
    };
    let report = run_sim(&config, Some(&settings), &mut |_| Control::Continue)
        .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(report.episode.map(|m| m.frame_sets), Some(45));
}

#[test]
fn episodes_export_as_a_lerobot_dataset_and_as_training_arrays() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let episodes = root.path().join("episodes");
    record(&episodes, "bottle", "bottle", Some(Outcome::Success));
    record(&episodes, "book", "book", None);
    record(&episodes, "dropped", "bowl", Some(Outcome::Failure));

    // LeRobot: the failure is left out.
    let loaded = dataset::export::collect_episodes(std::slice::from_ref(&episodes), false)
        .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(loaded.len(), 2);
    let dataset = root.path().join("dataset");
    let mut log = Vec::new();
    let info = dataset::export::lerobot(
        &loaded,
        &["cam00".into(), "cam03".into()],
        &dataset,
        &mut log,
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(info.total_frames, 90);
    assert_eq!(info.total_tasks, 2);
    let stdout = check_lerobot_dataset(&dataset);
    let summary: serde_json::Value =
        serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert_eq!(summary["episodes"], 2);
    assert_eq!(summary["lengths"], serde_json::json!([45, 45]));
    // Each camera's MP4 holds both episodes' frames.
    for camera in ["cam00", "cam03"] {
        let path = dataset.join(format!(
            "videos/observation.images.{camera}/chunk-000/file-000.mp4"
        ));
        let mut capture = opencv::videoio::VideoCapture::from_file(
            path.to_string_lossy().as_ref(),
            opencv::videoio::CAP_FFMPEG,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let mut frames = 0;
        let mut frame = Mat::default();
        while capture.read(&mut frame).unwrap_or(false) && !frame.empty() {
            frames += 1;
        }
        assert_eq!(frames, 90, "{}", path.display());
    }
    // LeRobot's encoding by default: AV1, yuv420p, a keyframe every 2 frames.
    let video = dataset.join("videos/observation.images.cam00/chunk-000/file-000.mp4");
    assert_eq!(ffprobe_stream(&video), "av1,yuv420p,640,480");
    let keys = key_frames(&video);
    assert_eq!(keys.len(), 90);
    assert!(
        keys.iter().enumerate().all(|(k, &key)| key == (k % 2 == 0)),
        "{keys:?}"
    );
    check_stats(&dataset);
    // A second export into the same directory is refused.
    assert!(dataset::export::lerobot(&loaded, &[], &dataset, &mut log).is_err());

    // Training arrays, failures included on request: O matches the simulated truth.
    let all = dataset::export::collect_episodes(std::slice::from_ref(&episodes), true)
        .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(all.len(), 3);
    let arrays = root.path().join("arrays");
    let index = dataset::export::trajectories(&all, &arrays).unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(index.episodes.len(), 3);
    for episode in &all {
        check_arrays(
            &arrays.join(format!("{}.parquet", episode.meta.name)),
            episode,
        );
    }
}

/// `codec_name,pix_fmt,width,height` of the video's stream, as ffprobe reads it.
fn ffprobe_stream(video: &Path) -> String {
    let output = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .args(["stream=codec_name,pix_fmt,width,height", "-of", "csv=p=0"])
        .arg(video)
        .output()
        .unwrap_or_else(|e| panic!("ffprobe (scripts/setup.sh installs ffmpeg): {e}"));
    assert!(output.status.success(), "{output:?}");
    let text = String::from_utf8_lossy(&output.stdout);
    // ffprobe prints the entries in its own order: codec_name,width,height,pix_fmt.
    let fields: Vec<&str> = text.trim().split(',').collect();
    assert_eq!(fields.len(), 4, "{text}");
    format!("{},{},{},{}", fields[0], fields[3], fields[1], fields[2])
}

/// Per decoded frame of the video, whether it is a keyframe (ffprobe's `key_frame`).
fn key_frames(video: &Path) -> Vec<bool> {
    let output = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v", "-show_frames"])
        .args([
            "-show_entries",
            "frame=key_frame,pict_type",
            "-of",
            "csv=p=0",
        ])
        .arg(video)
        .output()
        .unwrap_or_else(|e| panic!("ffprobe (scripts/setup.sh installs ffmpeg): {e}"));
    assert!(output.status.success(), "{output:?}");
    String::from_utf8_lossy(&output.stdout)
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let key = l.split(',').next() == Some("1");
            // A keyframe is an intra frame.
            assert!(!key || l.ends_with(",I"), "{l}");
            key
        })
        .collect()
}

/// Checks meta/stats.json against the data with scripts/lerobot/check_stats.py (pyarrow) and
/// returns its summary.
fn check_stats(dataset: &Path) -> serde_json::Value {
    let stdout = check_with_pyarrow("scripts/lerobot/check_stats.py", dataset);
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

/// A keyframe interval other than LeRobot's is the one the video has, so that a reader decodes
/// at most `g` − 1 frames to reach any frame; the statistics carry LeRobot's quantiles and the
/// mocap dataset its state and action, named per channel.
#[test]
fn a_lerobot_export_has_the_keyframe_interval_asked_for_and_the_quantile_stats() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let episodes = root.path().join("episodes");
    record(&episodes, "bottle", "bottle", None);
    record(&episodes, "bowl", "bowl", None);
    let loaded = dataset::export::collect_episodes(std::slice::from_ref(&episodes), false)
        .unwrap_or_else(|e| panic!("{e:#}"));
    let out = root.path().join("dataset");
    let options = dataset::export::LerobotOptions {
        cameras: vec!["cam01".into()],
        video: dataset::export::VideoEncoding {
            g: Some(5),
            ..dataset::export::VideoEncoding::default()
        },
    };
    let mut frames = 0;
    let mut total = 0;
    let info = dataset::export::lerobot_with(&loaded, &options, &out, &mut |p| match p {
        dataset::export::LerobotProgress::Videos { frames, .. } => total = frames,
        dataset::export::LerobotProgress::Frame => frames += 1,
        dataset::export::LerobotProgress::VideoDone { .. } => {}
    })
    .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!((frames, total), (90, 90));
    let video = out.join("videos/observation.images.cam01/chunk-000/file-000.mp4");
    let keys = key_frames(&video);
    assert_eq!(keys.len(), 90);
    let at: Vec<usize> = (0..keys.len()).filter(|&k| keys[k]).collect();
    assert_eq!(at, (0..90).step_by(5).collect::<Vec<_>>());
    // The frames decoded to reach any frame: those since its keyframe.
    let worst = (0..keys.len())
        .map(|k| k - at.iter().rev().find(|&&a| a <= k).copied().unwrap_or(0))
        .max();
    assert_eq!(worst, Some(4));
    let cam = &info.features["observation.images.cam01"];
    let video_info = serde_json::to_value(cam.info.as_ref()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(video_info["video.g"], 5);
    assert_eq!(video_info["video.codec"], "av1");
    assert_eq!(video_info["video.crf"], 30);
    // Mocap: the hand and the object as the state, the next frame's as the action.
    let state = &info.features["observation.state"];
    assert_eq!(state.shape, vec![90]);
    let names = state.names.clone().unwrap_or_default();
    assert_eq!(names[0], "hand.wrist.x");
    assert_eq!(names[81], "object.x");
    assert_eq!(info.features["action"].shape, vec![90]);
    let summary = check_stats(&out);
    // State and action (90 each), H (81), O (9) and 7 one-channel features, 5 quantiles each.
    assert_eq!(summary["quantiles_checked"], 5 * (180 + 81 + 9 + 7));
    check_lerobot_dataset(&out);

    // A missing ffmpeg is an error naming it, before anything is written.
    let options = dataset::export::LerobotOptions {
        video: dataset::export::VideoEncoding {
            ffmpeg: root.path().join("no-ffmpeg"),
            ..dataset::export::VideoEncoding::default()
        },
        ..dataset::export::LerobotOptions::default()
    };
    let missing = root.path().join("missing");
    let Err(e) = dataset::export::lerobot_with(&loaded, &options, &missing, &mut |_| {}) else {
        panic!("exported without ffmpeg");
    };
    assert!(format!("{e:#}").contains("no-ffmpeg"), "{e:#}");
    assert!(!missing.join("meta/info.json").exists());
}

fn check_arrays(path: &Path, episode: &Episode) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).unwrap_or_else(|e| panic!("{e}"));
    let metadata = builder.schema().metadata().clone();
    assert_eq!(metadata.get("fps").map(String::as_str), Some("30"));
    assert_eq!(metadata.get("task"), Some(&episode.meta.task));
    let batches: Vec<_> = builder
        .build()
        .unwrap_or_else(|e| panic!("{e}"))
        .collect::<Result<_, _>>()
        .unwrap_or_else(|e| panic!("{e}"));
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    assert_eq!(rows, episode.frame_sets.len());
    let batch = &batches[0];
    let o = batch
        .column_by_name("O")
        .and_then(|c| c.as_any().downcast_ref::<FixedSizeListArray>())
        .unwrap_or_else(|| panic!("no O column"));
    let values = o
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .unwrap_or_else(|| panic!("O is not float32"));
    let tracked = batch
        .column_by_name("object_tracked")
        .and_then(|c| c.as_any().downcast_ref::<BooleanArray>())
        .unwrap_or_else(|| panic!("no object_tracked column"));
    // The demonstrator's hand, palm down on the object, hides some of its markers: the book's
    // two, on its top face only, from most cameras while it is held (16 of 45 frame-sets).
    assert!(
        tracked.true_count() >= rows / 4,
        "{}: the object tracked in {} of {rows} frame-sets",
        episode.meta.name,
        tracked.true_count()
    );
    let h = batch
        .column_by_name("H")
        .and_then(|c| c.as_any().downcast_ref::<FixedSizeListArray>())
        .unwrap_or_else(|| panic!("no H column"));
    assert_eq!(h.value_length(), 81);
    // O's position against the truth the simulated rig logged, frame by frame.
    let mut errors: Vec<f64> = (0..rows.min(batch.num_rows()))
        .filter(|&k| tracked.value(k))
        .map(|k| {
            let truth = episode.truth[k].objects[0].position;
            (0..3)
                .map(|a| (f64::from(values.value(9 * k + a)) - truth[a]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    assert!(
        errors[errors.len() / 2] < 5e-3,
        "{}: median O position error {} m",
        episode.meta.name,
        errors[errors.len() / 2]
    );
}

/// A task demo of the book: the hand, palm down on the cover, hides its markers from every
/// camera while it lifts and stands the book up. The training arrays carry the book with the
/// glove's hand through those gaps; without that, O would sit on the table until the book is
/// seen again, standing.
#[test]
fn the_book_is_carried_with_the_hand_where_the_cameras_lose_it() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let config = SimCaptureConfig {
        cameras: 6,
        seconds: 4.0,
        task: Some((sim::objects::ObjectKind::Book, 100)),
        ..SimCaptureConfig::default()
    };
    let settings = RecordSettings {
        root: root.path().to_owned(),
        name: "book-mocap-0100".into(),
        min_free_bytes: 0,
        outcome: None,
        video_codec: Default::default(),
        log_images: None,
    };
    run_sim(&config, Some(&settings), &mut |_| Control::Continue)
        .unwrap_or_else(|e| panic!("{e:#}"));
    let episodes = dataset::export::collect_episodes(&[root.path().to_owned()], true)
        .unwrap_or_else(|e| panic!("{e:#}"));
    let index = dataset::export::trajectories(&episodes, &root.path().join("arrays"))
        .unwrap_or_else(|e| panic!("{e:#}"));
    let e = &index.episodes[0];
    let (tracked, carried) = (e.object_tracked, e.object_carried);
    assert!(carried >= 20, "{e:?}");
    assert!(
        tracked + carried < 120,
        "{e:?}: every frame tracked or carried"
    );
    let errors = e
        .object_error_m
        .as_ref()
        .unwrap_or_else(|| panic!("{e:?}: no object_error_m"));
    let stat = |value: Option<f64>, what: &str| value.unwrap_or_else(|| panic!("{e:?}: no {what}"));
    assert!(
        stat(errors.carried.median, "carried median") < 0.015,
        "{e:?}"
    );
    assert!(stat(errors.carried.max, "carried max") < 0.05, "{e:?}");
    // The frames neither tracked nor carried: the book at rest, or let go.
    assert!(stat(errors.held.median, "held median") < 0.015, "{e:?}");
}
