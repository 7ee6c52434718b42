#![doc = include_str!("../README.md")]

mod error;
pub mod eval;
pub mod kinematic;
pub mod learned;
pub mod method;
pub mod pipeline;

pub use error::{Error, Result};
