//! The rig file's errors. Each names the file, and the section and key at fault; where another
//! crate refused a value, its error is the source.

use std::path::PathBuf;

/// What is wrong with a rig file, or with opening what it describes.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("cannot read the rig file {}", .path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Not TOML, or a key of the wrong type or unknown.
    #[error("the rig file {} is not valid", .path.display())]
    Parse {
        path: PathBuf,
        #[source]
        source: Box<toml::de::Error>,
    },
    /// A key the command needs is missing.
    #[error("the rig file {file} is not valid")]
    Missing {
        file: String,
        #[source]
        source: MissingKey,
    },
    /// A value that cannot be used; the message names the file, the section and the key.
    #[error("{0}")]
    Invalid(String),
    /// `[realtime] priority` out of range.
    #[error("the rig file {file}: [realtime] priority")]
    Realtime {
        file: String,
        #[source]
        source: drivers::realtime::InvalidPriority,
    },
    /// `[arm] tcp_offset` refused (the message gives the value).
    #[error("{key}")]
    TcpOffset {
        key: String,
        #[source]
        source: Box<teleop::devices::DeviceError>,
    },
    /// `[glove] source` is not an address.
    #[error("{key}")]
    GloveSource {
        key: String,
        #[source]
        source: drivers::source::SourceFilterError,
    },
    /// The capture's models or sources (their own message names the file or camera).
    #[error(transparent)]
    Capture(#[from] capture::Error),
    /// Connecting to the robot's devices.
    #[error(transparent)]
    Device(Box<teleop::devices::DeviceError>),
}

/// A key the command needs, missing from the file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("missing field `{0}`")]
pub struct MissingKey(pub &'static str);

impl From<teleop::devices::DeviceError> for Error {
    fn from(e: teleop::devices::DeviceError) -> Self {
        Error::Device(Box::new(e))
    }
}

impl Error {
    /// A value that cannot be used, with its message.
    pub(crate) fn invalid(message: String) -> Self {
        Error::Invalid(message)
    }
}

/// A rig file's result.
pub type Result<T> = std::result::Result<T, Error>;
