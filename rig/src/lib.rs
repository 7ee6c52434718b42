#![doc = include_str!("../README.md")]

pub mod capture;
pub mod cli;
pub mod commands;
pub mod console;
pub mod devices;
pub mod episode;
pub mod eval;
pub mod export;
pub mod liveview;
pub mod record;
pub mod replay;
pub mod rigconfig;
pub mod scene;
pub mod sim;
pub mod teleop;
pub mod wrist;
