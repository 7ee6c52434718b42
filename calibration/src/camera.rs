//! The pinhole camera with OpenCV's distortion model (k1, k2, p1, p2, k3): projection with
//! Jacobians, and undistortion.
//!
//! Pixel convention (OpenCV): the centre of the top-left pixel is (0, 0). A camera's pose is
//! `t_cam_world`, the isometry that maps world points into the camera's optical frame (x right,
//! y down, z forward).

use nalgebra::{Isometry3, Matrix2, Matrix2x3, Point2, Point3, SMatrix, Vector2};
use serde::{Deserialize, Serialize};

use crate::CalibrationError;

/// Radial (k1, k2, k3) and tangential (p1, p2) distortion, in OpenCV's order.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    /// `[k1, k2, p1, p2, k3]`.
    pub fn to_array(self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    pub fn from_array(d: [f64; 5]) -> Self {
        Self {
            k1: d[0],
            k2: d[1],
            p1: d[2],
            p2: d[3],
            k3: d[4],
        }
    }

    /// Distorts normalised image coordinates; also returns d(distorted)/d(undistorted).
    pub fn apply(&self, p: &Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2 + self.k3 * r2 * r2 * r2;
        let d_radial_dr2 = self.k1 + 2.0 * self.k2 * r2 + 3.0 * self.k3 * r2 * r2;
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        let jac = Matrix2::new(
            radial + x * d_radial_dr2 * 2.0 * x + 2.0 * self.p1 * y + self.p2 * 6.0 * x,
            x * d_radial_dr2 * 2.0 * y + 2.0 * self.p1 * x + self.p2 * 2.0 * y,
            y * d_radial_dr2 * 2.0 * x + self.p1 * 2.0 * x + 2.0 * self.p2 * y,
            radial + y * d_radial_dr2 * 2.0 * y + self.p1 * 6.0 * y + 2.0 * self.p2 * x,
        );
        (Vector2::new(xd, yd), jac)
    }
}

/// A camera's intrinsics and image size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

/// Intrinsic parameters in the order of [`Intrinsics::intrinsics_jacobian`]'s columns.
pub const INTRINSIC_PARAMETERS: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

impl Intrinsics {
    /// A distortion-free camera with the principal point at the image centre.
    pub fn ideal(width: u32, height: u32, focal: f64) -> Self {
        Self {
            width,
            height,
            fx: focal,
            fy: focal,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
            distortion: Distortion::default(),
        }
    }

    /// The 3 × 3 camera matrix.
    pub fn matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Projects a point in the camera frame to pixels.
    pub fn project(&self, p: &Point3<f64>) -> Result<Point2<f64>, CalibrationError> {
        self.project_with_jacobian(p).map(|(px, _)| px)
    }

    /// Projects a point and returns d(pixel)/d(point in the camera frame).
    pub fn project_with_jacobian(
        &self,
        p: &Point3<f64>,
    ) -> Result<(Point2<f64>, Matrix2x3<f64>), CalibrationError> {
        let in_front = p.z > 1e-9 && p.coords.iter().all(|v| v.is_finite());
        if !in_front {
            return Err(CalibrationError::BehindCamera {
                point: [p.x, p.y, p.z],
            });
        }
        let inv_z = 1.0 / p.z;
        let normalised = Vector2::new(p.x * inv_z, p.y * inv_z);
        let d_normalised = Matrix2x3::new(
            inv_z,
            0.0,
            -p.x * inv_z * inv_z,
            0.0,
            inv_z,
            -p.y * inv_z * inv_z,
        );
        let (distorted, d_distorted) = self.distortion.apply(&normalised);
        let pixel = Point2::new(
            self.fx * distorted.x + self.cx,
            self.fy * distorted.y + self.cy,
        );
        let focal = Matrix2::new(self.fx, 0.0, 0.0, self.fy);
        Ok((pixel, focal * d_distorted * d_normalised))
    }

    /// d(pixel)/d(fx, fy, cx, cy, k1, k2, p1, p2, k3) at a point in the camera frame.
    pub fn intrinsics_jacobian(
        &self,
        p: &Point3<f64>,
    ) -> Result<SMatrix<f64, 2, 9>, CalibrationError> {
        let in_front = p.z > 1e-9;
        if !in_front {
            return Err(CalibrationError::BehindCamera {
                point: [p.x, p.y, p.z],
            });
        }
        let (x, y) = (p.x / p.z, p.y / p.z);
        let (d, _) = self.distortion.apply(&Vector2::new(x, y));
        let r2 = x * x + y * y;
        let (fx, fy) = (self.fx, self.fy);
        let mut j = SMatrix::<f64, 2, 9>::zeros();
        j[(0, 0)] = d.x;
        j[(1, 1)] = d.y;
        j[(0, 2)] = 1.0;
        j[(1, 3)] = 1.0;
        for (col, radial) in [(4, r2), (5, r2 * r2), (8, r2 * r2 * r2)] {
            j[(0, col)] = fx * x * radial;
            j[(1, col)] = fy * y * radial;
        }
        j[(0, 6)] = fx * 2.0 * x * y;
        j[(1, 6)] = fy * (r2 + 2.0 * y * y);
        j[(0, 7)] = fx * (r2 + 2.0 * x * x);
        j[(1, 7)] = fy * 2.0 * x * y;
        Ok(j)
    }

    /// The normalised, undistorted image coordinates of a pixel (Gauss–Newton on the distortion,
    /// which also covers strong distortion where OpenCV's fixed-point iteration drifts).
    pub fn undistort(&self, pixel: &Point2<f64>) -> Result<Vector2<f64>, CalibrationError> {
        let target = Vector2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        let mut p = target;
        for _ in 0..50 {
            let (d, jac) = self.distortion.apply(&p);
            let residual = d - target;
            if residual.norm() < 1e-14 {
                return Ok(p);
            }
            let Some(step) = jac.try_inverse().map(|inv| inv * residual) else {
                break;
            };
            p -= step;
        }
        let (d, _) = self.distortion.apply(&p);
        if (d - target).norm() < 1e-10 {
            Ok(p)
        } else {
            Err(CalibrationError::Undistortion {
                pixel: [pixel.x, pixel.y],
            })
        }
    }

    /// True when a pixel lies on the image (within half a pixel of its edges).
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        (-0.5..self.width as f64 - 0.5).contains(&pixel.x)
            && (-0.5..self.height as f64 - 0.5).contains(&pixel.y)
    }
}

/// A named, calibrated camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub name: String,
    pub intrinsics: Intrinsics,
    /// World → camera.
    pub t_cam_world: Isometry3<f64>,
}

impl Camera {
    /// Projects a world point to pixels.
    pub fn project_world(&self, p: &Point3<f64>) -> Result<Point2<f64>, CalibrationError> {
        self.intrinsics.project(&(self.t_cam_world * p))
    }

    /// The optical centre in the world frame.
    pub fn centre(&self) -> Point3<f64> {
        Point3::from(self.t_cam_world.inverse().translation.vector)
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn camera() -> Intrinsics {
        Intrinsics {
            width: 1280,
            height: 800,
            fx: 900.0,
            fy: 905.0,
            cx: 640.5,
            cy: 399.0,
            distortion: Distortion {
                k1: -0.28,
                k2: 0.09,
                p1: 0.001,
                p2: -0.0005,
                k3: -0.01,
            },
        }
    }

    #[test]
    fn a_pinhole_projects_through_its_principal_point() -> Result<(), CalibrationError> {
        let c = Intrinsics::ideal(640, 480, 500.0);
        let px = c.project(&Point3::new(0.0, 0.0, 2.0))?;
        assert_eq!(px, Point2::new(319.5, 239.5));
        let px = c.project(&Point3::new(0.2, -0.1, 2.0))?;
        assert!((px - Point2::new(369.5, 214.5)).norm() < 1e-12);
        assert!(c.project(&Point3::new(0.0, 0.0, -1.0)).is_err());
        Ok(())
    }

    proptest! {
        #[test]
        fn the_point_jacobian_matches_finite_differences(x in -0.6f64..0.6, y in -0.4f64..0.4, z in 0.5f64..3.0) {
            let c = camera();
            let p = Point3::new(x * z, y * z, z);
            let (_, jac) = c.project_with_jacobian(&p).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let h = 1e-7;
            for axis in 0..3 {
                let mut a = p;
                let mut b = p;
                a[axis] += h;
                b[axis] -= h;
                let (pa, pb) = (c.project(&a), c.project(&b));
                let (Ok(pa), Ok(pb)) = (pa, pb) else { return Err(TestCaseError::fail("projection")) };
                let fd = (pa - pb) / (2.0 * h);
                prop_assert!((fd - jac.column(axis)).norm() < 1e-3 * (1.0 + jac.column(axis).norm()), "axis {axis}");
            }
        }

        #[test]
        fn the_intrinsics_jacobian_matches_finite_differences(x in -0.6f64..0.6, y in -0.4f64..0.4) {
            let c = camera();
            let p = Point3::new(x, y, 1.0);
            let jac = c.intrinsics_jacobian(&p).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let h = 1e-6;
            for k in 0..9 {
                let perturb = |s: f64| {
                    let mut c = c;
                    let mut d = c.distortion.to_array();
                    match k {
                        0 => c.fx += s,
                        1 => c.fy += s,
                        2 => c.cx += s,
                        3 => c.cy += s,
                        _ => { let i = [0, 1, 2, 3, 4][k - 4]; d[i] += s; }
                    }
                    c.distortion = Distortion::from_array(d);
                    c.project(&p)
                };
                let (Ok(a), Ok(b)) = (perturb(h), perturb(-h)) else { return Err(TestCaseError::fail("projection")) };
                let fd = (a - b) / (2.0 * h);
                prop_assert!((fd - jac.column(k)).norm() < 1e-4 * (1.0 + jac.column(k).norm()), "{}", INTRINSIC_PARAMETERS[k]);
            }
        }

        #[test]
        fn undistortion_inverts_the_projection(x in -0.6f64..0.6, y in -0.4f64..0.4) {
            let c = camera();
            let px = c.project(&Point3::new(x, y, 1.0)).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let back = c.undistort(&px).map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert!((back - Vector2::new(x, y)).norm() < 1e-9);
        }
    }

    #[test]
    fn the_camera_centre_is_where_the_pose_puts_it() {
        let t_world_cam = Isometry3::new(
            nalgebra::Vector3::new(1.0, 2.0, 1.5),
            nalgebra::Vector3::new(0.1, 2.0, -0.3),
        );
        let cam = Camera {
            name: "cam0".into(),
            intrinsics: camera(),
            t_cam_world: t_world_cam.inverse(),
        };
        assert!((cam.centre() - Point3::new(1.0, 2.0, 1.5)).norm() < 1e-12);
    }
}
