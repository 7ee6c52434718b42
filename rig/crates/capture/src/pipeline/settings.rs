//! What a capture is given: its cameras, what exposes them, the objects, the glove and where the
//! episode goes ([`Pipeline`], [`Clock`], [`GloveInput`], [`RecordSettings`]).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use calibration::camera::Camera;
use calibration::roi::RoiOptions;
use calibration::tracking::TrackerOptions;
use drivers::capture::FrameSource;
use drivers::glove::emulator::HandModelSource;
use drivers::glove::hands::PositionUnits;
use drivers::glove::{GloveSample, SourceFilter};
use episode::{EpisodeKind, Outcome, RobotRecord};
use nalgebra::Isometry3;

/// Where and how to record the capture as an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSettings {
    /// The directory of episodes.
    pub root: PathBuf,
    pub name: String,
    /// Stop cleanly when the disk has less than this free, bytes.
    pub min_free_bytes: u64,
    pub outcome: Option<Outcome>,
    /// How the cameras' videos are encoded (Motion-JPEG unless asked: what a crash costs with
    /// each is in [`episode::VideoCodec`]).
    pub video_codec: episode::VideoCodec,
    /// Camera images in the log too (JPEG, for Foxglove's Image panel), at this rate; none by
    /// default (the videos hold every frame).
    pub log_images: Option<episode::ImageOptions>,
}

/// One camera of a capture: its calibration and where its frames come from.
pub struct CameraInput {
    pub camera: Camera,
    pub source: Box<dyn FrameSource>,
}

impl std::fmt::Debug for CameraInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CameraInput")
            .field("camera", &self.camera.name)
            .field("source", &self.source.camera())
            .finish()
    }
}

/// What exposes the cameras.
#[derive(Debug, Clone, PartialEq)]
pub enum Clock {
    /// Pulses as fast as every camera takes them (the simulated rig: nothing is dropped).
    Stepped { pulses: u64 },
    /// A trigger box on a serial port (or its emulator's pseudo-terminal) at `fps`; frame-sets by
    /// pulse number. Stops after `pulses` pulses, or when a camera's source ends.
    Trigger {
        port: String,
        fps: f64,
        pulses: Option<u64>,
    },
    /// Free-running cameras, grouped by timestamp within `tolerance`; each camera stops after
    /// `frames` frames or when its source ends.
    FreeRun {
        tolerance: Duration,
        frames: Option<u64>,
    },
}

impl Clock {
    /// The pulses (or free-running frames) a capture asks for; `u64::MAX` when unbounded.
    pub(super) fn pulses_total(&self) -> u64 {
        match self {
            Clock::Stepped { pulses } => *pulses,
            Clock::Trigger { pulses, .. } => pulses.unwrap_or(u64::MAX),
            Clock::FreeRun { frames, .. } => frames.unwrap_or(u64::MAX),
        }
    }
}

/// Where the hand comes from.
#[derive(Debug)]
pub enum GloveInput {
    None,
    /// The hand model's datagrams decoded in step with simulated time.
    Stepped {
        source: HandModelSource,
        rate_hz: f64,
    },
    /// The glove emulator streaming the hand model over UDP to a receiver.
    Emulated {
        source: HandModelSource,
        rate_hz: f64,
    },
    /// A real MVN stream on this address, from this host only.
    Receive {
        address: std::net::SocketAddr,
        units: PositionUnits,
        source: SourceFilter,
    },
    /// A receiver that something else owns (the teleop loop's), subscribed to.
    Subscribed(tokio::sync::broadcast::Receiver<GloveSample>),
}

/// The true object poses at a time (the simulated rig), in the order of [`Pipeline::objects`].
pub type Truth = Arc<dyn Fn(f64) -> Vec<Isometry3<f64>> + Send + Sync>;

/// A capture: cameras, what exposes them, the objects to track and the glove.
pub struct Pipeline {
    pub cameras: Vec<CameraInput>,
    /// Tracked in this order; the first is the task's object (O).
    pub objects: Vec<calibration::tracking::ObjectModel>,
    pub truth: Option<Truth>,
    pub clock: Clock,
    pub glove: GloveInput,
    /// The nominal frame rate (videos, timelines).
    pub fps: f64,
    pub task: String,
    /// Frames a camera may have waiting before the oldest is dropped.
    pub queue_depth: usize,
    /// The live view (rerun), when asked for.
    pub view: Option<crate::liveview::LiveView>,
    /// Where the glove's pelvis is in the world, for drawing the hand (the simulated rig knows).
    pub t_world_pelvis: Option<Isometry3<f64>>,
    /// A human demo, or a teleop episode whose robot records arrive on `robot`.
    pub kind: EpisodeKind,
    pub tracker: TrackerOptions,
    /// Where the camera workers search for markers: around the tracked ones, the whole frame
    /// every `full_every` frames ([`calibration::roi`]). With `full_every` > 1 the detections
    /// depend on the threads' timing (the tracker's boxes reach a camera when they do): a capture
    /// that must be reproducible searches every whole frame (`full_every` 1).
    pub detection: RoiOptions,
    pub robot: Option<std::sync::mpsc::Receiver<RobotRecord>>,
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("cameras", &self.cameras)
            .field("clock", &self.clock)
            .field("glove", &self.glove)
            .finish_non_exhaustive()
    }
}

/// "6 cameras, 30 Hz, trigger box on /dev/ttyACM0" for a rig file's capture.
pub fn pipeline_title(pipeline: &Pipeline) -> String {
    format!(
        "{} cameras, {} Hz, {}",
        pipeline.cameras.len(),
        pipeline.fps,
        match &pipeline.clock {
            Clock::Stepped { .. } => "replayed in step".to_owned(),
            Clock::Trigger { port, .. } => format!("trigger box on {port}"),
            Clock::FreeRun { tolerance, .. } => format!(
                "free-running, frames grouped within {:.1} ms",
                tolerance.as_secs_f64() * 1e3
            ),
        }
    )
}
