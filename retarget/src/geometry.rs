//! Rigid transforms named for the frames they map, and the roll-pitch-yaw convention.
//!
//! A [`Transform<To, From>`] maps points expressed in frame `From` into frame `To`: the value the
//! architecture notes call `T_to_from`. Composition checks the frames at compile time:
//! `T_world_cam * T_cam_object` is a `Transform<World, Object>`, and `T_cam_world * T_cam_object`
//! does not compile.

use std::fmt;
use std::marker::PhantomData;
use std::ops::Mul;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// A coordinate frame of the rig, as a zero-sized marker type.
pub trait Frame: 'static {
    /// The frame's name in messages and logs.
    const NAME: &'static str;
}

macro_rules! frames {
    ($($(#[$doc:meta])* $name:ident = $text:literal;)*) => {
        $(
            $(#[$doc])*
            #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
            pub struct $name;
            impl Frame for $name {
                const NAME: &'static str = $text;
            }
        )*
    };
}

frames! {
    /// The world frame W, fixed by calibration to a board on the table.
    World = "world";
    /// A camera's optical frame (OpenCV: x right, y down, z forward).
    Camera = "camera";
    /// A tracked object's model frame (the frame its marker layout is given in).
    Object = "object";
    /// The xArm6 base frame: x forward, y left, z up, origin at the base mount.
    ArmBase = "arm_base";
    /// The xArm6 flange (`link6`), the controller's default tool frame; its z axis points out of
    /// the flange (down at the zero pose).
    Flange = "flange";
    /// The arm's tool centre point: the flange with the controller's TCP offset applied.
    Tcp = "tcp";
    /// The robot wrist: where the Allegro hand mounts on the flange (`wrist` in our Allegro URDF,
    /// 0.095 m below `palm_link`). The wrist pose of the action vector R refers to this frame.
    RobotWrist = "robot_wrist";
    /// The Allegro palm (`palm_link`): origin on the plane of the finger bases, +z toward the
    /// fingertips, +x out of the palm (palmar side).
    Palm = "palm";
    /// The mocap suit's pelvis segment frame.
    Pelvis = "pelvis";
    /// The human wrist: the mocap hand segment frame (Xsens MVN / ParaHome). In the MVN T-pose it
    /// coincides with the mocap world: x forward, y left, z up.
    Wrist = "wrist";
    /// The human hand model's canonical frame, with the Allegro palm's axes: +z from the wrist
    /// toward the fingers, +x out of the palm (palmar), y = z × x (toward the thumb on a right hand).
    HandModel = "hand_model";
}

/// A rigid transform that maps points from frame `From` into frame `To` (`T_to_from`).
pub struct Transform<To: Frame, From: Frame> {
    isometry: Isometry3<f64>,
    frames: PhantomData<fn() -> (To, From)>,
}

impl<To: Frame, From: Frame> Transform<To, From> {
    /// The identity: the two frames coincide.
    pub fn identity() -> Self {
        Self::from_isometry(Isometry3::identity())
    }

    /// Wraps an isometry that maps `From` points into `To`.
    pub fn from_isometry(isometry: Isometry3<f64>) -> Self {
        Self {
            isometry,
            frames: PhantomData,
        }
    }

    /// A transform from the origin of `From` in `To` coordinates and the rotation of `From`'s axes.
    pub fn from_parts(translation: Vector3<f64>, rotation: UnitQuaternion<f64>) -> Self {
        Self::from_isometry(Isometry3::from_parts(
            Translation3::from(translation),
            rotation,
        ))
    }

    /// Like [`Transform::from_parts`], with the rotation as a matrix.
    pub fn from_rotation(translation: Vector3<f64>, rotation: &Rotation3<f64>) -> Self {
        Self::from_parts(translation, UnitQuaternion::from_rotation_matrix(rotation))
    }

    /// From a translation and an xArm / URDF roll-pitch-yaw rotation.
    pub fn from_rpy(translation: Vector3<f64>, rpy: Rpy) -> Self {
        Self::from_rotation(translation, &rpy.to_rotation())
    }

    /// The underlying isometry.
    pub fn isometry(&self) -> &Isometry3<f64> {
        &self.isometry
    }

    /// The origin of `From`, in `To` coordinates.
    pub fn translation(&self) -> Vector3<f64> {
        self.isometry.translation.vector
    }

    /// The rotation of `From`'s axes in `To`, as a unit quaternion.
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        self.isometry.rotation
    }

    /// The rotation of `From`'s axes in `To`, as a matrix (columns = `From`'s axes).
    pub fn rotation(&self) -> Rotation3<f64> {
        self.isometry.rotation.to_rotation_matrix()
    }

    /// The rotation as xArm / URDF roll-pitch-yaw angles.
    pub fn rpy(&self) -> Rpy {
        Rpy::from_rotation(&self.rotation())
    }

    /// The transform the other way round: `T_from_to`.
    pub fn inverse(&self) -> Transform<From, To> {
        Transform::from_isometry(self.isometry.inverse())
    }

    /// Maps a point given in `From` coordinates into `To` coordinates.
    pub fn transform_point(&self, point: &Point3<f64>) -> Point3<f64> {
        self.isometry.transform_point(point)
    }

    /// Rotates a free vector given in `From` coordinates into `To` coordinates.
    pub fn transform_vector(&self, vector: &Vector3<f64>) -> Vector3<f64> {
        self.isometry.transform_vector(vector)
    }

    /// The same rigid motion, relabelled with other frames. For the places where a generic
    /// computation (a kinematic chain, a solver) returns a bare isometry whose frames the caller
    /// knows.
    pub fn relabel<To2: Frame, From2: Frame>(self) -> Transform<To2, From2> {
        Transform::from_isometry(self.isometry)
    }

    /// Distance between the origins and angle between the orientations of two transforms.
    pub fn distance_to(&self, other: &Self) -> (f64, f64) {
        let translation = (self.translation() - other.translation()).norm();
        let angle = self.quaternion().angle_to(&other.quaternion());
        (translation, angle)
    }
}

impl<To: Frame, From: Frame> Clone for Transform<To, From> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<To: Frame, From: Frame> Copy for Transform<To, From> {}

impl<To: Frame, From: Frame> PartialEq for Transform<To, From> {
    fn eq(&self, other: &Self) -> bool {
        self.isometry == other.isometry
    }
}

impl<To: Frame, From: Frame> Default for Transform<To, From> {
    fn default() -> Self {
        Self::identity()
    }
}

impl<To: Frame, From: Frame> fmt::Debug for Transform<To, From> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = self.translation();
        let q = self.quaternion();
        write!(
            f,
            "T_{}_{} {{ translation: [{}, {}, {}], quaternion_wxyz: [{}, {}, {}, {}] }}",
            To::NAME,
            From::NAME,
            t.x,
            t.y,
            t.z,
            q.w,
            q.i,
            q.j,
            q.k
        )
    }
}

impl<A: Frame, B: Frame, C: Frame> Mul<Transform<B, C>> for Transform<A, B> {
    type Output = Transform<A, C>;

    fn mul(self, rhs: Transform<B, C>) -> Transform<A, C> {
        Transform::from_isometry(self.isometry * rhs.isometry)
    }
}

impl<A: Frame, B: Frame, C: Frame> Mul<&Transform<B, C>> for &Transform<A, B> {
    type Output = Transform<A, C>;

    fn mul(self, rhs: &Transform<B, C>) -> Transform<A, C> {
        Transform::from_isometry(self.isometry * rhs.isometry)
    }
}

/// The serialised form: the translation (metres) and the rotation as a unit quaternion
/// `[w, x, y, z]`.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TransformRepr {
    translation: [f64; 3],
    quaternion: [f64; 4],
}

impl<To: Frame, From: Frame> Serialize for Transform<To, From> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let t = self.translation();
        let q = self.quaternion();
        TransformRepr {
            translation: [t.x, t.y, t.z],
            quaternion: [q.w, q.i, q.j, q.k],
        }
        .serialize(serializer)
    }
}

impl<'de, To: Frame, From: Frame> Deserialize<'de> for Transform<To, From> {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let repr = TransformRepr::deserialize(deserializer)?;
        let [w, x, y, z] = repr.quaternion;
        let q = nalgebra::Quaternion::new(w, x, y, z);
        let norm = q.norm();
        if !(norm.is_finite() && (norm - 1.0).abs() < 1e-6) {
            return Err(serde::de::Error::custom(format!(
                "the quaternion [w, x, y, z] = {:?} of T_{}_{} is not a unit quaternion (norm {norm})",
                repr.quaternion,
                To::NAME,
                From::NAME
            )));
        }
        if repr.translation.iter().any(|v| !v.is_finite()) {
            return Err(serde::de::Error::custom(format!(
                "the translation {:?} of T_{}_{} is not finite",
                repr.translation,
                To::NAME,
                From::NAME
            )));
        }
        Ok(Self::from_parts(
            Vector3::from(repr.translation),
            UnitQuaternion::new_unchecked(q),
        ))
    }
}

/// Roll, pitch and yaw in radians, in the convention of the xArm controller and of URDF origins:
/// fixed axes X, Y, Z, that is **R = Rz(yaw) · Ry(pitch) · Rx(roll)**. Roll turns about the base X
/// axis first, then pitch about the base Y axis, then yaw about the base Z axis.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Rpy {
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

impl Rpy {
    pub fn new(roll: f64, pitch: f64, yaw: f64) -> Self {
        Self { roll, pitch, yaw }
    }

    /// R = Rz(yaw) · Ry(pitch) · Rx(roll).
    pub fn to_rotation(self) -> Rotation3<f64> {
        // nalgebra's Euler angles are exactly this convention (roll applied first, yaw last).
        Rotation3::from_euler_angles(self.roll, self.pitch, self.yaw)
    }

    /// The angles of a rotation, with pitch in [−π/2, π/2] and roll, yaw in (−π, π]. At pitch =
    /// ±π/2 (gimbal lock) the split between roll and yaw is arbitrary (roll = 0 here); the
    /// rotation is still exact.
    ///
    /// Not nalgebra's `euler_angles`: that treats every |R₂₀| within one machine epsilon of 1 as
    /// gimbal lock and then loses up to several milliradians (and, with f32 on the xArm wire,
    /// a half turn about the tool axis of a TCP pointing horizontally).
    pub fn from_rotation(rotation: &Rotation3<f64>) -> Self {
        let m = rotation.matrix();
        let cos_pitch = m[(0, 0)].hypot(m[(1, 0)]);
        let pitch = (-m[(2, 0)]).atan2(cos_pitch);
        if cos_pitch < 1e-12 {
            // R₀₁ = −sin(yaw), R₁₁ = cos(yaw) with roll = 0, at either lock.
            return Self {
                roll: 0.0,
                pitch,
                yaw: (-m[(0, 1)]).atan2(m[(1, 1)]),
            };
        }
        Self {
            roll: m[(2, 1)].atan2(m[(2, 2)]),
            pitch,
            yaw: m[(1, 0)].atan2(m[(0, 0)]),
        }
    }

    pub fn to_array(self) -> [f64; 3] {
        [self.roll, self.pitch, self.yaw]
    }
}

/// Checks that a 3 × 3 matrix is a rotation (orthonormal, determinant +1) within `tolerance`, and
/// returns it as one.
pub fn rotation_from_matrix(matrix: &Matrix3<f64>, tolerance: f64) -> Result<Rotation3<f64>> {
    let orthogonality = (matrix.transpose() * matrix - Matrix3::identity())
        .abs()
        .max();
    let determinant = (matrix.determinant() - 1.0).abs();
    let error = orthogonality.max(determinant);
    if error.is_nan() || error > tolerance {
        return Err(Error::NotARotation { error });
    }
    Ok(Rotation3::from_matrix_unchecked(*matrix))
}

#[cfg(test)]
mod tests {
    use std::f64::consts::{FRAC_PI_2, PI};

    use approx::assert_relative_eq;
    use proptest::prelude::*;

    use super::*;

    fn rx(a: f64) -> Matrix3<f64> {
        Matrix3::new(1.0, 0.0, 0.0, 0.0, a.cos(), -a.sin(), 0.0, a.sin(), a.cos())
    }
    fn ry(a: f64) -> Matrix3<f64> {
        Matrix3::new(a.cos(), 0.0, a.sin(), 0.0, 1.0, 0.0, -a.sin(), 0.0, a.cos())
    }
    fn rz(a: f64) -> Matrix3<f64> {
        Matrix3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0)
    }

    #[test]
    fn rpy_is_rz_ry_rx() {
        let rpy = Rpy::new(0.3, -0.7, 2.1);
        let expected = rz(rpy.yaw) * ry(rpy.pitch) * rx(rpy.roll);
        assert_relative_eq!(*rpy.to_rotation().matrix(), expected, epsilon = 1e-12);
    }

    #[test]
    fn rpy_is_exact_at_and_next_to_gimbal_lock() {
        // A TCP pointing horizontally: pitch ±π/2, and rotations a hair away from it.
        for lock in [FRAC_PI_2, -FRAC_PI_2] {
            for yaw in [-2.9, -0.3, 0.0, 0.3, 1.2, 3.0] {
                for tilt in [0.0, 1e-12, 1e-10, 1e-9, 1e-8, 1e-7, -1e-8] {
                    let r =
                        Rotation3::from_matrix_unchecked(rz(yaw) * ry(lock) * rx(0.4) * ry(tilt));
                    let rpy = Rpy::from_rotation(&r);
                    let off = |back: Rotation3<f64>| {
                        UnitQuaternion::from_rotation_matrix(&back)
                            .angle_to(&UnitQuaternion::from_rotation_matrix(&r))
                    };
                    assert!(
                        off(rpy.to_rotation()) < 1e-9,
                        "yaw {yaw} tilt {tilt}: {rpy:?} is {} rad off",
                        off(rpy.to_rotation())
                    );
                    // As the xArm wire carries it (f32).
                    let wire = Rpy::new(
                        rpy.roll as f32 as f64,
                        rpy.pitch as f32 as f64,
                        rpy.yaw as f32 as f64,
                    );
                    assert!(off(wire.to_rotation()) < 1e-6, "{wire:?}");
                }
            }
        }
    }

    #[test]
    fn xarm_zero_pose_orientation_points_the_flange_down() {
        // rpy (π, 0, 0): the tool z axis is the base −z axis.
        let r = Rpy::new(PI, 0.0, 0.0).to_rotation();
        assert_relative_eq!(r * Vector3::z(), -Vector3::z(), epsilon = 1e-12);
    }

    #[test]
    fn composition_and_inverse_follow_the_frames() {
        let t_world_cam: Transform<World, Camera> =
            Transform::from_rpy(Vector3::new(1.0, 2.0, 3.0), Rpy::new(0.1, 0.2, 0.3));
        let t_cam_obj: Transform<Camera, Object> =
            Transform::from_rpy(Vector3::new(0.0, 0.0, 0.5), Rpy::new(FRAC_PI_2, 0.0, 0.0));
        let t_world_obj = t_world_cam * t_cam_obj;
        let p = Point3::new(0.01, -0.02, 0.03);
        let direct = t_world_cam.transform_point(&t_cam_obj.transform_point(&p));
        assert_relative_eq!(t_world_obj.transform_point(&p), direct, epsilon = 1e-12);
        let back = t_world_obj.inverse().transform_point(&direct);
        assert_relative_eq!(back, p, epsilon = 1e-12);
    }

    #[test]
    fn serde_round_trip_and_rejects_non_unit_quaternions() -> Result<(), serde_json::Error> {
        let t: Transform<ArmBase, Flange> =
            Transform::from_rpy(Vector3::new(0.207, 0.0, 0.112), Rpy::new(PI, 0.0, 0.0));
        let text = serde_json::to_string(&t)?;
        let back: Transform<ArmBase, Flange> = serde_json::from_str(&text)?;
        let (dt, da) = back.distance_to(&t);
        assert!(dt < 1e-12 && da < 1e-9, "{dt} {da}");
        let bad = r#"{"translation":[0,0,0],"quaternion":[2,0,0,0]}"#;
        let err = serde_json::from_str::<Transform<ArmBase, Flange>>(bad)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("not a unit quaternion"), "{err}");
        Ok(())
    }

    #[test]
    fn rotation_from_matrix_rejects_reflections() {
        let mirror = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0));
        assert!(rotation_from_matrix(&mirror, 1e-9).is_err());
        assert!(rotation_from_matrix(&rz(0.4), 1e-9).is_ok());
    }

    proptest! {
        #[test]
        fn rpy_round_trip(roll in -3.1f64..3.1, pitch in -1.55f64..1.55, yaw in -3.1f64..3.1) {
            let rpy = Rpy::new(roll, pitch, yaw);
            let back = Rpy::from_rotation(&rpy.to_rotation());
            prop_assert!((back.roll - roll).abs() < 1e-9);
            prop_assert!((back.pitch - pitch).abs() < 1e-9);
            prop_assert!((back.yaw - yaw).abs() < 1e-9);
        }
    }
}
