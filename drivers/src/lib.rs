#![doc = include_str!("../README.md")]

pub mod allegro;
pub mod arm;
pub mod can;
pub mod capture;
pub mod deadman;
pub mod glove;
pub mod hand;
pub mod lockstep;
pub mod pacer;
pub mod realtime;
pub mod safety;
pub mod source;
pub mod trigger;
pub mod xarm;
