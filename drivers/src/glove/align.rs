//! Glove samples on a capture's timeline: each frame-set gets the hands at its own time,
//! interpolated between the two samples around it, with the age of the newest sample used.

use std::collections::VecDeque;

use nalgebra::Point3;
use retarget::geometry::Transform;
use retarget::hand::HandPoints;
use retarget::repr::HumanHandFrame;

/// A hand at a frame-set's time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignedHand {
    pub hand: HumanHandFrame,
    /// How far the frame-set's time is past the newest sample that went into it, s (0 when the
    /// time lies between two samples).
    pub age: f64,
    /// True when interpolated between two samples, false when the newest sample was held.
    pub interpolated: bool,
}

/// The recent samples of one hand, oldest first, by time on the capture's timeline (s).
#[derive(Debug, Clone)]
pub struct HandTrack {
    samples: VecDeque<(f64, HumanHandFrame)>,
    capacity: usize,
    max_age: f64,
}

fn lerp_hand(a: &HumanHandFrame, b: &HumanHandFrame, u: f64) -> HumanHandFrame {
    let wrist = Transform::from_parts(
        a.wrist.translation().lerp(&b.wrist.translation(), u),
        a.wrist.quaternion().slerp(&b.wrist.quaternion(), u),
    );
    let mut points = [Point3::origin(); 24];
    for (p, (pa, pb)) in points.iter_mut().zip(a.fingers.0.iter().zip(&b.fingers.0)) {
        *p = Point3::from(pa.coords.lerp(&pb.coords, u));
    }
    HumanHandFrame {
        wrist,
        fingers: HandPoints(points),
    }
}

impl HandTrack {
    /// Keeps `capacity` samples; a frame-set more than `max_age` seconds past the newest sample
    /// (or before the oldest) gets no hand.
    pub fn new(capacity: usize, max_age: f64) -> Self {
        Self {
            samples: VecDeque::with_capacity(capacity),
            capacity: capacity.max(2),
            max_age,
        }
    }

    /// Adds a sample; one older than the newest is ignored (UDP may reorder).
    pub fn push(&mut self, time: f64, hand: HumanHandFrame) {
        if self.samples.back().is_some_and(|(t, _)| *t >= time) {
            return;
        }
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back((time, hand));
    }

    /// The newest sample's time.
    pub fn newest(&self) -> Option<f64> {
        self.samples.back().map(|(t, _)| *t)
    }

    /// The hand at `time`.
    pub fn at(&self, time: f64) -> Option<AlignedHand> {
        let (newest_t, newest) = self.samples.back()?;
        if time >= *newest_t {
            let age = time - newest_t;
            return (age <= self.max_age).then_some(AlignedHand {
                hand: *newest,
                age,
                interpolated: false,
            });
        }
        // The first sample after `time`; the one before it brackets it.
        let after = self.samples.partition_point(|(t, _)| *t <= time);
        if after == 0 {
            return None;
        }
        let (ta, a) = &self.samples[after - 1];
        let (tb, b) = &self.samples[after];
        let u = (time - ta) / (tb - ta);
        Some(AlignedHand {
            hand: lerp_hand(a, b, u),
            age: 0.0,
            interpolated: true,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn hand(x: f64, yaw: f64) -> HumanHandFrame {
        HumanHandFrame {
            wrist: Transform::from_parts(
                Vector3::new(x, 0.0, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            ),
            fingers: HandPoints([Point3::new(x, 1.0, 0.0); 24]),
        }
    }

    #[test]
    fn a_time_between_samples_is_interpolated_and_one_past_them_held_with_its_age() {
        let mut track = HandTrack::new(8, 0.05);
        assert!(track.at(0.0).is_none());
        track.push(0.0, hand(0.0, 0.0));
        track.push(0.01, hand(1.0, 0.2));
        track.push(0.005, hand(9.0, 0.0)); // out of order: ignored
        let mid = track.at(0.0025).unwrap_or_else(|| panic!("bracketed"));
        assert!(mid.interpolated && mid.age == 0.0);
        assert!((mid.hand.wrist.translation().x - 0.25).abs() < 1e-12);
        assert!((mid.hand.wrist.quaternion().angle() - 0.05).abs() < 1e-12);
        assert!((mid.hand.fingers.0[3].x - 0.25).abs() < 1e-12);
        let held = track.at(0.04).unwrap_or_else(|| panic!("young enough"));
        assert!(!held.interpolated && (held.age - 0.03).abs() < 1e-12);
        assert_eq!(held.hand, hand(1.0, 0.2));
        assert!(track.at(0.07).is_none(), "too old");
        assert!(track.at(-0.01).is_none(), "before the first sample");
    }

    #[test]
    fn the_track_keeps_only_its_capacity() {
        let mut track = HandTrack::new(3, 1.0);
        for k in 0..10 {
            track.push(k as f64, hand(k as f64, 0.0));
        }
        assert!(track.at(6.5).is_none());
        assert!(track.at(7.5).is_some());
        assert_eq!(track.newest(), Some(9.0));
    }
}
