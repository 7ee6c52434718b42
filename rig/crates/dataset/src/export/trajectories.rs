//! `trajectories`: the plain per-episode O / H / R arrays the learned retargeter trains on, one
//! parquet file per episode, and their index ([`TrajectoryIndex`], `index.json`).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, BooleanArray, Float64Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use episode::{Episode, EpisodeKind, Outcome};
use retarget::geometry::Transform;
use retarget::repr::{FrameRecord, HumanHandFrame, ObjectFrame, RobotActionFrame};
use serde::Serialize;

use super::frames::{EpisodeFrames, STATE_CHANNELS, state_channel_names};
use super::table::{fixed_list, fixed_list_type, write_json, write_parquet};
use crate::{Error, Result};

// The reports' fields are in alphabetical order: `index.json` was written from a
// `serde_json::Value` (whose keys are sorted) before these types, and stays byte-identical. A
// test checks the order.

/// What [`trajectories`] wrote: `index.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrajectoryIndex {
    pub episodes: Vec<TrajectoryEntry>,
}

/// One episode's file in the [`TrajectoryIndex`], and how many of its frames have what.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrajectoryEntry {
    /// Teleop episodes: the frames at or after the first action.
    pub action_valid: Option<usize>,
    pub episode: String,
    /// The file's name in the output directory.
    pub file: String,
    pub fps: f64,
    pub frames: usize,
    pub hand_valid: usize,
    pub kind: EpisodeKind,
    pub object_carried: usize,
    /// On the simulated rig: O against the truth.
    pub object_error_m: Option<ObjectErrors>,
    pub object_tracked: usize,
    pub outcome: Option<Outcome>,
    pub task: String,
}

/// How far O is from the simulated rig's truth: over the tracked frames, the carried ones and the
/// rest (at rest where last seen, or let go).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectErrors {
    pub carried: ErrorSummary,
    pub held: ErrorSummary,
    pub tracked: ErrorSummary,
}

/// The position errors of a set of frames, m.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorSummary {
    pub frames: usize,
    /// None without frames.
    pub max: Option<f64>,
    /// None without frames.
    pub median: Option<f64>,
}

impl ErrorSummary {
    /// The summary of `errors` (sorted here).
    fn of(errors: &mut [f64]) -> Self {
        errors.sort_by(f64::total_cmp);
        Self {
            frames: errors.len(),
            median: errors.get(errors.len() / 2).copied(),
            max: errors.last().copied(),
        }
    }
}

impl ObjectErrors {
    /// The position errors of `f`'s O against `truth` (O rows).
    fn of(truth: &[Vec<f32>], f: &EpisodeFrames) -> Self {
        let mut errors: [Vec<f64>; 3] = Default::default();
        for (k, (t, o)) in truth.iter().zip(&f.object).enumerate() {
            let e = (0..3)
                .map(|a| f64::from(o[a] - t[a]).powi(2))
                .sum::<f64>()
                .sqrt();
            let class = if f.object_tracked[k] {
                0
            } else if f.object_carried[k] {
                1
            } else {
                2
            };
            errors[class].push(e);
        }
        let [tracked, carried, held] = &mut errors;
        Self {
            tracked: ErrorSummary::of(tracked),
            carried: ErrorSummary::of(carried),
            held: ErrorSummary::of(held),
        }
    }
}

impl TrajectoryEntry {
    /// The entry of `f`, written as `file`; `truth` is the simulated rig's O.
    fn new(f: &EpisodeFrames, file: String, truth: Option<&[Vec<f32>]>) -> Self {
        let count = |flags: &[bool]| flags.iter().filter(|&&v| v).count();
        Self {
            episode: f.name.clone(),
            file,
            task: f.task.clone(),
            kind: f.kind,
            outcome: f.outcome,
            fps: f.fps,
            frames: f.len(),
            object_tracked: count(&f.object_tracked),
            object_carried: count(&f.object_carried),
            object_error_m: truth.map(|t| ObjectErrors::of(t, f)),
            hand_valid: count(&f.hand_valid),
            action_valid: f.robot.as_ref().map(|r| count(&r.action_valid)),
        }
    }
}

/// The simulated rig's true pose of the task's object at each frame-set (the log's truth, in
/// frame-set order), as O rows; `None` for a real rig's episode or where a frame-set has none.
fn object_truth(episode: &Episode) -> Option<Vec<Vec<f32>>> {
    let truth: BTreeMap<u64, Vec<f32>> = episode
        .truth
        .iter()
        .filter_map(|r| {
            r.objects.first().map(|p| {
                let o = ObjectFrame {
                    pose: Transform::from_isometry(p.isometry()),
                };
                (r.index, o.to_channels())
            })
        })
        .collect();
    let mut sets = episode.frame_sets.clone();
    sets.sort_by_key(|s| s.index);
    sets.iter().map(|s| truth.get(&s.index).cloned()).collect()
}

/// The file's metadata: the rate, task, kind, outcome and the vectors' channel names.
fn trajectory_metadata(f: &EpisodeFrames) -> Result<HashMap<String, String>> {
    let mut metadata: HashMap<String, String> = [
        ("fps".to_owned(), f.fps.to_string()),
        ("task".to_owned(), f.task.clone()),
        ("kind".to_owned(), serde_json::to_string(&f.kind)?),
        ("outcome".to_owned(), serde_json::to_string(&f.outcome)?),
        (
            "O".to_owned(),
            serde_json::to_string(&ObjectFrame::channel_names())?,
        ),
        (
            "H".to_owned(),
            serde_json::to_string(&HumanHandFrame::channel_names())?,
        ),
    ]
    .into();
    if f.robot.is_some() {
        metadata.insert(
            "R".to_owned(),
            serde_json::to_string(&RobotActionFrame::channel_names())?,
        );
        metadata.insert(
            "state".to_owned(),
            serde_json::to_string(&state_channel_names())?,
        );
    }
    Ok(metadata)
}

/// One episode's table: `t`, `O`, `object_tracked`, `object_carried`, `H`, `hand_valid`, with
/// `truth` `O_truth`, and for teleop episodes `R`, `action_valid`, `state`.
fn trajectory_batch(f: &EpisodeFrames, truth: Option<&[Vec<f32>]>) -> Result<RecordBatch> {
    let metadata = trajectory_metadata(f)?;
    let mut fields = vec![
        Field::new("t", DataType::Float64, false),
        Field::new("O", fixed_list_type(ObjectFrame::CHANNELS), false),
        Field::new("object_tracked", DataType::Boolean, false),
        Field::new("object_carried", DataType::Boolean, false),
        Field::new("H", fixed_list_type(HumanHandFrame::CHANNELS), false),
        Field::new("hand_valid", DataType::Boolean, false),
    ];
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(Float64Array::from(f.t.clone())),
        fixed_list(&f.object, ObjectFrame::CHANNELS)?,
        Arc::new(BooleanArray::from(f.object_tracked.clone())),
        Arc::new(BooleanArray::from(f.object_carried.clone())),
        fixed_list(&f.hand, HumanHandFrame::CHANNELS)?,
        Arc::new(BooleanArray::from(f.hand_valid.clone())),
    ];
    if let Some(truth) = truth {
        fields.push(Field::new(
            "O_truth",
            fixed_list_type(ObjectFrame::CHANNELS),
            false,
        ));
        columns.push(fixed_list(truth, ObjectFrame::CHANNELS)?);
    }
    if let Some(r) = &f.robot {
        fields.extend([
            Field::new("R", fixed_list_type(RobotActionFrame::CHANNELS), false),
            Field::new("action_valid", DataType::Boolean, false),
            Field::new("state", fixed_list_type(STATE_CHANNELS), false),
        ]);
        columns.extend([
            fixed_list(&r.action, RobotActionFrame::CHANNELS)?,
            Arc::new(BooleanArray::from(r.action_valid.clone())) as ArrayRef,
            fixed_list(&r.state, STATE_CHANNELS)?,
        ]);
    }
    let schema = Arc::new(Schema::new_with_metadata(fields, metadata));
    Ok(RecordBatch::try_new(schema, columns)?)
}

/// Writes `OUT/<episode>.parquet` per episode (columns `t`, `O`, `object_tracked`,
/// `object_carried`, `H`, `hand_valid`, on the simulated rig `O_truth`, and for teleop episodes
/// `R`, `action_valid`, `state`; the rate, task, kind, outcome and channel names in the file's
/// metadata) and `OUT/index.json` (with, on the simulated rig, O's error against the truth).
pub fn trajectories(episodes: &[Episode], out: &Path) -> Result<TrajectoryIndex> {
    std::fs::create_dir_all(out).map_err(|source| Error::Create {
        path: out.to_owned(),
        source,
    })?;
    let mut index = Vec::new();
    for episode in episodes {
        let f = EpisodeFrames::from_episode(episode)?;
        let truth = object_truth(episode);
        let batch = trajectory_batch(&f, truth.as_deref())?;
        let file = format!("{}.parquet", f.name);
        write_parquet(&out.join(&file), &batch)?;
        index.push(TrajectoryEntry::new(&f, file, truth.as_deref()));
    }
    let index = TrajectoryIndex { episodes: index };
    write_json(&out.join("index.json"), &index)?;
    Ok(index)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fields serialise in the order of a `serde_json::Value`'s sorted keys.
    #[test]
    fn the_index_serialises_as_its_sorted_json_value() {
        let summary = |frames| ErrorSummary {
            frames,
            max: (frames > 0).then_some(0.25),
            median: (frames > 0).then_some(0.125),
        };
        let entry = |action_valid| TrajectoryEntry {
            action_valid,
            episode: "e".into(),
            file: "e.parquet".into(),
            fps: 30.0,
            frames: 3,
            hand_valid: 2,
            kind: EpisodeKind::Mocap,
            object_carried: 1,
            object_error_m: Some(ObjectErrors {
                carried: summary(1),
                held: summary(0),
                tracked: summary(2),
            }),
            object_tracked: 2,
            outcome: Some(Outcome::Success),
            task: "t".into(),
        };
        let index = TrajectoryIndex {
            episodes: vec![entry(None), entry(Some(3))],
        };
        let value = serde_json::to_value(&index).unwrap_or_else(|e| panic!("{e}"));
        let typed = serde_json::to_string_pretty(&index).unwrap_or_else(|e| panic!("{e}"));
        let sorted = serde_json::to_string_pretty(&value).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(typed, sorted);
    }
}
