//! Frame-set assembly: frames from all cameras grouped by trigger pulse number, or, without a
//! trigger, by timestamp within a tolerance. Sets leave in order; a set still missing cameras
//! leaves as partial when it is older than the latency budget or when too many sets are pending
//! (memory stays bounded). Every frame is accounted for per camera: in a set, late (its set had
//! already left), or a duplicate; every camera absent from a set that left is counted missing.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// One camera frame; `payload` is the image (or whatever the source delivers).
#[derive(Debug, Clone)]
pub struct Frame<T> {
    pub camera: usize,
    /// The source's own frame counter.
    pub sequence: u64,
    /// The trigger pulse that exposed it, when the source knows.
    pub pulse: Option<u64>,
    /// The device's timestamp, when it has one.
    pub device_time: Option<Duration>,
    /// When the host received it.
    pub received: Instant,
    pub payload: T,
}

/// How frames are grouped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SyncMode {
    /// By trigger pulse number (hardware sync).
    Pulse,
    /// By time (device time when every frame has one, else receive time), within a tolerance.
    Timestamp { tolerance: Duration },
}

/// Frames of one instant, one slot per camera.
#[derive(Debug)]
pub struct FrameSet<T> {
    /// The pulse number, or the set's index in timestamp mode.
    pub key: u64,
    /// When its first frame arrived.
    pub first_received: Instant,
    pub frames: Vec<Option<Frame<T>>>,
}

impl<T> FrameSet<T> {
    pub fn is_partial(&self) -> bool {
        self.frames.iter().any(Option::is_none)
    }

    pub fn present(&self) -> usize {
        self.frames.iter().filter(|f| f.is_some()).count()
    }
}

/// Per-camera accounting.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CameraCounts {
    /// Frames delivered in a set.
    pub delivered: u64,
    /// Frames that came after their set had left, dropped.
    pub late: u64,
    /// A second frame for the same set, dropped.
    pub duplicate: u64,
    /// Sets that left without this camera.
    pub missing: u64,
}

/// Settings of the assembler.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncConfig {
    pub mode: SyncMode,
    /// A set missing cameras leaves this long after its first frame.
    pub latency: Duration,
    /// At most this many sets wait; the oldest leaves (partial) to make room.
    pub max_pending: usize,
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self {
            mode: SyncMode::Pulse,
            latency: Duration::from_millis(100),
            max_pending: 8,
        }
    }
}

#[derive(Debug)]
struct Pending<T> {
    set: FrameSet<T>,
    /// Reference time in timestamp mode, seconds.
    time: f64,
}

/// Groups frames into frame-sets.
#[derive(Debug)]
pub struct Assembler<T> {
    cameras: usize,
    config: SyncConfig,
    pending: BTreeMap<u64, Pending<T>>,
    /// Keys below this have left.
    released_below: u64,
    next_key: u64,
    counts: Vec<CameraCounts>,
    origin: Option<Instant>,
    /// In timestamp mode, the latest time of a set that has left.
    released_time: Option<f64>,
}

impl<T> Assembler<T> {
    pub fn new(cameras: usize, config: SyncConfig) -> Self {
        Self {
            cameras,
            config,
            pending: BTreeMap::new(),
            released_below: 0,
            next_key: 0,
            counts: vec![CameraCounts::default(); cameras],
            origin: None,
            released_time: None,
        }
    }

    pub fn counts(&self) -> &[CameraCounts] {
        &self.counts
    }

    /// Sets waiting for frames.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    fn time_of(&mut self, frame: &Frame<T>) -> f64 {
        match frame.device_time {
            Some(t) => t.as_secs_f64(),
            None => {
                let origin = *self.origin.get_or_insert(frame.received);
                frame
                    .received
                    .saturating_duration_since(origin)
                    .as_secs_f64()
            }
        }
    }

    /// Adds a frame; returns the sets that leave because of it, in order.
    pub fn push(&mut self, frame: Frame<T>) -> Vec<FrameSet<T>> {
        if frame.camera >= self.cameras {
            return Vec::new();
        }
        let camera = frame.camera;
        let key = match self.config.mode {
            SyncMode::Pulse => match frame.pulse {
                Some(p) => p,
                None => {
                    self.counts[camera].late += 1;
                    return Vec::new();
                }
            },
            SyncMode::Timestamp { tolerance } => {
                let t = self.time_of(&frame);
                // A frame of an instant whose set has left is late, not the start of a new set.
                if self
                    .released_time
                    .is_some_and(|r| t <= r + tolerance.as_secs_f64())
                {
                    self.counts[camera].late += 1;
                    return Vec::new();
                }
                let near = self
                    .pending
                    .iter()
                    .find(|(_, p)| (p.time - t).abs() <= tolerance.as_secs_f64())
                    .map(|(k, _)| *k);
                match near {
                    Some(k) => k,
                    None => {
                        let k = self.next_key;
                        self.next_key += 1;
                        self.pending.insert(
                            k,
                            Pending {
                                set: FrameSet {
                                    key: k,
                                    first_received: frame.received,
                                    frames: empty(self.cameras),
                                },
                                time: t,
                            },
                        );
                        k
                    }
                }
            }
        };
        if key < self.released_below {
            self.counts[camera].late += 1;
            return Vec::new();
        }
        let cameras = self.cameras;
        let received = frame.received;
        let entry = self.pending.entry(key).or_insert_with(|| Pending {
            set: FrameSet {
                key,
                first_received: received,
                frames: empty(cameras),
            },
            time: 0.0,
        });
        let slot = &mut entry.set.frames[camera];
        if slot.is_some() {
            self.counts[camera].duplicate += 1;
        } else {
            *slot = Some(frame);
        }
        let mut out = Vec::new();
        // In pulse mode a complete set also releases every older one: their frames, if any
        // still come, are late.
        if self.pending.get(&key).is_some_and(|p| !p.set.is_partial())
            && self.config.mode == SyncMode::Pulse
        {
            while let Some((&k, _)) = self.pending.iter().next() {
                if k > key {
                    break;
                }
                out.extend(self.release_first());
            }
        }
        while self.pending.len() > self.config.max_pending {
            out.extend(self.release_first());
        }
        // In timestamp mode, complete sets leave in order from the front.
        while self
            .pending
            .values()
            .next()
            .is_some_and(|p| !p.set.is_partial())
        {
            out.extend(self.release_first());
        }
        out
    }

    /// Opens the set of a pulse the trigger has sent, before any of its frames arrives, so that
    /// a pulse every camera missed still leaves as a set (with no frames) instead of vanishing:
    /// what else belongs to that instant (the glove's hand) is kept. Pulse mode only; a pulse
    /// whose set has already left is ignored.
    pub fn expect(&mut self, key: u64, at: Instant) -> Vec<FrameSet<T>> {
        if self.config.mode != SyncMode::Pulse || key < self.released_below {
            return Vec::new();
        }
        let cameras = self.cameras;
        self.pending.entry(key).or_insert_with(|| Pending {
            set: FrameSet {
                key,
                first_received: at,
                frames: empty(cameras),
            },
            time: 0.0,
        });
        let mut out = Vec::new();
        while self.pending.len() > self.config.max_pending {
            out.extend(self.release_first());
        }
        out
    }

    /// Releases sets whose first frame is older than the latency budget.
    pub fn tick(&mut self, now: Instant) -> Vec<FrameSet<T>> {
        let mut out = Vec::new();
        while self.pending.values().next().is_some_and(|p| {
            now.saturating_duration_since(p.set.first_received) >= self.config.latency
        }) {
            out.extend(self.release_first());
        }
        out
    }

    /// Releases everything still pending (end of capture).
    pub fn finish(&mut self) -> Vec<FrameSet<T>> {
        let mut out = Vec::new();
        while !self.pending.is_empty() {
            out.extend(self.release_first());
        }
        out
    }

    fn release_first(&mut self) -> Option<FrameSet<T>> {
        let (key, pending) = self.pending.pop_first()?;
        self.released_below = self.released_below.max(key + 1);
        if matches!(self.config.mode, SyncMode::Timestamp { .. }) {
            self.released_time = Some(
                self.released_time
                    .map_or(pending.time, |r| r.max(pending.time)),
            );
        }
        for (c, slot) in pending.set.frames.iter().enumerate() {
            if slot.is_some() {
                self.counts[c].delivered += 1;
            } else {
                self.counts[c].missing += 1;
            }
        }
        Some(pending.set)
    }
}

fn empty<T>(n: usize) -> Vec<Option<Frame<T>>> {
    (0..n).map(|_| None).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(camera: usize, pulse: u64, at: Instant) -> Frame<()> {
        Frame {
            camera,
            sequence: pulse,
            pulse: Some(pulse),
            device_time: None,
            received: at,
            payload: (),
        }
    }

    #[test]
    fn a_pulse_every_camera_missed_still_leaves_as_an_empty_set() {
        let t0 = Instant::now();
        let mut a = Assembler::new(2, SyncConfig::default());
        let mut sets = Vec::new();
        for pulse in 0..4u64 {
            let at = t0 + Duration::from_millis(33 * pulse);
            sets.extend(a.expect(pulse, at));
            if pulse == 1 {
                continue; // both cameras dropped pulse 1
            }
            for camera in 0..2 {
                sets.extend(a.push(frame(camera, pulse, at)));
            }
        }
        // Announcing a pulse whose set has left changes nothing.
        sets.extend(a.expect(0, t0));
        sets.extend(a.finish());
        assert_eq!(
            sets.iter().map(|s| s.key).collect::<Vec<_>>(),
            vec![0, 1, 2, 3]
        );
        assert_eq!(sets[1].present(), 0);
        assert!(
            sets.iter()
                .enumerate()
                .all(|(i, s)| (i == 1) == s.is_partial())
        );
        assert_eq!(a.counts()[0].missing, 1);
        // Without frames, an announced set leaves when the latency budget runs out.
        let mut b: Assembler<()> = Assembler::new(2, SyncConfig::default());
        assert!(b.expect(7, t0).is_empty());
        assert!(b.tick(t0 + Duration::from_millis(50)).is_empty());
        let late = b.tick(t0 + Duration::from_millis(100));
        assert_eq!(late.iter().map(|s| s.key).collect::<Vec<_>>(), vec![7]);
    }

    #[test]
    fn a_dropped_frame_makes_a_partial_set_and_every_frame_is_counted() {
        let t0 = Instant::now();
        let mut a = Assembler::new(3, SyncConfig::default());
        let mut sets = Vec::new();
        for pulse in 0..6u64 {
            for camera in 0..3 {
                if (camera, pulse) == (1, 2) {
                    continue; // camera 1 drops pulse 2
                }
                sets.extend(a.push(frame(camera, pulse, t0 + Duration::from_millis(33 * pulse))));
            }
        }
        // Camera 1's frame of pulse 2 turns up late.
        sets.extend(a.push(frame(1, 2, t0 + Duration::from_millis(300))));
        sets.extend(a.finish());
        assert_eq!(
            sets.iter().map(|s| s.key).collect::<Vec<_>>(),
            vec![0, 1, 2, 3, 4, 5]
        );
        assert!(sets[2].is_partial() && sets[2].present() == 2);
        assert!(
            sets.iter()
                .enumerate()
                .all(|(i, s)| i == 2 || !s.is_partial())
        );
        let c = a.counts();
        assert_eq!(
            c[1],
            CameraCounts {
                delivered: 5,
                late: 1,
                duplicate: 0,
                missing: 1
            }
        );
        assert_eq!(
            c[0],
            CameraCounts {
                delivered: 6,
                late: 0,
                duplicate: 0,
                missing: 0
            }
        );
    }

    #[test]
    fn a_silent_camera_never_grows_the_queue() {
        let t0 = Instant::now();
        let mut a = Assembler::new(
            2,
            SyncConfig {
                max_pending: 4,
                ..SyncConfig::default()
            },
        );
        let mut released = 0;
        for pulse in 0..100 {
            released += a.push(frame(0, pulse, t0)).len();
            assert!(a.pending() <= 4);
        }
        released += a.finish().len();
        assert_eq!(released, 100);
        assert_eq!(a.counts()[1].missing, 100);
    }

    #[test]
    fn old_partial_sets_leave_after_the_latency() {
        let t0 = Instant::now();
        let mut a = Assembler::new(2, SyncConfig::default());
        assert!(a.push(frame(0, 0, t0)).is_empty());
        assert!(a.tick(t0 + Duration::from_millis(50)).is_empty());
        let out = a.tick(t0 + Duration::from_millis(100));
        assert_eq!(out.len(), 1);
        assert!(out[0].is_partial());
    }

    #[test]
    fn timestamps_group_within_the_tolerance() {
        let t0 = Instant::now();
        let mut a = Assembler::new(
            3,
            SyncConfig {
                mode: SyncMode::Timestamp {
                    tolerance: Duration::from_millis(5),
                },
                ..SyncConfig::default()
            },
        );
        let mut sets = Vec::new();
        for k in 0..10u64 {
            for camera in 0..3usize {
                let jitter = [0i64, 2, -3][camera];
                let micros = (1000 + 33 * k as i64) * 1000 + jitter * 1000;
                let t = Duration::from_micros(micros.unsigned_abs());
                sets.extend(a.push(Frame {
                    camera,
                    sequence: k,
                    pulse: None,
                    device_time: Some(t),
                    received: t0,
                    payload: (),
                }));
            }
        }
        sets.extend(a.finish());
        assert_eq!(sets.len(), 10);
        assert!(sets.iter().all(|s| !s.is_partial()));
        for (k, s) in sets.iter().enumerate() {
            assert!(s.frames.iter().flatten().all(|f| f.sequence == k as u64));
        }
    }
}
