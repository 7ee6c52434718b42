//! The UFACTORY xArm6 over its TCP SDK protocol: the codec ([`codec`], [`report`], [`codes`]),
//! the async driver ([`driver`]) behind the [`Arm`](crate::arm::Arm) capability, and a controller
//! emulator ([`emulator`]) that the official SDK can drive.
//!
//! Facts and sources: the project's notes `xarm6-protocol.md` (checked against SDK 1.18.4).

pub mod codec;
pub mod codes;
pub mod driver;
pub mod emulator;
pub mod report;

use codec::Register;

/// The controller's real ports.
pub const COMMAND_PORT: u16 = 502;
pub const NORMAL_REPORT_PORT: u16 = 30001;
pub const RICH_REPORT_PORT: u16 = 30002;
pub const REAL_TIME_REPORT_PORT: u16 = 30003;

/// Errors of the byte-level codec. Decoders return these for any input, never panic.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    #[error("xArm frame length field {length} is out of range ({min} ..= {max})")]
    FrameLength {
        length: usize,
        min: usize,
        max: usize,
    },
    #[error("xArm register {register}: {found} parameter bytes, expected {expected}")]
    ParamSize {
        register: Register,
        expected: &'static str,
        found: usize,
    },
    #[error("xArm register {register}: reply payload of {found} bytes, expected {expected}")]
    PayloadSize {
        register: Register,
        expected: usize,
        found: usize,
    },
    #[error("xArm version string {0:?} is not \"axis,type,arm_sn,box_sn,vX.Y.Z\"")]
    Version(String),
    #[error("xArm frame ended early")]
    Truncated,
    #[error(
        "xArm {kind} report of {length} bytes (expected at least {min}, and the same size as the first)"
    )]
    ReportLength {
        kind: &'static str,
        length: usize,
        min: usize,
    },
    #[error("xArm {kind} report: {field} = {value} is out of range")]
    ReportField {
        kind: &'static str,
        field: &'static str,
        value: i64,
    },
}
