//! The vision commands from files to files: markers detected in images, one camera's
//! intrinsics from a folder of board images, a rig's cameras put into one world frame from a
//! folder per camera, and an object tracked through such folders. Each step returns a typed
//! report: `Display` gives the text a person reads, `Serialize` the summary a script reads.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Isometry3;
use serde::Serialize;

use crate::CalibrationError;
use crate::aniposelib::{self, Metadata};
use crate::board::Board;
use crate::camera::{Camera, Intrinsics};
use crate::images::{self, ImageSet};
use crate::interop::{self, CameraExport};
use crate::intrinsics::{
    self, Coverage, IntrinsicsOptions, IntrinsicsReport, IntrinsicsSigma, ModelChoice,
};
use crate::markers::{BoardPoints, DetectorConfig, MarkerDetector, detector};
use crate::multicam::{self, IntrinsicsRefinement};
use crate::tracking::{ObjectModel, Track, TrackerOptions};
use crate::views::RigViews;

type Result<T> = std::result::Result<T, CalibrationError>;

/// A progress bar over `length` items named `what` (length 0: a spinner-like bar for work of
/// unknown length).
pub fn bar(length: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(length as u64);
    if let Ok(style) =
        ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} {msg} (ETA {eta})")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix(what.to_owned());
    bar
}

/// A board file, its warnings (a board that detects poorly) handed to `warn`.
pub fn load_board(path: &Path, warn: &mut dyn FnMut(String)) -> Result<Board> {
    let board = Board::load(path)?;
    for w in board.warnings() {
        warn(format!("{}: {w}", path.display()));
    }
    Ok(board)
}

/// The directory a file is written into, created when it is missing: found out before the
/// work rather than after it.
fn prepare_output(path: &Path) -> Result<()> {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => {
            std::fs::create_dir_all(dir).map_err(|source| CalibrationError::Io {
                path: dir.to_owned(),
                source,
            })
        }
        _ => Ok(()),
    }
}

/// One marker as found: its id and its four corners (pixels).
#[derive(Debug, Clone, Serialize)]
pub struct MarkerFound {
    pub id: u32,
    pub corners: [[f64; 2]; 4],
}

/// The markers of one image.
#[derive(Debug, Clone, Serialize)]
pub struct ImageMarkers {
    pub image: String,
    pub markers: Vec<MarkerFound>,
}

impl fmt::Display for ImageMarkers {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}: {} markers", self.image, self.markers.len())?;
        for m in &self.markers {
            let c = m.corners;
            writeln!(
                f,
                "  id {:>4}  ({:.2}, {:.2}) ({:.2}, {:.2}) ({:.2}, {:.2}) ({:.2}, {:.2})",
                m.id, c[0][0], c[0][1], c[1][0], c[1][1], c[2][0], c[2][1], c[3][0], c[3][1]
            )?;
        }
        Ok(())
    }
}

/// The markers of each image, in order; the error names the image.
pub fn detect_images(
    detector: &mut dyn MarkerDetector,
    paths: &[PathBuf],
) -> Result<Vec<ImageMarkers>> {
    let mut results = Vec::new();
    for path in paths {
        let image = images::load_grey(path)?;
        let markers = detector
            .detect(&image)
            .map_err(|e| CalibrationError::Vision {
                what: format!("detecting in {}", path.display()),
                detail: e.to_string(),
            })?;
        results.push(ImageMarkers {
            image: path.display().to_string(),
            markers: markers
                .iter()
                .map(|m| MarkerFound {
                    id: m.id,
                    corners: m.corners.map(|c| [c.x, c.y]),
                })
                .collect(),
        });
    }
    Ok(results)
}

/// A camera's pose for scripts: translation (m) and rotation as a unit quaternion w, x, y, z.
#[derive(Debug, Clone, Serialize)]
pub struct PoseSummary {
    pub translation: [f64; 3],
    pub rotation_wxyz: [f64; 4],
}

impl From<&Isometry3<f64>> for PoseSummary {
    fn from(t: &Isometry3<f64>) -> Self {
        let q = t.rotation.quaternion();
        Self {
            translation: [t.translation.x, t.translation.y, t.translation.z],
            rotation_wxyz: [q.w, q.i, q.j, q.k],
        }
    }
}

/// A calibrated camera for scripts: its name, intrinsics and T_cam_world.
#[derive(Debug, Clone, Serialize)]
pub struct CameraSummary {
    pub name: String,
    pub intrinsics: Intrinsics,
    pub t_cam_world: PoseSummary,
}

impl From<&Camera> for CameraSummary {
    fn from(camera: &Camera) -> Self {
        Self {
            name: camera.name.clone(),
            intrinsics: camera.intrinsics,
            t_cam_world: (&camera.t_cam_world).into(),
        }
    }
}

/// One camera's intrinsics from a folder of board images, as written.
#[derive(Debug, Clone)]
pub struct IntrinsicsRun {
    pub camera: Camera,
    pub report: IntrinsicsReport,
    /// The aniposelib file first, then the OpenCV and ROS files beside it, then the coverage
    /// map (`.coverage.png`).
    pub files: Vec<PathBuf>,
    /// Why the coverage map could not be drawn, if it could not.
    pub plot_warning: Option<String>,
}

/// [`IntrinsicsRun`] for `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct IntrinsicsSummary {
    pub camera: CameraSummary,
    pub rms_px: f64,
    pub views_used: usize,
    /// Each parameter's standard deviation.
    pub sigma: IntrinsicsSigma,
    pub coverage: Coverage,
    pub model: ModelChoice,
    pub warnings: Vec<String>,
    pub files: Vec<PathBuf>,
}

impl IntrinsicsRun {
    fn views_used(&self) -> usize {
        self.report.views.iter().filter(|v| v.used).count()
    }

    pub fn summary(&self) -> IntrinsicsSummary {
        IntrinsicsSummary {
            camera: (&self.camera).into(),
            rms_px: self.report.rms,
            views_used: self.views_used(),
            sigma: self.report.sigma,
            coverage: self.report.coverage.clone(),
            model: self.report.model.clone(),
            warnings: (self.report.warnings.iter())
                .chain(&self.plot_warning)
                .cloned()
                .collect(),
            files: self.files.clone(),
        }
    }
}

impl fmt::Display for IntrinsicsRun {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for v in &self.report.views {
            let status = if v.used {
                ""
            } else if v.points == 0 {
                "  (no board)"
            } else {
                "  (left out)"
            };
            writeln!(
                f,
                "{}: {} points, RMS {:.3} px{status}",
                v.name, v.points, v.rms
            )?;
        }
        let k = &self.report.intrinsics;
        writeln!(
            f,
            "{}: fx {:.2} fy {:.2} cx {:.2} cy {:.2} k1 {:.5} k2 {:.5} p1 {:.6} p2 {:.6} k3 {:.5}; RMS {:.4} px over {} views",
            self.camera.name,
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            k.distortion.k1,
            k.distortion.k2,
            k.distortion.p1,
            k.distortion.p2,
            k.distortion.k3,
            self.report.rms,
            self.views_used()
        )?;
        let s = &self.report.sigma;
        writeln!(
            f,
            "  σ: fx {:.2} fy {:.2} cx {:.2} cy {:.2} k1 {:.5} k2 {:.5} p1 {:.6} p2 {:.6} k3 {:.5}",
            s.fx, s.fy, s.cx, s.cy, s.k1, s.k2, s.p1, s.p2, s.k3
        )?;
        writeln!(f, "  distortion model: {}", self.report.model.reason)?;
        for w in self.report.warnings.iter().chain(&self.plot_warning) {
            writeln!(f, "warning: {}: {w}", self.camera.name)?;
        }
        for path in &self.files {
            writeln!(f, "wrote {}", path.display())?;
        }
        Ok(())
    }
}

/// Calibrates the camera `name` from every image in `images` showing `board` (read from
/// `board_file`, named in errors) and writes `out` (aniposelib) with its OpenCV and ROS files
/// beside it, and the coverage map of its corners (`.coverage.png`). Calibrated alone, the
/// camera is its own world frame: no pose in those files.
pub fn calibrate_intrinsics(
    board: &Board,
    board_file: &Path,
    images: &Path,
    name: &str,
    out: &Path,
) -> Result<IntrinsicsRun> {
    prepare_output(out)?;
    let files = images::list_images(images)?;
    let paths: Vec<&Path> = files.iter().map(|p| p.as_path()).collect();
    let progress = bar(paths.len(), name);
    let (size, points) = crate::views::detect_camera(board, &paths, name, &progress)?;
    progress.finish_and_clear();
    let views: Vec<(String, BoardPoints)> = files
        .iter()
        .zip(points)
        .map(|(f, p)| (f.display().to_string(), p))
        .collect();
    if views.iter().all(|(_, p)| p.is_empty()) {
        return Err(CalibrationError::Calibration {
            what: format!("camera {name}"),
            detail: format!(
                "the board of {} was found in none of the {} images in {}",
                board_file.display(),
                views.len(),
                images.display()
            ),
        });
    }
    let options = IntrinsicsOptions {
        max_views: 60,
        ..IntrinsicsOptions::default()
    };
    let report = intrinsics::calibrate(name, size.0, size.1, &board.points(), &views, &options)?;
    let camera = Camera {
        name: name.to_owned(),
        intrinsics: report.intrinsics,
        t_cam_world: Isometry3::identity(),
    };
    aniposelib::save(
        out,
        std::slice::from_ref(&camera),
        &Metadata {
            adjusted: false,
            error: report.rms,
        },
    )?;
    let exports = [CameraExport {
        camera: &camera,
        rms_px: Some(report.rms),
        with_pose: false,
    }];
    let mut files: Vec<PathBuf> = std::iter::once(out.to_owned())
        .chain(interop::write_beside(out, &exports)?)
        .collect();
    // A machine without the plot's fonts still gets its calibration.
    let coverage = out.with_extension("coverage.png");
    let plot_warning = match crate::report::write_coverage(name, size, &report.coverage, &coverage)
    {
        Ok(()) => {
            files.push(coverage);
            None
        }
        Err(e) => Some(format!("no coverage map: {e}")),
    };
    Ok(IntrinsicsRun {
        camera,
        report,
        files,
        plot_warning,
    })
}

/// How [`calibrate_rig`] runs.
#[derive(Debug, Clone, PartialEq)]
pub struct RigOptions {
    /// Board views per camera for its initial intrinsics (at least 3).
    pub intrinsics_views: usize,
    /// The file stem of the frame whose board defines the world (`None`: the first frame).
    pub world_frame: Option<String>,
    /// Where that board lies in the world (`None`: the board's frame turned over, z up).
    pub t_world_board: Option<Isometry3<f64>>,
    /// Keep each camera's own intrinsics in the bundle adjustment.
    pub fix_intrinsics: bool,
}

impl RigOptions {
    /// Views per camera for its initial intrinsics when the bundle adjustment refines them with
    /// every view: they only start it. With 12 instead of 25 a 16-camera rig's starts took 2 s
    /// instead of 10 s on two cores, and the worst camera's errors moved by 0.001° and 0.1 mm.
    pub const SEED_INTRINSICS_VIEWS: usize = 12;
    /// ... and when they are kept as they are (`fix_intrinsics`): they are the result.
    pub const FINAL_INTRINSICS_VIEWS: usize = 25;

    /// The views per camera for its initial intrinsics when none are asked for.
    pub fn default_intrinsics_views(fix_intrinsics: bool) -> usize {
        if fix_intrinsics {
            Self::FINAL_INTRINSICS_VIEWS
        } else {
            Self::SEED_INTRINSICS_VIEWS
        }
    }
}

/// A rig's cameras in one world frame, as written.
#[derive(Debug, Clone)]
pub struct RigRun {
    pub calibration: multicam::Calibration,
    /// The file stem of the frame that defines the world.
    pub world_frame: String,
    /// The aniposelib file, the report's plot and text.
    pub out: PathBuf,
    pub plot: PathBuf,
    pub text: PathBuf,
    /// The OpenCV files, then the ROS files, one of each per camera.
    pub exports: Vec<PathBuf>,
    pub seconds: f64,
    pub stages: RigStages,
}

/// Where a rig calibration's time went, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RigStages {
    /// Reading the images and finding the board in them.
    pub detection: f64,
    /// Each camera's initial intrinsics.
    pub intrinsics: f64,
    /// The bundle adjustment.
    pub adjustment: f64,
    /// The files and the report.
    pub writing: f64,
}

/// One camera of [`RigSummary`].
#[derive(Debug, Clone, Serialize)]
pub struct RigCameraSummary {
    pub camera: CameraSummary,
    pub rms_px: Option<f64>,
    pub views: Option<usize>,
    pub outliers: Option<usize>,
    /// σ of the camera's centre (m) and orientation (rad) relative to the root camera.
    pub sigma_centre_m: Option<f64>,
    pub sigma_angle_rad: Option<f64>,
    /// How far out its corners reach, a share of its half-diagonal.
    pub reach: Option<f64>,
}

/// [`RigRun`] for `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct RigSummary {
    pub rms_px: f64,
    pub initial_rms_px: f64,
    pub iterations: usize,
    pub world_frame: String,
    pub cameras: Vec<RigCameraSummary>,
    pub files: Vec<PathBuf>,
    pub seconds: f64,
    pub stages: RigStages,
    /// [`multicam::Calibration::warnings`].
    pub warnings: Vec<String>,
}

impl RigRun {
    pub fn summary(&self) -> RigSummary {
        let c = &self.calibration;
        RigSummary {
            rms_px: c.rms,
            initial_rms_px: c.initial_rms,
            iterations: c.iterations,
            world_frame: self.world_frame.clone(),
            cameras: c
                .cameras
                .iter()
                .map(|camera| {
                    let stats = c.stats.iter().find(|s| s.name == camera.name);
                    RigCameraSummary {
                        camera: camera.into(),
                        rms_px: stats.map(|s| s.rms),
                        views: stats.map(|s| s.views),
                        outliers: stats.map(|s| s.outliers),
                        sigma_centre_m: stats.map(|s| s.sigma_centre),
                        sigma_angle_rad: stats.map(|s| s.sigma_angle),
                        reach: stats.map(|s| s.reach),
                    }
                })
                .collect(),
            files: [&self.out, &self.plot, &self.text]
                .into_iter()
                .chain(&self.exports)
                .cloned()
                .collect(),
            seconds: self.seconds,
            stages: self.stages,
            warnings: c.warnings(),
        }
    }
}

impl fmt::Display for RigRun {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", crate::report::summary(&self.calibration))?;
        writeln!(
            f,
            "world frame: the board at {}; wrote {}, {} and {} in {:.1} s (detection {:.1}, intrinsics {:.1}, adjustment {:.1}, files {:.1})",
            self.world_frame,
            self.out.display(),
            self.plot.display(),
            self.text.display(),
            self.seconds,
            self.stages.detection,
            self.stages.intrinsics,
            self.stages.adjustment,
            self.stages.writing,
        )?;
        let folder = |p: Option<&PathBuf>| {
            p.and_then(|p| p.parent())
                .map_or_else(String::new, |d| d.display().to_string())
        };
        writeln!(
            f,
            "for other tools: {n} OpenCV FileStorage files in {}/, {n} ROS camera_info files in {}/",
            folder(self.exports.first()),
            folder(self.exports.last()),
            n = self.exports.len() / 2,
        )
    }
}

/// Calibrates every camera of the image set `images` (a folder per camera, the same file stem
/// for the same instant) into one world frame: detection, each camera's initial intrinsics,
/// the bundle adjustment. Writes `out` (aniposelib), its report (`.report.png`, `.report.txt`)
/// and the OpenCV and ROS files beside it. `note` gets what a person watching should know on
/// the way (each camera's initial intrinsics, a plot that could not be drawn).
pub fn calibrate_rig(
    board: &Board,
    images: &Path,
    options: &RigOptions,
    out: &Path,
    note: &mut dyn FnMut(String),
) -> Result<RigRun> {
    let started = Instant::now();
    prepare_output(out)?;
    let set = ImageSet::open(images)?;
    let world_frame = match &options.world_frame {
        Some(stem) => set.frames.iter().position(|f| f == stem).ok_or_else(|| {
            CalibrationError::Calibration {
                what: format!("--world-frame {stem}"),
                detail: format!("no image in {} has that file stem", images.display()),
            }
        })?,
        None => 0,
    };
    let points_of_board = board.points();
    let RigViews { jobs, views } = crate::views::detect_rig(board, &set, bar)?;
    let mut stages = RigStages {
        detection: started.elapsed().as_secs_f64(),
        ..RigStages::default()
    };
    let lap = Instant::now();
    let mut initial = Vec::new();
    let intrinsics_options = IntrinsicsOptions {
        max_views: options.intrinsics_views.max(3),
        ..IntrinsicsOptions::default()
    };
    for (report, (name, _, own)) in
        intrinsics::calibrate_many(&jobs, &points_of_board, &intrinsics_options, 0)
            .into_iter()
            .zip(&jobs)
    {
        let report = report?;
        note(format!(
            "{name}: {} board views, initial intrinsics RMS {:.3} px, fx {:.1} ± {:.1}; {}",
            own.iter().filter(|(_, p)| !p.is_empty()).count(),
            report.rms,
            report.intrinsics.fx,
            report.sigma.fx,
            report.model.reason
        ));
        // Refined with every view, the starts' own doubts are the adjustment's to settle (its
        // warnings follow the result); kept as they are, they are the result's.
        if options.fix_intrinsics {
            for w in &report.warnings {
                note(format!("warning: {name}: {w}"));
            }
        }
        initial.push((name.clone(), report.intrinsics));
    }
    stages.intrinsics = lap.elapsed().as_secs_f64();
    let lap = Instant::now();
    let adjustment = multicam::Options {
        t_world_board: options
            .t_world_board
            .unwrap_or_else(|| Isometry3::rotation(nalgebra::Vector3::x() * std::f64::consts::PI)),
        // k3 too where the camera's start has it free (its corners reached far enough out):
        // otherwise the start's k3, from a few views, would stay as it is.
        intrinsics: if options.fix_intrinsics {
            IntrinsicsRefinement::Fixed
        } else {
            IntrinsicsRefinement::Full
        },
        world_frame,
        ..multicam::Options::default()
    };
    let progress = bar(0, "adjusting");
    let calibration =
        multicam::calibrate(&points_of_board, &initial, &views, &adjustment, &progress)?;
    progress.finish_and_clear();
    stages.adjustment = lap.elapsed().as_secs_f64();
    let lap = Instant::now();
    aniposelib::save(
        out,
        &calibration.cameras,
        &Metadata {
            adjusted: true,
            error: calibration.rms,
        },
    )?;
    let plot = out.with_extension("report.png");
    if let Err(e) = crate::report::write_plot(&calibration, &plot) {
        note(format!("warning: no report plot: {e}"));
    }
    let text = out.with_extension("report.txt");
    std::fs::write(&text, crate::report::summary(&calibration)).map_err(|source| {
        CalibrationError::Io {
            path: text.clone(),
            source,
        }
    })?;
    let exports: Vec<CameraExport<'_>> = calibration
        .cameras
        .iter()
        .map(|camera| CameraExport {
            camera,
            rms_px: calibration
                .stats
                .iter()
                .find(|s| s.name == camera.name)
                .map(|s| s.rms),
            with_pose: true,
        })
        .collect();
    let exports = interop::write_beside(out, &exports)?;
    stages.writing = lap.elapsed().as_secs_f64();
    Ok(RigRun {
        world_frame: set.frames[world_frame].clone(),
        out: out.to_owned(),
        plot,
        text,
        exports,
        seconds: started.elapsed().as_secs_f64(),
        stages,
        calibration,
    })
}

/// An object's pose in one frame-set: tracked, or lost with the reason.
#[derive(Debug, Clone, Serialize)]
pub struct FrameTrack {
    pub frame: String,
    pub status: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position: Option<[f64; 3]>,
    /// [w, x, y, z]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quaternion: Option<[f64; 4]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_px: Option<f64>,
    pub cameras: Vec<String>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub rejected: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

impl FrameTrack {
    fn of(frame: &str, outcome: Track, cameras: &[Camera]) -> Self {
        let names = |used: &[usize]| used.iter().map(|&c| cameras[c].name.clone()).collect();
        match outcome {
            Track::Tracked {
                t_world_object,
                rms,
                cameras: used,
                rejected,
                ..
            } => {
                let t = t_world_object.translation.vector;
                let q = t_world_object.rotation;
                Self {
                    frame: frame.to_owned(),
                    status: "tracked",
                    position: Some([t.x, t.y, t.z]),
                    quaternion: Some([q.w, q.i, q.j, q.k]),
                    rms_px: Some(rms),
                    cameras: names(&used),
                    rejected: names(&rejected),
                    reason: None,
                }
            }
            Track::Lost { reason } => Self {
                frame: frame.to_owned(),
                status: "lost",
                position: None,
                quaternion: None,
                rms_px: None,
                cameras: Vec::new(),
                rejected: Vec::new(),
                reason: Some(reason),
            },
        }
    }
}

/// Tracks `model` through the image set `images` with the cameras of `calibration` (each
/// camera's folder found by its name; an image of another size than the calibration's is
/// refused), handing each frame-set's outcome to `each` as it is known.
pub fn track_images(
    calibration: &Path,
    model: &ObjectModel,
    images: &Path,
    each: &mut dyn FnMut(&FrameTrack) -> std::io::Result<()>,
) -> Result<()> {
    let (cameras, _) = aniposelib::load(calibration)?;
    let set = ImageSet::open(images)?;
    let mut columns = Vec::new();
    for cam in &cameras {
        let c = set
            .cameras
            .iter()
            .position(|n| n == &cam.name)
            .ok_or_else(|| CalibrationError::Calibration {
                what: format!("camera {}", cam.name),
                detail: format!(
                    "{} names it, but {} has no image folder of that name",
                    calibration.display(),
                    images.display()
                ),
            })?;
        columns.push(c);
    }
    let mut det = detector(model.dictionary, &DetectorConfig::default())?;
    let mut previous = None;
    for (f, frame) in set.frames.iter().enumerate() {
        let mut detections = Vec::with_capacity(cameras.len());
        for (cam, &c) in cameras.iter().zip(&columns) {
            let markers = match &set.files[c][f] {
                Some(path) => {
                    let image = images::load_grey(path)?;
                    let (w, h) = images::size(&image);
                    if (w, h) != (cam.intrinsics.width, cam.intrinsics.height) {
                        return Err(CalibrationError::Calibration {
                            what: format!("camera {}", cam.name),
                            detail: format!(
                                "{} is {w} × {h} but the calibration says {} × {}",
                                path.display(),
                                cam.intrinsics.width,
                                cam.intrinsics.height
                            ),
                        });
                    }
                    det.detect(&image)?
                }
                None => Vec::new(),
            };
            detections.push(markers);
        }
        let outcome = crate::tracking::track(
            &cameras,
            model,
            &detections,
            previous.as_ref(),
            &TrackerOptions::default(),
        )?;
        previous = match &outcome {
            Track::Tracked { t_world_object, .. } => Some(*t_world_object),
            Track::Lost { .. } => None,
        };
        each(&FrameTrack::of(frame, outcome, &cameras)).map_err(|source| CalibrationError::Io {
            path: PathBuf::from("the output"),
            source,
        })?;
    }
    Ok(())
}
