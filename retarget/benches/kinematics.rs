//! Forward kinematics and Jacobians of the shipped robots (the hot paths of IK retargeting).
//! Target: the Allegro's four fingertips in under 2 µs per call.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use retarget::hand::{HandPose, HandShape, HumanHand};
use retarget::robots::{AllegroHand, AllegroJoints, Finger, HandSide, XArm6, XArm6Joints};

fn kinematics(c: &mut Criterion) {
    let hand = match AllegroHand::builtin(HandSide::Right) {
        Ok(hand) => hand,
        Err(e) => panic!("{e}"),
    };
    let arm = match XArm6::builtin() {
        Ok(arm) => arm,
        Err(e) => panic!("{e}"),
    };
    let home = AllegroJoints::home();
    let q_arm = XArm6Joints([0.3, -0.4, -1.1, 0.2, 1.2, -0.7]);

    c.bench_function("allegro_fk_four_fingertips", |b| {
        b.iter(|| hand.fingertips(black_box(&home)))
    });
    c.bench_function("allegro_fingertip_jacobian_index", |b| {
        b.iter(|| hand.fingertip_jacobian(black_box(&home), Finger::Index))
    });
    c.bench_function("xarm6_fk_flange", |b| {
        b.iter(|| arm.flange_pose(black_box(&q_arm)))
    });
    c.bench_function("xarm6_jacobian_flange", |b| {
        b.iter(|| arm.flange_jacobian(black_box(&q_arm)))
    });
    let tree = arm.tree();
    c.bench_function("xarm6_all_link_poses", |b| {
        b.iter(|| tree.all_link_poses(black_box(&q_arm.0)))
    });
    let human = HumanHand::new(HandSide::Right, HandShape::default());
    let pinch = HandPose::pinch();
    c.bench_function("human_hand_24_points", |b| {
        b.iter(|| human.points(black_box(&pinch)))
    });
}

criterion_group!(benches, kinematics);
criterion_main!(benches);
