//! The `rig` application's tests: its command line, files it reads and writes, recordings cut by signals.
//!
//! One test binary for all of them, each file a module: the stack is compiled into one test crate
//! and linked once, not once per file.

mod cli;
mod fuzz_files;
mod habits;
mod liveview;
mod record_cli;
mod recording_integrity;
mod validation;
mod vision_cli;
