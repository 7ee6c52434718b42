//! What the capture's threads share: the pulse queues into each camera, the results queue out of
//! them, the stop flag, the frame-sets handled, the stage times and the pulses' host times
//! ([`Shared`]), and the threads themselves ([`Threads`]).

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use calibration::markers::Marker;
use calibration::roi::PixelBox;
use drivers::capture::queue::DropOldest;
use drivers::capture::sync::Frame;

use super::report::StageTimes;
use crate::{Error, Result};

/// The results queue holds this many frame-sets' worth of frames before it drops the oldest.
pub(super) const RESULT_SETS: usize = 4;

/// What a camera worker hands the assembly for one frame.
pub(super) struct Detected {
    pub(super) markers: Vec<Marker>,
    pub(super) video_frame: Option<u64>,
}

/// The state the camera workers, the trigger and the assembly share.
pub(super) struct Shared {
    /// Per-camera pulse queues (the trigger line into each camera).
    pub(super) pulse_queues: Vec<Arc<DropOldest<u64>>>,
    /// The shared result queue, out of every camera.
    pub(super) results: Arc<DropOldest<Frame<Detected>>>,
    pub(super) stop: Arc<AtomicBool>,
    /// Frame-sets handled so far: a stepped trigger keeps at most `STEPPED_IN_FLIGHT` pulses
    /// ahead of them, so that the results queue (which drops the oldest) never fills.
    pub(super) handled: Arc<AtomicU64>,
    pub(super) stages: Arc<Mutex<StageTimes>>,
    /// Per camera: where the objects tracked in the last frame-set fall in its image, for its
    /// worker to search there too.
    pub(super) hints: Vec<Mutex<Vec<PixelBox>>>,
    /// Host time of each pulse, for the timeline.
    pub(super) pulse_times: Arc<Mutex<HashMap<u64, Instant>>>,
}

impl Shared {
    /// Queues for `count` cameras, each taking `queue_depth` pulses before it drops the oldest.
    pub(super) fn new(count: usize, queue_depth: usize) -> Self {
        Self {
            pulse_queues: (0..count)
                .map(|_| Arc::new(DropOldest::new(queue_depth)))
                .collect(),
            results: Arc::new(DropOldest::new(RESULT_SETS * count)),
            stop: Arc::new(AtomicBool::new(false)),
            handled: Arc::new(AtomicU64::new(0)),
            stages: Arc::default(),
            pulse_times: Arc::default(),
            hints: (0..count).map(|_| Mutex::default()).collect(),
        }
    }

    /// Whether the capture has been told to stop.
    pub(super) fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Tells every thread to stop.
    pub(super) fn request_stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// Pulses dropped so far, by late cameras and by a late tracker.
    pub(super) fn dropped(&self) -> u64 {
        self.pulse_queues.iter().map(|q| q.dropped()).sum::<u64>() + self.results.dropped()
    }
}

/// The capture's threads: the trigger and one worker per camera.
pub(super) struct Threads {
    pub(super) trigger: JoinHandle<Result<()>>,
    pub(super) workers: Vec<JoinHandle<Result<()>>>,
}

impl Threads {
    /// Whether every camera worker has ended.
    pub(super) fn workers_done(&self) -> bool {
        self.workers.iter().all(|w| w.is_finished())
    }

    /// A camera that stopped while the trigger still runs has failed.
    pub(super) fn camera_failed(&self, free_run: bool) -> bool {
        !free_run && !self.trigger.is_finished() && self.workers.iter().any(|w| w.is_finished())
    }

    /// Waits for every thread: the first device error (the trigger's, then the cameras' in
    /// order), or an error when one panicked.
    pub(super) fn join(self) -> Result<Option<Error>> {
        let trigger_result = self.trigger.join().map_err(|_| Error::TriggerPanicked)?;
        let mut device_error = trigger_result.err();
        for (camera, w) in self.workers.into_iter().enumerate() {
            if let Err(e) = w.join().map_err(|_| Error::CameraPanicked { camera })? {
                device_error.get_or_insert(e);
            }
        }
        Ok(device_error)
    }
}
