//! The camera workers: one thread per camera that waits for its pulse (or free-runs), exposes and
//! reads a frame, writes it into the episode's video, detects the markers in it, shows it in the
//! live view and hands the detections to the results queue.

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use calibration::board::Dictionary;
use calibration::markers::{DetectorConfig, Marker};
use calibration::roi::{RoiDetector, RoiOptions};
use drivers::capture::queue::DropOldest;
use drivers::capture::sync::Frame;
use drivers::capture::{CapturedFrame, FrameSource};
use episode::VideoRecorder;
use opencv::prelude::MatTraitConst;

use super::report::thread_cpu;
use super::settings::CameraInput;
use super::shared::{Detected, Shared};
use crate::error::Chain;
use crate::liveview::LiveView;
use crate::{Error, Result};

/// What every camera worker of a capture is told.
#[derive(Debug, Clone, Copy)]
pub(super) struct WorkerSettings {
    /// Free-running cameras: no pulses, each stops after `pulses_total` frames.
    pub(super) free_run: bool,
    pub(super) pulses_total: u64,
    /// The nominal frame rate (a frame's time in the view when its device gives none).
    pub(super) fps: f64,
    /// The markers' dictionary (the task object's).
    pub(super) dictionary: Dictionary,
    /// Where the markers are searched for.
    pub(super) detection: RoiOptions,
}

/// One camera's worker thread and what it owns.
struct CameraWorker {
    /// The camera's index in the capture.
    index: usize,
    camera_name: String,
    source: Box<dyn FrameSource>,
    video: Option<VideoRecorder>,
    view: Option<LiveView>,
    /// This camera's trigger line.
    pulses: Arc<DropOldest<u64>>,
    shared: Arc<Shared>,
    settings: WorkerSettings,
}

/// Starts a worker thread (`camera-<index>`) per camera, each writing into its video.
pub(super) fn spawn_workers(
    inputs: Vec<CameraInput>,
    videos: Vec<Option<VideoRecorder>>,
    view: &Option<LiveView>,
    settings: WorkerSettings,
    shared: &Arc<Shared>,
) -> Result<Vec<JoinHandle<Result<()>>>> {
    let mut workers = Vec::new();
    for ((index, input), video) in inputs.into_iter().enumerate().zip(videos) {
        let worker = CameraWorker {
            index,
            camera_name: input.camera.name.clone(),
            source: input.source,
            video,
            view: view.clone(),
            pulses: shared.pulse_queues[index].clone(),
            shared: shared.clone(),
            settings,
        };
        workers.push(
            std::thread::Builder::new()
                .name(format!("camera-{index}"))
                .spawn(move || worker.run())
                .map_err(Error::Thread)?,
        );
    }
    Ok(workers)
}

impl CameraWorker {
    /// Takes frames until the pulses end, the capture stops or the source ends, then closes the
    /// video; an error of the camera, the video or the detector ends the worker with it.
    fn run(mut self) -> Result<()> {
        let full =
            calibration::markers::detector(self.settings.dictionary, &DetectorConfig::default())?;
        let mut detector = RoiDetector::new(full, self.settings.detection)?;
        let mut taken = 0u64;
        while let Some(pulse) = self.next_pulse(taken) {
            taken += 1;
            if !self.take_frame(pulse, &mut detector)? {
                // A replay ended.
                break;
            }
        }
        self.shared
            .stages
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .search += detector.counts();
        self.finish()
    }

    /// Waits for the next pulse and exposes the camera to it (`Some(None)` in free run), or
    /// `None` when the worker is done.
    fn next_pulse(&mut self, taken: u64) -> Option<Option<u64>> {
        if self.settings.free_run {
            if self.shared.stopping() || taken >= self.settings.pulses_total {
                return None;
            }
            return Some(None);
        }
        loop {
            let Some(pulse) = self.pulses.pop(Duration::from_millis(50)) else {
                if self.pulses.is_closed_and_empty() || self.shared.stopping() {
                    return None;
                }
                continue;
            };
            self.source.expose(pulse);
            return Some(Some(pulse));
        }
    }

    /// Reads, records and detects one frame and queues its detections; false when the source
    /// has ended. A colour camera's frame is made grey first: markers are found in grey, and
    /// the video keeps what detection saw.
    fn take_frame(&mut self, pulse: Option<u64>, detector: &mut RoiDetector) -> Result<bool> {
        let started = thread_cpu();
        let Some(mut frame) = self.source.next_frame()? else {
            return Ok(false);
        };
        if frame.image.channels() != 1 {
            frame.image = self.grey(&frame.image)?;
        }
        let rendered = thread_cpu();
        // The video frame is written before its detection can reach the log.
        let video_frame = match self.video.as_mut() {
            Some(v) => Some(v.write(&frame.image)?),
            None => None,
        };
        let written = thread_cpu();
        let hints = self.shared.hints[self.index]
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        let markers = detector.detect_with(&frame.image, &hints)?;
        self.show(pulse, &frame, &markers);
        self.shared
            .stages
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .add_frame(
                rendered.saturating_sub(started),
                written.saturating_sub(rendered),
                thread_cpu().saturating_sub(written),
            );
        self.shared.results.push(Frame {
            camera: self.index,
            sequence: frame.sequence,
            pulse,
            device_time: frame.device_time,
            received: frame.received,
            payload: Detected {
                markers,
                video_frame,
            },
        });
        Ok(true)
    }

    /// The grey image of a BGR (or BGRA) camera frame.
    fn grey(&self, image: &opencv::core::Mat) -> Result<opencv::core::Mat> {
        let code = match image.channels() {
            3 => opencv::imgproc::COLOR_BGR2GRAY,
            4 => opencv::imgproc::COLOR_BGRA2GRAY,
            n => {
                return Err(Error::CameraFrame {
                    camera: self.camera_name.clone(),
                    detail: format!("a frame of {n} channels (grey, BGR or BGRA expected)"),
                });
            }
        };
        let mut grey = opencv::core::Mat::default();
        opencv::imgproc::cvt_color_def(image, &mut grey, code).map_err(|e| Error::CameraFrame {
            camera: self.camera_name.clone(),
            detail: format!("making the frame grey: {e}"),
        })?;
        Ok(grey)
    }

    /// Shows the frame and its markers in the live view, if there is one.
    fn show(&self, pulse: Option<u64>, frame: &CapturedFrame, markers: &[Marker]) {
        if let Some(v) = &self.view {
            let key = pulse.unwrap_or(frame.sequence);
            let t = frame
                .device_time
                .map(|d| d.as_secs_f64())
                .unwrap_or(key as f64 / self.settings.fps);
            // The view is for watching: a viewer problem does not stop the capture.
            if let Err(e) = v.frame(&self.camera_name, key, t, &frame.image, markers) {
                tracing::warn!("live view, camera {}: {}", self.camera_name, Chain(&e));
            }
        }
    }

    /// Closes the video.
    fn finish(self) -> Result<()> {
        if let Some(v) = self.video {
            v.finish()?;
        }
        Ok(())
    }
}
