//! A trigger box emulator on a pseudo-terminal: the host opens its slave side as a serial port
//! (`path()`), exactly as it opens a USB trigger box. It answers the protocol's commands, fires
//! numbered pulses at the requested rate on the real clock, and can garble a line or be unplugged
//! for tests.

use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};

use super::protocol::{Command, encode};

/// Firmware version the emulator reports.
pub const FIRMWARE: &str = "emulator-1.0";

#[derive(Debug, Clone, Copy)]
struct Run {
    hz: f64,
    start: Instant,
}

#[derive(Debug)]
struct Shared {
    master: File,
    boot: Instant,
    outputs: u32,
    run: Mutex<Option<Run>>,
    fired: AtomicU64,
    stop: AtomicBool,
    garble_next: AtomicBool,
    lose_next: AtomicBool,
    /// Every line goes out as noise (another device on the port, or the wrong baud rate).
    garbage: AtomicBool,
    written: Mutex<()>,
}

impl Shared {
    fn send(&self, text: &str) {
        let mut line = encode(text);
        if text.starts_with("P ") && self.garble_next.swap(false, Ordering::Relaxed) {
            // Flip a digit of the pulse time but keep the old checksum: noise on the wire.
            line = line.replacen(|c: char| c.is_ascii_digit() && c != '0', "0", 1);
        }
        if text.starts_with("P ") && self.lose_next.swap(false, Ordering::Relaxed) {
            return;
        }
        if self.garbage.load(Ordering::Relaxed) {
            line = format!("\u{7f}{}#~\n", text.chars().rev().collect::<String>());
        }
        let _guard = self.written.lock().unwrap_or_else(PoisonError::into_inner);
        let _ = (&self.master).write_all(line.as_bytes());
    }
}

/// The emulated trigger box.
#[derive(Debug)]
pub struct TriggerEmulator {
    path: PathBuf,
    shared: Option<Arc<Shared>>,
    threads: Vec<JoinHandle<()>>,
    slave: Option<OwnedFd>,
}

impl TriggerEmulator {
    /// Opens a pseudo-terminal and starts answering on it; `outputs` trigger lines.
    pub fn start(outputs: u32) -> std::io::Result<Self> {
        let pty = nix::pty::openpty(None, None).map_err(std::io::Error::from)?;
        let mut termios = tcgetattr(&pty.slave).map_err(std::io::Error::from)?;
        cfmakeraw(&mut termios);
        tcsetattr(&pty.slave, SetArg::TCSANOW, &termios).map_err(std::io::Error::from)?;
        let path = nix::unistd::ttyname(&pty.slave).map_err(std::io::Error::from)?;
        let shared = Arc::new(Shared {
            master: File::from(pty.master),
            boot: Instant::now(),
            outputs,
            run: Mutex::new(None),
            fired: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            garble_next: AtomicBool::new(false),
            lose_next: AtomicBool::new(false),
            garbage: AtomicBool::new(false),
            written: Mutex::new(()),
        });
        let commands = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("trigger-emu-commands".into())
                .spawn(move || serve_commands(&shared))?
        };
        let pulses = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("trigger-emu-pulses".into())
                .spawn(move || fire_pulses(&shared))?
        };
        Ok(Self {
            path,
            shared: Some(shared),
            threads: vec![commands, pulses],
            slave: Some(pty.slave),
        })
    }

    /// The serial port to open.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// Pulses fired since the last START.
    pub fn fired(&self) -> u64 {
        self.shared
            .as_ref()
            .map_or(0, |s| s.fired.load(Ordering::Relaxed))
    }

    /// Corrupts the next pulse line on the wire (its checksum no longer matches).
    pub fn garble_next_pulse(&self) {
        if let Some(s) = &self.shared {
            s.garble_next.store(true, Ordering::Relaxed);
        }
    }

    /// Drops the next pulse line (the pulse still fires).
    pub fn lose_next_pulse(&self) {
        if let Some(s) = &self.shared {
            s.lose_next.store(true, Ordering::Relaxed);
        }
    }

    /// From now on every line (replies and pulses) goes out garbled.
    pub fn speak_garbage(&self) {
        if let Some(s) = &self.shared {
            s.garbage.store(true, Ordering::Relaxed);
        }
    }

    /// Pulls the cable: both sides of the pseudo-terminal close.
    pub fn unplug(&mut self) {
        if let Some(s) = &self.shared {
            s.stop.store(true, Ordering::Relaxed);
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        self.shared = None;
        self.slave = None;
    }
}

impl Drop for TriggerEmulator {
    fn drop(&mut self) {
        self.unplug();
    }
}

fn serve_commands(shared: &Shared) {
    let mut line = Vec::new();
    let mut buffer = [0u8; 256];
    while !shared.stop.load(Ordering::Relaxed) {
        let mut fds = [PollFd::new(shared.master.as_fd(), PollFlags::POLLIN)];
        match poll(&mut fds, PollTimeout::from(20u8)) {
            Ok(0) => continue,
            Ok(_) => {}
            Err(nix::errno::Errno::EINTR) => continue,
            Err(_) => return,
        }
        let n = match (&shared.master).read(&mut buffer) {
            Ok(0) => continue,
            Ok(n) => n,
            // EIO until the host has opened the slave side.
            Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
        };
        for &b in &buffer[..n] {
            if b != b'\n' {
                line.push(b);
                continue;
            }
            let text = String::from_utf8_lossy(&line).into_owned();
            line.clear();
            let reply = match Command::parse(&text) {
                Ok(Command::Hello) => format!("HELLO rig-trigger {FIRMWARE} {}", shared.outputs),
                Ok(Command::Start { hz }) => {
                    let mut run = shared.run.lock().unwrap_or_else(PoisonError::into_inner);
                    if run.is_some() {
                        "ERR already running".to_owned()
                    } else {
                        shared.fired.store(0, Ordering::Relaxed);
                        *run = Some(Run {
                            hz,
                            start: Instant::now() + Duration::from_millis(5),
                        });
                        format!("OK START {hz}")
                    }
                }
                Ok(Command::Stop) => {
                    let mut run = shared.run.lock().unwrap_or_else(PoisonError::into_inner);
                    *run = None;
                    format!("OK STOP {}", shared.fired.load(Ordering::Relaxed))
                }
                Ok(Command::Count) => format!("OK COUNT {}", shared.fired.load(Ordering::Relaxed)),
                Err(reason) => format!("ERR {reason}"),
            };
            shared.send(&reply);
        }
    }
}

fn fire_pulses(shared: &Shared) {
    while !shared.stop.load(Ordering::Relaxed) {
        let run = *shared.run.lock().unwrap_or_else(PoisonError::into_inner);
        let Some(run) = run else {
            std::thread::sleep(Duration::from_millis(2));
            continue;
        };
        let k = shared.fired.load(Ordering::Relaxed);
        let due = run.start + Duration::from_secs_f64(k as f64 / run.hz);
        let now = Instant::now();
        if now < due {
            std::thread::sleep((due - now).min(Duration::from_millis(2)));
            continue;
        }
        // Still running (STOP may have come while we slept)?
        let still = shared
            .run
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .is_some_and(|r| r.start == run.start);
        if !still {
            continue;
        }
        shared.fired.store(k + 1, Ordering::Relaxed);
        let t_us = due.duration_since(shared.boot).as_micros() as u64;
        shared.send(&format!("P {k} {t_us}"));
    }
}
