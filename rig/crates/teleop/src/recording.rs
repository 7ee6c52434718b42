//! Teleop beside a live capture: the capture runs on the calling thread and writes the episode,
//! the teleop run on a thread of its own sends the robot's records into it. A capture that fails
//! e-stops the robot; an e-stop (a signal, the operator) ends the capture too.

use capture::pipeline::{CaptureReport, Control, Pipeline, Progress, RecordSettings};

use crate::session::EStop;
use crate::summary::TeleopSummary;
use crate::{Error, Result};

/// A capture to record beside teleop: its pipeline, where its episode goes, and the e-stop both
/// share.
#[derive(Debug)]
pub struct Recording<'a> {
    pub pipeline: Pipeline,
    pub settings: &'a RecordSettings,
    pub estop: &'a EStop,
}

/// The capture's report and the teleop run's summary.
#[derive(Debug)]
pub struct Recorded {
    pub capture: CaptureReport,
    pub teleop: TeleopSummary,
}

/// Runs the capture on this thread and `teleop` beside it (it sends its records into the
/// episode and returns its summary); `started` is called once both are under way, `progress`
/// with each frame-set's progress.
pub fn beside_capture(
    recording: Recording<'_>,
    progress: &mut dyn FnMut(&Progress),
    teleop: impl FnOnce() -> Result<TeleopSummary> + Send,
    started: impl FnOnce(),
) -> Result<Recorded> {
    let Recording {
        pipeline,
        settings,
        estop,
    } = recording;
    let (capture, teleop) = std::thread::scope(|scope| {
        let teleop = scope.spawn(teleop);
        started();
        let mut watch = |p: &Progress| {
            progress(p);
            if estop.triggered() {
                Control::Stop
            } else {
                Control::Continue
            }
        };
        let capture = capture::pipeline::run(pipeline, Some(settings), &mut watch);
        if capture.is_err() {
            estop.trigger();
        }
        let teleop = teleop.join().unwrap_or(Err(Error::Panicked("teleop loop")));
        (capture, teleop)
    });
    let capture = capture.map_err(|e| Error::Capture(Box::new(e)))?;
    Ok(Recorded {
        capture,
        teleop: teleop?,
    })
}
