//! Retargeting accuracy on synthetic human hands: fingertip error after each method (mean, p95),
//! and the joint limits on every frame.

use retarget::fit::HandFit;
use retarget::hand::{HandPoint, HandPose, HandShape, HumanHand};
use retarget::retargeting::{
    DexPilotConfig, DirectConfig, IkConfig, RetargeterConfig, human_in_palm,
};
use retarget::robots::{AllegroHand, Finger, HandSide};
use retarget::smoothness::{SEQUENCE_RATE_HZ, human_sequence, measure, noisy_human_sequence};

/// A seeded xorshift generator: the same hands every run.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn random_pose(rng: &mut Rng) -> HandPose {
    let mut a = [0.0; 20];
    for (i, v) in a.iter_mut().enumerate() {
        let r = if i < 4 {
            HandPose::THUMB_RANGES[i]
        } else {
            HandPose::FINGER_RANGES[(i - 4) % 4]
        };
        // Mostly inside the comfortable middle of each range.
        *v = r.lower + (r.upper - r.lower) * (0.15 + 0.7 * rng.uniform());
    }
    HandPose::from_array(&a)
}

/// 400 frames moving smoothly through 20 random postures.
fn trajectory() -> Vec<HandPose> {
    let mut rng = Rng(0x5EED_1234_ABCD_0001);
    let keys: Vec<HandPose> = (0..21).map(|_| random_pose(&mut rng)).collect();
    let mut frames = Vec::new();
    for w in keys.windows(2) {
        let (a, b) = (w[0].to_array(), w[1].to_array());
        for k in 0..20 {
            let s = k as f64 / 20.0;
            let mut x = [0.0; 20];
            for i in 0..20 {
                x[i] = a[i] + s * (b[i] - a[i]);
            }
            frames.push(HandPose::from_array(&x));
        }
    }
    frames
}

fn percentile(values: &mut [f64], q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    values[((values.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn fingertip_error_of_every_method() {
    let human = HumanHand::new(HandSide::Right, HandShape::default());
    let allegro = AllegroHand::builtin(HandSide::Right).unwrap_or_else(|e| panic!("{e}"));
    let frames: Vec<_> = trajectory().iter().map(|p| human.points(p)).collect();
    let methods = [
        RetargeterConfig::Direct(DirectConfig::default()),
        RetargeterConfig::Fingertip(IkConfig::default()),
        RetargeterConfig::FingertipMidjoint(IkConfig::default()),
        RetargeterConfig::Dexpilot(DexPilotConfig::default()),
    ];
    let scale = IkConfig::default().scale;
    println!(
        "fingertip error against the human fingertips scaled by {scale} ({} frames):",
        frames.len()
    );
    println!(
        "{:<20} {:>10} {:>10} {:>10}",
        "method", "mean (mm)", "p95 (mm)", "max (mm)"
    );
    let mut means = Vec::new();
    for config in methods {
        let mut retargeter = config
            .build(allegro.clone())
            .unwrap_or_else(|e| panic!("{e}"));
        let outputs = retargeter
            .retarget_all(&frames)
            .unwrap_or_else(|e| panic!("{}: {e}", config.name()));
        let mut errors = Vec::new();
        for (frame, out) in frames.iter().zip(&outputs) {
            allegro
                .check_limits(&out.joints)
                .unwrap_or_else(|e| panic!("{}: {e}", config.name()));
            let target = human_in_palm(HandSide::Right, frame, scale);
            let tips = allegro
                .fingertips(&out.joints)
                .unwrap_or_else(|e| panic!("{e}"));
            for (finger, point) in [
                (Finger::Index, HandPoint::SecondTip),
                (Finger::Middle, HandPoint::ThirdTip),
                (Finger::Ring, HandPoint::FourthTip),
                (Finger::Thumb, HandPoint::FirstTip),
            ] {
                errors.push((tips.get(finger).coords - target[point as usize]).norm() * 1000.0);
            }
        }
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let p95 = percentile(&mut errors, 0.95);
        let max = percentile(&mut errors, 1.0);
        println!("{:<20} {mean:>10.2} {p95:>10.2} {max:>10.2}", config.name());
        means.push((config.name(), mean));
    }
    // The fingertip baseline minimises exactly this error: it must be the best of the four.
    let fingertip = means
        .iter()
        .find(|(n, _)| *n == "fingertip")
        .map_or(f64::MAX, |m| m.1);
    for (name, mean) in &means {
        assert!(
            fingertip <= *mean + 1e-9,
            "{name} beats fingertip IK on its own objective"
        );
    }
    assert!(fingertip < 15.0, "fingertip IK mean error {fingertip} mm");
}

/// Issue 24: an operator whose hand is 1.3 × the nominal one no longer aborts a run at frame 0:
/// without a fit every frame is a counted best fit (strict mode keeps the refusal); with the fit
/// calibrated from a flat hand, none fails, and the position IK stays within the URDF velocity
/// limit on the smooth and the noisy sequence.
#[test]
fn a_bigger_operator_is_fitted_and_the_position_ik_keeps_its_velocity_limits() {
    let allegro = AllegroHand::builtin(HandSide::Right).unwrap_or_else(|e| panic!("{e}"));
    let big = HumanHand::new(HandSide::Right, HandShape::default().scaled(1.3));
    let frames = human_sequence(&big);
    for config in [
        RetargeterConfig::Fingertip(IkConfig::default()),
        RetargeterConfig::FingertipMidjoint(IkConfig::default()),
    ] {
        let mut r = config
            .build(allegro.clone())
            .unwrap_or_else(|e| panic!("{e}"));
        let outputs = r.retarget_all(&frames).unwrap_or_else(|e| panic!("{e}"));
        assert!(outputs[0].fit_failed, "{:?}", outputs[0]);
        let failed = outputs.iter().filter(|o| o.fit_failed).count();
        assert_eq!(r.fit_failures(), failed);
        let mut strict = config
            .clone()
            .with_strict(true)
            .build(allegro.clone())
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(strict.retarget_all(&frames).is_err());
        let fit = HandFit::from_flat_hand(&big.points(&HandPose::flat()))
            .unwrap_or_else(|e| panic!("{e}"));
        r.reset();
        r.set_hand_fit(fit).unwrap_or_else(|e| panic!("{e}"));
        let fitted = r.retarget_all(&frames).unwrap_or_else(|e| panic!("{e}"));
        assert!(fitted.iter().all(|o| !o.fit_failed) && r.fit_failures() == 0);
    }
    let nominal = HumanHand::new(HandSide::Right, HandShape::default());
    for frames in [human_sequence(&nominal), noisy_human_sequence(&nominal)] {
        for config in [
            RetargeterConfig::Fingertip(IkConfig::default()),
            RetargeterConfig::FingertipMidjoint(IkConfig::default()),
        ] {
            let mut r = config
                .build(allegro.clone())
                .unwrap_or_else(|e| panic!("{e}"));
            let report = measure(r.as_mut(), &frames, SEQUENCE_RATE_HZ, &allegro)
                .unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(report.steps_over_limit, 0, "{report:?}");
            assert!(report.fingertip_error_mean_m < 0.01, "{report:?}");
        }
    }
}
