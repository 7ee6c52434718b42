//! Board detection over many images at once, one detector per worker thread.

use std::sync::atomic::{AtomicUsize, Ordering};

use indicatif::ProgressBar;
use opencv::core::Mat;

use crate::CalibrationError;
use crate::board::Board;
use crate::markers::{BoardPoints, DetectorConfig, board_points, detector};

/// The board's points in each image (8-bit grey), in order; `threads` workers (0 = one per
/// core). The progress bar advances once per image.
pub fn detect_board(
    board: &Board,
    config: &DetectorConfig,
    images: &[Mat],
    threads: usize,
    progress: &ProgressBar,
) -> Result<Vec<BoardPoints>, CalibrationError> {
    let workers = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    }
    .min(images.len().max(1));
    let next = AtomicUsize::new(0);
    let results: Vec<Result<Vec<(usize, BoardPoints)>, CalibrationError>> =
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..workers)
                .map(|_| {
                    scope.spawn(|| {
                        let mut det = detector(board.dictionary(), config)?;
                        let mut out = Vec::new();
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            let Some(image) = images.get(i) else { break };
                            let markers = det.detect(image)?;
                            out.push((i, board_points(board, image, &markers)?));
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
    let mut all = vec![BoardPoints::new(); images.len()];
    for r in results {
        for (i, points) in r? {
            all[i] = points;
        }
    }
    Ok(all)
}
