//! `rig bench calibration`: how well and how fast `rig calibrate cameras` puts a rig's cameras
//! into one world frame, against the rendering's truth.
//!
//! A ring of synthetic cameras (1280 × 800 with lens distortion by default) films a ChArUco board
//! carried over the simulated table and up to a height above it (blurred, noisy, the first pose
//! flat in the middle of the table, which defines the world). Then the whole calibration runs on
//! those image files several times, exactly as `rig calibrate cameras` does: detection, each
//! camera's initial intrinsics, the bundle adjustment, the files. Per camera: the error of its
//! centre and of its orientation against the truth, in the world frame the board defines and
//! after the best rigid alignment of the centres (the rig's own shape, free of the world frame's
//! error), beside the bundle adjustment's σ and how far out its corners reach; per stage the
//! median time of the runs.

use std::path::Path;
use std::time::Instant;

use calibration::camera::Camera;
use calibration::multicam::CameraStats;
use calibration::workflow::{RigOptions, RigStages};
use nalgebra::Isometry3;

use crate::video_bench::cpu_time;
use crate::{Error, Result};

/// What is rendered and how often it is calibrated.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationBenchConfig {
    /// Cameras on the ring (1.8 m from the table's centre).
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    /// Board poses (instants), the first flat in the middle of the table.
    pub poses: usize,
    /// Where the board's centre goes: over this much of the table (x, y), m...
    pub area: (f64, f64),
    /// ... and up to this height above it, m.
    pub max_height: f64,
    /// Calibrations of the same images (the times are their medians).
    pub runs: usize,
    /// Views per camera for its initial intrinsics.
    pub intrinsics_views: usize,
    /// Seeds the cameras' intrinsics and placement and the board's motion.
    pub seed: u64,
}

impl Default for CalibrationBenchConfig {
    /// Sixteen cameras, 60 board poses over the whole simulated table up to 1 m above it.
    fn default() -> Self {
        let table = sim::WorldConfig::default().table_size;
        Self {
            cameras: 16,
            width: 1280,
            height: 800,
            poses: 60,
            area: (table[0], table[1]),
            max_height: 1.0,
            runs: 3,
            intrinsics_views: RigOptions::SEED_INTRINSICS_VIEWS,
            seed: 21,
        }
    }
}

/// One camera's result against the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraError {
    pub name: String,
    /// Its centre's and orientation's errors in the world frame the board defines, mm and °...
    pub centre_mm: f64,
    pub angle_deg: f64,
    /// ... and after the best rigid alignment of all the centres.
    pub aligned_centre_mm: f64,
    pub aligned_angle_deg: f64,
    /// Its principal point's error, px.
    pub principal_px: f64,
    /// The bundle adjustment's figures for it (σ, reach, views, RMS).
    pub stats: CameraStats,
}

/// One calibration of the images.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationRun {
    /// The whole calibration's wall time, s...
    pub wall_s: f64,
    /// ... its stages...
    pub stages: RigStages,
    /// ... and the process's CPU time (every thread), s.
    pub cpu_s: f64,
}

/// The benchmark's result.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationBench {
    /// Images rendered and the seconds it took (not part of the calibration's time).
    pub images: usize,
    pub render_s: f64,
    pub cameras: Vec<CameraError>,
    /// The world frame's own error: the rigid alignment's translation (mm) and angle (°).
    pub world_mm: f64,
    pub world_deg: f64,
    pub rms_px: f64,
    pub runs: Vec<CalibrationRun>,
    /// [`calibration::multicam::Calibration::warnings`].
    pub warnings: Vec<String>,
}

impl CalibrationBench {
    /// The worst camera's (centre mm, angle °) in the world frame, then after the alignment.
    pub fn worst(&self) -> ((f64, f64), (f64, f64)) {
        let max = |f: fn(&CameraError) -> f64| self.cameras.iter().map(f).fold(0.0, f64::max);
        (
            (max(|c| c.centre_mm), max(|c| c.angle_deg)),
            (max(|c| c.aligned_centre_mm), max(|c| c.aligned_angle_deg)),
        )
    }

    /// The field-by-field median of the runs.
    pub fn median_run(&self) -> CalibrationRun {
        let m = |f: fn(&CalibrationRun) -> f64| {
            crate::capture_bench::median(self.runs.iter().map(f).collect())
        };
        CalibrationRun {
            wall_s: m(|r| r.wall_s),
            stages: RigStages {
                detection: m(|r| r.stages.detection),
                intrinsics: m(|r| r.stages.intrinsics),
                adjustment: m(|r| r.stages.adjustment),
                writing: m(|r| r.stages.writing),
            },
            cpu_s: m(|r| r.cpu_s),
        }
    }
}

/// A rendered board capture with its truth: what `rig calibrate cameras` is given, and what its
/// result is held to.
#[derive(Debug, Clone)]
pub struct BoardCapture {
    /// The cameras as they are.
    pub truth: Vec<Camera>,
    pub board: calibration::board::Board,
    /// The board's file, as a user gives it (`--board`).
    pub board_file: std::path::PathBuf,
    /// T_world_board per instant, the first flat in the middle of the table.
    pub poses: Vec<Isometry3<f64>>,
    /// One folder per camera (`--images`).
    pub images_dir: std::path::PathBuf,
    /// Images rendered and the seconds it took.
    pub images: usize,
    pub render_s: f64,
}

impl BoardCapture {
    /// The calibration's options, with the world where the first board lies (as `--board-pose`
    /// spells it: translation and rotation vector).
    pub fn rig_options(&self, intrinsics_views: usize) -> RigOptions {
        let first = self
            .poses
            .first()
            .copied()
            .unwrap_or_else(Isometry3::identity);
        let (t, r) = (first.translation.vector, first.rotation.scaled_axis());
        RigOptions {
            intrinsics_views,
            world_frame: None,
            t_world_board: Some(Isometry3::new(t, r)),
            fix_intrinsics: false,
        }
    }
}

/// Renders `config`'s ring of cameras filming the board into `dir` (the board's file, and the
/// images in `dir/board`); a `dir/board` that already holds images is refused.
pub fn render_capture(config: &CalibrationBenchConfig, dir: &Path) -> Result<BoardCapture> {
    let truth = calibration::synthetic::ring_rig(
        config.cameras,
        1.8,
        config.width,
        config.height,
        900.0 * f64::from(config.width) / 1280.0,
        config.seed,
    );
    let images_dir = dir.join("board");
    if std::fs::read_dir(&images_dir).is_ok_and(|mut entries| entries.next().is_some()) {
        return Err(Error::BenchFolderInUse { path: images_dir });
    }
    std::fs::create_dir_all(dir).map_err(files(dir))?;
    let board_file = dir.join("charuco_5x7_80mm.toml");
    std::fs::write(
        &board_file,
        include_str!("../../../../assets/boards/charuco_5x7_80mm.toml"),
    )
    .map_err(files(&board_file))?;
    let board = calibration::board::Board::load(&board_file)?;
    let poses = calibration::synthetic::board_motion(
        config.poses,
        (0.4, 0.56),
        config.area,
        config.max_height,
        config.seed.wrapping_add(1),
    );
    let started = Instant::now();
    let images = calibration::synthetic::write_board_images(
        &truth,
        &board,
        &poses,
        &calibration::render::RenderSettings::default(),
        &images_dir,
    )?;
    Ok(BoardCapture {
        truth,
        board,
        board_file,
        poses,
        images_dir,
        images,
        render_s: started.elapsed().as_secs_f64(),
    })
}

/// The error of a benchmark file or folder that cannot be written.
fn files(path: &Path) -> impl FnOnce(std::io::Error) -> Error + use<> {
    let path = path.to_owned();
    move |source| Error::BenchFiles { path, source }
}

/// Renders the board images into `dir/board` and calibrates them `config.runs` times into
/// `dir/run-<k>`; `progress` hears what is done as it happens.
pub fn run(
    config: &CalibrationBenchConfig,
    dir: &Path,
    progress: &mut dyn FnMut(String),
) -> Result<CalibrationBench> {
    let capture = render_capture(config, dir)?;
    progress(format!(
        "rendered {} images of {} cameras in {:.1} s",
        capture.images, config.cameras, capture.render_s
    ));
    let options = capture.rig_options(config.intrinsics_views);
    let mut runs = Vec::new();
    let mut calibrate = |k: usize| -> Result<calibration::workflow::RigRun> {
        let run_dir = dir.join(format!("run-{k}"));
        std::fs::create_dir_all(&run_dir).map_err(files(&run_dir))?;
        let (cpu0, wall0) = (cpu_time(), Instant::now());
        let rig = calibration::workflow::calibrate_rig(
            &capture.board,
            &capture.images_dir,
            &options,
            &run_dir.join("calibration.toml"),
            &mut |_| {},
        )?;
        let run = CalibrationRun {
            wall_s: wall0.elapsed().as_secs_f64(),
            stages: rig.stages,
            cpu_s: (cpu_time() - cpu0).as_secs_f64(),
        };
        progress(format!(
            "calibration {} of {}: {:.1} s (CPU {:.1} s)",
            k + 1,
            config.runs.max(1),
            run.wall_s,
            run.cpu_s
        ));
        runs.push(run);
        Ok(rig)
    };
    // Every run calibrates the same images alike; the first one's cameras are compared.
    let rig = calibrate(0)?;
    for k in 1..config.runs {
        calibrate(k)?;
    }
    let calibration = &rig.calibration;
    let (world_mm, world_deg, cameras) =
        compare(&calibration.cameras, &capture.truth, &calibration.stats);
    Ok(CalibrationBench {
        images: capture.images,
        render_s: capture.render_s,
        cameras,
        world_mm,
        world_deg,
        rms_px: calibration.rms,
        runs,
        warnings: calibration.warnings(),
    })
}

/// Each estimated camera against its truth (the same order): the world frame's error, then the
/// cameras' errors.
fn compare(
    estimated: &[Camera],
    truth: &[Camera],
    stats: &[CameraStats],
) -> (f64, f64, Vec<CameraError>) {
    let centres = |c: &[Camera]| c.iter().map(Camera::centre).collect::<Vec<_>>();
    let align = calibration::synthetic::align(&centres(estimated), &centres(truth));
    let cameras = estimated
        .iter()
        .zip(truth)
        .zip(stats)
        .map(|((e, t), s)| {
            let aligned = e.t_cam_world * align.inverse();
            CameraError {
                name: e.name.clone(),
                centre_mm: (e.centre() - t.centre()).norm() * 1e3,
                angle_deg: e
                    .t_cam_world
                    .rotation
                    .angle_to(&t.t_cam_world.rotation)
                    .to_degrees(),
                aligned_centre_mm: (align * e.centre() - t.centre()).norm() * 1e3,
                aligned_angle_deg: aligned
                    .rotation
                    .angle_to(&t.t_cam_world.rotation)
                    .to_degrees(),
                principal_px: (e.intrinsics.cx - t.intrinsics.cx)
                    .hypot(e.intrinsics.cy - t.intrinsics.cy),
                stats: s.clone(),
            }
        })
        .collect();
    (
        align.translation.vector.norm() * 1e3,
        align.rotation.angle().to_degrees(),
        cameras,
    )
}

/// The result as Markdown: the per-camera table, the worst, the times.
pub fn markdown(config: &CalibrationBenchConfig, bench: &CalibrationBench) -> String {
    let median = bench.median_run();
    let (total, stages, cpu) = (median.wall_s, median.stages, median.cpu_s);
    let ((wc, wa), (ac, aa)) = bench.worst();
    let mut out = format!(
        "{} cameras of {}×{} on a 1.8 m ring, {} board poses over {:.2} × {:.2} m of the table and up to {:.2} m above it: \
         {} images (rendered in {:.1} s); reprojection RMS {:.3} px\n\n\
         | camera | views | reach % | centre mm | angle ° | aligned: centre mm | aligned: angle ° | σ centre mm | σ angle ° | principal point px |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        config.cameras,
        config.width,
        config.height,
        config.poses,
        config.area.0,
        config.area.1,
        config.max_height,
        bench.images,
        bench.render_s,
        bench.rms_px,
    );
    for c in &bench.cameras {
        // The root camera fixes the gauge: its σ are zero by construction.
        let sigma = if c.stats.sigma_angle == 0.0 {
            "0 (root) | 0 (root)".to_owned()
        } else {
            format!(
                "{:.2} | {:.3}",
                c.stats.sigma_centre * 1e3,
                c.stats.sigma_angle.to_degrees()
            )
        };
        out.push_str(&format!(
            "| {} | {} | {:.0} | {:.2} | {:.3} | {:.2} | {:.3} | {sigma} | {:.2} |\n",
            c.name,
            c.stats.views,
            c.stats.reach * 100.0,
            c.centre_mm,
            c.angle_deg,
            c.aligned_centre_mm,
            c.aligned_angle_deg,
            c.principal_px,
        ));
    }
    out.push_str(&format!(
        "\nworst camera: {wc:.2} mm, {wa:.3}° in the board's world frame (its own error {:.2} mm, {:.3}°); \
         {ac:.2} mm, {aa:.3}° after the best rigid alignment\n\
         time, median of {} runs: {total:.1} s (detection {:.1}, intrinsics {:.1}, adjustment {:.1}, files {:.1}); CPU {cpu:.1} s\n",
        bench.world_mm,
        bench.world_deg,
        bench.runs.len(),
        stages.detection,
        stages.intrinsics,
        stages.adjustment,
        stages.writing,
    ));
    for w in &bench.warnings {
        out.push_str(&format!("warning: {w}\n"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_rig_calibrates_close_to_its_truth() {
        let config = CalibrationBenchConfig {
            cameras: 4,
            width: 960,
            height: 600,
            poses: 20,
            runs: 1,
            ..CalibrationBenchConfig::default()
        };
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let bench = run(&config, dir.path(), &mut |_| {}).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(bench.cameras.len(), 4);
        assert_eq!(bench.runs.len(), 1);
        let ((centre, angle), (aligned_centre, aligned_angle)) = bench.worst();
        // Less resolution and a third of the poses of the benchmark: millimetres, not tenths (a
        // broken comparison or world frame reads centimetres and degrees).
        // (3.6 mm and 0.26° with ten views a camera.)
        assert!(centre < 8.0 && angle < 1.0, "{bench:?}");
        assert!(aligned_centre < 8.0 && aligned_angle < 1.0, "{bench:?}");
        for c in &bench.cameras {
            assert!(c.stats.reach > 0.0 && c.stats.reach <= 1.5, "{c:?}");
            assert!(c.stats.views > 0, "{c:?}");
        }
        let table = markdown(&config, &bench);
        assert!(table.contains("| cam03 |"), "{table}");
        assert!(table.contains("worst camera"), "{table}");
        // The same folder again would mix the new images with these.
        let again = run(&config, dir.path(), &mut |_| {}).map(|_| ());
        assert!(
            matches!(again, Err(Error::BenchFolderInUse { .. })),
            "{again:?}"
        );
    }
}
