//! The kinematic methods and what every method shares: the evaluation's wrist mapping (the
//! absolute teleop mapping through the simulated scene's registrations), the noisy human input a
//! method sees, and R from a demo's H by a retargeter or by the oracle's scripted grasp.
//!
//! The learned method ([`crate::learned`]) starts from these (its R_init is the Fingertip IK of
//! H); [`crate::method`] dispatches between them.

use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use retarget::fit::HandFit;
use retarget::geometry::{Pelvis, Transform, Wrist};
use retarget::hand::HandPoints;
use retarget::repr::{FrameRecord, HumanHandFrame, RobotActionFrame, Trajectory};
use retarget::retargeting::RetargeterConfig;
use retarget::robots::{AllegroHand, HandSide};
use sim::objects::{ObjectKind, ObjectSpec};

use crate::error::{Error, Result};
use dataset::export::EpisodeFrames;
use simrig::scene::Scene;
use teleop::wrist::{MappingConfig, MappingMode, WristMapping};

/// How closed the human's fingers are, 0 (flat) … 1 (the power grasp of a task demo), from the
/// index, middle and ring fingers' tip-to-knuckle distances.
struct Closure {
    open: f64,
    closed: f64,
}

impl Closure {
    /// The spans of the flat hand and of the task grasp, the ends of the scale.
    fn new() -> Self {
        let hand = retarget::hand::HumanHand::new(HandSide::Right, Default::default());
        let of = |pose: &retarget::hand::HandPose| Self::span(&hand.points(pose));
        Self {
            open: of(&retarget::hand::HandPose::flat()),
            closed: of(&retarget::hand::HandPose::power_grasp(0.75)),
        }
    }

    /// The mean tip-to-knuckle distance of the index, middle and ring fingers, m.
    fn span(points: &HandPoints) -> f64 {
        use retarget::hand::HandPoint as P;
        [
            (P::SecondTip, P::SecondMcp),
            (P::ThirdTip, P::ThirdMcp),
            (P::FourthTip, P::FourthMcp),
        ]
        .iter()
        .map(|(tip, mcp)| (points.get(*tip) - points.get(*mcp)).norm())
        .sum::<f64>()
            / 3.0
    }

    /// The closure of a hand, 0 … 1.
    fn of(&self, points: &HandPoints) -> f64 {
        ((self.open - Self::span(points)) / (self.open - self.closed)).clamp(0.0, 1.0)
    }
}

/// The wrist mapping of the evaluation: the absolute teleop mapping through the simulated
/// scene's registrations (the TCP where the human wrist is).
pub fn demo_wrist_mapping() -> WristMapping {
    let scene = Scene::tabletop();
    let base_from_pelvis = scene.t_world_robot_base().inverse() * scene.t_world_pelvis();
    WristMapping::new(MappingConfig {
        mode: MappingMode::Absolute {
            base_from_pelvis,
            offset: Isometry3::identity(),
            centre: Vector3::zeros(),
            max_correction_speed: 0.25,
            max_correction_rate: 1.0,
        },
        ..MappingConfig::default()
    })
}

/// R's wrist (the flange in the arm base frame) for a human wrist, by [`demo_wrist_mapping`].
pub fn flange_of(mapping: &WristMapping, wrist: &Transform<Pelvis, Wrist>) -> Isometry3<f64> {
    let tcp = mapping
        .mapped(wrist)
        .unwrap_or_else(|| Transform::from_isometry(Isometry3::identity()));
    tcp.isometry() * Scene::allegro_mount().inverse()
}

/// The human wrist that R's wrist (the flange) was mapped from: the inverse of [`flange_of`].
pub fn wrist_of(mapping: &WristMapping, flange: &Isometry3<f64>) -> Transform<Pelvis, Wrist> {
    let tcp = Transform::from_isometry(flange * Scene::allegro_mount());
    mapping
        .unmapped(&tcp)
        .unwrap_or_else(|| Transform::from_isometry(Isometry3::identity()))
}

/// A demo's H rows as a method sees them: with Gaussian noise of σ `noise` (m) on the wrist
/// position and every finger point (the wrist's rotation channels stay as they are), drawn from
/// `seed`.
pub fn hand_input(frames: &EpisodeFrames, noise: f64, seed: u64) -> Result<Vec<Vec<f32>>> {
    let mut rng = StdRng::seed_from_u64(seed);
    let sigma = noise.max(0.0);
    let normal = Normal::new(0.0, sigma).map_err(|source| Error::Noise { sigma, source })?;
    Ok(frames
        .hand
        .iter()
        .map(|row| {
            let mut values = row.clone();
            if noise > 0.0 {
                for (c, v) in values.iter_mut().enumerate() {
                    if !(3..9).contains(&c) {
                        *v += normal.sample(&mut rng) as f32;
                    }
                }
            }
            values
        })
        .collect())
}

/// The operator's hand fit calibrated from the demo's first flat-hand frame (the human's H).
pub fn flat_hand_fit(frames: &EpisodeFrames) -> Result<HandFit> {
    let mut last = None;
    for (values, valid) in frames.hand.iter().zip(&frames.hand_valid) {
        let Ok(human) = HumanHandFrame::from_channels(values) else {
            continue;
        };
        if !*valid {
            continue;
        }
        match HandFit::from_flat_hand(&human.fingers) {
            Ok(fit) => return Ok(fit),
            Err(e) => last = Some(e.to_string()),
        }
    }
    Err(Error::NoFlatHand {
        episode: frames.name.clone(),
        closest: last.unwrap_or_else(|| "no valid hand frame".into()),
    })
}

/// The Fingertip IK, R_IK's retargeter (and R_init's of the learned method).
pub fn fingertip() -> RetargeterConfig {
    RetargeterConfig::Fingertip(Default::default())
}

/// Maps a demo's H to R by a kinematic method: the palm where the absolute teleop mapping puts
/// it, the fingers by `retargeter`, or with none by the oracle (the scripted grasp of the task's
/// object closed as far as the human's fingers are); noise (σ `noise` m) added to the human
/// input first.
pub fn retarget_kinematic(
    frames: &EpisodeFrames,
    task: ObjectKind,
    retargeter: Option<(&RetargeterConfig, HandFit)>,
    noise: f64,
    seed: u64,
) -> Result<Trajectory<RobotActionFrame>> {
    let mapping = demo_wrist_mapping();
    let mut built = match retargeter {
        Some((r, fit)) => {
            // The velocity bound is per frame: at the episode's rate, not the glove's.
            let config = r.clone().with_frame_rate_hz(frames.fps);
            let mut built = config.build(AllegroHand::builtin(HandSide::Right)?)?;
            built.set_hand_fit(fit)?;
            Some((built, r.name()))
        }
        None => None,
    };
    let grasp = sim::grasp::Grasp::for_object(&ObjectSpec::of(task));
    let closure = Closure::new();
    let mut out = Vec::with_capacity(frames.len());
    for (k, values) in hand_input(frames, noise, seed)?.iter().enumerate() {
        let human = HumanHandFrame::from_channels(values).map_err(|source| Error::Frame {
            episode: frames.name.clone(),
            frame: k,
            record: "H",
            source: Box::new(source),
        })?;
        let flange = flange_of(&mapping, &human.wrist);
        let fingers: HandPoints = human.fingers;
        let hand = match built.as_mut() {
            Some((r, name)) => {
                r.retarget(&fingers)
                    .map_err(|source| Error::Retargeting {
                        episode: frames.name.clone(),
                        frame: k,
                        method: name,
                        source: Box::new(source),
                    })?
                    .joints
            }
            None => grasp.closed_by(closure.of(&fingers)),
        };
        out.push(RobotActionFrame {
            wrist: Transform::from_isometry(flange),
            hand,
        });
    }
    if let Some((r, name)) = &built
        && r.fit_failures() > 0
    {
        tracing::warn!(
            "{}: {} of {} frames could not be fit by {name} within its residual bound; their best fit is used",
            frames.name,
            r.fit_failures(),
            frames.len()
        );
    }
    Ok(Trajectory::new(frames.fps, out)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_closure_of_a_flat_hand_is_0_and_of_the_task_grasp_1() {
        let closure = Closure::new();
        let hand = retarget::hand::HumanHand::new(HandSide::Right, Default::default());
        let flat = closure.of(&hand.points(&retarget::hand::HandPose::flat()));
        let grasp = closure.of(&hand.points(&retarget::hand::HandPose::power_grasp(0.75)));
        let half = closure.of(&hand.points(&retarget::hand::HandPose::power_grasp(0.4)));
        assert!(
            flat.abs() < 1e-9 && (grasp - 1.0).abs() < 1e-9,
            "{flat} {grasp}"
        );
        assert!(half > 0.1 && half < 0.9, "{half}");
    }
}
