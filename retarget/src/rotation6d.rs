//! The continuous 6D rotation representation of Zhou et al., "On the Continuity of Rotation
//! Representations in Neural Networks" (CVPR 2019).
//!
//! **Convention (one for the whole rig):** the six numbers are the first two **rows** of the
//! rotation matrix, `[r00, r01, r02, r10, r11, r12]`, as in ParaHome and PyTorch3D
//! (`matrix_to_rotation_6d`). The way back is Gram–Schmidt over those rows:
//! b1 = a1 / |a1|, b2 = (a2 − (b1 · a2) b1) / |…|, b3 = b1 × b2, and R has rows b1, b2, b3.
//! A learned decoder may output any six numbers; Gram–Schmidt maps every non-degenerate one to the
//! nearest rotation in this sense, and a degenerate one is an error, never a silent identity.

use nalgebra::{Matrix3, Rotation3, RowVector3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Below this norm a row (or the second row's part orthogonal to the first) is degenerate.
const DEGENERATE_NORM: f64 = 1e-9;

/// A rotation in the 6D representation: the first two rows of its matrix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Rotation6d(pub [f64; 6]);

impl Rotation6d {
    /// The first two rows of `rotation`.
    pub fn from_rotation(rotation: &Rotation3<f64>) -> Self {
        let m = rotation.matrix();
        Self([
            m[(0, 0)],
            m[(0, 1)],
            m[(0, 2)],
            m[(1, 0)],
            m[(1, 1)],
            m[(1, 2)],
        ])
    }

    pub fn from_quaternion(rotation: &UnitQuaternion<f64>) -> Self {
        Self::from_rotation(&rotation.to_rotation_matrix())
    }

    /// Six values in channel order, e.g. from a learned model's output.
    pub fn from_slice(values: &[f64; 6]) -> Self {
        Self(*values)
    }

    /// Gram–Schmidt back to a rotation. Fails when a row is (nearly) zero or the two rows are
    /// (nearly) parallel, and for non-finite values.
    pub fn to_rotation(&self) -> Result<Rotation3<f64>> {
        let [a, b, c, d, e, f] = self.0;
        let a1 = RowVector3::new(a, b, c);
        let a2 = RowVector3::new(d, e, f);
        let degenerate = || Error::DegenerateRotation6d { values: self.0 };
        let n1 = a1.norm();
        if !n1.is_finite() || n1 < DEGENERATE_NORM {
            return Err(degenerate());
        }
        let b1 = a1 / n1;
        let orthogonal = a2 - b1 * b1.dot(&a2);
        let n2 = orthogonal.norm();
        if !n2.is_finite() || n2 < DEGENERATE_NORM * a2.norm().max(1.0) {
            return Err(degenerate());
        }
        let b2 = orthogonal / n2;
        let b3 = b1.cross(&b2);
        let matrix = Matrix3::from_rows(&[b1, b2, b3]);
        Ok(Rotation3::from_matrix_unchecked(matrix))
    }

    pub fn to_quaternion(&self) -> Result<UnitQuaternion<f64>> {
        Ok(UnitQuaternion::from_rotation_matrix(&self.to_rotation()?))
    }

    pub fn as_array(&self) -> &[f64; 6] {
        &self.0
    }
}

#[cfg(test)]
mod tests {
    use approx::assert_relative_eq;
    use nalgebra::{Unit, Vector3};
    use proptest::prelude::*;

    use super::*;

    fn rotation_strategy() -> impl Strategy<Value = Rotation3<f64>> {
        // A uniformly random axis (normalised Gaussian-ish box sample) and any angle.
        (
            prop::array::uniform3(-1.0f64..1.0),
            -std::f64::consts::PI..std::f64::consts::PI,
        )
            .prop_filter_map("axis too short", |(axis, angle)| {
                let v = Vector3::from(axis);
                (v.norm() > 1e-3)
                    .then(|| Rotation3::from_axis_angle(&Unit::new_normalize(v), angle))
            })
    }

    #[test]
    fn the_six_numbers_are_the_first_two_rows() {
        let r = Rotation3::from_euler_angles(0.2, -0.4, 1.3);
        let six = Rotation6d::from_rotation(&r);
        let m = r.matrix();
        assert_eq!(six.0[0..3], [m[(0, 0)], m[(0, 1)], m[(0, 2)]]);
        assert_eq!(six.0[3..6], [m[(1, 0)], m[(1, 1)], m[(1, 2)]]);
    }

    #[test]
    fn identity_is_the_first_two_unit_rows() -> Result<()> {
        let six = Rotation6d::from_rotation(&Rotation3::identity());
        assert_eq!(six.0, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        assert_relative_eq!(six.to_rotation()?, Rotation3::identity(), epsilon = 1e-15);
        Ok(())
    }

    #[test]
    fn gram_schmidt_orthonormalises_a_perturbed_input() -> Result<()> {
        // A network output near a rotation: scaled first row, skewed second row.
        let r = Rotation3::from_euler_angles(0.5, 0.1, -0.8);
        let mut six = Rotation6d::from_rotation(&r);
        for v in &mut six.0[0..3] {
            *v *= 3.0;
        }
        six.0[3] += 0.05;
        let back = six.to_rotation()?;
        let m = back.matrix();
        assert_relative_eq!(m.transpose() * m, Matrix3::identity(), epsilon = 1e-12);
        assert_relative_eq!(m.determinant(), 1.0, epsilon = 1e-12);
        // The first row keeps its direction exactly.
        assert_relative_eq!(m.row(0), r.matrix().row(0), epsilon = 1e-12);
        Ok(())
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        for values in [
            [0.0; 6],
            [1.0, 0.0, 0.0, 2.0, 0.0, 0.0],
            [f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0, f64::INFINITY, 1.0, 0.0],
        ] {
            assert!(
                matches!(
                    Rotation6d(values).to_rotation(),
                    Err(Error::DegenerateRotation6d { .. })
                ),
                "{values:?}"
            );
        }
    }

    proptest! {
        #[test]
        fn rotation_to_6d_and_back(r in rotation_strategy()) {
            let back = Rotation6d::from_rotation(&r).to_rotation().map_err(|e| TestCaseError::fail(e.to_string()))?;
            let err = (back.matrix() - r.matrix()).abs().max();
            prop_assert!(err < 1e-6, "error {err}");
        }

        #[test]
        fn six_d_to_rotation_and_back(r in rotation_strategy(), scale in 0.1f64..10.0) {
            let six = Rotation6d::from_rotation(&r);
            let scaled = Rotation6d(six.0.map(|v| v * scale));
            let again = Rotation6d::from_rotation(&scaled.to_rotation().map_err(|e| TestCaseError::fail(e.to_string()))?);
            for (a, b) in again.0.iter().zip(six.0.iter()) {
                prop_assert!((a - b).abs() < 1e-6);
            }
        }
    }
}
