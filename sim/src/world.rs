//! The physics world: a table, the task objects, the hand; a fixed step on a simulated clock.

use nalgebra::{Isometry3, Point3, Vector3};
use rapier3d::prelude::{
    ColliderBuilder, InteractionGroups, InteractionTestMode, PhysicsWorld, RigidBodyBuilder,
    RigidBodyHandle, SharedShape,
};
use retarget::robots::{AllegroJoints, HandSide};

use crate::hand::{HAND, HandPhysics, OBJECTS, PhysicalHand, TABLE};
use crate::objects::ObjectSpec;
use crate::{Error, Result, convert};

/// How the world is stepped and what it is made of.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldConfig {
    /// The fixed step, s (1 ms: the Allegro emulator's tick, 1 kHz).
    pub dt: f64,
    /// The solver's substeps per step (rapier's `num_solver_iterations`: each substep solves the
    /// joints and contacts once and integrates). 8 by default: the finger joints part by at most
    /// 0.2 mm under a grasp ([`World::hand_joint_gap`]; 16 gave 0.06 mm at twice the cost, and
    /// the same outcome in 87 of 90 evaluated replays: docs/simulation.md).
    pub solver_iterations: usize,
    /// The table top's extents (x, y), m, centred on the world origin; its surface is z = 0.
    pub table_size: [f64; 2],
    /// Friction of the table top (laminate).
    pub table_friction: f64,
    /// How far below the table top the floor is, m: an object pushed off the table lands there
    /// (and the task fails, [`crate::tasks::Criteria::below_table`]) instead of falling forever.
    pub floor_depth: f64,
    pub hand: HandPhysics,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            dt: 0.001,
            solver_iterations: 8,
            table_size: [1.6, 1.2],
            table_friction: 0.5,
            floor_depth: 0.75,
            hand: HandPhysics::default(),
        }
    }
}

/// One object in the world.
#[derive(Debug, Clone)]
struct Body {
    spec: ObjectSpec,
    handle: RigidBodyHandle,
}

/// One of the hand's collision shapes where it is: what a camera sees of the hand.
#[derive(Debug, Clone, PartialEq)]
pub enum HandPart {
    /// A box (the palm's, a finger link's): T_world_box at its centre, and its edge lengths, m.
    Box {
        pose: Isometry3<f64>,
        size: [f64; 3],
    },
    /// A rounded fingertip: its centre (world) and radius, m.
    Tip { centre: Point3<f64>, radius: f64 },
}

/// Which of the hand's parts a contact is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PartKind {
    /// The palm's boxes (carried by the arm).
    Palm,
    /// A finger link's box.
    Link,
    /// A fingertip's ball.
    Tip,
}

/// Where the hand touches an object at the end of the last step, as the engine resolved it: one
/// per touching pair of a hand collider and the object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandContact {
    pub part: PartKind,
    /// The hand's collider (the same for the world's life): tells two fingertips apart.
    pub collider: u32,
    /// How far the part is inside the object at its deepest point, m (0 where it only touches).
    pub depth: f64,
    /// The normal force the contact applied over the step, N (the solver's impulse / dt).
    pub force: f64,
}

/// The simulated tabletop. Nothing in it reads the wall clock: its time is `steps × dt`.
pub struct World {
    physics: PhysicsWorld,
    config: WorldConfig,
    steps: u64,
    objects: Vec<Body>,
    hand: Option<PhysicalHand>,
    torques: [f64; 16],
    palm: Isometry3<f64>,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("time", &self.time())
            .field("objects", &self.objects)
            .field("hand", &self.hand.as_ref().map(PhysicalHand::side))
            .finish_non_exhaustive()
    }
}

/// A fixed `shape` at height `z` (m) touching the hand and the objects: the table, the floor.
fn fixed_shape(physics: &mut PhysicsWorld, shape: SharedShape, z: f64, friction: f64) {
    let body = physics.bodies.insert(
        RigidBodyBuilder::fixed().translation(rapier3d::math::Vector::new(0.0, 0.0, z as f32)),
    );
    physics.colliders.insert_with_parent(
        ColliderBuilder::new(shape)
            .friction(friction as f32)
            .collision_groups(InteractionGroups::new(
                TABLE,
                HAND | OBJECTS,
                InteractionTestMode::And,
            )),
        body,
        &mut physics.bodies,
    );
}

impl World {
    /// A table with `objects` at their poses (T_world_object) and no hand.
    pub fn new(config: WorldConfig, objects: &[(ObjectSpec, Isometry3<f64>)]) -> Result<Self> {
        if !config.dt.is_finite() || config.dt <= 0.0 || config.dt > 0.002 {
            return Err(Error::Invalid {
                what: "the physics step (s)",
                expected: "in (0, 0.002] (at least 500 Hz)",
                value: config.dt,
            });
        }
        let mut physics = PhysicsWorld::new();
        physics.gravity = rapier3d::math::Vector::new(0.0, 0.0, -9.81);
        physics.integration_parameters.dt = config.dt as f32;
        physics.integration_parameters.num_solver_iterations = config.solver_iterations.max(1);
        // Objects are decimetres across: tolerances scale with this.
        physics.integration_parameters.length_unit = 0.1;

        if !config.floor_depth.is_finite() || config.floor_depth <= 0.05 {
            return Err(Error::Invalid {
                what: "the floor's depth below the table top (m)",
                expected: "more than the table's 5 cm thickness",
                value: config.floor_depth,
            });
        }
        let [tx, ty] = config.table_size.map(|s| s / 2.0);
        let friction = config.table_friction;
        let table = SharedShape::cuboid(tx as f32, ty as f32, 0.025);
        fixed_shape(&mut physics, table, -0.025, friction);
        // The floor, `floor_depth` below the table top and without end: a tipped bottle rolls
        // (rapier has no rolling resistance) and once rolled off a 10-m floor it fell for ever.
        let floor = SharedShape::halfspace(rapier3d::math::Vector::new(0.0, 0.0, 1.0));
        fixed_shape(&mut physics, floor, -config.floor_depth, friction);
        let mut bodies = Vec::with_capacity(objects.len());
        for (spec, pose) in objects {
            let handle = physics.bodies.insert(
                RigidBodyBuilder::dynamic()
                    .pose(convert::pose(pose))
                    .can_sleep(false),
            );
            physics.colliders.insert_with_parent(
                spec.collider().collision_groups(InteractionGroups::new(
                    OBJECTS,
                    HAND | OBJECTS | TABLE,
                    InteractionTestMode::And,
                )),
                handle,
                &mut physics.bodies,
            );
            bodies.push(Body {
                spec: spec.clone(),
                handle,
            });
        }
        Ok(Self {
            physics,
            config,
            steps: 0,
            objects: bodies,
            hand: None,
            torques: [0.0; 16],
            palm: Isometry3::identity(),
        })
    }

    /// Adds the Allegro hand with its palm at `t_world_palm` and its joints at `q`.
    pub fn add_hand(
        &mut self,
        side: HandSide,
        t_world_palm: &Isometry3<f64>,
        q: &AllegroJoints,
    ) -> Result<()> {
        let p = &mut self.physics;
        let hand = PhysicalHand::build(
            side,
            &self.config.hand,
            t_world_palm,
            q,
            &mut p.bodies,
            &mut p.colliders,
            &mut p.impulse_joints,
        )?;
        self.hand = Some(hand);
        self.palm = *t_world_palm;
        Ok(())
    }

    pub fn config(&self) -> &WorldConfig {
        &self.config
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.steps as f64 * self.config.dt
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The objects, in the order they were given.
    pub fn objects(&self) -> impl Iterator<Item = &ObjectSpec> {
        self.objects.iter().map(|b| &b.spec)
    }

    fn object(&self, index: usize) -> Result<&rapier3d::prelude::RigidBody> {
        self.objects
            .get(index)
            .and_then(|b| self.physics.bodies.get(b.handle))
            .ok_or(Error::NoObject {
                index,
                count: self.objects.len(),
            })
    }

    /// T_world_object of object `index`.
    pub fn object_pose(&self, index: usize) -> Result<Isometry3<f64>> {
        Ok(convert::isometry(self.object(index)?.position()))
    }

    /// Every object's pose, in order.
    pub fn object_poses(&self) -> Vec<Isometry3<f64>> {
        (0..self.objects.len())
            .filter_map(|i| self.object_pose(i).ok())
            .collect()
    }

    /// Linear (m/s) and angular (rad/s) velocity of object `index`.
    pub fn object_velocity(&self, index: usize) -> Result<(Vector3<f64>, Vector3<f64>)> {
        let body = self.object(index)?;
        Ok((
            convert::vector3(body.linvel()),
            convert::vector3(body.angvel()),
        ))
    }

    /// Sets object `index` at `pose`, at rest (a new episode's start).
    pub fn place_object(&mut self, index: usize, pose: &Isometry3<f64>) -> Result<()> {
        let count = self.objects.len();
        let body = self
            .objects
            .get(index)
            .and_then(|b| self.physics.bodies.get_mut(b.handle))
            .ok_or(Error::NoObject { index, count })?;
        body.set_position(convert::pose(pose), true);
        body.set_linvel(rapier3d::math::Vector::ZERO, true);
        body.set_angvel(rapier3d::math::Vector::ZERO, true);
        Ok(())
    }

    /// The palm's pose (T_world_palm) at the end of the last step.
    pub fn palm_pose(&self) -> Result<Isometry3<f64>> {
        let hand = self.hand.as_ref().ok_or(Error::NoHand)?;
        let body = self.physics.bodies.get(hand.palm()).ok_or(Error::NoHand)?;
        Ok(convert::isometry(body.position()))
    }

    /// The hand's collision shapes (the palm's and the finger links' boxes, the fingertips'
    /// balls) where they are at the end of the last step; none without a hand.
    pub fn hand_parts(&self) -> Vec<HandPart> {
        let Some(hand) = &self.hand else {
            return Vec::new();
        };
        let bodies = std::iter::once(hand.palm()).chain(hand.links().iter().copied());
        let colliders = bodies
            .filter_map(|b| self.physics.bodies.get(b))
            .flat_map(|b| b.colliders().iter())
            .filter_map(|&c| self.physics.colliders.get(c));
        let mut parts = Vec::new();
        for collider in colliders {
            let pose = convert::isometry(collider.position());
            let shape = collider.shape();
            if let Some(cuboid) = shape.as_cuboid() {
                let half = convert::vector3(cuboid.half_extents);
                parts.push(HandPart::Box {
                    pose,
                    size: [2.0 * half.x, 2.0 * half.y, 2.0 * half.z],
                });
            } else if let Some(ball) = shape.as_ball() {
                parts.push(HandPart::Tip {
                    centre: Point3::from(pose.translation.vector),
                    radius: f64::from(ball.radius),
                });
            }
        }
        parts
    }

    /// Joint angles (rad) and velocities (rad/s) of the hand, CAN order.
    pub fn hand_joints(&self) -> Result<([f64; 16], [f64; 16])> {
        let hand = self.hand.as_ref().ok_or(Error::NoHand)?;
        Ok(hand.measure(&self.physics.bodies))
    }

    /// The largest gap between the two sides of a finger joint, m (the solver's error: see
    /// [`WorldConfig::solver_iterations`]); NaN when it cannot be measured.
    pub fn hand_joint_gap(&self) -> Result<f64> {
        let hand = self.hand.as_ref().ok_or(Error::NoHand)?;
        Ok(hand.joint_gap(&self.physics.bodies, &self.physics.impulse_joints))
    }

    /// Where the hand touches object `index` at the end of the last step (none without a hand).
    pub fn hand_contacts(&self, index: usize) -> Result<Vec<HandContact>> {
        let object = self.object(index)?;
        let Some(hand) = &self.hand else {
            return Ok(Vec::new());
        };
        let mut contacts = Vec::new();
        for &mine in object.colliders() {
            for pair in self.physics.contact_pairs_with(mine) {
                if !pair.has_any_active_contact() {
                    continue;
                }
                let other = if pair.collider1 == mine {
                    pair.collider2
                } else {
                    pair.collider1
                };
                let Some(collider) = self.physics.colliders.get(other) else {
                    continue;
                };
                let part = match collider.parent() {
                    Some(body) if body == hand.palm() => PartKind::Palm,
                    Some(body) if hand.links().contains(&body) => {
                        if collider.shape().as_ball().is_some() {
                            PartKind::Tip
                        } else {
                            PartKind::Link
                        }
                    }
                    // The table, another object.
                    _ => continue,
                };
                // The deepest point; a NaN distance stays NaN (a fault, not a touch).
                let deepest = pair
                    .manifolds()
                    .iter()
                    .flat_map(|m| m.points.iter())
                    .map(|p| f64::from(p.dist))
                    .fold(f64::INFINITY, |a, d| {
                        if a.is_nan() || d.is_nan() {
                            f64::NAN
                        } else {
                            a.min(d)
                        }
                    });
                contacts.push(HandContact {
                    part,
                    collider: other.into_raw_parts().0,
                    depth: if deepest.is_nan() {
                        f64::NAN
                    } else {
                        (-deepest).max(0.0)
                    },
                    force: f64::from(pair.total_impulse_magnitude()) / self.config.dt,
                });
            }
        }
        Ok(contacts)
    }

    /// The motors' torques of the next step (N·m, CAN order), as last set.
    pub fn hand_torques(&self) -> [f64; 16] {
        self.torques
    }

    /// The motors' torques (N·m, CAN order), held until changed.
    pub fn set_hand_torques(&mut self, torques: &[f64; 16]) {
        self.torques = *torques;
    }

    /// Where the arm carries the palm: it moves there over the next step.
    pub fn move_palm(&mut self, t_world_palm: &Isometry3<f64>) {
        self.palm = *t_world_palm;
    }

    /// One fixed step.
    pub fn step(&mut self) {
        if let Some(hand) = &self.hand {
            hand.apply_torques(&self.torques, &mut self.physics.bodies);
            if let Some(palm) = self.physics.bodies.get_mut(hand.palm()) {
                palm.set_next_kinematic_position(convert::pose(&self.palm));
            }
        }
        self.physics.step();
        self.steps += 1;
    }

    /// Steps for `duration` seconds (rounded to whole steps), the palm moving from where it is to
    /// `t_world_palm` at constant speed. Returns the number of steps taken.
    pub fn advance(&mut self, duration: f64, t_world_palm: Option<&Isometry3<f64>>) -> u64 {
        let n = (duration / self.config.dt).round().max(0.0) as u64;
        let from = self.palm;
        for i in 1..=n {
            if let Some(to) = t_world_palm {
                let u = i as f64 / n as f64;
                self.palm = from.lerp_slerp(to, u);
            }
            self.step();
        }
        n
    }
}
