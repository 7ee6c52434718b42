//! The crate's errors: [`Error`] for teleop, the approach, replay, the wrist mapping's files and
//! the registrations; [`PoseError`] for a pose read from a pairs file. Each variant names the
//! device, file, frame, joint or value at fault. (The emulated hand's and the rig file's
//! devices' errors are beside their code: `EmulatedHandError`, `DeviceError`.)
//!
//! Messages are the ones the rig prints: where an inner error is the cause its message is not
//! repeated (it follows through [`std::error::Error::source`]); where the message quotes the
//! inner error (`… aborted: {cause}`), the inner error is kept as a field, not as the source.

use std::path::PathBuf;

use drivers::arm::ArmError;
use drivers::hand::HandError;
use drivers::pacer::InvalidRate;
use nalgebra::Vector3;
use retarget::robots::HandSide;

use crate::wrist::RegisteredDevice;

/// The crate's result.
pub type Result<T> = std::result::Result<T, Error>;

/// Errors of teleop, replay and the wrist mapping.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // The devices.
    /// The arm refused a command or reported an error (its own message).
    #[error(transparent)]
    Arm(#[from] ArmError),
    /// The hand refused targets (its own message).
    #[error(transparent)]
    Hand(#[from] HandError),
    /// A robot model, a kinematics solve or a trajectory representation failed.
    #[error(transparent)]
    Model(Box<retarget::Error>),
    /// A device of the rig file (the glove silent, absent).
    #[error(transparent)]
    Device(Box<crate::devices::DeviceError>),
    /// A loop rate that is not a positive number of hertz.
    #[error(transparent)]
    Rate(#[from] InvalidRate),

    // Teleop.
    #[error("cannot start a teleop thread")]
    Thread(#[source] std::io::Error),
    #[error("the {0} panicked")]
    Panicked(&'static str),
    /// The capture recorded beside teleop.
    #[error(transparent)]
    Capture(Box<capture::Error>),
    #[error("teleop could not start streaming: {cause}")]
    StartStreaming { cause: ArmError },
    /// The arm's state stream went stale, non-finite or unexpected: the arm was stopped.
    #[error("teleop stopped: {cause}; the arm stopped, the hand holding")]
    StateLost { cause: ArmError },
    /// The arm refused to re-arm after a glove dropout or a deadman release.
    #[error("teleop stopped: cannot resume: {cause}")]
    Resume { cause: ArmError },
    /// The command port is gone or stalled.
    #[error("teleop stopped: {cause}; the hand holding")]
    CommandLost { cause: ArmError },
    /// The hand worker could not build its retargeter.
    #[error("{cause}")]
    Retargeter { cause: Box<retarget::Error> },
    /// The flat-hand calibration of the operator's hand failed (the first sample was not a flat
    /// hand).
    #[error("the operator's hand size: hold the hand flat when teleop starts ({cause})")]
    HandCalibration { cause: Box<retarget::Error> },
    /// The hand refused the hand worker's targets.
    #[error("{cause}")]
    HandTargets { cause: HandError },

    // The approach before teleop.
    #[error("no glove sample: the approach needs the operator's wrist")]
    NoGloveSample,
    #[error("the glove stream has no {side:?} hand")]
    NoGloveHand { side: HandSide },
    #[error(
        "the operator's wrist maps to a TCP at ({:.3}, {:.3}, {:.3}) m that the arm cannot reach: check the registrations and --offset",
        .tcp.x, .tcp.y, .tcp.z
    )]
    WristUnreachable {
        /// The TCP position the wrist maps to, m.
        tcp: Vector3<f64>,
        #[source]
        source: Box<retarget::Error>,
    },
    #[error("the teleop approach was aborted: {cause}")]
    ApproachAborted { cause: ArmError },

    // Trajectory files.
    #[error("cannot read {}", .path.display())]
    ReadTrajectory {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{} is not an R trajectory file", .path.display())]
    NotATrajectory {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{}: the channels are not R's 25 channels in order", .path.display())]
    TrajectoryChannels { path: PathBuf },
    #[error("{}: frame {frame} has {found} channels, R has 25", .path.display())]
    FrameChannels {
        path: PathBuf,
        frame: usize,
        found: usize,
    },
    #[error("in {}", .path.display())]
    InTrajectory {
        path: PathBuf,
        #[source]
        source: Box<retarget::Error>,
    },
    #[error("cannot write {}", .path.display())]
    WriteTrajectory {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The deadman pendant's listener or the simulated rig's pendant emulator.
    #[error("the deadman pendant: {what}")]
    Pendant {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// The deadman pendant's key (its file unreadable or not a key).
    #[error(transparent)]
    PendantKey(#[from] drivers::deadman::PendantKeyError),
    /// The episode a replay is recorded into (its log, metadata).
    #[error(transparent)]
    Episode(Box<episode::EpisodeError>),
    #[error("cannot create the episode directory {}", .path.display())]
    CreateEpisodeDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("finishing the replay episode {}", .dir.display())]
    FinishEpisode {
        dir: PathBuf,
        #[source]
        source: Box<episode::EpisodeError>,
    },
    /// A file's contents could not be serialised as JSON.
    #[error(transparent)]
    Json(#[from] serde_json::Error),

    // Replay settings.
    #[error("--speed must be in (0, 10] (1 plays at the recorded rate), got {speed}")]
    ReplaySpeed { speed: f64 },
    #[error("the replay stream rate must be in [50, 1000] Hz, got {hz}")]
    StreamRate { hz: f64 },
    #[error("the approach speed must be in (0, {max}] rad/s, got {speed}")]
    ApproachSpeed { speed: f64, max: f64 },
    #[error("the tracking abort threshold must be in (0, 1] rad, got {threshold}")]
    AbortDeviation { threshold: f64 },

    // The replay's pre-flight.
    #[error("the trajectory has no frames")]
    EmptyTrajectory,
    #[error("frame {frame}: wrist {axis} = {value:.4} m is outside the workspace [{min}, {max}] m")]
    OutsideWorkspace {
        frame: usize,
        axis: char,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("frame {frame}: the wrist target is unreachable within the joint limits ({cause})")]
    Unreachable {
        frame: usize,
        cause: Box<retarget::Error>,
    },
    /// Unreachable, with the joint that was closest to its limit in the frame before.
    #[error(
        "frame {frame}: the wrist target is unreachable within the joint limits ({cause}); in frame {} joint {joint} was at {value:.4} rad, {room:.4} rad from its limit",
        .frame - 1
    )]
    UnreachableNearLimit {
        frame: usize,
        cause: Box<retarget::Error>,
        joint: String,
        value: f64,
        room: f64,
    },
    #[error(
        "frame {frame}: joint {joint} = {value:.4} rad is within {margin} rad of its limit [{lower}, {upper}]"
    )]
    JointMargin {
        frame: usize,
        joint: String,
        value: f64,
        margin: f64,
        lower: f64,
        upper: f64,
    },
    #[error(
        "frame {frame}: joint {joint} would move at {speed:.3} rad/s (limit {limit} rad/s at speed {replay_speed})"
    )]
    JointSpeed {
        frame: usize,
        joint: &'static str,
        speed: f64,
        limit: f64,
        replay_speed: f64,
    },
    #[error("frame {frame}: the hand has 16 joints")]
    HandJointCount { frame: usize },
    #[error("frame {frame}: hand")]
    HandLimits {
        frame: usize,
        #[source]
        source: Box<retarget::Error>,
    },

    // Replay execution.
    #[error("replay aborted during the approach to the first pose: {cause}")]
    ReplayApproachAborted { cause: ArmError },
    #[error(
        "replay stopped by the e-stop during the approach to the first pose: the arm stopped, the hand off"
    )]
    EStopDuringApproach,
    #[error(
        "replay stopped by the e-stop at frame {frame} of {frames}: the arm stopped, the hand off"
    )]
    EStopAtFrame { frame: usize, frames: usize },
    /// The state stream or the command port was lost: the arm was stopped.
    #[error(
        "replay stopped at frame {frame} of {frames}: {cause}; the arm stopped, the hand holding"
    )]
    ReplayLost {
        frame: usize,
        frames: usize,
        cause: ArmError,
    },
    #[error(
        "replay stopped at frame {frame}: joint {joint} is {deviation:.3} rad from its command (limit {limit} rad)"
    )]
    TrackingDeviation {
        frame: usize,
        joint: &'static str,
        deviation: f64,
        limit: f64,
    },

    // Registrations.
    #[error("cannot read the registration {}", .path.display())]
    ReadRegistration {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{} is not a registration file", .path.display())]
    NotARegistration {
        path: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    /// A registration could not be serialised.
    #[error(transparent)]
    Toml(#[from] toml::ser::Error),
    #[error("cannot write the registration {}", .path.display())]
    WriteRegistration {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The registration given as `role`'s places another device.
    #[error("the {role} registration places the {device:?}, not the {role}")]
    WrongRegistration {
        role: &'static str,
        device: RegisteredDevice,
    },
    #[error("cannot read the pairs {}", .path.display())]
    ReadPairs {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{} line {line}: not a pair {{\"marker\": POSE, \"device\": POSE}}", .path.display())]
    NotAPair {
        path: PathBuf,
        line: usize,
        #[source]
        source: serde_json::Error,
    },
    #[error("{} line {line}: the {side} pose", .path.display())]
    BadPose {
        path: PathBuf,
        line: usize,
        /// `marker` or `device`.
        side: &'static str,
        #[source]
        source: PoseError,
    },
    #[error("episode {episode} did not track {object:?} (it tracked {})", .tracked.join(", "))]
    UntrackedObject {
        episode: String,
        object: String,
        tracked: Vec<String>,
    },
    #[error("a registration needs at least 3 pairs with different orientations, got {pairs}")]
    TooFewPairs { pairs: usize },
    /// The registration's solver failed.
    #[error(transparent)]
    Calibration(#[from] calibration::CalibrationError),
}

impl From<retarget::Error> for Error {
    fn from(error: retarget::Error) -> Self {
        Self::Model(Box::new(error))
    }
}

/// A pose read from a pairs file that is not a pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("not finite: position {position:?}, quaternion {quaternion:?}")]
    NotFinite {
        position: [f64; 3],
        quaternion: [f64; 4],
    },
    #[error("the position {position:?} is farther than {limit} m")]
    TooFar { position: [f64; 3], limit: f64 },
    #[error(
        "the quaternion {quaternion:?} has norm {norm}: it must be a unit quaternion [x, y, z, w] (within {tolerance})"
    )]
    NotUnit {
        quaternion: [f64; 4],
        norm: f64,
        tolerance: f64,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model_error() -> retarget::Error {
        retarget::Error::ZeroAxis {
            robot: "xarm6".into(),
            joint: "joint1".into(),
        }
    }

    fn arm_error() -> ArmError {
        ArmError::Protocol {
            device: "xArm6 at 10.0.0.1".into(),
            detail: "short reply".into(),
        }
    }

    /// As the app prints it: the error and its sources joined by ": ".
    fn printed(error: Error) -> String {
        format!("{:#}", anyhow::Error::from(error))
    }

    #[test]
    fn messages_quote_an_inner_error_once_and_name_the_value() {
        let tcp = Vector3::new(0.1234, -0.5, 2.0);
        assert_eq!(
            printed(Error::WristUnreachable {
                tcp,
                source: Box::new(model_error()),
            }),
            "the operator's wrist maps to a TCP at (0.123, -0.500, 2.000) m that the arm cannot reach: check the registrations and --offset: xarm6: joint joint1 has a zero-length axis"
        );
        assert_eq!(
            printed(Error::UnreachableNearLimit {
                frame: 5,
                cause: Box::new(model_error()),
                joint: "joint2".into(),
                value: 1.0,
                room: 0.01,
            }),
            "frame 5: the wrist target is unreachable within the joint limits (xarm6: joint joint1 has a zero-length axis); in frame 4 joint joint2 was at 1.0000 rad, 0.0100 rad from its limit"
        );
        assert_eq!(
            printed(Error::StateLost { cause: arm_error() }),
            "teleop stopped: xArm6 at 10.0.0.1: protocol error: short reply; the arm stopped, the hand holding"
        );
        assert_eq!(
            printed(Error::Retargeter {
                cause: Box::new(model_error())
            }),
            "xarm6: joint joint1 has a zero-length axis"
        );
        assert_eq!(
            printed(model_error().into()),
            "xarm6: joint joint1 has a zero-length axis"
        );
    }

    #[test]
    fn file_messages_name_the_file_and_the_line() {
        let path = PathBuf::from("/data/pairs.jsonl");
        let source = serde_json::from_str::<u8>("x").err();
        let Some(source) = source else {
            panic!("`x` parsed as a number");
        };
        let text = source.to_string();
        assert_eq!(
            printed(Error::NotAPair {
                path: path.clone(),
                line: 3,
                source,
            }),
            format!(
                "/data/pairs.jsonl line 3: not a pair {{\"marker\": POSE, \"device\": POSE}}: {text}"
            )
        );
        assert_eq!(
            printed(Error::BadPose {
                path,
                line: 4,
                side: "marker",
                source: PoseError::TooFar {
                    position: [1.0, 2.0, 30.0],
                    limit: 20.0,
                },
            }),
            "/data/pairs.jsonl line 4: the marker pose: the position [1.0, 2.0, 30.0] is farther than 20 m"
        );
        assert_eq!(
            printed(Error::UntrackedObject {
                episode: "e1".into(),
                object: "flange".into(),
                tracked: vec!["bottle".into(), "bowl".into()],
            }),
            "episode e1 did not track \"flange\" (it tracked bottle, bowl)"
        );
        assert_eq!(
            printed(Error::WrongRegistration {
                role: "robot",
                device: RegisteredDevice::Glove,
            }),
            "the robot registration places the Glove, not the robot"
        );
    }

    #[test]
    fn errors_cross_threads() {
        fn send_sync<T: Send + Sync + 'static>() {}
        send_sync::<Error>();
    }
}
