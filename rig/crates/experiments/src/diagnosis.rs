//! Why a replay went as it did, from what the physics engine saw while the robot moved: where
//! the hand touched the object (how far the fingertips went into it, how hard the hand pressed),
//! whether the motors were at their limits (torque saturation) and whether the object slid in
//! the grasp (slip). `rig eval` reads a [`Sample`] every 5 ms of each replay and keeps a
//! [`Diagnosis`] per episode in `episodes.json`; [`crate::failures`] tabulates them per task and
//! method with the endings sorted by kind.

use nalgebra::Isometry3;
use serde::Serialize;
use sim::{HandContact, PartKind};

/// A fingertip this far inside the object is penetrating it, m. The engine resolves a contact
/// with a few tenths of a millimetre of overlap; a fingertip centre put on the human's (whose
/// fingertip is smaller than the Allegro's 12 mm ball) starts up to a tip radius inside, and
/// the solver pushes the object away instead of the finger stopping at its surface.
pub const PENETRATION_M: f64 = 0.002;

/// A joint's torque at this share of its limit or beyond is saturated.
pub const SATURATION_SHARE: f64 = 0.98;

/// The object moving faster than this in the palm's frame while held slips, m/s.
pub const SLIP_SPEED: f64 = 0.02;

/// What the sampler read at one instant of a replay.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// s (any origin: only differences are used).
    pub t: f64,
    pub object: Isometry3<f64>,
    pub palm: Isometry3<f64>,
    /// The object's lowest point above the table top, m.
    pub clearance: f64,
    pub contacts: Vec<HandContact>,
    /// The motors' torques, N·m, CAN order.
    pub torques: [f64; 16],
}

impl Sample {
    /// Whether the hand touches the object.
    fn touched(&self) -> bool {
        !self.contacts.is_empty()
    }

    /// Held: touched and lifted more than `lift` m (NaN clearance: not lifted).
    fn held(&self, lift: f64) -> bool {
        self.touched() && self.clearance > lift
    }

    /// The total normal force of the hand on the object, N.
    fn force(&self) -> f64 {
        self.contacts.iter().map(|c| c.force).sum()
    }

    /// How many fingertips touch.
    fn tips(&self) -> usize {
        let mut tips: Vec<u32> = self
            .contacts
            .iter()
            .filter(|c| c.part == PartKind::Tip)
            .map(|c| c.collider)
            .collect();
        tips.sort_unstable();
        tips.dedup();
        tips.len()
    }

    /// The deepest fingertip, m (0 with none touching; NaN if the engine gave a NaN depth).
    fn tip_depth(&self) -> f64 {
        self.contacts
            .iter()
            .filter(|c| c.part == PartKind::Tip)
            .map(|c| c.depth)
            .fold(0.0, nan_max)
    }

    /// The joints whose torque is at [`SATURATION_SHARE`] of `limits` or beyond; a NaN torque or
    /// limit counts as saturated (a fault is never taken for headroom).
    fn saturated(&self, limits: &[f64; 16]) -> [bool; 16] {
        std::array::from_fn(|j| !below(self.torques[j].abs(), SATURATION_SHARE * limits[j]))
    }
}

/// Whether `value` is below `limit`: false where either is NaN (a fault is never headroom).
fn below(value: f64, limit: f64) -> bool {
    value < limit
}

/// Whether `value` is at most `limit`: false where either is NaN (a fault is never within it).
fn at_most(value: f64, limit: f64) -> bool {
    value <= limit
}

/// The larger of two numbers, NaN if either is.
fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// One replay's counters. Shares are of the samples named; NaN where that set is empty.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnosis {
    pub samples: usize,
    /// Share of all samples with the hand touching the object.
    pub contact_share: f64,
    /// Share of all samples with the object touched and lifted (held).
    pub held_share: f64,
    /// Mean number of fingertips touching, over the touching samples.
    pub tips_touching: f64,
    /// The deepest a fingertip went into the object, m.
    pub max_tip_depth_m: f64,
    /// Share of the touching samples with a fingertip deeper than [`PENETRATION_M`].
    pub tip_penetration_share: f64,
    /// The largest total normal force of the hand on the object, N.
    pub peak_force_n: f64,
    /// Median total normal force over the held samples, N.
    pub grip_force_n: f64,
    /// Share of the touching samples with at least one joint's torque saturated.
    pub saturation_share: f64,
    /// The joint (CAN index) saturated in the most touching samples, if any was.
    pub most_saturated_joint: Option<usize>,
    /// How far the object slid in the palm's frame between consecutive held samples, summed, m.
    pub slip_m: f64,
    /// Share of the pairs of consecutive held samples with the object moving faster than
    /// [`SLIP_SPEED`] in the palm's frame.
    pub slip_share: f64,
}

/// The joint with the largest count (the lowest of a tie), none where all are 0.
pub(crate) fn most_often(counts: &[usize; 16]) -> Option<usize> {
    (0..16)
        .filter(|&j| counts[j] > 0)
        .max_by_key(|&j| (counts[j], std::cmp::Reverse(j)))
}

/// The share `count / of`, NaN of none.
fn share(count: usize, of: usize) -> f64 {
    if of == 0 {
        f64::NAN
    } else {
        count as f64 / of as f64
    }
}

impl Diagnosis {
    /// The counters of a replay's samples (in time order), the motors' torque `limits` (N·m, CAN
    /// order) and the clearance `lift` (m) above which the object is lifted.
    pub fn of(samples: &[Sample], limits: &[f64; 16], lift: f64) -> Self {
        let touching: Vec<&Sample> = samples.iter().filter(|s| s.touched()).collect();
        let held: Vec<&Sample> = samples.iter().filter(|s| s.held(lift)).collect();
        let mut saturated_per_joint = [0usize; 16];
        let mut saturated_samples = 0;
        for s in &touching {
            let joints = s.saturated(limits);
            if joints.iter().any(|&j| j) {
                saturated_samples += 1;
            }
            for (count, &j) in saturated_per_joint.iter_mut().zip(&joints) {
                *count += usize::from(j);
            }
        }
        let most_saturated_joint = most_often(&saturated_per_joint);
        let depths: Vec<f64> = touching.iter().map(|s| s.tip_depth()).collect();
        let deep = depths
            .iter()
            .filter(|d| !at_most(**d, PENETRATION_M))
            .count();
        let mut grip: Vec<f64> = held.iter().map(|s| s.force()).collect();
        let (slip_m, slipping, pairs) = slip(samples, lift);
        Self {
            samples: samples.len(),
            contact_share: share(touching.len(), samples.len()),
            held_share: share(held.len(), samples.len()),
            tips_touching: if touching.is_empty() {
                f64::NAN
            } else {
                touching.iter().map(|s| s.tips() as f64).sum::<f64>() / touching.len() as f64
            },
            max_tip_depth_m: depths.iter().copied().fold(0.0, nan_max),
            tip_penetration_share: share(deep, touching.len()),
            peak_force_n: touching.iter().map(|s| s.force()).fold(0.0, nan_max),
            grip_force_n: median(&mut grip),
            saturation_share: share(saturated_samples, touching.len()),
            most_saturated_joint,
            slip_m,
            slip_share: share(slipping, pairs),
        }
    }
}

/// The object's slide in the palm's frame over consecutive held samples: (distance summed, m;
/// pairs faster than [`SLIP_SPEED`]; pairs).
fn slip(samples: &[Sample], lift: f64) -> (f64, usize, usize) {
    let (mut distance, mut slipping, mut pairs) = (0.0, 0, 0);
    for w in samples.windows(2) {
        let [a, b] = [&w[0], &w[1]];
        if !(a.held(lift) && b.held(lift)) {
            continue;
        }
        let dt = b.t - a.t;
        let moved = ((b.palm.inverse() * b.object).translation.vector
            - (a.palm.inverse() * a.object).translation.vector)
            .norm();
        pairs += 1;
        distance += moved;
        // A pair with no time between them (or NaN) and any motion slips.
        if !at_most(moved, SLIP_SPEED * dt) {
            slipping += 1;
        }
    }
    (distance, slipping, pairs)
}

/// The median, NaN of none (NaNs sort last and are counted).
pub(crate) fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(|a, b| a.total_cmp(b));
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    const LIFT: f64 = 0.01;

    fn tip(collider: u32, depth: f64, force: f64) -> HandContact {
        HandContact {
            part: PartKind::Tip,
            collider,
            depth,
            force,
        }
    }

    fn link(depth: f64, force: f64) -> HandContact {
        HandContact {
            part: PartKind::Link,
            collider: 100,
            depth,
            force,
        }
    }

    /// A sample at `t` with the palm at x = `palm_x` and the object `offset` m beside it.
    fn sample(
        t: f64,
        palm_x: f64,
        offset: f64,
        clearance: f64,
        contacts: Vec<HandContact>,
    ) -> Sample {
        let palm = Isometry3::from_parts(
            Translation3::new(palm_x, 0.0, 0.2),
            UnitQuaternion::identity(),
        );
        Sample {
            t,
            object: palm * Isometry3::translation(offset, 0.0, -0.05),
            palm,
            clearance,
            contacts,
            torques: [0.1; 16],
        }
    }

    fn limits() -> [f64; 16] {
        [0.5; 16]
    }

    #[test]
    fn fingertips_inside_the_object_are_counted_and_the_deepest_kept() {
        let samples = vec![
            // Not touching: out of the shares of touching samples.
            sample(0.000, 0.0, 0.0, 0.0, vec![]),
            // Two tips, 1 mm and 3 mm in, and a link 5 mm in (not a tip: not counted).
            sample(
                0.005,
                0.0,
                0.0,
                0.0,
                vec![tip(1, 0.001, 2.0), tip(2, 0.003, 1.0), link(0.005, 4.0)],
            ),
            // The same tip twice (two manifolds) counts once.
            sample(
                0.010,
                0.0,
                0.0,
                0.0,
                vec![tip(1, 0.0005, 1.0), tip(1, 0.0015, 1.0)],
            ),
            sample(0.015, 0.0, 0.0, 0.0, vec![link(0.0, 0.5)]),
        ];
        let d = Diagnosis::of(&samples, &limits(), LIFT);
        assert_eq!(d.samples, 4);
        assert_eq!(d.contact_share, 0.75);
        assert_eq!(d.held_share, 0.0);
        assert!((d.tips_touching - (2.0 + 1.0 + 0.0) / 3.0).abs() < 1e-12);
        assert_eq!(d.max_tip_depth_m, 0.003);
        assert!((d.tip_penetration_share - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(d.peak_force_n, 7.0);
        // Never held: no grip force, no slip pairs.
        assert!(d.grip_force_n.is_nan());
        assert!(d.slip_share.is_nan());
        assert_eq!(d.slip_m, 0.0);
    }

    #[test]
    fn a_nan_depth_counts_as_penetration() {
        let samples = vec![sample(0.0, 0.0, 0.0, 0.0, vec![tip(1, f64::NAN, 1.0)])];
        let d = Diagnosis::of(&samples, &limits(), LIFT);
        assert_eq!(d.tip_penetration_share, 1.0);
        assert!(d.max_tip_depth_m.is_nan());
    }

    #[test]
    fn saturated_joints_are_counted_while_touching_and_nan_is_saturated() {
        let mut a = sample(0.0, 0.0, 0.0, 0.0, vec![tip(1, 0.0, 1.0)]);
        a.torques[13] = -0.495; // 99 % of 0.5: saturated
        a.torques[2] = 0.48; // 96 %: not
        let mut b = sample(0.005, 0.0, 0.0, 0.0, vec![tip(1, 0.0, 1.0)]);
        b.torques[13] = 0.5;
        b.torques[4] = f64::NAN;
        let c = sample(0.010, 0.0, 0.0, 0.0, vec![tip(1, 0.0, 1.0)]);
        // Saturated but not touching: not in the share.
        let mut free = sample(0.015, 0.0, 0.0, 0.0, vec![]);
        free.torques = [0.5; 16];
        let d = Diagnosis::of(&[a, b, c, free], &limits(), LIFT);
        assert!((d.saturation_share - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(d.most_saturated_joint, Some(13));
        // A NaN limit is no headroom either.
        let mut nan_limit = limits();
        nan_limit[0] = f64::NAN;
        let s = sample(0.0, 0.0, 0.0, 0.0, vec![tip(1, 0.0, 1.0)]);
        let d = Diagnosis::of(&[s], &nan_limit, LIFT);
        assert_eq!(d.saturation_share, 1.0);
        assert_eq!(d.most_saturated_joint, Some(0));
    }

    #[test]
    fn an_object_sliding_in_the_held_grasp_is_slip_and_one_carried_is_not() {
        let held = || vec![tip(1, 0.0, 3.0), tip(2, 0.0, 2.0)];
        // Carried: the palm moves 1 cm per 5 ms and the object with it.
        let carried: Vec<Sample> = (0..5)
            .map(|k| sample(k as f64 * 0.005, k as f64 * 0.01, 0.0, 0.05, held()))
            .collect();
        let d = Diagnosis::of(&carried, &limits(), LIFT);
        assert_eq!(d.held_share, 1.0);
        assert!(d.slip_m < 1e-12, "{}", d.slip_m);
        assert_eq!(d.slip_share, 0.0);
        assert_eq!(d.grip_force_n, 5.0);
        // Sliding 1 mm per 5 ms (0.2 m/s) in the palm's frame for 2 of 4 pairs, the third
        // sample on the table (not held: its pairs are not counted).
        let offsets = [0.0, 0.001, 0.002, 0.002, 0.002];
        let mut sliding: Vec<Sample> = offsets
            .iter()
            .enumerate()
            .map(|(k, &o)| sample(k as f64 * 0.005, k as f64 * 0.01, o, 0.05, held()))
            .collect();
        sliding[3].clearance = 0.0;
        let d = Diagnosis::of(&sliding, &limits(), LIFT);
        assert!((d.slip_m - 0.002).abs() < 1e-12, "{}", d.slip_m);
        // Pairs (0,1), (1,2) held and sliding; (2,3), (3,4) not held.
        assert_eq!(d.slip_share, 1.0);
        assert_eq!(d.held_share, 0.8);
    }

    #[test]
    fn the_median_grip_force_is_over_held_samples_only() {
        let samples = vec![
            sample(0.0, 0.0, 0.0, 0.0, vec![tip(1, 0.0, 100.0)]),
            sample(0.005, 0.0, 0.0, 0.02, vec![tip(1, 0.0, 1.0)]),
            sample(0.010, 0.0, 0.0, 0.02, vec![tip(1, 0.0, 3.0)]),
            sample(
                0.015,
                0.0,
                0.0,
                0.02,
                vec![tip(1, 0.0, 2.0), link(0.0, 2.0)],
            ),
            sample(0.020, 0.0, 0.0, f64::NAN, vec![tip(1, 0.0, 50.0)]),
        ];
        let d = Diagnosis::of(&samples, &limits(), LIFT);
        assert_eq!(d.grip_force_n, 3.0);
        assert_eq!(d.peak_force_n, 100.0);
        assert_eq!(d.held_share, 0.6);
    }
}
