//! [`EpisodeFrames`]: an episode as one row per frame-set at the capture rate (O, H, and for
//! teleop episodes R and the measured robot), the table both exports read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use retarget::geometry::Transform;
use retarget::repr::{FrameRecord, HumanHandFrame, ObjectFrame, RobotActionFrame};
use retarget::robots::AllegroJoints;
use sim::objects::{ObjectKind, ObjectSpec};
use sim::tasks::task_description;

use episode::{self, Episode, EpisodeKind, EpisodeStatus, Outcome};

use crate::{Error, Result};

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

/// A mocap dataset's `observation.state` (and `action`): H, then O.
pub const MOCAP_STATE_CHANNELS: usize = HumanHandFrame::CHANNELS + ObjectFrame::CHANNELS;

/// A mocap dataset's state channel names: H's prefixed `hand.` (`hand.wrist.x`,
/// `hand.<point>.x`, …), then O's (`object.x`, …, `object.rot6d.5`).
pub fn mocap_state_channel_names() -> Vec<String> {
    let mut names: Vec<String> = HumanHandFrame::channel_names()
        .into_iter()
        .map(|n| format!("hand.{n}"))
        .collect();
    names.extend(ObjectFrame::channel_names());
    names
}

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
    fn from_episode(episode: &Episode, times: &[f64]) -> Result<Self> {
        let name = &episode.meta.name;
        // Time order, without copying the records.
        let mut actions: Vec<_> = episode.actions.iter().collect();
        actions.sort_by(|a, b| a.t.total_cmp(&b.t));
        let mut arms: Vec<_> = episode.arm_states.iter().collect();
        arms.sort_by(|a, b| a.t.total_cmp(&b.t));
        let mut hands: Vec<_> = episode.hand_states.iter().collect();
        hands.sort_by(|a, b| a.t.total_cmp(&b.t));
        if actions.is_empty() {
            return Err(Error::NoActions {
                episode: name.clone(),
            });
        }
        if arms.is_empty() || hands.is_empty() {
            return Err(Error::NoRobotState {
                episode: name.clone(),
            });
        }
        let no_sample = |series| Error::NoSample {
            episode: name.clone(),
            series,
        };
        let (mut action, mut action_valid, mut state) = (Vec::new(), Vec::new(), Vec::new());
        for &t in times {
            let (a, valid) =
                at_or_before(&actions, |a| a.t, t).ok_or_else(|| no_sample("action"))?;
            let mut hand = AllegroJoints::default();
            if a.hand.len() != 16 {
                return Err(Error::ActionHandJoints {
                    episode: name.clone(),
                    t: a.t,
                    joints: a.hand.len(),
                });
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
            let (arm, _) = at_or_before(&arms, |a| a.t, t).ok_or_else(|| no_sample("arm state"))?;
            let (hand, _) =
                at_or_before(&hands, |h| h.t, t).ok_or_else(|| no_sample("hand state"))?;
            let mut row: Vec<f32> = arm.joints.iter().map(|&q| q as f32).collect();
            row.extend(hand.positions.iter().map(|&q| q as f32));
            if row.len() != STATE_CHANNELS {
                return Err(Error::HandStateJoints {
                    episode: name.clone(),
                    t: hand.t,
                    joints: hand.positions.len(),
                });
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
fn hold(values: Vec<Option<Vec<f32>>>, what: &str, episode: &str) -> Result<Vec<Vec<f32>>> {
    let first = values
        .iter()
        .flatten()
        .next()
        .cloned()
        .ok_or_else(|| Error::NoValidFrame {
            episode: episode.to_owned(),
            what: what.to_owned(),
        })?;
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
) -> Result<Vec<bool>> {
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
                .map_err(|source| Error::Channels {
                    frame: k,
                    vector: "O",
                    source: Box::new(source),
                })
        })
        .collect::<Result<Vec<_>>>()?;
    let hands = hand
        .iter()
        .enumerate()
        .map(|(k, row)| {
            HumanHandFrame::from_channels(row).map_err(|source| Error::Channels {
                frame: k,
                vector: "H",
                source: Box::new(source),
            })
        })
        .collect::<Result<Vec<_>>>()?;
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

/// Refuses an episode that has no frames to export: unfinished and not recovered (only when the
/// caller accepted it as damaged), or a replay.
fn check_exportable(episode: &Episode) -> Result<()> {
    let meta = &episode.meta;
    if meta.status == EpisodeStatus::Recording && episode.damage.is_none() {
        return Err(Error::Unfinished {
            dir: episode.dir.clone(),
            command: meta.kind.command(),
            root: episode.dir.parent().unwrap_or(Path::new(".")).to_owned(),
        });
    }
    if meta.kind == EpisodeKind::Replay {
        return Err(Error::Replay {
            dir: episode.dir.clone(),
        });
    }
    Ok(())
}

impl EpisodeFrames {
    /// The episode's rows: one per frame-set, in frame-set order.
    pub fn from_episode(episode: &Episode) -> Result<Self> {
        let meta = &episode.meta;
        let name = meta.name.clone();
        check_exportable(episode)?;
        let mut sets = episode.frame_sets.clone();
        sets.sort_by_key(|s| s.index);
        if sets.is_empty() {
            return Err(Error::NoFrameSets {
                dir: episode.dir.clone(),
            });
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
        let object_carried =
            carry_task_object(meta, &object_tracked, &hand, &mut object).map_err(|source| {
                Error::FillingGaps {
                    episode: name.clone(),
                    object: task_object.to_owned(),
                    source: Box::new(source),
                }
            })?;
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

    /// A mocap episode's state per frame: H then O ([`MOCAP_STATE_CHANNELS`]).
    pub fn mocap_state(&self) -> Vec<Vec<f32>> {
        self.hand
            .iter()
            .zip(&self.object)
            .map(|(h, o)| h.iter().chain(o).copied().collect())
            .collect()
    }

    /// A mocap episode's action per frame: the next frame's state (the last frame's own).
    pub fn mocap_action(&self) -> Vec<Vec<f32>> {
        let state = self.mocap_state();
        (0..state.len())
            .map(|k| state[(k + 1).min(state.len() - 1)].clone())
            .collect()
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}
