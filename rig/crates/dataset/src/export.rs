//! Datasets from recorded episodes: a LeRobot v3 dataset ([`lerobot`](fn@lerobot)), and the
//! plain per-episode O / H / R arrays the learned retargeter trains on
//! ([`trajectories`](fn@trajectories)); the episodes named on the command line
//! ([`collect_episodes`]).
//!
//! Both read the same per-frame table of an episode ([`EpisodeFrames`]): one row per frame-set
//! at the capture rate, O from the tracker's pose of the task's object, H from the glove's hand
//! at the frame-set's time, and for teleop episodes R (the action in force at that time: the
//! flange target and the hand targets actually sent) and the measured arm and hand joints. A frame
//! where the tracker lost the object (or no glove sample was young enough) repeats the nearest
//! valid value and says so in `object_tracked` / `hand_valid`; in the simulated rig's human task
//! demos the task's object is instead carried with the glove's hand where the hand held it
//! (`object_carried` says so), and rests on the table where it did not ([`crate::gaps`]).

use std::path::PathBuf;

use episode::{self, Damaged, Episode, Outcome};

use crate::{Error, Result};

mod encode;
mod frames;
mod lerobot;
mod lerobot_meta;
mod stats;
mod table;
mod trajectories;
mod video;

pub use encode::{FfmpegEncoder, UnknownCodec, VideoCodec, VideoEncoding};
pub use frames::{
    EpisodeFrames, MOCAP_STATE_CHANNELS, RobotFrames, STATE_CHANNELS, mocap_state_channel_names,
    state_channel_names,
};
pub use lerobot::{LerobotOptions, LerobotProgress, lerobot, lerobot_with};
pub use lerobot_meta::{Feature, LerobotInfo, Splits, VideoInfo};
pub use stats::{FeatureStats, ImageStats, QUANTILES, StatsEntry};
pub use trajectories::{
    ErrorSummary, ObjectErrors, TrajectoryEntry, TrajectoryIndex, trajectories,
};

/// The episode directories named on the command line (an argument that is not itself an episode
/// is searched one level down); an episode whose log is not whole is an error naming it.
pub fn collect_episodes(paths: &[PathBuf], include_failures: bool) -> Result<Vec<Episode>> {
    collect_episodes_with(paths, include_failures, Damaged::Refuse)
}

/// As [`collect_episodes`]; with [`Damaged::Accept`] an episode whose log is cut or damaged is
/// used as far as it is intact, with a warning giving the frame-sets lost. A directory of
/// episodes skips (with a warning) a sibling whose `episode.json` cannot be read.
pub fn collect_episodes_with(
    paths: &[PathBuf],
    include_failures: bool,
    damaged: Damaged,
) -> Result<Vec<Episode>> {
    let mut dirs = Vec::new();
    for path in paths {
        if path.join(episode::META).is_file() {
            dirs.push(path.clone());
        } else if path.is_dir() {
            let found = episode::scan(path)?;
            if found.is_empty() {
                return Err(Error::NotEpisodes { path: path.clone() });
            }
            dirs.extend(found.into_iter().map(|(d, _)| d));
        } else {
            return Err(Error::NoSuchEpisode { path: path.clone() });
        }
    }
    let mut out = Vec::new();
    for dir in dirs {
        let episode = Episode::load_with(&dir, damaged)?;
        if episode.meta.outcome == Some(Outcome::Failure) && !include_failures {
            continue;
        }
        out.push(episode);
    }
    if out.is_empty() {
        return Err(Error::NoEpisodes);
    }
    Ok(out)
}

/// `--accept-damaged` as the loader's choice.
pub fn damaged(accept: bool) -> Damaged {
    if accept {
        Damaged::Accept
    } else {
        Damaged::Refuse
    }
}
