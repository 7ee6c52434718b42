//! The paper's tasks and their success criteria (§IV): pick the object up (every point of it off
//! the table), then place it (resting on the table, balanced the way the task wants). The bottle
//! must not tip over, the bowl must never tilt more than 45° (it would spill), the book must end up
//! standing.

use nalgebra::{Isometry3, Vector3};

use crate::objects::{ObjectKind, ObjectSpec};

/// The demo's final object position and the measured one must be this close for a success, m
/// (the evaluation's and the robot demonstrator's verdict, beside the paper's two subtasks).
pub const PLACE_TOLERANCE: f64 = 0.05;

/// The paper's tasks (§IV), as episodes name them.
pub fn task_description(kind: ObjectKind) -> &'static str {
    match kind {
        ObjectKind::Bottle => "bottle: pick it up and put it down elsewhere without tipping it",
        ObjectKind::Bowl => "bowl: pick it up keeping it upright and put it down elsewhere",
        ObjectKind::Book => "book: pick it up, stand it upright and put it down",
    }
}

/// Thresholds of the criteria.
#[derive(Debug, Clone, PartialEq)]
pub struct Criteria {
    /// Picked once the lowest point is this high above the table, m.
    pub lift_clearance: f64,
    /// Resting on the table: the lowest point at most this high, m.
    pub contact_height: f64,
    /// At rest: no point of the trajectory's last `rest_window` s faster than this, m/s.
    pub rest_speed: f64,
    pub rest_window: f64,
    /// Upright (bottle, bowl): the object's z axis within this of vertical, rad.
    pub upright_tolerance: f64,
    /// The bowl fails once it tilts more than this, rad.
    pub bowl_max_tilt: f64,
    /// Standing (book): its face normal within this of horizontal, rad.
    pub standing_tolerance: f64,
    /// The object left the table (off its edge or through it) once its lowest point is this far
    /// below the table top, m.
    pub below_table: f64,
}

impl Default for Criteria {
    fn default() -> Self {
        Self {
            lift_clearance: 0.01,
            contact_height: 0.005,
            rest_speed: 0.02,
            rest_window: 0.3,
            upright_tolerance: 15f64.to_radians(),
            bowl_max_tilt: 45f64.to_radians(),
            standing_tolerance: 20f64.to_radians(),
            below_table: 0.02,
        }
    }
}

/// How an episode went.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskOutcome {
    pub picked: bool,
    pub placed: bool,
    pub success: bool,
    /// Why it failed, if it did.
    pub failure: Option<String>,
    /// Largest tilt of the object's z axis from vertical over the episode, rad.
    pub max_tilt: f64,
    /// Highest lift of the lowest point, m.
    pub max_clearance: f64,
}

impl TaskOutcome {
    /// Completed subtasks (pick, place).
    pub fn subtasks(&self) -> u32 {
        u32::from(self.picked) + u32::from(self.placed)
    }
}

/// Tilt of the object's z axis from the world's, rad.
pub fn tilt(pose: &Isometry3<f64>) -> f64 {
    let up = pose.rotation * Vector3::z();
    up.z.clamp(-1.0, 1.0).acos()
}

/// Judges an object trajectory (time s, T_world_object), in time order.
pub fn evaluate(
    spec: &ObjectSpec,
    trajectory: &[(f64, Isometry3<f64>)],
    criteria: &Criteria,
) -> TaskOutcome {
    let mut outcome = TaskOutcome {
        picked: false,
        placed: false,
        success: false,
        failure: None,
        max_tilt: 0.0,
        max_clearance: f64::NEG_INFINITY,
    };
    let Some(&(end, last)) = trajectory.last() else {
        outcome.failure = Some("no trajectory".into());
        return outcome;
    };
    let mut picked_at = None;
    let mut left_at = None;
    let mut lowest = f64::INFINITY;
    for (t, pose) in trajectory {
        let clearance = spec.lowest_point(pose);
        outcome.max_clearance = outcome.max_clearance.max(clearance);
        outcome.max_tilt = outcome.max_tilt.max(tilt(pose));
        lowest = lowest.min(clearance);
        if picked_at.is_none() && clearance > criteria.lift_clearance {
            picked_at = Some(*t);
        }
        if left_at.is_none() && clearance < -criteria.below_table {
            left_at = Some(*t);
        }
    }
    outcome.picked = picked_at.is_some();
    if let Some(t) = left_at {
        outcome.failure = Some(format!(
            "the {} left the table at {t:.2} s (off its edge or through it): its lowest point went {:.0} mm below the table top",
            spec.name(),
            -lowest * 1e3
        ));
    } else if spec.kind == ObjectKind::Bowl && outcome.max_tilt > criteria.bowl_max_tilt {
        outcome.failure = Some(format!(
            "the bowl tilted {:.0}° (more than {:.0}°)",
            outcome.max_tilt.to_degrees(),
            criteria.bowl_max_tilt.to_degrees()
        ));
    }

    let window: Vec<_> = trajectory
        .iter()
        .filter(|(t, _)| *t >= end - criteria.rest_window)
        .collect();
    let fastest = window
        .windows(2)
        .map(|w| {
            let dt = (w[1].0 - w[0].0).max(1e-9);
            (w[1].1.translation.vector - w[0].1.translation.vector).norm() / dt
        })
        .fold(0.0, f64::max);
    let resting = (-criteria.below_table..=criteria.contact_height)
        .contains(&spec.lowest_point(&last))
        && fastest <= criteria.rest_speed
        && window.len() >= 2;
    let final_tilt = tilt(&last);
    let balanced = match spec.kind {
        ObjectKind::Bottle | ObjectKind::Bowl => final_tilt <= criteria.upright_tolerance,
        ObjectKind::Book => {
            (final_tilt - std::f64::consts::FRAC_PI_2).abs() <= criteria.standing_tolerance
        }
    };
    outcome.placed = outcome.picked && resting && balanced;
    if outcome.failure.is_none() {
        outcome.failure = if !outcome.picked {
            Some(format!(
                "never lifted: the lowest point rose {:.1} mm (needs {:.0} mm)",
                outcome.max_clearance.max(0.0) * 1e3,
                criteria.lift_clearance * 1e3
            ))
        } else if !resting {
            Some(format!(
                "not put down at rest: lowest point {:.1} mm above the table, {:.3} m/s, tilted {:.0}°{}",
                spec.lowest_point(&last) * 1e3,
                fastest,
                final_tilt.to_degrees(),
                if balanced { "" } else { ", not balanced" }
            ))
        } else if !balanced {
            Some(match spec.kind {
                ObjectKind::Bottle => {
                    format!("the bottle tipped over ({:.0}°)", final_tilt.to_degrees())
                }
                ObjectKind::Bowl => format!(
                    "the bowl was put down tilted ({:.0}°)",
                    final_tilt.to_degrees()
                ),
                ObjectKind::Book => format!(
                    "the book is not standing (its face is {:.0}° from vertical)",
                    (final_tilt - std::f64::consts::FRAC_PI_2)
                        .abs()
                        .to_degrees()
                ),
            })
        } else {
            None
        };
    }
    outcome.success = outcome.failure.is_none();
    outcome
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion};

    use super::*;

    fn lifted(spec: &ObjectSpec, end: Isometry3<f64>) -> Vec<(f64, Isometry3<f64>)> {
        let start = spec.resting_at(0.0, 0.0, 0.0);
        let mut up = start;
        up.translation.vector.z += 0.1;
        let mut trajectory: Vec<_> = (0..10).map(|i| (i as f64 * 0.1, start)).collect();
        trajectory.extend((10..20).map(|i| (i as f64 * 0.1, up)));
        trajectory.extend((20..30).map(|i| (i as f64 * 0.1, end)));
        trajectory
    }

    #[test]
    fn a_bottle_lifted_and_put_down_upright_succeeds() {
        let bottle = ObjectSpec::bottle();
        let end = bottle.resting_at(0.2, 0.0, 0.5);
        let outcome = evaluate(&bottle, &lifted(&bottle, end), &Criteria::default());
        assert!(outcome.success, "{outcome:?}");
        assert_eq!(outcome.subtasks(), 2);
    }

    #[test]
    fn failures_say_what_went_wrong() {
        let criteria = Criteria::default();
        let bottle = ObjectSpec::bottle();
        let never = vec![(0.0, bottle.resting_at(0.0, 0.0, 0.0)); 5];
        let outcome = evaluate(&bottle, &never, &criteria);
        assert_eq!(outcome.subtasks(), 0);
        assert!(
            outcome
                .failure
                .as_deref()
                .is_some_and(|f| f.contains("never lifted"))
        );

        // Lying on its side: picked, not placed.
        let lying = Isometry3::from_parts(
            Translation3::new(0.2, 0.0, 0.06),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
        );
        let outcome = evaluate(&bottle, &lifted(&bottle, lying), &criteria);
        assert!(outcome.picked && !outcome.placed, "{outcome:?}");
        assert!(
            outcome
                .failure
                .as_deref()
                .is_some_and(|f| f.contains("tipped"))
        );

        // A bowl that tilted 60° on the way spilled, even though it ended upright.
        let bowl = ObjectSpec::bowl();
        let mut trajectory = lifted(&bowl, bowl.resting_at(0.2, 0.0, 0.0));
        trajectory[15].1.rotation =
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 60f64.to_radians());
        let outcome = evaluate(&bowl, &trajectory, &criteria);
        assert!(!outcome.success);
        assert!(
            outcome
                .failure
                .as_deref()
                .is_some_and(|f| f.contains("tilted 60°"))
        );

        // A book must end standing on an edge.
        let book = ObjectSpec::book();
        let flat = evaluate(
            &book,
            &lifted(&book, book.resting_at(0.1, 0.0, 0.0)),
            &criteria,
        );
        assert!(flat.picked && !flat.placed);
        let standing = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.085),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
        );
        let stood = evaluate(&book, &lifted(&book, standing), &criteria);
        assert!(stood.success, "{stood:?}");

        // Pushed off the edge: upright and still on the floor below, but not placed.
        let mut fallen = bottle.resting_at(0.9, 0.0, 0.0);
        fallen.translation.vector.z -= 0.75;
        let outcome = evaluate(&bottle, &lifted(&bottle, fallen), &criteria);
        assert!(outcome.picked && !outcome.placed && !outcome.success);
        let failure = outcome.failure.unwrap_or_default();
        assert!(
            failure.contains("the bottle left the table at 2.00 s")
                && failure.contains("750 mm below"),
            "{failure}"
        );
    }
}
