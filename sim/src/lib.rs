#![doc = include_str!("../README.md")]

pub mod convert;
mod dynamics;
mod error;
pub mod grasp;
pub mod hand;
pub mod objects;
pub mod tasks;
mod world;

pub use dynamics::{PalmSource, PhysicsJointDynamics};
pub use error::Error;
pub use world::{HandContact, HandPart, PartKind, World, WorldConfig};

/// Results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
