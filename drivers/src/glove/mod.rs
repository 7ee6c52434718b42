//! The mocap glove stream: the Xsens MVN network streaming protocol over UDP ([`codec`]), hand
//! samples for the rig ([`hands`]), the receiver ([`GloveReceiver`]) and an emulator
//! ([`emulator`]) that streams real datagrams from the hand model.
//!
//! Facts and sources: the project's notes `allegro-and-mocap.md` §3.3 and the MVN streaming
//! specification (rev. N): big-endian, 24-byte header, type-02 items of 32 bytes, type-13 scale
//! information, the datagram counter's bit 7 on the last datagram of a sample.

pub mod align;
pub mod codec;
pub mod emulator;
pub mod hands;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use retarget::repr::HumanHandFrame;
use tokio::net::UdpSocket;
use tokio::sync::{broadcast, watch};
use tokio::task::JoinHandle;

use codec::{Datagram, Reassembler};
use hands::{HandExtractor, PositionUnits};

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
    /// Samples that decoded but could not give hands (missing segments, implausible units).
    pub bad_samples: u64,
}

#[derive(Debug, Default)]
struct Shared {
    stats: GloveStats,
    last_error: Option<String>,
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
    /// Binds `address` (port 9763 for a real MVN streamer; port 0 picks a free one).
    pub async fn bind(address: SocketAddr, units: PositionUnits) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(address).await.map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("glove stream: cannot listen on UDP {address}: {e}"),
            )
        })?;
        let local = socket.local_addr()?;
        let (latest_tx, latest) = watch::channel(None);
        let (samples, _) = broadcast::channel(1024);
        let shared = Arc::new(Mutex::new(Shared::default()));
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

async fn receive(
    socket: UdpSocket,
    units: PositionUnits,
    latest: watch::Sender<Option<GloveSample>>,
    samples: broadcast::Sender<GloveSample>,
    shared: Arc<Mutex<Shared>>,
) {
    let mut buffer = vec![0u8; 65536];
    let mut reassembler = Reassembler::default();
    let mut extractor = HandExtractor::new(units);
    let mut last_counter: Option<u32> = None;
    loop {
        let n = match socket.recv_from(&mut buffer).await {
            Ok((n, _)) => n,
            Err(e) => {
                lock(&shared).last_error = Some(format!("glove stream: {e}"));
                continue;
            }
        };
        let received = Instant::now();
        let datagram = Datagram::decode(&buffer[..n]);
        let mut s = lock(&shared);
        s.stats.datagrams += 1;
        let (header, items) = match datagram {
            Err(e) => {
                s.stats.rejected += 1;
                s.last_error = Some(e.to_string());
                continue;
            }
            Ok(Datagram::Skipped { .. }) => {
                s.stats.skipped += 1;
                continue;
            }
            Ok(Datagram::Scale { header, info }) => {
                s.stats.scale_datagrams += 1;
                extractor.apply_scale_info(&info, header.props);
                continue;
            }
            Ok(Datagram::Pose { header, items }) => (header, items),
        };
        let Some(sample) = reassembler.push(header, items) else {
            continue;
        };
        let counter = sample.header.sample_counter;
        if let Some(last) = last_counter {
            let gap = counter.wrapping_sub(last);
            if gap == 0 || gap > u32::MAX / 2 {
                // A duplicate or a sample older than one already delivered.
                continue;
            }
            s.stats.lost += u64::from(gap - 1);
        }
        last_counter = Some(counter);
        s.stats.samples += 1;
        match extractor.extract(&sample) {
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
                s.last_error = Some(e.to_string());
            }
        }
    }
}
