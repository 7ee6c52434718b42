#![doc = include_str!("../README.md")]

mod error;
pub mod eval;
pub mod intervals;
pub mod kinematic;
pub mod learned;
pub mod method;
pub mod paper;
pub mod pipeline;
pub mod table;
pub mod table_plot;

pub use error::{Error, Result};
