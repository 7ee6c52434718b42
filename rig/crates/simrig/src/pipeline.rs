//! The simulated rig's capture: synthetic cameras on a ring around the table rendering a scripted
//! demonstration, the glove emulator's stream of the same hand, and the true object poses beside
//! what the cameras track.

use std::sync::Arc;

use calibration::camera::Camera;
use calibration::render::RenderSettings;
use calibration::roi::RoiOptions;
use calibration::tracking::TrackerOptions;
use capture::{
    CameraInput, CaptureReport, Clock, Control, GloveInput, Pipeline, Progress, RecordSettings, run,
};
use drivers::capture::SyntheticSource;
use drivers::glove::emulator::HandModelSource;
use drivers::trigger::emulator::TriggerEmulator;
use episode::EpisodeKind;
use nalgebra::Isometry3;
use sim::objects::ObjectKind;

use crate::Error;
use crate::scene::{Demonstration, Scene};

/// Settings of a simulated capture.
#[derive(Debug, Clone, PartialEq)]
pub struct SimCaptureConfig {
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Simulated seconds (the demonstration's length).
    pub seconds: f64,
    /// Pace to the real clock through the trigger and glove emulators (frames may drop).
    pub realtime: bool,
    /// Frames a camera may have waiting before the oldest is dropped.
    pub queue_depth: usize,
    /// The object the demonstrator picks up.
    pub object: String,
    /// Instead: one of the paper's tasks on a table with that object alone, varied by the seed
    /// ([`Demonstration::for_task`]).
    pub task: Option<(ObjectKind, u64)>,
    /// Glove samples per second.
    pub glove_hz: f64,
}

impl SimCaptureConfig {
    /// "16 cameras at 640 × 480, 30 Hz, 60.0 s simulated, as fast as the machine allows".
    pub fn title(&self) -> String {
        format!(
            "{} cameras at {} × {}, {} Hz, {:.1} s simulated, {}",
            self.cameras,
            self.width,
            self.height,
            self.fps,
            self.seconds,
            if self.realtime {
                "paced by the trigger emulator"
            } else {
                "as fast as the machine allows"
            }
        )
    }
}

impl Default for SimCaptureConfig {
    fn default() -> Self {
        Self {
            cameras: 16,
            width: 640,
            height: 480,
            fps: 30.0,
            seconds: 60.0,
            realtime: false,
            queue_depth: 2,
            object: "bottle".into(),
            task: None,
            glove_hz: 120.0,
        }
    }
}

/// Runs the simulated capture (and records it when `record` is given), telling `watch` after
/// every frame-set.
pub fn run_sim(
    config: &SimCaptureConfig,
    record: Option<&RecordSettings>,
    watch: &mut dyn FnMut(&Progress) -> Control,
) -> crate::Result<CaptureReport> {
    let (pipeline, _trigger_emulator) = sim_pipeline(config)?;
    Ok(run(pipeline, record, watch)?)
}

/// The simulated rig's cameras: `count` of them on a ring 1.8 m around the table, alternately
/// 1.4 and 1.9 m high, looking at its centre (the same rig for every capture).
pub fn sim_cameras(count: usize, width: u32, height: u32) -> Vec<Camera> {
    let focal = 900.0 * f64::from(width) / 1280.0;
    calibration::synthetic::ring_rig(count, 1.8, width, height, focal, 7)
}

/// The simulated rig's capture, and the trigger box emulator it needs in real time (keep it
/// while the capture runs).
pub fn sim_pipeline(
    config: &SimCaptureConfig,
) -> crate::Result<(Pipeline, Option<TriggerEmulator>)> {
    let (demo, object) = match config.task {
        Some((kind, seed)) => (Demonstration::for_task(kind, seed, config.seconds), 0),
        None => {
            let scene = Scene::tabletop();
            let object = scene.named(&config.object)?;
            (Demonstration::new(scene, object, config.seconds), object)
        }
    };
    let demo = Arc::new(demo);
    // Tracking order: the task's object first.
    let mut order: Vec<usize> = vec![object];
    order.extend((0..demo.scene.objects.len()).filter(|&i| i != object));
    let cameras = sim_cameras(config.cameras, config.width, config.height);
    let pulses = (config.seconds * config.fps).round().max(1.0) as u64;
    let inputs = cameras
        .into_iter()
        .enumerate()
        .map(|(c, camera)| {
            let demo = demo.clone();
            let source = SyntheticSource::new(
                camera.clone(),
                RenderSettings::default(),
                config.fps,
                None,
                c as u64,
                move |t| demo.surfaces(t.as_secs_f64()),
            );
            CameraInput {
                camera,
                source: Box::new(source),
            }
        })
        .collect();
    let hands = HandModelSource {
        script: Some(demo.clone()),
        ..HandModelSource::default()
    };
    // The trigger box emulator lives as long as the capture.
    let emulator = if config.realtime {
        Some(TriggerEmulator::start(config.cameras as u32).map_err(Error::TriggerEmulator)?)
    } else {
        None
    };
    let truth_demo = demo.clone();
    let truth_order = order.clone();
    let pipeline = Pipeline {
        cameras: inputs,
        objects: order
            .iter()
            .map(|&i| demo.scene.objects[i].model.clone())
            .collect(),
        truth: Some(Arc::new(move |t| {
            let poses = truth_demo.object_poses(t);
            truth_order.iter().map(|&i| poses[i]).collect()
        })),
        clock: match &emulator {
            Some(e) => Clock::Trigger {
                port: e.path().to_string_lossy().into_owned(),
                fps: config.fps,
                pulses: Some(pulses),
            },
            None => Clock::Stepped { pulses },
        },
        glove: if config.realtime {
            GloveInput::Emulated {
                source: hands,
                rate_hz: config.glove_hz,
            }
        } else {
            GloveInput::Stepped {
                source: hands,
                rate_hz: config.glove_hz,
            }
        },
        fps: config.fps,
        task: demo.task(),
        queue_depth: config.queue_depth,
        view: None,
        t_world_pelvis: Some(
            demo.scene.t_world_mvn
                * Isometry3::translation(0.0, 0.0, drivers::glove::emulator::PELVIS_HEIGHT),
        ),
        kind: EpisodeKind::Mocap,
        // A task demo is the target for retargeting: a pose from one camera's single marker can
        // flip, so ask for two views.
        tracker: TrackerOptions {
            min_cameras: if config.task.is_some() { 2 } else { 1 },
            ..TrackerOptions::default()
        },
        // In step, the whole frame is searched: the boxes the tracker gives the cameras arrive
        // when the threads' timing has it, and a stepped capture must give the same bytes for
        // the same seed. Paced by the trigger, as a real rig, around the tracked markers.
        detection: if config.realtime {
            RoiOptions::default()
        } else {
            RoiOptions {
                full_every: 1,
                ..RoiOptions::default()
            }
        },
        robot: None,
    };
    Ok((pipeline, emulator))
}
