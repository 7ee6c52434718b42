//! The capture's errors ([`Error`]): what failed, naming the device, file or value at fault, with
//! the error of our other crates beneath it (the episode's, the trigger box's, a camera's, the
//! tracker's, the glove's) as its source (a setup's errors name its file first); and
//! [`is_disk_full`], which tells a full disk apart.

use std::path::PathBuf;

use calibration::CalibrationError;
use calibration::board::Dictionary;
use drivers::capture::CaptureError;
use drivers::glove::codec::GloveCodecError;
use drivers::glove::hands::SampleError;
use drivers::trigger::driver::TriggerError;
use episode::EpisodeError;

/// A capture's result.
pub type Result<T> = std::result::Result<T, Error>;

/// What failed in a capture or its live view.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The pipeline has no camera or no object.
    #[error("a capture needs at least one camera and one object to track")]
    NothingToCapture { cameras: usize, objects: usize },
    /// A setup's frame rate is not a positive number (`file` names the setup's file).
    #[error("{file}: fps = {fps}: must be more than 0")]
    SetupFps { file: String, fps: f64 },
    /// A setup names no calibration file.
    #[error("{file}: calibration is empty: the calibration file from `rig calibrate cameras`")]
    CalibrationEmpty { file: String },
    /// A setup's object number `index` names no model file.
    #[error("{file}: objects[{index}] is empty: an object model file")]
    ObjectPathEmpty { file: String, index: usize },
    /// A setup's calibration file (`path`, as the setup gives it) could not be loaded.
    #[error("{file}: calibration = {path:?}")]
    CalibrationFile {
        file: String,
        path: PathBuf,
        #[source]
        source: Box<CalibrationError>,
    },
    /// A setup's object model number `index` (`path`, as the setup gives it) could not be loaded.
    #[error("{file}: objects[{index}] = {path:?}")]
    ObjectFile {
        file: String,
        index: usize,
        path: PathBuf,
        #[source]
        source: Box<CalibrationError>,
    },
    /// A setup's objects use more than one marker dictionary.
    #[error(
        "{file}: every object must use one marker dictionary ({first} uses {}, {other} uses {})",
        .first_dictionary.name(),
        .other_dictionary.name()
    )]
    MixedDictionaries {
        file: String,
        first: String,
        first_dictionary: Dictionary,
        other: String,
        other_dictionary: Dictionary,
    },
    /// A setup's camera is not in its calibration file (which has the cameras `calibrated`).
    #[error(
        "{file}: camera {camera} is not in the calibration {} (it has {})",
        .calibration.display(),
        .calibrated.join(", ")
    )]
    CameraNotCalibrated {
        file: String,
        camera: String,
        calibration: PathBuf,
        calibrated: Vec<String>,
    },
    /// The episode, its log or a camera's video (the episode's error names the file).
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// A camera's frame source.
    #[error(transparent)]
    Camera(#[from] CaptureError),
    /// Marker detection or multi-view tracking.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// The trigger box (its error names the port).
    #[error(transparent)]
    Trigger(#[from] TriggerError),
    /// The trigger box on `port` gave no pulse stream.
    #[error("trigger box on {port}: no pulse stream")]
    NoPulseStream { port: String },
    /// The trigger box on `port` went silent after `received` pulses.
    #[error(
        "trigger box on {port}: no pulse for {silent_s} s ({received} received before; it stopped pulsing); the capture stops"
    )]
    TriggerSilent {
        port: String,
        silent_s: u64,
        received: u64,
    },
    /// The pulse stream of the trigger box on `port` ended.
    #[error("trigger box on {port}: the pulse stream ended; the capture stops")]
    PulseStreamEnded { port: String },
    /// A datagram the stepped glove made itself did not decode.
    #[error("the glove emulator's own datagram")]
    GloveDatagram {
        #[source]
        source: GloveCodecError,
    },
    /// A glove sample without the hands in it.
    #[error(transparent)]
    GloveSample(#[from] SampleError),
    /// The glove's receiver, its runtime or its emulator could not start.
    #[error(transparent)]
    GloveIo(std::io::Error),
    /// A capture thread (a camera's, the trigger's) could not start.
    #[error(transparent)]
    Thread(std::io::Error),
    /// A frame of camera `camera` that cannot be made grey for detection.
    #[error("camera {camera}: {detail}")]
    CameraFrame { camera: String, detail: String },
    /// The trigger thread panicked.
    #[error("the trigger thread panicked")]
    TriggerPanicked,
    /// The worker of camera `camera` (its index) panicked.
    #[error("a camera thread panicked")]
    CameraPanicked { camera: usize },
    /// `--view` was given something that is no live view target.
    #[error("--view {text:?}: `spawn`, a viewer URL (rerun+http://host:9876/proxy) or a FILE.rrd")]
    ViewTarget { text: String },
    /// A live view was asked of a rig built without the `rerun` feature.
    #[error(
        "this rig was built without the live view: build it with `cargo build --release --features rerun`"
    )]
    NoLiveView,
    /// The rerun viewer could not be started.
    #[cfg(feature = "rerun")]
    #[error("cannot start the rerun viewer (is `rerun` on the PATH?)")]
    ViewerSpawn {
        #[source]
        source: rerun::RecordingStreamError,
    },
    /// The rerun viewer at `url` could not be reached.
    #[cfg(feature = "rerun")]
    #[error("cannot reach the rerun viewer at {url}")]
    ViewerConnect {
        url: String,
        #[source]
        source: rerun::RecordingStreamError,
    },
    /// The live view's `.rrd` file could not be written.
    #[cfg(feature = "rerun")]
    #[error("cannot write the live view to {}", .path.display())]
    ViewSave {
        path: PathBuf,
        #[source]
        source: rerun::RecordingStreamError,
    },
    /// Logging to the live view.
    #[cfg(feature = "rerun")]
    #[error(transparent)]
    View(#[from] rerun::RecordingStreamError),
    /// Encoding a camera's image for the live view.
    #[cfg(feature = "rerun")]
    #[error(transparent)]
    ViewImage(opencv::Error),
}

/// Whether an error is the recorder's disk running full: a capture's [`Error`], the episode's
/// own, or any error with one of them in its chain (an `anyhow::Error` passes `error.as_ref()`).
pub fn is_disk_full(error: &(dyn std::error::Error + 'static)) -> bool {
    let mut next = Some(error);
    while let Some(e) = next {
        if matches!(
            e.downcast_ref::<Error>(),
            Some(Error::Episode(EpisodeError::DiskFull { .. }))
        ) || matches!(
            e.downcast_ref::<EpisodeError>(),
            Some(EpisodeError::DiskFull { .. })
        ) {
            return true;
        }
        next = e.source();
    }
    false
}

/// An error and its sources joined by ": ", as anyhow's `{:#}` prints them (the episode's notes
/// and the report say why a capture stopped in these words).
pub(crate) struct Chain<'a>(pub(crate) &'a (dyn std::error::Error + 'static));

impl std::fmt::Display for Chain<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)?;
        let mut next = self.0.source();
        while let Some(e) = next {
            write!(f, ": {e}")?;
            next = e.source();
        }
        Ok(())
    }
}
