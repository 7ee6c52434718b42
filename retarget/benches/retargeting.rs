//! Per-frame retargeting latency, warm-started along a smooth human trajectory (as in teleop).
//! Targets: < 100 µs for the Fingertip IK, < 200 µs for Fingertip + Midjoint.

use criterion::{Criterion, criterion_group, criterion_main};
use retarget::hand::{HandPoints, HandPose, HandShape, HumanHand};
use retarget::retargeting::{DexPilotConfig, DirectConfig, IkConfig, RetargeterConfig};
use retarget::robots::{AllegroHand, HandSide};

/// 120 frames (4 s at 30 Hz) from relaxed to a power grasp to a pinch and back.
fn frames() -> Vec<HandPoints> {
    let human = HumanHand::new(HandSide::Right, HandShape::default());
    let keys = [
        HandPose::relaxed(),
        HandPose::power_grasp(1.0),
        HandPose::pinch(),
        HandPose::relaxed(),
    ];
    let mut out = Vec::new();
    for w in keys.windows(2) {
        let (a, b) = (w[0].to_array(), w[1].to_array());
        for k in 0..40 {
            let s = k as f64 / 40.0;
            let x: [f64; 20] = std::array::from_fn(|i| a[i] + s * (b[i] - a[i]));
            out.push(human.points(&HandPose::from_array(&x)));
        }
    }
    out
}

fn retargeting(c: &mut Criterion) {
    let hand = match AllegroHand::builtin(HandSide::Right) {
        Ok(h) => h,
        Err(e) => panic!("{e}"),
    };
    let frames = frames();
    for config in [
        RetargeterConfig::Fingertip(IkConfig::default()),
        RetargeterConfig::FingertipMidjoint(IkConfig::default()),
        RetargeterConfig::Dexpilot(DexPilotConfig::default()),
        RetargeterConfig::Direct(DirectConfig::default()),
    ] {
        let mut r = match config.build(hand.clone()) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        };
        let mut i = 0;
        c.bench_function(&format!("retarget_{}", config.name()), |b| {
            b.iter(|| {
                i = (i + 1) % frames.len();
                r.retarget(&frames[i])
            })
        });
    }
}

criterion_group!(benches, retargeting);
criterion_main!(benches);
