//! Kinematic trees loaded from URDF: forward kinematics and geometric Jacobians for any link.
//!
//! A [`KinematicTree`] is an immutable description. Every query takes the joint vector (in the
//! tree's joint order, [`KinematicTree::joint_names`]) and returns poses in the root link's frame;
//! nothing is cached or mutated behind `&self`, so one tree serves any number of threads.
//!
//! Why our own chain code and not the `k` crate: `k` 0.32 is built on nalgebra 0.30 and urdf-rs
//! 0.9 (a second nalgebra in the build, and it cannot take a urdf-rs 0.10 robot), and it keeps the
//! joint state in shared mutable nodes. A tree of revolute, continuous, prismatic and fixed
//! joints needs a few hundred lines over nalgebra.

use std::collections::{HashMap, VecDeque};
use std::path::Path;

use nalgebra::{
    Isometry3, Matrix3xX, Matrix6xX, Point3, Translation3, Unit, UnitQuaternion, Vector3,
};

use crate::geometry::Rpy;
use crate::{Error, Result};

/// Index of a link in a [`KinematicTree`], found with [`KinematicTree::link_id`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LinkId(usize);

/// The joint types the kinematics handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, within limits.
    Revolute,
    /// Rotation about the axis, unlimited.
    Continuous,
    /// Translation along the axis, within limits.
    Prismatic,
    /// No motion.
    Fixed,
}

/// Position limits (rad or m) and the velocity (rad/s or m/s) and effort limits of a joint, as
/// the URDF gives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub lower: f64,
    pub upper: f64,
    pub velocity: f64,
    pub effort: f64,
}

impl JointLimits {
    pub fn contains(&self, value: f64) -> bool {
        (self.lower..=self.upper).contains(&value)
    }

    pub fn clamp(&self, value: f64) -> f64 {
        value.clamp(self.lower, self.upper)
    }
}

/// One joint of the tree.
#[derive(Debug, Clone)]
pub struct Joint {
    name: String,
    kind: JointKind,
    parent: LinkId,
    child: LinkId,
    /// Pose of the joint frame in the parent link's frame (the URDF `<origin>`).
    origin: Isometry3<f64>,
    /// Motion axis in the joint frame.
    axis: Unit<Vector3<f64>>,
    /// Position limits; `None` for continuous and fixed joints.
    limits: Option<JointLimits>,
    /// Index in the joint vector; `None` for fixed joints.
    dof: Option<usize>,
}

impl Joint {
    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn kind(&self) -> JointKind {
        self.kind
    }
    pub fn parent(&self) -> LinkId {
        self.parent
    }
    pub fn child(&self) -> LinkId {
        self.child
    }
    pub fn origin(&self) -> &Isometry3<f64> {
        &self.origin
    }
    pub fn axis(&self) -> &Unit<Vector3<f64>> {
        &self.axis
    }
    pub fn limits(&self) -> Option<&JointLimits> {
        self.limits.as_ref()
    }
    pub fn dof(&self) -> Option<usize> {
        self.dof
    }

    /// The joint's own motion for a joint value.
    fn motion(&self, value: f64) -> Isometry3<f64> {
        match self.kind {
            JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&self.axis, value),
            ),
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(self.axis.into_inner() * value),
                UnitQuaternion::identity(),
            ),
            JointKind::Fixed => Isometry3::identity(),
        }
    }
}

#[derive(Debug, Clone)]
struct Link {
    name: String,
    /// The joint whose child this link is; `None` for the root.
    parent_joint: Option<usize>,
    /// Joints from the root down to this link.
    path: Vec<usize>,
}

/// A robot's kinematic tree: links in topological order (the root first), joints, and the
/// actuated joints in joint-vector order.
#[derive(Debug, Clone)]
pub struct KinematicTree {
    name: String,
    links: Vec<Link>,
    joints: Vec<Joint>,
    /// Joint index of each entry of the joint vector.
    dofs: Vec<usize>,
}

/// One actuated joint's contribution to a Jacobian: its axis and origin in the root frame.
struct AxisInRoot {
    dof: usize,
    kind: JointKind,
    axis: Vector3<f64>,
    origin: Vector3<f64>,
}

impl KinematicTree {
    /// Reads a URDF file. The joint vector follows the order of the actuated joints in the file.
    pub fn from_urdf_file(path: &Path) -> Result<Self> {
        let robot = urdf_rs::read_file(path).map_err(|source| Error::UrdfFile {
            path: path.to_owned(),
            source,
        })?;
        Self::from_urdf(&robot, None)
    }

    /// Parses URDF text; `what` names it in errors (for example the robot it should describe).
    pub fn from_urdf_str(text: &str, what: &str) -> Result<Self> {
        let robot = urdf_rs::read_from_string(text).map_err(|source| Error::UrdfText {
            what: what.to_owned(),
            source,
        })?;
        Self::from_urdf(&robot, None)
    }

    /// Builds the tree of a parsed URDF. With `joint_order`, the joint vector follows those names,
    /// which must be exactly the actuated joints of the model; without it, the order of the
    /// actuated joints in the file.
    pub fn from_urdf(robot: &urdf_rs::Robot, joint_order: Option<&[&str]>) -> Result<Self> {
        let urdf = UrdfLinks::new(robot)?;
        let parentage = urdf.parentage()?;
        let root = urdf.root(&parentage)?;
        let order = urdf.breadth_first(root, &parentage)?;
        let mut new_index = vec![0; robot.links.len()];
        for (new, &old) in order.iter().enumerate() {
            new_index[old] = new;
        }
        let mut joints = urdf.joints(&new_index)?;
        let mut dofs: Vec<usize> = (0..joints.len())
            .filter(|&j| joints[j].dof.is_some())
            .collect();
        if let Some(order) = joint_order {
            dofs = reorder_dofs(&robot.name, &mut joints, &dofs, order)?;
        }
        let links = links_in_order(robot, &order, &parentage.parent_joint, &joints);
        Ok(Self {
            name: robot.name.clone(),
            links,
            joints,
            dofs,
        })
    }

    /// The robot's name, from the URDF.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of entries in the joint vector.
    pub fn dof(&self) -> usize {
        self.dofs.len()
    }

    /// Names of the actuated joints, in joint-vector order.
    pub fn joint_names(&self) -> impl Iterator<Item = &str> {
        self.dofs.iter().map(|&j| self.joints[j].name.as_str())
    }

    /// The actuated joints, in joint-vector order.
    pub fn actuated_joints(&self) -> impl Iterator<Item = &Joint> {
        self.dofs.iter().map(|&j| &self.joints[j])
    }

    /// Every joint, fixed ones included, in URDF order.
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// Link names, the root first.
    pub fn link_names(&self) -> impl Iterator<Item = &str> {
        self.links.iter().map(|l| l.name.as_str())
    }

    /// The root link.
    pub fn root(&self) -> LinkId {
        LinkId(0)
    }

    pub fn link_name(&self, link: LinkId) -> &str {
        &self.links[link.0].name
    }

    /// Looks a link up by name.
    pub fn link_id(&self, name: &str) -> Result<LinkId> {
        self.links
            .iter()
            .position(|l| l.name == name)
            .map(LinkId)
            .ok_or_else(|| Error::UnknownLink {
                robot: self.name.clone(),
                link: name.to_owned(),
            })
    }

    /// Index of an actuated joint in the joint vector.
    pub fn joint_index(&self, name: &str) -> Result<usize> {
        self.joint_names()
            .position(|n| n == name)
            .ok_or_else(|| Error::UnknownJoint {
                robot: self.name.clone(),
                joint: name.to_owned(),
            })
    }

    /// Checks the length of a joint vector and that every value is finite.
    pub fn check_joint_vector(&self, q: &[f64]) -> Result<()> {
        if q.len() != self.dofs.len() {
            let name =
                |i: Option<&usize>| i.map(|&j| self.joints[j].name.clone()).unwrap_or_default();
            return Err(Error::JointCount {
                robot: self.name.clone(),
                expected: self.dofs.len(),
                found: q.len(),
                first: name(self.dofs.first()),
                last: name(self.dofs.last()),
            });
        }
        if let Some((d, &value)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::NonFiniteJoint {
                robot: self.name.clone(),
                joint: self.joints[self.dofs[d]].name.clone(),
                value,
            });
        }
        Ok(())
    }

    /// [`check_joint_vector`](Self::check_joint_vector), then every value within its joint's
    /// position limits. The error names the first joint outside and its limits.
    pub fn check_limits(&self, q: &[f64]) -> Result<()> {
        self.check_joint_vector(q)?;
        for (&j, &value) in self.dofs.iter().zip(q) {
            let joint = &self.joints[j];
            if let Some(limits) = &joint.limits
                && !limits.contains(value)
            {
                return Err(Error::OutsideLimits {
                    robot: self.name.clone(),
                    joint: joint.name.clone(),
                    value,
                    lower: limits.lower,
                    upper: limits.upper,
                });
            }
        }
        Ok(())
    }

    /// The joint vector with every value clamped into its joint's limits (continuous joints are
    /// left as they are).
    pub fn clamped(&self, q: &[f64]) -> Result<Vec<f64>> {
        let mut q = q.to_vec();
        self.clamp_in_place(&mut q)?;
        Ok(q)
    }

    /// Clamps a joint vector into the limits where it is.
    pub fn clamp_in_place(&self, q: &mut [f64]) -> Result<()> {
        self.check_joint_vector(q)?;
        for (&j, v) in self.dofs.iter().zip(q.iter_mut()) {
            if let Some(l) = self.joints[j].limits {
                *v = l.clamp(*v);
            }
        }
        Ok(())
    }

    /// The middle of each joint's range (0 for continuous joints).
    pub fn mid_range(&self) -> Vec<f64> {
        self.actuated_joints()
            .map(|j| j.limits.map_or(0.0, |l| 0.5 * (l.lower + l.upper)))
            .collect()
    }

    /// Pose of a link in the root frame (`T_root_link`).
    pub fn link_pose(&self, q: &[f64], link: LinkId) -> Result<Isometry3<f64>> {
        self.check_joint_vector(q)?;
        Ok(self.link_pose_of_valid(q, link))
    }

    /// Poses of several links in the root frame, checking the joint vector once.
    pub fn link_poses_of<const N: usize>(
        &self,
        q: &[f64],
        links: &[LinkId; N],
    ) -> Result<[Isometry3<f64>; N]> {
        self.check_joint_vector(q)?;
        Ok(links.map(|link| self.link_pose_of_valid(q, link)))
    }

    /// Poses of every link in the root frame, indexed like [`link_names`](Self::link_names).
    pub fn all_link_poses(&self, q: &[f64]) -> Result<Vec<Isometry3<f64>>> {
        self.check_joint_vector(q)?;
        let mut poses = Vec::with_capacity(self.links.len());
        for link in &self.links {
            let pose = match link.parent_joint {
                None => Isometry3::identity(),
                Some(j) => {
                    let joint = &self.joints[j];
                    let motion = joint
                        .dof
                        .map_or(Isometry3::identity(), |d| joint.motion(q[d]));
                    poses[joint.parent.0] * joint.origin * motion
                }
            };
            poses.push(pose);
        }
        Ok(poses)
    }

    /// Geometric Jacobian of a point fixed in `link` (given in the link's frame): rows 0–2 are the
    /// point's linear velocity, rows 3–5 the link's angular velocity, both in the root frame, per
    /// unit velocity of each joint-vector entry. Columns of joints not between the root and the
    /// link are zero.
    pub fn jacobian(&self, q: &[f64], link: LinkId, point: &Point3<f64>) -> Result<Matrix6xX<f64>> {
        self.check_joint_vector(q)?;
        let (pose, axes) = self.axes_along_path(q, link);
        let p = pose.transform_point(point).coords;
        let mut jac = Matrix6xX::zeros(self.dofs.len());
        for a in &axes {
            let (linear, angular) = match a.kind {
                JointKind::Prismatic => (a.axis, Vector3::zeros()),
                _ => (a.axis.cross(&(p - a.origin)), a.axis),
            };
            jac.fixed_view_mut::<3, 1>(0, a.dof).copy_from(&linear);
            jac.fixed_view_mut::<3, 1>(3, a.dof).copy_from(&angular);
        }
        Ok(jac)
    }

    /// The linear part of [`jacobian`](Self::jacobian): d(point in root) / dq.
    pub fn position_jacobian(
        &self,
        q: &[f64],
        link: LinkId,
        point: &Point3<f64>,
    ) -> Result<Matrix3xX<f64>> {
        Ok(self
            .jacobian(q, link, point)?
            .fixed_rows::<3>(0)
            .into_owned())
    }

    /// FK along a link's path for a joint vector already checked.
    fn link_pose_of_valid(&self, q: &[f64], link: LinkId) -> Isometry3<f64> {
        let mut pose = Isometry3::identity();
        for &j in &self.links[link.0].path {
            let joint = &self.joints[j];
            pose *= joint.origin;
            if let Some(d) = joint.dof {
                pose *= joint.motion(q[d]);
            }
        }
        pose
    }

    /// The link's pose and the root-frame axes and origins of the actuated joints above it.
    fn axes_along_path(&self, q: &[f64], link: LinkId) -> (Isometry3<f64>, Vec<AxisInRoot>) {
        let path = &self.links[link.0].path;
        let mut axes = Vec::with_capacity(path.len());
        let mut pose = Isometry3::identity();
        for &j in path {
            let joint = &self.joints[j];
            pose *= joint.origin;
            if let Some(dof) = joint.dof {
                axes.push(AxisInRoot {
                    dof,
                    kind: joint.kind,
                    axis: pose.rotation * joint.axis.into_inner(),
                    origin: pose.translation.vector,
                });
                pose *= joint.motion(q[dof]);
            }
        }
        (pose, axes)
    }
}

/// A parsed URDF with its links indexed by name: the raw material of a [`KinematicTree`].
struct UrdfLinks<'a> {
    robot: &'a urdf_rs::Robot,
    index: HashMap<&'a str, usize>,
}

/// Which joint each link hangs from and which links hang from it, in URDF link indices.
struct Parentage {
    parent_joint: Vec<Option<usize>>,
    children: Vec<Vec<usize>>,
}

impl<'a> UrdfLinks<'a> {
    /// Indexes the links by name, refusing two links with the same name.
    fn new(robot: &'a urdf_rs::Robot) -> Result<Self> {
        let index: HashMap<&str, usize> = robot
            .links
            .iter()
            .enumerate()
            .map(|(i, l)| (l.name.as_str(), i))
            .collect();
        let urdf = Self { robot, index };
        if urdf.index.len() != robot.links.len() {
            return Err(urdf.not_a_tree("two links have the same name".into()));
        }
        Ok(urdf)
    }

    /// The error for links and joints that do not form one tree.
    fn not_a_tree(&self, detail: String) -> Error {
        Error::NotATree {
            robot: self.robot.name.clone(),
            detail,
        }
    }

    /// The URDF index of a link a joint names.
    fn find(&self, link: &str) -> Result<usize> {
        self.index
            .get(link)
            .copied()
            .ok_or_else(|| Error::UnknownLink {
                robot: self.robot.name.clone(),
                link: link.to_owned(),
            })
    }

    /// The parent joint and the children of every link, refusing a link with two parents.
    fn parentage(&self) -> Result<Parentage> {
        let robot = self.robot;
        let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
        for (j, joint) in robot.joints.iter().enumerate() {
            let parent = self.find(&joint.parent.link)?;
            let child = self.find(&joint.child.link)?;
            if let Some(other) = parent_joint[child] {
                return Err(self.not_a_tree(format!(
                    "link {} is the child of both {} and {}",
                    joint.child.link, robot.joints[other].name, joint.name
                )));
            }
            parent_joint[child] = Some(j);
            children[parent].push(child);
        }
        Ok(Parentage {
            parent_joint,
            children,
        })
    }

    /// The one link without a parent joint.
    fn root(&self, parentage: &Parentage) -> Result<usize> {
        let roots: Vec<usize> = (0..self.robot.links.len())
            .filter(|&l| parentage.parent_joint[l].is_none())
            .collect();
        match roots.as_slice() {
            [root] => Ok(*root),
            [] => Err(self.not_a_tree("no root link (the joints form a cycle)".into())),
            many => {
                let names: Vec<&str> = many
                    .iter()
                    .map(|&l| self.robot.links[l].name.as_str())
                    .collect();
                Err(self.not_a_tree(format!("several root links: {names:?}")))
            }
        }
    }

    /// URDF link indices breadth-first from the root (parents before their children), refusing
    /// links the root does not reach.
    fn breadth_first(&self, root: usize, parentage: &Parentage) -> Result<Vec<usize>> {
        let mut order = Vec::with_capacity(self.robot.links.len());
        let mut queue = VecDeque::from([root]);
        while let Some(l) = queue.pop_front() {
            order.push(l);
            queue.extend(parentage.children[l].iter().copied());
        }
        if order.len() != self.robot.links.len() {
            return Err(
                self.not_a_tree("some links are not connected to the root (a cycle)".into())
            );
        }
        Ok(order)
    }

    /// Every joint in URDF order, linking tree link indices (`new_index` maps URDF link indices
    /// to them), with its degree of freedom in file order.
    fn joints(&self, new_index: &[usize]) -> Result<Vec<Joint>> {
        let mut joints = Vec::with_capacity(self.robot.joints.len());
        let mut dof_count = 0;
        for joint in &self.robot.joints {
            let kind = self.joint_kind(joint)?;
            let axis = self.joint_axis(joint, kind)?;
            let dof = (kind != JointKind::Fixed).then(|| {
                dof_count += 1;
                dof_count - 1
            });
            joints.push(Joint {
                name: joint.name.clone(),
                kind,
                parent: LinkId(new_index[self.find(&joint.parent.link)?]),
                child: LinkId(new_index[self.find(&joint.child.link)?]),
                origin: joint_origin(joint),
                axis,
                limits: joint_limits(joint, kind),
                dof,
            });
        }
        Ok(joints)
    }

    /// A joint's type, refusing the types the kinematics do not handle.
    fn joint_kind(&self, joint: &urdf_rs::Joint) -> Result<JointKind> {
        match joint.joint_type {
            urdf_rs::JointType::Revolute => Ok(JointKind::Revolute),
            urdf_rs::JointType::Continuous => Ok(JointKind::Continuous),
            urdf_rs::JointType::Prismatic => Ok(JointKind::Prismatic),
            urdf_rs::JointType::Fixed => Ok(JointKind::Fixed),
            ref other => Err(Error::UnsupportedJoint {
                robot: self.robot.name.clone(),
                joint: joint.name.clone(),
                kind: format!("{other:?}").to_lowercase(),
            }),
        }
    }

    /// A joint's unit axis; a fixed joint's zero axis becomes x, a moving joint's is an error.
    fn joint_axis(&self, joint: &urdf_rs::Joint, kind: JointKind) -> Result<Unit<Vector3<f64>>> {
        let axis = Vector3::from(joint.axis.xyz.0);
        match Unit::try_new(axis, 1e-12) {
            Some(axis) => Ok(axis),
            None if kind == JointKind::Fixed => Ok(Vector3::x_axis()),
            None => Err(Error::ZeroAxis {
                robot: self.robot.name.clone(),
                joint: joint.name.clone(),
            }),
        }
    }
}

/// A joint's `<origin>`: its frame's pose in the parent link's frame.
fn joint_origin(joint: &urdf_rs::Joint) -> Isometry3<f64> {
    let [x, y, z] = joint.origin.xyz.0;
    let [roll, pitch, yaw] = joint.origin.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_rotation_matrix(&Rpy::new(roll, pitch, yaw).to_rotation()),
    )
}

/// A joint's `<limit>`, for the joint types that have position limits.
fn joint_limits(joint: &urdf_rs::Joint, kind: JointKind) -> Option<JointLimits> {
    matches!(kind, JointKind::Revolute | JointKind::Prismatic).then(|| JointLimits {
        lower: joint.limit.lower,
        upper: joint.limit.upper,
        velocity: joint.limit.velocity,
        effort: joint.limit.effort,
    })
}

/// Puts the joint vector in `order`, which must name exactly the actuated joints (`dofs`, joint
/// indices in file order): renumbers the joints' degrees of freedom and returns the new `dofs`.
fn reorder_dofs(
    robot: &str,
    joints: &mut [Joint],
    dofs: &[usize],
    order: &[&str],
) -> Result<Vec<usize>> {
    let actuated: Vec<&str> = dofs.iter().map(|&j| joints[j].name.as_str()).collect();
    let missing: Vec<String> = order
        .iter()
        .filter(|n| !actuated.contains(n))
        .map(|n| n.to_string())
        .collect();
    let unexpected: Vec<String> = actuated
        .iter()
        .filter(|n| !order.contains(n))
        .map(|n| n.to_string())
        .collect();
    if !missing.is_empty() || !unexpected.is_empty() || order.len() != actuated.len() {
        return Err(Error::JointOrder {
            robot: robot.to_owned(),
            missing,
            unexpected,
        });
    }
    let dofs: Vec<usize> = order
        .iter()
        .filter_map(|n| joints.iter().position(|j| j.name == *n))
        .collect();
    for (d, &j) in dofs.iter().enumerate() {
        joints[j].dof = Some(d);
    }
    Ok(dofs)
}

/// The tree's links in `order` (URDF link indices, parents first), each with its joint path from
/// the root.
fn links_in_order(
    robot: &urdf_rs::Robot,
    order: &[usize],
    parent_joint: &[Option<usize>],
    joints: &[Joint],
) -> Vec<Link> {
    let mut links: Vec<Link> = order
        .iter()
        .map(|&old| Link {
            name: robot.links[old].name.clone(),
            parent_joint: parent_joint[old],
            path: Vec::new(),
        })
        .collect();
    for l in 0..links.len() {
        if let Some(j) = links[l].parent_joint {
            let mut path = links[joints[j].parent.0].path.clone();
            path.push(j);
            links[l].path = path;
        }
    }
    links
}

#[cfg(test)]
mod tests {
    use approx::assert_relative_eq;

    use super::*;

    const TWO_LINK: &str = r#"<robot name="planar">
        <link name="base"/><link name="upper"/><link name="lower"/><link name="tool"/><link name="slider"/>
        <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
            <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
        <joint name="elbow" type="continuous"><parent link="upper"/><child link="lower"/>
            <origin xyz="0.5 0 0"/><axis xyz="0 0 1"/></joint>
        <joint name="tool_mount" type="fixed"><parent link="lower"/><child link="tool"/>
            <origin xyz="0.25 0 0"/></joint>
        <joint name="slide" type="prismatic"><parent link="base"/><child link="slider"/>
            <axis xyz="1 0 0"/><limit lower="0" upper="0.2" effort="1" velocity="1"/></joint>
    </robot>"#;

    fn tree() -> KinematicTree {
        match KinematicTree::from_urdf_str(TWO_LINK, "a test arm") {
            Ok(tree) => tree,
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn planar_arm_forward_kinematics() -> Result<()> {
        let tree = tree();
        assert_eq!(tree.dof(), 3);
        assert_eq!(
            tree.joint_names().collect::<Vec<_>>(),
            ["shoulder", "elbow", "slide"]
        );
        let tool = tree.link_id("tool")?;
        let q = [
            std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2,
            0.1,
        ];
        let pose = tree.link_pose(&q, tool)?;
        assert_relative_eq!(
            pose.translation.vector,
            Vector3::new(0.25, 0.5, 0.1),
            epsilon = 1e-12
        );
        let all = tree.all_link_poses(&q)?;
        assert_relative_eq!(all[tool.0], pose, epsilon = 1e-12);
        let slider = tree.link_id("slider")?;
        assert_relative_eq!(
            tree.link_pose(&q, slider)?.translation.vector,
            Vector3::new(0.1, 0.0, 0.0),
            epsilon = 1e-12
        );
        Ok(())
    }

    #[test]
    fn jacobian_columns_follow_the_joint_types() -> Result<()> {
        let tree = tree();
        let tool = tree.link_id("tool")?;
        let jac = tree.jacobian(&[0.0, 0.0, 0.0], tool, &Point3::origin())?;
        // Shoulder: the tool at 0.75 m along x moves along +y; angular velocity about z.
        assert_relative_eq!(jac[(1, 0)], 0.75, epsilon = 1e-12);
        assert_relative_eq!(jac[(5, 0)], 1.0, epsilon = 1e-12);
        assert_relative_eq!(jac[(1, 1)], 0.25, epsilon = 1e-12);
        // The slider is not above the tool.
        assert!(jac.column(2).iter().all(|v| *v == 0.0));
        let slider = tree.link_id("slider")?;
        let jac = tree.jacobian(&[0.0, 0.0, 0.0], slider, &Point3::origin())?;
        assert_relative_eq!(jac[(0, 2)], 1.0, epsilon = 1e-12);
        assert_relative_eq!(jac.fixed_rows::<3>(3).norm(), 0.0, epsilon = 1e-12);
        Ok(())
    }

    #[test]
    fn bad_joint_vectors_name_the_joint() {
        let tree = tree();
        let err = tree.check_limits(&[0.0, 0.0]).err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("planar takes 3 joint values (shoulder .. slide), got 2")
        );
        let err = tree
            .check_limits(&[0.0, f64::NAN, 0.0])
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("planar: joint elbow is NaN, not a finite number")
        );
        let err = tree
            .check_limits(&[1.5, 0.0, 0.0])
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("planar: joint shoulder = 1.5 is outside its limits [-1, 1]")
        );
        // Continuous joints have no limits.
        assert!(tree.check_limits(&[0.0, 100.0, 0.1]).is_ok());
        assert_eq!(
            tree.clamped(&[2.0, 100.0, -1.0]).ok(),
            Some(vec![1.0, 100.0, 0.0])
        );
    }

    #[test]
    fn explicit_joint_order_permutes_the_joint_vector() -> Result<()> {
        let robot = urdf_rs::read_from_string(TWO_LINK).map_err(|source| Error::UrdfText {
            what: "test".into(),
            source,
        })?;
        let tree = KinematicTree::from_urdf(&robot, Some(&["slide", "elbow", "shoulder"]))?;
        assert_eq!(tree.joint_index("shoulder")?, 2);
        let tool = tree.link_id("tool")?;
        let pose = tree.link_pose(&[0.0, 0.0, std::f64::consts::FRAC_PI_2], tool)?;
        assert_relative_eq!(pose.translation.y, 0.75, epsilon = 1e-12);
        let err = KinematicTree::from_urdf(&robot, Some(&["slide", "elbow", "wrist"]));
        assert!(
            matches!(err, Err(Error::JointOrder { ref missing, ref unexpected, .. })
            if missing == &["wrist"] && unexpected == &["shoulder"])
        );
        Ok(())
    }

    #[test]
    fn malformed_trees_are_refused() {
        let two_roots = r#"<robot name="r"><link name="a"/><link name="b"/></robot>"#;
        assert!(matches!(
            KinematicTree::from_urdf_str(two_roots, "x"),
            Err(Error::NotATree { .. })
        ));
        let unknown = r#"<robot name="r"><link name="a"/>
            <joint name="j" type="fixed"><parent link="a"/><child link="ghost"/></joint></robot>"#;
        assert!(matches!(
            KinematicTree::from_urdf_str(unknown, "x"),
            Err(Error::UnknownLink { ref link, .. }) if link == "ghost"
        ));
        let floating = r#"<robot name="r"><link name="a"/><link name="b"/>
            <joint name="j" type="floating"><parent link="a"/><child link="b"/></joint></robot>"#;
        assert!(matches!(
            KinematicTree::from_urdf_str(floating, "x"),
            Err(Error::UnsupportedJoint { ref kind, .. }) if kind == "floating"
        ));
    }
}
