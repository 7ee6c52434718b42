//! The deadman pendant: the operator's enable switch, on the network.
//!
//! A pendant (a foot pedal or a hand-held switch on a small network board) sends one UDP datagram
//! every 20 ms or faster while it runs, pressed or not. Protocol version 2 (ours), 48 bytes:
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | magic `RDMS` |
//! | 4 | version, 2 |
//! | 5 | flags: bit 0 = pressed; bits 1..7 are 0 |
//! | 6..8 | reserved, 0 |
//! | 8..16 | sequence number, u64 little-endian, strictly increasing, never reused |
//! | 16..48 | tag: HMAC-SHA256 over bytes 0..16 with the pendant's key |
//!
//! The key is at least 32 bytes, shared by the pendant and the rig ([`PendantKey::load`]: a key
//! file of hex digits, readable by its owner only). The receiver takes a datagram only when it
//! comes from the pendant's address ([`SourceFilter`]), its tag verifies (in constant time) and
//! its sequence number is above every one accepted before: a forged, altered or replayed
//! datagram is counted ([`PendantCounts`]) and changes nothing. Version 1 (12 bytes, no tag, no
//! key) is refused with its own count and message.
//!
//! A pendant that reboots must keep its sequence increasing: it keeps a boot counter in
//! non-volatile memory, increments it at every boot and sends `boot_counter << 32 | n`. A
//! receiver never accepts a sequence at or below one accepted before, whatever the reason, and
//! with a sequence file ([`PendantConfig::sequence_file`]) not in a later run either: a pendant
//! that restarted from a lower number reads released (the safe choice: the receiver cannot tell
//! a reboot from a replay). `docs/teleop.md` has the firmware's side.
//!
//! The receiver fails safe: the switch counts as pressed only while authentic datagrams saying
//! so keep arriving; a pendant silent for longer than the timeout (100 ms by default) counts as
//! released, and so does one that was never heard.

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hmac::{Hmac, Mac};
use sha2::Sha256;

pub use crate::source::SourceFilter;

/// The datagram's first four bytes.
pub const MAGIC: [u8; 4] = *b"RDMS";
/// The protocol version spoken and accepted.
pub const VERSION: u8 = 2;
/// The bytes of a version-2 datagram.
pub const DATAGRAM_LEN: usize = 48;
/// The bytes the tag covers (the header and the sequence).
pub const SIGNED_LEN: usize = 16;
/// The fewest key bytes accepted.
pub const MIN_KEY_LEN: usize = 32;

type HmacSha256 = Hmac<Sha256>;

/// The key the pendant and the rig share. Its bytes never appear in `Debug` or messages.
#[derive(Clone)]
pub struct PendantKey {
    mac: HmacSha256,
}

impl std::fmt::Debug for PendantKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("PendantKey(..)")
    }
}

/// Why a key or key file was refused.
#[derive(Debug, thiserror::Error)]
pub enum PendantKeyError {
    #[error("deadman key file {}: cannot read it: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "deadman key file {}: not hex digits (write the key as hex, e.g. `openssl rand -hex 32 > {}`)",
        path.display(), path.display()
    )]
    NotHex { path: PathBuf },
    #[error(
        "deadman key{}: {bytes} bytes, a pendant key has at least {MIN_KEY_LEN}",
        in_file(path)
    )]
    Short { path: Option<PathBuf>, bytes: usize },
    #[error(
        "deadman key file {}: mode {mode:03o} lets others read or change it (chmod 600 {})",
        path.display(), path.display()
    )]
    Exposed { path: PathBuf, mode: u32 },
}

fn in_file(path: &Option<PathBuf>) -> String {
    path.as_ref()
        .map(|p| format!(" file {}", p.display()))
        .unwrap_or_default()
}

impl PendantKey {
    /// A key of these bytes (at least [`MIN_KEY_LEN`]).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, PendantKeyError> {
        Self::new(bytes, None)
    }

    fn new(bytes: &[u8], path: Option<&Path>) -> Result<Self, PendantKeyError> {
        let short = || PendantKeyError::Short {
            path: path.map(Path::to_owned),
            bytes: bytes.len(),
        };
        if bytes.len() < MIN_KEY_LEN {
            return Err(short());
        }
        // HMAC takes keys of any length: this cannot fail, and is not unwrapped.
        let mac = <HmacSha256 as Mac>::new_from_slice(bytes).map_err(|_| short())?;
        Ok(Self { mac })
    }

    /// Reads a key file: the key as hex digits (at least 64, i.e. 32 bytes; white space and line
    /// breaks ignored, as `openssl rand -hex 32` or `xxd -p` write them). The file must not be
    /// readable or writable by group or others.
    pub fn load(path: &Path) -> Result<Self, PendantKeyError> {
        let read = |source| PendantKeyError::Read {
            path: path.to_owned(),
            source,
        };
        let metadata = std::fs::metadata(path).map_err(read)?;
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = metadata.permissions().mode() & 0o777;
            if mode & 0o077 != 0 {
                return Err(PendantKeyError::Exposed {
                    path: path.to_owned(),
                    mode,
                });
            }
        }
        let text = std::fs::read_to_string(path).map_err(read)?;
        let bytes = from_hex(&text).ok_or_else(|| PendantKeyError::NotHex {
            path: path.to_owned(),
        })?;
        Self::new(&bytes, Some(path))
    }

    /// A fresh key for one run (the simulated rig's pendant and its receiver share it): 256 bits
    /// hashed from the process's random hasher keys, which the OS seeds.
    pub fn ephemeral() -> Result<Self, PendantKeyError> {
        use sha2::Digest;
        use std::hash::{BuildHasher, Hasher};
        let mut hash = Sha256::new();
        for i in 0..8u64 {
            let mut h = std::collections::hash_map::RandomState::new().build_hasher();
            h.write_u64(i);
            hash.update(h.finish().to_le_bytes());
        }
        if let Ok(now) = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH) {
            hash.update(now.as_nanos().to_le_bytes());
        }
        hash.update(std::process::id().to_le_bytes());
        let bytes: [u8; 32] = hash.finalize().into();
        Self::new(&bytes, None)
    }

    fn tag(&self, signed: &[u8]) -> [u8; 32] {
        let mut mac = self.mac.clone();
        mac.update(signed);
        mac.finalize().into_bytes().into()
    }

    fn verify(&self, signed: &[u8], tag: &[u8]) -> bool {
        let mut mac = self.mac.clone();
        mac.update(signed);
        mac.verify_slice(tag).is_ok()
    }
}

fn from_hex(text: &str) -> Option<Vec<u8>> {
    let digits: Vec<u8> = text
        .bytes()
        .filter(|b| !b.is_ascii_whitespace())
        .map(|b| (b as char).to_digit(16).map(|d| d as u8))
        .collect::<Option<_>>()?;
    if !digits.len().is_multiple_of(2) {
        return None;
    }
    Some(digits.chunks(2).map(|p| (p[0] << 4) | p[1]).collect())
}

/// One pendant datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PendantDatagram {
    pub pressed: bool,
    pub sequence: u64,
}

/// Why a datagram was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PendantError {
    #[error("{0} bytes, a pendant datagram has {DATAGRAM_LEN}")]
    Length(usize),
    #[error("magic {0:02X?}, expected RDMS")]
    Magic([u8; 4]),
    #[error(
        "a version-1 pendant datagram (no authentication): refused, update the pendant to version {VERSION} (docs/teleop.md)"
    )]
    Version1,
    #[error("version {0}, this receiver speaks version {VERSION}")]
    Version(u8),
    #[error("the tag does not verify: a wrong key, or a forged or altered datagram")]
    Tag,
    #[error("flags {flags:#04x} / reserved {reserved:02X?}: unknown bits set")]
    Reserved { flags: u8, reserved: [u8; 2] },
}

impl PendantDatagram {
    pub fn encode(&self, key: &PendantKey) -> [u8; DATAGRAM_LEN] {
        let mut out = [0u8; DATAGRAM_LEN];
        out[..4].copy_from_slice(&MAGIC);
        out[4] = VERSION;
        out[5] = u8::from(self.pressed);
        out[8..16].copy_from_slice(&self.sequence.to_le_bytes());
        let tag = key.tag(&out[..SIGNED_LEN]);
        out[SIGNED_LEN..].copy_from_slice(&tag);
        out
    }

    /// Decodes and authenticates a datagram (the sequence's order is the receiver's check).
    pub fn decode(bytes: &[u8], key: &PendantKey) -> Result<Self, PendantError> {
        if bytes.len() < 5 {
            return Err(PendantError::Length(bytes.len()));
        }
        let magic: [u8; 4] = [bytes[0], bytes[1], bytes[2], bytes[3]];
        if magic != MAGIC {
            return Err(PendantError::Magic(magic));
        }
        match bytes[4] {
            VERSION => {}
            1 => return Err(PendantError::Version1),
            other => return Err(PendantError::Version(other)),
        }
        if bytes.len() != DATAGRAM_LEN {
            return Err(PendantError::Length(bytes.len()));
        }
        if !key.verify(&bytes[..SIGNED_LEN], &bytes[SIGNED_LEN..]) {
            return Err(PendantError::Tag);
        }
        let (flags, reserved) = (bytes[5], [bytes[6], bytes[7]]);
        if flags & !1 != 0 || reserved != [0, 0] {
            return Err(PendantError::Reserved { flags, reserved });
        }
        let mut sequence = [0u8; 8];
        sequence.copy_from_slice(&bytes[8..16]);
        Ok(Self {
            pressed: flags & 1 == 1,
            sequence: u64::from_le_bytes(sequence),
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
    /// The highest sequence accepted (or read from the sequence file): nothing at or below it
    /// is accepted again.
    sequence: Option<u64>,
    /// What the sequence file holds.
    saved: Option<u64>,
    last_refusal: Option<String>,
    /// When a refusal was last logged (the log is rate-limited).
    warned: Option<Instant>,
}

/// What the pendant's receiver counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PendantCounts {
    /// Authentic, in-order datagrams: the only ones that set the switch.
    pub accepted: u64,
    /// Not pendant datagrams (length, magic, unknown version or bits).
    pub malformed: u64,
    /// Version-1 datagrams (unauthenticated), refused.
    pub version1: u64,
    /// From a sender other than the pendant's address.
    pub spoofed: u64,
    /// Tags that did not verify: a wrong key, a forged or altered datagram.
    pub forged: u64,
    /// Authentic datagrams whose sequence was not above the last accepted one: replays.
    pub replayed: u64,
}

impl PendantCounts {
    /// Every datagram refused, whatever the reason.
    pub fn refused(&self) -> u64 {
        self.malformed + self.version1 + self.spoofed + self.forged + self.replayed
    }
}

/// A pendant receiver's settings.
#[derive(Debug, Clone)]
pub struct PendantConfig {
    /// Where the datagrams arrive (this machine's address on the rig's network).
    pub listen: SocketAddr,
    /// The pendant's address.
    pub source: SourceFilter,
    pub key: PendantKey,
    /// Silent for longer than this: released.
    pub timeout: Duration,
    /// Where the highest sequence accepted is kept between runs (`None`: not kept).
    pub sequence_file: Option<PathBuf>,
}

/// How often the highest sequence is written to the sequence file.
const SAVE_EVERY: Duration = Duration::from_secs(1);

/// The sequence file's number: `None` when there is no file yet.
fn read_sequence(path: &Path) -> std::io::Result<Option<u64>> {
    match std::fs::read_to_string(path) {
        Ok(text) => text.trim().parse().map(Some).map_err(|_| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "deadman sequence file {}: {:?} is not a sequence number (it keeps the \
                     pendant's highest sequence so that old datagrams cannot be replayed; \
                     delete it only when re-keying the pendant)",
                    path.display(),
                    text.trim()
                ),
            )
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(std::io::Error::new(
            e.kind(),
            format!("deadman sequence file {}: {e}", path.display()),
        )),
    }
}

/// Writes the sequence file beside itself and renames it into place.
fn write_sequence(path: &Path, sequence: u64) -> std::io::Result<()> {
    let mut temporary = path.as_os_str().to_owned();
    temporary.push(".tmp");
    let temporary = PathBuf::from(temporary);
    std::fs::write(&temporary, format!("{sequence}\n"))?;
    std::fs::rename(&temporary, path)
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
    counts: Mutex<PendantCounts>,
    source: Mutex<SourceFilter>,
    sequence_file: Option<PathBuf>,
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
        self.save_sequence();
    }
}

/// How often refusals are logged.
const WARN_EVERY: Duration = Duration::from_secs(1);

impl Deadman {
    /// No deadman switch: the robot is always enabled. Chosen explicitly (`--deadman none`).
    pub fn absent() -> Self {
        Self::with_kind(
            Kind::Absent,
            SourceFilter::Any,
            Duration::from_millis(100),
            None,
        )
    }

    fn with_kind(
        kind: Kind,
        source: SourceFilter,
        timeout: Duration,
        sequence_file: Option<PathBuf>,
    ) -> Self {
        Self {
            inner: Arc::new(DeadmanInner {
                kind,
                timeout,
                latest: Mutex::new(Latest::default()),
                counts: Mutex::new(PendantCounts::default()),
                source: Mutex::new(source),
                sequence_file,
                stop: AtomicBool::new(false),
            }),
        }
    }

    /// Listens for a pendant on `address` (port 0 picks a free one: [`Deadman::local_address`]),
    /// taking authentic datagrams from `source` only; no sequence is remembered across runs.
    pub fn pendant(
        address: SocketAddr,
        source: SourceFilter,
        key: PendantKey,
        timeout: Duration,
    ) -> std::io::Result<Self> {
        Self::listen(PendantConfig {
            listen: address,
            source,
            key,
            timeout,
            sequence_file: None,
        })
    }

    /// Listens for a pendant as configured. With a sequence file, the highest sequence accepted
    /// is kept there (every second and when the receiver is dropped) and nothing at or below it
    /// is accepted on the next run either: a capture of an earlier run cannot be replayed.
    pub fn listen(config: PendantConfig) -> std::io::Result<Self> {
        let PendantConfig {
            listen: address,
            source,
            key,
            timeout,
            sequence_file,
        } = config;
        let floor = match &sequence_file {
            Some(path) => read_sequence(path)?,
            None => None,
        };
        let socket = UdpSocket::bind(address).map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("deadman pendant: cannot listen on {address}: {e}"),
            )
        })?;
        let address = socket.local_addr()?;
        socket.set_read_timeout(Some(Duration::from_millis(20)))?;
        let deadman = Self::with_kind(Kind::Pendant { address }, source, timeout, sequence_file);
        {
            let mut latest = deadman
                .inner
                .latest
                .lock()
                .unwrap_or_else(|p| p.into_inner());
            latest.sequence = floor;
            latest.saved = floor;
        }
        let inner = Arc::downgrade(&deadman.inner);
        std::thread::Builder::new()
            .name("deadman".into())
            .spawn(move || {
                let mut buffer = [0u8; 128];
                let mut saved_at = Instant::now();
                loop {
                    // The receiver is held only while a datagram is taken, not while waiting:
                    // dropped, it saves its sequence file in the dropping thread.
                    let received = socket.recv_from(&mut buffer);
                    let Some(inner) = inner.upgrade() else { return };
                    if inner.stop.load(Ordering::SeqCst) {
                        return;
                    }
                    match received {
                        Ok((n, sender)) => inner.take(&buffer[..n], sender, &key, address),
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
                    if saved_at.elapsed() >= SAVE_EVERY {
                        saved_at = Instant::now();
                        inner.save_sequence();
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

    /// The senders taken.
    pub fn source(&self) -> SourceFilter {
        *self.inner.source.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Narrows (or changes) the senders taken: an emulated pendant started after the receiver,
    /// whose address is known only then.
    pub fn set_source(&self, source: SourceFilter) {
        *self.inner.source.lock().unwrap_or_else(|p| p.into_inner()) = source;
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

    /// What the receiver accepted and refused.
    pub fn counts(&self) -> PendantCounts {
        *self.inner.counts.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Why the last datagram refused was (with its sender).
    pub fn last_refusal(&self) -> Option<String> {
        self.inner
            .latest
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .last_refusal
            .clone()
    }

    /// For messages: `none` or `pendant on ADDRESS from SOURCE`.
    pub fn describe(&self) -> String {
        match self.inner.kind {
            Kind::Absent => "none".into(),
            Kind::Pendant { address } => {
                format!("pendant on {address} from {}", self.source())
            }
        }
    }
}

impl DeadmanInner {
    /// Writes the highest sequence to the sequence file when it changed (not under the lock the
    /// teleop loop reads the switch through).
    fn save_sequence(&self) {
        let Some(path) = &self.sequence_file else {
            return;
        };
        let sequence = {
            let latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
            match latest.sequence {
                Some(sequence) if latest.saved != Some(sequence) => sequence,
                _ => return,
            }
        };
        match write_sequence(path, sequence) {
            Ok(()) => {
                let mut latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
                latest.saved = Some(sequence);
            }
            Err(e) => tracing::warn!(
                "deadman sequence file {}: cannot write it: {e} (a replay of this run's \
                 datagrams would be refused only while this run lasts)",
                path.display()
            ),
        }
    }

    /// One datagram from `sender`: the switch changes only for an authentic, in-order one.
    fn take(&self, bytes: &[u8], sender: SocketAddr, key: &PendantKey, address: SocketAddr) {
        let now = Instant::now();
        let source = *self.source.lock().unwrap_or_else(|p| p.into_inner());
        let mut counts = self.counts.lock().unwrap_or_else(|p| p.into_inner());
        let mut latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
        let refusal = if !source.accepts(sender) {
            counts.spoofed += 1;
            format!("not the pendant's address {source}")
        } else {
            match PendantDatagram::decode(bytes, key) {
                Ok(d) if latest.sequence.is_some_and(|last| d.sequence <= last) => {
                    counts.replayed += 1;
                    format!(
                        "sequence {} is not above {} already accepted: a replay (or a pendant \
                         that restarted its count: restart teleop)",
                        d.sequence,
                        latest.sequence.unwrap_or_default()
                    )
                }
                Ok(d) => {
                    counts.accepted += 1;
                    latest.sequence = Some(d.sequence);
                    latest.datagram = Some((d, now));
                    return;
                }
                Err(e) => {
                    match e {
                        PendantError::Tag => counts.forged += 1,
                        PendantError::Version1 => counts.version1 += 1,
                        _ => counts.malformed += 1,
                    }
                    e.to_string()
                }
            }
        };
        let message =
            format!("deadman pendant on {address}: refused a datagram from {sender}: {refusal}");
        if latest
            .warned
            .is_none_or(|at| now.duration_since(at) >= WARN_EVERY)
        {
            latest.warned = Some(now);
            tracing::warn!("{message} ({} refused so far)", counts.refused());
        }
        latest.last_refusal = Some(message);
    }
}

/// A pendant emulator: sends authentic version-2 datagrams over UDP at a rate, pressed or not as
/// told. Its sequence starts at boot 1 (`1 << 32`), as the firmware's would after one boot.
#[derive(Debug)]
pub struct PendantEmulator {
    pressed: Arc<AtomicBool>,
    silent: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    sequence: Arc<AtomicU64>,
    local: SocketAddr,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PendantEmulator {
    /// Starts sending to `target` every `period` with `key`, pressed at first when `pressed`.
    pub fn start(
        target: SocketAddr,
        period: Duration,
        pressed: bool,
        key: PendantKey,
    ) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(SocketAddr::new(
            if target.is_ipv4() {
                [127, 0, 0, 1].into()
            } else {
                std::net::Ipv6Addr::LOCALHOST.into()
            },
            0,
        ))?;
        socket.connect(target)?;
        let local = socket.local_addr()?;
        let pressed = Arc::new(AtomicBool::new(pressed));
        let silent = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let sequence = Arc::new(AtomicU64::new(1 << 32));
        let thread = {
            let (pressed, silent, stop, sequence) = (
                pressed.clone(),
                silent.clone(),
                stop.clone(),
                sequence.clone(),
            );
            std::thread::Builder::new()
                .name("pendant-emulator".into())
                .spawn(move || {
                    let mut next = Instant::now();
                    while !stop.load(Ordering::SeqCst) {
                        if !silent.load(Ordering::SeqCst) {
                            let d = PendantDatagram {
                                pressed: pressed.load(Ordering::SeqCst),
                                sequence: sequence.fetch_add(1, Ordering::SeqCst),
                            };
                            // A lost datagram is what the receiver's timeout is for.
                            let _ = socket.send(&d.encode(&key));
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
            sequence,
            local,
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

    /// The address the datagrams come from.
    pub fn local_address(&self) -> SocketAddr {
        self.local
    }

    /// The sequence number of the next datagram.
    pub fn next_sequence(&self) -> u64 {
        self.sequence.load(Ordering::SeqCst)
    }

    /// Restarts the count as a pendant that lost its boot counter would (tests of the
    /// receiver's refusal).
    pub fn restart_sequence(&self, sequence: u64) {
        self.sequence.store(sequence, Ordering::SeqCst);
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

    fn key(byte: u8) -> PendantKey {
        PendantKey::from_bytes(&[byte; 32]).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn datagrams_round_trip_and_bad_ones_are_named() {
        let k = key(7);
        let d = PendantDatagram {
            pressed: true,
            sequence: 0x0123_4567_DEAD_BEEF,
        };
        let bytes = d.encode(&k);
        assert_eq!(bytes.len(), DATAGRAM_LEN);
        assert_eq!(&bytes[..4], b"RDMS");
        assert_eq!(bytes[4], 2);
        assert_eq!(bytes[5], 1);
        assert_eq!(
            bytes[8..16],
            [0xEF, 0xBE, 0xAD, 0xDE, 0x67, 0x45, 0x23, 0x01]
        );
        assert_eq!(PendantDatagram::decode(&bytes, &k), Ok(d));
        assert_eq!(
            PendantDatagram::decode(&bytes[..47], &k),
            Err(PendantError::Length(47))
        );
        // Another key, or any bit changed: the tag does not verify.
        assert_eq!(
            PendantDatagram::decode(&bytes, &key(8)),
            Err(PendantError::Tag)
        );
        for bit in [5 * 8, 8 * 8, 20 * 8 + 3] {
            let mut altered = bytes;
            altered[bit / 8] ^= 1 << (bit % 8);
            assert_eq!(
                PendantDatagram::decode(&altered, &k),
                Err(PendantError::Tag),
                "bit {bit}"
            );
        }
        let mut wrong = bytes;
        wrong[4] = 3;
        assert_eq!(
            PendantDatagram::decode(&wrong, &k),
            Err(PendantError::Version(3))
        );
        wrong[0] = b'X';
        assert!(matches!(
            PendantDatagram::decode(&wrong, &k),
            Err(PendantError::Magic(_))
        ));
        // Version 1: magic, 1, pressed, reserved, u32 sequence; refused by name.
        let v1 = [b'R', b'D', b'M', b'S', 1, 1, 0, 0, 5, 0, 0, 0];
        assert_eq!(
            PendantDatagram::decode(&v1, &k),
            Err(PendantError::Version1)
        );
        // Unknown flag bits under a valid tag (a newer pendant) are refused too.
        let mut flags = [0u8; DATAGRAM_LEN];
        flags[..SIGNED_LEN].copy_from_slice(&bytes[..SIGNED_LEN]);
        flags[5] = 0x81;
        let tag = k.tag(&flags[..SIGNED_LEN]);
        flags[SIGNED_LEN..].copy_from_slice(&tag);
        assert!(matches!(
            PendantDatagram::decode(&flags, &k),
            Err(PendantError::Reserved { flags: 0x81, .. })
        ));
    }

    #[test]
    fn keys_are_long_hex_files_only_their_owner_reads() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("pendant.key");
        let write = |text: &str, mode: u32| {
            std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode))
                .unwrap_or_else(|e| panic!("{e}"));
        };
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF";
        write(&format!("{}\n{}\n", &hex[..32], &hex[32..]), 0o600);
        let loaded = PendantKey::load(&path).unwrap_or_else(|e| panic!("{e}"));
        let mut raw = [0u8; 32];
        for (i, b) in raw.iter_mut().enumerate() {
            *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap_or_else(|e| panic!("{e}"));
        }
        let same = PendantKey::from_bytes(&raw).unwrap_or_else(|e| panic!("{e}"));
        let d = PendantDatagram {
            pressed: true,
            sequence: 1,
        };
        assert_eq!(PendantDatagram::decode(&d.encode(&same), &loaded), Ok(d));
        assert!(!format!("{loaded:?}").contains("0011"));

        write(hex, 0o644);
        let exposed = PendantKey::load(&path);
        assert!(
            matches!(exposed, Err(PendantKeyError::Exposed { mode: 0o644, .. })),
            "{exposed:?}"
        );
        write(&hex[..62], 0o600);
        let short = PendantKey::load(&path).map(|_| ());
        assert!(
            matches!(short, Err(PendantKeyError::Short { bytes: 31, .. })),
            "{short:?}"
        );
        assert!(
            short
                .err()
                .is_some_and(|e| e.to_string().contains("pendant.key"))
        );
        write("not a key at all, not hex", 0o600);
        assert!(matches!(
            PendantKey::load(&path),
            Err(PendantKeyError::NotHex { .. })
        ));
        write("", 0o600);
        assert!(matches!(
            PendantKey::load(&path),
            Err(PendantKeyError::Short { bytes: 0, .. })
        ));
        assert!(matches!(
            PendantKey::load(&dir.path().join("missing.key")),
            Err(PendantKeyError::Read { .. })
        ));
        assert!(PendantKey::from_bytes(&[1; 31]).is_err());
        // Two ephemeral keys differ.
        let (a, b) = (
            PendantKey::ephemeral().unwrap_or_else(|e| panic!("{e}")),
            PendantKey::ephemeral().unwrap_or_else(|e| panic!("{e}")),
        );
        assert_eq!(
            PendantDatagram::decode(&d.encode(&a), &b),
            Err(PendantError::Tag)
        );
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
        let k = key(3);
        let deadman = Deadman::pendant(
            ([127, 0, 0, 1], 0).into(),
            SourceFilter::Only([127, 0, 0, 1].into()),
            k.clone(),
            Duration::from_millis(100),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(deadman.state(), DeadmanState::NeverHeard);
        let address = deadman.local_address().unwrap_or_else(|| panic!("listens"));
        let pendant = PendantEmulator::start(address, Duration::from_millis(10), false, k)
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
        while deadman.counts().malformed == 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(2));
        }
        assert_eq!(deadman.counts().malformed, 1);
        assert!(!deadman.state().enabled());
        pendant.set_silent(false);
        assert_eq!(
            wait_for(&deadman, DeadmanState::enabled),
            DeadmanState::Pressed
        );
        // A pendant that restarted its count (no boot counter) reads released: no lower
        // sequence is accepted again while the receiver runs.
        pendant.restart_sequence(0);
        let restarted = wait_for(&deadman, |s| !s.enabled());
        assert!(
            matches!(restarted, DeadmanState::Silent { .. }),
            "{restarted}"
        );
        assert!(deadman.counts().replayed > 0);
        assert_eq!(Deadman::absent().state(), DeadmanState::Pressed);
    }

    #[test]
    fn the_sequence_file_refuses_replays_of_an_earlier_run() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let file = dir.path().join("pendant.key.sequence");
        let k = key(5);
        let config = PendantConfig {
            listen: ([127, 0, 0, 1], 0).into(),
            source: SourceFilter::Only([127, 0, 0, 1].into()),
            key: k.clone(),
            timeout: Duration::from_millis(100),
            sequence_file: Some(file.clone()),
        };
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
        let captured = PendantDatagram {
            pressed: true,
            sequence: 100,
        }
        .encode(&k);
        let send = |deadman: &Deadman, bytes: &[u8]| {
            let address = deadman.local_address().unwrap_or_else(|| panic!("listens"));
            let before = deadman.counts();
            socket
                .send_to(bytes, address)
                .unwrap_or_else(|e| panic!("{e}"));
            let deadline = Instant::now() + Duration::from_secs(5);
            while deadman.counts() == before && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(2));
            }
            deadman.counts()
        };
        let first = Deadman::listen(config.clone()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(send(&first, &captured).accepted, 1);
        drop(first);
        let deadline = Instant::now() + Duration::from_secs(5);
        while std::fs::read_to_string(&file).unwrap_or_default().trim() != "100"
            && Instant::now() < deadline
        {
            std::thread::sleep(Duration::from_millis(2));
        }
        assert_eq!(
            std::fs::read_to_string(&file).unwrap_or_default().trim(),
            "100"
        );
        // The next run: the capture of the last one is a replay; the pendant's next datagram
        // is not.
        let second = Deadman::listen(config.clone()).unwrap_or_else(|e| panic!("{e}"));
        let counts = send(&second, &captured);
        assert_eq!((counts.accepted, counts.replayed), (0, 1));
        assert!(!second.state().enabled());
        let next = PendantDatagram {
            pressed: true,
            sequence: 101,
        }
        .encode(&k);
        assert_eq!(send(&second, &next).accepted, 1);
        assert_eq!(second.state(), DeadmanState::Pressed);
        drop(second);
        // A damaged file stops the receiver from starting, naming the file.
        std::fs::write(&file, "garbage").unwrap_or_else(|e| panic!("{e}"));
        let damaged = Deadman::listen(config).map(|_| ());
        assert!(
            damaged
                .as_ref()
                .is_err_and(|e| e.to_string().contains("pendant.key.sequence")),
            "{damaged:?}"
        );
    }
}
