//! The learned retargeter on the rig's episodes (the paper's §III): the training data of Ω, ψ and
//! Ψ from recorded demos, the triplet synthesis E on teleop demos, the retargeting F of mocap
//! demos, and the contact measures of the paper's Table 1.
//!
//! A models directory is laid out as `rig train` writes it:
//!
//! ```text
//! MODELS/regressor/                Ω (shared by the tasks)
//! MODELS/<task>/manifold-oh/       ψ
//! MODELS/<task>/triplets/          E's synthetic (O, H, R) triplets, one JSON file per teleop demo
//! MODELS/<task>/manifold-ohr/      Ψ (of training seed 0 when trained with --seeds)
//! MODELS/<task>/manifold-ohr-seed-K/  Ψ of training seed K ≥ 1 (`rig train manifold-ohr --seeds`)
//! ```

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use nalgebra::Isometry3;
use retarget::fit::HandFit;
use retarget::hand::{HandPoint, HandPose, HumanHand};
use retarget::learned::data::Stream;
use retarget::learned::model::PairEpisode;
use retarget::learned::regressor::{
    HUMAN_FINGER_CHANNELS, human_finger_channels, robot_hand_features,
};
use retarget::learned::{LatentConfig, LatentReport, ManifoldModel, RegressorModel};
use retarget::repr::{
    ChannelMatrix, FrameRecord, HumanHandFrame, ObjectFrame, RobotActionFrame, Trajectory,
};
use retarget::robots::{AllegroHand, HandSide};
use serde::{Deserialize, Serialize};
use sim::objects::{ObjectKind, ObjectSpec};

use crate::error::{Error, Result};
use crate::kinematic::{self, fingertip};
use dataset::export::EpisodeFrames;
use dataset::gaps::hand_point_distances;
use simrig::scene::Scene;

/// Ω's directory under a models directory.
pub fn regressor_dir(models: &Path) -> PathBuf {
    models.join("regressor")
}

/// ψ's directory of a task.
pub fn manifold_oh_dir(models: &Path, task: ObjectKind) -> PathBuf {
    models.join(task.name()).join("manifold-oh")
}

/// Ψ's directory of a task.
pub fn manifold_ohr_dir(models: &Path, task: ObjectKind) -> PathBuf {
    models.join(task.name()).join("manifold-ohr")
}

/// Ψ's directory of a task for training seed `seed` (`rig train manifold-ohr --seeds`): seed 0's
/// is [`manifold_ohr_dir`], the one every single-seed command uses; the others have their own.
pub fn manifold_ohr_seed_dir(models: &Path, task: ObjectKind, seed: u64) -> PathBuf {
    if seed == 0 {
        manifold_ohr_dir(models, task)
    } else {
        models
            .join(task.name())
            .join(format!("manifold-ohr-seed-{seed}"))
    }
}

/// The learned method's name in the tables for Ψ of training seed `seed`; `None`: the Ψ in
/// `manifold-ohr` whatever its seed.
pub fn learned_name(psi_seed: Option<u64>) -> String {
    match psi_seed {
        None => "learned".into(),
        Some(seed) => format!("learned-seed-{seed}"),
    }
}

/// The training seed of Ψ in a method's name as [`learned_name`] writes it (`learned-seed-K`).
pub fn learned_seed(name: &str) -> Option<u64> {
    name.strip_prefix("learned-seed-")?.parse().ok()
}

/// E's triplets of a task.
pub fn triplets_dir(models: &Path, task: ObjectKind) -> PathBuf {
    models.join(task.name()).join("triplets")
}

/// Rows into a matrix.
pub fn rows_matrix(rows: &[Vec<f32>], channels: usize) -> Result<ChannelMatrix> {
    if let Some((k, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != channels) {
        return Err(Error::RowChannels {
            row: k,
            found: r.len(),
            channels,
        });
    }
    Ok(ChannelMatrix::new(rows.len(), channels, rows.concat())?)
}

/// Ω's training pairs of a mocap demo: per frame, the robot hand of R_IK (the Fingertip IK of H,
/// its wrist by the evaluation's mapping) and H's finger points.
pub fn regressor_pairs(
    frames: &EpisodeFrames,
    task: ObjectKind,
    hand: &AllegroHand,
) -> Result<PairEpisode> {
    let r_ik = kinematic::retarget_kinematic(
        frames,
        task,
        Some((&fingertip(), HandFit::default())),
        0.0,
        0,
    )?;
    let mut robot = Vec::with_capacity(frames.len());
    let mut human = Vec::with_capacity(frames.len());
    for (k, (action, row)) in r_ik.frames().iter().zip(&frames.hand).enumerate() {
        robot.push(robot_hand_features(hand, action)?);
        let h = kinematic::human_frame(frames, k, row)?;
        human.push(human_finger_channels(&h)?);
    }
    Ok(PairEpisode {
        name: frames.name.clone(),
        robot,
        human,
    })
}

/// [O | H] of a demo, one row per frame: ψ's data.
pub fn object_human(frames: &EpisodeFrames) -> Result<ChannelMatrix> {
    let rows: Vec<Vec<f32>> = frames
        .object
        .iter()
        .zip(&frames.hand)
        .map(|(o, h)| [o.as_slice(), h.as_slice()].concat())
        .collect();
    rows_matrix(&rows, ObjectFrame::CHANNELS + HumanHandFrame::CHANNELS).map_err(|e| {
        Error::ObjectHuman {
            episode: frames.name.clone(),
            source: Box::new(e),
        }
    })
}

/// How E starts the human hand of a teleop demo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HumanInit {
    /// H_init = Ω(R) (the paper).
    Regressor,
    /// A flat, open human hand on R's wrist (the ablation of the paper's Q2).
    ZeroPose,
}

/// The paper's Table 1 measures for one hand motion: over the frames where the object is off the
/// table (held), the distance of the hand points to the object's surface (0 for a point inside)
/// and their penetration depth (0 for a point outside), mean over points and frames, m.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Contacts {
    pub held_frames: usize,
    pub tip_distance: f64,
    pub tip_penetration: f64,
    pub midjoint_distance: f64,
    pub midjoint_penetration: f64,
}

/// The mid-joints measured beside the tips: the thumb's IP, the fingers' PIPs.
const MID_JOINTS: [HandPoint; 5] = [
    HandPoint::FirstIp,
    HandPoint::SecondPip,
    HandPoint::ThirdPip,
    HandPoint::FourthPip,
    HandPoint::FifthPip,
];

/// The object counts as held while its lowest point is this far above the table, m.
const HELD_HEIGHT: f64 = 0.01;

/// [`Contacts`] of `hand` (H rows) against the task's object moving along `object` (O rows).
pub fn contacts(task: ObjectKind, object: &[Vec<f32>], hand: &[Vec<f32>]) -> Result<Contacts> {
    let spec = ObjectSpec::of(task);
    let surface = spec.surface();
    let world_from_pelvis = Scene::tabletop().t_world_pelvis();
    let mut sums = [0.0f64; 4];
    let mut held = 0usize;
    for (k, (o, h)) in object.iter().zip(hand).enumerate() {
        let pose = *ObjectFrame::from_channels(o)
            .map_err(|source| Error::ContactFrame {
                frame: k,
                record: "O",
                source: Box::new(source),
            })?
            .pose
            .isometry();
        if spec.lowest_point(&pose) < HELD_HEIGHT {
            continue;
        }
        let h = HumanHandFrame::from_channels(h).map_err(|source| Error::ContactFrame {
            frame: k,
            record: "H",
            source: Box::new(source),
        })?;
        let world_from_wrist: Isometry3<f64> = world_from_pelvis * h.wrist.isometry();
        let measure = |points: &[HandPoint]| -> (f64, f64) {
            let d = hand_point_distances(&surface, &pose, &world_from_wrist, &h, points);
            let n = d.len() as f64;
            (
                d.iter().map(|x| x.max(0.0)).sum::<f64>() / n,
                d.iter().map(|x| (-x).max(0.0)).sum::<f64>() / n,
            )
        };
        let (td, tp) = measure(&HandPoint::TIPS);
        let (md, mp) = measure(&MID_JOINTS);
        for (s, v) in sums.iter_mut().zip([td, tp, md, mp]) {
            *s += v;
        }
        held += 1;
    }
    let n = held.max(1) as f64;
    Ok(Contacts {
        held_frames: held,
        tip_distance: sums[0] / n,
        tip_penetration: sums[1] / n,
        midjoint_distance: sums[2] / n,
        midjoint_penetration: sums[3] / n,
    })
}

/// One synthetic triplet (O, H, R) of E, with what it started from.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Triplet {
    pub name: String,
    pub task: String,
    pub fps: f64,
    pub init: HumanInit,
    pub object: ChannelMatrix,
    pub human_init: ChannelMatrix,
    pub human: ChannelMatrix,
    pub robot: ChannelMatrix,
    pub report: LatentReport,
    pub contacts_init: Contacts,
    pub contacts: Contacts,
    /// The same measures of the operator's own glove hand, where the episode has it: what a
    /// right H would score.
    pub contacts_glove: Option<Contacts>,
}

impl Triplet {
    /// [O | H | R], Ψ's data.
    pub fn object_human_robot(&self) -> Result<ChannelMatrix> {
        Ok(ChannelMatrix::hstack(&[
            &self.object,
            &self.human,
            &self.robot,
        ])?)
    }

    /// Writes the triplet to `dir` as `<name>.json` (through a temporary file, so that a reader
    /// never sees half of one) and gives its path.
    pub fn write(&self, dir: &Path) -> Result<PathBuf> {
        std::fs::create_dir_all(dir).map_err(|source| Error::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
        let path = dir.join(format!("{}.json", self.name));
        let tmp = path.with_extension("json.tmp");
        let json = serde_json::to_vec(self).map_err(Error::EncodeTriplet)?;
        std::fs::write(&tmp, json).map_err(|source| Error::Write {
            path: tmp.clone(),
            source,
        })?;
        std::fs::rename(&tmp, &path).map_err(|source| Error::Write {
            path: path.clone(),
            source,
        })?;
        Ok(path)
    }

    /// The triplets of `dir`, in name order.
    pub fn read_all(dir: &Path) -> Result<Vec<Triplet>> {
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|source| Error::ReadTriplets {
                dir: dir.to_path_buf(),
                source,
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "json"))
            .collect();
        paths.sort();
        paths
            .iter()
            .map(|p| {
                let text = std::fs::read(p).map_err(|source| Error::Read {
                    path: p.clone(),
                    source,
                })?;
                serde_json::from_slice(&text).map_err(|source| Error::NotATriplet {
                    path: p.clone(),
                    source,
                })
            })
            .collect()
    }
}

/// E on one teleop demo (O, R): H_init from `init`, then ψ's latent optimised so that its O
/// matches the demo's; H = ψ's decoded H.
pub fn synthesize(
    frames: &EpisodeFrames,
    task: ObjectKind,
    init: HumanInit,
    omega: Option<&RegressorModel>,
    psi: &ManifoldModel,
    latent: &LatentConfig,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<Triplet> {
    let robot = frames.robot.as_ref().ok_or_else(|| Error::NotTeleop {
        episode: frames.name.clone(),
        kind: frames.kind.command(),
    })?;
    let hand = AllegroHand::builtin(HandSide::Right)?;
    let mapping = kinematic::demo_wrist_mapping();
    let actions: Vec<RobotActionFrame> = robot
        .action
        .iter()
        .enumerate()
        .map(|(k, r)| {
            RobotActionFrame::from_channels(r).map_err(|source| Error::Frame {
                episode: frames.name.clone(),
                frame: k,
                record: "R",
                source: Box::new(source),
            })
        })
        .collect::<Result<_>>()?;
    let fingers: Vec<[f32; HUMAN_FINGER_CHANNELS]> = match (init, omega) {
        (HumanInit::Regressor, Some(omega)) => {
            let features = actions
                .iter()
                .map(|a| robot_hand_features(&hand, a))
                .collect::<std::result::Result<Vec<_>, _>>()?;
            omega.predict(&features)?
        }
        (HumanInit::Regressor, None) => {
            return Err(Error::NoRegressor);
        }
        (HumanInit::ZeroPose, _) => {
            let flat =
                HumanHand::new(HandSide::Right, Default::default()).points(&HandPose::flat());
            let h = HumanHandFrame {
                wrist: Default::default(),
                fingers: flat,
            };
            vec![human_finger_channels(&h)?; actions.len()]
        }
    };
    let human_init: Vec<Vec<f32>> = actions
        .iter()
        .zip(&fingers)
        .map(|(a, f)| {
            let wrist = kinematic::wrist_of(&mapping, a.wrist.isometry());
            let mut row = HumanHandFrame {
                wrist,
                fingers: Default::default(),
            }
            .to_channels();
            row[9..].copy_from_slice(f);
            row
        })
        .collect();
    let object = rows_matrix(&frames.object, ObjectFrame::CHANNELS)?;
    let human_init_m = rows_matrix(&human_init, HumanHandFrame::CHANNELS)?;
    let initial = ChannelMatrix::hstack(&[&object, &human_init_m])?;
    let (refined, report) = psi.optimise(&initial, &[Stream::Object], latent, progress)?;
    let o_channels = ObjectFrame::CHANNELS;
    let human: Vec<Vec<f32>> = (0..refined.frames())
        .map(|t| refined.row(t)[o_channels..].to_vec())
        .collect();
    Ok(Triplet {
        name: frames.name.clone(),
        task: task.name().into(),
        fps: frames.fps,
        init,
        contacts_init: contacts(task, &frames.object, &human_init)?,
        contacts: contacts(task, &frames.object, &human)?,
        contacts_glove: if frames.hand_valid.iter().any(|v| *v) {
            Some(contacts(task, &frames.object, &frames.hand)?)
        } else {
            None
        },
        object,
        human_init: human_init_m,
        human: rows_matrix(&human, HumanHandFrame::CHANNELS)?,
        robot: rows_matrix(&robot.action, RobotActionFrame::CHANNELS)?,
        report,
    })
}

/// R_init's rows of an [O | H | R] matrix whose R starts at channel `start`.
fn initial_r(m: &ChannelMatrix, start: usize) -> Vec<Vec<f32>> {
    (0..m.frames())
        .map(|t| m.row(t)[start..].to_vec())
        .collect()
}

/// σ (s) of the low-pass on Ψ's correction of the wrist, by default.
pub const WRIST_SMOOTHING_S: f64 = 0.5;

/// Ψ's decoded wrists as a correction of the initial ones, low-passed: the correction (a shift
/// and a rotation, in the arm base's frame) is averaged under a Gaussian of σ `sigma_frames`
/// (truncated at 3σ and at the ends), then applied to the initial wrist. What Ψ decodes jitters
/// by millimetres to centimetres from frame to frame, faster than the arm may move; what it
/// means to change (where the hand should be for the object to go where the demo's went) is slow.
/// Both paths have a wrist per frame; σ 0 gives the decoded path back.
pub fn smoothed_wrists(
    init: &[Isometry3<f64>],
    decoded: &[Isometry3<f64>],
    sigma_frames: f64,
) -> Vec<Isometry3<f64>> {
    if sigma_frames <= 0.0 || init.len() != decoded.len() {
        return decoded.to_vec();
    }
    let corrections: Vec<(nalgebra::Vector3<f64>, nalgebra::Vector3<f64>)> = init
        .iter()
        .zip(decoded)
        .map(|(i, d)| {
            (
                d.translation.vector - i.translation.vector,
                (d.rotation * i.rotation.inverse()).scaled_axis(),
            )
        })
        .collect();
    let reach = (3.0 * sigma_frames).ceil() as isize;
    let n = corrections.len() as isize;
    init.iter()
        .enumerate()
        .map(|(t, i)| {
            let (mut shift, mut turn, mut total) =
                (nalgebra::Vector3::zeros(), nalgebra::Vector3::zeros(), 0.0);
            for k in (t as isize - reach).max(0)..(t as isize + reach + 1).min(n) {
                let x = (k - t as isize) as f64 / sigma_frames;
                let w = (-0.5 * x * x).exp();
                let (s, r) = &corrections[k as usize];
                shift += w * s;
                turn += w * r;
                total += w;
            }
            Isometry3::from_parts(
                (i.translation.vector + shift / total).into(),
                nalgebra::UnitQuaternion::from_scaled_axis(turn / total) * i.rotation,
            )
        })
        .collect()
}

/// The learned method: each task's Ψ under a models directory, loaded on first use.
#[derive(Debug)]
pub struct Learned {
    models: PathBuf,
    latent: LatentConfig,
    /// R's wrist as Ψ decodes it (the paper), its correction of R_init's low-passed by
    /// `wrist_smoothing_s`; otherwise R_init's, the human wrist through the registrations as
    /// every method maps it, and Ψ gives the hand. A Ψ trained on little data decodes a wrist
    /// that jitters by centimetres from frame to frame, which the replay's pre-flight refuses
    /// unless it is smoothed.
    pub decoded_wrist: bool,
    /// With `decoded_wrist`: σ (s) of the Gaussian that low-passes Ψ's correction of the wrist
    /// (decoded less R_init's); 0 keeps the decoded wrist as it is.
    pub wrist_smoothing_s: f64,
    /// The training seed of the Ψs to use ([`manifold_ohr_seed_dir`]), checked against each
    /// model's card; `None`: the Ψ in `manifold-ohr`, whatever seed trained it.
    psi_seed: Option<u64>,
    loaded: Mutex<HashMap<ObjectKind, Arc<ManifoldModel>>>,
}

impl Learned {
    /// The method on the Ψs under `models`, with R's wrist the human's (not Ψ's decoded one).
    pub fn new(models: &Path, latent: LatentConfig) -> Self {
        Self {
            models: models.to_path_buf(),
            latent,
            decoded_wrist: false,
            wrist_smoothing_s: WRIST_SMOOTHING_S,
            psi_seed: None,
            loaded: Mutex::new(HashMap::new()),
        }
    }

    /// The same method on the Ψs of training seed `seed` (`rig train manifold-ohr --seeds`).
    pub fn with_psi_seed(self, seed: u64) -> Self {
        Self {
            psi_seed: Some(seed),
            ..self
        }
    }

    /// The method's name in the tables: `learned`, or `learned-seed-K` for Ψ of seed K.
    pub fn name(&self) -> String {
        learned_name(self.psi_seed)
    }

    /// The task's Ψ.
    pub fn model(&self, task: ObjectKind) -> Result<Arc<ManifoldModel>> {
        let mut loaded = self
            .loaded
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(m) = loaded.get(&task) {
            return Ok(m.clone());
        }
        let dir = match self.psi_seed {
            None => manifold_ohr_dir(&self.models, task),
            Some(seed) => manifold_ohr_seed_dir(&self.models, task, seed),
        };
        let model = Arc::new(ManifoldModel::load(&dir).map_err(|source| Error::Manifold {
            task: task.name(),
            models: self.models.clone(),
            seed: self.psi_seed,
            source: Box::new(source),
        })?);
        // A directory's name is not proof of what trained it: its card is.
        if let Some(seed) = self.psi_seed
            && model.train.seed != seed
        {
            return Err(Error::PsiSeed {
                dir,
                expected: seed,
                found: model.train.seed,
            });
        }
        loaded.insert(task, model.clone());
        Ok(model)
    }

    /// F on one mocap demo: R_init by the Fingertip IK of H (noise σ `noise` on H first, as
    /// every method sees it), then Ψ's latent optimised so that its O matches the demo's;
    /// R = Ψ's decoded R.
    pub fn retarget(
        &self,
        frames: &EpisodeFrames,
        task: ObjectKind,
        noise: f64,
        seed: u64,
    ) -> Result<(Trajectory<RobotActionFrame>, LatentReport)> {
        let model = self.model(task)?;
        let r_init = kinematic::retarget_kinematic(
            frames,
            task,
            Some((&fingertip(), HandFit::default())),
            noise,
            seed,
        )?;
        let init_wrists: Vec<Isometry3<f64>> = r_init
            .frames()
            .iter()
            .map(|a| *a.wrist.isometry())
            .collect();
        let hand = kinematic::hand_input(frames, noise, seed)?;
        let object = rows_matrix(&frames.object, ObjectFrame::CHANNELS)?;
        let initial = ChannelMatrix::hstack(&[
            &object,
            &rows_matrix(&hand, HumanHandFrame::CHANNELS)?,
            &r_init.to_matrix()?,
        ])?;
        let (refined, report) =
            model.optimise(&initial, &[Stream::Object], &self.latent, &mut |_, _| {})?;
        let start = ObjectFrame::CHANNELS + HumanHandFrame::CHANNELS;
        let r_init = initial_r(&initial, start);
        let rows: Vec<f32> = (0..refined.frames())
            .flat_map(|t| {
                let mut r = refined.row(t)[start..].to_vec();
                if !self.decoded_wrist {
                    r[..9].copy_from_slice(&r_init[t][..9]);
                }
                r
            })
            .collect();
        let r = ChannelMatrix::new(refined.frames(), RobotActionFrame::CHANNELS, rows)?;
        // The decoded joints within the Allegro's limits, as every retargeter's are.
        let hand = AllegroHand::builtin(HandSide::Right)?;
        let mut actions = Trajectory::<RobotActionFrame>::from_matrix(&r, frames.fps)?
            .frames()
            .to_vec();
        for a in &mut actions {
            hand.tree().clamp_in_place(&mut a.hand.0)?;
        }
        if self.decoded_wrist && self.wrist_smoothing_s > 0.0 {
            let decoded: Vec<Isometry3<f64>> =
                actions.iter().map(|a| *a.wrist.isometry()).collect();
            let smoothed =
                smoothed_wrists(&init_wrists, &decoded, self.wrist_smoothing_s * frames.fps);
            for (a, w) in actions.iter_mut().zip(smoothed) {
                a.wrist = retarget::geometry::Transform::from_isometry(w);
            }
        }
        Ok((Trajectory::new(frames.fps, actions)?, report))
    }
}
