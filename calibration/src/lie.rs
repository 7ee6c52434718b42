//! Small-increment updates of rigid poses for the least-squares solvers, and robust averaging.
//!
//! A pose is updated on the left: `T ← Exp(δ) · T` with `δ = (ω, v)`, that is
//! `R ← Exp(ω) R`, `t ← Exp(ω) t + v`. For a point `p = T x` the derivative of `p` is then
//! `∂p/∂ω = −[p]×` and `∂p/∂v = I`, whatever `T` is.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3, Vector6};

/// The cross-product matrix `[v]×`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// `Exp(δ) · T` (see the module documentation).
pub fn left_update(t: &Isometry3<f64>, delta: &Vector6<f64>) -> Isometry3<f64> {
    let omega = Vector3::new(delta[0], delta[1], delta[2]);
    let v = Vector3::new(delta[3], delta[4], delta[5]);
    let rotated = UnitQuaternion::from_scaled_axis(omega) * t;
    Isometry3::from_parts(
        Translation3::from(rotated.translation.vector + v),
        rotated.rotation,
    )
}

/// Angle between two rotations, radians.
pub fn rotation_distance(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b)
}

/// A robust mean of poses: the medoid (the pose with the smallest summed distance to the others,
/// rotation in radians plus translation over `length_scale` metres), then the mean of the poses
/// within `angle_gate` radians and `translation_gate` metres of it. `None` for no poses.
pub fn robust_mean(
    poses: &[Isometry3<f64>],
    length_scale: f64,
    angle_gate: f64,
    translation_gate: f64,
) -> Option<Isometry3<f64>> {
    let distance = |a: &Isometry3<f64>, b: &Isometry3<f64>| {
        rotation_distance(&a.rotation, &b.rotation)
            + (a.translation.vector - b.translation.vector).norm() / length_scale
    };
    // For many poses, the medoid over a bounded sample is as good and keeps this O(n).
    let sample: Vec<&Isometry3<f64>> = poses
        .iter()
        .step_by(poses.len().div_ceil(64).max(1))
        .collect();
    let medoid = poses
        .iter()
        .map(|p| (p, sample.iter().map(|q| distance(p, q)).sum::<f64>()))
        .min_by(|a, b| a.1.total_cmp(&b.1))?
        .0;
    let inliers: Vec<&Isometry3<f64>> = poses
        .iter()
        .filter(|p| {
            rotation_distance(&p.rotation, &medoid.rotation) < angle_gate
                && (p.translation.vector - medoid.translation.vector).norm() < translation_gate
        })
        .collect();
    // Chordal mean of the quaternions (signs aligned to the medoid), arithmetic mean of t.
    let reference = medoid.rotation.coords;
    let mut q_sum = nalgebra::Vector4::zeros();
    let mut t_sum = Vector3::zeros();
    for p in &inliers {
        let q = p.rotation.coords;
        q_sum += if q.dot(&reference) < 0.0 { -q } else { q };
        t_sum += p.translation.vector;
    }
    let n = inliers.len() as f64;
    let rotation = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(q_sum / n));
    Some(Isometry3::from_parts(
        Translation3::from(t_sum / n),
        rotation,
    ))
}

#[cfg(test)]
mod tests {
    use nalgebra::Point3;

    use super::*;

    #[test]
    fn the_left_update_has_the_documented_derivative() {
        let t = Isometry3::new(Vector3::new(0.3, -0.2, 1.5), Vector3::new(0.4, 0.1, -0.7));
        let x = Point3::new(0.05, 0.02, -0.03);
        let p = t * x;
        let h = 1e-7;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let numeric = (left_update(&t, &d) * x - p) / h;
            let analytic = if k < 3 {
                -skew(&p.coords).column(k).into_owned()
            } else {
                Vector3::from_fn(|i, _| if i == k - 3 { 1.0 } else { 0.0 })
            };
            assert!(
                (numeric - analytic).norm() < 1e-6,
                "column {k}: {numeric} vs {analytic}"
            );
        }
    }

    #[test]
    fn the_robust_mean_ignores_a_flipped_pose() -> Result<(), String> {
        let truth = Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.1, 0.2, 0.3));
        let mut poses: Vec<Isometry3<f64>> = (0..9)
            .map(|i| {
                let e = 1e-3 * (i as f64 - 4.0);
                Isometry3::new(
                    truth.translation.vector + Vector3::repeat(e),
                    truth.rotation.scaled_axis() + Vector3::new(e, -e, e),
                )
            })
            .collect();
        poses.push(Isometry3::new(
            Vector3::new(5.0, 0.0, 0.0),
            Vector3::new(3.0, 0.0, 0.0),
        ));
        let mean = robust_mean(&poses, 0.1, 0.1, 0.1).ok_or("no mean")?;
        assert!((mean.translation.vector - truth.translation.vector).norm() < 1e-3);
        assert!(mean.rotation.angle_to(&truth.rotation) < 1e-3);
        Ok(())
    }
}
