//! `lerobot`: a LeRobot v3 dataset of episodes of one kind, rate and size: the data table (all
//! frames in one parquet file), one MP4 per selected camera, the episodes and tasks tables, the
//! statistics of every feature (with LeRobot 0.7's quantiles, [`super::stats`]) and
//! `meta/info.json`.
//!
//! A mocap dataset's `observation.state` is the demonstrator's hand and the object at the
//! frame (H then O, 90 channels) and its `action` the next frame's state (the last frame's own):
//! what a policy imitating the demonstrator would predict. A teleop dataset's are the measured
//! robot (22 joints) and the action sent (R, 25 channels).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, BooleanArray, Float32Array, Float64Array, Int64Array, RecordBatch, StringArray,
};
use arrow_schema::{DataType, Field, Schema};
use episode::{Episode, EpisodeKind};
use retarget::repr::{FrameRecord, HumanHandFrame, ObjectFrame, RobotActionFrame};
use serde_json::json;

pub use super::encode::LerobotProgress;
use super::encode::VideoEncoding;
use super::frames::{EpisodeFrames, MOCAP_STATE_CHANNELS, STATE_CHANNELS};
use super::lerobot_meta::LerobotInfo;
use super::stats::{FeatureStats, ImageStats, StatsEntry};
use super::table::{fixed_list, fixed_list_type, write_json, write_parquet};
use super::video::write_videos;
use crate::{Error, Result};

/// The LeRobot export's choices; [`Default`]: all cameras, LeRobot's video encoding.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LerobotOptions {
    /// The cameras to export, by name (empty: all).
    pub cameras: Vec<String>,
    pub video: VideoEncoding,
}

/// Writes a LeRobot v3 dataset of `episodes` into `out`; `cameras` selects cameras by name; the
/// videos are encoded with LeRobot's defaults ([`VideoEncoding::default`]), a line per video
/// on `log`.
pub fn lerobot(
    episodes: &[Episode],
    cameras: &[String],
    out: &Path,
    log: &mut dyn Write,
) -> Result<LerobotInfo> {
    let options = LerobotOptions {
        cameras: cameras.to_vec(),
        ..LerobotOptions::default()
    };
    let codec = options.video.codec;
    let mut failed = None;
    let info = lerobot_with(episodes, &options, out, &mut |p| {
        if let LerobotProgress::VideoDone { key, frames, .. } = p
            && let Err(e) = writeln!(log, "  video {key}: {frames} frames ({codec})")
        {
            failed.get_or_insert(e);
        }
    })?;
    match failed {
        Some(e) => Err(Error::Log(e)),
        None => Ok(info),
    }
}

/// Writes a LeRobot v3 dataset of `episodes` into `out` as `options` say, reporting its
/// progress to `progress`.
pub fn lerobot_with(
    episodes: &[Episode],
    options: &LerobotOptions,
    out: &Path,
    progress: &mut dyn FnMut(LerobotProgress<'_>),
) -> Result<LerobotInfo> {
    options.video.validate()?;
    let frames: Vec<EpisodeFrames> = episodes
        .iter()
        .map(EpisodeFrames::from_episode)
        .collect::<Result<_>>()?;
    let first = frames.first().ok_or(Error::NoEpisodes)?;
    check_one_kind_rate_and_size(&frames, first)?;
    let selected: Vec<String> = if options.cameras.is_empty() {
        first.cameras.clone()
    } else {
        options.cameras.clone()
    };
    let camera_index = camera_indices(&frames, &selected)?;
    if !selected.is_empty() {
        options.video.check_ffmpeg()?;
    }
    create_dataset_dir(out)?;
    let tasks = distinct_tasks(&frames);
    let teleop = first.kind == EpisodeKind::Teleop;
    let (rows, features) = gather_rows(&frames, &tasks, first.fps);
    let batch = data_batch(rows, &features, teleop)?;
    write_parquet(&out.join("data/chunk-000/file-000.parquet"), &batch)?;
    let total: usize = frames.iter().map(EpisodeFrames::len).sum();
    progress(LerobotProgress::Videos {
        frames: (total * selected.len()) as u64,
        cameras: selected.len(),
    });
    let videos = write_videos(
        &frames,
        &selected,
        &camera_index,
        out,
        &options.video,
        progress,
    )?;
    let batch = episodes_batch(&frames, &selected, &videos.spans)?;
    write_parquet(
        &out.join("meta/episodes/chunk-000/file-000.parquet"),
        &batch,
    )?;
    write_parquet(&out.join("meta/tasks.parquet"), &tasks_batch(&tasks)?)?;
    let mut stats = episode_stats(&frames, &tasks)?;
    for (name, s) in selected.iter().zip(&videos.stats) {
        stats.insert(
            format!("observation.images.{name}"),
            StatsEntry::Image(ImageStats::from(s)),
        );
    }
    write_json(&out.join("meta/stats.json"), &stats)?;
    let info = LerobotInfo::new(&frames, first, tasks.len(), &selected, &options.video);
    write_json(&out.join("meta/info.json"), &info)?;
    Ok(info)
}

/// The statistics of every non-camera feature: per episode, then aggregated as LeRobot does.
fn episode_stats(
    frames: &[EpisodeFrames],
    tasks: &[String],
) -> Result<BTreeMap<String, StatsEntry>> {
    let mut per_feature: BTreeMap<&'static str, Vec<FeatureStats>> = BTreeMap::new();
    let mut global = 0usize;
    for (e, f) in frames.iter().enumerate() {
        let n = f.len();
        let task = tasks.iter().position(|t| *t == f.task).unwrap_or(0) as f64;
        let flags =
            |v: &[bool]| -> Vec<f64> { v.iter().map(|&b| f64::from(u8::from(b))).collect() };
        let mut add =
            |key: &'static str, s: FeatureStats| per_feature.entry(key).or_default().push(s);
        add("observation.object", FeatureStats::of(&f.object));
        add("observation.hand", FeatureStats::of(&f.hand));
        add(
            "observation.object_tracked",
            FeatureStats::of_scalars(&flags(&f.object_tracked)),
        );
        add(
            "observation.hand_valid",
            FeatureStats::of_scalars(&flags(&f.hand_valid)),
        );
        match &f.robot {
            Some(r) => {
                add("action", FeatureStats::of(&r.action));
                add(
                    "action_valid",
                    FeatureStats::of_scalars(&flags(&r.action_valid)),
                );
                add("observation.state", FeatureStats::of(&r.state));
            }
            None => {
                add("action", FeatureStats::of(&f.mocap_action()));
                add("observation.state", FeatureStats::of(&f.mocap_state()));
            }
        }
        let ks: Vec<f64> = (0..n).map(|k| k as f64).collect();
        let timestamps: Vec<f64> = (0..n)
            .map(|k| f64::from((k as f64 / f.fps) as f32))
            .collect();
        add("timestamp", FeatureStats::of_scalars(&timestamps));
        add("frame_index", FeatureStats::of_scalars(&ks));
        add(
            "episode_index",
            FeatureStats::of_scalars(&vec![e as f64; n]),
        );
        add(
            "index",
            FeatureStats::of_scalars(&ks.iter().map(|k| k + global as f64).collect::<Vec<_>>()),
        );
        add("task_index", FeatureStats::of_scalars(&vec![task; n]));
        global += n;
    }
    let mut out = BTreeMap::new();
    for (key, list) in per_feature {
        let s = FeatureStats::aggregate(&list);
        if let Some((channel, value)) = s.non_finite() {
            return Err(Error::NotFinite {
                feature: key.to_owned(),
                channel,
                value,
            });
        }
        out.insert(key.to_owned(), StatsEntry::Vector(s));
    }
    Ok(out)
}

/// Refuses episodes of another kind, rate or size than `first`.
fn check_one_kind_rate_and_size(frames: &[EpisodeFrames], first: &EpisodeFrames) -> Result<()> {
    for f in frames {
        if f.kind != first.kind {
            return Err(Error::MixedKinds {
                episode: f.name.clone(),
                kind: f.kind,
                first: first.name.clone(),
                first_kind: first.kind,
            });
        }
        if (f.fps - first.fps).abs() > 1e-9 || f.width != first.width || f.height != first.height {
            return Err(Error::MixedFormats {
                episode: f.name.clone(),
                width: f.width,
                height: f.height,
                fps: f.fps,
                first: first.name.clone(),
                first_width: first.width,
                first_height: first.height,
                first_fps: first.fps,
            });
        }
    }
    Ok(())
}

/// Per episode, the index of each `selected` camera among the episode's cameras.
fn camera_indices(frames: &[EpisodeFrames], selected: &[String]) -> Result<Vec<Vec<usize>>> {
    let mut camera_index = Vec::new();
    for f in frames {
        let mut idx = Vec::new();
        for name in selected {
            idx.push(
                f.cameras
                    .iter()
                    .position(|c| c == name)
                    .ok_or_else(|| Error::NoCamera {
                        episode: f.name.clone(),
                        camera: name.clone(),
                        cameras: f.cameras.clone(),
                    })?,
            );
        }
        camera_index.push(idx);
    }
    Ok(camera_index)
}

/// Creates the dataset's directory `out`, refusing one that holds a dataset already.
fn create_dataset_dir(out: &Path) -> Result<()> {
    if out.join("meta/info.json").exists() {
        return Err(Error::DatasetExists {
            dir: out.to_owned(),
        });
    }
    std::fs::create_dir_all(out).map_err(|source| Error::Create {
        path: out.to_owned(),
        source,
    })?;
    Ok(())
}

/// The episodes' tasks, each once, in the order they first appear.
fn distinct_tasks(frames: &[EpisodeFrames]) -> Vec<String> {
    let mut tasks: Vec<String> = Vec::new();
    for f in frames {
        if !tasks.contains(&f.task) {
            tasks.push(f.task.clone());
        }
    }
    tasks
}

/// The data table's scalar columns, one row per frame of all episodes.
#[derive(Default)]
struct FrameRows {
    timestamp: Vec<f32>,
    frame_index: Vec<i64>,
    episode_index: Vec<i64>,
    index: Vec<i64>,
    task_index: Vec<i64>,
    object_tracked: Vec<bool>,
    hand_valid: Vec<bool>,
    /// Teleop episodes only.
    action_valid: Vec<bool>,
}

/// The vector features of all episodes' frames: the data table's and the statistics'.
#[derive(Default)]
struct FeatureRows {
    object: Vec<Vec<f32>>,
    hand: Vec<Vec<f32>>,
    /// R (teleop), the next frame's state (mocap).
    action: Vec<Vec<f32>>,
    /// The measured robot (teleop), H then O (mocap).
    state: Vec<Vec<f32>>,
}

/// All episodes' frames one after the other, at `fps`; `tasks` numbers the tasks.
fn gather_rows(frames: &[EpisodeFrames], tasks: &[String], fps: f64) -> (FrameRows, FeatureRows) {
    let total: usize = frames.iter().map(EpisodeFrames::len).sum();
    let mut rows = FrameRows {
        timestamp: Vec::with_capacity(total),
        ..FrameRows::default()
    };
    let mut features = FeatureRows::default();
    let mut global = 0i64;
    for (e, f) in frames.iter().enumerate() {
        let task = tasks.iter().position(|t| *t == f.task).unwrap_or(0) as i64;
        for k in 0..f.len() {
            rows.timestamp.push((k as f64 / fps) as f32);
            rows.frame_index.push(k as i64);
            rows.episode_index.push(e as i64);
            rows.index.push(global);
            rows.task_index.push(task);
            global += 1;
        }
        features.object.extend(f.object.iter().cloned());
        rows.object_tracked.extend(f.object_tracked.iter().copied());
        features.hand.extend(f.hand.iter().cloned());
        rows.hand_valid.extend(f.hand_valid.iter().copied());
        if let Some(r) = &f.robot {
            features.action.extend(r.action.iter().cloned());
            rows.action_valid.extend(r.action_valid.iter().copied());
            features.state.extend(r.state.iter().cloned());
        } else {
            features.action.extend(f.mocap_action());
            features.state.extend(f.mocap_state());
        }
    }
    (rows, features)
}

/// The data table: the observations, the indices, the state and the action (and for `teleop`
/// episodes whether an action had been sent).
fn data_batch(rows: FrameRows, features: &FeatureRows, teleop: bool) -> Result<RecordBatch> {
    let mut fields = vec![
        Field::new(
            "observation.object",
            fixed_list_type(ObjectFrame::CHANNELS),
            false,
        ),
        Field::new("observation.object_tracked", DataType::Boolean, false),
        Field::new(
            "observation.hand",
            fixed_list_type(HumanHandFrame::CHANNELS),
            false,
        ),
        Field::new("observation.hand_valid", DataType::Boolean, false),
        Field::new("timestamp", DataType::Float32, false),
        Field::new("frame_index", DataType::Int64, false),
        Field::new("episode_index", DataType::Int64, false),
        Field::new("index", DataType::Int64, false),
        Field::new("task_index", DataType::Int64, false),
    ];
    let mut columns: Vec<ArrayRef> = vec![
        fixed_list(&features.object, ObjectFrame::CHANNELS)?,
        Arc::new(BooleanArray::from(rows.object_tracked)),
        fixed_list(&features.hand, HumanHandFrame::CHANNELS)?,
        Arc::new(BooleanArray::from(rows.hand_valid)),
        Arc::new(Float32Array::from(rows.timestamp)),
        Arc::new(Int64Array::from(rows.frame_index)),
        Arc::new(Int64Array::from(rows.episode_index)),
        Arc::new(Int64Array::from(rows.index)),
        Arc::new(Int64Array::from(rows.task_index)),
    ];
    if teleop {
        fields.extend([
            Field::new("action", fixed_list_type(RobotActionFrame::CHANNELS), false),
            Field::new("action_valid", DataType::Boolean, false),
            Field::new("observation.state", fixed_list_type(STATE_CHANNELS), false),
        ]);
        columns.extend([
            fixed_list(&features.action, RobotActionFrame::CHANNELS)?,
            Arc::new(BooleanArray::from(rows.action_valid)) as ArrayRef,
            fixed_list(&features.state, STATE_CHANNELS)?,
        ]);
    } else {
        fields.extend([
            Field::new("action", fixed_list_type(MOCAP_STATE_CHANNELS), false),
            Field::new(
                "observation.state",
                fixed_list_type(MOCAP_STATE_CHANNELS),
                false,
            ),
        ]);
        columns.extend([
            fixed_list(&features.action, MOCAP_STATE_CHANNELS)?,
            fixed_list(&features.state, MOCAP_STATE_CHANNELS)?,
        ]);
    }
    Ok(RecordBatch::try_new(
        Arc::new(Schema::new(fields)),
        columns,
    )?)
}

/// The episodes table: per episode its task, length and rows in the data table, and where it is
/// in each `selected` camera's video (`spans`, s).
fn episodes_batch(
    frames: &[EpisodeFrames],
    selected: &[String],
    spans: &[Vec<(f64, f64)>],
) -> Result<RecordBatch> {
    let mut tasks_builder = ListBuilder::new(StringBuilder::new());
    let mut fields = vec![
        Field::new("episode_index", DataType::Int64, false),
        Field::new(
            "tasks",
            DataType::List(Arc::new(Field::new("item", DataType::Utf8, true))),
            false,
        ),
        Field::new("length", DataType::Int64, false),
        Field::new("data/chunk_index", DataType::Int64, false),
        Field::new("data/file_index", DataType::Int64, false),
        Field::new("dataset_from_index", DataType::Int64, false),
        Field::new("dataset_to_index", DataType::Int64, false),
    ];
    let mut from = 0i64;
    let (mut lengths, mut froms, mut tos) = (Vec::new(), Vec::new(), Vec::new());
    for f in frames {
        tasks_builder.values().append_value(&f.task);
        tasks_builder.append(true);
        lengths.push(f.len() as i64);
        froms.push(from);
        from += f.len() as i64;
        tos.push(from);
    }
    let n = frames.len();
    let zeros = || -> ArrayRef { Arc::new(Int64Array::from(vec![0i64; n])) };
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from((0..n as i64).collect::<Vec<_>>())),
        Arc::new(tasks_builder.finish()),
        Arc::new(Int64Array::from(lengths)),
        zeros(),
        zeros(),
        Arc::new(Int64Array::from(froms)),
        Arc::new(Int64Array::from(tos)),
    ];
    for (s, name) in selected.iter().enumerate() {
        let key = format!("observation.images.{name}");
        for (column, values) in [
            ("chunk_index", None),
            ("file_index", None),
            ("from_timestamp", Some(0)),
            ("to_timestamp", Some(1)),
        ] {
            let column_name = format!("videos/{key}/{column}");
            match values {
                None => {
                    fields.push(Field::new(column_name, DataType::Int64, false));
                    columns.push(zeros());
                }
                Some(which) => {
                    fields.push(Field::new(column_name, DataType::Float64, false));
                    columns.push(Arc::new(Float64Array::from(
                        spans
                            .iter()
                            .map(|e| if which == 0 { e[s].0 } else { e[s].1 })
                            .collect::<Vec<_>>(),
                    )));
                }
            }
        }
    }
    fields.push(Field::new(
        "meta/episodes/chunk_index",
        DataType::Int64,
        false,
    ));
    fields.push(Field::new(
        "meta/episodes/file_index",
        DataType::Int64,
        false,
    ));
    columns.push(zeros());
    columns.push(zeros());
    Ok(RecordBatch::try_new(
        Arc::new(Schema::new(fields)),
        columns,
    )?)
}

/// The tasks table, indexed by the task string as pandas writes it.
fn tasks_batch(tasks: &[String]) -> Result<RecordBatch> {
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "rig", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.0"
    });
    let schema = Arc::new(Schema::new_with_metadata(
        vec![
            Field::new("task_index", DataType::Int64, false),
            Field::new("task", DataType::Utf8, false),
        ],
        [("pandas".to_owned(), pandas.to_string())].into(),
    ));
    Ok(RecordBatch::try_new(
        schema,
        vec![
            Arc::new(Int64Array::from(
                (0..tasks.len() as i64).collect::<Vec<_>>(),
            )),
            Arc::new(StringArray::from(tasks.to_vec())),
        ],
    )?)
}
