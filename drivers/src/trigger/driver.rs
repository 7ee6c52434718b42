//! The host side of the trigger box, over `serialport`: commands with replies, and the numbered
//! pulse stream on a channel. A reader thread owns the incoming bytes; a garbled line is counted
//! and skipped, a lost pulse line shows as a gap in the pulse numbers, and a disconnected box ends
//! the stream with an error naming the port.

use std::io::{ErrorKind, Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::protocol::{BoxLine, Command, RATE_RANGE, parse_box_line};

/// How long a reply to a command may take.
const REPLY_TIMEOUT: Duration = Duration::from_millis(500);

/// How long [`TriggerBox::open`] greets a box before giving up: long enough for a board that
/// resets when its port opens to boot, short enough that a wrong port fails a capture within 2 s.
pub const GREETING: Duration = Duration::from_millis(1500);

/// How long each `HELLO` of the greeting waits for its reply.
const GREETING_TRY: Duration = Duration::from_millis(250);

/// Errors of the trigger box, naming its port.
#[derive(Debug, Clone, thiserror::Error)]
pub enum TriggerError {
    #[error("trigger box on {port}: cannot open it: {detail}")]
    Open { port: String, detail: String },
    #[error("trigger box on {port}: {detail}")]
    Io { port: String, detail: String },
    #[error("trigger box on {port}: disconnected ({detail}); the capture stops")]
    Disconnected { port: String, detail: String },
    #[error("trigger box on {port}: no reply to {command} within {timeout_ms} ms")]
    Timeout {
        port: String,
        command: String,
        timeout_ms: u64,
    },
    #[error("trigger box on {port}: refused {command}: {reason}")]
    Refused {
        port: String,
        command: String,
        reason: String,
    },
    #[error("trigger box on {port}: {detail}")]
    Protocol { port: String, detail: String },
}

/// One pulse as the host received it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pulse {
    /// 0 for the first pulse after START.
    pub id: u64,
    /// The box's clock at the rising edge, µs.
    pub box_time_us: u64,
    /// When the host read the line.
    pub received: Instant,
}

/// What the pulse channel carries.
#[derive(Debug, Clone)]
pub enum PulseEvent {
    Pulse(Pulse),
    /// The box is gone; nothing follows.
    Disconnected(TriggerError),
}

/// What `HELLO` reports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BoxInfo {
    pub firmware: String,
    pub outputs: u32,
}

/// Counters of the incoming stream.
#[derive(Debug, Default)]
pub struct LineStats {
    pub garbled: AtomicU64,
    pub pulses: AtomicU64,
    /// Pulse numbers skipped (lost lines).
    pub gaps: AtomicU64,
}

/// A connected trigger box.
pub struct TriggerBox {
    port: String,
    writer: Box<dyn serialport::SerialPort>,
    replies: Receiver<Result<BoxLine, TriggerError>>,
    pulses: Option<Receiver<PulseEvent>>,
    stats: Arc<LineStats>,
    stop: Arc<AtomicBool>,
    reader: Option<JoinHandle<()>>,
    reply_timeout: Duration,
}

impl std::fmt::Debug for TriggerBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TriggerBox")
            .field("port", &self.port)
            .finish_non_exhaustive()
    }
}

impl TriggerBox {
    /// Opens the box's serial port (115200 8N1) and greets it, repeating `HELLO` for up to
    /// [`GREETING`] (boards that reset on open need to boot first). A port with nothing on it, or
    /// with a device that answers garbage, is an error naming the port within that time.
    pub fn open(port: &str) -> Result<(Self, BoxInfo), TriggerError> {
        let open_error = |e: serialport::Error| TriggerError::Open {
            port: port.to_owned(),
            detail: e.to_string(),
        };
        let writer = serialport::new(port, 115_200)
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(open_error)?;
        let reader_port = writer.try_clone().map_err(open_error)?;
        let (reply_tx, replies) = channel();
        let (pulse_tx, pulses) = channel();
        let stats = Arc::new(LineStats::default());
        let stop = Arc::new(AtomicBool::new(false));
        let reader = {
            let (stats, stop, name) = (stats.clone(), stop.clone(), port.to_owned());
            std::thread::Builder::new()
                .name("trigger-reader".into())
                .spawn(move || read_lines(reader_port, &name, &reply_tx, &pulse_tx, &stats, &stop))
                .map_err(|e| TriggerError::Io {
                    port: port.to_owned(),
                    detail: e.to_string(),
                })?
        };
        let mut this = Self {
            port: port.to_owned(),
            writer,
            replies,
            pulses: Some(pulses),
            stats,
            stop,
            reader: Some(reader),
            reply_timeout: REPLY_TIMEOUT,
        };
        // A USB board that resets when its port opens (DTR) needs a moment before it answers.
        let deadline = Instant::now() + GREETING;
        this.reply_timeout = GREETING_TRY;
        let info = loop {
            match this.hello() {
                Err(TriggerError::Timeout { .. }) if Instant::now() < deadline => {}
                Err(TriggerError::Timeout { .. }) => return Err(this.silent()),
                other => break other?,
            }
        };
        this.reply_timeout = REPLY_TIMEOUT;
        Ok((this, info))
    }

    /// The error of a box that never answered `HELLO`: silent, or speaking something else.
    fn silent(&self) -> TriggerError {
        let garbled = self.stats.garbled.load(Ordering::Relaxed);
        let timeout_ms = GREETING.as_millis() as u64;
        if garbled == 0 {
            TriggerError::Timeout {
                port: self.port.clone(),
                command: "HELLO".into(),
                timeout_ms,
            }
        } else {
            TriggerError::Protocol {
                port: self.port.clone(),
                detail: format!(
                    "{garbled} garbled lines and no reply to HELLO within {timeout_ms} ms: not a trigger box, or not at 115200 baud"
                ),
            }
        }
    }

    pub fn port(&self) -> &str {
        &self.port
    }

    /// The pulse stream (taken once, e.g. by the frame-set assembler).
    pub fn take_pulses(&mut self) -> Option<Receiver<PulseEvent>> {
        self.pulses.take()
    }

    pub fn stats(&self) -> &LineStats {
        &self.stats
    }

    fn request(&mut self, command: &Command, name: &str) -> Result<BoxLine, TriggerError> {
        // Replies to earlier, timed-out requests must not answer this one.
        while let Ok(stale) = self.replies.try_recv() {
            stale?;
        }
        self.writer
            .write_all(command.line().as_bytes())
            .and_then(|()| self.writer.flush())
            .map_err(|e| TriggerError::Io {
                port: self.port.clone(),
                detail: format!("writing {name}: {e}"),
            })?;
        match self.replies.recv_timeout(self.reply_timeout) {
            Ok(Ok(BoxLine::Err { reason })) => Err(TriggerError::Refused {
                port: self.port.clone(),
                command: name.into(),
                reason,
            }),
            Ok(reply) => reply,
            Err(RecvTimeoutError::Timeout) => Err(TriggerError::Timeout {
                port: self.port.clone(),
                command: name.into(),
                timeout_ms: self.reply_timeout.as_millis() as u64,
            }),
            Err(RecvTimeoutError::Disconnected) => Err(TriggerError::Disconnected {
                port: self.port.clone(),
                detail: "the reader has stopped".into(),
            }),
        }
    }

    pub fn hello(&mut self) -> Result<BoxInfo, TriggerError> {
        match self.request(&Command::Hello, "HELLO")? {
            BoxLine::Hello { firmware, outputs } => Ok(BoxInfo { firmware, outputs }),
            other => Err(TriggerError::Protocol {
                port: self.port.clone(),
                detail: format!("HELLO answered {other:?}"),
            }),
        }
    }

    /// Starts pulses at `hz` (1 to 240).
    pub fn start(&mut self, hz: f64) -> Result<(), TriggerError> {
        if !RATE_RANGE.contains(&hz) {
            return Err(TriggerError::Refused {
                port: self.port.clone(),
                command: format!("START {hz}"),
                reason: "the rate must be between 1 and 240 Hz".into(),
            });
        }
        match self.request(&Command::Start { hz }, "START")? {
            BoxLine::Ok { command, .. } if command == "START" => Ok(()),
            other => Err(TriggerError::Protocol {
                port: self.port.clone(),
                detail: format!("START answered {other:?}"),
            }),
        }
    }

    /// Stops the pulses; returns how many the box fired.
    pub fn stop(&mut self) -> Result<u64, TriggerError> {
        self.counted(&Command::Stop, "STOP")
    }

    /// Pulses fired since START.
    pub fn count(&mut self) -> Result<u64, TriggerError> {
        self.counted(&Command::Count, "COUNT")
    }

    fn counted(&mut self, command: &Command, name: &str) -> Result<u64, TriggerError> {
        match self.request(command, name)? {
            BoxLine::Ok { command, value } if command == name => {
                value.parse().map_err(|_| TriggerError::Protocol {
                    port: self.port.clone(),
                    detail: format!("{name} answered a count of {value:?}"),
                })
            }
            other => Err(TriggerError::Protocol {
                port: self.port.clone(),
                detail: format!("{name} answered {other:?}"),
            }),
        }
    }
}

impl Drop for TriggerBox {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(reader) = self.reader.take() {
            let _ = reader.join();
        }
    }
}

fn read_lines(
    mut port: Box<dyn serialport::SerialPort>,
    name: &str,
    replies: &Sender<Result<BoxLine, TriggerError>>,
    pulses: &Sender<PulseEvent>,
    stats: &LineStats,
    stop: &AtomicBool,
) {
    let mut buffer = [0u8; 512];
    let mut line = Vec::with_capacity(128);
    let mut next_id: Option<u64> = None;
    let gone = |detail: String| {
        let error = TriggerError::Disconnected {
            port: name.to_owned(),
            detail,
        };
        let _ = replies.send(Err(error.clone()));
        let _ = pulses.send(PulseEvent::Disconnected(error));
    };
    while !stop.load(Ordering::Relaxed) {
        let n = match port.read(&mut buffer) {
            Ok(0) => {
                gone("end of stream".into());
                return;
            }
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                ) =>
            {
                continue;
            }
            Err(e) => {
                gone(e.to_string());
                return;
            }
        };
        let received = Instant::now();
        for &byte in &buffer[..n] {
            if byte != b'\n' {
                if line.len() < 256 {
                    line.push(byte);
                }
                continue;
            }
            let text = String::from_utf8_lossy(&line).into_owned();
            line.clear();
            match parse_box_line(&text) {
                Ok(BoxLine::Pulse { id, box_time_us }) => {
                    stats.pulses.fetch_add(1, Ordering::Relaxed);
                    if id == 0 {
                        next_id = None;
                    }
                    if let Some(expected) = next_id
                        && id > expected
                    {
                        stats.gaps.fetch_add(id - expected, Ordering::Relaxed);
                    }
                    // A box can send any id: u64::MAX must not overflow (and kill this thread).
                    next_id = id.checked_add(1);
                    let _ = pulses.send(PulseEvent::Pulse(Pulse {
                        id,
                        box_time_us,
                        received,
                    }));
                }
                Ok(other) => {
                    let _ = replies.send(Ok(other));
                }
                Err(e) => {
                    stats.garbled.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(port = name, line = %text.escape_debug(), "trigger box: garbled line skipped: {e}");
                }
            }
        }
    }
}
