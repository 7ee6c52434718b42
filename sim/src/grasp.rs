//! Grasps of the Allegro hand for each task object, and the hand's PD law for scripted use.
//!
//! A grasp is where the palm goes relative to the object (T_object_palm), which way it comes
//! in, and the joint targets open and closed. Closed targets lie inside the object, so that the
//! fingers stall on it and keep squeezing with the PD's torque.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use retarget::robots::AllegroJoints;

use crate::objects::{ObjectKind, ObjectSpec, Shape};

/// One grasp.
#[derive(Debug, Clone, PartialEq)]
pub struct Grasp {
    /// The palm at the grasp, in the object's frame.
    pub t_object_palm: Isometry3<f64>,
    /// The palm comes in along its own x (out of the palm) from this far back, m.
    pub approach: f64,
    pub open: AllegroJoints,
    pub closed: AllegroJoints,
}

/// Palm axes (x out of the palm, z along the fingers) given in the object frame.
fn palm_axes(x: Vector3<f64>, z: Vector3<f64>) -> UnitQuaternion<f64> {
    let y = z.cross(&x);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(
        &[x, y, z],
    )))
}

/// Fingers (index, middle, ring) and thumb, each [j0, j1, j2, j3] in rad.
fn joints(finger: [f64; 4], thumb: [f64; 4]) -> AllegroJoints {
    let mut q = [0.0; 16];
    for f in 0..3 {
        q[4 * f..4 * f + 4].copy_from_slice(&finger);
    }
    q[12..].copy_from_slice(&thumb);
    AllegroJoints(q)
}

impl Grasp {
    /// The grasp of the object's kind.
    pub fn for_object(spec: &ObjectSpec) -> Self {
        let open = joints([0.0, 0.1, 0.1, 0.1], [0.9, 0.3, 0.2, 0.2]);
        match (spec.kind, &spec.shape) {
            (ObjectKind::Bottle, Shape::Cylinder { radius, .. }) => {
                // From the side: the palm 2 cm off the bottle, the fingers wrapping around it
                // horizontally, the thumb pressing from the palm's heel. Closing pulls the
                // bottle some 7 cm along the palm into the pocket between fingers and thumb,
                // where it hangs tilted about 20° (found by a search over palm placements).
                Grasp {
                    t_object_palm: Isometry3::from_parts(
                        Translation3::new(-(radius + 0.02), 0.0, 0.035),
                        palm_axes(Vector3::x(), -Vector3::y()),
                    ),
                    approach: 0.06,
                    open: joints([0.0, 0.1, 0.1, 0.1], [0.263, 0.0, 0.0, 0.0]),
                    closed: joints([0.0, 1.6, 1.7, 1.6], [0.9, 0.3, 0.6, 0.6]),
                }
            }
            (ObjectKind::Bowl, _) => {
                // The rim between the thumb (inside) and the fingers (outside), from above.
                let rim = spec.size()[0] / 2.0;
                Grasp {
                    t_object_palm: Isometry3::from_parts(
                        Translation3::new(-rim - 0.01, 0.0, spec.size()[2] / 2.0 + 0.03),
                        palm_axes(Vector3::x(), -Vector3::z()),
                    ),
                    approach: 0.05,
                    open,
                    closed: joints([0.0, 1.0, 1.2, 1.0], [1.3, 0.8, 1.2, 1.2]),
                }
            }
            _ => {
                // The book from above at its near long edge: palm down, fingers across.
                let size = spec.size();
                Grasp {
                    t_object_palm: Isometry3::from_parts(
                        Translation3::new(0.0, -size[1] / 2.0 + 0.04, size[2] / 2.0 + 0.015),
                        palm_axes(-Vector3::z(), Vector3::y()),
                    ),
                    approach: 0.05,
                    open,
                    closed: joints([0.0, 1.2, 1.3, 1.2], [1.3, 0.8, 1.2, 1.2]),
                }
            }
        }
    }
}

/// The Allegro host PD law (as `drivers::allegro::driver` runs it at 333 Hz): normalised duty
/// `kp·clamp(q* − q, ±max_error) − kd·q̇`, clamped to `max_duty`.
#[derive(Debug, Clone, PartialEq)]
pub struct HandPd {
    pub kp: [f64; 16],
    pub kd: [f64; 16],
    pub max_error: f64,
    pub max_duty: f64,
}

impl HandPd {
    /// The driver's gains for `side`.
    pub fn allegro(side: retarget::robots::HandSide) -> Self {
        let c = drivers::allegro::driver::HandConfig::default_for(side);
        Self {
            kp: c.kp,
            kd: c.kd,
            max_error: c.max_error,
            max_duty: c.max_torque,
        }
    }

    /// Duty per joint, CAN order.
    pub fn duty(&self, target: &AllegroJoints, q: &[f64; 16], v: &[f64; 16]) -> [f64; 16] {
        std::array::from_fn(|j| {
            let error = (target.0[j] - q[j]).clamp(-self.max_error, self.max_error);
            (self.kp[j] * error - self.kd[j] * v[j]).clamp(-self.max_duty, self.max_duty)
        })
    }
}
