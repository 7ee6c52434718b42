//! The rig's robots: the UFACTORY xArm6 and the Allegro V4 hands, with typed joint vectors.
//!
//! The models are the URDF files in `assets/robots/`, compiled into the crate so that every tool
//! has them; a lab with a calibrated model loads its own file instead (`from_urdf_file`). Joint
//! vectors are matched to the model by joint name, so a file that lists its joints in another order
//! still gives the controllers' order.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3x4, Matrix6, Point3, Vector6};
use serde::{Deserialize, Serialize};

use crate::geometry::{ArmBase, Flange, Palm, RobotWrist, Transform};
use crate::kinematics::{KinematicTree, LinkId};
use crate::{Error, Result};

/// The shipped xArm6 model.
pub const XARM6_URDF: &str = include_str!("../../assets/robots/xarm6.urdf");
/// The shipped Allegro V4 right-hand model.
pub const ALLEGRO_RIGHT_URDF: &str = include_str!("../../assets/robots/allegro_right.urdf");
/// The shipped Allegro V4 left-hand model (see the caveat on finger order in the file).
pub const ALLEGRO_LEFT_URDF: &str = include_str!("../../assets/robots/allegro_left.urdf");

fn parse_urdf(text: &str, what: &str) -> Result<urdf_rs::Robot> {
    urdf_rs::read_from_string(text).map_err(|source| Error::UrdfText {
        what: what.to_owned(),
        source,
    })
}

fn read_urdf(path: &Path) -> Result<urdf_rs::Robot> {
    urdf_rs::read_file(path).map_err(|source| Error::UrdfFile {
        path: path.to_owned(),
        source,
    })
}

/// xArm6 joint angles J1 … J6 in radians, in the controller's order.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct XArm6Joints(pub [f64; 6]);

/// The xArm6 arm: forward kinematics and Jacobian of the flange.
#[derive(Debug, Clone)]
pub struct XArm6 {
    tree: KinematicTree,
    flange: LinkId,
}

impl XArm6 {
    /// URDF joint names, in the controller's order (J1 … J6).
    pub const JOINT_NAMES: [&'static str; 6] =
        ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6"];
    /// The flange link: the controller's default tool frame.
    pub const FLANGE_LINK: &'static str = "link6";

    /// The shipped model.
    pub fn builtin() -> Result<Self> {
        Self::from_urdf(&parse_urdf(XARM6_URDF, "the built-in xArm6 model")?)
    }

    /// A model from a URDF file, for example one generated from a controller's calibrated
    /// kinematics.
    pub fn from_urdf_file(path: &Path) -> Result<Self> {
        Self::from_urdf(&read_urdf(path)?)
    }

    pub fn from_urdf(robot: &urdf_rs::Robot) -> Result<Self> {
        let tree = KinematicTree::from_urdf(robot, Some(&Self::JOINT_NAMES))?;
        let flange = tree.link_id(Self::FLANGE_LINK)?;
        Ok(Self { tree, flange })
    }

    pub fn tree(&self) -> &KinematicTree {
        &self.tree
    }

    /// Checks the joint angles against the model's limits; the error names the joint and limit.
    pub fn check_limits(&self, q: &XArm6Joints) -> Result<()> {
        self.tree.check_limits(&q.0)
    }

    /// Flange pose in the base frame. NaN and infinite angles are refused; limits are not checked
    /// (see [`check_limits`](Self::check_limits)).
    pub fn flange_pose(&self, q: &XArm6Joints) -> Result<Transform<ArmBase, Flange>> {
        Ok(Transform::from_isometry(
            self.tree.link_pose(&q.0, self.flange)?,
        ))
    }

    /// Joint angles that put the flange at `target`, starting from `seed` (the current or previous
    /// joints, so that consecutive targets give consecutive solutions). Damped least squares with
    /// an adaptive damping, within the joint limits; the error carries the residual when it does
    /// not converge.
    pub fn inverse_kinematics(
        &self,
        target: &Transform<ArmBase, Flange>,
        seed: &XArm6Joints,
        options: &IkOptions,
    ) -> Result<XArm6Joints> {
        let tree = &self.tree;
        let mut q: [f64; 6] = seed.0;
        tree.clamp_in_place(&mut q)?;
        let goal = target.isometry();
        let residual = |q: &[f64; 6]| -> Result<Vector6<f64>> {
            let pose = tree.link_pose(q, self.flange)?;
            let dp = goal.translation.vector - pose.translation.vector;
            let dr = (goal.rotation * pose.rotation.inverse()).scaled_axis();
            Ok(Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z))
        };
        let converged = |e: &Vector6<f64>| {
            e.fixed_rows::<3>(0).norm() < options.position_tolerance
                && e.fixed_rows::<3>(3).norm() < options.orientation_tolerance
        };
        let mut error = residual(&q)?;
        let mut damping = 1e-3;
        for _ in 0..options.max_iterations {
            if converged(&error) {
                return Ok(XArm6Joints(q));
            }
            let jac = self.flange_jacobian(&XArm6Joints(q))?;
            let jjt = jac * jac.transpose() + Matrix6::identity() * damping * damping;
            let Some(step) = jjt.cholesky().map(|c| jac.transpose() * c.solve(&error)) else {
                damping *= 10.0;
                continue;
            };
            let scale = (options.max_step / step.amax()).min(1.0);
            let mut candidate = q;
            for (c, s) in candidate.iter_mut().zip(step.iter()) {
                *c += s * scale;
            }
            tree.clamp_in_place(&mut candidate)?;
            let candidate_error = residual(&candidate)?;
            if candidate_error.norm() < error.norm() {
                q = candidate;
                error = candidate_error;
                damping = (damping * 0.5).max(1e-6);
            } else {
                damping = (damping * 10.0).min(1.0);
            }
        }
        if converged(&error) {
            return Ok(XArm6Joints(q));
        }
        Err(Error::NoIkSolution {
            robot: tree.name().to_owned(),
            iterations: options.max_iterations,
            position_error: error.fixed_rows::<3>(0).norm(),
            orientation_error: error.fixed_rows::<3>(3).norm(),
        })
    }

    /// Geometric Jacobian of the flange origin in the base frame: rows 0–2 linear (m/rad), rows
    /// 3–5 angular (rad/rad).
    pub fn flange_jacobian(&self, q: &XArm6Joints) -> Result<Matrix6<f64>> {
        let jac = self.tree.jacobian(&q.0, self.flange, &Point3::origin())?;
        Ok(jac.fixed_columns::<6>(0).into_owned())
    }
}

/// Settings of the damped-least-squares inverse kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    pub max_iterations: usize,
    /// Converged when the position error is below this (m) ...
    pub position_tolerance: f64,
    /// ... and the orientation error below this (rad).
    pub orientation_tolerance: f64,
    /// Largest joint change per iteration (rad), so that a far target is approached gradually.
    pub max_step: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            position_tolerance: 1e-6,
            orientation_tolerance: 1e-6,
            max_step: 0.3,
        }
    }
}

/// Which hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandSide {
    Right,
    Left,
}

impl HandSide {
    pub fn name(self) -> &'static str {
        match self {
            HandSide::Right => "right",
            HandSide::Left => "left",
        }
    }
}

/// The Allegro's fingers in CAN order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Finger {
    Index = 0,
    Middle = 1,
    Ring = 2,
    Thumb = 3,
}

impl Finger {
    /// CAN order.
    pub const ALL: [Finger; 4] = [Finger::Index, Finger::Middle, Finger::Ring, Finger::Thumb];

    pub fn name(self) -> &'static str {
        match self {
            Finger::Index => "index",
            Finger::Middle => "middle",
            Finger::Ring => "ring",
            Finger::Thumb => "thumb",
        }
    }
}

/// The 16 Allegro joint angles in radians, in CAN order: index (joints 0–3), middle (4–7),
/// ring (8–11), thumb (12–15). Within a finger: abduction, then three flexions; for the thumb:
/// rotation, abduction-like base joint, two flexions.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct AllegroJoints(pub [f64; 16]);

impl AllegroJoints {
    /// The home pose of the official ROS1 driver, in degrees.
    pub const HOME_DEGREES: [f64; 16] = [
        0.0, -10.0, 45.0, 45.0, 0.0, -10.0, 45.0, 45.0, 5.0, -5.0, 50.0, 45.0, 60.0, 25.0, 15.0,
        45.0,
    ];

    /// The official drivers' home pose: a relaxed, slightly closed hand.
    pub fn home() -> Self {
        Self::from_degrees(Self::HOME_DEGREES)
    }

    pub fn from_degrees(degrees: [f64; 16]) -> Self {
        Self(degrees.map(f64::to_radians))
    }

    /// The four joints of one finger.
    pub fn finger(&self, finger: Finger) -> [f64; 4] {
        let i = 4 * finger as usize;
        [self.0[i], self.0[i + 1], self.0[i + 2], self.0[i + 3]]
    }
}

/// A point per fingertip (tip-sphere centre), in the palm frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fingertips {
    pub index: Point3<f64>,
    pub middle: Point3<f64>,
    pub ring: Point3<f64>,
    pub thumb: Point3<f64>,
}

impl Fingertips {
    pub fn get(&self, finger: Finger) -> &Point3<f64> {
        match finger {
            Finger::Index => &self.index,
            Finger::Middle => &self.middle,
            Finger::Ring => &self.ring,
            Finger::Thumb => &self.thumb,
        }
    }
}

/// An Allegro V4 hand: forward kinematics of the fingertips and finger links in the palm frame.
#[derive(Debug, Clone)]
pub struct AllegroHand {
    side: HandSide,
    tree: KinematicTree,
    tips: [LinkId; 4],
    wrist_to_palm: Transform<RobotWrist, Palm>,
}

impl AllegroHand {
    /// URDF joint names in CAN order.
    pub const JOINT_NAMES: [&'static str; 16] = [
        "joint_0.0",
        "joint_1.0",
        "joint_2.0",
        "joint_3.0",
        "joint_4.0",
        "joint_5.0",
        "joint_6.0",
        "joint_7.0",
        "joint_8.0",
        "joint_9.0",
        "joint_10.0",
        "joint_11.0",
        "joint_12.0",
        "joint_13.0",
        "joint_14.0",
        "joint_15.0",
    ];
    /// Fingertip (tip-sphere centre) links in CAN finger order.
    pub const TIP_LINKS: [&'static str; 4] = [
        "link_3.0_tip",
        "link_7.0_tip",
        "link_11.0_tip",
        "link_15.0_tip",
    ];
    pub const PALM_LINK: &'static str = "palm_link";
    pub const WRIST_LINK: &'static str = "wrist";

    /// The shipped model of a right or left hand.
    pub fn builtin(side: HandSide) -> Result<Self> {
        let (text, what) = match side {
            HandSide::Right => (ALLEGRO_RIGHT_URDF, "the built-in Allegro right-hand model"),
            HandSide::Left => (ALLEGRO_LEFT_URDF, "the built-in Allegro left-hand model"),
        };
        Self::from_urdf(side, &parse_urdf(text, what)?)
    }

    pub fn from_urdf_file(side: HandSide, path: &Path) -> Result<Self> {
        Self::from_urdf(side, &read_urdf(path)?)
    }

    /// A model whose root is the palm link and which has the V4 joint and link names.
    pub fn from_urdf(side: HandSide, robot: &urdf_rs::Robot) -> Result<Self> {
        let tree = KinematicTree::from_urdf(robot, Some(&Self::JOINT_NAMES))?;
        let palm = tree.link_id(Self::PALM_LINK)?;
        if palm != tree.root() {
            return Err(Error::NotATree {
                robot: tree.name().to_owned(),
                detail: format!(
                    "the root link is {}, not {}",
                    tree.link_name(tree.root()),
                    Self::PALM_LINK
                ),
            });
        }
        let tips = [
            tree.link_id(Self::TIP_LINKS[0])?,
            tree.link_id(Self::TIP_LINKS[1])?,
            tree.link_id(Self::TIP_LINKS[2])?,
            tree.link_id(Self::TIP_LINKS[3])?,
        ];
        // The wrist hangs off the palm through fixed joints: its pose does not depend on q.
        let wrist_in_palm = tree.link_pose(&[0.0; 16], tree.link_id(Self::WRIST_LINK)?)?;
        let wrist_to_palm = Transform::from_isometry(wrist_in_palm.inverse());
        Ok(Self {
            side,
            tree,
            tips,
            wrist_to_palm,
        })
    }

    pub fn side(&self) -> HandSide {
        self.side
    }

    pub fn tree(&self) -> &KinematicTree {
        &self.tree
    }

    pub fn check_limits(&self, q: &AllegroJoints) -> Result<()> {
        self.tree.check_limits(&q.0)
    }

    /// Fingertip positions (tip-sphere centres) in the palm frame. NaN and infinite angles are
    /// refused; limits are not checked (see [`check_limits`](Self::check_limits)).
    pub fn fingertips(&self, q: &AllegroJoints) -> Result<Fingertips> {
        let [index, middle, ring, thumb] = self
            .tree
            .link_poses_of(&q.0, &self.tips)?
            .map(|pose| Point3::from(pose.translation.vector));
        Ok(Fingertips {
            index,
            middle,
            ring,
            thumb,
        })
    }

    /// Pose of any link of the hand in the palm frame.
    pub fn link_pose(&self, q: &AllegroJoints, link: LinkId) -> Result<Isometry3<f64>> {
        self.tree.link_pose(&q.0, link)
    }

    /// d(fingertip position in the palm frame) / d(the finger's four joints).
    pub fn fingertip_jacobian(&self, q: &AllegroJoints, finger: Finger) -> Result<Matrix3x4<f64>> {
        let jac =
            self.tree
                .position_jacobian(&q.0, self.tips[finger as usize], &Point3::origin())?;
        Ok(jac.fixed_columns::<4>(4 * finger as usize).into_owned())
    }

    /// Where the palm sits relative to the hand's wrist (its mount on the arm).
    pub fn wrist_to_palm(&self) -> Transform<RobotWrist, Palm> {
        self.wrist_to_palm
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use approx::assert_relative_eq;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    use super::*;

    fn xarm() -> XArm6 {
        XArm6::builtin().unwrap_or_else(|e| panic!("{e}"))
    }

    fn allegro(side: HandSide) -> AllegroHand {
        AllegroHand::builtin(side).unwrap_or_else(|e| panic!("{e}"))
    }

    fn assert_point(actual: &Point3<f64>, expected: [f64; 3]) {
        let err = (actual.coords - Vector3::from(expected)).norm();
        assert!(err < 1e-4, "{actual:?} vs {expected:?}: {err} m");
    }

    #[test]
    fn xarm6_flange_at_zero_matches_the_controller() -> Result<()> {
        let pose = xarm().flange_pose(&XArm6Joints([0.0; 6]))?;
        assert_point(&pose.translation().into(), [0.207, 0.0, 0.112]);
        let rpy = pose.rpy();
        // Roll wraps at ±π; both are the same rotation.
        assert_relative_eq!(rpy.roll.abs(), PI, epsilon = 1e-9);
        assert_relative_eq!(rpy.pitch, 0.0, epsilon = 1e-9);
        assert_relative_eq!(rpy.yaw, 0.0, epsilon = 1e-9);
        Ok(())
    }

    #[test]
    fn xarm6_flange_at_j1_pi_over_3() -> Result<()> {
        let pose = xarm().flange_pose(&XArm6Joints([PI / 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]))?;
        assert_point(&pose.translation().into(), [0.1035, 0.17927, 0.112]);
        let rpy = pose.rpy();
        assert_relative_eq!(rpy.roll.abs(), PI, epsilon = 1e-9);
        assert_relative_eq!(rpy.yaw, PI / 3.0, epsilon = 1e-9);
        Ok(())
    }

    #[test]
    fn xarm6_ik_recovers_reachable_poses_from_a_nearby_seed() -> Result<()> {
        let arm = xarm();
        let truth = XArm6Joints([0.4, -0.3, -1.0, 0.3, 1.2, -0.5]);
        let target = arm.flange_pose(&truth)?;
        let seed = XArm6Joints([0.3, -0.2, -1.1, 0.2, 1.3, -0.4]);
        let q = arm.inverse_kinematics(&target, &seed, &IkOptions::default())?;
        let (dp, dr) = arm.flange_pose(&q)?.distance_to(&target);
        assert!(dp < 1e-6 && dr < 1e-6, "{dp} {dr}");
        Ok(())
    }

    #[test]
    fn xarm6_ik_reports_the_residual_of_an_unreachable_pose() -> Result<()> {
        let arm = xarm();
        let far: Transform<ArmBase, Flange> = Transform::from_rpy(
            Vector3::new(2.0, 0.0, 0.3),
            crate::geometry::Rpy::new(PI, 0.0, 0.0),
        );
        let seed = XArm6Joints([0.0, -0.3, -1.2, 0.0, 1.5, 0.0]);
        match arm.inverse_kinematics(&far, &seed, &IkOptions::default()) {
            Err(Error::NoIkSolution { position_error, .. }) => assert!(position_error > 1.0),
            other => panic!("expected no solution, got {other:?}"),
        }
        Ok(())
    }

    #[test]
    fn allegro_right_fingertips_at_zero() -> Result<()> {
        let tips = allegro(HandSide::Right).fingertips(&AllegroJoints([0.0; 16]))?;
        assert_point(&tips.index, [0.0, 0.05531, 0.13344]);
        assert_point(&tips.middle, [0.0, 0.0, 0.13620]);
        assert_point(&tips.ring, [0.0, -0.05531, 0.13344]);
        assert_point(&tips.thumb, [-0.01320, 0.16770, -0.08607]);
        Ok(())
    }

    #[test]
    fn allegro_right_fingertips_at_home() -> Result<()> {
        let hand = allegro(HandSide::Right);
        let home = AllegroJoints::home();
        hand.check_limits(&home)?;
        let tips = hand.fingertips(&home)?;
        assert_point(&tips.index, [0.03894, 0.05271, 0.10373]);
        assert_point(&tips.middle, [0.03894, 0.0, 0.10637]);
        assert_point(&tips.ring, [0.04896, -0.04772, 0.09581]);
        assert_point(&tips.thumb, [0.10605, 0.06236, -0.03142]);
        Ok(())
    }

    #[test]
    fn zero_pose_is_outside_the_thumb_rotation_limit() {
        let err = allegro(HandSide::Right)
            .check_limits(&AllegroJoints([0.0; 16]))
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("allegro_hand_right: joint joint_12.0 = 0 is outside its limits [0.263, 1.396]")
        );
    }

    #[test]
    fn the_wrist_is_below_the_palm() {
        let t = allegro(HandSide::Right).wrist_to_palm();
        assert_relative_eq!(
            t.translation(),
            Vector3::new(0.0, 0.0, 0.095),
            epsilon = 1e-12
        );
    }

    fn joints_within(tree: &KinematicTree) -> impl Strategy<Value = Vec<f64>> {
        let ranges: Vec<_> = tree
            .actuated_joints()
            .map(|j| j.limits().map_or(-PI..PI, |l| l.lower..l.upper))
            .collect();
        ranges
    }

    /// Finite-difference check of the geometric Jacobian of every link of a tree.
    fn check_jacobian(tree: &KinematicTree, q: &[f64]) -> std::result::Result<(), TestCaseError> {
        let h = 1e-6;
        let point = Point3::new(0.01, -0.02, 0.03);
        for (l, name) in tree.link_names().enumerate().skip(1) {
            let link = tree
                .link_id(name)
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            let jac = tree
                .jacobian(q, link, &point)
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            for d in 0..q.len() {
                let mut plus = q.to_vec();
                let mut minus = q.to_vec();
                plus[d] += h;
                minus[d] -= h;
                let poses = |q: &[f64]| tree.all_link_poses(q).map(|p| p[l]);
                let (a, b) = match (poses(&plus), poses(&minus)) {
                    (Ok(a), Ok(b)) => (a, b),
                    _ => return Err(TestCaseError::fail("fk failed")),
                };
                let linear = (a.transform_point(&point) - b.transform_point(&point)) / (2.0 * h);
                let angular = (a.rotation * b.rotation.inverse()).scaled_axis() / (2.0 * h);
                let lin_err = (linear - jac.fixed_view::<3, 1>(0, d)).norm();
                let ang_err = (angular - jac.fixed_view::<3, 1>(3, d)).norm();
                prop_assert!(lin_err < 1e-6, "{name} joint {d}: linear error {lin_err}");
                prop_assert!(ang_err < 1e-6, "{name} joint {d}: angular error {ang_err}");
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn xarm6_jacobian_matches_finite_differences(q in joints_within(xarm().tree())) {
            check_jacobian(xarm().tree(), &q)?;
        }

        #[test]
        fn allegro_jacobian_matches_finite_differences(q in joints_within(allegro(HandSide::Right).tree())) {
            check_jacobian(allegro(HandSide::Right).tree(), &q)?;
        }

        #[test]
        fn fingertip_jacobian_is_the_finger_block(q in joints_within(allegro(HandSide::Right).tree())) {
            let hand = allegro(HandSide::Right);
            let q = AllegroJoints(q.try_into().map_err(|_| TestCaseError::fail("16 joints"))?);
            for finger in Finger::ALL {
                let block = hand.fingertip_jacobian(&q, finger).map_err(|e| TestCaseError::fail(e.to_string()))?;
                let full = hand.tree().position_jacobian(&q.0, hand.tips[finger as usize], &Point3::origin())
                    .map_err(|e| TestCaseError::fail(e.to_string()))?;
                prop_assert_eq!(block, full.fixed_columns::<4>(4 * finger as usize).into_owned());
                // A fingertip depends on its own finger's joints only.
                let others: f64 = (0..16).filter(|c| c / 4 != finger as usize).map(|c| full.column(c).norm()).sum();
                prop_assert_eq!(others, 0.0);
            }
        }

        /// The left model is the right one mirrored about the palm's x–z plane, with the three
        /// abduction joints of the fingers turning the other way (see the left URDF).
        #[test]
        fn left_hand_mirrors_the_right(q in joints_within(allegro(HandSide::Right).tree())) {
            let right = allegro(HandSide::Right);
            let left = allegro(HandSide::Left);
            let q_right = AllegroJoints(q.clone().try_into().map_err(|_| TestCaseError::fail("16 joints"))?);
            let mut q_left = q_right;
            for j in [0, 4, 8] {
                q_left.0[j] = -q_left.0[j];
            }
            let (r, l) = match (right.fingertips(&q_right), left.fingertips(&q_left)) {
                (Ok(r), Ok(l)) => (r, l),
                _ => return Err(TestCaseError::fail("fk failed")),
            };
            for finger in Finger::ALL {
                let mirrored = Point3::new(r.get(finger).x, -r.get(finger).y, r.get(finger).z);
                prop_assert!((l.get(finger) - mirrored).norm() < 1e-12, "{:?}", finger);
            }
        }
    }
}
