//! The LeRobot dataset's `meta/info.json` ([`LerobotInfo`]: its features, rate, sizes and file
//! layout); `meta/stats.json` is [`super::stats`]'s.
//!
//! The records' fields are in alphabetical order: these files were written from a
//! `serde_json::Value` (whose keys are sorted) before these types, and stay byte-identical. A test
//! checks the order.

use std::collections::BTreeMap;

use retarget::repr::{FrameRecord, HumanHandFrame, ObjectFrame, RobotActionFrame};
use serde::Serialize;

use super::encode::VideoEncoding;
use super::frames::{
    EpisodeFrames, MOCAP_STATE_CHANNELS, STATE_CHANNELS, mocap_state_channel_names,
    state_channel_names,
};
#[cfg(test)]
use super::stats::FeatureStats;

/// What [`lerobot`](fn@crate::export::lerobot) wrote: `meta/info.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LerobotInfo {
    pub chunks_size: u32,
    pub codebase_version: &'static str,
    pub data_files_size_in_mb: u32,
    pub data_path: &'static str,
    /// By key: `observation.images.<camera>`, `observation.object`, `timestamp`, ….
    pub features: BTreeMap<String, Feature>,
    pub fps: f64,
    /// `xarm6_allegro` for teleop episodes, `human_mocap` for mocap ones.
    pub robot_type: &'static str,
    pub splits: Splits,
    pub total_episodes: usize,
    pub total_frames: usize,
    pub total_tasks: usize,
    pub video_files_size_in_mb: u32,
    pub video_path: &'static str,
}

/// The dataset's splits: all episodes train.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Splits {
    /// `0:<episodes>`.
    pub train: String,
}

/// One feature of the dataset: its type, shape and channel names.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Feature {
    pub dtype: &'static str,
    /// Videos only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub info: Option<VideoInfo>,
    pub names: Option<Vec<String>>,
    pub shape: Vec<usize>,
}

/// A video feature's encoding, as LeRobot 0.7's `get_video_info` records it: the stream's
/// properties and the encoder's settings (`video.g`, `video.crf`, …).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VideoInfo {
    pub has_audio: bool,
    /// LeRobot 0.7's depth flag (`is_depth_map`); `video.is_depth_map` is its older name.
    pub is_depth_map: bool,
    #[serde(rename = "video.channels")]
    pub channels: u32,
    /// The stream's codec (`av1`, `h264`, `hevc`).
    #[serde(rename = "video.codec")]
    pub codec: &'static str,
    #[serde(rename = "video.crf")]
    pub crf: Option<u32>,
    #[serde(rename = "video.extra_options")]
    pub extra_options: BTreeMap<String, String>,
    #[serde(rename = "video.fast_decode")]
    pub fast_decode: u8,
    #[serde(rename = "video.fps")]
    pub fps: f64,
    /// The keyframe interval, frames.
    #[serde(rename = "video.g")]
    pub g: Option<u32>,
    #[serde(rename = "video.height")]
    pub height: u32,
    #[serde(rename = "video.is_depth_map")]
    pub is_depth_map_legacy: bool,
    #[serde(rename = "video.pix_fmt")]
    pub pix_fmt: String,
    #[serde(rename = "video.preset")]
    pub preset: Option<String>,
    #[serde(rename = "video.width")]
    pub width: u32,
}

impl Feature {
    /// A camera's `width` × `height` video at `fps`, encoded as `encoding` says.
    fn video(width: u32, height: u32, fps: f64, encoding: &VideoEncoding) -> Self {
        Self {
            dtype: "video",
            info: Some(VideoInfo {
                has_audio: false,
                is_depth_map: false,
                channels: 3,
                codec: encoding.codec.stream_name(),
                crf: encoding.crf,
                extra_options: BTreeMap::new(),
                fast_decode: encoding.fast_decode,
                fps,
                g: encoding.g,
                height,
                is_depth_map_legacy: false,
                pix_fmt: encoding.pix_fmt.clone(),
                preset: encoding.effective_preset().map(str::to_owned),
                width,
            }),
            names: Some(vec!["height".into(), "width".into(), "channels".into()]),
            shape: vec![height as usize, width as usize, 3],
        }
    }

    /// A `float32` vector of `channels` channels with these names.
    fn vector(channels: usize, names: Vec<String>) -> Self {
        Self {
            dtype: "float32",
            info: None,
            names: Some(names),
            shape: vec![channels],
        }
    }

    /// One value of `dtype` per frame.
    fn scalar(dtype: &'static str) -> Self {
        Self {
            dtype,
            info: None,
            names: None,
            shape: vec![1],
        }
    }
}

/// The features of a dataset of `teleop` (or mocap) episodes filmed by `selected` cameras.
fn features(
    first: &EpisodeFrames,
    selected: &[String],
    encoding: &VideoEncoding,
    teleop: bool,
) -> BTreeMap<String, Feature> {
    let mut features = BTreeMap::new();
    for name in selected {
        features.insert(
            format!("observation.images.{name}"),
            Feature::video(first.width, first.height, first.fps, encoding),
        );
    }
    let mut insert = |key: &str, feature| {
        features.insert(key.to_owned(), feature);
    };
    insert(
        "observation.object",
        Feature::vector(ObjectFrame::CHANNELS, ObjectFrame::channel_names()),
    );
    insert("observation.object_tracked", Feature::scalar("bool"));
    insert(
        "observation.hand",
        Feature::vector(HumanHandFrame::CHANNELS, HumanHandFrame::channel_names()),
    );
    insert("observation.hand_valid", Feature::scalar("bool"));
    if teleop {
        insert(
            "action",
            Feature::vector(
                RobotActionFrame::CHANNELS,
                RobotActionFrame::channel_names(),
            ),
        );
        insert("action_valid", Feature::scalar("bool"));
        insert(
            "observation.state",
            Feature::vector(STATE_CHANNELS, state_channel_names()),
        );
    } else {
        // The demonstrator's hand and the object as the state, the next frame's as the action
        // (named per channel, so that LeRobot's tools plot them).
        insert(
            "observation.state",
            Feature::vector(MOCAP_STATE_CHANNELS, mocap_state_channel_names()),
        );
        insert(
            "action",
            Feature::vector(MOCAP_STATE_CHANNELS, mocap_state_channel_names()),
        );
    }
    for (key, dtype) in [
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ] {
        insert(key, Feature::scalar(dtype));
    }
    features
}

impl LerobotInfo {
    /// The info of a dataset of `frames` (`first` among them) with `tasks` tasks, filmed by
    /// `selected` cameras whose videos are encoded as `encoding` says.
    pub(super) fn new(
        frames: &[EpisodeFrames],
        first: &EpisodeFrames,
        tasks: usize,
        selected: &[String],
        encoding: &VideoEncoding,
    ) -> Self {
        let teleop = first.kind == episode::EpisodeKind::Teleop;
        Self {
            codebase_version: "v3.0",
            robot_type: if teleop {
                "xarm6_allegro"
            } else {
                "human_mocap"
            },
            total_episodes: frames.len(),
            total_frames: frames.iter().map(EpisodeFrames::len).sum(),
            total_tasks: tasks,
            chunks_size: 1000,
            data_files_size_in_mb: 100,
            video_files_size_in_mb: 200,
            fps: first.fps,
            splits: Splits {
                train: format!("0:{}", frames.len()),
            },
            data_path: "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            video_path: "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            features: features(first, selected, encoding, teleop),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_sorted_json(value: &impl Serialize) {
        let sorted = serde_json::to_value(value).unwrap_or_else(|e| panic!("{e}"));
        let typed = serde_json::to_string_pretty(value).unwrap_or_else(|e| panic!("{e}"));
        let sorted = serde_json::to_string_pretty(&sorted).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(typed, sorted);
    }

    /// The fields serialise in the order of a `serde_json::Value`'s sorted keys.
    #[test]
    fn info_and_stats_serialise_as_their_sorted_json_values() {
        let mut features = BTreeMap::new();
        features.insert(
            "observation.images.cam00".to_owned(),
            Feature::video(640, 480, 30.0, &VideoEncoding::default()),
        );
        features.insert(
            "observation.state".to_owned(),
            Feature::vector(STATE_CHANNELS, state_channel_names()),
        );
        features.insert("index".to_owned(), Feature::scalar("int64"));
        let info = LerobotInfo {
            chunks_size: 1000,
            codebase_version: "v3.0",
            data_files_size_in_mb: 100,
            data_path: "data",
            features,
            fps: 30.0,
            robot_type: "human_mocap",
            splits: Splits {
                train: "0:2".into(),
            },
            total_episodes: 2,
            total_frames: 90,
            total_tasks: 1,
            video_files_size_in_mb: 200,
            video_path: "videos",
        };
        assert_sorted_json(&info);
        let stats: BTreeMap<&str, FeatureStats> = [
            (
                "observation.object",
                FeatureStats::of(&[vec![1.0, 2.0], vec![3.0, -1.0]]),
            ),
            ("action", FeatureStats::of(&[])),
        ]
        .into();
        assert_sorted_json(&stats);
    }
}
