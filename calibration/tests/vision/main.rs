//! Calibration and tracking on rendered views: detection, intrinsics, the multi-camera world frame.
//!
//! One test binary for all of them, each file a module: the stack is compiled into one test crate
//! and linked once, not once per file.

mod detection;
mod interop;
mod intrinsics;
mod multicam;
mod registration;
mod tracking;
