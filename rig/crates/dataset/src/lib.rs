#![doc = include_str!("../README.md")]

pub mod error;
pub mod export;
pub mod gaps;

pub use error::{Error, Result};
