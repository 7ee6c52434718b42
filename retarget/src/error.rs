use std::path::PathBuf;

/// Errors of geometry, representations and kinematics. Each variant names the robot, joint, link,
/// record or file at fault and carries the offending value.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("cannot read the URDF {}", path.display())]
    UrdfFile {
        path: PathBuf,
        #[source]
        source: urdf_rs::UrdfError,
    },
    #[error("cannot parse the URDF of {what}")]
    UrdfText {
        what: String,
        #[source]
        source: urdf_rs::UrdfError,
    },
    #[error("{robot}: joint {joint} has type {kind}, which the kinematics do not support")]
    UnsupportedJoint {
        robot: String,
        joint: String,
        kind: String,
    },
    #[error("{robot}: joint {joint} has a zero-length axis")]
    ZeroAxis { robot: String, joint: String },
    #[error("{robot}: the joints do not form a tree: {detail}")]
    NotATree { robot: String, detail: String },
    #[error("{robot}: no link named {link:?}")]
    UnknownLink { robot: String, link: String },
    #[error("{robot}: no actuated joint named {joint:?}")]
    UnknownJoint { robot: String, joint: String },
    #[error(
        "{robot}: the model's actuated joints do not match the expected joint order \
         (missing: {missing:?}, unexpected: {unexpected:?})"
    )]
    JointOrder {
        robot: String,
        missing: Vec<String>,
        unexpected: Vec<String>,
    },
    #[error("{robot} takes {expected} joint values ({first} .. {last}), got {found}")]
    JointCount {
        robot: String,
        expected: usize,
        found: usize,
        first: String,
        last: String,
    },
    #[error("{robot}: joint {joint} is {value}, not a finite number")]
    NonFiniteJoint {
        robot: String,
        joint: String,
        value: f64,
    },
    #[error("{robot}: joint {joint} = {value} is outside its limits [{lower}, {upper}]")]
    OutsideLimits {
        robot: String,
        joint: String,
        value: f64,
        lower: f64,
        upper: f64,
    },
    #[error("a 6D rotation {values:?} is degenerate: its two rows are (nearly) zero or parallel")]
    DegenerateRotation6d { values: [f64; 6] },
    #[error("a {record} frame has {expected} channels, got {found}")]
    ChannelCount {
        record: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("{record} frame {frame}, channel {channel}: {value} is not a finite number")]
    NonFiniteChannel {
        record: &'static str,
        frame: usize,
        channel: String,
        value: f32,
    },
    #[error("{record} frame {frame}: {detail}")]
    BadFrame {
        record: &'static str,
        frame: usize,
        detail: String,
    },
    #[error("a trajectory rate must be a positive number of frames per second, got {rate_hz}")]
    InvalidRate { rate_hz: f64 },
    #[error(
        "{robot}: inverse kinematics found no solution in {iterations} iterations \
         (residual {position_error:.2e} m, {orientation_error:.2e} rad)"
    )]
    NoIkSolution {
        robot: String,
        iterations: usize,
        position_error: f64,
        orientation_error: f64,
    },
    #[error("{method} retargeting failed: residual {residual:.4} m (limit {limit} m)")]
    RetargetFailed {
        method: &'static str,
        residual: f64,
        limit: f64,
    },
    /// A retargeter's or the hand fit's setting that cannot be used (a NaN fails).
    #[error("{what}: {setting} = {value} must be {expected}")]
    InvalidSetting {
        /// Whose setting: `[retargeter] kind = "fingertip"`, `hand fit`.
        what: String,
        setting: String,
        value: f64,
        expected: String,
    },
    /// A flat-hand calibration frame that is not a flat hand.
    #[error("flat-hand calibration: {detail}")]
    NotAFlatHand { detail: String },
    #[error("a rotation matrix must be orthonormal with determinant +1 (error {error:e})")]
    NotARotation { error: f64 },
}
