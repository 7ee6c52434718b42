//! [`Error`]: what failed in reading episodes for a dataset or in writing one, naming the
//! episode, file, camera or value at fault.
//!
//! The messages are written for `{:#}` (an error and its sources joined with ": "): a variant
//! with a source says what was being done, the source says what went wrong.

use std::path::PathBuf;

use episode::EpisodeKind;

/// The crate's result.
pub type Result<T> = std::result::Result<T, Error>;

/// What failed in reading episodes for a dataset or in writing one.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An episode could not be scanned for or loaded.
    #[error(transparent)]
    Episode(#[from] episode::EpisodeError),
    /// A path named as episodes holds none.
    #[error("{}: neither an episode nor a directory of episodes", .path.display())]
    NotEpisodes { path: PathBuf },
    /// A path named as an episode does not exist.
    #[error("{}: no such episode", .path.display())]
    NoSuchEpisode { path: PathBuf },
    /// Nothing was left to export.
    #[error("no episodes to export (failures are left out without --include-failures)")]
    NoEpisodes,
    /// An episode still being recorded (or never closed) and not accepted as damaged.
    #[error(
        "episode {} is unfinished (the recorder stopped without closing it): `{command} --out {}` recovers it first",
        .dir.display(),
        .root.display()
    )]
    Unfinished {
        dir: PathBuf,
        /// The command that recovers it.
        command: &'static str,
        /// Its directory of episodes.
        root: PathBuf,
    },
    /// A replay episode: it has no frames.
    #[error(
        "episode {} is a replay (the robot's actions and states, no cameras): it has no frames to export as a dataset",
        .dir.display()
    )]
    Replay { dir: PathBuf },
    /// An episode without frame-sets.
    #[error("episode {}: no frame-sets", .dir.display())]
    NoFrameSets { dir: PathBuf },
    /// No frame of the episode has a value of `what` to fill the others with.
    #[error("episode {episode}: no frame has {what}")]
    NoValidFrame { episode: String, what: String },
    /// Carrying the task's object through its tracking gaps failed.
    #[error("episode {episode}: filling the {object}'s gaps")]
    FillingGaps {
        episode: String,
        object: String,
        #[source]
        source: Box<Error>,
    },
    /// A frame's vector (`vector`: "O", "H") is not a valid record.
    #[error("frame {frame}: {vector}")]
    Channels {
        frame: usize,
        vector: &'static str,
        #[source]
        source: Box<retarget::Error>,
    },
    /// A teleop episode without actions.
    #[error("teleop episode {episode}: no action was recorded")]
    NoActions { episode: String },
    /// A teleop episode without measured arm or hand states.
    #[error("teleop episode {episode}: no measured arm or hand state was recorded")]
    NoRobotState { episode: String },
    /// A teleop episode's `series` ("action", "arm state", "hand state") has no sample.
    #[error("teleop episode {episode}: no {series}")]
    NoSample {
        episode: String,
        series: &'static str,
    },
    /// An action for another hand than the Allegro's 16 joints.
    #[error(
        "teleop episode {episode}: an action at {t:.3} s has {joints} hand joints, the Allegro has 16"
    )]
    ActionHandJoints {
        episode: String,
        /// s on the episode's timeline.
        t: f64,
        joints: usize,
    },
    /// A measured hand state that does not make the state's channels.
    #[error("teleop episode {episode}: a hand state at {t:.3} s has {joints} joints")]
    HandStateJoints {
        episode: String,
        /// s on the episode's timeline.
        t: f64,
        joints: usize,
    },
    /// Episodes of two kinds in one dataset.
    #[error(
        "episode {episode} is a {kind:?} episode, episode {first} a {first_kind:?} one: a dataset holds one kind (their features differ)"
    )]
    MixedKinds {
        episode: String,
        kind: EpisodeKind,
        first: String,
        first_kind: EpisodeKind,
    },
    /// Episodes of two rates or image sizes in one dataset.
    #[error(
        "episode {episode} is {width} × {height} at {fps} Hz, episode {first} is {first_width} × {first_height} at {first_fps} Hz: a dataset has one rate and size"
    )]
    MixedFormats {
        episode: String,
        width: u32,
        height: u32,
        fps: f64,
        first: String,
        first_width: u32,
        first_height: u32,
        first_fps: f64,
    },
    /// A selected camera that an episode lacks.
    #[error("episode {episode} has no camera {camera} (it has {})", .cameras.join(", "))]
    NoCamera {
        episode: String,
        camera: String,
        /// The episode's cameras.
        cameras: Vec<String>,
    },
    /// The output directory holds a dataset already.
    #[error("{}: a dataset exists there already", .dir.display())]
    DatasetExists { dir: PathBuf },
    /// A directory or file could not be created.
    #[error("cannot create {}", .path.display())]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file could not be written (the message is the I/O error's).
    #[error("{io}")]
    Write { path: PathBuf, io: std::io::Error },
    /// A parquet writer could not be opened on the file.
    #[error("{}", .path.display())]
    ParquetOpen {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// A parquet file could not be written.
    #[error("writing {}", .path.display())]
    ParquetWrite {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// A video encoding option out of its range.
    #[error("video {option} {value:?}: expected {expected}")]
    BadVideoOption {
        option: &'static str,
        value: String,
        expected: &'static str,
    },
    /// The `ffmpeg` program could not be started.
    #[error(
        "cannot run ffmpeg ({}): the LeRobot export encodes its videos with it (Debian: apt-get install ffmpeg; or --ffmpeg PATH)",
        .program.display()
    )]
    FfmpegMissing {
        program: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `ffmpeg` lacks the encoder asked for.
    #[error("ffmpeg ({}) has no {encoder} encoder (see `ffmpeg -encoders`; choose another with --vcodec)", .program.display())]
    FfmpegNoEncoder {
        program: PathBuf,
        encoder: &'static str,
    },
    /// `ffmpeg` failed while encoding a video.
    #[error("ffmpeg failed writing {}: {what}: {stderr}", .path.display())]
    FfmpegFailed {
        path: PathBuf,
        what: String,
        /// The tail of what ffmpeg printed.
        stderr: String,
    },
    /// Waiting for `ffmpeg` failed.
    #[error("waiting for ffmpeg writing {}", .path.display())]
    FfmpegWait {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A frame of another size than the video's.
    #[error("{}: a frame of {bytes} bytes, the video's frames have {expected}", .path.display())]
    FrameSize {
        path: PathBuf,
        bytes: usize,
        expected: usize,
    },
    /// An episode's video could not be opened.
    #[error("{}: OpenCV could not open the video", .path.display())]
    VideoOpen { path: PathBuf },
    /// An episode's video is shorter than its log says.
    #[error("{}: ends at frame {frames}, the log refers to frame {wanted}", .path.display())]
    VideoEnds {
        path: PathBuf,
        /// Frames the video has.
        frames: u64,
        wanted: u64,
    },
    /// A feature's statistics are not finite (a NaN or infinite value in the data).
    #[error(
        "the statistics of {feature} channel {channel} are {value}: the data holds a non-finite value"
    )]
    NotFinite {
        feature: String,
        channel: usize,
        value: f64,
    },
    /// The progress log could not be written.
    #[error(transparent)]
    Log(std::io::Error),
    /// A table could not be built.
    #[error(transparent)]
    Arrow(#[from] arrow_schema::ArrowError),
    /// Reading or writing a video failed in OpenCV.
    #[error(transparent)]
    OpenCv(#[from] opencv::Error),
    /// A value could not be serialised as JSON.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

#[cfg(test)]
mod tests {
    use retarget::repr::{FrameRecord, ObjectFrame};

    use super::*;

    /// The message and its sources joined with ": ", as the app prints errors (anyhow's `{:#}`).
    fn chain(error: &dyn std::error::Error) -> String {
        let mut text = error.to_string();
        let mut source = error.source();
        while let Some(s) = source {
            text += &format!(": {s}");
            source = s.source();
        }
        text
    }

    #[test]
    fn a_bad_frame_in_a_gap_fill_names_the_episode_the_object_and_the_frame() {
        let Err(inner) = ObjectFrame::from_channels(&[0.0; 3]) else {
            panic!("three channels read as O");
        };
        let expected = format!("episode e: filling the book's gaps: frame 3: O: {inner}");
        let error = Error::FillingGaps {
            episode: "e".into(),
            object: "book".into(),
            source: Box::new(Error::Channels {
                frame: 3,
                vector: "O",
                source: Box::new(inner),
            }),
        };
        assert_eq!(chain(&error), expected);
        assert_eq!(error.to_string(), "episode e: filling the book's gaps");
    }

    #[test]
    fn messages_read_as_before_the_typed_error() {
        let unfinished = Error::Unfinished {
            dir: "/r/e".into(),
            command: "rig record mocap",
            root: "/r".into(),
        };
        assert_eq!(
            unfinished.to_string(),
            "episode /r/e is unfinished (the recorder stopped without closing it): `rig record mocap --out /r` recovers it first"
        );
        let joints = Error::ActionHandJoints {
            episode: "t".into(),
            t: 1.23456,
            joints: 4,
        };
        assert_eq!(
            joints.to_string(),
            "teleop episode t: an action at 1.235 s has 4 hand joints, the Allegro has 16"
        );
        let io = || std::io::Error::from(std::io::ErrorKind::NotFound);
        let create = Error::Create {
            path: "/x/y".into(),
            source: io(),
        };
        assert_eq!(chain(&create), format!("cannot create /x/y: {}", io()));
        let write = Error::Write {
            path: "/x/y".into(),
            io: io(),
        };
        assert_eq!(chain(&write), io().to_string());
        let camera = Error::NoCamera {
            episode: "e".into(),
            camera: "cam09".into(),
            cameras: vec!["cam00".into(), "cam01".into()],
        };
        assert_eq!(
            camera.to_string(),
            "episode e has no camera cam09 (it has cam00, cam01)"
        );
    }
}
