#![doc = include_str!("../README.md")]

mod error;
pub mod liveview;
pub mod pipeline;
pub mod setup;

pub use error::{Error, Result, is_disk_full};
pub use pipeline::{
    CameraInput, CaptureReport, Clock, Control, GloveInput, ObjectReport, Pipeline, Progress,
    RecordSettings, StageTimes, Truth, pipeline_title, print, run,
};
pub use setup::{CameraSetup, CaptureSetup, GloveStream, Models, Replay};
