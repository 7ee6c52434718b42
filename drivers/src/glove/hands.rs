//! From MVN segment poses to the rig's hand samples: the wrist pose relative to the pelvis and
//! the 24 finger points in the wrist frame, in ParaHome order, for each hand.
//!
//! Points are segment origins (CMC = metacarpal, MCP = proximal, PIP = middle, DIP = distal,
//! thumb IP = first distal); fingertips are not streamed, so they come from the scale
//! information's tip points (offsets in the T-pose, where every segment orientation is identity)
//! or, without them, from a tip length along the distal bone's T-pose direction.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use retarget::geometry::Transform;
use retarget::hand::{FingerSegment, HandPoint, HandPoints};
use retarget::repr::HumanHandFrame;
use retarget::robots::HandSide;

use crate::glove::codec::{FINGER_SEGMENTS_PER_HAND, PoseSample, ScaleInfo, segment};

/// How the stream's positions are to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PositionUnits {
    /// Decided on the first sample from the pelvis height (MVN sends metres although the spec
    /// says centimetres).
    Auto,
    Metres,
    Centimetres,
}

/// What a sample could not give.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    #[error(
        "the pelvis is {height} (stream units) above the floor: neither metres nor centimetres of a \
         person standing or sitting; set the glove stream's units"
    )]
    ImplausibleUnits { height: f64 },
    #[error("segment {id} is missing from the sample")]
    MissingSegment { id: i32 },
    #[error("segment {id} has a zero or non-finite quaternion")]
    BadQuaternion { id: i32 },
    #[error("segment {id} has a non-finite position {position:?}")]
    BadPosition { id: i32, position: [f32; 3] },
    #[error("the sample's datagrams did not join into a whole sample")]
    Incomplete,
}

/// The two hands of one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandsSample {
    pub right: Option<HumanHandFrame>,
    pub left: Option<HumanHandFrame>,
}

/// Thumb, index, middle, ring, little: distal segment and the segment before it.
const DISTAL: [(FingerSegment, FingerSegment); 5] = [
    (FingerSegment::FirstDistal, FingerSegment::FirstProximal),
    (FingerSegment::SecondDistal, FingerSegment::SecondMiddle),
    (FingerSegment::ThirdDistal, FingerSegment::ThirdMiddle),
    (FingerSegment::FourthDistal, FingerSegment::FourthMiddle),
    (FingerSegment::FifthDistal, FingerSegment::FifthMiddle),
];

const TIP_POINTS: [HandPoint; 5] = HandPoint::TIPS;

/// Segment origins that give points, in ParaHome order (tips aside).
const ORIGINS: [(HandPoint, FingerSegment); 19] = [
    (HandPoint::FirstCmc, FingerSegment::FirstMetacarpal),
    (HandPoint::SecondCmc, FingerSegment::SecondMetacarpal),
    (HandPoint::ThirdCmc, FingerSegment::ThirdMetacarpal),
    (HandPoint::FourthCmc, FingerSegment::FourthMetacarpal),
    (HandPoint::FifthCmc, FingerSegment::FifthMetacarpal),
    (HandPoint::FifthMcp, FingerSegment::FifthProximal),
    (HandPoint::FifthPip, FingerSegment::FifthMiddle),
    (HandPoint::FifthDip, FingerSegment::FifthDistal),
    (HandPoint::FourthMcp, FingerSegment::FourthProximal),
    (HandPoint::FourthPip, FingerSegment::FourthMiddle),
    (HandPoint::FourthDip, FingerSegment::FourthDistal),
    (HandPoint::ThirdMcp, FingerSegment::ThirdProximal),
    (HandPoint::ThirdPip, FingerSegment::ThirdMiddle),
    (HandPoint::ThirdDip, FingerSegment::ThirdDistal),
    (HandPoint::SecondMcp, FingerSegment::SecondProximal),
    (HandPoint::SecondPip, FingerSegment::SecondMiddle),
    (HandPoint::SecondDip, FingerSegment::SecondDistal),
    (HandPoint::FirstMcp, FingerSegment::FirstProximal),
    (HandPoint::FirstIp, FingerSegment::FirstDistal),
];

/// The MVN segment id of a finger segment: carpus index 23 + props (left) or 43 + props (right),
/// id = index + 1.
pub fn finger_segment_id(side: HandSide, props: u8, segment: FingerSegment) -> i32 {
    let carpus_index = match side {
        HandSide::Left => 23,
        HandSide::Right => 43,
    } + i32::from(props);
    carpus_index + 1 + segment as i32
}

/// Turns pose samples into hand samples.
#[derive(Debug, Clone)]
pub struct HandExtractor {
    scale: Option<f64>,
    /// Tip offsets from the scale information, T-pose axes, stream units: [side][finger].
    tip_offsets: [[Option<Vector3<f64>>; 5]; 2],
    /// Fallback tip lengths (m), thumb … little.
    pub tip_lengths: [f64; 5],
}

fn side_index(side: HandSide) -> usize {
    match side {
        HandSide::Right => 0,
        HandSide::Left => 1,
    }
}

impl HandExtractor {
    pub fn new(units: PositionUnits) -> Self {
        Self {
            scale: match units {
                PositionUnits::Auto => None,
                PositionUnits::Metres => Some(1.0),
                PositionUnits::Centimetres => Some(0.01),
            },
            tip_offsets: [[None; 5]; 2],
            tip_lengths: [0.028, 0.020, 0.021, 0.021, 0.019],
        }
    }

    /// The metres per stream unit, once known.
    pub fn metres_per_unit(&self) -> Option<f64> {
        self.scale
    }

    /// Takes the fingertip points ("…Tip" on a distal segment) of scale information.
    pub fn apply_scale_info(&mut self, info: &ScaleInfo, props: u8) {
        for point in &info.points {
            // A non-finite offset would put every fingertip at NaN: the fallback tip is kept.
            if !point.name.contains("Tip") || !point.offset.iter().all(|v| v.is_finite()) {
                continue;
            }
            for side in [HandSide::Right, HandSide::Left] {
                for (finger, (distal, _)) in DISTAL.iter().enumerate() {
                    if i32::from(point.segment_id) == finger_segment_id(side, props, *distal) {
                        let [x, y, z] = point.offset.map(f64::from);
                        self.tip_offsets[side_index(side)][finger] = Some(Vector3::new(x, y, z));
                    }
                }
            }
        }
    }

    /// True once scale information has given fingertip points.
    pub fn has_tip_points(&self) -> bool {
        self.tip_offsets.iter().flatten().any(Option::is_some)
    }

    fn scale_for(&mut self, pelvis_height: f64) -> Result<f64, SampleError> {
        let plausible = |metres: f64| (0.3..=1.6).contains(&metres);
        let scale = match self.scale {
            Some(s) => s,
            None if plausible(pelvis_height) => 1.0,
            None if plausible(pelvis_height * 0.01) => 0.01,
            None => {
                return Err(SampleError::ImplausibleUnits {
                    height: pelvis_height,
                });
            }
        };
        if !plausible(pelvis_height * scale) {
            return Err(SampleError::ImplausibleUnits {
                height: pelvis_height,
            });
        }
        self.scale = Some(scale);
        Ok(scale)
    }

    /// Both hands of a sample (a hand without finger segments is `None`).
    pub fn extract(&mut self, sample: &PoseSample) -> Result<HandsSample, SampleError> {
        let find = |id: i32| {
            sample
                .items
                .iter()
                .find(|s| s.segment_id == id)
                .ok_or(SampleError::MissingSegment { id })
        };
        // Nothing non-finite reaches a hand frame (and the arm that follows it): one such
        // segment refuses the whole sample.
        for item in &sample.items {
            if !item.position.iter().all(|v| v.is_finite()) {
                return Err(SampleError::BadPosition {
                    id: item.segment_id,
                    position: item.position,
                });
            }
            if !item.quaternion.iter().all(|v| v.is_finite()) {
                return Err(SampleError::BadQuaternion {
                    id: item.segment_id,
                });
            }
        }
        let pelvis_item = find(segment::PELVIS)?;
        let scale = self.scale_for(pelvis_item.position[2] as f64)?;
        let pose_of = |id: i32| -> Result<Isometry3<f64>, SampleError> {
            let item = find(id)?;
            let [w, x, y, z] = item.quaternion.map(f64::from);
            let q = Quaternion::new(w, x, y, z);
            let n = q.norm();
            if !(n.is_finite() && n > 1e-6) {
                return Err(SampleError::BadQuaternion { id });
            }
            let [px, py, pz] = item.position.map(|v| v as f64 * scale);
            Ok(Isometry3::from_parts(
                Translation3::new(px, py, pz),
                UnitQuaternion::from_quaternion(q),
            ))
        };
        let pelvis = pose_of(segment::PELVIS)?;
        let fingers = sample.header.finger_segments as usize >= 2 * FINGER_SEGMENTS_PER_HAND;
        let props = sample.header.props;
        let mut out = HandsSample {
            right: None,
            left: None,
        };
        for side in [HandSide::Right, HandSide::Left] {
            if !fingers {
                continue;
            }
            let hand_id = match side {
                HandSide::Right => segment::RIGHT_HAND,
                HandSide::Left => segment::LEFT_HAND,
            };
            let hand = pose_of(hand_id)?;
            let segments: Vec<Isometry3<f64>> = (0..FINGER_SEGMENTS_PER_HAND)
                .map(|i| pose_of(finger_segment_id(side, props, finger_segment(i))))
                .collect::<Result<_, _>>()?;
            let to_wrist = |p: &Point3<f64>| hand.inverse_transform_point(p);
            let mut points = HandPoints::default();
            for (point, seg) in ORIGINS {
                let origin = Point3::from(segments[seg as usize].translation.vector);
                points.0[point as usize] = to_wrist(&origin);
            }
            for (finger, (distal, previous)) in DISTAL.iter().enumerate() {
                let d = &segments[*distal as usize];
                let offset = match self.tip_offsets[side_index(side)][finger] {
                    Some(offset) => offset * scale,
                    None => {
                        // The distal bone's T-pose direction: where this joint sits in the
                        // previous segment's frame (the finger is straight in the T-pose).
                        let p = &segments[*previous as usize];
                        let local = p.inverse_transform_vector(
                            &(d.translation.vector - p.translation.vector),
                        );
                        local.try_normalize(1e-9).unwrap_or_else(Vector3::z)
                            * self.tip_lengths[finger]
                    }
                };
                let tip = Point3::from(d.translation.vector + d.rotation * offset);
                points.0[TIP_POINTS[finger] as usize] = to_wrist(&tip);
            }
            let frame = HumanHandFrame {
                wrist: Transform::from_isometry(pelvis.inverse() * hand),
                fingers: points,
            };
            match side {
                HandSide::Right => out.right = Some(frame),
                HandSide::Left => out.left = Some(frame),
            }
        }
        Ok(out)
    }
}

fn finger_segment(i: usize) -> FingerSegment {
    FingerSegment::ALL[i % 20]
}
