#![doc = include_str!("../README.md")]

pub mod capture;
pub mod cli;
pub mod commands;
pub mod replay;
pub mod sim;
pub mod teleop;
