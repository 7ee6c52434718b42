//! The task object's tracking gaps, filled where the hand carried it.
//!
//! The cameras lose a held object whenever the hand covers its markers: the book, held palm-down
//! over its top cover, is tracked in a fifth of a demo's frame-sets, and in one in twelve of those
//! where it is lifted and stood up. Repeating the last tracked pose there makes a staircase: the book
//! sits on the table while the hand lifts it, then jumps to where it stands. This is the "rigid
//! body" gap fill of motion-capture tools, relative to the hand: through a gap, a frame where at
//! least [`CARRY_TIPS`] of the glove's fingertips are within [`CARRY_DISTANCE`] of the object's
//! surface moves the object with the wrist (the object keeps its pose in the wrist frame), unless
//! that would push it into the table (a hand coming down onto an object that rests there); on
//! any other frame the object rests on the table below where it was (it falls there when let go
//! in the air). Where a tracked pose ends the gap, what the carry got wrong (a grasp that
//! slipped) is spread over the carried frames, so the fill meets the tracked pose without a
//! jump. A gap before the first tracked frame keeps the first tracked pose.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use retarget::hand::HandPoint;
use retarget::repr::HumanHandFrame;
use sim::objects::{ObjectSpec, Surface};

/// A fingertip this close to the object's surface (or inside it) touches it, m.
pub const CARRY_DISTANCE: f64 = 0.02;
/// Fingertips that must touch the object for the hand to carry it.
pub const CARRY_TIPS: usize = 3;

/// What [`carry_through_gaps`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GapFill {
    /// Per frame: the pose was carried with the hand (an untracked frame the hand held).
    pub carried: Vec<bool>,
    /// Per gap that a tracked pose ended after a carry: how far the fill was from the tracked
    /// pose there (position m, rotation rad), before the correction spread it out.
    pub mismatches: Vec<(f64, f64)>,
}

/// The signed distances (positive outside, negative inside) of the hand's `points` to the surface
/// of the object at `pose` (world), the hand's wrist at `world_from_wrist`: the paper's contact
/// measure (`experiments::learned::contacts`) and the test of a holding hand here.
pub fn hand_point_distances(
    surface: &Surface,
    pose: &Isometry3<f64>,
    world_from_wrist: &Isometry3<f64>,
    h: &HumanHandFrame,
    points: &[HandPoint],
) -> Vec<f64> {
    points
        .iter()
        .map(|p| {
            let world: Point3<f64> = world_from_wrist * h.fingers.get(*p);
            surface.signed_distance(pose, &world)
        })
        .collect()
}

/// What a gap is filled from: the glove's hand per frame, placed in the world, and the object's
/// geometry.
struct Carrier<'a> {
    hand: &'a [HumanHandFrame],
    world_from_pelvis: &'a Isometry3<f64>,
    spec: &'a ObjectSpec,
    surface: Surface,
}

/// The object through a gap: where it is, and while the hand holds it, its pose in the wrist
/// frame.
struct Carry {
    pose: Isometry3<f64>,
    grip: Option<Isometry3<f64>>,
}

impl Carrier<'_> {
    fn wrist(&self, k: usize) -> Isometry3<f64> {
        self.world_from_pelvis * self.hand[k].wrist.isometry()
    }

    /// Whether the hand at frame `k` touches the object at `pose` with at least [`CARRY_TIPS`]
    /// fingertips.
    fn holds(&self, pose: &Isometry3<f64>, k: usize) -> bool {
        hand_point_distances(
            &self.surface,
            pose,
            &self.wrist(k),
            &self.hand[k],
            &HandPoint::TIPS,
        )
        .iter()
        .filter(|d| **d < CARRY_DISTANCE)
        .count()
            >= CARRY_TIPS
    }

    /// Moves `carry` on to frame `j` (after `j - 1`); returns whether the hand carried the
    /// object there.
    fn advance(&self, carry: &mut Carry, j: usize) -> bool {
        if !self.holds(&carry.pose, j) {
            // Not held: it rests on the table, or falls onto it when let go above it.
            carry.grip = None;
            let low = self.spec.lowest_point(&carry.pose);
            if low > 0.0 {
                carry.pose.translation.vector.z -= low;
            }
            return false;
        }
        // Held since the last frame: the object keeps its pose in the wrist frame.
        let w = self.wrist(j);
        let grip = *carry
            .grip
            .get_or_insert_with(|| self.wrist(j - 1).inverse() * carry.pose);
        let mut pose = w * grip;
        // The table holds up what the hand presses on: the object is lifted out of it, and the
        // hand slides against it (the grip is taken again).
        let low = self.spec.lowest_point(&pose);
        if low < 0.0 {
            pose.translation.vector.z -= low;
            carry.grip = Some(w.inverse() * pose);
        }
        carry.pose = pose;
        true
    }
}

/// Fills the untracked frames of `object` (T_world_object per frame; `tracked` says which were
/// measured) from the hand `hand` (one H per frame) where it carried the object, and returns
/// which frames were carried. `spec` is the object's geometry; `world_from_pelvis` places the
/// glove's pelvis frame in the world.
pub fn carry_through_gaps(
    object: &mut [Isometry3<f64>],
    tracked: &[bool],
    hand: &[HumanHandFrame],
    world_from_pelvis: &Isometry3<f64>,
    spec: &ObjectSpec,
) -> GapFill {
    let carrier = Carrier {
        hand,
        world_from_pelvis,
        spec,
        surface: spec.surface(),
    };
    let n = object.len().min(tracked.len()).min(hand.len());
    let mut fill = GapFill {
        carried: vec![false; object.len()],
        mismatches: Vec::new(),
    };
    let Some(first) = (0..n).find(|&k| tracked[k]) else {
        return fill;
    };
    let mut k = first + 1;
    while k < n {
        if tracked[k] {
            k += 1;
            continue;
        }
        let start = k;
        let end = (start..n).find(|&j| tracked[j]).unwrap_or(n);
        // Through the gap: the object moves with the wrist on the frames the hand holds it.
        let mut carry = Carry {
            pose: object[start - 1],
            grip: None,
        };
        for j in start..end {
            fill.carried[j] = carrier.advance(&mut carry, j);
            object[j] = carry.pose;
        }
        let carried = fill.carried[start..end].iter().filter(|&&c| c).count();
        if end < n && carried > 0 {
            // Where the carry would have put it on the tracked frame, against where it was.
            carrier.advance(&mut carry, end);
            let predicted = carry.pose;
            let measured = object[end];
            let shift = measured.translation.vector - predicted.translation.vector;
            let turn = measured.rotation * predicted.rotation.inverse();
            fill.mismatches.push((shift.norm(), turn.angle()));
            // Spread over the carried frames: a static span stays static.
            let mut done = 0usize;
            for j in start..end {
                if fill.carried[j] {
                    done += 1;
                }
                let s = done as f64 / (carried + 1) as f64;
                let p = &mut object[j];
                // The share s of the turn about its own axis (a slerp from the identity, which
                // cannot fail on a half turn).
                *p = Isometry3::from_parts(
                    Translation3::from(p.translation.vector + shift * s),
                    UnitQuaternion::from_scaled_axis(turn.scaled_axis() * s) * p.rotation,
                );
            }
        }
        k = end;
    }
    fill
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use retarget::geometry::Transform;
    use retarget::hand::HandPoints;
    use sim::objects::ObjectKind;

    /// A hand whose five fingertips sit `reach` m below the wrist, 2 cm apart.
    fn hand_at(world_from_wrist: &Isometry3<f64>, reach: f64) -> HumanHandFrame {
        let mut fingers = HandPoints([Point3::origin(); 24]);
        for (i, tip) in HandPoint::TIPS.iter().enumerate() {
            fingers.0[*tip as usize] = Point3::new(0.02 * i as f64 - 0.04, 0.0, -reach);
        }
        HumanHandFrame {
            wrist: Transform::from_isometry(*world_from_wrist),
            fingers,
        }
    }

    /// A book lying on the table; the hand comes down onto it (frames 0–9), holds it while it
    /// lifts and turns it (10–39; the book slides `slip` m along x in the grip meanwhile), lets
    /// go in the air (the book falls onto the table) and backs away (40–49). The cameras see the
    /// book only at frames 0–4 and 45–49.
    struct Scenario {
        truth: Vec<Isometry3<f64>>,
        hand: Vec<HumanHandFrame>,
        tracked: Vec<bool>,
    }

    fn scenario(slip: f64) -> Scenario {
        let spec = ObjectSpec::of(ObjectKind::Book);
        let rest = spec.resting_at(0.4, 0.1, 0.3);
        // The wrist 4 cm above the top cover, the fingertips on it.
        let grasp = rest * Isometry3::translation(0.0, 0.0, 0.015 + 0.04);
        // Lifted and turned about the grasp point, in the world.
        let about = |m: Isometry3<f64>| {
            let at = Isometry3::from_parts(
                Translation3::from(grasp.translation.vector),
                UnitQuaternion::identity(),
            );
            at * m * at.inverse()
        };
        let lift = |u: f64| {
            about(Isometry3::from_parts(
                Translation3::new(0.1 * u, -0.05 * u, 0.2 * u),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 1.2 * u),
            ))
        };
        let slid = |u: f64| Isometry3::translation(slip * u, 0.0, 0.0);
        let mut fallen = slid(1.0) * lift(1.0) * rest;
        fallen.translation.vector.z -= spec.lowest_point(&fallen);
        let (mut truth, mut hand, mut tracked) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..50 {
            let (wrist, object) = match k {
                0..10 => (
                    Isometry3::translation(0.0, 0.0, 0.01 * (10 - k) as f64) * grasp,
                    rest,
                ),
                10..40 => {
                    let u = (k - 10) as f64 / 29.0;
                    (lift(u) * grasp, slid(u) * lift(u) * rest)
                }
                // Back off the cover, along the palm's normal.
                _ => (
                    lift(1.0) * grasp * Isometry3::translation(0.0, 0.0, 0.03 * (k - 39) as f64),
                    fallen,
                ),
            };
            truth.push(object);
            hand.push(hand_at(&wrist, 0.04));
            tracked.push(!(5..45).contains(&k));
        }
        Scenario {
            truth,
            hand,
            tracked,
        }
    }

    fn held(s: &Scenario) -> Vec<Isometry3<f64>> {
        let mut last = s.truth[0];
        s.truth
            .iter()
            .zip(&s.tracked)
            .map(|(p, &t)| {
                if t {
                    last = *p;
                }
                last
            })
            .collect()
    }

    fn worst(a: &[Isometry3<f64>], b: &[Isometry3<f64>]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x.translation.vector - y.translation.vector).norm())
            .fold(0.0, f64::max)
    }

    /// The last tracked pose held through the gap, then filled.
    fn fill(s: &Scenario) -> (Vec<Isometry3<f64>>, GapFill) {
        let mut object = held(s);
        let fill = carry_through_gaps(
            &mut object,
            &s.tracked,
            &s.hand,
            &Isometry3::identity(),
            &ObjectSpec::of(ObjectKind::Book),
        );
        (object, fill)
    }

    #[test]
    fn a_carried_object_follows_the_hand_through_the_gap() {
        let s = scenario(0.0);
        let staircase = worst(&held(&s), &s.truth);
        assert!(staircase > 0.15, "the held poses are {staircase} m off");
        let (object, fill) = fill(&s);
        let error = worst(&object, &s.truth);
        assert!(error < 1e-6, "{error}");
        // Held from when the fingertips touch (the last centimetres of the approach, which do
        // not push the book into the table) until they back away; it falls when let go.
        assert!(fill.carried[9..40].iter().all(|&c| c));
        assert!(fill.carried[5..8].iter().all(|&c| !c));
        assert!(fill.carried[40..].iter().all(|&c| !c));
        assert_eq!(fill.mismatches.len(), 1);
        assert!(fill.mismatches[0].0 < 1e-9);
    }

    #[test]
    fn a_slip_in_the_grip_is_spread_over_the_carry() {
        let s = scenario(0.02);
        let (object, fill) = fill(&s);
        let (shift, turn) = fill.mismatches[0];
        assert!(
            (shift - 0.02).abs() < 1e-9 && turn < 1e-9,
            "{shift} m, {turn} rad"
        );
        // The slip, linear over the lift, is spread linearly over the carried frames (which
        // begin two frames before it), and the fill meets the tracked pose without a jump.
        let error = worst(&object, &s.truth);
        assert!(error < 3e-3, "{error}");
        let jump = (object[45].translation.vector - object[44].translation.vector).norm();
        assert!(jump < 1e-3, "{jump}");
    }

    #[test]
    fn an_untouched_object_stays_where_it_rests() {
        let mut s = scenario(0.0);
        // The hand passes 20 cm above the book, which does not move.
        for h in &mut s.hand {
            let lifted = Isometry3::translation(0.0, 0.0, 0.2) * h.wrist.isometry();
            h.wrist = Transform::from_isometry(lifted);
        }
        let rest = s.truth[0];
        s.truth.iter_mut().for_each(|p| *p = rest);
        let (object, fill) = fill(&s);
        assert!(fill.carried.iter().all(|&c| !c));
        assert!(fill.mismatches.is_empty());
        let error = worst(&object, &s.truth);
        assert!(error < 1e-12, "{error}");
    }
}
