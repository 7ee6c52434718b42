//! The mocap glove stream: the Xsens MVN network streaming protocol over UDP ([`codec`]), hand
//! samples for the rig ([`hands`]), the receiver ([`GloveReceiver`]) and an emulator
//! ([`emulator`]) that streams real datagrams from the hand model.
//!
//! The receiver takes datagrams only from the MVN host it is told ([`SourceFilter`]: the rig
//! file's `[glove] source`); others are counted as spoofed and dropped. Sample order is kept per
//! sender, so no datagram from elsewhere can make the genuine samples look old.
//!
//! Facts and sources: the project's notes `allegro-and-mocap.md` §3.3 and the MVN streaming
//! specification (rev. N): big-endian, 24-byte header, type-02 items of 32 bytes, type-13 scale
//! information, the datagram counter's bit 7 on the last datagram of a sample.

pub mod align;
pub mod codec;
pub mod emulator;
pub mod hands;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use retarget::repr::HumanHandFrame;
use tokio::net::UdpSocket;
use tokio::sync::{broadcast, watch};
use tokio::task::JoinHandle;

use codec::{Datagram, Reassembler};
use hands::{HandExtractor, PositionUnits};

pub use crate::source::SourceFilter;

/// One glove sample: both hands, stamped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GloveSample {
    pub sample_counter: u32,
    /// ms since the start of the MVN recording (device time).
    pub time_code_ms: u32,
    /// When the sample's last datagram arrived.
    pub received: Instant,
    pub right: Option<HumanHandFrame>,
    pub left: Option<HumanHandFrame>,
}

/// What the receiver counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GloveStats {
    pub datagrams: u64,
    /// Datagrams that did not decode (garbage, truncated), rejected.
    pub rejected: u64,
    /// Datagrams of types not read here, skipped by their payload size.
    pub skipped: u64,
    pub scale_datagrams: u64,
    /// Complete pose samples.
    pub samples: u64,
    /// Samples whose counters never arrived complete (gaps between complete samples).
    pub lost: u64,
    /// Samples that decoded but could not give hands (missing segments, implausible units,
    /// non-finite positions or quaternions).
    pub bad_samples: u64,
    /// Datagrams from a sender the source filter refuses: dropped before decoding.
    pub spoofed: u64,
    /// The last sender refused by the source filter.
    pub last_spoofed_from: Option<SocketAddr>,
}

#[derive(Debug)]
struct Shared {
    stats: GloveStats,
    last_error: Option<String>,
    source: SourceFilter,
    /// When a refused sender was last logged (the log is rate-limited).
    warned: Option<Instant>,
}

/// Receives the MVN stream on a UDP port. Dropping it stops the task.
#[derive(Debug)]
pub struct GloveReceiver {
    local: SocketAddr,
    latest: watch::Receiver<Option<GloveSample>>,
    samples: broadcast::Sender<GloveSample>,
    shared: Arc<Mutex<Shared>>,
    task: JoinHandle<()>,
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

impl GloveReceiver {
    /// Binds `address` (port 9763 for a real MVN streamer; port 0 picks a free one) and takes
    /// datagrams only from the senders `source` accepts (the MVN host of the rig file).
    pub async fn bind(
        address: SocketAddr,
        units: PositionUnits,
        source: SourceFilter,
    ) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(address).await.map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("glove stream: cannot listen on UDP {address}: {e}"),
            )
        })?;
        let local = socket.local_addr()?;
        let (latest_tx, latest) = watch::channel(None);
        let (samples, _) = broadcast::channel(1024);
        let shared = Arc::new(Mutex::new(Shared {
            stats: GloveStats::default(),
            last_error: None,
            source,
            warned: None,
        }));
        let task = tokio::spawn(receive(
            socket,
            units,
            latest_tx,
            samples.clone(),
            shared.clone(),
        ));
        Ok(Self {
            local,
            latest,
            samples,
            shared,
            task,
        })
    }

    pub fn local_address(&self) -> SocketAddr {
        self.local
    }

    /// The senders taken.
    pub fn source(&self) -> SourceFilter {
        lock(&self.shared).source
    }

    /// Narrows (or changes) the senders taken from the next datagram on: an emulator started
    /// after the receiver, whose address is known only then.
    pub fn set_source(&self, source: SourceFilter) {
        lock(&self.shared).source = source;
    }

    /// The newest sample.
    pub fn latest(&self) -> Option<GloveSample> {
        *self.latest.borrow()
    }

    /// Every sample from now on (a slow subscriber loses the oldest and is told how many).
    pub fn subscribe(&self) -> broadcast::Receiver<GloveSample> {
        self.samples.subscribe()
    }

    /// Waits for the next sample.
    pub async fn changed(&mut self) -> Option<GloveSample> {
        self.latest.changed().await.ok()?;
        *self.latest.borrow()
    }

    pub fn stats(&self) -> GloveStats {
        lock(&self.shared).stats
    }

    /// The last reason a datagram or sample was refused.
    pub fn last_error(&self) -> Option<String> {
        lock(&self.shared).last_error.clone()
    }
}

impl Drop for GloveReceiver {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// The ordering state of one sender: its partial samples, its newest counter, its units and tip
/// points. Kept apart per sender so that nothing another sender sends (a far-ahead counter, a
/// scale datagram) changes what is accepted from the genuine stream.
#[derive(Debug)]
struct SourceState {
    reassembler: Reassembler,
    extractor: HandExtractor,
    last_counter: Option<u32>,
    seen: Instant,
}

/// Senders tracked at once (with [`SourceFilter::Any`]); the one heard least recently goes.
const MAX_SOURCES: usize = 8;

/// How often a refused sender is logged.
const WARN_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

async fn receive(
    socket: UdpSocket,
    units: PositionUnits,
    latest: watch::Sender<Option<GloveSample>>,
    samples: broadcast::Sender<GloveSample>,
    shared: Arc<Mutex<Shared>>,
) {
    let mut buffer = vec![0u8; 65536];
    let mut sources: HashMap<SocketAddr, SourceState> = HashMap::new();
    loop {
        let (n, sender) = match socket.recv_from(&mut buffer).await {
            Ok(got) => got,
            Err(e) => {
                lock(&shared).last_error = Some(format!("glove stream: {e}"));
                continue;
            }
        };
        let received = Instant::now();
        let mut s = lock(&shared);
        s.stats.datagrams += 1;
        if !s.source.accepts(sender) {
            s.stats.spoofed += 1;
            s.stats.last_spoofed_from = Some(sender);
            let message = format!(
                "glove stream: dropped a datagram from {sender}, not the MVN host {} ({} so far)",
                s.source, s.stats.spoofed
            );
            if s.warned
                .is_none_or(|at| received.duration_since(at) >= WARN_EVERY)
            {
                s.warned = Some(received);
                tracing::warn!("{message}");
            }
            s.last_error = Some(message);
            continue;
        }
        let (header, items) = match Datagram::decode(&buffer[..n]) {
            Err(e) => {
                s.stats.rejected += 1;
                s.last_error = Some(format!("glove stream from {sender}: {e}"));
                continue;
            }
            Ok(Datagram::Skipped { .. }) => {
                s.stats.skipped += 1;
                continue;
            }
            Ok(Datagram::Scale { header, info }) => {
                s.stats.scale_datagrams += 1;
                source_state(&mut sources, sender, units, received)
                    .extractor
                    .apply_scale_info(&info, header.props);
                continue;
            }
            Ok(Datagram::Pose { header, items }) => (header, items),
        };
        let state = source_state(&mut sources, sender, units, received);
        let Some(sample) = state.reassembler.push(header, items) else {
            continue;
        };
        let counter = sample.header.sample_counter;
        if let Some(last) = state.last_counter {
            let gap = counter.wrapping_sub(last);
            if gap == 0 || gap > u32::MAX / 2 {
                // A duplicate or a sample older than one already delivered.
                continue;
            }
            s.stats.lost += u64::from(gap - 1);
        }
        state.last_counter = Some(counter);
        s.stats.samples += 1;
        match state.extractor.extract(&sample) {
            Ok(hands) => {
                drop(s);
                let sample = GloveSample {
                    sample_counter: counter,
                    time_code_ms: sample.header.time_code_ms,
                    received,
                    right: hands.right,
                    left: hands.left,
                };
                latest.send_replace(Some(sample));
                let _ = samples.send(sample);
            }
            Err(e) => {
                s.stats.bad_samples += 1;
                s.last_error = Some(format!("glove stream from {sender}: {e}"));
            }
        }
    }
}

/// The state of `sender`, made on its first datagram (dropping the stalest sender when full).
fn source_state(
    sources: &mut HashMap<SocketAddr, SourceState>,
    sender: SocketAddr,
    units: PositionUnits,
    now: Instant,
) -> &mut SourceState {
    if !sources.contains_key(&sender)
        && sources.len() >= MAX_SOURCES
        && let Some(stalest) = sources
            .iter()
            .min_by_key(|(_, state)| state.seen)
            .map(|(address, _)| *address)
    {
        sources.remove(&stalest);
    }
    let state = sources.entry(sender).or_insert_with(|| SourceState {
        reassembler: Reassembler::default(),
        extractor: HandExtractor::new(units),
        last_counter: None,
        seen: now,
    });
    state.seen = now;
    state
}
