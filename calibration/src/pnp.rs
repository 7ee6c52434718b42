//! Camera pose from known points (OpenCV's `solvePnP`), with conversions between OpenCV's
//! Rodrigues vectors and our poses, and reprojection errors in our camera model.

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::calib3d;
use opencv::core::{Mat, Point2d, Point3d, Vector};
use opencv::prelude::*;

use crate::CalibrationError;
use crate::camera::Intrinsics;
use crate::markers::cv_error;

/// OpenCV's camera matrix and distortion vector of our intrinsics.
pub fn cv_intrinsics(k: &Intrinsics) -> Result<(Mat, Mat), CalibrationError> {
    let matrix = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
        .map_err(cv_error("camera matrix"))?;
    let d = k.distortion.to_array();
    let dist = Mat::from_slice(&d)
        .map_err(cv_error("distortion"))?
        .try_clone()
        .map_err(cv_error("distortion"))?;
    Ok((matrix, dist))
}

/// A pose from OpenCV's rotation (Rodrigues) and translation vectors.
pub fn pose_from_cv(rvec: &Mat, tvec: &Mat) -> Result<Isometry3<f64>, CalibrationError> {
    let r = |m: &Mat, i: i32| m.at::<f64>(i).copied().map_err(cv_error("pose vector"));
    Ok(Isometry3::from_parts(
        Translation3::new(r(tvec, 0)?, r(tvec, 1)?, r(tvec, 2)?),
        UnitQuaternion::from_scaled_axis(Vector3::new(r(rvec, 0)?, r(rvec, 1)?, r(rvec, 2)?)),
    ))
}

/// Reprojection RMS (pixels, per point) of `object` seen at `t_cam_object`.
pub fn reprojection_rms(
    k: &Intrinsics,
    t_cam_object: &Isometry3<f64>,
    object: &[Point3<f64>],
    image: &[Point2<f64>],
) -> f64 {
    let mut sq = 0.0;
    for (x, u) in object.iter().zip(image) {
        sq += match k.project(&(t_cam_object * x)) {
            Ok(p) => (p - u).norm_squared(),
            Err(_) => 1e6,
        };
    }
    (sq / object.len().max(1) as f64).sqrt()
}

/// OpenCV's point vectors, camera matrix and distortion for a PnP problem.
struct PnpInput {
    obj: Vector<Point3d>,
    img: Vector<Point2d>,
    matrix: Mat,
    dist: Mat,
}

impl PnpInput {
    fn new(
        k: &Intrinsics,
        object: &[Point3<f64>],
        image: &[Point2<f64>],
    ) -> Result<Self, CalibrationError> {
        let (matrix, dist) = cv_intrinsics(k)?;
        Ok(Self {
            obj: object.iter().map(|p| Point3d::new(p.x, p.y, p.z)).collect(),
            img: image.iter().map(|p| Point2d::new(p.x, p.y)).collect(),
            matrix,
            dist,
        })
    }

    /// Every solution of an IPPE method, as OpenCV's rotation and translation vectors.
    fn ippe(&self, method: calib3d::SolvePnPMethod) -> Result<Vec<(Mat, Mat)>, CalibrationError> {
        let mut rvecs: Vector<Mat> = Vector::new();
        let mut tvecs: Vector<Mat> = Vector::new();
        let mut errors = Mat::default();
        let found = calib3d::solve_pnp_generic(
            &self.obj,
            &self.img,
            &self.matrix,
            &self.dist,
            &mut rvecs,
            &mut tvecs,
            false,
            method,
            &Mat::default(),
            &Mat::default(),
            &mut errors,
        )
        .map_err(cv_error("solvePnP"))?;
        Ok((0..found.max(0) as usize)
            .filter_map(|i| Some((rvecs.get(i).ok()?, tvecs.get(i).ok()?)))
            .collect())
    }
}

/// The pose of a planar point set (a board) in a camera: IPPE (both of its solutions tried), then
/// Levenberg–Marquardt refinement, the solution with the lower reprojection error kept, with that
/// error. `None` with fewer than four points or when OpenCV finds no pose.
pub fn planar_pose(
    k: &Intrinsics,
    object: &[Point3<f64>],
    image: &[Point2<f64>],
) -> Result<Option<(Isometry3<f64>, f64)>, CalibrationError> {
    if object.len() < 4 || object.len() != image.len() {
        return Ok(None);
    }
    let input = PnpInput::new(k, object, image)?;
    let mut best: Option<(Isometry3<f64>, f64)> = None;
    for (mut rvec, mut tvec) in input.ippe(calib3d::SolvePnPMethod::SOLVEPNP_IPPE)? {
        calib3d::solve_pnp_refine_lm_def(
            &input.obj,
            &input.img,
            &input.matrix,
            &input.dist,
            &mut rvec,
            &mut tvec,
        )
        .map_err(cv_error("solvePnPRefineLM"))?;
        let pose = pose_from_cv(&rvec, &tvec)?;
        let rms = reprojection_rms(k, &pose, object, image);
        if best.as_ref().is_none_or(|(_, e)| rms < *e) {
            best = Some((pose, rms));
        }
    }
    Ok(best)
}

/// Both IPPE solutions for a square marker (corners in detection order, marker frame as
/// [`crate::tracking::MarkerPlacement::corners_marker`]), unrefined: the caller's joint fit
/// refines the one it keeps.
pub fn square_poses(
    k: &Intrinsics,
    object: &[Point3<f64>; 4],
    image: &[Point2<f64>; 4],
) -> Result<Vec<Isometry3<f64>>, CalibrationError> {
    let input = PnpInput::new(k, object, image)?;
    input
        .ippe(calib3d::SolvePnPMethod::SOLVEPNP_IPPE_SQUARE)?
        .iter()
        .map(|(rvec, tvec)| pose_from_cv(rvec, tvec))
        .collect()
}
