//! The trigger thread: pulses from a trigger box at its rate, or pulses as fast as the cameras
//! take them (a stepped capture), pushed into every camera's queue; and the trigger box's pulse
//! stream, watched for silence and disconnection.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use drivers::capture::queue::DropOldest;
use drivers::trigger::driver::{PulseEvent, TriggerBox};

use super::settings::Clock;
use super::shared::Shared;
use crate::{Error, Result};

/// Pulses a stepped capture lets the cameras have beyond the last frame-set handled (fewer than
/// [`RESULT_SETS`](super::shared::RESULT_SETS), so that its results queue never drops).
const STEPPED_IN_FLIGHT: u64 = 2;

/// The trigger thread's work.
pub(super) struct Trigger {
    pub(super) clock: Clock,
    pub(super) pulses_total: u64,
    pub(super) shared: Arc<Shared>,
    /// Each pulse the trigger sent, to the assembler: a pulse every camera missed is still a
    /// frame-set (with the glove's hand), not a gap in the episode.
    pub(super) sent: Sender<(u64, Instant)>,
}

/// Closes every camera's pulse queue.
fn close(queues: &[Arc<DropOldest<u64>>]) {
    queues.iter().for_each(|q| q.close());
}

impl Trigger {
    /// Starts the trigger thread.
    pub(super) fn spawn(self) -> Result<JoinHandle<Result<()>>> {
        std::thread::Builder::new()
            .name("trigger".into())
            .spawn(move || self.run())
            .map_err(Error::Thread)
    }

    /// A trigger box at its rate, or pulses as fast as the cameras take them; then the
    /// cameras' queues close.
    fn run(self) -> Result<()> {
        let queues = &self.shared.pulse_queues;
        match &self.clock {
            Clock::Trigger { port, fps, .. } => {
                let pulsed = self.pulse_from_box(port, *fps);
                // However the box failed, the cameras' queues close: a camera waiting
                // for a pulse that never comes would hold the capture forever.
                if pulsed.is_err() {
                    close(queues);
                }
                pulsed?;
            }
            Clock::Stepped { pulses } => self.step(*pulses),
            Clock::FreeRun { .. } => {}
        }
        close(queues);
        Ok(())
    }

    /// Pulses from the trigger box on `port`, each noted with its host time, told to the
    /// assembler and pushed to every camera.
    fn pulse_from_box(&self, port: &str, fps: f64) -> Result<()> {
        let Shared {
            pulse_queues: queues,
            stop,
            pulse_times,
            ..
        } = self.shared.as_ref();
        pulse_from_box(port, fps, self.pulses_total, stop, &|id, received| {
            pulse_times
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .insert(id, received);
            // The assembler may have finished already (a failure).
            let _ = self.sent.send((id, received));
            queues.iter().for_each(|q| {
                q.push(id);
            })
        })
    }

    /// `pulses` pulses, each once every camera has taken the last and the frame-sets have caught
    /// up.
    fn step(&self, pulses: u64) {
        let Shared {
            pulse_queues: queues,
            stop,
            handled,
            ..
        } = self.shared.as_ref();
        for k in 0..pulses {
            // Nothing is dropped in this mode: wait until every camera has taken
            // its last pulse and the frame-sets have caught up, however slow the
            // tracking and logging are beside the rendering.
            while (queues.iter().any(|q| !q.is_empty())
                || k >= handled.load(Ordering::Acquire) + STEPPED_IN_FLIGHT)
                && !stop.load(Ordering::Relaxed)
            {
                std::thread::sleep(Duration::from_micros(200));
            }
            if stop.load(Ordering::Relaxed) {
                break;
            }
            queues.iter().for_each(|q| {
                q.push(k);
            });
        }
    }
}

/// The longest a running trigger box may go without a pulse before it counts as failed.
const PULSE_SILENCE: Duration = Duration::from_secs(2);

/// Opens the trigger box on `port`, starts it at `fps` and hands each pulse to `pulse` until
/// `total` pulses or `stop`. A box that cannot be opened or started, that answers garbage, that
/// goes silent for [`PULSE_SILENCE`] or that disconnects is an error naming the port.
fn pulse_from_box(
    port: &str,
    fps: f64,
    total: u64,
    stop: &AtomicBool,
    pulse: &dyn Fn(u64, Instant),
) -> Result<()> {
    let (mut trigger, _) = TriggerBox::open(port)?;
    let events = trigger.take_pulses().ok_or_else(|| Error::NoPulseStream {
        port: port.to_owned(),
    })?;
    trigger.start(fps)?;
    let mut received = 0u64;
    loop {
        let event = match events.recv_timeout(PULSE_SILENCE) {
            Ok(event) => event,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                return Err(Error::TriggerSilent {
                    port: port.to_owned(),
                    silent_s: PULSE_SILENCE.as_secs(),
                    received,
                });
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                return Err(Error::PulseStreamEnded {
                    port: port.to_owned(),
                });
            }
        };
        match event {
            PulseEvent::Pulse(p) if p.id < total => {
                received += 1;
                pulse(p.id, p.received);
            }
            PulseEvent::Pulse(_) => break,
            PulseEvent::Disconnected(e) => return Err(e.into()),
        }
        if stop.load(Ordering::Relaxed) {
            break;
        }
    }
    trigger.stop()?;
    Ok(())
}
