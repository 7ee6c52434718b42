//! A replay recorded as an episode (`rig replay --record DIR`): a thread owns the episode's
//! writer and writes the replay's commanded and measured records as they arrive, so that what
//! reached it is on disk within a second if the process dies.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, Sender};

use episode::{EpisodeKind, EpisodeMeta, EpisodeStatus, EpisodeWriter, Outcome, RobotRecord};

use crate::{Error, Result};

fn episode_error(error: episode::EpisodeError) -> Error {
    Error::Episode(Box::new(error))
}

/// The thread that writes a replay's records into its episode.
#[derive(Debug)]
pub struct ReplayRecorder {
    /// Where the replay sends its records.
    pub sender: Sender<RobotRecord>,
    thread: std::thread::JoinHandle<Result<EpisodeWriter>>,
}

impl ReplayRecorder {
    /// Starts the episode `name` under `root`: the replay of `trajectory` at `rate_hz` on the
    /// arm `arm`.
    pub fn start(
        root: &Path,
        name: String,
        trajectory: &Path,
        rate_hz: f64,
        arm: String,
        simulated: bool,
    ) -> Result<Self> {
        std::fs::create_dir_all(root).map_err(|source| Error::CreateEpisodeDir {
            path: root.to_owned(),
            source,
        })?;
        let meta = EpisodeMeta {
            name,
            kind: EpisodeKind::Replay,
            task: format!("replay of {}", trajectory.display()),
            objects: Vec::new(),
            cameras: Vec::new(),
            fps: rate_hz,
            width: 0,
            height: 0,
            started_unix_ms: 0,
            status: EpisodeStatus::Recording,
            outcome: None,
            frame_sets: 0,
            duration_s: 0.0,
            simulated,
            t_world_pelvis: None,
            notes: vec![format!("on the {arm}")],
        };
        let mut writer = EpisodeWriter::create(root, meta, 100_000_000).map_err(episode_error)?;
        let (sender, receiver): (Sender<RobotRecord>, Receiver<RobotRecord>) =
            std::sync::mpsc::channel();
        let origin = std::time::Instant::now();
        let thread = std::thread::Builder::new()
            .name("replay-recorder".into())
            .spawn(move || -> Result<EpisodeWriter> {
                // Every 50 ms: what has arrived into the log, then the flush / sync policy.
                loop {
                    match receiver.recv_timeout(std::time::Duration::from_millis(50)) {
                        Ok(record) => {
                            writer.write_record(record, origin).map_err(episode_error)?;
                            writer
                                .write_robot(&receiver, origin)
                                .map_err(episode_error)?;
                        }
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                            return Ok(writer);
                        }
                    }
                    writer.maybe_flush().map_err(episode_error)?;
                }
            })
            .map_err(Error::Thread)?;
        Ok(Self { sender, thread })
    }

    /// Finishes the episode: complete and a success when the replay ran to its end, stopped
    /// and a failure with the reason otherwise.
    pub fn finish(self, error: Option<String>) -> Result<EpisodeMeta> {
        let Self { sender, thread } = self;
        drop(sender);
        let writer = thread
            .join()
            .map_err(|_| Error::Panicked("replay recorder"))??;
        let dir: PathBuf = writer.dir().to_owned();
        let meta = match error {
            None => writer.finish(EpisodeStatus::Complete, Some(Outcome::Success), Vec::new()),
            Some(e) => writer.finish(
                EpisodeStatus::Stopped,
                Some(Outcome::Failure),
                vec![format!("stopped: {e}")],
            ),
        }
        .map_err(|source| Error::FinishEpisode {
            dir,
            source: Box::new(source),
        })?;
        Ok(meta)
    }
}
