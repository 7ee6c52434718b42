#![doc = include_str!("../README.md")]

pub mod cli;
pub mod cli_help;
pub mod cli_values;
pub mod commands;
pub mod console;
pub mod logging;
pub mod signals;
pub mod summary;
pub mod usage;
