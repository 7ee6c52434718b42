//! AX = YB through OpenCV's `calibrateRobotWorldHandEye`: the cross-check of
//! [`crate::registration`], on the same pose pairs and with the same refusals.
//!
//! OpenCV solves `cTw · wTb = cTg · gTb` with `cTw` the pattern in the camera ("world2cam"),
//! `gTb` the robot base in the gripper ("base2gripper"), and returns `wTb` ("base2world") and
//! `cTg` ("gripper2cam"). Our A_i X = Y B_i is the same equation term for term: A = T_world_marker
//! goes in as world2cam, B = T_base_flange as base2gripper, and X = T_marker_flange comes back as
//! base2world, Y = T_world_base as gripper2cam. OpenCV's names are only names here.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use opencv::calib3d::{self, RobotWorldHandEyeCalibrationMethod};
use opencv::core::{Mat, Vector};
use opencv::prelude::*;

use crate::CalibrationError;
use crate::markers::cv_error;
use crate::registration::{Registration, check_conditioning, nearest_rotation, residual_rms};

/// OpenCV's closed-form methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Shah 2013 (Kronecker product and SVD), the method our closed form follows.
    Shah,
    /// Li, Wang and Wu 2010 (dual quaternions, simultaneous rotation and translation).
    Li,
}

impl Method {
    fn cv(self) -> RobotWorldHandEyeCalibrationMethod {
        match self {
            Method::Shah => RobotWorldHandEyeCalibrationMethod::CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
            Method::Li => RobotWorldHandEyeCalibrationMethod::CALIB_ROBOT_WORLD_HAND_EYE_LI,
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Method::Shah => "OpenCV Shah",
            Method::Li => "OpenCV Li",
        })
    }
}

/// X = T_marker_flange and Y = T_world_base from pose pairs (A = T_world_marker,
/// B = T_base_flange) by OpenCV's closed form; the pairs are checked first as
/// [`crate::registration::solve`] checks them. `iterations` is 0: OpenCV does not refine.
pub fn solve(
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
    method: Method,
) -> Result<Registration, CalibrationError> {
    check_conditioning(pairs)?;
    let what = format!("calibrateRobotWorldHandEye ({method})");
    let cv = cv_error(&what);
    let mut r_a: Vector<Mat> = Vector::new();
    let mut t_a: Vector<Mat> = Vector::new();
    let mut r_b: Vector<Mat> = Vector::new();
    let mut t_b: Vector<Mat> = Vector::new();
    for (a, b) in pairs {
        for (pose, r, t) in [(a, &mut r_a, &mut t_a), (b, &mut r_b, &mut t_b)] {
            let m = pose.rotation.to_rotation_matrix().into_inner();
            let rows: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
            let v = pose.translation.vector;
            r.push(Mat::from_slice_2d(&rows).map_err(&cv)?);
            t.push(Mat::from_slice_2d(&[[v.x], [v.y], [v.z]]).map_err(&cv)?);
        }
    }
    let (mut r_x, mut t_x, mut r_y, mut t_y) = (
        Mat::default(),
        Mat::default(),
        Mat::default(),
        Mat::default(),
    );
    calib3d::calibrate_robot_world_hand_eye(
        &r_a,
        &t_a,
        &r_b,
        &t_b,
        &mut r_x,
        &mut t_x,
        &mut r_y,
        &mut t_y,
        method.cv(),
    )
    .map_err(&cv)?;
    let x = pose(&r_x, &t_x, &what)?;
    let y = pose(&r_y, &t_y, &what)?;
    let (rotation_rms, translation_rms) = residual_rms(pairs, &x, &y);
    Ok(Registration {
        x,
        y,
        rotation_rms,
        translation_rms,
        iterations: 0,
    })
}

/// A pose from OpenCV's 3 × 3 rotation and 3 × 1 translation, refusing non-finite output.
fn pose(r: &Mat, t: &Mat, what: &str) -> Result<Isometry3<f64>, CalibrationError> {
    let cv = cv_error(what);
    let mut m = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            m[(i, j)] = *r.at_2d::<f64>(i as i32, j as i32).map_err(&cv)?;
        }
    }
    let v = Vector3::new(
        *t.at::<f64>(0).map_err(&cv)?,
        *t.at::<f64>(1).map_err(&cv)?,
        *t.at::<f64>(2).map_err(&cv)?,
    );
    if m.iter().chain(v.iter()).any(|x| !x.is_finite()) {
        return Err(CalibrationError::Registration {
            detail: format!("{what} returned non-finite values: R {m:?}, t {v:?}"),
        });
    }
    Ok(Isometry3::from_parts(
        Translation3::from(v),
        UnitQuaternion::from_rotation_matrix(&nearest_rotation(&m)),
    ))
}
