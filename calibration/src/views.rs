//! Board detection over many images at once, one detector per worker thread.

use std::sync::atomic::{AtomicUsize, Ordering};

use indicatif::ProgressBar;
use opencv::core::Mat;

use crate::CalibrationError;
use crate::board::Board;
use crate::images::ImageSet;
use crate::intrinsics::CameraViews;
use crate::markers::{BoardPoints, DetectorConfig, board_points, detector};
use crate::multicam::View;

/// An image's `(width, height)` and the board points found in it.
pub type SizedPoints = ((u32, u32), BoardPoints);

/// The board's points in each image (8-bit grey), in order; `threads` workers (0 = one per
/// core). The progress bar advances once per image.
pub fn detect_board(
    board: &Board,
    config: &DetectorConfig,
    images: &[Mat],
    threads: usize,
    progress: &ProgressBar,
) -> Result<Vec<BoardPoints>, CalibrationError> {
    let found = detect_each(board, config, images.len(), threads, progress, |i| {
        Ok(std::borrow::Cow::Borrowed(&images[i]))
    })?;
    Ok(found.into_iter().map(|(_, p)| p).collect())
}

/// [`detect_board`] over image files, each read by the worker that detects in it; returns each
/// image's `(width, height)` with its points.
pub fn detect_board_in_files(
    board: &Board,
    config: &DetectorConfig,
    files: &[&std::path::Path],
    threads: usize,
    progress: &ProgressBar,
) -> Result<Vec<SizedPoints>, CalibrationError> {
    detect_each(board, config, files.len(), threads, progress, |i| {
        crate::images::load_grey(files[i]).map(std::borrow::Cow::Owned)
    })
}

fn detect_each<'a>(
    board: &Board,
    config: &DetectorConfig,
    count: usize,
    threads: usize,
    progress: &ProgressBar,
    load: impl Fn(usize) -> Result<std::borrow::Cow<'a, Mat>, CalibrationError> + Sync,
) -> Result<Vec<SizedPoints>, CalibrationError> {
    let workers = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    }
    .min(count.max(1));
    let next = AtomicUsize::new(0);
    let results: Vec<Result<Vec<(usize, SizedPoints)>, CalibrationError>> =
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..workers)
                .map(|_| {
                    scope.spawn(|| {
                        let mut det = detector(board.dictionary(), config)?;
                        let mut out = Vec::new();
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            if i >= count {
                                break;
                            }
                            let image = load(i)?;
                            let markers = det.detect(&image)?;
                            let points = board_points(board, &image, &markers)?;
                            out.push((i, (crate::images::size(&image), points)));
                            progress.inc(1);
                        }
                        Ok(out)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(CalibrationError::Vision {
                            what: "board detection".into(),
                            detail: "a detection thread panicked".into(),
                        })
                    })
                })
                .collect()
        });
    let mut all = vec![((0, 0), BoardPoints::new()); count];
    for r in results {
        for (i, points) in r? {
            all[i] = points;
        }
    }
    Ok(all)
}

/// One camera's images detected: their common size and the board's points in each, in the order
/// of `files`. An image of another size than the first is refused, naming the camera and file.
pub fn detect_camera(
    board: &Board,
    files: &[&std::path::Path],
    camera: &str,
    progress: &ProgressBar,
) -> Result<((u32, u32), Vec<BoardPoints>), CalibrationError> {
    let found = detect_board_in_files(board, &DetectorConfig::default(), files, 0, progress)?;
    let first = found.first().map_or((0, 0), |(size, _)| *size);
    for (file, (size, _)) in files.iter().zip(&found) {
        if *size != first {
            return Err(CalibrationError::Calibration {
                what: format!("camera {camera}"),
                detail: format!(
                    "{} is {} × {} but the camera's first image is {} × {}",
                    file.display(),
                    size.0,
                    size.1,
                    first.0,
                    first.1
                ),
            });
        }
    }
    Ok((first, found.into_iter().map(|(_, p)| p).collect()))
}

/// A rig's board images detected: per camera its intrinsics job (name, size, its views named by
/// frame), and the views with at least six board points for the bundle adjustment.
#[derive(Debug, Clone)]
pub struct RigViews {
    pub jobs: Vec<CameraViews>,
    pub views: Vec<View>,
}

/// Detects the board in every image of `set`, camera by camera (`progress` gives each camera's
/// bar: its length and the camera's name). A camera whose images never show the board is
/// refused, naming it.
pub fn detect_rig(
    board: &Board,
    set: &ImageSet,
    progress: impl Fn(usize, &str) -> ProgressBar,
) -> Result<RigViews, CalibrationError> {
    let mut rig = RigViews {
        jobs: Vec::new(),
        views: Vec::new(),
    };
    for (c, name) in set.cameras.iter().enumerate() {
        let present: Vec<(usize, &std::path::Path)> = set.files[c]
            .iter()
            .enumerate()
            .filter_map(|(f, p)| p.as_deref().map(|p| (f, p)))
            .collect();
        let paths: Vec<&std::path::Path> = present.iter().map(|(_, p)| *p).collect();
        let bar = progress(paths.len(), name);
        let (size, points) = detect_camera(board, &paths, name, &bar)?;
        bar.finish_and_clear();
        let own: Vec<(String, BoardPoints)> = present
            .iter()
            .zip(&points)
            .map(|((f, _), p)| (set.frames[*f].clone(), p.clone()))
            .collect();
        if own.iter().all(|(_, p)| p.is_empty()) {
            return Err(CalibrationError::Calibration {
                what: format!("camera {name}"),
                detail: format!("the board was found in none of its {} images", own.len()),
            });
        }
        for ((f, _), p) in present.iter().zip(points) {
            if p.len() >= 6 {
                rig.views.push(View {
                    camera: c,
                    frame: *f,
                    points: p,
                });
            }
        }
        rig.jobs.push((name.clone(), size, own));
    }
    Ok(rig)
}
