//! The hand capability: set 16 joint targets, read the joint state with its time, and the
//! status (faults are reported here, never swallowed).

use std::time::Instant;

use retarget::robots::AllegroJoints;

use crate::allegro::codec::{AllegroCodecError, HandInfo};
use crate::can::{BusCounters, CanError};
use crate::pacer::LoopStats;

/// One sample of the hand's joint state, from one complete set of position frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandState {
    /// Filtered joint angles, rad, CAN order.
    pub positions: AllegroJoints,
    /// Filtered joint velocities, rad/s.
    pub velocities: [f64; 16],
    /// The normalised torques sent in reply (duty / full scale), after every clamp.
    pub torques: [f64; 16],
    /// The targets the controller was tracking.
    pub targets: AllegroJoints,
    /// When the last position frame of the set arrived.
    pub received: Instant,
    /// When the torque frames computed from it went out.
    pub torques_sent: Instant,
    /// Complete position sets since start.
    pub cycle: u64,
}

/// Why the hand was switched off.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandFault {
    #[error(
        "position frames missing for {silent_ms:.1} ms ({periods:.1} periods of {period_ms} ms)"
    )]
    PositionStreamLost {
        silent_ms: f64,
        periods: f64,
        period_ms: u16,
    },
    #[error("the hand reports a fault (status 0x{status:02X}: {detail})")]
    HardwareFault { status: u8, detail: String },
    #[error("finger {finger} joint {joint} is at {celsius} °C (limit {limit} °C)")]
    OverTemperature {
        finger: u8,
        joint: u8,
        celsius: u8,
        limit: u8,
    },
    #[error("CAN bus failure: {0}")]
    Bus(String),
    #[error("the hand was shut down")]
    ShutDown,
}

/// What the driver reports of itself.
#[derive(Debug, Clone, PartialEq)]
pub struct HandStatus {
    /// The control loop is running (false after a fault or shutdown).
    pub running: bool,
    pub info: HandInfo,
    pub serial: String,
    pub profile: &'static str,
    pub fault: Option<HandFault>,
    /// Targets clamped into the URDF limits since start.
    pub clamped_targets: u64,
    /// Frames that did not decode (counted, skipped).
    pub bad_frames: u64,
    /// Frames of other ids or devices (counted, skipped).
    pub ignored_frames: u64,
    pub bus: BusCounters,
    /// The PD loop's rate and compute time.
    pub loop_stats: LoopStats,
}

/// Errors of a hand, naming the device.
#[derive(Debug, thiserror::Error)]
pub enum HandError {
    #[error("{device}: {source}")]
    Bus {
        device: String,
        #[source]
        source: CanError,
    },
    #[error("{device}: {source}")]
    Codec {
        device: String,
        #[source]
        source: AllegroCodecError,
    },
    #[error(
        "{device}: no {what} reply within {waited_ms} ms: is the hand powered and on this bus?"
    )]
    NoReply {
        device: String,
        what: &'static str,
        waited_ms: u64,
    },
    #[error("{device}: the hand is a {found} hand, the configuration says {expected}")]
    WrongSide {
        device: String,
        expected: &'static str,
        found: &'static str,
    },
    #[error("{device}: switched off: {fault}")]
    Fault { device: String, fault: HandFault },
    #[error("{device}: invalid configuration: {detail}")]
    Config { device: String, detail: String },
}

/// A robot hand.
pub trait Hand: Send + Sync {
    /// The device's name in messages, e.g. `Allegro right hand on can0`.
    fn device(&self) -> &str;
    /// Sets the 16 joint targets (rad, CAN order); returns those applied after clamping into the
    /// joint limits. Refused with the fault once the hand is off.
    fn set_targets(&self, targets: &AllegroJoints) -> Result<AllegroJoints, HandError>;
    /// The newest joint state.
    fn state(&self) -> Option<HandState>;
    fn status(&self) -> HandStatus;
    /// Zero torque, streams off, servo off; the loop stops.
    fn shutdown(&self) -> Result<(), HandError>;
}
