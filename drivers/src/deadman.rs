//! The deadman pendant: the operator's enable switch, on the network.
//!
//! A pendant (a foot pedal or a hand-held switch on a small network board) sends one UDP datagram
//! every 20 ms or faster while it runs, pressed or not:
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | magic `RDMS` |
//! | 4 | version, 1 |
//! | 5 | flags: bit 0 = pressed |
//! | 6..8 | reserved, 0 |
//! | 8..12 | sequence number, u32 little-endian, +1 per datagram |
//!
//! The receiver fails safe: the switch counts as pressed only while datagrams saying so keep
//! arriving; a pendant silent for longer than the timeout (100 ms by default) counts as
//! released, and so does one that was never heard. Malformed datagrams are counted and ignored.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The datagram's first four bytes.
pub const MAGIC: [u8; 4] = *b"RDMS";
pub const VERSION: u8 = 1;
pub const DATAGRAM_LEN: usize = 12;

/// One pendant datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PendantDatagram {
    pub pressed: bool,
    pub sequence: u32,
}

/// Why a datagram was not a pendant datagram.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PendantError {
    #[error("{0} bytes, a pendant datagram has {DATAGRAM_LEN}")]
    Length(usize),
    #[error("magic {0:02X?}, expected RDMS")]
    Magic([u8; 4]),
    #[error("version {0}, this receiver speaks version {VERSION}")]
    Version(u8),
}

impl PendantDatagram {
    pub fn encode(&self) -> [u8; DATAGRAM_LEN] {
        let mut out = [0u8; DATAGRAM_LEN];
        out[..4].copy_from_slice(&MAGIC);
        out[4] = VERSION;
        out[5] = u8::from(self.pressed);
        out[8..].copy_from_slice(&self.sequence.to_le_bytes());
        out
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, PendantError> {
        if bytes.len() != DATAGRAM_LEN {
            return Err(PendantError::Length(bytes.len()));
        }
        let magic: [u8; 4] = [bytes[0], bytes[1], bytes[2], bytes[3]];
        if magic != MAGIC {
            return Err(PendantError::Magic(magic));
        }
        if bytes[4] != VERSION {
            return Err(PendantError::Version(bytes[4]));
        }
        Ok(Self {
            pressed: bytes[5] & 1 == 1,
            sequence: u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]),
        })
    }
}

/// What the switch says now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DeadmanState {
    Pressed,
    Released,
    /// No datagram for this long (more than the timeout): released.
    Silent {
        for_ms: f64,
    },
    /// Nothing heard since the receiver started: released.
    NeverHeard,
}

impl DeadmanState {
    /// Whether the robot may move.
    pub fn enabled(self) -> bool {
        self == DeadmanState::Pressed
    }
}

impl std::fmt::Display for DeadmanState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeadmanState::Pressed => write!(f, "pressed"),
            DeadmanState::Released => write!(f, "released"),
            DeadmanState::Silent { for_ms } => write!(f, "silent for {for_ms:.0} ms"),
            DeadmanState::NeverHeard => write!(f, "never heard"),
        }
    }
}

#[derive(Debug, Default)]
struct Latest {
    datagram: Option<(PendantDatagram, Instant)>,
}

/// The operator's enable input.
#[derive(Debug, Clone)]
pub struct Deadman {
    inner: Arc<DeadmanInner>,
}

#[derive(Debug)]
struct DeadmanInner {
    kind: Kind,
    timeout: Duration,
    latest: Mutex<Latest>,
    bad: AtomicU64,
    received: AtomicU64,
    stop: AtomicBool,
}

#[derive(Debug)]
enum Kind {
    /// No switch: always enabled (the simulated rig, or a lab that has none, by choice).
    Absent,
    Pendant {
        address: SocketAddr,
    },
}

impl Drop for DeadmanInner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

impl Deadman {
    /// No deadman switch: the robot is always enabled. Chosen explicitly (`--deadman none`).
    pub fn absent() -> Self {
        Self::with_kind(Kind::Absent, Duration::from_millis(100))
    }

    fn with_kind(kind: Kind, timeout: Duration) -> Self {
        Self {
            inner: Arc::new(DeadmanInner {
                kind,
                timeout,
                latest: Mutex::new(Latest::default()),
                bad: AtomicU64::new(0),
                received: AtomicU64::new(0),
                stop: AtomicBool::new(false),
            }),
        }
    }

    /// Listens for a pendant on `address` (port 0 picks a free one: [`Deadman::local_address`]).
    pub fn pendant(address: SocketAddr, timeout: Duration) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(address).map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("deadman pendant: cannot listen on {address}: {e}"),
            )
        })?;
        let address = socket.local_addr()?;
        socket.set_read_timeout(Some(Duration::from_millis(20)))?;
        let deadman = Self::with_kind(Kind::Pendant { address }, timeout);
        let inner = Arc::downgrade(&deadman.inner);
        std::thread::Builder::new()
            .name("deadman".into())
            .spawn(move || {
                let mut buffer = [0u8; 64];
                loop {
                    let Some(inner) = inner.upgrade() else { return };
                    if inner.stop.load(Ordering::SeqCst) {
                        return;
                    }
                    match socket.recv(&mut buffer) {
                        Ok(n) => match PendantDatagram::decode(&buffer[..n]) {
                            Ok(d) => {
                                inner.received.fetch_add(1, Ordering::Relaxed);
                                inner
                                    .latest
                                    .lock()
                                    .unwrap_or_else(|p| p.into_inner())
                                    .datagram = Some((d, Instant::now()));
                            }
                            Err(e) => {
                                if inner.bad.fetch_add(1, Ordering::Relaxed) == 0 {
                                    tracing::warn!(
                                        "deadman pendant on {address}: ignoring a datagram: {e}"
                                    );
                                }
                            }
                        },
                        Err(e)
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                            ) => {}
                        Err(e) => {
                            tracing::error!("deadman pendant on {address}: {e}; released");
                            return;
                        }
                    }
                }
            })?;
        Ok(deadman)
    }

    /// Where a pendant listens.
    pub fn local_address(&self) -> Option<SocketAddr> {
        match self.inner.kind {
            Kind::Absent => None,
            Kind::Pendant { address } => Some(address),
        }
    }

    /// The switch now.
    pub fn state(&self) -> DeadmanState {
        self.state_at(Instant::now())
    }

    pub fn state_at(&self, now: Instant) -> DeadmanState {
        if matches!(self.inner.kind, Kind::Absent) {
            return DeadmanState::Pressed;
        }
        let latest = self
            .inner
            .latest
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .datagram;
        match latest {
            None => DeadmanState::NeverHeard,
            Some((d, at)) => {
                let age = now.saturating_duration_since(at);
                if age > self.inner.timeout {
                    DeadmanState::Silent {
                        for_ms: age.as_secs_f64() * 1e3,
                    }
                } else if d.pressed {
                    DeadmanState::Pressed
                } else {
                    DeadmanState::Released
                }
            }
        }
    }

    /// Datagrams received, and malformed ones ignored.
    pub fn counts(&self) -> (u64, u64) {
        (
            self.inner.received.load(Ordering::Relaxed),
            self.inner.bad.load(Ordering::Relaxed),
        )
    }

    /// For messages: `none` or `pendant on ADDRESS`.
    pub fn describe(&self) -> String {
        match self.inner.kind {
            Kind::Absent => "none".into(),
            Kind::Pendant { address } => format!("pendant on {address}"),
        }
    }
}

/// A pendant emulator: sends the pendant's datagrams over UDP at a rate, pressed or not as told.
#[derive(Debug)]
pub struct PendantEmulator {
    pressed: Arc<AtomicBool>,
    silent: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PendantEmulator {
    /// Starts sending to `target` every `period`, pressed at first when `pressed`.
    pub fn start(target: SocketAddr, period: Duration, pressed: bool) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(SocketAddr::new(
            if target.is_ipv4() {
                [127, 0, 0, 1].into()
            } else {
                std::net::Ipv6Addr::LOCALHOST.into()
            },
            0,
        ))?;
        socket.connect(target)?;
        let pressed = Arc::new(AtomicBool::new(pressed));
        let silent = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (pressed, silent, stop) = (pressed.clone(), silent.clone(), stop.clone());
            std::thread::Builder::new()
                .name("pendant-emulator".into())
                .spawn(move || {
                    let mut sequence = 0u32;
                    let mut next = Instant::now();
                    while !stop.load(Ordering::SeqCst) {
                        if !silent.load(Ordering::SeqCst) {
                            let d = PendantDatagram {
                                pressed: pressed.load(Ordering::SeqCst),
                                sequence,
                            };
                            sequence = sequence.wrapping_add(1);
                            // A lost datagram is what the receiver's timeout is for.
                            let _ = socket.send(&d.encode());
                        }
                        next += period;
                        std::thread::sleep(next.saturating_duration_since(Instant::now()));
                    }
                })?
        };
        Ok(Self {
            pressed,
            silent,
            stop,
            thread: Some(thread),
        })
    }

    pub fn set_pressed(&self, pressed: bool) {
        self.pressed.store(pressed, Ordering::SeqCst);
    }

    /// Stops sending (a cable pulled, a pendant crashed) or resumes.
    pub fn set_silent(&self, silent: bool) {
        self.silent.store(silent, Ordering::SeqCst);
    }
}

impl Drop for PendantEmulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datagrams_round_trip_and_bad_ones_are_named() {
        let d = PendantDatagram {
            pressed: true,
            sequence: 0xDEAD_BEEF,
        };
        let bytes = d.encode();
        assert_eq!(&bytes[..4], b"RDMS");
        assert_eq!(bytes[8..], [0xEF, 0xBE, 0xAD, 0xDE]);
        assert_eq!(PendantDatagram::decode(&bytes), Ok(d));
        assert_eq!(
            PendantDatagram::decode(&bytes[..11]),
            Err(PendantError::Length(11))
        );
        let mut wrong = bytes;
        wrong[4] = 2;
        assert_eq!(
            PendantDatagram::decode(&wrong),
            Err(PendantError::Version(2))
        );
        wrong[0] = b'X';
        assert!(matches!(
            PendantDatagram::decode(&wrong),
            Err(PendantError::Magic(_))
        ));
    }

    fn wait_for(deadman: &Deadman, want: impl Fn(DeadmanState) -> bool) -> DeadmanState {
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let s = deadman.state();
            if want(s) || Instant::now() > deadline {
                return s;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    #[test]
    fn the_pendant_is_pressed_only_while_it_says_so_and_keeps_talking() {
        let deadman = Deadman::pendant(([127, 0, 0, 1], 0).into(), Duration::from_millis(100))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(deadman.state(), DeadmanState::NeverHeard);
        let address = deadman.local_address().unwrap_or_else(|| panic!("listens"));
        let pendant = PendantEmulator::start(address, Duration::from_millis(10), false)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            wait_for(&deadman, |s| s == DeadmanState::Released),
            DeadmanState::Released
        );
        pendant.set_pressed(true);
        assert_eq!(
            wait_for(&deadman, DeadmanState::enabled),
            DeadmanState::Pressed
        );
        pendant.set_silent(true);
        let silent = wait_for(&deadman, |s| !s.enabled());
        assert!(
            matches!(silent, DeadmanState::Silent { for_ms } if for_ms > 100.0),
            "{silent}"
        );
        // Garbage on the port is counted, never taken for a press.
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
        socket
            .send_to(b"pressed!", address)
            .unwrap_or_else(|e| panic!("{e}"));
        let deadline = Instant::now() + Duration::from_secs(5);
        while deadman.counts().1 == 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(2));
        }
        assert_eq!(deadman.counts().1, 1);
        assert!(!deadman.state().enabled());
        pendant.set_silent(false);
        assert_eq!(
            wait_for(&deadman, DeadmanState::enabled),
            DeadmanState::Pressed
        );
        assert_eq!(Deadman::absent().state(), DeadmanState::Pressed);
    }
}
