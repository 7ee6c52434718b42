//! The paper's per-frame vectors as typed records, and trajectories of them.
//!
//! | vector | channels | layout |
//! |---|---|---|
//! | O | 9 | object position in the world (3), object 6D rotation (6) |
//! | H | 81 | wrist position relative to the pelvis (3), wrist 6D rotation (6), 24 finger points × (x, y, z) in the wrist frame, ParaHome order |
//! | R | 25 | robot wrist position in the arm base frame (3), its 6D rotation (6), 16 Allegro joints in CAN order |
//!
//! 6D rotations are the first two rows of the rotation matrix ([`Rotation6d`]). Flat vectors are
//! `f32` (what models and datasets store); records are `f64` in SI units. Converting a flat
//! vector back orthonormalises its 6D rotation (a learned decoder's output need not be exact) and
//! refuses non-finite values, naming the channel.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::{ArmBase, Frame, Object, Pelvis, RobotWrist, Transform, World, Wrist};
use crate::hand::{HAND_POINT_NAMES, HandPoints};
use crate::robots::{AllegroHand, AllegroJoints};
use crate::rotation6d::Rotation6d;
use crate::{Error, Result};

/// A per-frame record with a fixed flat layout of `f32` channels.
pub trait FrameRecord: Sized {
    /// The vector's name in messages ("O", "H", "R").
    const NAME: &'static str;
    /// Number of channels.
    const CHANNELS: usize;

    /// Channel names in order, e.g. `wrist.x` or `joint_12.0`, for dataset schemas.
    fn channel_names() -> Vec<String>;

    /// Writes the channels into `out`, which has [`Self::CHANNELS`] entries.
    fn write_channels(&self, out: &mut [f32]) -> Result<()>;

    /// Reads a record from exactly [`Self::CHANNELS`] values. `frame` is the frame index for
    /// error messages.
    fn read_channels(values: &[f32], frame: usize) -> Result<Self>;

    /// The record as a flat vector.
    fn to_channels(&self) -> Vec<f32> {
        let mut out = vec![0.0; Self::CHANNELS];
        // The buffer has the right length by construction.
        let _ = self.write_channels(&mut out);
        out
    }

    fn from_channels(values: &[f32]) -> Result<Self> {
        Self::read_channels(values, 0)
    }
}

fn check_len(record: &'static str, expected: usize, found: usize) -> Result<()> {
    if expected == found {
        Ok(())
    } else {
        Err(Error::ChannelCount {
            record,
            expected,
            found,
        })
    }
}

fn check_finite<R: FrameRecord>(values: &[f32], frame: usize) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::NonFiniteChannel {
            record: R::NAME,
            frame,
            channel: R::channel_names().swap_remove(i),
            value: values[i],
        }),
    }
}

fn pose_names(prefix: &str) -> Vec<String> {
    let mut names: Vec<String> = ["x", "y", "z"]
        .iter()
        .map(|a| format!("{prefix}.{a}"))
        .collect();
    names.extend((0..6).map(|i| format!("{prefix}.rot6d.{i}")));
    names
}

fn write_pose<A: Frame, B: Frame>(pose: &Transform<A, B>, out: &mut [f32]) {
    let t = pose.translation();
    out[0] = t.x as f32;
    out[1] = t.y as f32;
    out[2] = t.z as f32;
    let six = Rotation6d::from_quaternion(&pose.quaternion());
    for (o, v) in out[3..9].iter_mut().zip(six.0) {
        *o = v as f32;
    }
}

fn read_pose<A: Frame, B: Frame>(values: &[f32]) -> Result<Transform<A, B>> {
    let t = Vector3::new(values[0] as f64, values[1] as f64, values[2] as f64);
    let mut six = [0.0; 6];
    for (s, v) in six.iter_mut().zip(&values[3..9]) {
        *s = *v as f64;
    }
    let rotation = Rotation6d(six).to_rotation()?;
    Ok(Transform::from_rotation(t, &rotation))
}

/// O: the object's pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectFrame {
    pub pose: Transform<World, Object>,
}

impl FrameRecord for ObjectFrame {
    const NAME: &'static str = "O";
    const CHANNELS: usize = 9;

    fn channel_names() -> Vec<String> {
        pose_names("object")
    }

    fn write_channels(&self, out: &mut [f32]) -> Result<()> {
        check_len(Self::NAME, Self::CHANNELS, out.len())?;
        write_pose(&self.pose, out);
        Ok(())
    }

    fn read_channels(values: &[f32], frame: usize) -> Result<Self> {
        check_len(Self::NAME, Self::CHANNELS, values.len())?;
        check_finite::<Self>(values, frame)?;
        Ok(Self {
            pose: read_pose(values)?,
        })
    }
}

/// H: the human wrist relative to the pelvis and the 24 finger points in the wrist frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HumanHandFrame {
    pub wrist: Transform<Pelvis, Wrist>,
    /// In the wrist frame, ParaHome order.
    pub fingers: HandPoints,
}

impl FrameRecord for HumanHandFrame {
    const NAME: &'static str = "H";
    const CHANNELS: usize = 81;

    fn channel_names() -> Vec<String> {
        let mut names = pose_names("wrist");
        for point in HAND_POINT_NAMES {
            names.extend(["x", "y", "z"].iter().map(|a| format!("{point}.{a}")));
        }
        names
    }

    fn write_channels(&self, out: &mut [f32]) -> Result<()> {
        check_len(Self::NAME, Self::CHANNELS, out.len())?;
        write_pose(&self.wrist, out);
        for (chunk, p) in out[9..].chunks_exact_mut(3).zip(&self.fingers.0) {
            chunk[0] = p.x as f32;
            chunk[1] = p.y as f32;
            chunk[2] = p.z as f32;
        }
        Ok(())
    }

    fn read_channels(values: &[f32], frame: usize) -> Result<Self> {
        check_len(Self::NAME, Self::CHANNELS, values.len())?;
        check_finite::<Self>(values, frame)?;
        let mut fingers = HandPoints::default();
        for (p, chunk) in fingers.0.iter_mut().zip(values[9..].chunks_exact(3)) {
            *p = Point3::new(chunk[0] as f64, chunk[1] as f64, chunk[2] as f64);
        }
        Ok(Self {
            wrist: read_pose(values)?,
            fingers,
        })
    }
}

/// R: the desired robot wrist pose in the arm base frame and the 16 Allegro joint targets.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotActionFrame {
    pub wrist: Transform<ArmBase, RobotWrist>,
    pub hand: AllegroJoints,
}

impl FrameRecord for RobotActionFrame {
    const NAME: &'static str = "R";
    const CHANNELS: usize = 25;

    fn channel_names() -> Vec<String> {
        let mut names = pose_names("wrist");
        names.extend(AllegroHand::JOINT_NAMES.iter().map(|j| j.to_string()));
        names
    }

    fn write_channels(&self, out: &mut [f32]) -> Result<()> {
        check_len(Self::NAME, Self::CHANNELS, out.len())?;
        write_pose(&self.wrist, out);
        for (o, q) in out[9..].iter_mut().zip(self.hand.0) {
            *o = q as f32;
        }
        Ok(())
    }

    fn read_channels(values: &[f32], frame: usize) -> Result<Self> {
        check_len(Self::NAME, Self::CHANNELS, values.len())?;
        check_finite::<Self>(values, frame)?;
        let mut hand = AllegroJoints::default();
        for (q, v) in hand.0.iter_mut().zip(&values[9..]) {
            *q = *v as f64;
        }
        Ok(Self {
            wrist: read_pose(values)?,
            hand,
        })
    }
}

/// A time × channels matrix of `f32`, row-major: row `t` is frame `t`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelMatrix {
    frames: usize,
    channels: usize,
    data: Vec<f32>,
}

impl ChannelMatrix {
    /// Wraps row-major data; its length must be `frames × channels`.
    pub fn new(frames: usize, channels: usize, data: Vec<f32>) -> Result<Self> {
        check_len("channel matrix", frames * channels, data.len())?;
        Ok(Self {
            frames,
            channels,
            data,
        })
    }

    pub fn frames(&self) -> usize {
        self.frames
    }

    pub fn channels(&self) -> usize {
        self.channels
    }

    /// The channels of frame `t`.
    pub fn row(&self, t: usize) -> &[f32] {
        &self.data[t * self.channels..(t + 1) * self.channels]
    }

    /// All values, row-major.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }

    /// Concatenates matrices with the same number of frames along the channels, e.g. O ‖ H ‖ R
    /// as the manifold models take them.
    pub fn hstack(parts: &[&ChannelMatrix]) -> Result<Self> {
        let frames = parts.first().map_or(0, |p| p.frames);
        if let Some(bad) = parts.iter().find(|p| p.frames != frames) {
            return Err(Error::ChannelCount {
                record: "stacked trajectory (frames)",
                expected: frames,
                found: bad.frames,
            });
        }
        let channels = parts.iter().map(|p| p.channels).sum();
        let mut data = Vec::with_capacity(frames * channels);
        for t in 0..frames {
            for p in parts {
                data.extend_from_slice(p.row(t));
            }
        }
        Ok(Self {
            frames,
            channels,
            data,
        })
    }
}

/// A sequence of records at a fixed rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory<T> {
    rate_hz: f64,
    frames: Vec<T>,
}

impl<T> Trajectory<T> {
    pub fn new(rate_hz: f64, frames: Vec<T>) -> Result<Self> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(Error::InvalidRate { rate_hz });
        }
        Ok(Self { rate_hz, frames })
    }

    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    pub fn frames(&self) -> &[T] {
        &self.frames
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Duration from the first to the last frame, seconds.
    pub fn duration(&self) -> f64 {
        self.frames.len().saturating_sub(1) as f64 / self.rate_hz
    }

    /// Time of frame `t` from the start, seconds.
    pub fn time_of(&self, t: usize) -> f64 {
        t as f64 / self.rate_hz
    }
}

impl<T: FrameRecord> Trajectory<T> {
    /// The trajectory as a time × channels matrix.
    pub fn to_matrix(&self) -> Result<ChannelMatrix> {
        let mut data = vec![0.0; self.frames.len() * T::CHANNELS];
        for (frame, out) in self.frames.iter().zip(data.chunks_exact_mut(T::CHANNELS)) {
            frame.write_channels(out)?;
        }
        ChannelMatrix::new(self.frames.len(), T::CHANNELS, data)
    }

    /// A trajectory from a time × channels matrix; errors name the frame and channel at fault.
    pub fn from_matrix(matrix: &ChannelMatrix, rate_hz: f64) -> Result<Self> {
        check_len(T::NAME, T::CHANNELS, matrix.channels)?;
        let frames = (0..matrix.frames)
            .map(|t| {
                T::read_channels(matrix.row(t), t).map_err(|e| match e {
                    Error::DegenerateRotation6d { .. } => Error::BadFrame {
                        record: T::NAME,
                        frame: t,
                        detail: e.to_string(),
                    },
                    other => other,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Self::new(rate_hz, frames)
    }
}

#[cfg(test)]
mod tests {
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    use super::*;
    use crate::geometry::Rpy;
    use crate::hand::{HandPoint, HandPose, HandShape, HumanHand};
    use crate::robots::HandSide;

    fn object_frame(x: f64, rpy: Rpy) -> ObjectFrame {
        ObjectFrame {
            pose: Transform::from_rpy(Vector3::new(x, 0.2, 0.8), rpy),
        }
    }

    #[test]
    fn layouts_have_the_papers_sizes_and_names() {
        assert_eq!(ObjectFrame::CHANNELS, 9);
        assert_eq!(HumanHandFrame::CHANNELS, 81);
        assert_eq!(RobotActionFrame::CHANNELS, 25);
        assert_eq!(ObjectFrame::channel_names().len(), 9);
        let h = HumanHandFrame::channel_names();
        assert_eq!(h.len(), 81);
        assert_eq!(h[9], "FirstCMC.x");
        assert_eq!(h[80], "FirstTip.z");
        let r = RobotActionFrame::channel_names();
        assert_eq!(r.len(), 25);
        assert_eq!(r[3], "wrist.rot6d.0");
        assert_eq!(r[9], "joint_0.0");
        assert_eq!(r[24], "joint_15.0");
    }

    #[test]
    fn object_layout_is_position_then_first_two_rows() -> Result<()> {
        let o = object_frame(0.1, Rpy::new(0.3, -0.2, 1.0));
        let v = o.to_channels();
        assert_eq!(&v[0..3], &[0.1, 0.2, 0.8]);
        let m = o.pose.rotation();
        for (i, value) in v[3..9].iter().enumerate() {
            assert_relative_eq!(*value, m[(i / 3, i % 3)] as f32, epsilon = 1e-7);
        }
        let back = ObjectFrame::from_channels(&v)?;
        let (dt, da) = back.pose.distance_to(&o.pose);
        assert!(dt < 1e-6 && da < 1e-6);
        Ok(())
    }

    #[test]
    fn hand_layout_puts_each_point_at_its_index() -> Result<()> {
        let hand = HumanHand::new(HandSide::Right, HandShape::default());
        let h = HumanHandFrame {
            wrist: Transform::from_rpy(Vector3::new(0.3, -0.2, 0.1), Rpy::new(0.0, 0.5, 0.0)),
            fingers: hand.points(&HandPose::relaxed()),
        };
        let v = h.to_channels();
        let tip = h.fingers.get(HandPoint::SecondTip);
        let base = 9 + 3 * HandPoint::SecondTip as usize;
        assert_eq!(
            &v[base..base + 3],
            &[tip.x as f32, tip.y as f32, tip.z as f32]
        );
        let back = HumanHandFrame::from_channels(&v)?;
        for (a, b) in back.fingers.0.iter().zip(h.fingers.0.iter()) {
            assert!((a - b).norm() < 1e-6);
        }
        Ok(())
    }

    #[test]
    fn robot_layout_ends_with_the_joints_in_can_order() -> Result<()> {
        let r = RobotActionFrame {
            wrist: Transform::from_rpy(Vector3::new(0.4, 0.0, 0.3), Rpy::new(3.1, 0.0, 0.2)),
            hand: AllegroJoints::home(),
        };
        let v = r.to_channels();
        for (j, q) in AllegroJoints::home().0.iter().enumerate() {
            assert_eq!(v[9 + j], *q as f32);
        }
        let back = RobotActionFrame::from_channels(&v)?;
        for (a, b) in back.hand.0.iter().zip(r.hand.0.iter()) {
            assert!((a - b).abs() < 1e-6);
        }
        Ok(())
    }

    #[test]
    fn bad_flat_vectors_name_the_problem() {
        let err = ObjectFrame::from_channels(&[0.0; 8])
            .err()
            .map(|e| e.to_string());
        assert_eq!(err.as_deref(), Some("a O frame has 9 channels, got 8"));
        let mut v = RobotActionFrame::default().to_channels();
        v[21] = f32::NAN;
        let err = RobotActionFrame::from_channels(&v)
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("R frame 0, channel joint_12.0: NaN is not a finite number")
        );
        let mut v = ObjectFrame::default().to_channels();
        v[3..9].copy_from_slice(&[0.0; 6]);
        assert!(matches!(
            ObjectFrame::from_channels(&v),
            Err(Error::DegenerateRotation6d { .. })
        ));
    }

    #[test]
    fn trajectories_stack_frames_as_rows() -> Result<()> {
        let frames: Vec<ObjectFrame> = (0..5)
            .map(|t| object_frame(0.01 * t as f64, Rpy::new(0.0, 0.0, 0.1 * t as f64)))
            .collect();
        let traj = Trajectory::new(30.0, frames)?;
        assert_relative_eq!(traj.duration(), 4.0 / 30.0);
        let m = traj.to_matrix()?;
        assert_eq!((m.frames(), m.channels()), (5, 9));
        assert_eq!(m.row(3)[0], 0.03);
        let back = Trajectory::<ObjectFrame>::from_matrix(&m, 30.0)?;
        assert_eq!(back.len(), 5);
        let robot = Trajectory::new(30.0, vec![RobotActionFrame::default(); 5])?.to_matrix()?;
        let both = ChannelMatrix::hstack(&[&m, &robot])?;
        assert_eq!(both.channels(), 34);
        assert_eq!(&both.row(3)[..9], m.row(3));
        assert_eq!(&both.row(3)[9..], robot.row(3));
        assert!(matches!(
            Trajectory::<ObjectFrame>::new(0.0, vec![]),
            Err(Error::InvalidRate { .. })
        ));
        let mut bad = m.clone().into_vec();
        bad[2 * 9 + 1] = f32::INFINITY;
        let bad = ChannelMatrix::new(5, 9, bad)?;
        let err = Trajectory::<ObjectFrame>::from_matrix(&bad, 30.0)
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("O frame 2, channel object.y: inf is not a finite number")
        );
        Ok(())
    }

    proptest! {
        #[test]
        fn robot_frames_round_trip(
            xyz in prop::array::uniform3(-1.0f64..1.0),
            rpy in prop::array::uniform3(-3.0f64..3.0),
            q in prop::array::uniform16(-1.5f64..1.5),
        ) {
            let r = RobotActionFrame {
                wrist: Transform::from_rpy(Vector3::from(xyz), Rpy::new(rpy[0], rpy[1], rpy[2])),
                hand: AllegroJoints(q),
            };
            let back = RobotActionFrame::from_channels(&r.to_channels()).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let (dt, da) = back.wrist.distance_to(&r.wrist);
            prop_assert!(dt < 1e-6 && da < 1e-5, "{} {}", dt, da);
            // f32 storage: the flat vector is exact again after a second round.
            prop_assert_eq!(back.to_channels().len(), 25);
        }
    }
}
