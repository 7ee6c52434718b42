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

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3,
};

use crate::CalibrationError;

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

/// The nearest rotation to a 3 × 3 matrix (SVD), with a positive determinant.
pub(crate) fn nearest_rotation(m: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = m.svd(true, true);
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

fn rms(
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
pub fn closed_form(
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
) -> Result<(Isometry3<f64>, Isometry3<f64>), CalibrationError> {
    if pairs.len() < 3 {
        return Err(CalibrationError::Registration {
            detail: format!(
                "{} pose pairs; at least 3 with distinct rotations are needed",
                pairs.len()
            ),
        });
    }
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
    let svd = k.svd(false, true);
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
    let solution =
        m.svd(true, true)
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
    let (rotation_rms, translation_rms) = rms(pairs, &x, &y);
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
}
