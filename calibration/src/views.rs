//! Board detection over many images at once, one detector per worker thread.

use std::sync::atomic::{AtomicUsize, Ordering};

use indicatif::ProgressBar;
use opencv::core::Mat;

use crate::CalibrationError;
use crate::board::Board;
use crate::markers::{BoardPoints, DetectorConfig, board_points, detector};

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
