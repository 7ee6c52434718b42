//! `lerobot`: a LeRobot v3 dataset of episodes of one kind, rate and size: the data table (all
//! frames in one parquet file), one MP4 per selected camera, the episodes and tasks tables, the
//! statistics of the vector features and `meta/info.json`.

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

use super::frames::{EpisodeFrames, STATE_CHANNELS};
use super::lerobot_meta::{FeatureStats, LerobotInfo};
use super::table::{fixed_list, fixed_list_type, write_json, write_parquet};
use super::video::write_videos;
use crate::{Error, Result};

/// Writes a LeRobot v3 dataset of `episodes` into `out`; `cameras` selects cameras by name.
pub fn lerobot(
    episodes: &[Episode],
    cameras: &[String],
    out: &Path,
    log: &mut dyn Write,
) -> Result<LerobotInfo> {
    let frames: Vec<EpisodeFrames> = episodes
        .iter()
        .map(EpisodeFrames::from_episode)
        .collect::<Result<_>>()?;
    let first = frames.first().ok_or(Error::NoEpisodes)?;
    check_one_kind_rate_and_size(&frames, first)?;
    let selected: Vec<String> = if cameras.is_empty() {
        first.cameras.clone()
    } else {
        cameras.to_vec()
    };
    let camera_index = camera_indices(&frames, &selected)?;
    create_dataset_dir(out)?;
    let tasks = distinct_tasks(&frames);
    let teleop = first.kind == EpisodeKind::Teleop;
    let (rows, features) = gather_rows(&frames, &tasks, first.fps);
    let batch = data_batch(rows, &features, teleop)?;
    write_parquet(&out.join("data/chunk-000/file-000.parquet"), &batch)?;
    let videos = write_videos(&frames, &selected, &camera_index, out, log)?;
    let batch = episodes_batch(&frames, &selected, &videos.spans)?;
    write_parquet(
        &out.join("meta/episodes/chunk-000/file-000.parquet"),
        &batch,
    )?;
    write_parquet(&out.join("meta/tasks.parquet"), &tasks_batch(&tasks)?)?;
    write_json(&out.join("meta/stats.json"), &features.stats(teleop))?;
    let info = LerobotInfo::new(&frames, first, tasks.len(), &selected, videos.codec);
    write_json(&out.join("meta/info.json"), &info)?;
    Ok(info)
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
    /// Teleop episodes only.
    action: Vec<Vec<f32>>,
    /// Teleop episodes only.
    state: Vec<Vec<f32>>,
}

impl FeatureRows {
    /// `meta/stats.json`: the statistics of each vector feature.
    fn stats(&self, teleop: bool) -> BTreeMap<&'static str, FeatureStats> {
        let mut stats = BTreeMap::from([
            ("observation.object", FeatureStats::of(&self.object)),
            ("observation.hand", FeatureStats::of(&self.hand)),
        ]);
        if teleop {
            stats.insert("action", FeatureStats::of(&self.action));
            stats.insert("observation.state", FeatureStats::of(&self.state));
        }
        stats
    }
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
        }
    }
    (rows, features)
}

/// The data table: the observations, the indices and, for `teleop` episodes, the actions and
/// the measured state.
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
