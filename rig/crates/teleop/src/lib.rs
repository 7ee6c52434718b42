#![doc = include_str!("../README.md")]

pub mod devices;
pub mod emulated;
pub mod replay;
pub mod session;
pub mod wrist;

pub use session::{
    Controls, EStop, SampleEvent, TeleopConfig, TeleopReport, approach, emergency_stop, run,
};
