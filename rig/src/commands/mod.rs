//! The subcommands. Each takes its parsed arguments and the stream to print on, so that tests can
//! run them in-process.

pub mod bench;
pub mod capture;
pub mod demo;
pub mod emulate;
pub mod eval;
pub mod export;
pub mod kinematics;
pub mod learn;
pub mod manual;
pub mod record;
pub mod replay;
pub mod simulate;
pub mod teleop;
pub mod vision;
