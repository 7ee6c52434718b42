//! Intrinsic calibration of one camera from board views (OpenCV's `calibrateCamera`), with
//! outlier views rejected and the reprojection RMS reported per view and for the camera.

use nalgebra::Isometry3;
use opencv::calib3d;
use opencv::core::{Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;

use crate::CalibrationError;
use crate::camera::{Distortion, Intrinsics};
use crate::markers::{BoardPoints, cv_error};
use crate::pnp::{pose_from_cv, reprojection_rms};

/// One view's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewReport {
    pub name: String,
    pub points: usize,
    /// Reprojection RMS in the final calibration, pixels (per point).
    pub rms: f64,
    /// False for views left out (too few points, or rejected as outliers).
    pub used: bool,
    /// The board's pose in the camera.
    pub t_cam_board: Option<Isometry3<f64>>,
}

/// A camera's intrinsic calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct IntrinsicsReport {
    pub intrinsics: Intrinsics,
    /// Over the views used, pixels (per point).
    pub rms: f64,
    pub views: Vec<ViewReport>,
}

/// Settings of [`calibrate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntrinsicsOptions {
    /// Fewest points a view must have.
    pub min_points: usize,
    /// A view is an outlier when its RMS exceeds this many times the median view RMS...
    pub outlier_factor: f64,
    /// ... and this many pixels.
    pub outlier_floor_px: f64,
    /// Estimate k3 (needs views reaching the image corners).
    pub k3: bool,
    /// At most this many views enter the solve, spread evenly over those given (OpenCV's
    /// dense solver grows with the cube of the view count: 100 views take minutes).
    pub max_views: usize,
}

impl Default for IntrinsicsOptions {
    fn default() -> Self {
        Self {
            min_points: 8,
            outlier_factor: 3.0,
            outlier_floor_px: 0.5,
            k3: true,
            max_views: 40,
        }
    }
}

/// Calibrates one camera of `width × height` from `views` (name, points) of a board whose points
/// are `board` (by point id). Errors name the camera.
pub fn calibrate(
    camera: &str,
    width: u32,
    height: u32,
    board: &[nalgebra::Point3<f64>],
    views: &[(String, BoardPoints)],
    options: &IntrinsicsOptions,
) -> Result<IntrinsicsReport, CalibrationError> {
    let mut used = initial_selection(board, views, options);
    let mut flags = 0;
    if !options.k3 {
        flags |= calib3d::CALIB_FIX_K3;
    }
    for _round in 0..4 {
        let chosen: Vec<usize> = (0..views.len()).filter(|&i| used[i]).collect();
        if chosen.len() < 3 {
            return Err(camera_error(
                camera,
                format!(
                    "{} usable board views (with at least {} points); intrinsics need 3 or more, 15+ for a good result",
                    chosen.len(),
                    options.min_points
                ),
            ));
        }
        let (object, image) = cv_points(board, views, &chosen);
        let solution = CvCalibration::run(camera, (width, height), &object, &image, flags)?;
        let intrinsics = solution.intrinsics(camera, width, height)?;
        let fit = ViewFit::of(board, views, &chosen, &used, &intrinsics, &solution)?;
        let outliers = fit.outliers(&chosen, options);
        if outliers.is_empty() {
            return Ok(IntrinsicsReport {
                intrinsics,
                rms: (fit.sq / fit.count as f64).sqrt(),
                views: fit.reports,
            });
        }
        for i in outliers {
            used[i] = false;
        }
    }
    Err(camera_error(
        camera,
        "outlier views kept appearing after four rounds of rejection; check the detections".into(),
    ))
}

/// A calibration error that names `camera`.
fn camera_error(camera: &str, detail: String) -> CalibrationError {
    CalibrationError::Calibration {
        what: format!("camera {camera}"),
        detail,
    }
}

/// Whether a view's points span both board axes (ChArUco corners on one line carry no
/// homography).
fn planar_enough(board: &[nalgebra::Point3<f64>], points: &BoardPoints) -> bool {
    let xs: Vec<_> = points.iter().map(|(id, _)| board[*id as usize]).collect();
    let spread_x = xs.iter().map(|p| p.x).fold(f64::MIN, f64::max)
        - xs.iter().map(|p| p.x).fold(f64::MAX, f64::min);
    let spread_y = xs.iter().map(|p| p.y).fold(f64::MIN, f64::max)
        - xs.iter().map(|p| p.y).fold(f64::MAX, f64::min);
    spread_x > 1e-9 && spread_y > 1e-9
}

/// The views the first round uses: those with enough points, spanning the board, with known
/// ids, thinned evenly to at most `max_views` (3 at least).
fn initial_selection(
    board: &[nalgebra::Point3<f64>],
    views: &[(String, BoardPoints)],
    options: &IntrinsicsOptions,
) -> Vec<bool> {
    let mut used: Vec<bool> = views
        .iter()
        .map(|(_, p)| {
            p.len() >= options.min_points
                && planar_enough(board, p)
                && p.iter().all(|(id, _)| (*id as usize) < board.len())
        })
        .collect();
    let usable: Vec<usize> = (0..views.len()).filter(|&i| used[i]).collect();
    if usable.len() > options.max_views.max(3) {
        let keep: std::collections::BTreeSet<usize> = (0..options.max_views.max(3))
            .map(|k| usable[k * usable.len() / options.max_views.max(3)])
            .collect();
        for i in usable {
            used[i] = keep.contains(&i);
        }
    }
    used
}

/// The board points and pixels of the `chosen` views, as OpenCV takes them.
fn cv_points(
    board: &[nalgebra::Point3<f64>],
    views: &[(String, BoardPoints)],
    chosen: &[usize],
) -> (Vector<Vector<Point3f>>, Vector<Vector<Point2f>>) {
    let mut object: Vector<Vector<Point3f>> = Vector::new();
    let mut image: Vector<Vector<Point2f>> = Vector::new();
    for &i in chosen {
        let points = &views[i].1;
        object.push(
            points
                .iter()
                .map(|(id, _)| {
                    let p = board[*id as usize];
                    Point3f::new(p.x as f32, p.y as f32, p.z as f32)
                })
                .collect(),
        );
        image.push(
            points
                .iter()
                .map(|(_, u)| Point2f::new(u.x as f32, u.y as f32))
                .collect(),
        );
    }
    (object, image)
}

/// What OpenCV's `calibrateCamera` found: camera matrix, distortion, and the board pose of
/// each chosen view.
struct CvCalibration {
    matrix: Mat,
    dist: Mat,
    rvecs: Vector<Mat>,
    tvecs: Vector<Mat>,
}

impl CvCalibration {
    /// Runs `calibrateCamera` on `object` and `image` for an image of `size`; the error names
    /// the camera.
    fn run(
        camera: &str,
        (width, height): (u32, u32),
        object: &Vector<Vector<Point3f>>,
        image: &Vector<Vector<Point2f>>,
        flags: i32,
    ) -> Result<Self, CalibrationError> {
        let mut matrix = Mat::default();
        let mut dist = Mat::default();
        let mut rvecs: Vector<Mat> = Vector::new();
        let mut tvecs: Vector<Mat> = Vector::new();
        calib3d::calibrate_camera(
            object,
            image,
            Size::new(width as i32, height as i32),
            &mut matrix,
            &mut dist,
            &mut rvecs,
            &mut tvecs,
            flags,
            TermCriteria::new(3, 60, 1e-10).map_err(cv_error("criteria"))?,
        )
        .map_err(|e| camera_error(camera, format!("OpenCV calibrateCamera failed: {e}")))?;
        Ok(Self {
            matrix,
            dist,
            rvecs,
            tvecs,
        })
    }

    /// The intrinsics found; the error names the camera when the solve diverged.
    fn intrinsics(
        &self,
        camera: &str,
        width: u32,
        height: u32,
    ) -> Result<Intrinsics, CalibrationError> {
        let (matrix, dist) = (&self.matrix, &self.dist);
        let at = |m: &Mat, r: i32, c: i32| {
            m.at_2d::<f64>(r, c)
                .copied()
                .map_err(cv_error("camera matrix"))
        };
        let d = |i: i32| dist.at::<f64>(i).copied().map_err(cv_error("distortion"));
        let intrinsics = Intrinsics {
            width,
            height,
            fx: at(matrix, 0, 0)?,
            fy: at(matrix, 1, 1)?,
            cx: at(matrix, 0, 2)?,
            cy: at(matrix, 1, 2)?,
            distortion: Distortion {
                k1: d(0)?,
                k2: d(1)?,
                p1: d(2)?,
                p2: d(3)?,
                k3: d(4)?,
            },
        };
        if ![intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
        {
            return Err(camera_error(
                camera,
                format!(
                    "calibration diverged (camera matrix {matrix:?}); check the board file's sizes"
                ),
            ));
        }
        Ok(intrinsics)
    }

    /// The board pose found in the `k`-th chosen view.
    fn pose(&self, k: usize) -> Result<Isometry3<f64>, CalibrationError> {
        pose_from_cv(
            &self.rvecs.get(k).map_err(cv_error("rvec"))?,
            &self.tvecs.get(k).map_err(cv_error("tvec"))?,
        )
    }
}

/// Every view's report under one round's intrinsics, and the figures of the views used.
struct ViewFit {
    reports: Vec<ViewReport>,
    /// Sum of squared residuals over the views used (RMS² × points per view).
    sq: f64,
    /// Points in the views used.
    count: usize,
    /// The RMS of each view used.
    rms_used: Vec<f64>,
}

impl ViewFit {
    /// Reports every view: the chosen ones at the pose OpenCV found, the others at their own
    /// planar pose (RMS infinite without one).
    fn of(
        board: &[nalgebra::Point3<f64>],
        views: &[(String, BoardPoints)],
        chosen: &[usize],
        used: &[bool],
        intrinsics: &Intrinsics,
        solution: &CvCalibration,
    ) -> Result<Self, CalibrationError> {
        let mut reports = Vec::with_capacity(views.len());
        let mut sq = 0.0;
        let mut count = 0;
        let mut rms_used = Vec::new();
        for (i, (name, points)) in views.iter().enumerate() {
            let pose = chosen
                .iter()
                .position(|&c| c == i)
                .map(|k| solution.pose(k))
                .transpose()?;
            let (object, image) = correspondences(board, points);
            let pose = match pose {
                Some(p) => Some(p),
                None => crate::pnp::planar_pose(intrinsics, &object, &image)?.map(|(p, _)| p),
            };
            let rms = pose.as_ref().map_or(f64::INFINITY, |p| {
                reprojection_rms(intrinsics, p, &object, &image)
            });
            if used[i] {
                sq += rms * rms * points.len() as f64;
                count += points.len();
                rms_used.push(rms);
            }
            reports.push(ViewReport {
                name: name.clone(),
                points: points.len(),
                rms,
                used: used[i],
                t_cam_board: pose,
            });
        }
        Ok(Self {
            reports,
            sq,
            count,
            rms_used,
        })
    }

    /// The chosen views whose RMS exceeds `outlier_factor` × the median of the views used and
    /// `outlier_floor_px`.
    fn outliers(&self, chosen: &[usize], options: &IntrinsicsOptions) -> Vec<usize> {
        let mut rms_used = self.rms_used.clone();
        rms_used.sort_by(f64::total_cmp);
        let median = rms_used[rms_used.len() / 2];
        let threshold = (options.outlier_factor * median).max(options.outlier_floor_px);
        chosen
            .iter()
            .copied()
            .filter(|&i| self.reports[i].rms > threshold)
            .collect()
    }
}

/// The board points and pixels of a view's points whose ids the board has.
fn correspondences(
    board: &[nalgebra::Point3<f64>],
    points: &BoardPoints,
) -> (Vec<nalgebra::Point3<f64>>, Vec<nalgebra::Point2<f64>>) {
    points
        .iter()
        .filter_map(|(id, px)| board.get(*id as usize).map(|p| (*p, *px)))
        .unzip()
}

/// One camera's job for [`calibrate_many`]: name, image size and views.
pub type CameraViews = (String, (u32, u32), Vec<(String, BoardPoints)>);

/// [`calibrate`] for many cameras at once, one per worker thread (0 = one per core); results in
/// the order of `cameras`.
pub fn calibrate_many(
    cameras: &[CameraViews],
    board: &[nalgebra::Point3<f64>],
    options: &IntrinsicsOptions,
    threads: usize,
) -> Vec<Result<IntrinsicsReport, CalibrationError>> {
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let workers = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    };
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<IntrinsicsReport, CalibrationError>>>> =
        Mutex::new((0..cameras.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..workers.min(cameras.len()) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some((name, (w, h), views)) = cameras.get(i) else {
                        break;
                    };
                    let report = calibrate(name, *w, *h, board, views, options);
                    if let Ok(mut all) = results.lock() {
                        all[i] = Some(report);
                    }
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_default()
        .into_iter()
        .zip(cameras)
        .map(|(r, (name, _, _))| {
            r.unwrap_or_else(|| {
                Err(CalibrationError::Calibration {
                    what: format!("camera {name}"),
                    detail: "the calibration thread failed".into(),
                })
            })
        })
        .collect()
}
