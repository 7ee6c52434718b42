//! The live capture pipeline: trigger pulses → one worker per camera (expose, read, record,
//! detect) → bounded drop-oldest queues → frame-set assembly → the multi-view tracker per set and
//! the glove's hand at the set's time → the episode log.
//!
//! On the simulated rig (the `simrig` crate builds its [`Pipeline`]) the cameras are synthetic
//! (the renderer looking at the scene's bottle, bowl and book, one of them moved by the scripted
//! demonstrator), the glove streams the same demonstrator's hands through the MVN codec, and
//! every pose is checked against the [`Truth`]. Two clocks: in real time the trigger box
//! emulator on a pseudo-terminal drives the cameras at the frame rate ([`Clock::Trigger`]) and
//! the glove emulator streams over UDP, and a camera that cannot keep up drops frames (counted);
//! otherwise ([`Clock::Stepped`]) every pulse is processed as fast as the machine allows, nothing
//! is dropped, and the glove datagrams are decoded in step with simulated time.
//!
//! The parts: [`settings`] (what a capture is given), the camera workers (`camera`), the trigger
//! (`trigger`), the glove stream (`glove`), the frame-set assembly and recording (`assembly`), the
//! state their threads share (`shared`) and [`report`] (what a capture measured, and its print).
//! [`run`] wires them together.

mod assembly;
mod camera;
mod glove;
pub mod report;
pub mod settings;
mod shared;
pub mod summary;
mod trigger;

pub use crate::error::is_disk_full;
pub use report::{CaptureReport, Control, ObjectReport, Progress, StageTimes, print};
pub use settings::{
    CameraInput, Clock, GloveInput, Pipeline, RecordSettings, Truth, pipeline_title,
};

use std::sync::Arc;
use std::time::Instant;

use calibration::camera::Camera;
use drivers::capture::sync::Assembler;
use drivers::glove::align::HandTrack;
use episode::{EpisodeMeta, EpisodeStatus, EpisodeWriter, PoseRecord, VideoRecorder};

use assembly::{Assembly, Hands, SetClock, Tracking};
use camera::WorkerSettings;
use glove::Glove;
use shared::{Detected, Shared, Threads};
use trigger::Trigger;

use crate::error::Chain;
use crate::{Error, Result};

/// Runs a capture (and records it when `record` is given), telling `watch` after every frame-set.
pub fn run(
    pipeline: Pipeline,
    record: Option<&RecordSettings>,
    watch: &mut dyn FnMut(&Progress) -> Control,
) -> Result<CaptureReport> {
    if pipeline.cameras.is_empty() || pipeline.objects.is_empty() {
        return Err(Error::NothingToCapture {
            cameras: pipeline.cameras.len(),
            objects: pipeline.objects.len(),
        });
    }
    let cameras: Vec<Camera> = pipeline.cameras.iter().map(|i| i.camera.clone()).collect();
    if let Some(v) = &pipeline.view {
        v.rig(&cameras, &pipeline.objects)?;
    }
    let pulses_total = pipeline.clock.pulses_total();
    let started = Instant::now();
    let mut writer = match record {
        Some(r) => Some(create_episode(&pipeline, &cameras, r)?),
        None => None,
    };
    let codec = record.map(|r| r.video_codec).unwrap_or_default();
    let images = match (writer.as_mut(), record.and_then(|r| r.log_images)) {
        (Some(w), Some(options)) => Some(w.image_sink(options)?),
        _ => None,
    };
    let videos = create_videos(writer.as_ref(), &cameras, pipeline.fps, codec, images)?;
    let Pipeline {
        cameras: inputs,
        objects,
        truth,
        clock,
        glove: glove_input,
        fps,
        task: _,
        queue_depth,
        view,
        t_world_pelvis,
        kind: _,
        tracker,
        detection,
        robot,
    } = pipeline;
    let count = cameras.len();
    let free_run = matches!(clock, Clock::FreeRun { .. });
    let shared = Arc::new(Shared::new(count, queue_depth));
    let origin = Instant::now();
    let settings = WorkerSettings {
        free_run,
        pulses_total,
        fps,
        dictionary: objects[0].dictionary,
        detection,
    };
    let workers = camera::spawn_workers(inputs, videos, &view, settings, &shared)?;
    let (sent_tx, sent) = std::sync::mpsc::channel::<(u64, Instant)>();
    let trigger = Trigger {
        clock: clock.clone(),
        pulses_total,
        shared: shared.clone(),
        sent: sent_tx,
    }
    .spawn()?;
    let threads = Threads { trigger, workers };
    let glove = Glove::open(glove_input, origin)?;
    let mut assembler: Assembler<Detected> = Assembler::new(count, assembly::sync_config(&clock));
    let report = CaptureReport::new(&objects);
    let mut assembly = Assembly {
        clock: SetClock {
            stepped: matches!(clock, Clock::Stepped { .. }),
            free_run,
            fps,
            origin,
        },
        pulses_total,
        tracking: Tracking {
            cameras,
            previous: vec![None; objects.len()],
            hint_cameras: detection.full_every > 1,
            objects,
            options: tracker,
        },
        truth,
        hands: Hands {
            glove,
            track: HandTrack::new(512, 0.05),
        },
        view,
        t_world_pelvis,
        robot,
        shared: shared.clone(),
        watch,
        report,
        writer,
        failure: None,
        operator_stop: false,
    };
    assembly.run(&mut assembler, &sent, &threads);
    shared.request_stop();
    assembly.drain(&mut assembler, &sent);
    let device_error = threads.join()?;
    tally(&mut assembly.report, &assembler, &shared, free_run, started);
    let stopped = assembly.failure.take().or(device_error);
    finish_episode(assembly, record, stopped)
}

/// The counts the threads kept, into `report`: per camera, the pulses, the drops, the wall time
/// since `started` and the workers' stage times.
fn tally(
    report: &mut CaptureReport,
    assembler: &Assembler<Detected>,
    shared: &Shared,
    free_run: bool,
    started: Instant,
) {
    report.counts = assembler.counts().to_vec();
    report.worker_drops = shared.pulse_queues.iter().map(|q| q.dropped()).collect();
    report.result_drops = shared.results.dropped();
    // Pulses every camera was asked for: those sent (stepped, trigger) or the sets seen (free run).
    report.pulses = if free_run {
        report.sets
    } else {
        shared
            .pulse_queues
            .iter()
            .map(|q| q.pushed())
            .max()
            .unwrap_or(0)
    };
    report.wall = started.elapsed();
    let worker_stages = *shared.stages.lock().unwrap_or_else(|e| e.into_inner());
    report.stages = report.stages.with_workers(worker_stages);
}

/// Creates the episode `record` asks for: on its own timeline when the capture is a stepped
/// simulated one (the same seed gives the same bytes), else on the wall clock.
fn create_episode(
    pipeline: &Pipeline,
    cameras: &[Camera],
    record: &RecordSettings,
) -> Result<EpisodeWriter> {
    let (width, height) = (cameras[0].intrinsics.width, cameras[0].intrinsics.height);
    // A stepped simulated capture is computed, not captured against the wall clock: its episode
    // is written on its own timeline, so the same seed gives the same bytes.
    let offline = matches!(pipeline.clock, Clock::Stepped { .. }) && pipeline.truth.is_some();
    let create = if offline {
        EpisodeWriter::create_offline
    } else {
        EpisodeWriter::create
    };
    let mut writer = create(
        &record.root,
        EpisodeMeta {
            name: record.name.clone(),
            kind: pipeline.kind,
            task: pipeline.task.clone(),
            objects: pipeline.objects.iter().map(|o| o.name.clone()).collect(),
            cameras: cameras.iter().map(|c| c.name.clone()).collect(),
            fps: pipeline.fps,
            width,
            height,
            started_unix_ms: 0,
            status: EpisodeStatus::Recording,
            outcome: None,
            frame_sets: 0,
            duration_s: 0.0,
            simulated: pipeline.truth.is_some(),
            t_world_pelvis: pipeline
                .t_world_pelvis
                .as_ref()
                .map(PoseRecord::from_isometry),
            notes: Vec::new(),
        },
        record.min_free_bytes,
    )?;
    // The cameras' calibrations and poses for Foxglove's image and 3D panels.
    writer.write_cameras(cameras)?;
    Ok(writer)
}

/// One video per camera in the episode's directory (none without an episode).
fn create_videos(
    writer: Option<&EpisodeWriter>,
    cameras: &[Camera],
    fps: f64,
    codec: episode::VideoCodec,
    images: Option<episode::ImageSink>,
) -> Result<Vec<Option<VideoRecorder>>> {
    let mut videos: Vec<Option<VideoRecorder>> = Vec::new();
    for camera in cameras {
        videos.push(match writer {
            Some(w) => {
                let video = VideoRecorder::create_with(
                    &episode::video_path(w.dir(), &camera.name),
                    fps,
                    camera.intrinsics.width,
                    camera.intrinsics.height,
                    codec,
                )?;
                Some(match &images {
                    Some(sink) => video.with_images(sink.clone(), &camera.name),
                    None => video,
                })
            }
            None => None,
        });
    }
    Ok(videos)
}

/// Writes the robot's last records and finishes the episode, stopped by `stopped` when given;
/// the report, or that error when there is no recording to keep it in.
fn finish_episode(
    assembly: Assembly<'_>,
    record: Option<&RecordSettings>,
    mut stopped: Option<Error>,
) -> Result<CaptureReport> {
    let Assembly {
        mut report,
        mut writer,
        robot,
        clock,
        operator_stop,
        ..
    } = assembly;
    if let (Some(w), Some(robot), None) = (writer.as_mut(), &robot, &stopped)
        && let Err(e) = w.write_robot(robot, clock.origin)
    {
        stopped = Some(e.into());
    }
    if let Some(w) = writer {
        let (status, notes) = match &stopped {
            Some(e) => (
                EpisodeStatus::Stopped,
                vec![format!("stopped: {}", Chain(e))],
            ),
            None if operator_stop => (
                EpisodeStatus::Complete,
                vec!["stopped by the operator".to_owned()],
            ),
            None => (EpisodeStatus::Complete, Vec::new()),
        };
        let outcome = record.and_then(|r| r.outcome);
        match w.finish(status, outcome, notes) {
            Ok(meta) => report.episode = Some(meta),
            // The disk is full: the log's summary could not be written; the next start recovers
            // the episode from its chunks.
            Err(e) if stopped.is_some() => {
                report.stopped = Some(format!(
                    "{:#}; and finishing the log failed ({e}): `rig record mocap` recovers it on its next start",
                    stopped
                        .as_ref()
                        .map(|s| Chain(s).to_string())
                        .unwrap_or_default()
                ));
                return Ok(report);
            }
            Err(e) => return Err(e.into()),
        }
    }
    match stopped {
        // Without a recording there is nothing to keep: the error is the result.
        Some(e) if record.is_none() => Err(e),
        Some(e) => {
            report.stopped = Some(Chain(&e).to_string());
            Ok(report)
        }
        None => Ok(report),
    }
}
