//! The registration (AX = YB) cross-checked against OpenCV's `calibrateRobotWorldHandEye` on the
//! same synthetic pose pairs: both must recover the known X and Y. Prints both errors (the
//! figures of docs/calibration.md): `cargo test -p calibration --test vision registration --
//! --nocapture`.

use calibration::interop::hand_eye::{self, Method};
use calibration::registration::{self, Registration};
use nalgebra::{Isometry3, Vector3};

/// A seeded xorshift generator.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn symmetric(&mut self, scale: f64) -> f64 {
        (2.0 * self.uniform() - 1.0) * scale
    }
    /// Approximately Gaussian (sum of twelve uniforms), standard deviation `sigma`.
    fn gaussian(&mut self, sigma: f64) -> f64 {
        ((0..12).map(|_| self.uniform()).sum::<f64>() - 6.0) * sigma
    }
    fn vector(&mut self, scale: f64) -> Vector3<f64> {
        Vector3::new(
            self.symmetric(scale),
            self.symmetric(scale),
            self.symmetric(scale),
        )
    }
    fn noise(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(
            self.gaussian(sigma),
            self.gaussian(sigma),
            self.gaussian(sigma),
        )
    }
}

/// A known X (marker on the flange, within 8 cm) and Y (robot base in the world, within 1.5 m),
/// and `n` pairs of flange poses B (±1.2 rad, ±0.4 m) with tracked marker poses A carrying
/// Gaussian noise of `sigma_rad` and `sigma_m` per axis in the marker's own frame.
struct Case {
    x: Isometry3<f64>,
    y: Isometry3<f64>,
    pairs: Vec<(Isometry3<f64>, Isometry3<f64>)>,
}

fn case(seed: u64, n: usize, sigma_rad: f64, sigma_m: f64) -> Case {
    let mut rng = Rng(seed);
    let x = Isometry3::new(rng.vector(0.08), rng.vector(2.0));
    let y = Isometry3::new(rng.vector(1.5), rng.vector(2.0));
    let pairs = (0..n)
        .map(|_| {
            let b = Isometry3::new(rng.vector(0.4), rng.vector(1.2));
            let noise = Isometry3::new(rng.noise(sigma_m), rng.noise(sigma_rad));
            (y * b * x.inverse() * noise, b)
        })
        .collect();
    Case { x, y, pairs }
}

/// Errors of a solution: (X mm, X °, Y mm, Y °).
fn errors(reg: &Registration, case: &Case) -> [f64; 4] {
    [
        (reg.x.translation.vector - case.x.translation.vector).norm() * 1e3,
        reg.x.rotation.angle_to(&case.x.rotation).to_degrees(),
        (reg.y.translation.vector - case.y.translation.vector).norm() * 1e3,
        reg.y.rotation.angle_to(&case.y.rotation).to_degrees(),
    ]
}

type Solver = (
    &'static str,
    fn(&[(Isometry3<f64>, Isometry3<f64>)]) -> Registration,
);

fn solvers() -> [Solver; 5] {
    fn ours(p: &[(Isometry3<f64>, Isometry3<f64>)]) -> Registration {
        registration::solve(p, 0.1).unwrap_or_else(|e| panic!("ours: {e}"))
    }
    /// The weight of the noise itself: 1 mm against 0.1°, 0.57 m/rad.
    fn ours_noise_weight(p: &[(Isometry3<f64>, Isometry3<f64>)]) -> Registration {
        registration::solve(p, 0.001 / 0.1f64.to_radians()).unwrap_or_else(|e| panic!("ours: {e}"))
    }
    fn ours_closed(p: &[(Isometry3<f64>, Isometry3<f64>)]) -> Registration {
        let (x, y) = registration::closed_form(p).unwrap_or_else(|e| panic!("closed form: {e}"));
        Registration {
            x,
            y,
            rotation_rms: 0.0,
            translation_rms: 0.0,
            iterations: 0,
        }
    }
    fn shah(p: &[(Isometry3<f64>, Isometry3<f64>)]) -> Registration {
        hand_eye::solve(p, Method::Shah).unwrap_or_else(|e| panic!("Shah: {e}"))
    }
    fn li(p: &[(Isometry3<f64>, Isometry3<f64>)]) -> Registration {
        hand_eye::solve(p, Method::Li).unwrap_or_else(|e| panic!("Li: {e}"))
    }
    [
        ("ours (closed form + LM)", ours),
        ("ours, LM at 0.57 m/rad", ours_noise_weight),
        ("ours, closed form only", ours_closed),
        ("OpenCV SHAH", shah),
        ("OpenCV LI", li),
    ]
}

#[test]
fn exact_pairs_give_the_exact_answer_in_both() {
    let case = case(0xA11CE, 10, 0.0, 0.0);
    for (name, solve) in solvers() {
        let e = errors(&solve(&case.pairs), &case);
        println!(
            "exact pairs, {name}: X {:.2e} mm {:.2e}°, Y {:.2e} mm {:.2e}°",
            e[0], e[1], e[2], e[3]
        );
        assert!(e.iter().all(|v| *v < 1e-5), "{name}: {e:?}");
    }
}

/// The figures of the docs: 20 seeded trials of 30 pairs with 0.1° and 1 mm of tracking noise
/// per axis; mean and worst error of each solver.
#[test]
fn noisy_pairs_ours_and_opencv_s_recover_the_known_transforms() {
    let trials = 20;
    let mut table = Vec::new();
    for (name, solve) in solvers() {
        let mut sum = [0.0; 4];
        let mut worst = [0.0f64; 4];
        let mut rms = (0.0, 0.0);
        for t in 0..trials {
            let case = case(0x5EED_0042 + t, 30, 0.1f64.to_radians(), 0.001);
            let reg = solve(&case.pairs);
            let e = errors(&reg, &case);
            for k in 0..4 {
                sum[k] += e[k] / trials as f64;
                worst[k] = worst[k].max(e[k]);
            }
            let (r, t) = registration_rms(&reg, &case);
            rms.0 += r / trials as f64;
            rms.1 += t / trials as f64;
        }
        println!(
            "{name:<24} X {:.3} mm (worst {:.3}) {:.4}° (worst {:.4}); Y {:.3} mm (worst {:.3}) {:.4}° (worst {:.4}); residual RMS {:.3} mm {:.4}°",
            sum[0],
            worst[0],
            sum[1],
            worst[1],
            sum[2],
            worst[2],
            sum[3],
            worst[3],
            rms.1 * 1e3,
            rms.0.to_degrees()
        );
        table.push((name, sum, worst));
    }
    // Every solver recovers X and Y well within the bound (1 mm, 0.1°) on average.
    for (name, mean, worst) in &table {
        assert!(mean[0] < 1.0 && mean[2] < 1.0, "{name}: {mean:?}");
        assert!(mean[1] < 0.1 && mean[3] < 0.1, "{name}: {mean:?}");
        assert!(worst.iter().all(|v| v.is_finite()), "{name}: {worst:?}");
    }
    // Ours refines the closed form: never worse on average than OpenCV's closed forms.
    let ours = table[0].1;
    for (name, mean, _) in &table[3..] {
        assert!(
            ours[0] <= mean[0] * 1.05 && ours[2] <= mean[2] * 1.05,
            "ours {ours:?} vs {name} {mean:?}"
        );
    }
}

/// Residual RMS (rad, m) of a solution, computed here so that every solver is judged alike.
fn registration_rms(reg: &Registration, case: &Case) -> (f64, f64) {
    let n = case.pairs.len() as f64;
    let (mut r2, mut t2) = (0.0, 0.0);
    for (a, b) in &case.pairs {
        let left = a * reg.x;
        let right = reg.y * b;
        r2 += (left.rotation * right.rotation.inverse()).angle().powi(2);
        t2 += (left.translation.vector - right.translation.vector).norm_squared();
    }
    ((r2 / n).sqrt(), (t2 / n).sqrt())
}

#[test]
fn opencv_s_solver_refuses_what_ours_refuses() {
    let one_axis: Vec<_> = (0..10)
        .map(|k| {
            let b = Isometry3::new(
                Vector3::new(0.3 + 0.05 * f64::from(k), 0.1, 0.2),
                Vector3::new(0.0, 0.0, 0.3 * f64::from(k)),
            );
            (b, b)
        })
        .collect();
    for method in [Method::Shah, Method::Li] {
        let e = hand_eye::solve(&one_axis, method)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("one axis"), "{method}: {e}");
    }
}

/// Why the refusals stay ours whichever solver runs: OpenCV itself (called directly, without
/// `check_conditioning`) either fails or returns a wrong pose on pairs that rotate about one axis.
#[test]
fn opencv_alone_does_not_refuse_pairs_that_leave_the_problem_open() {
    use opencv::calib3d::{self, RobotWorldHandEyeCalibrationMethod as M};
    use opencv::core::{Mat, Vector};
    use opencv::prelude::*;

    let truth = case(0xDE6E_4E4A, 3, 0.0, 0.0);
    let mats = |pose: &Isometry3<f64>| {
        let m = pose.rotation.to_rotation_matrix().into_inner();
        let rows: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
        let t = pose.translation.vector;
        let r = Mat::from_slice_2d(&rows).unwrap_or_else(|e| panic!("{e}"));
        let t = Mat::from_slice_2d(&[[t.x], [t.y], [t.z]]).unwrap_or_else(|e| panic!("{e}"));
        (r, t)
    };
    let (mut ra, mut ta, mut rb, mut tb) = (
        Vector::<Mat>::new(),
        Vector::<Mat>::new(),
        Vector::<Mat>::new(),
        Vector::<Mat>::new(),
    );
    for k in 0..10 {
        let b = Isometry3::new(
            Vector3::new(0.3 + 0.05 * f64::from(k), 0.1 * f64::from(k).sin(), 0.2),
            Vector3::new(0.0, 0.0, 0.3 * f64::from(k)),
        );
        let a = truth.y * b * truth.x.inverse();
        let ((r1, t1), (r2, t2)) = (mats(&a), mats(&b));
        ra.push(r1);
        ta.push(t1);
        rb.push(r2);
        tb.push(t2);
    }
    for (name, method) in [
        ("SHAH", M::CALIB_ROBOT_WORLD_HAND_EYE_SHAH),
        ("LI", M::CALIB_ROBOT_WORLD_HAND_EYE_LI),
    ] {
        let (mut rx, mut tx, mut ry, mut ty) = (
            Mat::default(),
            Mat::default(),
            Mat::default(),
            Mat::default(),
        );
        let result = calib3d::calibrate_robot_world_hand_eye(
            &ra, &ta, &rb, &tb, &mut rx, &mut tx, &mut ry, &mut ty, method,
        );
        match result {
            Err(e) => println!("one-axis pairs, OpenCV {name}: error {e}"),
            Ok(()) => {
                let t = |m: &Mat, i: i32| *m.at::<f64>(i).unwrap_or_else(|e| panic!("{e}"));
                let ty = Vector3::new(t(&ty, 0), t(&ty, 1), t(&ty, 2));
                let off = (ty - truth.y.translation.vector).norm();
                println!(
                    "one-axis pairs, OpenCV {name}: no error, Y off by {:.1} mm",
                    off * 1e3
                );
                assert!(off > 1e-3, "OpenCV {name} solved a degenerate problem?");
            }
        }
    }
}
