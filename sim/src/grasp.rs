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
    /// The palm's last move onto the grasp, in the palm frame (it comes in from −approach),
    /// m: along the palm's normal for most grasps.
    pub approach: Vector3<f64>,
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
        match (spec.kind, &spec.shape) {
            (ObjectKind::Bottle, Shape::Cylinder { radius, .. }) => {
                // From the side: the palm 2 cm off the bottle, the fingers wrapping around it
                // horizontally, the thumb pressing from the palm's heel. Closing pulls the
                // bottle some 7 cm along the palm into the pocket between fingers and thumb,
                // where it hangs tilted about 20° (found by a search over palm placements,
                // before the PD had the V4 hand's per-joint limits; the physics tests hold it to
                // a > 10 cm lift with them).
                Grasp {
                    t_object_palm: Isometry3::from_parts(
                        Translation3::new(-(radius + 0.02), 0.0, 0.035),
                        palm_axes(Vector3::x(), -Vector3::y()),
                    ),
                    approach: Vector3::new(0.06, 0.0, 0.0),
                    open: joints([0.0, 0.1, 0.1, 0.1], [0.263, 0.0, 0.0, 0.0]),
                    closed: joints([0.0, 1.6, 1.7, 1.6], [0.9, 0.3, 0.6, 0.6]),
                }
            }
            (ObjectKind::Bowl, _) => {
                // Palm down over the near rim, straight down onto it: the fingers hook over
                // the rim and press the inside of the wall out, the thumb the outside in.
                // Closed and lifted straight up 12 cm it lifted the bowl 10 cm tilted some 8°
                // (found by a search over palm placements and closures, started clear of the
                // bowl, before the PD had the V4 hand's per-joint limits; with them it holds
                // less: docs/simulation.md).
                Grasp {
                    t_object_palm: Isometry3::from_parts(
                        Translation3::new(-0.105, 0.0, spec.size()[2] / 2.0 + 0.045),
                        palm_axes(-Vector3::z(), Vector3::x()),
                    ),
                    approach: Vector3::new(0.1, 0.0, 0.0),
                    open: joints([0.0, 0.3, 0.2, 0.1], [0.263, 0.0, 0.0, 0.0]),
                    closed: joints([0.0, 1.6, 1.5, 1.4], [1.396, 0.6, 0.8, 0.8]),
                }
            }
            _ => {
                // The book from above, palm down over its middle, the fingers across its width
                // curling over the far long edge, the thumb on the near one. With the palm 3 cm
                // off the middle, lifted straight up 12 cm it came up 11 cm tilted some 7° (found
                // by a search over palm placements and closures, before the PD had the V4 hand's
                // per-joint limits). Turned about the width to stand on a short edge, it hangs in
                // the pinch and slides some 2.5 cm: with the palm over the middle (its weight
                // under the pinch) it stood in 58 of 100 robot demos; 1–2 cm off the middle it
                // tips out of the pinch half-way.
                let size = spec.size();
                Grasp {
                    t_object_palm: Isometry3::from_parts(
                        Translation3::new(0.0, -0.02, size[2] / 2.0 + 0.03),
                        palm_axes(-Vector3::z(), Vector3::y()),
                    ),
                    approach: Vector3::new(0.05, 0.0, 0.0),
                    open: joints([0.0, 0.1, 0.1, 0.1], [0.263, 0.0, 0.0, 0.0]),
                    closed: joints([0.0, 0.6, 1.2, 1.2], [1.396, 0.3, 1.0, 1.4]),
                }
            }
        }
    }
}

impl Grasp {
    /// The joint targets `closure` of the way from open (0) to closed (1).
    pub fn closed_by(&self, closure: f64) -> AllegroJoints {
        AllegroJoints(std::array::from_fn(|j| {
            self.open.0[j] + closure * (self.closed.0[j] - self.open.0[j])
        }))
    }
}

/// The Allegro host PD law (as `drivers::allegro::driver` runs it at 333 Hz): normalised duty
/// `kp·clamp(q* − q, ±max_error) − kd·q̇`, clamped to `max_duty` and to each joint's PWM limit
/// of the V4 hand (the official driver's per-joint clamps, 0.22–0.56 of full scale).
#[derive(Debug, Clone, PartialEq)]
pub struct HandPd {
    pub kp: [f64; 16],
    pub kd: [f64; 16],
    pub max_error: f64,
    /// Per joint, CAN order.
    pub max_duty: [f64; 16],
}

impl HandPd {
    /// The driver's gains for `side`, the V4 hand's joint limits.
    pub fn allegro(side: retarget::robots::HandSide) -> Self {
        let c = drivers::allegro::driver::HandConfig::default_for(side);
        let profile = drivers::allegro::codec::HandProfile::v4();
        Self {
            kp: c.kp,
            kd: c.kd,
            max_error: c.max_error,
            max_duty: std::array::from_fn(|j| c.max_torque.min(profile.torque_limit(j))),
        }
    }

    /// Duty per joint, CAN order.
    pub fn duty(&self, target: &AllegroJoints, q: &[f64; 16], v: &[f64; 16]) -> [f64; 16] {
        std::array::from_fn(|j| {
            let error = (target.0[j] - q[j]).clamp(-self.max_error, self.max_error);
            (self.kp[j] * error - self.kd[j] * v[j]).clamp(-self.max_duty[j], self.max_duty[j])
        })
    }
}

/// The Allegro under its driver's PD law, the palm carried where a script says: scripted grasps
/// for the physics tests, the bench and the rehearsal of task demos. Each call of
/// [`ScriptedHand::control`] is one PD period, as the driver runs it.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptedHand {
    pub pd: HandPd,
    /// N·m at full duty.
    pub torque_per_unit: f64,
    /// Scales the motors' torque (1: the real hand).
    pub strength: f64,
    /// The PD's period, s.
    pub period: f64,
}

impl ScriptedHand {
    /// The driver's PD for `side` at its 333 Hz, 0.7 N·m at full duty (the emulator's value).
    pub fn allegro(side: retarget::robots::HandSide) -> Self {
        Self {
            pd: HandPd::allegro(side),
            torque_per_unit: 0.7,
            strength: 1.0,
            period: 0.003,
        }
    }

    /// One PD period: torques toward `target` from the joints measured now, held while the
    /// palm moves (at constant speed) to `palm`.
    pub fn control(
        &self,
        world: &mut crate::World,
        target: &AllegroJoints,
        palm: &Isometry3<f64>,
    ) -> crate::Result<()> {
        let (q, v) = world.hand_joints()?;
        let duty = self.pd.duty(target, &q, &v);
        world.set_hand_torques(&duty.map(|d| d * self.torque_per_unit * self.strength));
        world.advance(self.period, Some(palm));
        Ok(())
    }
}
