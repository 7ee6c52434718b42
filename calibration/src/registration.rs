//! Registration of a device frame into the world from simultaneous poses: the AX = YB problem.
//!
//! With A_i the tracked pose of a marker in the world (T_world_marker) and B_i the device's own
//! pose of the part carrying it (T_base_flange from the robot's forward kinematics, or the glove's
//! wrist in the mocap frame), the unknowns are X = T_marker_flange (the marker on the part) and
//! Y = T_world_base (the device in the world): A_i X = Y B_i for every pair.
//!
//! Closed-form start (Shah 2013): the rotations from the null space of the stacked Kronecker
//! system R_A R_X − R_Y R_B = 0, projected onto SO(3); the translations from the linear system
//! R_A t_X − t_Y = R_Y t_B − t_A. Then Levenberg–Marquardt over both poses on the rotation and
//! translation residuals of every pair.
//!
//! Both steps assume well-conditioned pairs, so [`check_conditioning`] refuses the others first:
//! non-finite values, poses whose quaternion is not unit (a zero quaternion normalises to NaN,
//! on which the SVD never converges), positions beyond [`MAX_DISTANCE_M`], fewer than 3 pairs,
//! and motions that leave the problem open. X and Y are only determined when the relative
//! motions A_j⁻¹ A_i (and B_j⁻¹ B_i) rotate about at least two non-parallel axes: identical
//! pairs, or rotations all about one axis, give a pose with a zero residual that is wrong. The
//! translations need no check of their own: once the rotations span, the translation system
//! has full rank.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3,
};

use crate::CalibrationError;

/// How far a unit quaternion's norm may be from 1.
pub const UNIT_TOLERANCE: f64 = 1e-3;

/// Positions farther than this from the origin are refused, m (a rig spans a few metres).
pub const MAX_DISTANCE_M: f64 = 1000.0;

/// A relative rotation smaller than this says nothing about its axis, rad (5°: 0.1° of
/// tracking noise then tilts the axis by about 1°).
pub const MIN_ROTATION_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// Two relative rotation axes closer than this count as parallel, rad (10°).
pub const MIN_AXIS_SPREAD_RAD: f64 = 10.0 * std::f64::consts::PI / 180.0;

/// Which pose of a pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// A: the tracked marker.
    Marker,
    /// B: the device's own pose of the part.
    Device,
}

impl std::fmt::Display for Side {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Side::Marker => "marker pose (A)",
            Side::Device => "device pose (B)",
        })
    }
}

/// Why pose pairs cannot determine a registration. `pair` counts from 0; the messages count
/// from 1, as the lines of a pairs file do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Degenerate {
    #[error("{pairs} pose pairs; at least 3 with distinct rotations are needed")]
    TooFew { pairs: usize },
    #[error("pair {}: the {side} is not finite ({values:?})", pair + 1)]
    NotFinite {
        pair: usize,
        side: Side,
        values: [f64; 7],
    },
    #[error(
        "pair {}: the {side}'s quaternion has norm {norm}: it must be a unit quaternion (within {UNIT_TOLERANCE})",
        pair + 1
    )]
    NotUnit { pair: usize, side: Side, norm: f64 },
    #[error(
        "pair {}: the {side} is {distance_m:.1} m from the origin (at most {MAX_DISTANCE_M} m)",
        pair + 1
    )]
    TooFar {
        pair: usize,
        side: Side,
        distance_m: f64,
    },
    #[error(
        "the {side}s do not rotate relative to each other (the largest relative rotation is {largest_deg:.2}°; at least two pairs must differ from the others by more than {:.0}° about non-parallel axes)",
        MIN_ROTATION_RAD.to_degrees()
    )]
    NoRotation { side: Side, largest_deg: f64 },
    #[error(
        "the {side}s rotate about one axis only (their relative rotation axes are within {spread_deg:.2}° of each other; AX = YB needs rotations about two axes at least {:.0}° apart)",
        MIN_AXIS_SPREAD_RAD.to_degrees()
    )]
    ParallelAxes { side: Side, spread_deg: f64 },
    #[error("the weight of metres per radian is {0}: it must be finite and positive")]
    Weight(f64),
}

impl From<Degenerate> for CalibrationError {
    /// Not a `#[from]` source: the message already holds the reason, once.
    fn from(d: Degenerate) -> Self {
        CalibrationError::Degenerate(d)
    }
}

/// Refuses pose pairs that cannot determine X and Y (see the module docs); cheap, O(pairs).
pub fn check_conditioning(pairs: &[(Isometry3<f64>, Isometry3<f64>)]) -> Result<(), Degenerate> {
    if pairs.len() < 3 {
        return Err(Degenerate::TooFew { pairs: pairs.len() });
    }
    for (pair, (a, b)) in pairs.iter().enumerate() {
        for (side, pose) in [(Side::Marker, a), (Side::Device, b)] {
            let t = pose.translation.vector;
            let q = pose.rotation.quaternion();
            let values = [t.x, t.y, t.z, q.i, q.j, q.k, q.w];
            if values.iter().any(|v| !v.is_finite()) {
                return Err(Degenerate::NotFinite { pair, side, values });
            }
            let norm = q.norm();
            if !(1.0 - UNIT_TOLERANCE..=1.0 + UNIT_TOLERANCE).contains(&norm) {
                return Err(Degenerate::NotUnit { pair, side, norm });
            }
            let distance_m = t.norm();
            if !(0.0..=MAX_DISTANCE_M).contains(&distance_m) {
                return Err(Degenerate::TooFar {
                    pair,
                    side,
                    distance_m,
                });
            }
        }
    }
    spans(pairs.iter().map(|(a, _)| a), Side::Marker)?;
    spans(pairs.iter().map(|(_, b)| b), Side::Device)
}

/// Whether one side's motions relative to its first pose rotate about two non-parallel axes.
/// If every motion relative to the first shares an axis, every motion between two others does
/// too, so the first pose is reference enough.
fn spans<'a>(
    mut poses: impl Iterator<Item = &'a Isometry3<f64>>,
    side: Side,
) -> Result<(), Degenerate> {
    let Some(first) = poses.next() else {
        return Err(Degenerate::TooFew { pairs: 0 });
    };
    let axes: Vec<(Vector3<f64>, f64)> = poses
        .map(|p| (first.rotation.inverse() * p.rotation).scaled_axis())
        .map(|v| (v.normalize(), v.norm()))
        .collect();
    let largest = axes.iter().map(|(_, angle)| *angle).fold(0.0, f64::max);
    if !(largest.is_finite() && largest > MIN_ROTATION_RAD) {
        return Err(Degenerate::NoRotation {
            side,
            largest_deg: largest.to_degrees(),
        });
    }
    // The axis of the largest relative rotation, and the widest angle any other clear axis
    // makes with it (the sign of an axis does not matter).
    let reference = axes
        .iter()
        .find(|(_, angle)| *angle == largest)
        .map_or_else(Vector3::z, |(axis, _)| *axis);
    let spread = axes
        .iter()
        .filter(|(_, angle)| *angle > MIN_ROTATION_RAD)
        .map(|(axis, _)| reference.cross(axis).norm().clamp(0.0, 1.0).asin())
        .fold(0.0, f64::max);
    if !(spread.is_finite() && spread >= MIN_AXIS_SPREAD_RAD) {
        return Err(Degenerate::ParallelAxes {
            side,
            spread_deg: spread.to_degrees(),
        });
    }
    Ok(())
}

/// The solution and its evidence.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// X = T_marker_flange.
    pub x: Isometry3<f64>,
    /// Y = T_world_base.
    pub y: Isometry3<f64>,
    /// RMS of the pairs' rotation residuals, rad.
    pub rotation_rms: f64,
    /// RMS of the pairs' translation residuals, m.
    pub translation_rms: f64,
    pub iterations: usize,
}

/// Iterations an SVD may take before it counts as not converging (finite input converges in a
/// few dozen).
const SVD_ITERATIONS: usize = 10_000;

/// The nearest rotation to a 3 × 3 matrix (SVD), with a positive determinant.
pub(crate) fn nearest_rotation(m: &Matrix3<f64>) -> Rotation3<f64> {
    let Some(svd) = m.try_svd(true, true, f64::EPSILON, SVD_ITERATIONS) else {
        return Rotation3::identity();
    };
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Rotation3::identity();
    };
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Rotation3::from_matrix_unchecked(u * d * v_t)
}

/// Residuals of one pair: rotation (log of R_A R_X (R_Y R_B)ᵀ) and translation.
fn pair_residual(
    a: &Isometry3<f64>,
    b: &Isometry3<f64>,
    x: &Isometry3<f64>,
    y: &Isometry3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let left = a * x;
    let right = y * b;
    let rotation = (left.rotation * right.rotation.inverse()).scaled_axis();
    let translation = left.translation.vector - right.translation.vector;
    (rotation, translation)
}

/// RMS of the pairs' rotation (rad) and translation (m) residuals at X and Y.
pub(crate) fn residual_rms(
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
    x: &Isometry3<f64>,
    y: &Isometry3<f64>,
) -> (f64, f64) {
    let n = pairs.len().max(1) as f64;
    let (mut r2, mut t2) = (0.0, 0.0);
    for (a, b) in pairs {
        let (r, t) = pair_residual(a, b, x, y);
        r2 += r.norm_squared();
        t2 += t.norm_squared();
    }
    ((r2 / n).sqrt(), (t2 / n).sqrt())
}

/// The closed-form solution.
/// Refuses ill-conditioned pairs first ([`check_conditioning`]).
pub fn closed_form(
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
) -> Result<(Isometry3<f64>, Isometry3<f64>), CalibrationError> {
    check_conditioning(pairs)?;
    let n = pairs.len();
    let mut k = DMatrix::<f64>::zeros(9 * n, 18);
    let identity = Matrix3::<f64>::identity();
    for (i, (a, b)) in pairs.iter().enumerate() {
        let ra = a.rotation.to_rotation_matrix().into_inner();
        let rb = b.rotation.to_rotation_matrix().into_inner();
        let left = identity.kronecker(&ra);
        let right = rb.transpose().kronecker(&identity);
        k.view_mut((9 * i, 0), (9, 9)).copy_from(&left);
        k.view_mut((9 * i, 9), (9, 9)).copy_from(&(-right));
    }
    // Bounded iterations: a decomposition that does not converge is an error, never a hang.
    let svd = k
        .try_svd(false, true, f64::EPSILON, SVD_ITERATIONS)
        .ok_or_else(|| CalibrationError::Registration {
            detail: "the rotation system's SVD did not converge".into(),
        })?;
    let v_t = svd.v_t.ok_or_else(|| CalibrationError::Registration {
        detail: "the rotation system could not be decomposed".into(),
    })?;
    // The right singular vector of the smallest singular value.
    let smallest = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map_or(17, |(i, _)| i);
    let v = v_t.row(smallest).transpose();
    let mut rx = Matrix3::from_column_slice(&v.as_slice()[0..9]);
    let mut ry = Matrix3::from_column_slice(&v.as_slice()[9..18]);
    // The null vector has an arbitrary scale and sign: make det(R_X) = +1.
    let det = rx.determinant();
    if det.abs() < 1e-12 {
        return Err(CalibrationError::Registration {
            detail:
                "the rotations are degenerate (the poses need rotations about at least two axes)"
                    .into(),
        });
    }
    let scale = det.signum() * det.abs().cbrt();
    rx /= scale;
    ry /= scale;
    let rx = nearest_rotation(&rx);
    let ry = nearest_rotation(&ry);

    // Translations: R_A t_X − t_Y = R_Y t_B − t_A.
    let mut m = DMatrix::<f64>::zeros(3 * n, 6);
    let mut rhs = DVector::<f64>::zeros(3 * n);
    for (i, (a, b)) in pairs.iter().enumerate() {
        let ra = a.rotation.to_rotation_matrix().into_inner();
        m.view_mut((3 * i, 0), (3, 3)).copy_from(&ra);
        m.view_mut((3 * i, 3), (3, 3)).copy_from(&(-identity));
        let r = ry * b.translation.vector - a.translation.vector;
        rhs.rows_mut(3 * i, 3).copy_from(&r);
    }
    let solution = m
        .try_svd(true, true, f64::EPSILON, SVD_ITERATIONS)
        .ok_or_else(|| CalibrationError::Registration {
            detail: "the translation system's SVD did not converge".into(),
        })?
        .solve(&rhs, 1e-12)
        .map_err(|e| CalibrationError::Registration {
            detail: e.to_string(),
        })?;
    let tx = Vector3::new(solution[0], solution[1], solution[2]);
    let ty = Vector3::new(solution[3], solution[4], solution[5]);
    Ok((
        Isometry3::from_parts(
            Translation3::from(tx),
            UnitQuaternion::from_rotation_matrix(&rx),
        ),
        Isometry3::from_parts(
            Translation3::from(ty),
            UnitQuaternion::from_rotation_matrix(&ry),
        ),
    ))
}

fn apply(base: &Isometry3<f64>, delta: &[f64]) -> Isometry3<f64> {
    let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2]))
        * base.rotation;
    let translation = base.translation.vector + Vector3::new(delta[3], delta[4], delta[5]);
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

/// Closed form, then Levenberg–Marquardt. `metres_per_radian` weighs the translation residuals
/// against the rotation residuals (0.1: a 1 mm error counts like 0.01 rad).
pub fn solve(
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
    metres_per_radian: f64,
) -> Result<Registration, CalibrationError> {
    if !(metres_per_radian.is_finite() && metres_per_radian > 0.0) {
        return Err(Degenerate::Weight(metres_per_radian).into());
    }
    let (mut x, mut y) = closed_form(pairs)?;
    let w = 1.0 / metres_per_radian.max(1e-9);
    let residuals = |x: &Isometry3<f64>, y: &Isometry3<f64>| -> DVector<f64> {
        let mut r = DVector::zeros(6 * pairs.len());
        for (i, (a, b)) in pairs.iter().enumerate() {
            let (rr, tt) = pair_residual(a, b, x, y);
            r.rows_mut(6 * i, 3).copy_from(&rr);
            r.rows_mut(6 * i + 3, 3).copy_from(&(tt * w));
        }
        r
    };
    let mut r = residuals(&x, &y);
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for _ in 0..50 {
        iterations += 1;
        // Forward-difference Jacobian on the 12 local parameters.
        let h = 1e-7;
        let mut jac = DMatrix::<f64>::zeros(r.len(), 12);
        for p in 0..12 {
            let mut delta = [0.0; 6];
            delta[p % 6] = h;
            let (xp, yp) = if p < 6 {
                (apply(&x, &delta), y)
            } else {
                (x, apply(&y, &delta))
            };
            let rp = residuals(&xp, &yp);
            jac.set_column(p, &((rp - &r) / h));
        }
        let jtj = jac.transpose() * &jac;
        let g = jac.transpose() * &r;
        let damped = &jtj + DMatrix::<f64>::identity(12, 12) * lambda;
        let Some(step) = damped.cholesky().map(|c| -c.solve(&g)) else {
            lambda *= 10.0;
            continue;
        };
        let xn = apply(&x, &step.as_slice()[0..6]);
        let yn = apply(&y, &step.as_slice()[6..12]);
        let rn = residuals(&xn, &yn);
        let cn = rn.norm_squared();
        if cn < cost {
            let converged = (cost - cn) < 1e-16 * (1.0 + cost) || step.norm() < 1e-12;
            x = xn;
            y = yn;
            r = rn;
            cost = cn;
            lambda = (lambda * 0.3).max(1e-12);
            if converged {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    let (rotation_rms, translation_rms) = residual_rms(pairs, &x, &y);
    Ok(Registration {
        x,
        y,
        rotation_rms,
        translation_rms,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
        /// Approximately Gaussian (sum of uniforms), standard deviation `sigma`.
        fn gaussian(&mut self, sigma: f64) -> f64 {
            let s: f64 = (0..12).map(|_| self.uniform()).sum::<f64>() - 6.0;
            s * sigma
        }
        fn pose(&mut self, angle: f64, reach: f64) -> Isometry3<f64> {
            Isometry3::new(
                Vector3::new(
                    self.symmetric(reach),
                    self.symmetric(reach),
                    self.symmetric(reach),
                ),
                Vector3::new(
                    self.symmetric(angle),
                    self.symmetric(angle),
                    self.symmetric(angle),
                ),
            )
        }
    }

    fn pairs(
        rng: &mut Rng,
        x: &Isometry3<f64>,
        y: &Isometry3<f64>,
        n: usize,
        sigma_rad: f64,
        sigma_m: f64,
    ) -> Vec<(Isometry3<f64>, Isometry3<f64>)> {
        (0..n)
            .map(|_| {
                let b = rng.pose(1.2, 0.4);
                let a_true = y * b * x.inverse();
                let noise = Isometry3::new(
                    Vector3::new(
                        rng.gaussian(sigma_m),
                        rng.gaussian(sigma_m),
                        rng.gaussian(sigma_m),
                    ),
                    Vector3::new(
                        rng.gaussian(sigma_rad),
                        rng.gaussian(sigma_rad),
                        rng.gaussian(sigma_rad),
                    ),
                );
                // Noise on the tracked pose, in the marker's own frame (about its own origin).
                (a_true * noise, b)
            })
            .collect()
    }

    #[test]
    fn exact_pairs_give_the_exact_answer_in_closed_form() -> Result<(), CalibrationError> {
        let mut rng = Rng(0xA11CE);
        let x = rng.pose(2.0, 0.1);
        let y = rng.pose(2.0, 1.5);
        let data = pairs(&mut rng, &x, &y, 10, 0.0, 0.0);
        let (xc, yc) = closed_form(&data)?;
        assert!((xc.translation.vector - x.translation.vector).norm() < 1e-9);
        assert!(xc.rotation.angle_to(&x.rotation) < 1e-9);
        assert!((yc.translation.vector - y.translation.vector).norm() < 1e-9);
        assert!(yc.rotation.angle_to(&y.rotation) < 1e-9);
        Ok(())
    }

    /// The check of the vision issue: a known AX = YB pair from 30 noisy pose pairs within 1 mm
    /// and 0.1°.
    #[test]
    fn recovers_a_known_pair_from_30_noisy_poses() -> Result<(), CalibrationError> {
        let mut rng = Rng(0x5EED_0042);
        let x = rng.pose(2.0, 0.08);
        let y = rng.pose(2.0, 1.5);
        // Tracking noise: 0.1° and 1 mm per axis on the marker poses.
        let data = pairs(&mut rng, &x, &y, 30, 0.1f64.to_radians(), 0.001);
        let reg = solve(&data, 0.1)?;
        let dx = (
            (reg.x.translation.vector - x.translation.vector).norm(),
            reg.x.rotation.angle_to(&x.rotation),
        );
        let dy = (
            (reg.y.translation.vector - y.translation.vector).norm(),
            reg.y.rotation.angle_to(&y.rotation),
        );
        println!(
            "AX = YB from 30 pairs: X off by {:.3} mm / {:.4}°, Y off by {:.3} mm / {:.4}°; residual RMS {:.3} mm / {:.4}° ({} iterations)",
            dx.0 * 1000.0,
            dx.1.to_degrees(),
            dy.0 * 1000.0,
            dy.1.to_degrees(),
            reg.translation_rms * 1000.0,
            reg.rotation_rms.to_degrees(),
            reg.iterations
        );
        assert!(dx.0 < 0.001 && dx.1 < 0.1f64.to_radians(), "{dx:?}");
        assert!(dy.0 < 0.001 && dy.1 < 0.1f64.to_radians(), "{dy:?}");
        Ok(())
    }

    #[test]
    fn too_few_or_degenerate_pairs_are_refused() {
        let one = vec![(Isometry3::identity(), Isometry3::identity()); 2];
        assert!(closed_form(&one).is_err());
    }

    /// Ten pairs of a known X and Y, the device's poses from `device(k)`.
    fn known_pairs(
        device: impl Fn(f64) -> Isometry3<f64>,
    ) -> Vec<(Isometry3<f64>, Isometry3<f64>)> {
        let mut rng = Rng(0xDE6E_4E4A);
        let x = rng.pose(2.0, 0.1);
        let y = rng.pose(2.0, 1.5);
        (0..10)
            .map(|k| {
                let b = device(f64::from(k));
                (y * b * x.inverse(), b)
            })
            .collect()
    }

    /// The solver's answer for degenerate input: refused, quickly (a zero quaternion used to
    /// hang the SVD; identical pairs gave a wrong pose with a zero residual).
    fn refused(pairs: &[(Isometry3<f64>, Isometry3<f64>)]) -> Degenerate {
        let started = std::time::Instant::now();
        let result = solve(pairs, 0.1);
        assert!(started.elapsed() < std::time::Duration::from_secs(1));
        match result {
            Err(CalibrationError::Degenerate(d)) => d,
            other => panic!("expected a refusal, got {other:?}"),
        }
    }

    fn spread_out(k: f64) -> Isometry3<f64> {
        Isometry3::new(
            Vector3::new(0.3 + 0.02 * k, 0.1 * (0.7 * k).sin(), 0.3),
            Vector3::new(0.3 * k.sin(), 0.4 * k.cos(), 0.5 * k),
        )
    }

    #[test]
    fn bad_values_are_refused_naming_the_pair() {
        let good = known_pairs(spread_out);
        assert!(check_conditioning(&good).is_ok());

        // A zero quaternion: normalised it is NaN; unnormalised its norm is 0.
        let mut zero = good.clone();
        zero[3].1.rotation =
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.0, 0.0, 0.0, 0.0));
        assert!(matches!(
            refused(&zero),
            Degenerate::NotFinite {
                pair: 3,
                side: Side::Device,
                ..
            }
        ));
        let mut unnormalised = good.clone();
        unnormalised[4].0.rotation =
            UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(0.0, 0.0, 0.0, 0.0));
        let e = refused(&unnormalised);
        assert!(
            matches!(
                e,
                Degenerate::NotUnit {
                    pair: 4,
                    side: Side::Marker,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("pair 5") && e.to_string().contains("norm 0"));
        let mut long = good.clone();
        long[5].1.rotation =
            UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(1.01, 0.0, 0.0, 0.0));
        assert!(matches!(
            refused(&long),
            Degenerate::NotUnit { pair: 5, .. }
        ));
        let mut nan = good.clone();
        nan[6].0.translation.vector.y = f64::NAN;
        assert!(matches!(
            refused(&nan),
            Degenerate::NotFinite { pair: 6, .. }
        ));
        let mut far = good.clone();
        far[7].1.translation.vector.x = 1e300;
        assert!(matches!(refused(&far), Degenerate::TooFar { pair: 7, .. }));
        assert!(matches!(
            solve(&good, f64::NAN),
            Err(CalibrationError::Degenerate(Degenerate::Weight(_)))
        ));
    }

    #[test]
    fn pairs_that_leave_the_problem_open_are_refused() {
        // Ten identical pairs.
        let identical = known_pairs(|_| spread_out(1.0));
        assert!(matches!(refused(&identical), Degenerate::NoRotation { .. }));
        // Rotations of a few tenths of a degree: their axes are noise.
        let tiny = known_pairs(|k| {
            Isometry3::new(
                Vector3::new(0.3, 0.1 * k, 0.2),
                Vector3::new(0.001 * k.sin(), 0.001 * k.cos(), 0.0),
            )
        });
        assert!(matches!(refused(&tiny), Degenerate::NoRotation { .. }));
        // Every rotation about z (the device moving in a plane, turning its wrist).
        let one_axis = known_pairs(|k| {
            Isometry3::new(
                Vector3::new(0.3 + 0.05 * k, 0.1 * k.sin(), 0.2),
                Vector3::new(0.0, 0.0, 0.3 * k),
            )
        });
        let e = refused(&one_axis);
        assert!(matches!(e, Degenerate::ParallelAxes { .. }), "{e}");
        // Two axes 20° apart are enough.
        let two_axes = known_pairs(|k| {
            let tilt = if k < 5.0 { 0.0 } else { 20f64.to_radians() };
            let axis = Vector3::new(tilt.sin(), 0.0, tilt.cos());
            Isometry3::new(
                Vector3::new(0.3, 0.1 * k.sin(), 0.2),
                axis * (0.2 + 0.1 * k),
            )
        });
        assert!(check_conditioning(&two_axes).is_ok());
        assert!(solve(&two_axes, 0.1).is_ok_and(|r| r.translation_rms < 1e-6));
    }
}
