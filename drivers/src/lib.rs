#![doc = include_str!("../README.md")]

pub mod allegro;
pub mod arm;
pub mod can;
pub mod hand;
pub mod pacer;
pub mod safety;
pub mod xarm;
