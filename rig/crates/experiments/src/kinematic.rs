//! The kinematic methods and what every method shares: the evaluation's wrist mapping (the
//! absolute teleop mapping through the simulated scene's registrations), the noisy human input a
//! method sees, and R from a demo's H by a retargeter or by the oracle's scripted grasp.
//!
//! The learned method ([`crate::learned`]) starts from these (its R_init is the Fingertip IK of
//! H); [`crate::method`] dispatches between them.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use retarget::fit::HandFit;
use retarget::geometry::{Pelvis, Transform, Wrist};
use retarget::hand::{HandPoint, HandPoints, HandPose, HumanHand};
use retarget::repr::{FrameRecord, HumanHandFrame, RobotActionFrame, Trajectory};
use retarget::retargeting::{Retargeter, RetargeterConfig};
use retarget::robots::{AllegroHand, HandSide};
use sim::objects::{ObjectKind, ObjectSpec};

use crate::error::{Error, Result};
use dataset::export::EpisodeFrames;
use simrig::scene::Scene;
use teleop::wrist::{MappingConfig, MappingMode, WristMapping};

/// How closed the human's hand is in a demo, 0 (flat) … 1 (the demo's own tightest grip): the
/// mean distance of the five fingertips (in the wrist frame) from where the flat hand has them,
/// over the 90th percentile of that distance in the demo (the grip is held for a good part of
/// every task demo; the percentile keeps a noisy frame's outlier from setting the scale).
///
/// The scale is each demo's own because the grasps differ in which digits close: the bowl's rim
/// pinch moves the thumb and hardly the fingers (their tip-to-knuckle spans change by 0.4 mm),
/// so a fixed scale (that of a power grasp, on the fingers alone) read its held pinch as 1 %
/// closed, and the oracle never closed the Allegro's pinch on the rim.
struct Closure {
    flat: [Point3<f64>; 5],
    /// The fingertips' mean distance from the flat hand's at full closure, m; infinite for a
    /// hand that never closes.
    full: f64,
}

/// The fingertips, thumb first.
const TIPS: [HandPoint; 5] = [
    HandPoint::FirstTip,
    HandPoint::SecondTip,
    HandPoint::ThirdTip,
    HandPoint::FourthTip,
    HandPoint::FifthTip,
];

/// Below this mean fingertip travel a demo's hand is taken never to close, m.
const LEAST_CLOSING: f64 = 0.005;

impl Closure {
    /// The scale of the demo whose hands are `hands` (finger points in the wrist frame).
    fn of_demo<'a>(hands: impl IntoIterator<Item = &'a HandPoints>) -> Self {
        let model = HumanHand::new(HandSide::Right, Default::default());
        let flat_points = model.points(&HandPose::flat());
        let flat = TIPS.map(|k| *flat_points.get(k));
        let mut scale = Self {
            flat,
            full: f64::INFINITY,
        };
        let mut travel: Vec<f64> = hands
            .into_iter()
            .map(|h| scale.travel(h))
            .filter(|d| d.is_finite())
            .collect();
        travel.sort_by(f64::total_cmp);
        if let Some(&top) = travel.get((0.9 * travel.len() as f64) as usize)
            && top >= LEAST_CLOSING
        {
            scale.full = top;
        }
        scale
    }

    /// The fingertips' mean distance from the flat hand's, m.
    fn travel(&self, points: &HandPoints) -> f64 {
        TIPS.iter()
            .zip(&self.flat)
            .map(|(&k, flat)| (points.get(k) - flat).norm())
            .sum::<f64>()
            / TIPS.len() as f64
    }

    /// The closure of a hand, 0 … 1 (0 for a NaN point: the hand is left open).
    fn of(&self, points: &HandPoints) -> f64 {
        let c = self.travel(points) / self.full;
        if c.is_nan() { 0.0 } else { c.clamp(0.0, 1.0) }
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

/// Where a kinematic method's finger targets come from: a retargeter (and its name), or the
/// oracle's scripted grasp closed on the demo's own scale. One per retargeted demo: its size is
/// of no account.
#[allow(clippy::large_enum_variant)]
enum Fingers {
    Retargeter(Box<dyn Retargeter>, &'static str),
    Oracle(sim::grasp::Grasp, Closure),
}

/// Frame `k` of `frames`' H, from its channels `values`.
pub(crate) fn human_frame(
    frames: &EpisodeFrames,
    k: usize,
    values: &[f32],
) -> Result<HumanHandFrame> {
    HumanHandFrame::from_channels(values).map_err(|source| Error::Frame {
        episode: frames.name.clone(),
        frame: k,
        record: "H",
        source: Box::new(source),
    })
}

/// Maps a demo's H to R by a kinematic method: the palm where the absolute teleop mapping puts
/// it, the fingers by `retargeter`, or with none by the oracle (the scripted grasp of the task's
/// object closed as far as the human's hand is, on the demo's own scale: [`Closure`]); noise
/// (σ `noise` m) added to the human input first.
pub fn retarget_kinematic(
    frames: &EpisodeFrames,
    task: ObjectKind,
    retargeter: Option<(&RetargeterConfig, HandFit)>,
    noise: f64,
    seed: u64,
) -> Result<Trajectory<RobotActionFrame>> {
    let mapping = demo_wrist_mapping();
    let humans = hand_input(frames, noise, seed)?
        .iter()
        .enumerate()
        .map(|(k, values)| human_frame(frames, k, values))
        .collect::<Result<Vec<_>>>()?;
    let mut fingers = match retargeter {
        Some((r, fit)) => {
            // The velocity bound is per frame: at the episode's rate, not the glove's.
            let config = r.clone().with_frame_rate_hz(frames.fps);
            let mut built = config.build(AllegroHand::builtin(HandSide::Right)?)?;
            built.set_hand_fit(fit)?;
            Fingers::Retargeter(built, r.name())
        }
        None => Fingers::Oracle(
            sim::grasp::Grasp::for_object(&ObjectSpec::of(task)),
            Closure::of_demo(humans.iter().map(|h| &h.fingers)),
        ),
    };
    let mut out = Vec::with_capacity(frames.len());
    for (k, human) in humans.iter().enumerate() {
        let hand = match &mut fingers {
            Fingers::Retargeter(r, name) => {
                r.retarget(&human.fingers)
                    .map_err(|source| Error::Retargeting {
                        episode: frames.name.clone(),
                        frame: k,
                        method: name,
                        source: Box::new(source),
                    })?
                    .joints
            }
            Fingers::Oracle(grasp, closure) => grasp.closed_by(closure.of(&human.fingers)),
        };
        out.push(RobotActionFrame {
            wrist: Transform::from_isometry(flange_of(&mapping, &human.wrist)),
            hand,
        });
    }
    if let Fingers::Retargeter(r, name) = &fingers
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

    fn points(pose: &HandPose) -> HandPoints {
        HumanHand::new(HandSide::Right, Default::default()).points(pose)
    }

    /// A demo's hands: `open` frames flat, then `held` frames at `grip`, then flat again.
    fn demo(grip: &HandPose, open: usize, held: usize) -> Vec<HandPoints> {
        let mut hands = vec![points(&HandPose::flat()); open];
        hands.extend(vec![points(grip); held]);
        hands.extend(vec![points(&HandPose::flat()); open]);
        hands
    }

    #[test]
    fn a_demos_closure_is_0_flat_and_1_at_its_grip() {
        let grasp = HandPose::power_grasp(0.75);
        let closure = Closure::of_demo(&demo(&grasp, 30, 40));
        let flat = closure.of(&points(&HandPose::flat()));
        let held = closure.of(&points(&grasp));
        let half = closure.of(&points(&HandPose::power_grasp(0.4)));
        assert!(
            flat.abs() < 1e-9 && (held - 1.0).abs() < 1e-9,
            "{flat} {held}"
        );
        assert!(half > 0.1 && half < 0.9, "{half}");
    }

    #[test]
    fn a_pinch_that_moves_the_thumb_closes_fully() {
        // The bowl's rim pinch: the thumb toward the index, the fingers barely flexed. On the
        // fingers' spans alone (the old scale) it read as hardly closed.
        let pinch = HandPose {
            thumb: HandPose::pinch().thumb,
            ..HandPose::flat()
        };
        let closure = Closure::of_demo(&demo(&pinch, 30, 40));
        assert!((closure.of(&points(&pinch)) - 1.0).abs() < 1e-9);
        assert!(closure.of(&points(&HandPose::flat())).abs() < 1e-9);
    }

    #[test]
    fn a_hand_that_never_closes_stays_open_and_nan_reads_open() {
        let closure = Closure::of_demo(&demo(&HandPose::flat(), 30, 40));
        assert_eq!(closure.of(&points(&HandPose::power_grasp(0.75))), 0.0);
        let closure = Closure::of_demo(&demo(&HandPose::power_grasp(0.75), 30, 40));
        let mut broken = points(&HandPose::power_grasp(0.75));
        broken.0[HandPoint::SecondTip as usize] = Point3::new(f64::NAN, 0.0, 0.0);
        assert_eq!(closure.of(&broken), 0.0);
    }
}
