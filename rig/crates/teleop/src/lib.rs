#![doc = include_str!("../README.md")]

pub mod deadman;
pub mod devices;
pub mod emulated;
mod error;
pub mod recording;
pub mod replay;
pub mod replay_log;
pub mod session;
pub mod summary;
pub mod wrist;

pub use error::{Error, PoseError, Result};
pub use session::{
    Controls, EStop, SampleEvent, TeleopConfig, TeleopDevices, TeleopReport, approach,
    emergency_stop, run,
};
