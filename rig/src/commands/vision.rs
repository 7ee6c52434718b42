//! `rig detect`, `rig calibrate intrinsics|cameras`, `rig track`, `rig board render`.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, bail};
use calibration::aniposelib::{self, Metadata};
use calibration::board::{Board, Dictionary};
use calibration::camera::Camera;
use calibration::images::{self, ImageSet};
use calibration::interop::{self, CameraExport};
use calibration::intrinsics::{self, IntrinsicsOptions};
use calibration::markers::{BoardPoints, CornerRefinement, DetectorConfig, detector};
use calibration::multicam::{self, IntrinsicsRefinement};
use calibration::tracking::{ObjectModel, Track, TrackerOptions};
use calibration::views::RigViews;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::cli::{BoardRenderArgs, CamerasArgs, DetectArgs, IntrinsicsArgs, TrackArgs};

#[derive(Debug, Serialize)]
struct MarkerJson {
    id: u32,
    corners: [[f64; 2]; 4],
}

#[derive(Debug, Serialize)]
struct ImageJson {
    image: String,
    markers: Vec<MarkerJson>,
}

fn bar(length: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(length as u64);
    if let Ok(style) =
        ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} {msg} (ETA {eta})")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix(what.to_owned());
    bar
}

pub fn detect(args: &DetectArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let dictionary = Dictionary::from_name(&args.dictionary).map_err(anyhow::Error::msg)?;
    let refinement = match args.refinement.as_str() {
        "edges" => CornerRefinement::Edges,
        "subpix" => CornerRefinement::Subpix,
        "contour" => CornerRefinement::Contour,
        "apriltag" => CornerRefinement::AprilTag,
        "none" => CornerRefinement::None,
        other => bail!("--refinement {other:?}: use edges, subpix, contour, apriltag or none"),
    };
    let config = DetectorConfig {
        refinement,
        decimation: args.decimation,
        threads: args.threads,
        ..DetectorConfig::default()
    };
    let mut det = detector(dictionary, &config)?;
    let mut results = Vec::new();
    for path in &args.images {
        let image = images::load_grey(path)?;
        let markers = det
            .detect(&image)
            .with_context(|| format!("detecting in {}", path.display()))?;
        results.push(ImageJson {
            image: path.display().to_string(),
            markers: markers
                .iter()
                .map(|m| MarkerJson {
                    id: m.id,
                    corners: m.corners.map(|c| [c.x, c.y]),
                })
                .collect(),
        });
    }
    if args.json {
        serde_json::to_writer(&mut *out, &results)?;
        writeln!(out)?;
    } else {
        for r in &results {
            writeln!(out, "{}: {} markers", r.image, r.markers.len())?;
            for m in &r.markers {
                let c = m.corners;
                writeln!(
                    out,
                    "  id {:>4}  ({:.2}, {:.2}) ({:.2}, {:.2}) ({:.2}, {:.2}) ({:.2}, {:.2})",
                    m.id, c[0][0], c[0][1], c[1][0], c[1][1], c[2][0], c[2][1], c[3][0], c[3][1]
                )?;
            }
        }
    }
    Ok(())
}

fn load_board(path: &Path) -> anyhow::Result<Board> {
    let board = Board::load(path)?;
    for w in board.warnings() {
        eprintln!("rig: warning: {}: {w}", path.display());
    }
    Ok(board)
}

/// Loads and detects every image of one camera; sizes must agree.
fn detect_folder(
    board: &Board,
    files: &[&Path],
    camera: &str,
) -> anyhow::Result<((u32, u32), Vec<BoardPoints>)> {
    let progress = bar(files.len(), camera);
    let found = calibration::views::detect_camera(board, files, camera, &progress)?;
    progress.finish_and_clear();
    Ok(found)
}

/// A calibrated camera for scripts: its name, intrinsics and T_cam_world (translation, m;
/// rotation as a unit quaternion w, x, y, z).
fn camera_json(camera: &Camera) -> serde_json::Value {
    let t = &camera.t_cam_world;
    let q = t.rotation.quaternion();
    serde_json::json!({
        "name": camera.name,
        "intrinsics": camera.intrinsics,
        "t_cam_world": {
            "translation": [t.translation.x, t.translation.y, t.translation.z],
            "rotation_wxyz": [q.w, q.i, q.j, q.k],
        },
    })
}

/// `rig calibrate intrinsics`: the human text on `out`; the summary for `--json`.
pub fn calibrate_intrinsics(
    args: &IntrinsicsArgs,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    let board = load_board(&args.board)?;
    let files = images::list_images(&args.images)?;
    let name = args.name.clone().unwrap_or_else(|| {
        args.images
            .file_name()
            .map_or("cam0".into(), |n| n.to_string_lossy().into_owned())
    });
    let paths: Vec<&Path> = files.iter().map(|p| p.as_path()).collect();
    let (size, points) = detect_folder(&board, &paths, &name)?;
    let views: Vec<(String, BoardPoints)> = files
        .iter()
        .zip(points)
        .map(|(f, p)| (f.display().to_string(), p))
        .collect();
    if views.iter().all(|(_, p)| p.is_empty()) {
        bail!(
            "camera {name}: the board of {} was found in none of the {} images in {}",
            args.board.display(),
            views.len(),
            args.images.display()
        );
    }
    let options = IntrinsicsOptions {
        max_views: 60,
        ..IntrinsicsOptions::default()
    };
    let report = intrinsics::calibrate(&name, size.0, size.1, &board.points(), &views, &options)?;
    for v in &report.views {
        let status = if v.used {
            ""
        } else if v.points == 0 {
            "  (no board)"
        } else {
            "  (left out)"
        };
        writeln!(
            out,
            "{}: {} points, RMS {:.3} px{status}",
            v.name, v.points, v.rms
        )?;
    }
    let k = &report.intrinsics;
    writeln!(
        out,
        "{name}: fx {:.2} fy {:.2} cx {:.2} cy {:.2} k1 {:.5} k2 {:.5} p1 {:.6} p2 {:.6} k3 {:.5}; RMS {:.4} px over {} views",
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        k.distortion.k1,
        k.distortion.k2,
        k.distortion.p1,
        k.distortion.p2,
        k.distortion.k3,
        report.rms,
        report.views.iter().filter(|v| v.used).count()
    )?;
    let camera = Camera {
        name: name.clone(),
        intrinsics: *k,
        t_cam_world: nalgebra::Isometry3::identity(),
    };
    aniposelib::save(
        &args.out,
        std::slice::from_ref(&camera),
        &Metadata {
            adjusted: false,
            error: report.rms,
        },
    )?;
    writeln!(out, "wrote {}", args.out.display())?;
    // Calibrated alone, the camera is its own world frame: no pose in the OpenCV file.
    let exports = [CameraExport {
        camera: &camera,
        rms_px: Some(report.rms),
        with_pose: false,
    }];
    let written = interop::write_beside(&args.out, &exports)?;
    for path in &written {
        writeln!(out, "wrote {}", path.display())?;
    }
    Ok(serde_json::json!({
        "camera": camera_json(&camera),
        "rms_px": report.rms,
        "views_used": report.views.iter().filter(|v| v.used).count(),
        "files": std::iter::once(&args.out).chain(&written).collect::<Vec<_>>(),
    }))
}

/// `rig calibrate cameras`: the human text on `out`; the summary for `--json`.
pub fn calibrate_cameras(
    args: &CamerasArgs,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    let started = std::time::Instant::now();
    let board = load_board(&args.board)?;
    let set = ImageSet::open(&args.images)?;
    let points_of_board = board.points();
    let RigViews { jobs, views } = calibration::views::detect_rig(&board, &set, bar)?;
    let mut initial = Vec::new();
    let options = IntrinsicsOptions {
        max_views: args.intrinsics_views.max(3),
        ..IntrinsicsOptions::default()
    };
    for (report, (name, _, own)) in intrinsics::calibrate_many(&jobs, &points_of_board, &options, 0)
        .into_iter()
        .zip(&jobs)
    {
        let report = report?;
        eprintln!(
            "rig: {name}: {} board views, initial intrinsics RMS {:.3} px",
            own.iter().filter(|(_, p)| !p.is_empty()).count(),
            report.rms
        );
        initial.push((name.clone(), report.intrinsics));
    }
    let world_frame = match &args.world_frame {
        Some(stem) => set
            .frames
            .iter()
            .position(|f| f == stem)
            .with_context(|| format!("--world-frame {stem}: no image has that file stem"))?,
        None => 0,
    };
    let t_world_board = match &args.board_pose {
        Some(text) => parse_pose(text).with_context(|| format!("--board-pose {text:?}"))?,
        None => nalgebra::Isometry3::rotation(nalgebra::Vector3::x() * std::f64::consts::PI),
    };
    let options = multicam::Options {
        t_world_board,
        intrinsics: if args.fix_intrinsics {
            IntrinsicsRefinement::Fixed
        } else {
            IntrinsicsRefinement::Standard
        },
        world_frame,
        ..multicam::Options::default()
    };
    let progress = bar(0, "adjusting");
    let result = multicam::calibrate(&points_of_board, &initial, &views, &options, &progress)?;
    progress.finish_and_clear();
    aniposelib::save(
        &args.out,
        &result.cameras,
        &Metadata {
            adjusted: true,
            error: result.rms,
        },
    )?;
    let plot = args.out.with_extension("report.png");
    if let Err(e) = calibration::report::write_plot(&result, &plot) {
        eprintln!("rig: warning: no report plot: {e}");
    }
    let summary = calibration::report::summary(&result);
    let text = args.out.with_extension("report.txt");
    std::fs::write(&text, &summary).with_context(|| format!("writing {}", text.display()))?;
    write!(out, "{summary}")?;
    writeln!(
        out,
        "world frame: the board at {}; wrote {}, {} and {} in {:.1} s",
        set.frames[world_frame],
        args.out.display(),
        plot.display(),
        text.display(),
        started.elapsed().as_secs_f64()
    )?;
    let written = export_for_other_tools(&args.out, &result, out)?;
    let files: Vec<&std::path::PathBuf> = [&args.out, &plot, &text]
        .into_iter()
        .chain(&written)
        .collect();
    Ok(serde_json::json!({
        "rms_px": result.rms,
        "initial_rms_px": result.initial_rms,
        "iterations": result.iterations,
        "world_frame": set.frames[world_frame],
        "cameras": result.cameras.iter().map(|camera| {
            let stats = result.stats.iter().find(|s| s.name == camera.name);
            serde_json::json!({
                "camera": camera_json(camera),
                "rms_px": stats.map(|s| s.rms),
                "views": stats.map(|s| s.views),
                "outliers": stats.map(|s| s.outliers),
            })
        }).collect::<Vec<_>>(),
        "files": files,
        "seconds": started.elapsed().as_secs_f64(),
    }))
}

/// Writes every camera of `result` for OpenCV and ROS beside `calibration_file`
/// (`opencv/NAME.yml`, `ros/NAME.yaml`), says where and gives the files.
fn export_for_other_tools(
    calibration_file: &Path,
    result: &multicam::Calibration,
    out: &mut dyn Write,
) -> anyhow::Result<Vec<std::path::PathBuf>> {
    let exports: Vec<CameraExport<'_>> = result
        .cameras
        .iter()
        .map(|camera| CameraExport {
            camera,
            rms_px: result
                .stats
                .iter()
                .find(|s| s.name == camera.name)
                .map(|s| s.rms),
            with_pose: true,
        })
        .collect();
    let written = interop::write_beside(calibration_file, &exports)?;
    // OpenCV's files come first, then ROS's, one of each per camera.
    let folder = |p: Option<&std::path::PathBuf>| {
        p.and_then(|p| p.parent())
            .map_or_else(String::new, |d| d.display().to_string())
    };
    writeln!(
        out,
        "for other tools: {n} OpenCV FileStorage files in {}/, {n} ROS camera_info files in {}/",
        folder(written.first()),
        folder(written.last()),
        n = written.len() / 2,
    )?;
    Ok(written)
}

/// `x,y,z,rx,ry,rz` → a pose (translation in metres, Rodrigues rotation in radians).
fn parse_pose(text: &str) -> anyhow::Result<nalgebra::Isometry3<f64>> {
    let values: Vec<f64> = text
        .split(',')
        .enumerate()
        .map(|(i, v)| {
            v.trim()
                .parse::<f64>()
                .with_context(|| format!("value {} ({v:?}) is not a number", i + 1))
        })
        .collect::<anyhow::Result<_>>()?;
    let [x, y, z, rx, ry, rz] = values[..] else {
        bail!(
            "expected six comma-separated numbers x,y,z,rx,ry,rz, got {}",
            values.len()
        );
    };
    Ok(nalgebra::Isometry3::new(
        nalgebra::Vector3::new(x, y, z),
        nalgebra::Vector3::new(rx, ry, rz),
    ))
}

#[derive(Debug, Serialize)]
struct TrackJson {
    frame: String,
    status: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    position: Option<[f64; 3]>,
    /// [w, x, y, z]
    #[serde(skip_serializing_if = "Option::is_none")]
    quaternion: Option<[f64; 4]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rms_px: Option<f64>,
    cameras: Vec<String>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    rejected: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    reason: Option<String>,
}

pub fn track(args: &TrackArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let (cameras, _) = aniposelib::load(&args.calibration)?;
    let model = ObjectModel::load(&args.object)?;
    let set = ImageSet::open(&args.images)?;
    // Folders by calibration camera name.
    let mut columns = Vec::new();
    for cam in &cameras {
        let c = set
            .cameras
            .iter()
            .position(|n| n == &cam.name)
            .with_context(|| {
                format!(
                    "camera {} of {} has no image folder in {}",
                    cam.name,
                    args.calibration.display(),
                    args.images.display()
                )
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
                        bail!(
                            "camera {}: {} is {w} × {h} but the calibration says {} × {}",
                            cam.name,
                            path.display(),
                            cam.intrinsics.width,
                            cam.intrinsics.height
                        );
                    }
                    det.detect(&image)?
                }
                None => Vec::new(),
            };
            detections.push(markers);
        }
        let outcome = calibration::tracking::track(
            &cameras,
            &model,
            &detections,
            previous.as_ref(),
            &TrackerOptions::default(),
        )?;
        let line = match outcome {
            Track::Tracked {
                t_world_object,
                rms,
                cameras: used,
                rejected,
                ..
            } => {
                previous = Some(t_world_object);
                let t = t_world_object.translation.vector;
                let q = t_world_object.rotation;
                TrackJson {
                    frame: frame.clone(),
                    status: "tracked",
                    position: Some([t.x, t.y, t.z]),
                    quaternion: Some([q.w, q.i, q.j, q.k]),
                    rms_px: Some(rms),
                    cameras: used.iter().map(|&c| cameras[c].name.clone()).collect(),
                    rejected: rejected.iter().map(|&c| cameras[c].name.clone()).collect(),
                    reason: None,
                }
            }
            Track::Lost { reason } => {
                previous = None;
                TrackJson {
                    frame: frame.clone(),
                    status: "lost",
                    position: None,
                    quaternion: None,
                    rms_px: None,
                    cameras: Vec::new(),
                    rejected: Vec::new(),
                    reason: Some(reason),
                }
            }
        };
        serde_json::to_writer(&mut *out, &line)?;
        writeln!(out)?;
    }
    Ok(())
}

pub fn board_render(args: &BoardRenderArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.dpi < 50 || args.dpi > 2400 {
        bail!(
            "--dpi {}: use a printer resolution between 50 and 2400",
            args.dpi
        );
    }
    let board = load_board(&args.board)?;
    let metres_per_dot = 0.0254 / f64::from(args.dpi);
    let unit = match &board {
        Board::Charuco(b) => b.square_length,
        Board::Grid(g) => g.marker_length,
    };
    let px = (unit / metres_per_dot).round().max(8.0) as u32;
    let (image, _, _) = calibration::render::board_image(&board, px, args.margin_mm / 1000.0)?;
    images::save(&args.out, &image)?;
    let (w, h) = images::size(&image);
    writeln!(
        out,
        "wrote {}: {w} × {h} px, {:.1} × {:.1} mm at {} dpi (print at 100 % scale; a {} measures {:.3} mm on paper, {:.3} mm in the board file{})",
        args.out.display(),
        f64::from(w) * metres_per_dot * 1e3,
        f64::from(h) * metres_per_dot * 1e3,
        args.dpi,
        if matches!(board, Board::Charuco(_)) {
            "square"
        } else {
            "marker"
        },
        f64::from(px) * metres_per_dot * 1e3,
        unit * 1e3,
        if (f64::from(px) * metres_per_dot - unit).abs() > 1e-3 * unit {
            ": measure the print and correct the board file"
        } else {
            ""
        }
    )?;
    Ok(())
}
