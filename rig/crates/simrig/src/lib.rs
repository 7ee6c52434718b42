#![doc = include_str!("../README.md")]

pub mod cameras;
pub mod pipeline;
pub mod rig;
pub mod robot_demo;
pub mod scene;

pub use rig::{PhysicalWorld, SimRig};
