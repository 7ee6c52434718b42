//! Per-frame retargeting latency, warm-started along a smooth human trajectory (as in teleop).
//! Targets: < 100 µs for the Fingertip IK, < 200 µs for Fingertip + Midjoint. Two inputs: the
//! 30 Hz key-pose trajectory below, and `retarget::smoothness`'s 120 Hz glove-rate sequence with
//! its sensor noise (the input of the smoothness figures).

use criterion::{Criterion, criterion_group, criterion_main};
use retarget::hand::{HandPoints, HandPose, HandShape, HumanHand};
use retarget::retargeting::{DexPilotConfig, DirectConfig, IkConfig, RetargeterConfig};
use retarget::robots::{AllegroHand, HandSide};
use retarget::smoothness::{SEQUENCE_RATE_HZ, noisy_human_sequence};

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

fn configs() -> [RetargeterConfig; 4] {
    [
        RetargeterConfig::Fingertip(IkConfig::default()),
        RetargeterConfig::FingertipMidjoint(IkConfig::default()),
        RetargeterConfig::Dexpilot(DexPilotConfig::default()),
        RetargeterConfig::Direct(DirectConfig::default()),
    ]
}

fn bench_sequence(c: &mut Criterion, label: &str, frames: &[HandPoints], rate_hz: f64) {
    let hand = match AllegroHand::builtin(HandSide::Right) {
        Ok(h) => h,
        Err(e) => panic!("{e}"),
    };
    for config in configs() {
        let config = config.with_frame_rate_hz(rate_hz);
        let mut r = match config.build(hand.clone()) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        };
        let mut i = 0;
        c.bench_function(&format!("retarget_{}{label}", config.name()), |b| {
            b.iter(|| {
                i = (i + 1) % frames.len();
                r.retarget(&frames[i])
            })
        });
    }
}

fn retargeting(c: &mut Criterion) {
    bench_sequence(c, "", &frames(), 30.0);
    let human = HumanHand::new(HandSide::Right, HandShape::default());
    bench_sequence(
        c,
        "_glove_120hz",
        &noisy_human_sequence(&human),
        SEQUENCE_RATE_HZ,
    );
}

criterion_group!(benches, retargeting);
criterion_main!(benches);
