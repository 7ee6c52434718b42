//! Extrinsic calibration of many cameras from simultaneous board views.
//!
//! 1. Each view's board pose by PnP in its camera (initial intrinsics from [`crate::intrinsics`]).
//! 2. A camera graph whose edges carry the corners two cameras saw of the same board pose; the
//!    maximum spanning tree, rooted at the best-connected camera, chains robust averages of the
//!    pairwise relative poses into a start for every camera. Cameras the tree cannot reach are
//!    named in the error.
//! 3. A bundle adjustment over camera poses, board poses and (optionally) intrinsics: Levenberg–
//!    Marquardt on the normal equations with the board poses eliminated by a Schur complement
//!    (each board pose is a 6 × 6 block; the reduced camera system is at most 16 × 15 unknowns,
//!    solved dense). A Huber-robust pass, then observations beyond `outlier_factor` × the 75th
//!    percentile are dropped, then a final pass with the plain squared loss.
//! 4. The gauge (the root camera is held fixed while solving) is then moved so that the board of
//!    the chosen frame sits at the chosen pose in the world.
//!
//! Why our own solver: the problem is a textbook bundle adjustment with a tiny camera block and
//! thousands of independent 6-DoF board blocks. The Schur complement exploits exactly that
//! structure with `nalgebra` alone; a general sparse least-squares crate would factorise the same
//! system without knowing its block structure, and pull in another linear-algebra stack.

use std::collections::BTreeMap;

use indicatif::ProgressBar;
use nalgebra::{DMatrix, DVector, Isometry3, Matrix6, Point2, Point3, SMatrix, SVector, Vector6};

use crate::CalibrationError;
use crate::camera::{Camera, Intrinsics};
use crate::lie::{left_update, robust_mean, skew};
use crate::markers::BoardPoints;
use crate::pnp::planar_pose;

/// Parameters per camera in the solver: pose (6) then intrinsics (9, in
/// [`crate::camera::INTRINSIC_PARAMETERS`] order).
const CAM: usize = 15;

/// One camera's view of the board at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    pub camera: usize,
    pub frame: usize,
    pub points: BoardPoints,
}

/// Which intrinsics the bundle adjustment refines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntrinsicsRefinement {
    /// Keep the initial intrinsics.
    Fixed,
    /// fx, fy, cx, cy, k1, k2, p1, p2.
    Standard,
    /// All nine, k3 included.
    ///
    /// Under both, a camera's k2 or k3 that its initial intrinsics hold at zero stays there.
    Full,
}

/// Settings of [`calibrate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    pub intrinsics: IntrinsicsRefinement,
    /// Huber threshold of the robust pass, pixels.
    pub robust_px: f64,
    /// Outliers: beyond this many times the 75th percentile of the residuals...
    pub outlier_factor: f64,
    /// ... and beyond this many pixels: 0.5, as for one camera's intrinsics. Clean corners put
    /// the 75th percentile near 0.1 px, where a floor of 1 px kept the few corners the detector
    /// misplaced by 0.5–1 px in the final squared-loss pass: on a rendered 16-camera rig they
    /// alone took the worst camera from 0.075° to 0.120° off.
    pub outlier_floor_px: f64,
    pub max_iterations: usize,
    /// The frame whose board defines the world frame...
    pub world_frame: usize,
    /// ... placed at this pose in the world (T_world_board).
    pub t_world_board: Isometry3<f64>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            intrinsics: IntrinsicsRefinement::Standard,
            robust_px: 1.0,
            outlier_factor: 5.0,
            outlier_floor_px: 0.5,
            max_iterations: 100,
            world_frame: 0,
            t_world_board: Isometry3::identity(),
        }
    }
}

/// Per-camera figures of the result.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraStats {
    pub name: String,
    pub views: usize,
    pub observations: usize,
    pub outliers: usize,
    /// Over its inlier observations, pixels (per point).
    pub rms: f64,
    /// The standard deviation of its centre (m) and of its orientation (rad) from the bundle
    /// adjustment, relative to the spanning tree's root camera (zero for the root itself, whose
    /// pose fixes the gauge): the cameras with the largest need more views shared with the
    /// others.
    pub sigma_centre: f64,
    pub sigma_angle: f64,
    /// The farthest inlier corner from the image centre, as a share of the half-diagonal: below
    /// [`REACH_FOR_ORIENTATION`] the camera's principal point and its orientation trade off.
    pub reach: f64,
}

/// The reach ([`CameraStats::reach`]) under which a camera's corners stay too near the image
/// centre to tell a shift of its principal point from a turn of the camera: over the middle of
/// the image both move every corner alike, and only the corners far out tell them apart. On a
/// rendered 16-camera rig (`rig bench calibration`) with the board over a 1.2 × 0.8 m patch of
/// the table and up to 0.8 m above it, the corners of 14 of the 16 cameras reached 41–54 %,
/// their orientation σ were 0.029–0.043° and the worst camera was off by 0.075°; over the whole
/// 1.6 × 1.2 m table and up to 1 m above it, two cameras' reached 53 and 54 % and the others'
/// 55–80 %, the σ were 0.016–0.024° and the worst camera was off by 0.050°.
pub const REACH_FOR_ORIENTATION: f64 = 0.55;

/// The calibrated rig.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub cameras: Vec<Camera>,
    /// T_world_board per frame (`None` for frames no camera saw well).
    pub board_poses: Vec<Option<Isometry3<f64>>>,
    /// Over all inlier observations, pixels (per point).
    pub rms: f64,
    /// RMS of the spanning-tree start, pixels.
    pub initial_rms: f64,
    pub stats: Vec<CameraStats>,
    /// Every inlier residual's length, pixels.
    pub residuals: Vec<f64>,
    /// The spanning tree: (parent, child, shared corners).
    pub tree: Vec<(usize, usize, usize)>,
    pub iterations: usize,
}

impl Calibration {
    /// What a person should know before trusting the cameras' poses, each camera named with what
    /// to do: those whose corners stay near the image centre ([`REACH_FOR_ORIENTATION`]), and
    /// those whose orientation σ is not a number or stands out (over twice the rig's median).
    pub fn warnings(&self) -> Vec<String> {
        let mut sigmas: Vec<f64> = self
            .stats
            .iter()
            .map(|s| s.sigma_angle)
            .filter(|s| s.is_finite() && *s > 0.0)
            .collect();
        sigmas.sort_by(f64::total_cmp);
        let median = sigmas.get(sigmas.len() / 2).copied();
        let mut out = Vec::new();
        let near: Vec<&CameraStats> = self
            .stats
            .iter()
            .filter(|s| s.reach.is_nan() || s.reach < REACH_FOR_ORIENTATION)
            .collect();
        if !near.is_empty() {
            let largest = near
                .iter()
                .map(|s| s.sigma_angle)
                .fold(0.0, f64::max)
                .to_degrees();
            out.push(format!(
                "{}: the board's corners reach less than the {:.0} % of the half-diagonal that tells a camera's principal point from its orientation (their orientation σ up to {largest:.3}°); show {} the board nearer the image's edges and corners",
                near.iter()
                    // Whole percent, rounded down: 54.6 % is short of 55 %.
                    .map(|s| format!("{} ({:.0} %)", s.name, (s.reach * 100.0).floor()))
                    .collect::<Vec<_>>()
                    .join(", "),
                REACH_FOR_ORIENTATION * 100.0,
                if near.len() == 1 { "it" } else { "them" }
            ));
        }
        for s in &self.stats {
            if s.sigma_angle.is_nan() {
                out.push(format!(
                    "{}: its orientation's σ is not a number: the views it shares with the others do not fix its pose",
                    s.name
                ));
            } else if let Some(m) = median.filter(|m| s.sigma_angle > 2.0 * m) {
                out.push(format!(
                    "{}: its orientation's σ {:.3}° is over twice the rig's median ({:.3}°); give it more board views shared with its neighbours",
                    s.name,
                    s.sigma_angle.to_degrees(),
                    m.to_degrees()
                ));
            }
        }
        out
    }
}

#[derive(Debug, Clone, Copy)]
struct Observation {
    camera: usize,
    frame: usize,
    point: Point3<f64>,
    pixel: Point2<f64>,
    inlier: bool,
}

#[derive(Debug, Clone)]
struct State {
    /// T_cam_root.
    poses: Vec<Isometry3<f64>>,
    intrinsics: Vec<Intrinsics>,
    /// T_root_board by frame index (dense over solved frames).
    boards: Vec<Isometry3<f64>>,
}

fn calibration_error(detail: String) -> CalibrationError {
    CalibrationError::Calibration {
        what: "multi-camera calibration".into(),
        detail,
    }
}

/// Calibrates `initial` cameras (name, intrinsics) from `views` of a board with points `board`.
pub fn calibrate(
    board: &[Point3<f64>],
    initial: &[(String, Intrinsics)],
    views: &[View],
    options: &Options,
    progress: &ProgressBar,
) -> Result<Calibration, CalibrationError> {
    let n_cams = initial.len();
    let n_frames = views.iter().map(|v| v.frame + 1).max().unwrap_or(0);
    // 1. Board pose per view.
    progress.set_message("board poses in each view");
    let t_cam_board = board_pose_per_view(board, initial, views)?;
    // 2. Camera graph, spanning tree, and the start of every unknown.
    let graph = CameraGraph::of(views, &t_cam_board, n_cams);
    require_a_view_in_every_camera(initial, views, &t_cam_board)?;
    let tree = SpanningTree::grow(&graph, initial)?;
    let starts = BoardStarts::average(&graph, views, &t_cam_board, &tree.poses, n_frames);
    let world = starts.index_of(options.world_frame).ok_or_else(|| {
        calibration_error(format!(
            "the world frame is the board of frame {}, but no camera saw that board well enough",
            options.world_frame
        ))
    })?;
    let mut observations = observations_of(board, views, &t_cam_board, &starts.frame_index);
    let mut state = State {
        poses: tree.poses,
        intrinsics: initial.iter().map(|(_, k)| *k).collect(),
        boards: starts.poses,
    };
    let active = active_parameters(initial, tree.root, options.intrinsics);
    let initial_rms = rms(&state, &observations);
    // 3. Robust pass, outlier rejection, final pass.
    let iterations = adjust(&mut state, &mut observations, &active, options, progress)?;
    let lengths = residual_lengths(&state, &observations);
    // 4. The world frame.
    let t_world_root = options.t_world_board * state.boards[world].inverse();
    let cameras = cameras_in_world(initial, &state, t_world_root.inverse());
    let board_poses = boards_in_world(&state, &starts.frames, t_world_root, n_frames);
    let mut fit = InlierFit::of(initial, views, &t_cam_board, &observations, &lengths);
    for (s, (centre, angle)) in fit.stats.iter_mut().zip(pose_uncertainty(
        &state,
        &observations,
        &Layout::of(&active),
    )) {
        (s.sigma_centre, s.sigma_angle) = (centre, angle);
    }
    Ok(Calibration {
        cameras,
        board_poses,
        rms: fit.rms,
        initial_rms,
        stats: fit.stats,
        residuals: fit.residuals,
        tree: tree.edges,
        iterations,
    })
}

/// The board's pose in its camera for each view (`None` with under 6 points or a poor fit);
/// the error names a view whose camera `initial` lacks.
fn board_pose_per_view(
    board: &[Point3<f64>],
    initial: &[(String, Intrinsics)],
    views: &[View],
) -> Result<Vec<Option<Isometry3<f64>>>, CalibrationError> {
    let n_cams = initial.len();
    let mut t_cam_board: Vec<Option<Isometry3<f64>>> = Vec::with_capacity(views.len());
    for v in views {
        if v.camera >= n_cams {
            return Err(calibration_error(format!(
                "a view names camera {} of {n_cams}",
                v.camera
            )));
        }
        let (object, image): (Vec<_>, Vec<_>) = v
            .points
            .iter()
            .filter(|(id, _)| (*id as usize) < board.len())
            .map(|(id, px)| (board[*id as usize], *px))
            .unzip();
        let pose = if object.len() >= 6 {
            planar_pose(&initial[v.camera].1, &object, &image)?
                .filter(|(_, rms)| *rms < 5.0)
                .map(|(p, _)| p)
        } else {
            None
        };
        t_cam_board.push(pose);
    }
    Ok(t_cam_board)
}

/// Which cameras saw the same board pose: the edges of the spanning tree.
struct CameraGraph {
    /// The views with a board pose, by frame.
    by_frame: BTreeMap<usize, Vec<usize>>,
    /// Corners two cameras saw of the same board pose, `weight[a][b]`.
    weight: Vec<Vec<usize>>,
    /// Candidates for T_ca_cb by (ca, cb).
    relative: BTreeMap<(usize, usize), Vec<Isometry3<f64>>>,
}

impl CameraGraph {
    /// The graph of `n_cams` cameras from the views that have a board pose.
    fn of(views: &[View], t_cam_board: &[Option<Isometry3<f64>>], n_cams: usize) -> Self {
        let mut by_frame: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (i, v) in views.iter().enumerate() {
            if t_cam_board[i].is_some() {
                by_frame.entry(v.frame).or_default().push(i);
            }
        }
        let mut weight = vec![vec![0usize; n_cams]; n_cams];
        let mut relative: BTreeMap<(usize, usize), Vec<Isometry3<f64>>> = BTreeMap::new();
        for members in by_frame.values() {
            for &a in members {
                for &b in members {
                    let (ca, cb) = (views[a].camera, views[b].camera);
                    if ca == cb {
                        continue;
                    }
                    let shared = views[a].points.len().min(views[b].points.len());
                    weight[ca][cb] += shared;
                    if let (Some(ta), Some(tb)) = (t_cam_board[a], t_cam_board[b]) {
                        // T_ca_cb
                        relative
                            .entry((ca, cb))
                            .or_default()
                            .push(ta * tb.inverse());
                    }
                }
            }
        }
        Self {
            by_frame,
            weight,
            relative,
        }
    }
}

/// Refuses a rig with a camera that has no view with a board pose, naming every such camera.
fn require_a_view_in_every_camera(
    initial: &[(String, Intrinsics)],
    views: &[View],
    t_cam_board: &[Option<Isometry3<f64>>],
) -> Result<(), CalibrationError> {
    let n_cams = initial.len();
    let seen: Vec<bool> = (0..n_cams)
        .map(|c| {
            views
                .iter()
                .zip(t_cam_board)
                .any(|(v, t)| v.camera == c && t.is_some())
        })
        .collect();
    let blind: Vec<&str> = (0..n_cams)
        .filter(|&c| !seen[c])
        .map(|c| initial[c].0.as_str())
        .collect();
    if !blind.is_empty() {
        return Err(calibration_error(format!(
            "no usable board view (6+ points with a pose) in camera(s) {}",
            blind.join(", ")
        )));
    }
    Ok(())
}

/// The maximum spanning tree of the camera graph and the camera poses chained along it.
struct SpanningTree {
    /// The best-connected camera, held fixed while solving.
    root: usize,
    /// T_cam_root per camera.
    poses: Vec<Isometry3<f64>>,
    /// (parent, child, shared corners).
    edges: Vec<(usize, usize, usize)>,
}

impl SpanningTree {
    /// Prim's maximum spanning tree from the best-connected camera, each child's pose the robust
    /// mean of its relative poses to its parent; the error names the cameras it cannot reach.
    fn grow(
        graph: &CameraGraph,
        initial: &[(String, Intrinsics)],
    ) -> Result<Self, CalibrationError> {
        let n_cams = initial.len();
        let weight = &graph.weight;
        let root = (0..n_cams)
            .max_by_key(|&c| weight[c].iter().sum::<usize>())
            .unwrap_or(0);
        let mut in_tree = vec![false; n_cams];
        in_tree[root] = true;
        let mut edges = Vec::new();
        let mut poses = vec![Isometry3::identity(); n_cams];
        loop {
            let best = (0..n_cams)
                .filter(|&p| in_tree[p])
                .flat_map(|p| (0..n_cams).map(move |c| (p, c)))
                .filter(|&(p, c)| !in_tree[c] && weight[p][c] > 0)
                .max_by_key(|&(p, c)| weight[p][c]);
            let Some((parent, child)) = best else { break };
            let candidates = &graph.relative[&(child, parent)];
            let t_child_parent = robust_mean(candidates, 0.1, 0.1, 0.1).ok_or_else(|| {
                calibration_error(format!(
                    "no relative pose between {} and {}",
                    initial[child].0, initial[parent].0
                ))
            })?;
            poses[child] = t_child_parent * poses[parent];
            in_tree[child] = true;
            edges.push((parent, child, weight[parent][child]));
        }
        require_every_camera_reached(&in_tree, initial)?;
        Ok(Self { root, poses, edges })
    }
}

/// Refuses a tree that left cameras out, naming them and the group it reached.
fn require_every_camera_reached(
    in_tree: &[bool],
    initial: &[(String, Intrinsics)],
) -> Result<(), CalibrationError> {
    let n_cams = initial.len();
    let unreachable: Vec<&str> = (0..n_cams)
        .filter(|&c| !in_tree[c])
        .map(|c| initial[c].0.as_str())
        .collect();
    if !unreachable.is_empty() {
        let reached: Vec<&str> = (0..n_cams)
            .filter(|&c| in_tree[c])
            .map(|c| initial[c].0.as_str())
            .collect();
        return Err(calibration_error(format!(
            "camera(s) {} share no board view with the group {} (show the board to both at the same instant)",
            unreachable.join(", "),
            reached.join(", ")
        )));
    }
    Ok(())
}

/// The board poses the solver starts from, in the root camera's frame.
struct BoardStarts {
    /// Index into `poses` by frame (`usize::MAX` for a frame without one).
    frame_index: Vec<usize>,
    /// T_root_board of the solved frames.
    poses: Vec<Isometry3<f64>>,
    /// The frame of each of `poses`.
    frames: Vec<usize>,
}

impl BoardStarts {
    /// Each frame's board pose as the robust mean of those its cameras saw, moved into the root
    /// frame by the cameras' start poses `t_cam_root`.
    fn average(
        graph: &CameraGraph,
        views: &[View],
        t_cam_board: &[Option<Isometry3<f64>>],
        t_cam_root: &[Isometry3<f64>],
        n_frames: usize,
    ) -> Self {
        let mut frame_index = vec![usize::MAX; n_frames];
        let mut poses = Vec::new();
        let mut frames = Vec::new();
        for (&frame, members) in &graph.by_frame {
            let candidates: Vec<Isometry3<f64>> = members
                .iter()
                .filter_map(|&i| t_cam_board[i].map(|t| t_cam_root[views[i].camera].inverse() * t))
                .collect();
            if let Some(mean) = robust_mean(&candidates, 0.1, 0.2, 0.2) {
                frame_index[frame] = poses.len();
                poses.push(mean);
                frames.push(frame);
            }
        }
        Self {
            frame_index,
            poses,
            frames,
        }
    }

    /// Where `frame`'s board is in `poses`, if it has a start.
    fn index_of(&self, frame: usize) -> Option<usize> {
        self.frame_index
            .get(frame)
            .copied()
            .filter(|&i| i != usize::MAX)
    }
}

/// Every board point seen in a view that has a board pose, of a frame that has a start.
fn observations_of(
    board: &[Point3<f64>],
    views: &[View],
    t_cam_board: &[Option<Isometry3<f64>>],
    frame_index: &[usize],
) -> Vec<Observation> {
    let mut observations = Vec::new();
    for (i, v) in views.iter().enumerate() {
        if t_cam_board[i].is_none() || frame_index[v.frame] == usize::MAX {
            continue;
        }
        for (id, px) in &v.points {
            if let Some(p) = board.get(*id as usize) {
                observations.push(Observation {
                    camera: v.camera,
                    frame: frame_index[v.frame],
                    point: *p,
                    pixel: *px,
                    inlier: true,
                });
            }
        }
    }
    observations
}

/// Which of each camera's parameters the solver moves: the pose of all but the root, and the
/// intrinsics that `refinement` names, less k2 and k3 where the camera's initial intrinsics hold
/// them at zero exactly (a fit never lands there: [`crate::intrinsics`] held them, as its views'
/// corners did not reach far enough out, and the same views cannot free them here).
fn active_parameters(
    initial: &[(String, Intrinsics)],
    root: usize,
    refinement: IntrinsicsRefinement,
) -> Vec<[bool; CAM]> {
    let mut active = vec![[true; CAM]; initial.len()];
    for (c, mask) in active.iter_mut().enumerate() {
        let distortion = initial[c].1.distortion;
        for (j, a) in mask.iter_mut().enumerate() {
            *a = match j {
                0..6 => c != root,
                11 => refinement != IntrinsicsRefinement::Fixed && distortion.k2 != 0.0,
                14 => refinement == IntrinsicsRefinement::Full && distortion.k3 != 0.0,
                _ => refinement != IntrinsicsRefinement::Fixed,
            };
        }
    }
    active
}

/// The robust pass, the outlier rejection and the final pass; returns the steps taken.
fn adjust(
    state: &mut State,
    observations: &mut [Observation],
    active: &[[bool; CAM]],
    options: &Options,
    progress: &ProgressBar,
) -> Result<usize, CalibrationError> {
    let mut iterations = 0;
    progress.set_length(2 * options.max_iterations as u64);
    iterations += solve(
        state,
        observations,
        active,
        Some(options.robust_px),
        options.max_iterations,
        progress,
        "robust pass",
    )?;
    mark_outliers(state, observations, options);
    progress.set_position(options.max_iterations as u64);
    iterations += solve(
        state,
        observations,
        active,
        None,
        options.max_iterations,
        progress,
        "final pass",
    )?;
    progress.set_position(2 * options.max_iterations as u64);
    Ok(iterations)
}

/// Marks as outliers the observations beyond `outlier_factor` × the 75th percentile of the
/// residuals and beyond `outlier_floor_px`; the others as inliers.
fn mark_outliers(state: &State, observations: &mut [Observation], options: &Options) {
    let lengths = residual_lengths(state, observations);
    let mut sorted = lengths.clone();
    sorted.sort_by(f64::total_cmp);
    let p75 = sorted.get(sorted.len() * 3 / 4).copied().unwrap_or(0.0);
    let threshold = (options.outlier_factor * p75).max(options.outlier_floor_px);
    for (o, l) in observations.iter_mut().zip(&lengths) {
        o.inlier = *l <= threshold;
    }
}

/// Each observation's residual length, pixels (infinite behind the camera).
fn residual_lengths(state: &State, observations: &[Observation]) -> Vec<f64> {
    observations
        .iter()
        .map(|o| residual(state, o).map_or(f64::INFINITY, |r| r.norm()))
        .collect()
}

/// The solved cameras with their poses moved from the root frame into the world.
fn cameras_in_world(
    initial: &[(String, Intrinsics)],
    state: &State,
    t_root_world: Isometry3<f64>,
) -> Vec<Camera> {
    (0..initial.len())
        .map(|c| Camera {
            name: initial[c].0.clone(),
            intrinsics: state.intrinsics[c],
            t_cam_world: state.poses[c] * t_root_world,
        })
        .collect()
}

/// T_world_board per frame (`None` for frames without a solved board).
fn boards_in_world(
    state: &State,
    frames: &[usize],
    t_world_root: Isometry3<f64>,
    n_frames: usize,
) -> Vec<Option<Isometry3<f64>>> {
    let mut board_poses = vec![None; n_frames];
    for (k, &frame) in frames.iter().enumerate() {
        board_poses[frame] = Some(t_world_root * state.boards[k]);
    }
    board_poses
}

/// The figures of the inlier residuals, per camera and over all.
struct InlierFit {
    stats: Vec<CameraStats>,
    /// Every inlier residual's length, pixels.
    residuals: Vec<f64>,
    /// Over all inliers, pixels (per point).
    rms: f64,
}

impl InlierFit {
    /// Counts views, inliers and outliers per camera and the RMS of the residual `lengths`.
    fn of(
        initial: &[(String, Intrinsics)],
        views: &[View],
        t_cam_board: &[Option<Isometry3<f64>>],
        observations: &[Observation],
        lengths: &[f64],
    ) -> Self {
        let mut stats: Vec<CameraStats> = initial
            .iter()
            .enumerate()
            .map(|(c, (name, _))| CameraStats {
                name: name.clone(),
                views: views
                    .iter()
                    .zip(t_cam_board)
                    .filter(|(v, t)| v.camera == c && t.is_some())
                    .count(),
                observations: 0,
                outliers: 0,
                rms: 0.0,
                sigma_centre: 0.0,
                sigma_angle: 0.0,
                reach: 0.0,
            })
            .collect();
        let mut residuals = Vec::new();
        let (mut sq, mut n) = (0.0, 0usize);
        for (o, l) in observations.iter().zip(lengths) {
            let s = &mut stats[o.camera];
            if o.inlier {
                let k = &initial[o.camera].1;
                let (w, h) = (f64::from(k.width) / 2.0, f64::from(k.height) / 2.0);
                let reach = (o.pixel.x - w).hypot(o.pixel.y - h) / w.hypot(h);
                if reach.is_finite() {
                    s.reach = s.reach.max(reach);
                }
                s.observations += 1;
                s.rms += l * l;
                sq += l * l;
                n += 1;
                residuals.push(*l);
            } else {
                s.outliers += 1;
            }
        }
        for s in &mut stats {
            s.rms = (s.rms / s.observations.max(1) as f64).sqrt();
        }
        Self {
            stats,
            residuals,
            rms: (sq / n.max(1) as f64).sqrt(),
        }
    }
}

/// Each camera's (σ centre, m; σ orientation, rad) at the solution `state`: the camera block of
/// the inverse Gauss–Newton matrix with the board poses eliminated (the Schur complement,
/// undamped), scaled by the residuals' variance per degree of freedom. A pose step is a left
/// update (ω in the camera's frame, then v added to its translation), so to first order the
/// centre moves by −Rᵀv: its σ is that of v, and the orientation's that of ω. NaN where the
/// system does not invert.
fn pose_uncertainty(
    state: &State,
    observations: &[Observation],
    layout: &Layout,
) -> Vec<(f64, f64)> {
    let n_cams = state.poses.len();
    let normal = NormalEquations::of(state, observations, None);
    let ReducedSystem { s, .. } = ReducedSystem::of(&normal, layout, 0.0);
    let inliers: Vec<&Observation> = observations.iter().filter(|o| o.inlier).collect();
    let sq: f64 = inliers
        .iter()
        .filter_map(|o| residual(state, o))
        .map(|r| r.norm_squared())
        .sum();
    let unknowns = layout.dim + 6 * state.boards.len();
    let variance = sq / (2 * inliers.len()).saturating_sub(unknowns).max(1) as f64;
    let Some(inverse) = s.cholesky().map(|c| c.inverse()) else {
        return vec![(f64::NAN, f64::NAN); n_cams];
    };
    (0..n_cams)
        .map(|c| {
            let sum = |range: std::ops::Range<usize>| -> f64 {
                layout.index[c]
                    .iter()
                    .enumerate()
                    .filter(|(_, j)| range.contains(j))
                    .map(|(a, _)| inverse[(layout.offset[c] + a, layout.offset[c] + a)])
                    .sum()
            };
            ((variance * sum(3..6)).sqrt(), (variance * sum(0..3)).sqrt())
        })
        .collect()
}

/// Residual (projected − observed) of one observation; `None` behind the camera.
fn residual(state: &State, o: &Observation) -> Option<nalgebra::Vector2<f64>> {
    let p = state.poses[o.camera] * (state.boards[o.frame] * o.point);
    state.intrinsics[o.camera]
        .project(&p)
        .ok()
        .map(|px| px - o.pixel)
}

fn rms(state: &State, observations: &[Observation]) -> f64 {
    let (mut sq, mut n) = (0.0, 0usize);
    for o in observations.iter().filter(|o| o.inlier) {
        sq += residual(state, o).map_or(1e6, |r| r.norm_squared());
        n += 1;
    }
    (sq / n.max(1) as f64).sqrt()
}

/// Robust (Huber) or plain cost of the inliers.
fn cost(state: &State, observations: &[Observation], huber: Option<f64>) -> f64 {
    observations
        .iter()
        .filter(|o| o.inlier)
        .map(|o| {
            let e = residual(state, o).map_or(1e3, |r| r.norm());
            match huber {
                Some(d) if e > d => d * (e - d / 2.0),
                _ => 0.5 * e * e,
            }
        })
        .sum()
}

/// Levenberg–Marquardt iterations; returns how many steps were taken.
fn solve(
    state: &mut State,
    observations: &[Observation],
    active: &[[bool; CAM]],
    huber: Option<f64>,
    max_iterations: usize,
    progress: &ProgressBar,
    stage: &str,
) -> Result<usize, CalibrationError> {
    let layout = Layout::of(active);
    let mut damping = Damping {
        lambda: 1e-3,
        cost: cost(state, observations, huber),
    };
    let start_position = progress.position();
    let mut steps = 0;
    for iteration in 0..max_iterations {
        let normal = NormalEquations::of(state, observations, huber);
        if normal.largest_gradient(&layout) < 1e-10 {
            break;
        }
        let outcome = damping.step(state, observations, huber, &normal, &layout);
        if outcome != Outcome::Rejected {
            steps += 1;
        }
        if outcome == Outcome::Converged {
            return Ok(steps);
        }
        progress.set_position(start_position + iteration as u64 + 1);
        progress.set_message(format!(
            "{stage}: iteration {}, RMS {:.4} px",
            iteration + 1,
            rms(state, observations)
        ));
        if outcome == Outcome::Rejected {
            break;
        }
    }
    Ok(steps)
}

/// Where each camera's active parameters sit in the reduced camera system.
struct Layout {
    /// First row of each camera's block; the last entry is the system's size.
    offset: Vec<usize>,
    dim: usize,
    /// The active parameters of each camera, in order.
    index: Vec<Vec<usize>>,
}

impl Layout {
    /// The layout of the parameters `active` marks.
    fn of(active: &[[bool; CAM]]) -> Self {
        let n_cams = active.len();
        let mut offset = vec![0usize; n_cams + 1];
        for c in 0..n_cams {
            offset[c + 1] = offset[c] + active[c].iter().filter(|a| **a).count();
        }
        let dim = offset[n_cams];
        let index: Vec<Vec<usize>> = active
            .iter()
            .map(|m| (0..CAM).filter(|&j| m[j]).collect())
            .collect();
        Self { offset, dim, index }
    }

    /// Camera `c`'s step over all its parameters (zero where inactive) from the reduced solution.
    fn camera_step(&self, c: usize, delta_c: &DVector<f64>) -> SVector<f64, CAM> {
        let mut full = SVector::<f64, CAM>::zeros();
        for (a, &j) in self.index[c].iter().enumerate() {
            full[j] = delta_c[self.offset[c] + a];
        }
        full
    }
}

/// The Gauss–Newton normal equations in blocks: cameras, boards, and camera–board couplings.
struct NormalEquations {
    h_cc: Vec<SMatrix<f64, CAM, CAM>>,
    g_c: Vec<SVector<f64, CAM>>,
    h_bb: Vec<Matrix6<f64>>,
    g_b: Vec<Vector6<f64>>,
    h_cb: BTreeMap<(usize, usize), SMatrix<f64, CAM, 6>>,
    /// The cameras coupled to each board pose, in camera order.
    by_board: Vec<Vec<usize>>,
}

impl NormalEquations {
    /// Sums the (Huber-weighted) contributions of the inliers at `state`.
    fn of(state: &State, observations: &[Observation], huber: Option<f64>) -> Self {
        let n_cams = state.poses.len();
        let n_boards = state.boards.len();
        let mut h_cc = vec![SMatrix::<f64, CAM, CAM>::zeros(); n_cams];
        let mut g_c = vec![SVector::<f64, CAM>::zeros(); n_cams];
        let mut h_bb = vec![Matrix6::<f64>::zeros(); n_boards];
        let mut g_b = vec![Vector6::<f64>::zeros(); n_boards];
        let mut h_cb: BTreeMap<(usize, usize), SMatrix<f64, CAM, 6>> = BTreeMap::new();
        for o in observations.iter().filter(|o| o.inlier) {
            let Some(Linearised { r, j_c, j_b }) = linearise(state, o) else {
                continue;
            };
            let w = match huber {
                Some(d) if r.norm() > d => d / r.norm(),
                _ => 1.0,
            };
            h_cc[o.camera] += w * j_c.transpose() * j_c;
            g_c[o.camera] += w * j_c.transpose() * r;
            h_bb[o.frame] += w * j_b.transpose() * j_b;
            g_b[o.frame] += w * j_b.transpose() * r;
            *h_cb
                .entry((o.camera, o.frame))
                .or_insert_with(SMatrix::zeros) += w * j_c.transpose() * j_b;
        }
        let mut by_board: Vec<Vec<usize>> = vec![Vec::new(); n_boards];
        for &(c, f) in h_cb.keys() {
            by_board[f].push(c);
        }
        Self {
            h_cc,
            g_c,
            h_bb,
            g_b,
            h_cb,
            by_board,
        }
    }

    /// The largest gradient entry over the active camera parameters and the board poses.
    fn largest_gradient(&self, layout: &Layout) -> f64 {
        self.g_c
            .iter()
            .enumerate()
            .map(|(c, g)| {
                layout.index[c]
                    .iter()
                    .map(|&j| g[j].abs())
                    .fold(0.0, f64::max)
            })
            .fold(
                self.g_b.iter().map(|g| g.amax()).fold(0.0, f64::max),
                f64::max,
            )
    }
}

/// One observation's residual and its Jacobians in its camera's parameters and its board pose.
struct Linearised {
    r: nalgebra::Vector2<f64>,
    j_c: SMatrix<f64, 2, CAM>,
    j_b: SMatrix<f64, 2, 6>,
}

/// The residual and Jacobians of observation `o` at `state` (`None` where the projection fails).
fn linearise(state: &State, o: &Observation) -> Option<Linearised> {
    let p_root = state.boards[o.frame] * o.point;
    let r_cam = state.poses[o.camera].rotation.to_rotation_matrix();
    let p_cam = state.poses[o.camera] * p_root;
    let k = &state.intrinsics[o.camera];
    let Ok((px, j_point)) = k.project_with_jacobian(&p_cam) else {
        return None;
    };
    let Ok(j_intrinsics) = k.intrinsics_jacobian(&p_cam) else {
        return None;
    };
    let r = px - o.pixel;
    let mut j_c = SMatrix::<f64, 2, CAM>::zeros();
    j_c.fixed_view_mut::<2, 3>(0, 0)
        .copy_from(&(-j_point * skew(&p_cam.coords)));
    j_c.fixed_view_mut::<2, 3>(0, 3).copy_from(&j_point);
    j_c.fixed_view_mut::<2, 9>(0, 6).copy_from(&j_intrinsics);
    let j_rot = j_point * r_cam.matrix();
    let mut j_b = SMatrix::<f64, 2, 6>::zeros();
    j_b.fixed_view_mut::<2, 3>(0, 0)
        .copy_from(&(-j_rot * skew(&p_root.coords)));
    j_b.fixed_view_mut::<2, 3>(0, 3).copy_from(&j_rot);
    Some(Linearised { r, j_c, j_b })
}

/// What one Levenberg–Marquardt iteration achieved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    /// No damped step lowered the cost.
    Rejected,
    /// A step lowered the cost.
    Accepted,
    /// A step lowered the cost by a negligible fraction: done.
    Converged,
}

/// The damping and the cost of the current state.
struct Damping {
    lambda: f64,
    cost: f64,
}

impl Damping {
    /// Tries up to ten damped steps, damping harder after each that fails, and takes the first
    /// that lowers the cost.
    fn step(
        &mut self,
        state: &mut State,
        observations: &[Observation],
        huber: Option<f64>,
        normal: &NormalEquations,
        layout: &Layout,
    ) -> Outcome {
        for _ in 0..10 {
            let ReducedSystem { s, rhs, hbb_inv } = ReducedSystem::of(normal, layout, self.lambda);
            let Some(delta_c) = solve_dense(s, &rhs) else {
                self.lambda *= 10.0;
                continue;
            };
            let candidate = stepped(state, normal, layout, &hbb_inv, &delta_c);
            let new_cost = cost(&candidate, observations, huber);
            if new_cost.is_finite() && new_cost < self.cost {
                let decrease = (self.cost - new_cost) / self.cost.max(1e-300);
                *state = candidate;
                self.cost = new_cost;
                self.lambda = (self.lambda / 3.0).max(1e-12);
                return if decrease < 1e-10 {
                    Outcome::Converged
                } else {
                    Outcome::Accepted
                };
            }
            self.lambda *= 4.0;
        }
        Outcome::Rejected
    }
}

/// The damped camera system with the board poses eliminated (Schur complement).
struct ReducedSystem {
    s: DMatrix<f64>,
    rhs: DVector<f64>,
    /// The inverse of each damped board block.
    hbb_inv: Vec<Matrix6<f64>>,
}

impl ReducedSystem {
    /// Damps the diagonal by `lambda` and eliminates every board block.
    fn of(normal: &NormalEquations, layout: &Layout, lambda: f64) -> Self {
        let (offset, index) = (&layout.offset, &layout.index);
        let (h_cc, g_c, h_cb) = (&normal.h_cc, &normal.g_c, &normal.h_cb);
        let mut s = DMatrix::<f64>::zeros(layout.dim, layout.dim);
        let mut rhs = DVector::<f64>::zeros(layout.dim);
        for c in 0..h_cc.len() {
            for (a, &ja) in index[c].iter().enumerate() {
                rhs[offset[c] + a] = g_c[c][ja];
                for (b, &jb) in index[c].iter().enumerate() {
                    s[(offset[c] + a, offset[c] + b)] = h_cc[c][(ja, jb)];
                }
                s[(offset[c] + a, offset[c] + a)] += lambda * h_cc[c][(ja, ja)].max(1e-9);
            }
        }
        let n_boards = normal.h_bb.len();
        let mut hbb_inv = Vec::with_capacity(n_boards);
        for f in 0..n_boards {
            let mut h = normal.h_bb[f];
            for d in 0..6 {
                h[(d, d)] += lambda * h[(d, d)].max(1e-9);
            }
            let inv = h.try_inverse().unwrap_or_else(Matrix6::zeros);
            for &c1 in &normal.by_board[f] {
                let a = h_cb[&(c1, f)] * inv;
                let ag = a * normal.g_b[f];
                for (i, &ji) in index[c1].iter().enumerate() {
                    rhs[offset[c1] + i] -= ag[ji];
                }
                for &c2 in &normal.by_board[f] {
                    let block = a * h_cb[&(c2, f)].transpose();
                    for (i, &ji) in index[c1].iter().enumerate() {
                        for (j, &jj) in index[c2].iter().enumerate() {
                            s[(offset[c1] + i, offset[c2] + j)] -= block[(ji, jj)];
                        }
                    }
                }
            }
            hbb_inv.push(inv);
        }
        Self { s, rhs, hbb_inv }
    }
}

/// The camera step `s · x = −rhs`: Cholesky, or LU where that fails (`None` if both do).
fn solve_dense(s: DMatrix<f64>, rhs: &DVector<f64>) -> Option<DVector<f64>> {
    match s.clone().cholesky() {
        Some(ch) => Some(ch.solve(&(-rhs))),
        None => s.lu().solve(&(-rhs)),
    }
}

/// `state` moved by the camera step `delta_c` and the board steps it implies.
fn stepped(
    state: &State,
    normal: &NormalEquations,
    layout: &Layout,
    hbb_inv: &[Matrix6<f64>],
    delta_c: &DVector<f64>,
) -> State {
    let mut candidate = state.clone();
    for c in 0..state.poses.len() {
        let full = layout.camera_step(c, delta_c);
        candidate.poses[c] = left_update(&state.poses[c], &full.fixed_rows::<6>(0).into_owned());
        add_intrinsics_step(&mut candidate.intrinsics[c], &full);
    }
    for f in 0..state.boards.len() {
        let mut g = normal.g_b[f];
        for &c in &normal.by_board[f] {
            let full = layout.camera_step(c, delta_c);
            g += normal.h_cb[&(c, f)].transpose() * full;
        }
        let delta_b = -(hbb_inv[f] * g);
        candidate.boards[f] = left_update(&state.boards[f], &delta_b);
    }
    candidate
}

/// Adds the intrinsics part of a camera's step (entries 6.., in
/// [`crate::camera::INTRINSIC_PARAMETERS`] order) to `k`.
fn add_intrinsics_step(k: &mut Intrinsics, full: &SVector<f64, CAM>) {
    k.fx += full[6];
    k.fy += full[7];
    k.cx += full[8];
    k.cy += full[9];
    k.distortion.k1 += full[10];
    k.distortion.k2 += full[11];
    k.distortion.p1 += full[12];
    k.distortion.p2 += full[13];
    k.distortion.k3 += full[14];
}
