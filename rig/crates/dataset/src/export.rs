//! Datasets from recorded episodes: a LeRobot v3 dataset, and the plain per-episode O / H / R
//! arrays the learned retargeter trains on.
//!
//! Both read the same per-frame table of an episode ([`EpisodeFrames`]): one row per frame-set
//! at the capture rate, O from the tracker's pose of the task's object, H from the glove's hand
//! at the frame-set's time, and for teleop episodes R (the action in force at that time: the
//! flange target and the hand targets actually sent) and the measured arm and hand joints. A frame
//! where the tracker lost the object (or no glove sample was young enough) repeats the nearest
//! valid value and says so in `object_tracked` / `hand_valid`; in the simulated rig's human task
//! demos the task's object is instead carried with the glove's hand where the hand held it
//! (`object_carried` says so), and rests on the table where it did not ([`crate::gaps`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, bail};
use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array,
    RecordBatch, StringArray,
};
use arrow_schema::{DataType, Field, Schema};
use opencv::core::{Mat, Scalar, Size};
use opencv::prelude::*;
use opencv::videoio::{CAP_FFMPEG, VideoCapture, VideoWriter};
use parquet::arrow::ArrowWriter;
use retarget::geometry::Transform;
use retarget::repr::{FrameRecord, HumanHandFrame, ObjectFrame, RobotActionFrame};
use retarget::robots::AllegroJoints;
use serde_json::json;
use sim::objects::{ObjectKind, ObjectSpec};
use sim::tasks::task_description;

use episode::{self, Damaged, Episode, EpisodeKind, EpisodeStatus, Outcome};

/// An episode as rows at its capture rate.
#[derive(Debug, Clone)]
pub struct EpisodeFrames {
    pub name: String,
    pub task: String,
    pub kind: EpisodeKind,
    pub outcome: Option<Outcome>,
    pub fps: f64,
    /// s on the episode's timeline (the frame-set's time).
    pub t: Vec<f64>,
    /// O, 9 channels per frame.
    pub object: Vec<Vec<f32>>,
    pub object_tracked: Vec<bool>,
    /// Untracked frames whose O was carried with the glove's hand ([`crate::gaps`]).
    pub object_carried: Vec<bool>,
    /// H, 81 channels per frame.
    pub hand: Vec<Vec<f32>>,
    pub hand_valid: Vec<bool>,
    /// Per camera (episode order), per frame: the frame's index in the camera's video.
    pub video_frames: Vec<Vec<Option<u64>>>,
    pub cameras: Vec<String>,
    pub width: u32,
    pub height: u32,
    pub dir: PathBuf,
    /// Teleop episodes: what the robot was told and did.
    pub robot: Option<RobotFrames>,
}

/// A teleop episode's robot at its frame-sets' times.
#[derive(Debug, Clone)]
pub struct RobotFrames {
    /// R, 25 channels: the action in force (the last one sent at or before the frame's time).
    pub action: Vec<Vec<f32>>,
    /// False before the first action of the episode (the first one is repeated there).
    pub action_valid: Vec<bool>,
    /// The measured state, [`STATE_CHANNELS`]: the arm's 6 joints, then the hand's 16 (rad), the
    /// newest sample at or before the frame's time.
    pub state: Vec<Vec<f32>>,
}

/// The measured robot state's channel names.
pub fn state_channel_names() -> Vec<String> {
    let mut names: Vec<String> = (1..=6).map(|j| format!("arm_joint{j}")).collect();
    names.extend(
        retarget::robots::AllegroHand::JOINT_NAMES
            .iter()
            .map(|j| format!("hand_{j}")),
    );
    names
}

pub const STATE_CHANNELS: usize = 22;

/// The last element of a time-sorted series at or before `t`, else the first.
fn at_or_before<T>(series: &[T], time: impl Fn(&T) -> f64, t: f64) -> Option<(&T, bool)> {
    let n = series.partition_point(|x| time(x) <= t);
    if n == 0 {
        series.first().map(|x| (x, false))
    } else {
        Some((&series[n - 1], true))
    }
}

impl RobotFrames {
    fn from_episode(episode: &Episode, times: &[f64]) -> anyhow::Result<Self> {
        let name = &episode.meta.name;
        // Time order, without copying the records.
        let mut actions: Vec<_> = episode.actions.iter().collect();
        actions.sort_by(|a, b| a.t.total_cmp(&b.t));
        let mut arms: Vec<_> = episode.arm_states.iter().collect();
        arms.sort_by(|a, b| a.t.total_cmp(&b.t));
        let mut hands: Vec<_> = episode.hand_states.iter().collect();
        hands.sort_by(|a, b| a.t.total_cmp(&b.t));
        if actions.is_empty() {
            bail!("teleop episode {name}: no action was recorded");
        }
        if arms.is_empty() || hands.is_empty() {
            bail!("teleop episode {name}: no measured arm or hand state was recorded");
        }
        let (mut action, mut action_valid, mut state) = (Vec::new(), Vec::new(), Vec::new());
        for &t in times {
            let (a, valid) = at_or_before(&actions, |a| a.t, t)
                .with_context(|| format!("teleop episode {name}: no action"))?;
            let mut hand = AllegroJoints::default();
            if a.hand.len() != 16 {
                bail!(
                    "teleop episode {name}: an action at {:.3} s has {} hand joints, the Allegro has 16",
                    a.t,
                    a.hand.len()
                );
            }
            hand.0.copy_from_slice(&a.hand);
            action.push(
                RobotActionFrame {
                    wrist: Transform::from_isometry(a.wrist.isometry()),
                    hand,
                }
                .to_channels(),
            );
            action_valid.push(valid);
            let (arm, _) = at_or_before(&arms, |a| a.t, t)
                .with_context(|| format!("teleop episode {name}: no arm state"))?;
            let (hand, _) = at_or_before(&hands, |h| h.t, t)
                .with_context(|| format!("teleop episode {name}: no hand state"))?;
            let mut row: Vec<f32> = arm.joints.iter().map(|&q| q as f32).collect();
            row.extend(hand.positions.iter().map(|&q| q as f32));
            if row.len() != STATE_CHANNELS {
                bail!(
                    "teleop episode {name}: a hand state at {:.3} s has {} joints",
                    hand.t,
                    hand.positions.len()
                );
            }
            state.push(row);
        }
        Ok(Self {
            action,
            action_valid,
            state,
        })
    }
}

/// Fills gaps with the nearest earlier value (the first valid one before it).
fn hold(values: Vec<Option<Vec<f32>>>, what: &str, episode: &str) -> anyhow::Result<Vec<Vec<f32>>> {
    let first = values
        .iter()
        .flatten()
        .next()
        .cloned()
        .with_context(|| format!("episode {episode}: no frame has {what}"))?;
    let mut last = first;
    Ok(values
        .into_iter()
        .map(|v| {
            if let Some(v) = v {
                last = v;
            }
            last.clone()
        })
        .collect())
}

/// Fills the tracking gaps of a paper task's object (bottle, bowl, book) in `object` where the
/// glove's hand carried it, and returns the frames it carried. Only the simulated rig's human
/// task demos are filled: the object's geometry is the task's ([`ObjectSpec`]; the table-top
/// scene's objects are other boxes) and the glove's pelvis frame is placed in the world by the
/// registration the episode recorded ([`episode::EpisodeMeta::t_world_pelvis`]; the simulated rig
/// records its own). A real rig's episodes do not record theirs yet, so their gaps keep the last
/// tracked pose; so do teleop episodes, where the robot's hand, not the glove, holds the object.
fn carry_task_object(
    meta: &episode::EpisodeMeta,
    tracked: &[bool],
    hand: &[Vec<f32>],
    object: &mut [Vec<f32>],
) -> anyhow::Result<Vec<bool>> {
    let kind = meta
        .objects
        .first()
        .and_then(|o| ObjectKind::from_name(o))
        .filter(|&kind| {
            meta.simulated && meta.kind == EpisodeKind::Mocap && meta.task == task_description(kind)
        });
    let (Some(kind), Some(t_world_pelvis)) = (kind, meta.t_world_pelvis) else {
        return Ok(vec![false; object.len()]);
    };
    let mut poses = object
        .iter()
        .enumerate()
        .map(|(k, row)| {
            ObjectFrame::from_channels(row)
                .map(|o| *o.pose.isometry())
                .with_context(|| format!("frame {k}: O"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let hands = hand
        .iter()
        .enumerate()
        .map(|(k, row)| HumanHandFrame::from_channels(row).with_context(|| format!("frame {k}: H")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let fill = crate::gaps::carry_through_gaps(
        &mut poses,
        tracked,
        &hands,
        &t_world_pelvis.isometry(),
        &ObjectSpec::of(kind),
    );
    for ((row, pose), tracked) in object.iter_mut().zip(&poses).zip(tracked) {
        if !tracked {
            *row = ObjectFrame {
                pose: Transform::from_isometry(*pose),
            }
            .to_channels();
        }
    }
    Ok(fill.carried)
}

impl EpisodeFrames {
    pub fn from_episode(episode: &Episode) -> anyhow::Result<Self> {
        let meta = &episode.meta;
        let name = meta.name.clone();
        // Unfinished and not recovered: only when the caller accepted it as damaged.
        if meta.status == EpisodeStatus::Recording && episode.damage.is_none() {
            bail!(
                "episode {} is unfinished (the recorder stopped without closing it): `{} --out {}` recovers it first",
                episode.dir.display(),
                meta.kind.command(),
                episode.dir.parent().unwrap_or(Path::new(".")).display()
            );
        }
        if meta.kind == EpisodeKind::Replay {
            bail!(
                "episode {} is a replay (the robot's actions and states, no cameras): it has no frames to export as a dataset",
                episode.dir.display()
            );
        }
        let mut sets = episode.frame_sets.clone();
        sets.sort_by_key(|s| s.index);
        if sets.is_empty() {
            bail!("episode {}: no frame-sets", episode.dir.display());
        }
        let objects: BTreeMap<u64, usize> = episode
            .objects
            .iter()
            .enumerate()
            .map(|(k, o)| (o.index, k))
            .collect();
        let hands: BTreeMap<u64, usize> = episode
            .hands
            .iter()
            .enumerate()
            .map(|(k, h)| (h.index, k))
            .collect();
        let mut object = Vec::with_capacity(sets.len());
        let mut hand = Vec::with_capacity(sets.len());
        for s in &sets {
            let pose = objects
                .get(&s.index)
                .and_then(|&k| episode.objects[k].objects.first())
                .and_then(|o| o.pose);
            object.push(pose.map(|p| {
                ObjectFrame {
                    pose: Transform::from_isometry(p.isometry()),
                }
                .to_channels()
            }));
            hand.push(
                hands
                    .get(&s.index)
                    .and_then(|&k| episode.hands[k].right.clone())
                    .filter(|h| h.len() == HumanHandFrame::CHANNELS),
            );
        }
        let object_tracked: Vec<bool> = object.iter().map(Option::is_some).collect();
        let hand_valid = hand.iter().map(Option::is_some).collect();
        let task_object = meta.objects.first().map(String::as_str).unwrap_or("object");
        let times: Vec<f64> = sets.iter().map(|s| s.t).collect();
        let robot = match meta.kind {
            EpisodeKind::Teleop => Some(RobotFrames::from_episode(episode, &times)?),
            EpisodeKind::Mocap => None,
            // Refused above.
            EpisodeKind::Replay => None,
        };
        let hand = hold(hand, "a glove hand", &name)?;
        let mut object = hold(
            object,
            &format!("a tracked pose of the {task_object}"),
            &name,
        )?;
        let object_carried = carry_task_object(meta, &object_tracked, &hand, &mut object)
            .with_context(|| format!("episode {name}: filling the {task_object}'s gaps"))?;
        Ok(Self {
            name: name.clone(),
            task: meta.task.clone(),
            kind: meta.kind,
            outcome: meta.outcome,
            fps: meta.fps,
            t: times,
            object,
            object_tracked,
            object_carried,
            hand,
            hand_valid,
            video_frames: (0..meta.cameras.len())
                .map(|c| {
                    sets.iter()
                        .map(|s| {
                            s.frames
                                .get(c)
                                .and_then(|f| f.as_ref())
                                .map(|f| f.video_frame)
                        })
                        .collect()
                })
                .collect(),
            cameras: meta.cameras.clone(),
            width: meta.width,
            height: meta.height,
            dir: episode.dir.clone(),
            robot,
        })
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// The episode directories named on the command line (an argument that is not itself an episode
/// is searched one level down); an episode whose log is not whole is an error naming it.
pub fn collect_episodes(paths: &[PathBuf], include_failures: bool) -> anyhow::Result<Vec<Episode>> {
    collect_episodes_with(paths, include_failures, Damaged::Refuse)
}

/// As [`collect_episodes`]; with [`Damaged::Accept`] an episode whose log is cut or damaged is
/// used as far as it is intact, with a warning giving the frame-sets lost. A directory of
/// episodes skips (with a warning) a sibling whose `episode.json` cannot be read.
pub fn collect_episodes_with(
    paths: &[PathBuf],
    include_failures: bool,
    damaged: Damaged,
) -> anyhow::Result<Vec<Episode>> {
    let mut dirs = Vec::new();
    for path in paths {
        if path.join(episode::META).is_file() {
            dirs.push(path.clone());
        } else if path.is_dir() {
            let found = episode::scan(path)?;
            if found.is_empty() {
                bail!(
                    "{}: neither an episode nor a directory of episodes",
                    path.display()
                );
            }
            dirs.extend(found.into_iter().map(|(d, _)| d));
        } else {
            bail!("{}: no such episode", path.display());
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
        bail!("no episodes to export (failures are left out without --include-failures)");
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

fn fixed_list(values: &[Vec<f32>], width: usize) -> anyhow::Result<ArrayRef> {
    let flat: Vec<f32> = values.iter().flatten().copied().collect();
    Ok(Arc::new(FixedSizeListArray::try_new(
        Arc::new(Field::new("item", DataType::Float32, true)),
        width as i32,
        Arc::new(Float32Array::from(flat)),
        None,
    )?))
}

fn fixed_list_type(width: usize) -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("item", DataType::Float32, true)),
        width as i32,
    )
}

fn write_parquet(path: &Path, batch: &RecordBatch) -> anyhow::Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::SNAPPY)
        .build();
    let mut writer = ArrowWriter::try_new(file, batch.schema(), Some(props))
        .with_context(|| format!("{}", path.display()))?;
    writer
        .write(batch)
        .and_then(|()| writer.close().map(|_| ()))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// The video's codec: H.264 where FFmpeg has an encoder for it, else MPEG-4 part 2.
fn open_mp4(
    path: &Path,
    fps: f64,
    width: u32,
    height: u32,
) -> anyhow::Result<(VideoWriter, &'static str)> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let size = Size::new(width as i32, height as i32);
    for (code, name) in [
        (['a', 'v', 'c', '1'], "h264"),
        (['m', 'p', '4', 'v'], "mpeg4"),
    ] {
        let fourcc = VideoWriter::fourcc(code[0], code[1], code[2], code[3])?;
        if let Ok(writer) = VideoWriter::new_with_backend(
            path.to_string_lossy().as_ref(),
            CAP_FFMPEG,
            fourcc,
            fps,
            size,
            true,
        ) && writer.is_opened().unwrap_or(false)
        {
            return Ok((writer, name));
        }
    }
    bail!(
        "{}: OpenCV's FFmpeg backend has neither an H.264 nor an MPEG-4 encoder",
        path.display()
    )
}

/// Appends one episode's frames of one camera to `writer`: frame k is the video frame the
/// frame-set k refers to; a camera missing from a set repeats its previous frame (black at the
/// start). Returns the frames written.
fn append_camera(
    writer: &mut VideoWriter,
    frames: &EpisodeFrames,
    camera: usize,
) -> anyhow::Result<u64> {
    let name = &frames.cameras[camera];
    let path = episode::video_path(&frames.dir, name);
    let mut capture = VideoCapture::from_file(path.to_string_lossy().as_ref(), CAP_FFMPEG)?;
    if !capture.is_opened()? {
        bail!("{}: OpenCV could not open the video", path.display());
    }
    let mut next = 0u64;
    let mut current = Mat::new_rows_cols_with_default(
        frames.height as i32,
        frames.width as i32,
        opencv::core::CV_8UC3,
        Scalar::all(0.0),
    )?;
    let mut written = 0;
    for wanted in &frames.video_frames[camera] {
        if let Some(wanted) = *wanted {
            while next <= wanted {
                let mut m = Mat::default();
                if !capture.read(&mut m)? || m.empty() {
                    bail!(
                        "{}: ends at frame {next}, the log refers to frame {wanted}",
                        path.display()
                    );
                }
                next += 1;
                if next > wanted {
                    current = m;
                }
            }
        }
        writer.write(&current)?;
        written += 1;
    }
    Ok(written)
}

fn names_json(names: Vec<String>) -> serde_json::Value {
    json!(names)
}

/// Writes a LeRobot v3 dataset of `episodes` into `out`; `cameras` selects cameras by name.
pub fn lerobot(
    episodes: &[Episode],
    cameras: &[String],
    out: &Path,
    log: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    let frames: Vec<EpisodeFrames> = episodes
        .iter()
        .map(EpisodeFrames::from_episode)
        .collect::<anyhow::Result<_>>()?;
    let first = &frames[0];
    for f in &frames {
        if f.kind != first.kind {
            bail!(
                "episode {} is a {:?} episode, episode {} a {:?} one: a dataset holds one kind (their features differ)",
                f.name,
                f.kind,
                first.name,
                first.kind
            );
        }
        if (f.fps - first.fps).abs() > 1e-9 || f.width != first.width || f.height != first.height {
            bail!(
                "episode {} is {} × {} at {} Hz, episode {} is {} × {} at {} Hz: a dataset has one rate and size",
                f.name,
                f.width,
                f.height,
                f.fps,
                first.name,
                first.width,
                first.height,
                first.fps
            );
        }
    }
    let selected: Vec<String> = if cameras.is_empty() {
        first.cameras.clone()
    } else {
        cameras.to_vec()
    };
    let mut camera_index = Vec::new();
    for f in &frames {
        let mut idx = Vec::new();
        for name in &selected {
            idx.push(f.cameras.iter().position(|c| c == name).with_context(|| {
                format!(
                    "episode {} has no camera {name} (it has {})",
                    f.name,
                    f.cameras.join(", ")
                )
            })?);
        }
        camera_index.push(idx);
    }
    if out.join("meta/info.json").exists() {
        bail!("{}: a dataset exists there already", out.display());
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // Tasks.
    let mut tasks: Vec<String> = Vec::new();
    for f in &frames {
        if !tasks.contains(&f.task) {
            tasks.push(f.task.clone());
        }
    }
    let fps = first.fps;
    // Data: all frames in one file.
    let total: usize = frames.iter().map(EpisodeFrames::len).sum();
    let (mut timestamp, mut frame_index, mut episode_index, mut index, mut task_index) = (
        Vec::with_capacity(total),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
    );
    let (mut object, mut object_tracked, mut hand, mut hand_valid) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut action, mut action_valid, mut state) = (Vec::new(), Vec::new(), Vec::new());
    let mut global = 0i64;
    for (e, f) in frames.iter().enumerate() {
        let task = tasks.iter().position(|t| *t == f.task).unwrap_or(0) as i64;
        for k in 0..f.len() {
            timestamp.push((k as f64 / fps) as f32);
            frame_index.push(k as i64);
            episode_index.push(e as i64);
            index.push(global);
            task_index.push(task);
            global += 1;
        }
        object.extend(f.object.iter().cloned());
        object_tracked.extend(f.object_tracked.iter().copied());
        hand.extend(f.hand.iter().cloned());
        hand_valid.extend(f.hand_valid.iter().copied());
        if let Some(r) = &f.robot {
            action.extend(r.action.iter().cloned());
            action_valid.extend(r.action_valid.iter().copied());
            state.extend(r.state.iter().cloned());
        }
    }
    let teleop = first.kind == EpisodeKind::Teleop;
    let mut data_fields = vec![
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
    let mut data_columns: Vec<ArrayRef> = vec![
        fixed_list(&object, ObjectFrame::CHANNELS)?,
        Arc::new(BooleanArray::from(object_tracked)),
        fixed_list(&hand, HumanHandFrame::CHANNELS)?,
        Arc::new(BooleanArray::from(hand_valid)),
        Arc::new(Float32Array::from(timestamp)),
        Arc::new(Int64Array::from(frame_index)),
        Arc::new(Int64Array::from(episode_index)),
        Arc::new(Int64Array::from(index)),
        Arc::new(Int64Array::from(task_index)),
    ];
    if teleop {
        data_fields.extend([
            Field::new("action", fixed_list_type(RobotActionFrame::CHANNELS), false),
            Field::new("action_valid", DataType::Boolean, false),
            Field::new("observation.state", fixed_list_type(STATE_CHANNELS), false),
        ]);
        data_columns.extend([
            fixed_list(&action, RobotActionFrame::CHANNELS)?,
            Arc::new(BooleanArray::from(action_valid)) as ArrayRef,
            fixed_list(&state, STATE_CHANNELS)?,
        ]);
    }
    let batch = RecordBatch::try_new(Arc::new(Schema::new(data_fields)), data_columns)?;
    write_parquet(&out.join("data/chunk-000/file-000.parquet"), &batch)?;
    // Videos: one file per camera, the episodes one after the other.
    let mut codec = "h264";
    let mut spans: Vec<Vec<(f64, f64)>> = vec![Vec::new(); frames.len()];
    for (s, name) in selected.iter().enumerate() {
        let key = format!("observation.images.{name}");
        let path = out.join(format!("videos/{key}/chunk-000/file-000.mp4"));
        let (mut writer, used) = open_mp4(&path, fps, first.width, first.height)?;
        codec = used;
        let mut at = 0u64;
        for (e, f) in frames.iter().enumerate() {
            let n = append_camera(&mut writer, f, camera_index[e][s])?;
            spans[e].push((at as f64 / fps, (at + n) as f64 / fps));
            at += n;
        }
        writer.release()?;
        writeln!(log, "  video {key}: {at} frames ({codec})")?;
    }
    // Episodes.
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
    for f in &frames {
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
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)?;
    write_parquet(
        &out.join("meta/episodes/chunk-000/file-000.parquet"),
        &batch,
    )?;
    // Tasks: indexed by the task string, as pandas writes it.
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
    let batch = RecordBatch::try_new(
        schema,
        vec![
            Arc::new(Int64Array::from(
                (0..tasks.len() as i64).collect::<Vec<_>>(),
            )),
            Arc::new(StringArray::from(tasks.clone())),
        ],
    )?;
    write_parquet(&out.join("meta/tasks.parquet"), &batch)?;
    // Statistics of the vector features.
    let stats_of = |rows: &[Vec<f32>]| {
        let width = rows.first().map(Vec::len).unwrap_or(0);
        let count = rows.len() as f64;
        let (mut min, mut max, mut mean, mut sq) = (
            vec![f64::INFINITY; width],
            vec![f64::NEG_INFINITY; width],
            vec![0.0; width],
            vec![0.0; width],
        );
        for r in rows {
            for (i, &v) in r.iter().enumerate() {
                let v = f64::from(v);
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
                mean[i] += v / count;
                sq[i] += v * v / count;
            }
        }
        let std: Vec<f64> = mean
            .iter()
            .zip(&sq)
            .map(|(m, s)| (s - m * m).max(0.0).sqrt())
            .collect();
        json!({"min": min, "max": max, "mean": mean, "std": std, "count": [rows.len()]})
    };
    let mut stats = json!({
        "observation.object": stats_of(&object),
        "observation.hand": stats_of(&hand),
    });
    if teleop {
        stats["action"] = stats_of(&action);
        stats["observation.state"] = stats_of(&state);
    }
    std::fs::write(
        out.join("meta/stats.json"),
        serde_json::to_string_pretty(&stats)?,
    )?;
    // info.json.
    let mut features = serde_json::Map::new();
    for name in &selected {
        features.insert(
            format!("observation.images.{name}"),
            json!({
                "dtype": "video",
                "shape": [first.height, first.width, 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": first.height,
                    "video.width": first.width,
                    "video.codec": codec,
                    "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": false,
                    "video.fps": fps,
                    "video.channels": 3,
                    "has_audio": false
                }
            }),
        );
    }
    features.insert(
        "observation.object".into(),
        json!({"dtype": "float32", "shape": [ObjectFrame::CHANNELS], "names": names_json(ObjectFrame::channel_names())}),
    );
    features.insert(
        "observation.object_tracked".into(),
        json!({"dtype": "bool", "shape": [1], "names": null}),
    );
    features.insert(
        "observation.hand".into(),
        json!({"dtype": "float32", "shape": [HumanHandFrame::CHANNELS], "names": names_json(HumanHandFrame::channel_names())}),
    );
    features.insert(
        "observation.hand_valid".into(),
        json!({"dtype": "bool", "shape": [1], "names": null}),
    );
    if teleop {
        features.insert(
            "action".into(),
            json!({"dtype": "float32", "shape": [RobotActionFrame::CHANNELS], "names": names_json(RobotActionFrame::channel_names())}),
        );
        features.insert(
            "action_valid".into(),
            json!({"dtype": "bool", "shape": [1], "names": null}),
        );
        features.insert(
            "observation.state".into(),
            json!({"dtype": "float32", "shape": [STATE_CHANNELS], "names": names_json(state_channel_names())}),
        );
    }
    for (key, dtype) in [
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ] {
        features.insert(
            key.into(),
            json!({"dtype": dtype, "shape": [1], "names": null}),
        );
    }
    let info = json!({
        "codebase_version": "v3.0",
        "robot_type": if teleop { "xarm6_allegro" } else { "human_mocap" },
        "total_episodes": frames.len(),
        "total_frames": total,
        "total_tasks": tasks.len(),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": format!("0:{}", frames.len())},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features,
    });
    std::fs::write(
        out.join("meta/info.json"),
        serde_json::to_string_pretty(&info)?,
    )?;
    Ok(info)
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

/// How far O is from the truth (`truth`, O rows), median and largest position error, m, over
/// the tracked frames, the carried ones and the rest (at rest where last seen, or let go).
fn truth_errors(truth: &[Vec<f32>], f: &EpisodeFrames) -> serde_json::Value {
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
    let summary = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        json!({
            "frames": v.len(),
            "median": v.get(v.len() / 2),
            "max": v.last(),
        })
    };
    let [tracked, carried, held] = &mut errors;
    json!({
        "tracked": summary(tracked),
        "carried": summary(carried),
        "held": summary(held),
    })
}

/// Writes `OUT/<episode>.parquet` per episode (columns `t`, `O`, `object_tracked`,
/// `object_carried`, `H`, `hand_valid`, on the simulated rig `O_truth`, and for teleop episodes
/// `R`, `action_valid`, `state`; the rate, task, kind, outcome and channel names in the file's
/// metadata) and `OUT/index.json` (with, on the simulated rig, O's error against the truth).
pub fn trajectories(episodes: &[Episode], out: &Path) -> anyhow::Result<serde_json::Value> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut index = Vec::new();
    for episode in episodes {
        let f = EpisodeFrames::from_episode(episode)?;
        let mut metadata: std::collections::HashMap<String, String> = [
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
        let truth = object_truth(episode);
        if let Some(truth) = &truth {
            fields.push(Field::new(
                "O_truth",
                fixed_list_type(ObjectFrame::CHANNELS),
                false,
            ));
            columns.push(fixed_list(truth, ObjectFrame::CHANNELS)?);
        }
        if let Some(r) = &f.robot {
            metadata.insert(
                "R".to_owned(),
                serde_json::to_string(&RobotActionFrame::channel_names())?,
            );
            metadata.insert(
                "state".to_owned(),
                serde_json::to_string(&state_channel_names())?,
            );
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
        let batch = RecordBatch::try_new(schema, columns)?;
        let file = format!("{}.parquet", f.name);
        write_parquet(&out.join(&file), &batch)?;
        index.push(json!({
            "episode": f.name,
            "file": file,
            "task": f.task,
            "kind": f.kind,
            "outcome": f.outcome,
            "fps": f.fps,
            "frames": f.len(),
            "object_tracked": f.object_tracked.iter().filter(|&&v| v).count(),
            "object_carried": f.object_carried.iter().filter(|&&v| v).count(),
            "object_error_m": truth.as_ref().map(|t| truth_errors(t, &f)),
            "hand_valid": f.hand_valid.iter().filter(|&&v| v).count(),
            "action_valid": f.robot.as_ref().map(|r| r.action_valid.iter().filter(|&&v| v).count()),
        }));
    }
    let index = json!({ "episodes": index });
    std::fs::write(
        out.join("index.json"),
        serde_json::to_string_pretty(&index)?,
    )?;
    Ok(index)
}
