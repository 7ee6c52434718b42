//! The operator's fit: how big the human hand is against the nominal hand the retargeters are
//! tuned for, and its calibration from one flat-hand frame.
//!
//! The retargeters' scales (`IkConfig::scale`, `DexPilotConfig::scale`) map the *nominal* adult
//! hand ([`HandShape::default`], 0.19 m from the wrist to the middle fingertip) onto the Allegro.
//! A person whose hand is `hand_scale` times the nominal one is first brought to the nominal size
//! (every point divided by `hand_scale`), so that a large hand does not ask the Allegro for
//! fingertips it cannot reach, and a small one still closes it. The direct joint mapping measures
//! angles, which do not depend on the size.

use serde::{Deserialize, Serialize};

use crate::hand::{HandPoint, HandPoints, HandPose, HandShape, HumanHand};
use crate::robots::HandSide;
use crate::{Error, Result};

/// Smallest and largest hand scale accepted: beyond them the input is not a hand (or not one
/// measured in metres).
pub const HAND_SCALE_RANGE: (f64, f64) = (0.5, 2.0);

/// How straight the middle finger must be in the calibration frame: the wrist → tip distance over
/// the length of the chain wrist → CMC → MCP → PIP → DIP → tip, at least this fraction of the
/// nominal flat hand's.
pub const FLATNESS: f64 = 0.97;

/// The operator's hand against the nominal hand (a section of a teleop or retargeting config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HandFit {
    /// The human hand's size over the nominal hand's (1 = 0.19 m wrist → middle fingertip).
    pub hand_scale: f64,
}

impl Default for HandFit {
    fn default() -> Self {
        Self { hand_scale: 1.0 }
    }
}

impl HandFit {
    /// A fit of `hand_scale`, checked (finite, within [`HAND_SCALE_RANGE`]).
    pub fn new(hand_scale: f64) -> Result<Self> {
        let fit = Self { hand_scale };
        fit.validate()?;
        Ok(fit)
    }

    /// The fit calibrated from a flat-hand frame ([`calibrate_hand_scale`]).
    pub fn from_flat_hand(flat: &HandPoints) -> Result<Self> {
        Self::new(calibrate_hand_scale(flat)?)
    }

    /// Checks the scale (a NaN fails).
    pub fn validate(&self) -> Result<()> {
        let (lo, hi) = HAND_SCALE_RANGE;
        if self.hand_scale >= lo && self.hand_scale <= hi {
            Ok(())
        } else {
            Err(Error::InvalidSetting {
                what: "hand fit".into(),
                setting: "hand_scale".into(),
                value: self.hand_scale,
                expected: format!("a number in [{lo}, {hi}]"),
            })
        }
    }

    /// The human points brought to the nominal hand's size.
    pub fn normalise(&self, human: &HandPoints) -> HandPoints {
        HandPoints(human.0.map(|p| p / self.hand_scale))
    }
}

/// Wrist → middle fingertip distance and the length of the middle finger's chain (m); the wrist
/// is the frame's origin.
fn middle_finger(points: &HandPoints) -> (f64, f64) {
    let chain = [
        HandPoint::ThirdCmc,
        HandPoint::ThirdMcp,
        HandPoint::ThirdPip,
        HandPoint::ThirdDip,
        HandPoint::ThirdTip,
    ];
    let mut length = points.get(chain[0]).coords.norm();
    for w in chain.windows(2) {
        length += points.distance(w[0], w[1]);
    }
    (points.get(HandPoint::ThirdTip).coords.norm(), length)
}

/// The nominal hand's wrist → middle fingertip distance, flat, m (0.19 m).
pub fn nominal_wrist_to_middle_tip() -> f64 {
    let flat = HumanHand::new(HandSide::Right, HandShape::default()).points(&HandPose::flat());
    middle_finger(&flat).0
}

/// The operator's hand scale from one frame of the flat hand (fingers straight, in the mocap wrist
/// frame): the wrist → middle fingertip distance over the nominal hand's. A frame whose middle
/// finger is bent (straightness under [`FLATNESS`] of the nominal flat hand's), not finite, or
/// that gives a scale outside [`HAND_SCALE_RANGE`] is refused.
pub fn calibrate_hand_scale(flat: &HandPoints) -> Result<f64> {
    let nominal = HumanHand::new(HandSide::Right, HandShape::default()).points(&HandPose::flat());
    let (nominal_reach, nominal_chain) = middle_finger(&nominal);
    let (reach, chain) = middle_finger(flat);
    let straightness = reach / chain;
    let nominal_straightness = nominal_reach / nominal_chain;
    let straight_enough = straightness >= FLATNESS * nominal_straightness;
    // A NaN compares false: it fails.
    if !straight_enough {
        return Err(Error::NotAFlatHand {
            detail: format!(
                "the middle finger is not straight: wrist → tip {reach:.4} m over a chain of \
                 {chain:.4} m ({straightness:.3}; a flat hand gives {nominal_straightness:.3})"
            ),
        });
    }
    let scale = reach / nominal_reach;
    HandFit::new(scale)?;
    Ok(scale)
}

#[cfg(test)]
mod tests {
    use approx::assert_relative_eq;

    use super::*;

    #[test]
    fn the_flat_hand_of_a_bigger_person_calibrates_to_its_size() -> Result<()> {
        assert_relative_eq!(nominal_wrist_to_middle_tip(), 0.19, epsilon = 0.01);
        for (side, factor) in [
            (HandSide::Right, 1.0),
            (HandSide::Right, 1.3),
            (HandSide::Left, 0.85),
        ] {
            let hand = HumanHand::new(side, HandShape::default().scaled(factor));
            let scale = calibrate_hand_scale(&hand.points(&HandPose::flat()))?;
            assert_relative_eq!(scale, factor, epsilon = 1e-9);
            let fit = HandFit::new(scale)?;
            let normalised = fit.normalise(&hand.points(&HandPose::pinch()));
            let nominal = HumanHand::new(side, HandShape::default()).points(&HandPose::pinch());
            for (a, b) in normalised.0.iter().zip(&nominal.0) {
                assert!((a - b).norm() < 1e-9);
            }
        }
        Ok(())
    }

    #[test]
    fn a_bent_hand_a_nan_or_an_absurd_size_is_refused() {
        let hand = HumanHand::new(HandSide::Right, HandShape::default());
        let fist = hand.points(&HandPose::power_grasp(1.0));
        let err = calibrate_hand_scale(&fist).err().map(|e| e.to_string());
        assert!(err.is_some_and(|e| e.contains("not straight")));
        let mut nan = hand.points(&HandPose::flat());
        nan.0[HandPoint::ThirdTip as usize].x = f64::NAN;
        assert!(calibrate_hand_scale(&nan).is_err());
        let giant = HumanHand::new(HandSide::Right, HandShape::default().scaled(5.0));
        let err = calibrate_hand_scale(&giant.points(&HandPose::flat()))
            .err()
            .map(|e| e.to_string());
        assert!(err.is_some_and(|e| e.contains("hand_scale")));
        assert!(HandFit::new(f64::NAN).is_err());
        assert!(HandFit::new(0.0).is_err());
    }
}
