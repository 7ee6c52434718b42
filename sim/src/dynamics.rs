//! The physics world in the Allegro emulator's place of joint dynamics: the torques the emulator
//! receives over CAN (as PWM duty) drive the physical fingers, the arm carries the palm, and the
//! joint angles the emulator reports are the ones the bodies took.

use std::sync::{Arc, Mutex, MutexGuard};

use drivers::allegro::emulator::JointDynamics;
use nalgebra::Isometry3;

use crate::{Error, Result, World};

/// Where the arm holds the palm now (T_world_palm); called once per emulator tick.
pub type PalmSource = Box<dyn FnMut() -> Isometry3<f64> + Send>;

/// [`JointDynamics`] backed by a shared [`World`].
///
/// The arm's pose comes in steps (the xArm emulator moves its joints on a 250 Hz tick), while
/// a real arm moves continuously: a palm that jumped to each new pose within one 1 ms step would
/// move at four times its speed for a step and stand still for three, and the fingers hanging
/// on it take those jolts (enough to shake a grasped bottle loose). So each new pose is reached
/// at constant speed over `smoothing` seconds (the arm's tick period), a tick late at most.
pub struct PhysicsJointDynamics {
    world: Arc<Mutex<World>>,
    palm: PalmSource,
    torque_per_unit: f64,
    smoothing: f64,
    /// The palm's move under way: from, to, seconds into it.
    track: (Isometry3<f64>, Isometry3<f64>, f64),
    positions: [f64; 16],
    velocities: [f64; 16],
}

impl std::fmt::Debug for PhysicsJointDynamics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PhysicsJointDynamics")
            .field("torque_per_unit", &self.torque_per_unit)
            .field("positions", &self.positions)
            .finish_non_exhaustive()
    }
}

fn lock(world: &Mutex<World>) -> MutexGuard<'_, World> {
    world
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl PhysicsJointDynamics {
    /// `torque_per_unit`: joint torque at full duty, N·m (the motor model of
    /// [`drivers::allegro::emulator::DynamicsConfig`]); `smoothing`: the period at which the
    /// palm's pose changes, s (0: none). The world must have a hand.
    pub fn new(
        world: Arc<Mutex<World>>,
        torque_per_unit: f64,
        smoothing: f64,
        palm: PalmSource,
    ) -> Result<Self> {
        let (positions, velocities, at) = {
            let world = lock(&world);
            let (p, v) = world.hand_joints()?;
            (p, v, world.palm_pose()?)
        };
        if !smoothing.is_finite() || smoothing < 0.0 {
            return Err(Error::Invalid {
                what: "the palm's smoothing period (s)",
                expected: "zero or positive",
                value: smoothing,
            });
        }
        if !torque_per_unit.is_finite() || torque_per_unit <= 0.0 {
            return Err(Error::Invalid {
                what: "the Allegro motor's torque at full duty (N·m)",
                expected: "positive",
                value: torque_per_unit,
            });
        }
        Ok(Self {
            world,
            palm,
            torque_per_unit,
            smoothing,
            track: (at, at, 0.0),
            positions,
            velocities,
        })
    }
}

impl JointDynamics for PhysicsJointDynamics {
    fn step(&mut self, duty: &[f64; 16], dt: f64) {
        let torques = duty.map(|d| d.clamp(-1.0, 1.0) * self.torque_per_unit);
        let target = (self.palm)();
        let mut world = lock(&self.world);
        let (from, to, into) = &mut self.track;
        if target != *to {
            // A new pose: from where the palm is now.
            *from = world.palm_pose().unwrap_or(*to);
            *to = target;
            *into = 0.0;
        }
        *into += dt;
        let u = if self.smoothing > 0.0 {
            (*into / self.smoothing).min(1.0)
        } else {
            1.0
        };
        let palm = from.lerp_slerp(to, u);
        world.set_hand_torques(&torques);
        world.advance(dt, Some(&palm));
        if let Ok((p, v)) = world.hand_joints() {
            self.positions = p;
            self.velocities = v;
        }
    }

    fn positions(&self) -> [f64; 16] {
        self.positions
    }

    fn velocities(&self) -> [f64; 16] {
        self.velocities
    }
}
