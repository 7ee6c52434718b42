#![doc = include_str!("../README.md")]

mod error;
pub mod fit;
pub mod geometry;
pub mod hand;
pub mod kinematics;
#[cfg(feature = "learned")]
pub mod learned;
pub mod repr;
pub mod retargeting;
pub mod robots;
pub mod rotation6d;
pub mod smoothness;

pub use error::Error;

/// Results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
