//! The paper's task objects (§IV): a bottle wider than a human hand can enclose, a bowl (concave:
//! a compound of convex pieces) and a book, with the size, mass and friction of the real things.
//!
//! Each object's frame is at the centre of its bounding box, z up when it stands the right way
//! up, as the rig's marker models are (`simrig::scene`).

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::{ColliderBuilder, SharedShape};

use crate::convert;

/// Which object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ObjectKind {
    Bottle,
    Bowl,
    Book,
}

impl ObjectKind {
    pub const ALL: [ObjectKind; 3] = [ObjectKind::Bottle, ObjectKind::Bowl, ObjectKind::Book];

    pub fn name(self) -> &'static str {
        match self {
            ObjectKind::Bottle => "bottle",
            ObjectKind::Bowl => "bowl",
            ObjectKind::Book => "book",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// The geometry of an object.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// An upright cylinder.
    Cylinder { radius: f64, height: f64 },
    /// An open bowl: a flat bottom and a conical wall of `segments` flat plates.
    Bowl {
        bottom_radius: f64,
        rim_radius: f64,
        height: f64,
        wall: f64,
        segments: usize,
    },
    /// A box with extents (x, y, z).
    Box { size: [f64; 3] },
}

/// One task object.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSpec {
    pub kind: ObjectKind,
    pub shape: Shape,
    /// kg
    pub mass: f64,
    /// Coulomb friction coefficient of its surface (rapier averages the two surfaces').
    pub friction: f64,
}

impl ObjectSpec {
    /// A 1.5 l bottle: 12 cm across (a human hand spans about 9 cm around a cylinder), 26 cm tall,
    /// 0.6 kg with some water in it; plastic.
    pub fn bottle() -> Self {
        Self {
            kind: ObjectKind::Bottle,
            shape: Shape::Cylinder {
                radius: 0.06,
                height: 0.26,
            },
            mass: 0.6,
            friction: 0.7,
        }
    }

    /// A plastic serving bowl: 20 cm across the rim, 10 cm at the foot, 8 cm deep, 4 mm wall,
    /// 0.15 kg. (A ceramic one, 0.35 kg, hangs 45–60° from the Allegro's rim pinch here: the
    /// engine's point contacts carry no torsional friction.)
    pub fn bowl() -> Self {
        Self {
            kind: ObjectKind::Bowl,
            shape: Shape::Bowl {
                bottom_radius: 0.05,
                rim_radius: 0.1,
                height: 0.08,
                wall: 0.004,
                segments: 16,
            },
            mass: 0.15,
            friction: 0.6,
        }
    }

    /// A hardback: 24 × 17 × 3 cm, 0.5 kg.
    pub fn book() -> Self {
        Self {
            kind: ObjectKind::Book,
            shape: Shape::Box {
                size: [0.24, 0.17, 0.03],
            },
            mass: 0.5,
            friction: 0.7,
        }
    }

    pub fn of(kind: ObjectKind) -> Self {
        match kind {
            ObjectKind::Bottle => Self::bottle(),
            ObjectKind::Bowl => Self::bowl(),
            ObjectKind::Book => Self::book(),
        }
    }

    pub fn name(&self) -> &'static str {
        self.kind.name()
    }

    /// Bounding-box extents (x, y, z) in the object frame, m.
    pub fn size(&self) -> [f64; 3] {
        match self.shape {
            Shape::Cylinder { radius, height } => [2.0 * radius, 2.0 * radius, height],
            Shape::Bowl {
                rim_radius, height, ..
            } => [2.0 * rim_radius, 2.0 * rim_radius, height],
            Shape::Box { size } => size,
        }
    }

    /// Where it stands upright on the table (z = 0) at (x, y), turned by `yaw`.
    pub fn resting_at(&self, x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, self.size()[2] / 2.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        )
    }

    /// Points on its outside (object frame): the lowest of them is the object's lowest point.
    pub fn hull_points(&self) -> Vec<Point3<f64>> {
        let circle = |r: f64, z: f64, n: usize| {
            (0..n).map(move |i| {
                let a = 2.0 * PI * i as f64 / n as f64;
                Point3::new(r * a.cos(), r * a.sin(), z)
            })
        };
        match self.shape {
            Shape::Cylinder { radius, height } => circle(radius, -height / 2.0, 24)
                .chain(circle(radius, height / 2.0, 24))
                .collect(),
            Shape::Bowl {
                bottom_radius,
                rim_radius,
                height,
                ..
            } => circle(bottom_radius, -height / 2.0, 24)
                .chain(circle(rim_radius, height / 2.0, 24))
                .collect(),
            Shape::Box { size } => {
                let [x, y, z] = size.map(|s| s / 2.0);
                let mut corners = Vec::with_capacity(8);
                for sx in [-x, x] {
                    for sy in [-y, y] {
                        for sz in [-z, z] {
                            corners.push(Point3::new(sx, sy, sz));
                        }
                    }
                }
                corners
            }
        }
    }

    /// The lowest point's height above the table at `pose` (T_world_object), m.
    pub fn lowest_point(&self, pose: &Isometry3<f64>) -> f64 {
        self.hull_points()
            .iter()
            .map(|p| (pose * p).z)
            .fold(f64::INFINITY, f64::min)
    }

    /// The object's surface, for distance queries.
    pub fn surface(&self) -> Surface {
        Surface {
            shape: self.collider().build().shared_shape().clone(),
        }
    }

    /// The collider: its shape, mass (inertia from the shape) and friction.
    pub(crate) fn collider(&self) -> ColliderBuilder {
        let builder = match self.shape {
            Shape::Cylinder { radius, height } => {
                // rapier's cylinders stand along y; ours along z.
                let shape = SharedShape::cylinder((height / 2.0) as f32, radius as f32);
                ColliderBuilder::compound(vec![(
                    convert::pose(&Isometry3::rotation(Vector3::x() * FRAC_PI_2)),
                    shape,
                )])
            }
            Shape::Bowl {
                bottom_radius,
                rim_radius,
                height,
                wall,
                segments,
            } => {
                let mut parts = Vec::with_capacity(segments + 1);
                let foot = Isometry3::from_parts(
                    Translation3::new(0.0, 0.0, -height / 2.0 + wall / 2.0),
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2),
                );
                parts.push((
                    convert::pose(&foot),
                    SharedShape::cylinder((wall / 2.0) as f32, bottom_radius as f32),
                ));
                // Each plate leans out by the wall's slope; neighbours overlap a little so that
                // nothing slips between them.
                let slope = (rim_radius - bottom_radius).atan2(height);
                let length = (rim_radius - bottom_radius).hypot(height);
                let middle = (rim_radius + bottom_radius) / 2.0;
                let width = 2.0 * PI * rim_radius / segments as f64 * 1.1;
                for i in 0..segments {
                    let azimuth = 2.0 * PI * i as f64 / segments as f64;
                    // Raised by half the wall's thickness across the slope, so that its lower
                    // edge ends at the foot's level instead of below it.
                    let plate = Isometry3::from_parts(
                        Translation3::new(
                            middle * azimuth.cos(),
                            middle * azimuth.sin(),
                            wall / 2.0 * slope.sin(),
                        ),
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), azimuth)
                            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), slope),
                    );
                    parts.push((
                        convert::pose(&plate),
                        SharedShape::cuboid(
                            (wall / 2.0) as f32,
                            (width / 2.0) as f32,
                            (length / 2.0) as f32,
                        ),
                    ));
                }
                ColliderBuilder::compound(parts)
            }
            Shape::Box { size } => {
                let [x, y, z] = size.map(|s| (s / 2.0) as f32);
                ColliderBuilder::cuboid(x, y, z)
            }
        };
        builder
            .mass(self.mass as f32)
            .friction(self.friction as f32)
    }
}

/// An object's surface: signed distances of points to it (the contact and penetration measures
/// of the paper's Table 1), by parry's point projection on the collider's own shape.
#[derive(Clone)]
pub struct Surface {
    shape: SharedShape,
}

impl std::fmt::Debug for Surface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Surface").finish_non_exhaustive()
    }
}

impl Surface {
    /// The distance from `point` (world) to the surface of the object at `pose` (T_world_object),
    /// m: positive outside, negative inside (minus the penetration depth).
    pub fn signed_distance(&self, pose: &Isometry3<f64>, point: &Point3<f64>) -> f64 {
        let local = convert::point(&(pose.inverse() * point));
        // The object is a union of convex parts: inside any part is inside (as deep as the
        // deepest part it is in); outside all, the nearest part's distance.
        let parts: Vec<(rapier3d::math::Pose, &SharedShape)> = match self.shape.as_compound() {
            Some(compound) => compound.shapes().iter().map(|(p, s)| (*p, s)).collect(),
            None => vec![(rapier3d::math::Pose::IDENTITY, &self.shape)],
        };
        let mut outside = f64::INFINITY;
        let mut depth: Option<f64> = None;
        for (part_pose, shape) in parts {
            let projection = shape.project_point(&part_pose, local, false);
            let d = f64::from((projection.point - local).length());
            if projection.is_inside {
                depth = Some(depth.map_or(d, |m| m.max(d)));
            } else {
                outside = outside.min(d);
            }
        }
        depth.map_or(outside, |d| -d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_objects_are_the_size_of_the_real_ones() {
        let bottle = ObjectSpec::bottle();
        // Wider than a hand can close around (about 9 cm).
        assert!(bottle.size()[0] > 0.1);
        for spec in ObjectKind::ALL.map(ObjectSpec::of) {
            let rest = spec.resting_at(0.1, -0.2, 0.3);
            assert!(spec.lowest_point(&rest).abs() < 1e-12, "{}", spec.name());
            assert_eq!(ObjectKind::from_name(spec.name()), Some(spec.kind));
            let surface = spec.surface();
            let under = rest * Point3::new(0.0, 0.0, -spec.size()[2] / 2.0 - 0.02);
            assert!(
                (surface.signed_distance(&rest, &under) - 0.02).abs() < 1e-4,
                "{}: 2 cm under the bottom",
                spec.name()
            );
            let inside = rest * Point3::new(0.0, 0.0, -spec.size()[2] / 2.0 + 0.002);
            assert!(
                surface.signed_distance(&rest, &inside) < 0.0,
                "{}: just inside the bottom",
                spec.name()
            );
            let collider = spec.collider().build();
            assert!((f64::from(collider.mass()) - spec.mass).abs() < 1e-4);
        }
    }
}
