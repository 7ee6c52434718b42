#![doc = include_str!("../README.md")]

pub mod bench;
pub mod calibration_bench;
pub mod cameras;
pub mod capture_bench;
pub mod demos;
pub mod error;
pub mod pipeline;
pub mod rig;
pub mod robot_demo;
pub mod scene;
pub mod teleop_capture;
pub mod tour;
pub mod video_bench;
pub mod vision_tour;

pub use error::{Error, Result};
pub use rig::{PhysicalWorld, SimRig};
