//! Cross-crate scenarios: the application code against the shipped models and the emulators.
//!
//! One test binary for all of them, each file a module: the stack is compiled into one test crate
//! and linked once, not once per file.

mod allegro;
mod aniposelib;
mod capture;
mod export;
mod foxglove;
mod glove;
mod learned;
mod misbehaving_arm;
mod models;
mod pendant;
mod record_teleop;
mod replay;
mod retargeting;
mod rig_file;
mod robot_file;
mod simulated_world;
mod teleop;
mod trigger;
mod xarm;
mod xarm_sdk;
