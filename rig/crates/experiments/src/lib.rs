#![doc = include_str!("../README.md")]

pub mod demos;
pub mod diagnosis;
mod error;
pub mod eval;
pub mod failures;
pub mod intervals;
pub mod kinematic;
pub mod learned;
pub mod loss_plot;
pub mod method;
pub mod paper;
pub mod pipeline;
pub mod pool;
pub mod report;
pub mod seed_spread;
pub mod table;
pub mod table_plot;

pub use error::{Error, Result};
