#![doc = include_str!("../README.md")]

pub mod arm;
pub mod pacer;
pub mod safety;
pub mod xarm;
