//! The physics world's cost: one 1 ms step of the table, the bottle and the Allegro hand
//! squeezing it (the hand's 16 links, contacts), and of the table and the three objects alone.
//! Real-time factor = 1 ms / the step's time.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Isometry3;
use retarget::robots::HandSide;
use sim::grasp::{Grasp, ScriptedHand};
use sim::objects::{ObjectKind, ObjectSpec};
use sim::{World, WorldConfig};

fn grasping() -> sim::Result<World> {
    let bottle = ObjectSpec::bottle();
    let grasp = Grasp::for_object(&bottle);
    let rest = bottle.resting_at(0.0, 0.0, 0.0);
    let mut world = World::new(WorldConfig::default(), &[(bottle, rest)])?;
    let palm = rest * grasp.t_object_palm;
    world.add_hand(HandSide::Right, &palm, &grasp.open)?;
    let hand = ScriptedHand::allegro(HandSide::Right);
    // Close on the bottle for half a second: the step measured below has its contacts.
    for _ in 0..167 {
        hand.control(&mut world, &grasp.closed, &palm)?;
    }
    Ok(world)
}

fn bench(c: &mut Criterion) {
    let Ok(mut world) = grasping() else {
        return;
    };
    c.bench_function("world step: hand grasping the bottle", |b| {
        b.iter(|| world.step())
    });
    let objects: Vec<(ObjectSpec, Isometry3<f64>)> = ObjectKind::ALL
        .iter()
        .enumerate()
        .map(|(i, &k)| {
            let spec = ObjectSpec::of(k);
            let pose = spec.resting_at(-0.3 + 0.3 * i as f64, 0.0, 0.0);
            (spec, pose)
        })
        .collect();
    let Ok(mut resting) = World::new(WorldConfig::default(), &objects) else {
        return;
    };
    c.bench_function("world step: three objects resting", |b| {
        b.iter(|| resting.step())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
