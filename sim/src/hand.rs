//! The Allegro hand as articulated bodies: the palm is carried by the arm (a kinematic body that
//! follows the flange), each finger link is a dynamic body built from the URDF (collision boxes and
//! masses), joined to its parent by a revolute joint with the URDF's axis and limits. The motors
//! push with joint torques (equal and opposite on the two links); the gearbox appears as the
//! rotor's reflected inertia on each link and as viscous damping in the joint, the values of the
//! emulator's own joint model ([`drivers::allegro::emulator::DynamicsConfig::allegro_v4`]).
//! Joint angles are measured from the bodies' relative rotation, as the encoders would.

use std::collections::HashMap;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use rapier3d::prelude::{
    ColliderBuilder, ColliderSet, GenericJoint, GenericJointBuilder, Group, ImpulseJointHandle,
    ImpulseJointSet, InteractionGroups, InteractionTestMode, JointAxesMask, JointAxis,
    MassProperties, RigidBodyBuilder, RigidBodyHandle, RigidBodySet, SharedShape,
};
use retarget::robots::{
    ALLEGRO_LEFT_URDF, ALLEGRO_RIGHT_URDF, AllegroHand, AllegroJoints, HandSide,
};

use crate::{Error, Result, convert};

/// Collision groups: the hand touches objects and the table, never itself.
pub(crate) const HAND: Group = Group::GROUP_1;
pub(crate) const OBJECTS: Group = Group::GROUP_2;
pub(crate) const TABLE: Group = Group::GROUP_3;

/// The physical parameters of the fingers that the URDF does not give.
#[derive(Debug, Clone, PartialEq)]
pub struct HandPhysics {
    /// The motor's reflected inertia, added to each finger link, kg·m².
    pub rotor_inertia: f64,
    /// Viscous damping in each joint (back-EMF and gear), N·m·s/rad.
    pub damping: f64,
    /// Friction coefficient of the finger and palm pads (rubber).
    pub pad_friction: f64,
    /// Radius of the rounded fingertips, m.
    pub tip_radius: f64,
}

impl Default for HandPhysics {
    fn default() -> Self {
        Self {
            rotor_inertia: 2e-4,
            damping: 0.012,
            pad_friction: 1.0,
            tip_radius: 0.012,
        }
    }
}

/// One finger joint.
#[derive(Debug, Clone)]
struct FingerJoint {
    parent: RigidBodyHandle,
    child: RigidBodyHandle,
    /// The joint frame at zero angle in the parent body's frame (URDF origin rotation).
    origin: UnitQuaternion<f64>,
    /// The rotation axis in the child's frame.
    axis: Unit<Vector3<f64>>,
    handle: ImpulseJointHandle,
}

/// The hand's bodies in a world.
#[derive(Debug, Clone)]
pub struct PhysicalHand {
    side: HandSide,
    palm: RigidBodyHandle,
    links: Vec<RigidBodyHandle>,
    /// CAN order.
    joints: Vec<FingerJoint>,
    /// Viscous damping in each joint, N·m·s/rad ([`HandPhysics::damping`]).
    damping: f64,
}

fn urdf_pose(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [r, p, w] = pose.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, p, w),
    )
}

impl PhysicalHand {
    /// Builds the hand with its palm at `t_world_palm` and the joints at `q`.
    pub(crate) fn build(
        side: HandSide,
        physics: &HandPhysics,
        t_world_palm: &Isometry3<f64>,
        q: &AllegroJoints,
        bodies: &mut RigidBodySet,
        colliders: &mut ColliderSet,
        joints: &mut ImpulseJointSet,
    ) -> Result<Self> {
        let robot = read_urdf(side)?;
        let palm = bodies
            .insert(RigidBodyBuilder::kinematic_position_based().pose(convert::pose(t_world_palm)));
        let mut builder = HandBuilder {
            side,
            physics,
            q,
            links: robot.links.iter().map(|l| (l.name.as_str(), l)).collect(),
            groups: InteractionGroups::new(HAND, OBJECTS | TABLE, InteractionTestMode::And),
            palm,
            placed: HashMap::from([(
                AllegroHand::PALM_LINK.to_string(),
                (palm, Isometry3::identity(), *t_world_palm),
            )]),
            finger_joints: HashMap::new(),
            finger_links: Vec::new(),
            bodies,
            colliders,
            joints,
        };
        builder.attach_palm()?;
        builder.place_joints(&robot.joints)?;
        let joints = builder.joints_in_can_order()?;
        Ok(Self {
            side,
            palm,
            links: builder.finger_links,
            joints,
            damping: physics.damping,
        })
    }

    pub fn side(&self) -> HandSide {
        self.side
    }

    pub(crate) fn palm(&self) -> RigidBodyHandle {
        self.palm
    }

    /// The finger links' bodies.
    pub(crate) fn links(&self) -> &[RigidBodyHandle] {
        &self.links
    }

    /// Applies joint torques (N·m, CAN order) for the next step: `+τ` on each child link about
    /// the joint axis, `−τ` on its parent, with the gearbox's viscous damping `−c·q̇` (q̇ at the
    /// step's start) added to each, as the emulator's joint model has it
    /// (`drivers::allegro::emulator`). The damping is applied here rather than as the joint's
    /// velocity motor, whose constraint row the solver built and solved at every substep (half
    /// the step's cost is the joints; the motor's row was about a tenth of the step). With the
    /// link's 2·10⁻⁴ kg·m² and 0.012 N·m·s/rad, c·dt/J = 0.06 per 1-ms step: far inside the
    /// explicit form's stability bound of 2.
    pub(crate) fn apply_torques(&self, torques: &[f64; 16], bodies: &mut RigidBodySet) {
        for &link in &self.links {
            if let Some(body) = bodies.get_mut(link) {
                body.reset_torques(false);
            }
        }
        for (joint, &tau) in self.joints.iter().zip(torques) {
            let (Some(parent), Some(child)) = (bodies.get(joint.parent), bodies.get(joint.child))
            else {
                continue;
            };
            let (axis, rate) = joint_rate(joint, parent, child);
            let torque = convert::vector(&(axis * (tau - self.damping * rate)));
            if let Some(child) = bodies.get_mut(joint.child) {
                child.add_torque(torque, true);
            }
            if let Some(parent) = bodies.get_mut(joint.parent)
                && parent.is_dynamic()
            {
                parent.add_torque(-torque, true);
            }
        }
    }

    /// How far apart the two sides of the finger joints are, m, the largest over the joints:
    /// the joint's point on the parent and on the child, which coincide in an exact revolute
    /// joint. The solver's error (its joints are constraints between free bodies, corrected over
    /// the step's substeps): the measure of whether the world's solver settings hold the hand
    /// together under a grasp's load. NaN when a body or joint is missing.
    pub(crate) fn joint_gap(&self, bodies: &RigidBodySet, joints: &ImpulseJointSet) -> f64 {
        let mut largest = 0.0f64;
        for joint in &self.joints {
            let (Some(parent), Some(child), Some(constraint)) = (
                bodies.get(joint.parent),
                bodies.get(joint.child),
                joints.get(joint.handle),
            ) else {
                return f64::NAN;
            };
            let on_parent = parent
                .position()
                .transform_point(constraint.data.local_anchor1());
            let on_child = child
                .position()
                .transform_point(constraint.data.local_anchor2());
            let gap = convert::vector3(on_parent - on_child).norm();
            if gap.is_nan() {
                return gap;
            }
            largest = largest.max(gap);
        }
        largest
    }

    /// Joint angles (rad) and velocities (rad/s), CAN order, measured from the bodies.
    pub(crate) fn measure(&self, bodies: &RigidBodySet) -> ([f64; 16], [f64; 16]) {
        let mut positions = [0.0; 16];
        let mut velocities = [0.0; 16];
        for (i, joint) in self.joints.iter().enumerate() {
            let (Some(parent), Some(child)) = (bodies.get(joint.parent), bodies.get(joint.child))
            else {
                continue;
            };
            let parent_rotation = convert::unit_quaternion(parent.rotation());
            let child_rotation = convert::unit_quaternion(child.rotation());
            let relative = (parent_rotation * joint.origin).inverse() * child_rotation;
            let q = relative.quaternion();
            let along = q.imag().dot(&joint.axis);
            let mut angle = 2.0 * along.atan2(q.w);
            if angle > std::f64::consts::PI {
                angle -= 2.0 * std::f64::consts::PI;
            } else if angle < -std::f64::consts::PI {
                angle += 2.0 * std::f64::consts::PI;
            }
            positions[i] = angle;
            velocities[i] = joint_rate(joint, parent, child).1;
        }
        (positions, velocities)
    }
}

/// A finger joint's axis in the world and its rate, rad/s (the child's spin about it relative to
/// the parent's), as the encoder and the gearbox see it.
fn joint_rate(
    joint: &FingerJoint,
    parent: &rapier3d::prelude::RigidBody,
    child: &rapier3d::prelude::RigidBody,
) -> (Vector3<f64>, f64) {
    let axis = convert::unit_quaternion(child.rotation()) * joint.axis.into_inner();
    let rate = (convert::vector3(child.angvel()) - convert::vector3(parent.angvel())).dot(&axis);
    (axis, rate)
}

/// The hand's URDF, parsed.
fn read_urdf(side: HandSide) -> Result<urdf_rs::Robot> {
    let text = match side {
        HandSide::Right => ALLEGRO_RIGHT_URDF,
        HandSide::Left => ALLEGRO_LEFT_URDF,
    };
    urdf_rs::read_from_string(text).map_err(|source| Error::Urdf {
        side: side.name(),
        source,
    })
}

/// A placed link: the body it belongs to, its pose in that body and its pose in the world.
type Placement = (RigidBodyHandle, Isometry3<f64>, Isometry3<f64>);

/// One hand being built: the URDF's links, where each placed link sits, the finger joints made
/// so far, and the world's sets that receive the bodies, colliders and joints.
struct HandBuilder<'a> {
    side: HandSide,
    physics: &'a HandPhysics,
    q: &'a AllegroJoints,
    links: HashMap<&'a str, &'a urdf_rs::Link>,
    groups: InteractionGroups,
    palm: RigidBodyHandle,
    /// Every link's body and its pose in that body.
    placed: HashMap<String, Placement>,
    finger_joints: HashMap<String, FingerJoint>,
    finger_links: Vec<RigidBodyHandle>,
    bodies: &'a mut RigidBodySet,
    colliders: &'a mut ColliderSet,
    joints: &'a mut ImpulseJointSet,
}

impl<'a> HandBuilder<'a> {
    /// The error for a part of the hand that the URDF lacks (or that we cannot build).
    fn missing(&self, what: String) -> Error {
        Error::MissingPart {
            side: self.side.name(),
            what,
        }
    }

    /// The URDF link named `name`.
    fn link(&self, name: &str) -> Result<&'a urdf_rs::Link> {
        self.links
            .get(name)
            .copied()
            .ok_or_else(|| self.missing(format!("link {name}")))
    }

    /// The palm link's collision boxes on the palm body.
    fn attach_palm(&mut self) -> Result<()> {
        let palm_urdf = self.link(AllegroHand::PALM_LINK)?;
        self.attach(palm_urdf, self.palm, &Isometry3::identity(), false);
        Ok(())
    }

    /// A link's colliders on `body` at `in_body`: a rounded pad for a fingertip, else its boxes.
    fn attach(
        &mut self,
        link: &urdf_rs::Link,
        body: RigidBodyHandle,
        in_body: &Isometry3<f64>,
        tip: bool,
    ) {
        if tip {
            self.attach_tip(link, body, in_body);
        } else {
            self.attach_boxes(link, body, in_body);
        }
    }

    /// A fingertip's ball collider with the link's mass.
    fn attach_tip(
        &mut self,
        link: &urdf_rs::Link,
        body: RigidBodyHandle,
        in_body: &Isometry3<f64>,
    ) {
        let mass = link.inertial.mass.value;
        self.colliders.insert_with_parent(
            ColliderBuilder::ball(self.physics.tip_radius as f32)
                .position(convert::pose(in_body))
                .mass(mass as f32)
                .friction(self.physics.pad_friction as f32)
                .collision_groups(self.groups),
            body,
            self.bodies,
        );
    }

    /// A link's URDF collision boxes, sharing the link's mass equally.
    fn attach_boxes(
        &mut self,
        link: &urdf_rs::Link,
        body: RigidBodyHandle,
        in_body: &Isometry3<f64>,
    ) {
        let mass = link.inertial.mass.value;
        let boxes: Vec<_> = link
            .collision
            .iter()
            .filter_map(|c| match &c.geometry {
                urdf_rs::Geometry::Box { size } => Some((urdf_pose(&c.origin), size.0)),
                _ => None,
            })
            .collect();
        let share = mass / boxes.len().max(1) as f64;
        for (origin, size) in boxes {
            let [x, y, z] = size.map(|s| (s / 2.0) as f32);
            self.colliders.insert_with_parent(
                ColliderBuilder::new(SharedShape::cuboid(x, y, z))
                    .position(convert::pose(&(in_body * origin)))
                    .mass(share as f32)
                    .friction(self.physics.pad_friction as f32)
                    .collision_groups(self.groups),
                body,
                self.bodies,
            );
        }
    }

    /// Places every joint's child link. Joints in the URDF come parent before child along each
    /// finger; sweep until all are placed, and fail when a sweep places none.
    fn place_joints(&mut self, joints: &[urdf_rs::Joint]) -> Result<()> {
        let mut pending: Vec<&urdf_rs::Joint> = joints.iter().collect();
        while !pending.is_empty() {
            let before = pending.len();
            let mut rest = Vec::new();
            for joint in pending {
                let Some(&parent) = self.placed.get(&joint.parent.link) else {
                    rest.push(joint);
                    continue;
                };
                self.place_joint(joint, parent)?;
            }
            if rest.len() == before {
                return Err(self.missing(format!(
                    "path from {} to joint {}",
                    AllegroHand::PALM_LINK,
                    rest[0].name
                )));
            }
            pending = rest;
        }
        Ok(())
    }

    /// Places the child link of `joint`, whose parent link is placed at `parent`.
    fn place_joint(&mut self, joint: &urdf_rs::Joint, parent: Placement) -> Result<()> {
        let child = self.link(&joint.child.link)?;
        let origin = urdf_pose(&joint.origin);
        match joint.joint_type {
            urdf_rs::JointType::Fixed => {
                self.place_fixed(child, parent, &origin);
                Ok(())
            }
            urdf_rs::JointType::Revolute => self.place_revolute(joint, child, parent, &origin),
            _ => Err(self.missing(format!(
                "support for joint {} of type {:?}",
                joint.name, joint.joint_type
            ))),
        }
    }

    /// A fixed joint's child rides on its parent's body (a palm-fixed link only adds a tip).
    fn place_fixed(&mut self, child: &urdf_rs::Link, parent: Placement, origin: &Isometry3<f64>) {
        let (parent_body, parent_in_body, parent_world) = parent;
        let in_body = parent_in_body * origin;
        let tip = AllegroHand::TIP_LINKS.contains(&child.name.as_str());
        if parent_body != self.palm || tip {
            self.attach(child, parent_body, &in_body, tip);
        }
        self.placed.insert(
            child.name.clone(),
            (parent_body, in_body, parent_world * origin),
        );
    }

    /// A finger joint: the child's own dynamic body at the joint's angle in `q`, joined to the
    /// parent's body by a damped revolute joint within the URDF's limits.
    fn place_revolute(
        &mut self,
        joint: &urdf_rs::Joint,
        child: &urdf_rs::Link,
        parent: Placement,
        origin: &Isometry3<f64>,
    ) -> Result<()> {
        let (parent_body, parent_in_body, parent_world) = parent;
        let index = AllegroHand::JOINT_NAMES
            .iter()
            .position(|n| *n == joint.name)
            .ok_or_else(|| self.missing(format!("joint {} in CAN order", joint.name)))?;
        let axis = Unit::new_normalize(Vector3::from(joint.axis.xyz.0));
        let angle = UnitQuaternion::from_axis_angle(&axis, self.q.0[index]);
        let world = parent_world * origin * angle;
        let body = self.insert_finger_body(&world);
        self.attach(child, body, &Isometry3::identity(), false);
        let frame1_in_parent = parent_in_body * origin;
        let generic = revolute_joint(joint, &frame1_in_parent, &axis);
        let handle = self.joints.insert(parent_body, body, generic, true);
        self.finger_joints.insert(
            joint.name.clone(),
            FingerJoint {
                parent: parent_body,
                child: body,
                origin: frame1_in_parent.rotation,
                axis,
                handle,
            },
        );
        self.finger_links.push(body);
        self.placed
            .insert(child.name.clone(), (body, Isometry3::identity(), world));
        Ok(())
    }

    /// A finger link's dynamic body at `world`, with the rotor's reflected inertia added.
    fn insert_finger_body(&mut self, world: &Isometry3<f64>) -> RigidBodyHandle {
        self.bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(convert::pose(world))
                .additional_mass_properties(MassProperties::new(
                    rapier3d::math::Vector::ZERO,
                    0.0,
                    rapier3d::math::Vector::splat(self.physics.rotor_inertia as f32),
                ))
                .can_sleep(false),
        )
    }

    /// The finger joints in CAN order, each one required.
    fn joints_in_can_order(&mut self) -> Result<Vec<FingerJoint>> {
        let mut finger_joints = std::mem::take(&mut self.finger_joints);
        AllegroHand::JOINT_NAMES
            .iter()
            .map(|name| {
                finger_joints
                    .remove(*name)
                    .ok_or_else(|| self.missing(format!("joint {name}")))
            })
            .collect::<Result<Vec<_>>>()
    }
}

/// The revolute joint model: its frame (x along `axis`) at `frame1_in_parent` on the parent
/// body and at the child body's origin, and the URDF's limits. No motor: the damping is a torque
/// ([`PhysicalHand::apply_torques`]).
fn revolute_joint(
    joint: &urdf_rs::Joint,
    frame1_in_parent: &Isometry3<f64>,
    axis: &Unit<Vector3<f64>>,
) -> GenericJoint {
    // The joint frame's x is the rotation axis.
    let align = UnitQuaternion::rotation_between(&Vector3::x(), axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
    });
    let frame1 = frame1_in_parent * Isometry3::from_parts(Translation3::identity(), align);
    let frame2 = Isometry3::from_parts(Translation3::identity(), align);
    GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
        .local_frame1(convert::pose(&frame1))
        .local_frame2(convert::pose(&frame2))
        .limits(
            JointAxis::AngX,
            [joint.limit.lower as f32, joint.limit.upper as f32],
        )
        .contacts_enabled(false)
        .build()
}
