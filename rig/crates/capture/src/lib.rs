#![doc = include_str!("../README.md")]

pub mod liveview;
pub mod pipeline;

pub use pipeline::{
    CameraInput, CaptureReport, Clock, Control, GloveInput, ObjectReport, Pipeline, Progress,
    RecordSettings, StageTimes, Truth, is_disk_full, pipeline_title, print, run,
};
