//! The arm capability: what the rig needs of a 6-DoF arm, whatever drives it (the xArm driver,
//! the safety layer around it, a simulated arm).

use std::time::{Duration, Instant};

use async_trait::async_trait;
use retarget::geometry::{ArmBase, Flange, Tcp, Transform};
use retarget::robots::XArm6Joints;

use crate::xarm::CodecError;
use crate::xarm::codec::Register;
use crate::xarm::codes::{ControllerError, ControllerWarning};

/// Motion modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmMode {
    /// Queued moves with the controller's planner (mode 0).
    Position = 0,
    /// Streaming targets, the latest one wins (mode 1).
    Servo = 1,
}

/// The state changes one can ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmStateCommand {
    /// Ready to move / resume (0).
    Run = 0,
    /// Pause, keeping the queue and the mode (3).
    Pause = 3,
    /// Stop and clear the queue (4).
    Stop = 4,
}

/// What the controller reports of itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArmStatus {
    /// 1 moving, 2 ready, 3 paused, 4 stopped, 5 system reset.
    pub state: u8,
    pub error: ControllerError,
    pub warning: ControllerWarning,
    /// Queued commands.
    pub cmdnum: u16,
}

/// One sample of the arm's real-time state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmStateSample {
    pub joints: XArm6Joints,
    pub tcp: Transform<ArmBase, Tcp>,
    /// N·m.
    pub torques: [f64; 6],
    pub state: u8,
    pub mode: u8,
    /// When the packet arrived (the report carries no device time).
    pub received: Instant,
    /// Packets received on this connection, this one included.
    pub sequence: u64,
}

/// What the safety layer refuses, naming the joint or axis and the limit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyViolation {
    #[error("{what} is not a finite number")]
    NonFinite { what: String },
    #[error(
        "joint {joint} target {value:.4} rad is outside the safe range [{lower:.4}, {upper:.4}] rad"
    )]
    JointLimit {
        joint: String,
        value: f64,
        lower: f64,
        upper: f64,
    },
    #[error(
        "joint {joint} would move {step:.4} rad in one servo cycle; the limit is {limit:.4} rad ({speed_limit:.3} rad/s)"
    )]
    JointStep {
        joint: String,
        step: f64,
        limit: f64,
        speed_limit: f64,
    },
    #[error("{what} speed {requested:.4} is above the limit {limit:.4}")]
    Speed {
        what: String,
        requested: f64,
        limit: f64,
    },
    #[error("the TCP would move {step_mm:.2} mm in one servo cycle; the limit is {limit_mm:.2} mm")]
    CartesianStep { step_mm: f64, limit_mm: f64 },
    #[error("TCP {axis} = {value:.4} m is outside the workspace [{min:.4}, {max:.4}] m")]
    Workspace {
        axis: char,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error(
        "no servo target for {silent_ms:.0} ms (watchdog {timeout_ms:.0} ms): the arm was paused; re-arm streaming to go on"
    )]
    WatchdogTripped { silent_ms: f64, timeout_ms: f64 },
    #[error("servo streaming is not armed: call arm_streaming first")]
    NotArmed,
    /// No real-time report younger than the limit: the rig is blind to where the arm is.
    #[error(
        "real-time reports stopped {age_ms:.0} ms ago (limit {limit_ms:.0} ms){}: streaming stopped, the arm stopped",
        detail.as_deref().map(|d| format!(" ({d})")).unwrap_or_default()
    )]
    StaleState {
        age_ms: f64,
        limit_ms: f64,
        /// Why the stream went quiet, when the driver knows (closed, garbled, rejected values).
        detail: Option<String>,
    },
    /// No real-time report has arrived on this connection.
    #[error("no real-time report has arrived: the rig does not move an arm it cannot see")]
    NoState,
    /// The controller left the running states without the rig asking for it: another client,
    /// the pendant or an e-stop stopped (4, 6), paused (3) or reset (5) it. Never re-armed.
    #[error(
        "the controller went to state {state} ({}) without the rig asking: stopped by another client or an e-stop; the rig does not re-arm it (clear it at the controller and start again)",
        state_name(*state)
    )]
    ExternalStop { state: u8 },
}

/// The controller's name of a state (report byte 4, register 13).
pub fn state_name(state: u8) -> &'static str {
    match state {
        0 => "ready to run",
        1 => "moving",
        2 => "ready",
        3 => "paused",
        4 => "stopped",
        5 => "system reset",
        6 => "decelerating to a stop",
        _ => "unknown",
    }
}

/// Errors of an arm, naming the device.
#[derive(Debug, thiserror::Error)]
pub enum ArmError {
    #[error("{device}: {source}")]
    Io {
        device: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{device}: connection lost ({detail}); reconnect explicitly")]
    ConnectionLost { device: String, detail: String },
    #[error("{device}: no reply to {register} within {after:?}")]
    Timeout {
        device: String,
        register: Register,
        after: Duration,
    },
    #[error("{device}: protocol error: {detail}")]
    Protocol { device: String, detail: String },
    #[error("{device}: {source}")]
    Codec {
        device: String,
        #[source]
        source: CodecError,
    },
    #[error("{device}: the controller refused {register} (status 0x{status:02X})")]
    Rejected {
        device: String,
        register: Register,
        status: u8,
    },
    #[error(
        "{device}: not ready to move for {register} (state {state}); enable, set the mode and set state 0 first"
    )]
    NotReady {
        device: String,
        register: Register,
        state: u8,
    },
    #[error("{device}: controller error {error}{}", if warning.is_set() { format!(", warning {warning}") } else { String::new() })]
    Controller {
        device: String,
        error: ControllerError,
        warning: ControllerWarning,
    },
    #[error("{device}: unsupported controller: {detail}")]
    Unsupported { device: String, detail: String },
    #[error("{device}: {source}")]
    Kinematics {
        device: String,
        #[source]
        source: Box<retarget::Error>,
    },
    /// The controller is stopped (state ≥ 4, as the UFACTORY SDK reads it: an emergency stop)
    /// or paused (3) while the rig waited for it to finish a move.
    #[error(
        "{device}: the controller is in state {state} ({}) while the rig waited for its move: stopped or paused by another client or an e-stop",
        state_name(*state)
    )]
    Stopped { device: String, state: u8 },
    #[error("{device}: safety: {violation}")]
    Safety {
        device: String,
        violation: SafetyViolation,
    },
}

/// A 6-DoF arm: queued moves with completion, servo streaming, state and pose reads.
///
/// Implementations are `Send + Sync` and object safe (`Arc<dyn Arm>`); decorators such as the
/// safety layer implement the same trait.
#[async_trait]
pub trait Arm: Send + Sync {
    /// The device's name in messages, e.g. `xArm6 at 192.168.1.185`.
    fn device(&self) -> &str;

    /// Enables (or disables) every motor. A system reset: set the state to run afterwards.
    async fn motion_enable(&self, enable: bool) -> Result<(), ArmError>;
    /// A system reset too.
    async fn set_mode(&self, mode: ArmMode) -> Result<(), ArmError>;
    async fn set_state(&self, state: ArmStateCommand) -> Result<(), ArmError>;
    async fn status(&self) -> Result<ArmStatus, ArmError>;

    /// Queues a joint move (mode 0); speed rad/s, acceleration rad/s².
    async fn move_joints(
        &self,
        target: &XArm6Joints,
        speed: f64,
        acceleration: f64,
    ) -> Result<(), ArmError>;
    /// Queues a linear TCP move (mode 0); speed m/s, acceleration m/s².
    async fn move_line(
        &self,
        target: &Transform<ArmBase, Tcp>,
        speed: f64,
        acceleration: f64,
    ) -> Result<(), ArmError>;
    /// Waits until the queue has run (state 2, ready); a controller error is returned as
    /// [`ArmError::Controller`], a stop, pause or reset meanwhile (states 3 to 6) as
    /// [`ArmError::Stopped`].
    async fn wait_until_idle(&self, timeout: Duration) -> Result<(), ArmError>;

    /// Streams a joint target (mode 1).
    async fn servo_joints(&self, target: &XArm6Joints) -> Result<(), ArmError>;
    /// Streams a TCP target in the base frame (mode 1).
    async fn servo_cartesian(&self, target: &Transform<ArmBase, Tcp>) -> Result<(), ArmError>;

    async fn joints(&self) -> Result<XArm6Joints, ArmError>;
    async fn tcp_pose(&self) -> Result<Transform<ArmBase, Tcp>, ArmError>;
    /// The TCP in the flange frame. A system reset.
    async fn set_tcp_offset(&self, offset: &Transform<Flange, Tcp>) -> Result<(), ArmError>;
    /// 0 (off) … 5. A system reset.
    async fn set_collision_sensitivity(&self, level: u8) -> Result<(), ArmError>;
    async fn clean_error(&self) -> Result<(), ArmError>;
    async fn clean_warning(&self) -> Result<(), ArmError>;
    /// Stops at once and clears the queue (state 4).
    async fn stop(&self) -> Result<(), ArmError>;

    /// The newest real-time state sample, if one has arrived.
    fn latest_state(&self) -> Option<ArmStateSample>;

    /// The clock the arm's reports are stamped on (the machine's, unless the arm runs on a
    /// simulated rig's lockstep).
    fn clock(&self) -> crate::lockstep::DeviceClock {
        crate::lockstep::DeviceClock::Wall
    }

    /// How old the newest real-time report is (`None` before the first one).
    fn report_age(&self) -> Option<Duration> {
        let now = self.clock().now();
        self.latest_state()
            .map(|s| now.saturating_duration_since(s.received))
    }

    /// Why the real-time reports went quiet, if the implementation knows: the stream closed, a
    /// garbled packet, reports rejected for non-finite values.
    fn report_problem(&self) -> Option<String> {
        None
    }
}
