//! Intrinsic calibration of one camera from board views (OpenCV's `calibrateCamera`), with
//! outlier views rejected and the reprojection RMS reported per view and for the camera.
//!
//! Honest on few views: each parameter comes with its standard deviation (OpenCV's extended
//! calibration), the corners' coverage of the image is measured, and the distortion model
//! follows the evidence. Where the corners never reach the outer image, k3 (then k2) is held at
//! zero, but only when the focal length is then as well determined as with the coefficient free
//! (within [`SIGMA_SLACK`]): on four near-frontal real photos, holding k3 doubles fx's
//! uncertainty, and the full model stays. Warnings say when the focal length or the principal point is
//! uncertain beyond the stated bounds, and what to do about it.

use nalgebra::Isometry3;
use opencv::calib3d;
use opencv::core::{Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;
use serde::Serialize;

use crate::CalibrationError;
use crate::camera::{Distortion, Intrinsics};
use crate::markers::{BoardPoints, cv_error};
use crate::pnp::{pose_from_cv, reprojection_rms};

/// Corners reaching less than this share of the half-diagonal leave k3 (an r⁶ term) to
/// extrapolation: the model without it is tried.
pub const REACH_FOR_K3: f64 = 0.7;
/// ... and less than this, k2 as well.
pub const REACH_FOR_K2: f64 = 0.45;
/// Holding a coefficient at zero is taken when the focal length's standard deviation grows by no
/// more than this factor (fewer free parameters usually make it smaller).
pub const SIGMA_SLACK: f64 = 1.1;
/// The coverage grid: columns and rows of cells over the image.
pub const COVERAGE_GRID: (usize, usize) = (8, 6);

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
    /// The standard deviation of each parameter (0 for a coefficient held at zero).
    pub sigma: IntrinsicsSigma,
    /// Where the corners of the views used fell.
    pub coverage: Coverage,
    /// The distortion coefficients solved for, and why.
    pub model: ModelChoice,
    /// What a person should know before trusting the result (empty when nothing).
    pub warnings: Vec<String>,
}

/// Standard deviations of the intrinsics, from OpenCV's `calibrateCameraExtended` (pixels for
/// the camera matrix).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct IntrinsicsSigma {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl IntrinsicsSigma {
    /// The focal lengths' larger relative standard deviation (NaN when either is).
    pub fn focal_share(&self, k: &Intrinsics) -> f64 {
        let (x, y) = (self.fx / k.fx, self.fy / k.fy);
        if x.is_nan() || y.is_nan() {
            f64::NAN
        } else {
            x.max(y)
        }
    }
}

/// Where a camera's board corners fell in its image.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Coverage {
    /// The farthest corner from the image centre, as a share of the half-diagonal.
    pub reach: f64,
    /// Cells of the [`COVERAGE_GRID`] with at least one corner...
    pub cells: usize,
    /// ... of this many.
    pub of_cells: usize,
    /// Every corner of the views used, pixels.
    #[serde(skip)]
    pub corners: Vec<[f64; 2]>,
    /// Per cell of the grid, row by row: whether a corner fell in it.
    #[serde(skip)]
    pub covered: Vec<bool>,
}

impl Coverage {
    /// The coverage of `views` (those `used`) in a `width × height` image.
    pub fn of(width: u32, height: u32, views: &[(String, BoardPoints)], used: &[bool]) -> Self {
        let (w, h) = (f64::from(width), f64::from(height));
        let (columns, rows) = COVERAGE_GRID;
        let mut covered = vec![false; columns * rows];
        let mut corners = Vec::new();
        let mut reach: f64 = 0.0;
        for ((_, points), _) in views.iter().zip(used).filter(|(_, u)| **u) {
            for (_, p) in points {
                corners.push([p.x, p.y]);
                reach = reach.max((p.x - w / 2.0).hypot(p.y - h / 2.0) / (w / 2.0).hypot(h / 2.0));
                let c = ((p.x / w * columns as f64).floor().max(0.0) as usize).min(columns - 1);
                let r = ((p.y / h * rows as f64).floor().max(0.0) as usize).min(rows - 1);
                covered[r * columns + c] = true;
            }
        }
        Self {
            reach,
            cells: covered.iter().filter(|c| **c).count(),
            of_cells: columns * rows,
            corners,
            covered,
        }
    }
}

/// The distortion coefficients a calibration solved for (k1, p1 and p2 always; the others held
/// at zero when not), and the evidence that chose them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelChoice {
    pub k2: bool,
    pub k3: bool,
    pub reason: String,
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
    /// Hold k3, then k2, at zero where the corners do not reach the outer image and the focal
    /// length is as certain without them ([`REACH_FOR_K3`], [`REACH_FOR_K2`], [`SIGMA_SLACK`]).
    pub follow_evidence: bool,
    /// A warning when a focal length's standard deviation exceeds this share of it...
    pub max_focal_sigma: f64,
    /// ... or the principal point's exceeds this many pixels.
    pub max_centre_sigma_px: f64,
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
            follow_evidence: true,
            max_focal_sigma: 0.01,
            max_centre_sigma_px: 5.0,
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
    let problem = Problem {
        camera,
        size: (width, height),
        board,
        views,
    };
    let mut used = initial_selection(board, views, options);
    let mut flags = 0;
    if !options.k3 {
        flags |= calib3d::CALIB_FIX_K3;
    }
    for _round in 0..4 {
        let round = problem.solve(&used, flags, options)?;
        let outliers = round.fit.outliers(&round.chosen, options);
        if outliers.is_empty() {
            return problem.report(round, &used, flags, options);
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

/// One camera's calibration problem: its name (for errors), image size, board and views.
struct Problem<'a> {
    camera: &'a str,
    size: (u32, u32),
    board: &'a [nalgebra::Point3<f64>],
    views: &'a [(String, BoardPoints)],
}

/// One solve over the views used: what OpenCV found and how each view fits it.
struct Round {
    chosen: Vec<usize>,
    intrinsics: Intrinsics,
    sigma: IntrinsicsSigma,
    fit: ViewFit,
}

impl Problem<'_> {
    /// Solves over the `used` views with OpenCV's `flags`.
    fn solve(
        &self,
        used: &[bool],
        flags: i32,
        options: &IntrinsicsOptions,
    ) -> Result<Round, CalibrationError> {
        let chosen: Vec<usize> = (0..self.views.len()).filter(|&i| used[i]).collect();
        if chosen.len() < 3 {
            return Err(camera_error(
                self.camera,
                format!(
                    "{} usable board views (with at least {} points); intrinsics need 3 or more, 15+ for a good result",
                    chosen.len(),
                    options.min_points
                ),
            ));
        }
        let (object, image) = cv_points(self.board, self.views, &chosen);
        let solution = CvCalibration::run(self.camera, self.size, &object, &image, flags)?;
        let (width, height) = self.size;
        let intrinsics = solution.intrinsics(self.camera, width, height)?;
        let fit = ViewFit::of(
            self.board,
            self.views,
            &chosen,
            used,
            &intrinsics,
            &solution,
        )?;
        Ok(Round {
            sigma: solution.sigma()?,
            chosen,
            intrinsics,
            fit,
        })
    }

    /// The report of the final views: the distortion model chosen on them (from `round`, solved
    /// with `flags`), its standard deviations and the warnings.
    fn report(
        &self,
        round: Round,
        used: &[bool],
        flags: i32,
        options: &IntrinsicsOptions,
    ) -> Result<IntrinsicsReport, CalibrationError> {
        let (width, height) = self.size;
        let coverage = Coverage::of(width, height, self.views, used);
        let (round, model) = self.choose_model(round, used, flags, &coverage, options)?;
        let warnings = warnings(&round, &coverage, options);
        Ok(IntrinsicsReport {
            intrinsics: round.intrinsics,
            rms: (round.fit.sq / round.fit.count as f64).sqrt(),
            views: round.fit.reports,
            sigma: round.sigma,
            coverage,
            model,
            warnings,
        })
    }

    /// Holds k3, then k2, at zero where the corners stay short of the outer image, as long as
    /// the focal length comes out as certain as with the coefficient free.
    fn choose_model(
        &self,
        mut round: Round,
        used: &[bool],
        mut flags: i32,
        coverage: &Coverage,
        options: &IntrinsicsOptions,
    ) -> Result<(Round, ModelChoice), CalibrationError> {
        let reach = format!(
            "the corners reach {:.0} % of the half-diagonal",
            coverage.reach * 100.0
        );
        let mut model = ModelChoice {
            k2: true,
            k3: options.k3,
            reason: if options.k3 {
                format!("k1, k2, p1, p2, k3 free: {reach}")
            } else {
                "k3 held at zero as asked".into()
            },
        };
        if !options.follow_evidence {
            return Ok((round, model));
        }
        let steps = [
            (REACH_FOR_K3, calib3d::CALIB_FIX_K3, "k3"),
            (REACH_FOR_K2, calib3d::CALIB_FIX_K2, "k2"),
        ];
        let mut held_names: Vec<&str> = Vec::new();
        for (needed, fix, name) in steps {
            if coverage.reach >= needed {
                break;
            }
            let short = format!("{reach}, short of the {:.0} % {name} needs", needed * 100.0);
            if flags & fix == 0 {
                let held = self.solve(used, flags | fix, options)?;
                let (free_share, held_share) = (
                    round.sigma.focal_share(&round.intrinsics),
                    held.sigma.focal_share(&held.intrinsics),
                );
                // A σ that is not a number keeps the free model.
                if held_share.is_nan()
                    || free_share.is_nan()
                    || held_share > free_share * SIGMA_SLACK
                {
                    let kept = format!(
                        "{name} kept: {short}, but holding it at zero leaves the focal length less certain (σ {:.1} % against {:.1} %)",
                        held_share * 100.0,
                        free_share * 100.0
                    );
                    model.reason = if held_names.is_empty() {
                        format!("k1, k2, p1, p2, k3 free; {kept}")
                    } else {
                        format!("{} held at zero; {kept}", held_names.join(", "))
                    };
                    break;
                }
                flags |= fix;
                round = held;
            }
            held_names.push(name);
            model.reason = format!(
                "{} held at zero: {short}; the focal length is as certain without it",
                held_names.join(" and ")
            );
        }
        model.k3 &= !held_names.contains(&"k3");
        model.k2 = !held_names.contains(&"k2");
        Ok((round, model))
    }
}

/// What a person should know about a result before trusting it.
fn warnings(round: &Round, coverage: &Coverage, options: &IntrinsicsOptions) -> Vec<String> {
    let (k, sigma) = (&round.intrinsics, &round.sigma);
    let mut warnings = Vec::new();
    // A σ that is not a number warns too.
    let focal = sigma.focal_share(k);
    if focal.is_nan() || focal > options.max_focal_sigma {
        warnings.push(format!(
            "the focal length is uncertain: fx {:.1} ± {:.1}, fy {:.1} ± {:.1} px (over {:.0} %); add views with the board tilted 30–45° at several distances",
            k.fx,
            sigma.fx,
            k.fy,
            sigma.fy,
            options.max_focal_sigma * 100.0
        ));
    }
    let centre = sigma.cx.max(sigma.cy);
    if sigma.cx.is_nan() || sigma.cy.is_nan() || centre > options.max_centre_sigma_px {
        warnings.push(format!(
            "the principal point is uncertain: cx {:.1} ± {:.1}, cy {:.1} ± {:.1} px (over {} px); add tilted views all over the image",
            k.cx, sigma.cx, k.cy, sigma.cy, options.max_centre_sigma_px
        ));
    }
    if coverage.reach < REACH_FOR_K3 {
        warnings.push(format!(
            "the corners cover {} of {} cells and reach {:.0} % of the half-diagonal: the distortion is extrapolated beyond; add views with the board near the image's edges and corners",
            coverage.cells,
            coverage.of_cells,
            coverage.reach * 100.0
        ));
    }
    warnings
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
    /// The intrinsics' standard deviations (fx, fy, cx, cy, k1, k2, p1, p2, k3, …).
    sigma: Mat,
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
        let mut sigma = Mat::default();
        let (mut sigma_extrinsics, mut per_view) = (Mat::default(), Mat::default());
        calib3d::calibrate_camera_extended(
            object,
            image,
            Size::new(width as i32, height as i32),
            &mut matrix,
            &mut dist,
            &mut rvecs,
            &mut tvecs,
            &mut sigma,
            &mut sigma_extrinsics,
            &mut per_view,
            flags,
            TermCriteria::new(3, 60, 1e-10).map_err(cv_error("criteria"))?,
        )
        .map_err(|e| camera_error(camera, format!("OpenCV calibrateCamera failed: {e}")))?;
        Ok(Self {
            matrix,
            dist,
            rvecs,
            tvecs,
            sigma,
        })
    }

    /// The intrinsics' standard deviations.
    fn sigma(&self) -> Result<IntrinsicsSigma, CalibrationError> {
        let s = |i: i32| {
            self.sigma
                .at::<f64>(i)
                .copied()
                .map_err(cv_error("standard deviations"))
        };
        Ok(IntrinsicsSigma {
            fx: s(0)?,
            fy: s(1)?,
            cx: s(2)?,
            cy: s(3)?,
            k1: s(4)?,
            k2: s(5)?,
            p1: s(6)?,
            p2: s(7)?,
            k3: s(8)?,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_standard_deviation_that_is_not_a_number_warns() {
        let intrinsics = Intrinsics::ideal(640, 480, 500.0);
        let round = Round {
            chosen: Vec::new(),
            intrinsics,
            sigma: IntrinsicsSigma {
                fx: 0.5,
                fy: f64::NAN,
                cx: 0.5,
                cy: f64::NAN,
                ..IntrinsicsSigma::default()
            },
            fit: ViewFit {
                reports: Vec::new(),
                sq: 0.0,
                count: 0,
                rms_used: Vec::new(),
            },
        };
        assert!(round.sigma.focal_share(&intrinsics).is_nan());
        let coverage = Coverage {
            reach: 0.9,
            cells: 48,
            of_cells: 48,
            corners: Vec::new(),
            covered: vec![true; 48],
        };
        let warnings = warnings(&round, &coverage, &IntrinsicsOptions::default());
        assert_eq!(warnings.len(), 2, "{warnings:?}");
        assert!(warnings[0].contains("focal length") && warnings[1].contains("principal point"));
    }
}
