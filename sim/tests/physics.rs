//! Physics sanity: objects rest on the table, an Allegro power grasp lifts the bottle and holds
//! it, a weak one drops it, and the world is deterministic.

use nalgebra::{Isometry3, Translation3};
use retarget::robots::{AllegroJoints, HandSide};
use sim::grasp::{Grasp, ScriptedHand};
use sim::objects::{ObjectKind, ObjectSpec};
use sim::tasks::tilt;
use sim::{PartKind, World, WorldConfig};

struct Trial {
    world: World,
    hand: ScriptedHand,
    /// The object's trajectory (t, T_world_object).
    trajectory: Vec<(f64, Isometry3<f64>)>,
    /// The largest gap in a finger joint so far, m ([`World::hand_joint_gap`]).
    joint_gap: f64,
}

impl Trial {
    fn new(spec: &ObjectSpec, grasp: &Grasp, strength: f64) -> sim::Result<Self> {
        Self::in_world(WorldConfig::default(), spec, grasp, strength)
    }

    fn in_world(
        config: WorldConfig,
        spec: &ObjectSpec,
        grasp: &Grasp,
        strength: f64,
    ) -> sim::Result<Self> {
        let rest = spec.resting_at(0.0, 0.0, 0.0);
        let mut world = World::new(config, &[(spec.clone(), rest)])?;
        let palm = rest * grasp.t_object_palm * Translation3::from(-grasp.approach);
        world.add_hand(HandSide::Right, &palm, &grasp.open)?;
        Ok(Self {
            world,
            hand: ScriptedHand {
                strength,
                ..ScriptedHand::allegro(HandSide::Right)
            },
            trajectory: Vec::new(),
            joint_gap: 0.0,
        })
    }

    /// Moves the palm to `to` over `duration` s while the PD drives the joints to `target`.
    fn phase(
        &mut self,
        target: &AllegroJoints,
        to: &Isometry3<f64>,
        duration: f64,
    ) -> sim::Result<()> {
        let from = self.world.palm_pose()?;
        let n = (duration / self.hand.period).round() as usize;
        for i in 1..=n {
            let u = i as f64 / n as f64;
            let palm = from.lerp_slerp(to, u);
            self.hand.control(&mut self.world, target, &palm)?;
            self.trajectory
                .push((self.world.time(), self.world.object_pose(0)?));
            let gap = self.world.hand_joint_gap()?;
            // A NaN stays: f64::max would drop it.
            self.joint_gap = if self.joint_gap.is_nan() || gap.is_nan() {
                f64::NAN
            } else {
                self.joint_gap.max(gap)
            };
        }
        Ok(())
    }

    /// Approach, close, lift by `lift`, hold for `hold` s.
    fn grasp_and_lift(
        &mut self,
        spec: &ObjectSpec,
        grasp: &Grasp,
        lift: f64,
        hold: f64,
    ) -> sim::Result<()> {
        let rest = spec.resting_at(0.0, 0.0, 0.0);
        let at = rest * grasp.t_object_palm;
        self.phase(&grasp.open, &at, 1.0)?;
        self.phase(&grasp.closed, &at, 1.0)?;
        let up = Isometry3::translation(0.0, 0.0, lift) * at;
        self.phase(&grasp.closed, &up, 1.0)?;
        self.phase(&grasp.closed, &up, hold)
    }

    /// The object's height now over its height at the start, m.
    fn rise(&self) -> f64 {
        match (self.trajectory.first(), self.trajectory.last()) {
            (Some(first), Some(last)) => last.1.translation.z - first.1.translation.z,
            _ => 0.0,
        }
    }
}

#[test]
fn the_objects_rest_stably_on_the_table() -> sim::Result<()> {
    for kind in ObjectKind::ALL {
        let spec = ObjectSpec::of(kind);
        let rest = spec.resting_at(0.1, -0.05, 0.4);
        let mut world = World::new(WorldConfig::default(), &[(spec.clone(), rest)])?;
        world.advance(2.0, None);
        let pose = world.object_pose(0)?;
        let moved = (pose.translation.vector - rest.translation.vector).norm();
        let turned = pose.rotation.angle_to(&rest.rotation);
        let (v, _) = world.object_velocity(0)?;
        let name = spec.name();
        assert!(moved < 1e-3, "{name}: moved {moved} m");
        assert!(turned < 0.5f64.to_radians(), "{name}: turned {turned} rad");
        assert!(v.norm() < 1e-3, "{name}: still moving at {} m/s", v.norm());
    }
    Ok(())
}

#[test]
fn an_allegro_power_grasp_lifts_the_bottle_and_holds_it_for_5_s() -> sim::Result<()> {
    let bottle = ObjectSpec::bottle();
    let grasp = Grasp::for_object(&bottle);
    let mut trial = Trial::new(&bottle, &grasp, 1.0)?;
    // The palm rises 14 cm: the bottle settles some 3 cm lower in the hand as it comes off the
    // table and tilts in the wrap.
    trial.grasp_and_lift(&bottle, &grasp, 0.14, 5.0)?;
    let rise = trial.rise();
    let end = trial.world.object_pose(0)?;
    eprintln!(
        "bottle rose {rise:.4} m, tilt {:.1}°",
        tilt(&end).to_degrees()
    );
    assert!(rise > 0.1, "the bottle rose only {rise} m");
    // Held the whole 5 s (from 3 s on): no slipping down.
    let held: Vec<f64> = trial
        .trajectory
        .iter()
        .filter(|(t, _)| *t > 3.05)
        .map(|(_, p)| p.translation.z)
        .collect();
    assert!(held.len() > 1600, "{} samples of the hold", held.len());
    let slip = held[0] - held[held.len() - 1];
    assert!(slip < 0.005, "slipped {slip} m while held");
    assert!(
        tilt(&end) < 30f64.to_radians(),
        "the bottle hangs at {} rad",
        tilt(&end)
    );
    Ok(())
}

/// What the engine reports of the hand's touches: nothing while the open hand waits 2 cm off
/// the bottle; in the closed power grasp, lifted, several fingertips and other parts pressing
/// with a grip that carries the bottle's weight, none of them far inside it.
#[test]
fn the_grasp_touches_the_bottle_with_its_fingertips_and_holds_its_weight() -> sim::Result<()> {
    let bottle = ObjectSpec::bottle();
    let grasp = Grasp::for_object(&bottle);
    let mut trial = Trial::new(&bottle, &grasp, 1.0)?;
    trial.world.advance(0.05, None);
    assert_eq!(trial.world.hand_contacts(0)?, Vec::new());
    trial.grasp_and_lift(&bottle, &grasp, 0.14, 0.5)?;
    let contacts = trial.world.hand_contacts(0)?;
    let tips: std::collections::BTreeSet<u32> = contacts
        .iter()
        .filter(|c| c.part == PartKind::Tip)
        .map(|c| c.collider)
        .collect();
    assert!(tips.len() >= 2, "{contacts:?}");
    let force: f64 = contacts.iter().map(|c| c.force).sum();
    let weight = bottle.mass * 9.81;
    assert!(
        force > weight,
        "grip {force} N for a {weight} N bottle: {contacts:?}"
    );
    for c in &contacts {
        assert!(c.depth.is_finite() && c.depth < 0.005, "{c:?}");
        assert!(c.force.is_finite() && c.force >= 0.0, "{c:?}");
    }
    // The torques the hand's PD last set are what the world applies.
    assert!(trial.world.hand_torques().iter().any(|t| t.abs() > 0.01));
    // No such object.
    assert!(trial.world.hand_contacts(1).is_err());
    Ok(())
}

/// The solver's substeps hold the hand's joints together: over the bottle's power grasp and a
/// 2-s hold, lifted, no finger joint's two sides part by more than 0.25 mm (each link is a free
/// body that the joint constrains; the gap is the error the substeps leave: measured 61 µm with
/// 16, 77 µm with 12, 202 µm with the default 8, 607 µm with 6, 1.0 mm with 4). Fewer substeps
/// part them further.
#[test]
fn the_finger_joints_hold_together_under_the_grasp() -> sim::Result<()> {
    let bottle = ObjectSpec::bottle();
    let grasp = Grasp::for_object(&bottle);
    let gap = |solver_iterations| -> sim::Result<f64> {
        let config = WorldConfig {
            solver_iterations,
            ..WorldConfig::default()
        };
        let mut trial = Trial::in_world(config, &bottle, &grasp, 1.0)?;
        trial.grasp_and_lift(&bottle, &grasp, 0.14, 2.0)?;
        assert!(
            trial.rise() > 0.1,
            "{solver_iterations} substeps: not lifted"
        );
        Ok(trial.joint_gap)
    };
    let default = gap(WorldConfig::default().solver_iterations)?;
    let few = gap(4)?;
    eprintln!(
        "largest joint gap: {:.1} µm (4 substeps: {:.1} µm)",
        default * 1e6,
        few * 1e6
    );
    assert!(default < 2.5e-4, "a finger joint parted by {default} m");
    assert!(
        few > default,
        "4 substeps: {few} m, the default: {default} m"
    );
    Ok(())
}

#[test]
fn a_weak_grasp_drops_the_bottle() -> sim::Result<()> {
    let bottle = ObjectSpec::bottle();
    let grasp = Grasp::for_object(&bottle);
    // Too weak from the start: it never comes up.
    let mut weak = Trial::new(&bottle, &grasp, 0.05)?;
    weak.grasp_and_lift(&bottle, &grasp, 0.14, 1.0)?;
    assert!(
        weak.rise() < 0.02,
        "a 5 % grasp lifted the bottle {} m",
        weak.rise()
    );
    // Held, then the motors weaken to 10 %: it slips out and falls back to the table.
    let mut held = Trial::new(&bottle, &grasp, 1.0)?;
    held.grasp_and_lift(&bottle, &grasp, 0.14, 0.5)?;
    assert!(held.rise() > 0.1, "not lifted: {} m", held.rise());
    held.hand.strength = 0.1;
    let up = held.world.palm_pose()?;
    held.phase(&grasp.closed, &up, 2.0)?;
    assert!(
        held.rise() < 0.02,
        "a 10 % grip still holds the bottle {} m up",
        held.rise()
    );
    Ok(())
}

#[test]
fn the_same_inputs_give_bit_identical_trajectories() -> sim::Result<()> {
    let run = || -> sim::Result<Vec<u64>> {
        let bottle = ObjectSpec::bottle();
        let grasp = Grasp::for_object(&bottle);
        let mut trial = Trial::new(&bottle, &grasp, 1.0)?;
        trial.grasp_and_lift(&bottle, &grasp, 0.05, 0.5)?;
        let (q, _) = trial.world.hand_joints()?;
        let mut bits: Vec<u64> = q.iter().map(|v| v.to_bits()).collect();
        for (t, p) in &trial.trajectory {
            bits.push(t.to_bits());
            bits.extend(p.translation.vector.iter().map(|v| v.to_bits()));
            bits.extend(p.rotation.coords.iter().map(|v| v.to_bits()));
        }
        Ok(bits)
    };
    let (a, b) = (run()?, run()?);
    assert!(a.len() > 1000);
    assert!(a == b, "two runs of the same script differ");
    Ok(())
}
