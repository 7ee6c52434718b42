//! Episodes on disk, written so that a crash loses at most the last fraction of a second.
//!
//! An episode is a directory:
//!
//! | file | what |
//! |---|---|
//! | `episode.json` | [`EpisodeMeta`]: task, cameras, rate, status, outcome; rewritten atomically |
//! | `log.mcap` | the MCAP log (JSON messages, zstd chunks): frame-sets with each camera's video frame index and detections, object poses, glove samples, the hand at each frame-set, and on the simulated rig the true object poses |
//! | `camNN.avi` | one Motion-JPEG video per camera (OpenCV `VideoWriter`) |
//!
//! While recording, `episode.json` says `recording`. The MCAP chunk is closed and flushed to the
//! operating system every [`FLUSH_EVERY`] and synced to the disk every second; each camera
//! worker writes its video frame before its detection reaches the log, and OpenCV's own MJPEG
//! writer hands every frame to the operating system as it goes. A recorder killed mid-episode
//! therefore leaves a log whose last chunk may be cut and videos without an index:
//! [`recover`] reads every intact message, rewrites a complete log, re-muxes each video from
//! what decodes, and marks the episode `recovered`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::videoio::{CAP_FFMPEG, CAP_OPENCV_MJPEG, VideoCapture, VideoWriter};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The metadata file.
pub const META: &str = "episode.json";
/// The log.
pub const LOG: &str = "log.mcap";
/// How often the log's chunk is closed and handed to the operating system.
pub const FLUSH_EVERY: Duration = Duration::from_millis(200);
const SYNC_EVERY: Duration = Duration::from_secs(1);

/// What failed, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {detail}")]
    Log { path: PathBuf, detail: String },
    #[error("{path}: {detail}")]
    Video { path: PathBuf, detail: String },
    #[error(
        "{path}: only {free_mb} MB free on its disk (the recorder keeps {min_mb} MB): recording stopped, what was written is kept"
    )]
    DiskFull {
        path: PathBuf,
        free_mb: u64,
        min_mb: u64,
    },
    #[error("{path}: {detail}")]
    Meta { path: PathBuf, detail: String },
    #[error("{path}: another recorder is writing this episode")]
    Busy { path: PathBuf },
}

/// An exclusive advisory lock on an episode's log while a recorder writes it, so that a second
/// `rig record` does not "recover" an episode that is still being recorded.
fn lock_log(path: &Path) -> Result<nix::fcntl::Flock<File>, EpisodeError> {
    let file = File::open(path).map_err(io_error(path))?;
    nix::fcntl::Flock::lock(file, nix::fcntl::FlockArg::LockExclusiveNonblock).map_err(
        |(_, errno)| match errno {
            nix::errno::Errno::EWOULDBLOCK => EpisodeError::Busy {
                path: path.to_owned(),
            },
            e => EpisodeError::Io {
                path: path.to_owned(),
                source: std::io::Error::from(e),
            },
        },
    )
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> EpisodeError + '_ {
    move |source| EpisodeError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Human demo (O, H), robot teleop (O, R), or the replay of a trajectory R on the robot (the
/// actions sent and the measured robot, no cameras).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeKind {
    Mocap,
    Teleop,
    Replay,
}

impl EpisodeKind {
    /// The `rig record` / `rig replay` command that writes (and recovers) this kind.
    pub fn command(self) -> &'static str {
        match self {
            EpisodeKind::Mocap => "rig record mocap",
            EpisodeKind::Teleop => "rig record teleop",
            EpisodeKind::Replay => "rig replay --record",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeStatus {
    /// Being written, or the recorder died while writing it.
    Recording,
    /// Finished by the operator or at its planned length.
    Complete,
    /// Stopped by an error (disk full, a device lost); what was written is intact.
    Stopped,
    /// Rebuilt after a crash from what had reached the disk.
    Recovered,
}

/// The operator's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    Failure,
}

/// `episode.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    pub name: String,
    pub kind: EpisodeKind,
    pub task: String,
    /// The tracked objects; the first is the task's object (O).
    pub objects: Vec<String>,
    pub cameras: Vec<String>,
    pub fps: f64,
    pub width: u32,
    pub height: u32,
    /// Unix time of the first frame-set, ms.
    pub started_unix_ms: u64,
    pub status: EpisodeStatus,
    pub outcome: Option<Outcome>,
    /// Frame-sets in the log.
    pub frame_sets: u64,
    /// From the first to the last frame-set, s.
    pub duration_s: f64,
    /// Recorded on the simulated rig (the log has the true object poses).
    pub simulated: bool,
    /// Why it stopped early, how it was recovered.
    #[serde(default)]
    pub notes: Vec<String>,
}

impl EpisodeMeta {
    pub fn load(dir: &Path) -> Result<Self, EpisodeError> {
        let path = dir.join(META);
        let text = std::fs::read_to_string(&path).map_err(io_error(&path))?;
        serde_json::from_str(&text).map_err(|e| EpisodeError::Meta {
            path,
            detail: e.to_string(),
        })
    }

    /// Writes `episode.json` through a temporary file and a rename, so a crash leaves the old or
    /// the new version, never half of one.
    pub fn store(&self, dir: &Path) -> Result<(), EpisodeError> {
        let path = dir.join(META);
        let temporary = dir.join(format!("{META}.tmp"));
        let text = serde_json::to_string_pretty(self).map_err(|e| EpisodeError::Meta {
            path: path.clone(),
            detail: e.to_string(),
        })?;
        let mut file = File::create(&temporary).map_err(io_error(&temporary))?;
        file.write_all(text.as_bytes())
            .and_then(|()| file.sync_all())
            .map_err(io_error(&temporary))?;
        std::fs::rename(&temporary, &path).map_err(io_error(&path))
    }
}

/// A pose: position (m) and quaternion (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PoseRecord {
    pub position: [f64; 3],
    pub quaternion: [f64; 4],
}

impl PoseRecord {
    pub fn from_isometry(pose: &nalgebra::Isometry3<f64>) -> Self {
        let t = pose.translation.vector;
        let q = pose.rotation;
        Self {
            position: [t.x, t.y, t.z],
            quaternion: [q.i, q.j, q.k, q.w],
        }
    }

    pub fn isometry(&self) -> nalgebra::Isometry3<f64> {
        let [x, y, z, w] = self.quaternion;
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::from(nalgebra::Vector3::from(self.position)),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
        )
    }
}

/// One detected marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MarkerRecord {
    pub id: u32,
    pub corners: [[f32; 2]; 4],
}

impl From<&calibration::markers::Marker> for MarkerRecord {
    fn from(m: &calibration::markers::Marker) -> Self {
        Self {
            id: m.id,
            corners: m.corners.map(|p| [p.x as f32, p.y as f32]),
        }
    }
}

/// One camera's frame in a frame-set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraFrameRecord {
    /// Its index in the camera's video.
    pub video_frame: u64,
    /// When the host had it, s on the episode's timeline (a stepped simulated capture's frames
    /// arrive at their pulse).
    pub received_s: f64,
    pub markers: Vec<MarkerRecord>,
}

/// `/rig/frameset`: the frame-index ↔ timestamp table and the detections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FrameSetRecord {
    pub index: u64,
    pub pulse: u64,
    /// s on the episode's timeline (pulse time).
    pub t: f64,
    /// Per camera, in the order of [`EpisodeMeta::cameras`]; `None` where the camera's frame is
    /// missing from the set.
    pub frames: Vec<Option<CameraFrameRecord>>,
}

/// One object in `/rig/objects`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ObjectPoseRecord {
    pub name: String,
    /// `None` when the tracker lost it.
    pub pose: Option<PoseRecord>,
    pub cameras: usize,
    pub rms_px: Option<f64>,
    pub lost_reason: Option<String>,
}

/// `/rig/objects`: the tracker's poses at a frame-set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ObjectsRecord {
    pub index: u64,
    pub t: f64,
    pub objects: Vec<ObjectPoseRecord>,
}

/// `/rig/glove`: a glove sample as it arrived (H vectors, 81 channels, see `retarget::repr`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GloveRecord {
    pub counter: u32,
    pub time_code_ms: u32,
    pub t: f64,
    pub right: Option<Vec<f32>>,
    pub left: Option<Vec<f32>>,
}

/// `/rig/hand`: the right hand at a frame-set's time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HandRecord {
    pub index: u64,
    pub t: f64,
    /// H (81 channels), `None` when no glove sample was young enough.
    pub right: Option<Vec<f32>>,
    /// Age of the newest sample used, s.
    pub age_s: Option<f64>,
    pub interpolated: bool,
}

/// `/rig/truth`: the simulated rig's true object poses at a frame-set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TruthRecord {
    pub index: u64,
    pub t: f64,
    pub objects: Vec<PoseRecord>,
}

/// `/rig/action` (teleop): an action actually sent, R's 25 channels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ActionRecord {
    pub t: f64,
    /// The servo target as the flange pose in the arm's base frame (R's wrist).
    pub wrist: PoseRecord,
    /// The Allegro joint targets in force (rad, CAN order).
    pub hand: Vec<f64>,
    /// The workspace limits moved the target.
    pub clamped: bool,
}

/// `/rig/arm` (teleop): the arm's measured state, one per report packet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ArmStateRecord {
    pub t: f64,
    pub joints: [f64; 6],
    pub tcp: PoseRecord,
}

/// `/rig/allegro` (teleop): the hand's measured joints, sampled by the teleop loop (up to its
/// rate) whenever the PD loop has a new state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HandStateRecord {
    pub t: f64,
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
}

/// `/rig/event` (teleop): a watchdog, the deadman, the e-stop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EventRecord {
    pub t: f64,
    pub text: String,
}

/// The log's topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Topic {
    FrameSet,
    Objects,
    Glove,
    Hand,
    Truth,
    Action,
    ArmState,
    HandState,
    Event,
}

impl Topic {
    pub const ALL: [Topic; 9] = [
        Topic::FrameSet,
        Topic::Objects,
        Topic::Glove,
        Topic::Hand,
        Topic::Truth,
        Topic::Action,
        Topic::ArmState,
        Topic::HandState,
        Topic::Event,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Topic::FrameSet => "/rig/frameset",
            Topic::Objects => "/rig/objects",
            Topic::Glove => "/rig/glove",
            Topic::Hand => "/rig/hand",
            Topic::Truth => "/rig/truth",
            Topic::Action => "/rig/action",
            Topic::ArmState => "/rig/arm",
            Topic::HandState => "/rig/allegro",
            Topic::Event => "/rig/event",
        }
    }

    /// The JSON Schema of the topic's messages (its record type's), as the log declares it
    /// for viewers such as Foxglove.
    pub fn schema(self) -> serde_json::Value {
        let schema = match self {
            Topic::FrameSet => schemars::schema_for!(FrameSetRecord),
            Topic::Objects => schemars::schema_for!(ObjectsRecord),
            Topic::Glove => schemars::schema_for!(GloveRecord),
            Topic::Hand => schemars::schema_for!(HandRecord),
            Topic::Truth => schemars::schema_for!(TruthRecord),
            Topic::Action => schemars::schema_for!(ActionRecord),
            Topic::ArmState => schemars::schema_for!(ArmStateRecord),
            Topic::HandState => schemars::schema_for!(HandStateRecord),
            Topic::Event => schemars::schema_for!(EventRecord),
        };
        schema.to_value()
    }

    fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// The path of a camera's video in an episode.
pub fn video_path(dir: &Path, camera: &str) -> PathBuf {
    dir.join(format!("{camera}.avi"))
}

/// Free space on the disk holding `path`, bytes.
pub fn free_bytes(path: &Path) -> Result<u64, EpisodeError> {
    let stat = nix::sys::statvfs::statvfs(path).map_err(|e| EpisodeError::Io {
        path: path.to_owned(),
        source: std::io::Error::from(e),
    })?;
    Ok(stat.blocks_available() as u64 * stat.fragment_size() as u64)
}

type Log = mcap::Writer<BufWriter<File>>;

/// A new log with zstd chunks and a JSON channel per topic.
fn open_log(
    file: File,
    path: &Path,
    library: &str,
) -> Result<(Log, BTreeMap<Topic, u16>), EpisodeError> {
    let mut log = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .library(library)
        .create(BufWriter::new(file))
        .map_err(log_error(path))?;
    let mut channels = BTreeMap::new();
    for topic in Topic::ALL {
        let schema = log
            .add_schema(
                &format!("rig.{topic:?}"),
                "jsonschema",
                topic.schema().to_string().as_bytes(),
            )
            .map_err(log_error(path))?;
        let id = log
            .add_channel(schema, topic.name(), "json", &BTreeMap::new())
            .map_err(log_error(path))?;
        channels.insert(topic, id);
    }
    Ok((log, channels))
}

/// Writes an episode's log and metadata (the videos are written by the camera workers through
/// [`VideoRecorder`]).
pub struct EpisodeWriter {
    dir: PathBuf,
    meta: EpisodeMeta,
    log: Log,
    file: File,
    channels: BTreeMap<Topic, u16>,
    sequence: u32,
    started: Instant,
    last_flush: Instant,
    last_sync: Instant,
    min_free_bytes: u64,
    last_t: f64,
    /// Offline: the episode's own timeline closes the chunks (see [`EpisodeWriter::create_offline`]).
    offline: Option<OfflineClock>,
    _lock: nix::fcntl::Flock<File>,
}

/// Where an offline recording's chunks were last closed and synced, s on its timeline.
#[derive(Debug, Clone, Copy)]
struct OfflineClock {
    flushed_at: f64,
    synced_at: f64,
}

impl std::fmt::Debug for EpisodeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter")
            .field("dir", &self.dir)
            .field("frame_sets", &self.meta.frame_sets)
            .finish_non_exhaustive()
    }
}

fn log_error(path: &Path) -> impl FnOnce(mcap::McapError) -> EpisodeError + '_ {
    move |e| EpisodeError::Log {
        path: path.to_owned(),
        detail: e.to_string(),
    }
}

impl EpisodeWriter {
    /// Creates `root/meta.name/`, its metadata (status `recording`) and its log. Refuses an
    /// existing episode directory, and a disk with less than `min_free_bytes` free.
    pub fn create(
        root: &Path,
        mut meta: EpisodeMeta,
        min_free_bytes: u64,
    ) -> Result<Self, EpisodeError> {
        meta.started_unix_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_millis() as u64)
            .unwrap_or(0);
        Self::open(root, meta, min_free_bytes, None)
    }

    /// As [`EpisodeWriter::create`], for an episode computed rather than captured (a scripted
    /// demonstration in the physics world): nothing of the wall clock goes into it. Its start is
    /// `meta.started_unix_ms` as given, and its chunks are closed every [`FLUSH_EVERY`] and synced
    /// every second of the episode's own timeline. The same inputs give the same bytes.
    pub fn create_offline(
        root: &Path,
        meta: EpisodeMeta,
        min_free_bytes: u64,
    ) -> Result<Self, EpisodeError> {
        let clock = OfflineClock {
            flushed_at: 0.0,
            synced_at: 0.0,
        };
        Self::open(root, meta, min_free_bytes, Some(clock))
    }

    fn open(
        root: &Path,
        mut meta: EpisodeMeta,
        min_free_bytes: u64,
        offline: Option<OfflineClock>,
    ) -> Result<Self, EpisodeError> {
        let dir = root.join(&meta.name);
        if dir.exists() {
            return Err(EpisodeError::Io {
                path: dir,
                source: std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "an episode of this name exists already",
                ),
            });
        }
        std::fs::create_dir_all(&dir).map_err(io_error(&dir))?;
        let free = free_bytes(&dir)?;
        if free < min_free_bytes {
            let _ = std::fs::remove_dir(&dir);
            return Err(EpisodeError::DiskFull {
                path: dir,
                free_mb: free / 1_000_000,
                min_mb: min_free_bytes / 1_000_000,
            });
        }
        meta.status = EpisodeStatus::Recording;
        meta.store(&dir)?;
        let path = dir.join(LOG);
        let file = File::create(&path).map_err(io_error(&path))?;
        let sync_handle = file.try_clone().map_err(io_error(&path))?;
        let lock = lock_log(&path)?;
        let (log, channels) = open_log(file, &path, concat!("rig ", env!("CARGO_PKG_VERSION")))?;
        let now = Instant::now();
        let writer = Self {
            dir,
            meta,
            log,
            file: sync_handle,
            channels,
            sequence: 0,
            started: now,
            last_flush: now,
            last_sync: now,
            min_free_bytes,
            last_t: 0.0,
            offline,
            _lock: lock,
        };
        Ok(writer)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn meta(&self) -> &EpisodeMeta {
        &self.meta
    }

    fn log_path(&self) -> PathBuf {
        self.dir.join(LOG)
    }

    fn check_space(&self) -> Result<(), EpisodeError> {
        let free = free_bytes(&self.dir)?;
        if free < self.min_free_bytes {
            return Err(EpisodeError::DiskFull {
                path: self.dir.clone(),
                free_mb: free / 1_000_000,
                min_mb: self.min_free_bytes / 1_000_000,
            });
        }
        Ok(())
    }

    /// Appends a message at `t` seconds on the episode's timeline.
    pub fn write(
        &mut self,
        topic: Topic,
        t: f64,
        message: &impl Serialize,
    ) -> Result<(), EpisodeError> {
        let data = serde_json::to_vec(message).map_err(|e| EpisodeError::Log {
            path: self.log_path(),
            detail: e.to_string(),
        })?;
        let time = self.meta.started_unix_ms * 1_000_000 + (t.max(0.0) * 1e9) as u64;
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[&topic],
            sequence: self.sequence,
            log_time: time,
            publish_time: time,
        };
        let path = self.log_path();
        self.log
            .write_to_known_channel(&header, &data)
            .map_err(log_error(&path))?;
        if topic == Topic::FrameSet {
            self.meta.frame_sets += 1;
            self.last_t = t;
        } else if topic == Topic::Action && self.meta.kind == EpisodeKind::Replay {
            // A replay has no frame-sets: its span is the actions'.
            self.last_t = t;
        }
        Ok(())
    }

    /// Closes the chunk and hands it to the operating system when [`FLUSH_EVERY`] has passed,
    /// syncs to the disk every second and checks the free space then. An offline episode's
    /// chunks follow its own timeline instead.
    pub fn maybe_flush(&mut self) -> Result<(), EpisodeError> {
        if let Some(clock) = self.offline {
            let t = self.last_t;
            if t - clock.flushed_at < FLUSH_EVERY.as_secs_f64() {
                return Ok(());
            }
            let path = self.log_path();
            self.log.flush().map_err(log_error(&path))?;
            let synced_at = if t - clock.synced_at >= SYNC_EVERY.as_secs_f64() {
                self.sync()?;
                t
            } else {
                clock.synced_at
            };
            self.offline = Some(OfflineClock {
                flushed_at: t,
                synced_at,
            });
            return Ok(());
        }
        let now = Instant::now();
        if now.duration_since(self.last_flush) < FLUSH_EVERY {
            return Ok(());
        }
        self.last_flush = now;
        let path = self.log_path();
        self.log.flush().map_err(log_error(&path))?;
        if now.duration_since(self.last_sync) >= SYNC_EVERY {
            self.sync()?;
        }
        Ok(())
    }

    /// Flushes and syncs the log to the disk now, then checks the disk's free space.
    pub fn sync(&mut self) -> Result<(), EpisodeError> {
        self.last_sync = Instant::now();
        let path = self.log_path();
        self.log.flush().map_err(log_error(&path))?;
        self.file.sync_data().map_err(io_error(&path))?;
        self.check_space()
    }

    /// A crash, for tests: the log is abandoned as it is on disk (its buffers and summary never
    /// written), and the lock released as the dying process would.
    #[cfg(test)]
    fn crash(self) {
        let Self { log, _lock, .. } = self;
        std::mem::forget(log);
        drop(_lock);
    }

    /// How long it has been recording (wall clock).
    pub fn elapsed(&self) -> Duration {
        self.started.elapsed()
    }

    /// Finishes the log (summary, index) and the metadata with `status`.
    pub fn finish(
        mut self,
        status: EpisodeStatus,
        outcome: Option<Outcome>,
        notes: Vec<String>,
    ) -> Result<EpisodeMeta, EpisodeError> {
        let path = self.log_path();
        self.meta.status = status;
        self.meta.outcome = outcome;
        self.meta.notes.extend(notes);
        self.meta.duration_s = self.last_t;
        let fields = BTreeMap::from([
            ("task".to_owned(), self.meta.task.clone()),
            (
                "status".to_owned(),
                serde_json::to_string(&status).unwrap_or_default(),
            ),
        ]);
        self.log
            .write_metadata(&mcap::records::Metadata {
                name: "episode".into(),
                metadata: fields,
            })
            .map_err(log_error(&path))?;
        self.log.finish().map_err(log_error(&path))?;
        self.log.into_inner().flush().map_err(io_error(&path))?;
        self.file.sync_all().map_err(io_error(&path))?;
        self.meta.store(&self.dir)?;
        Ok(self.meta)
    }
}

/// One camera's video, written by its worker.
pub struct VideoRecorder {
    path: PathBuf,
    writer: VideoWriter,
    size: Size,
    frames: u64,
}

impl std::fmt::Debug for VideoRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoRecorder")
            .field("path", &self.path)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

fn video_error(path: &Path) -> impl FnOnce(opencv::Error) -> EpisodeError + '_ {
    move |e| EpisodeError::Video {
        path: path.to_owned(),
        detail: e.message,
    }
}

impl VideoRecorder {
    /// A Motion-JPEG AVI through OpenCV's own writer (no codec library needed; every frame
    /// reaches the operating system as it is written).
    pub fn create(path: &Path, fps: f64, width: u32, height: u32) -> Result<Self, EpisodeError> {
        let size = Size::new(width as i32, height as i32);
        let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G').map_err(video_error(path))?;
        let writer = VideoWriter::new_with_backend(
            path.to_string_lossy().as_ref(),
            CAP_OPENCV_MJPEG,
            fourcc,
            fps,
            size,
            true,
        )
        .map_err(video_error(path))?;
        if !writer.is_opened().map_err(video_error(path))? {
            return Err(EpisodeError::Video {
                path: path.to_owned(),
                detail: "OpenCV could not open it for writing (does the directory exist, is it writable?)".into(),
            });
        }
        Ok(Self {
            path: path.to_owned(),
            writer,
            size,
            frames: 0,
        })
    }

    /// Writes a frame (grey or BGR, of the video's size); returns its index.
    pub fn write(&mut self, image: &Mat) -> Result<u64, EpisodeError> {
        let path = self.path.clone();
        if image.size().map_err(video_error(&path))? != self.size {
            return Err(EpisodeError::Video {
                path,
                detail: format!(
                    "a frame of {:?} in a video of {:?}",
                    image.size().ok(),
                    self.size
                ),
            });
        }
        let colour;
        let frame = if image.channels() == 1 {
            let mut bgr = Mat::default();
            opencv::imgproc::cvt_color_def(image, &mut bgr, opencv::imgproc::COLOR_GRAY2BGR)
                .map_err(video_error(&path))?;
            colour = bgr;
            &colour
        } else {
            image
        };
        self.writer.write(frame).map_err(video_error(&path))?;
        self.frames += 1;
        Ok(self.frames - 1)
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Writes the index and closes the file.
    pub fn finish(mut self) -> Result<u64, EpisodeError> {
        let path = self.path.clone();
        self.writer.release().map_err(video_error(&path))?;
        Ok(self.frames)
    }
}

/// Reads a video's frames (also one cut short by a crash, through FFmpeg).
pub fn read_video(path: &Path) -> Result<Vec<Mat>, EpisodeError> {
    let mut frames = Vec::new();
    for_each_frame(path, |frame| {
        frames.push(frame.clone());
        Ok(())
    })?;
    Ok(frames)
}

/// Decodes a video (also one cut short by a crash, through FFmpeg) and hands each frame to `f`
/// in order, stopping at the first frame that does not decode or at `f`'s first error.
pub fn for_each_frame(
    path: &Path,
    mut f: impl FnMut(&Mat) -> Result<(), EpisodeError>,
) -> Result<(), EpisodeError> {
    let mut capture = VideoCapture::from_file(path.to_string_lossy().as_ref(), CAP_FFMPEG)
        .map_err(video_error(path))?;
    if !capture.is_opened().map_err(video_error(path))? {
        return Err(EpisodeError::Video {
            path: path.to_owned(),
            detail: "OpenCV (FFmpeg) could not open it".into(),
        });
    }
    let mut frame = Mat::default();
    while capture.read(&mut frame).map_err(video_error(path))? && !frame.empty() {
        f(&frame)?;
    }
    Ok(())
}

/// An episode read back.
#[derive(Debug, Clone)]
pub struct Episode {
    pub dir: PathBuf,
    pub meta: EpisodeMeta,
    pub frame_sets: Vec<FrameSetRecord>,
    pub objects: Vec<ObjectsRecord>,
    pub glove: Vec<GloveRecord>,
    pub hands: Vec<HandRecord>,
    pub truth: Vec<TruthRecord>,
    /// Teleop episodes: the actions sent, the measured arm and hand, the events.
    pub actions: Vec<ActionRecord>,
    pub arm_states: Vec<ArmStateRecord>,
    pub hand_states: Vec<HandStateRecord>,
    pub events: Vec<EventRecord>,
}

/// What a log held.
#[derive(Debug, Default)]
struct LogContents {
    messages: Vec<(Topic, u64, Vec<u8>)>,
    /// The reason reading stopped before the end (a crash's cut).
    cut: Option<String>,
}

fn read_log(path: &Path) -> Result<LogContents, EpisodeError> {
    let bytes = std::fs::read(path).map_err(io_error(path))?;
    let mut out = LogContents::default();
    let stream =
        mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
            .map_err(log_error(path))?;
    for message in stream {
        match message {
            Ok(m) => {
                if let Some(topic) = Topic::from_name(&m.channel.topic) {
                    out.messages.push((topic, m.log_time, m.data.into_owned()));
                }
            }
            Err(e) => {
                out.cut = Some(e.to_string());
                break;
            }
        }
    }
    Ok(out)
}

impl Episode {
    /// Reads an episode directory (complete or recovered).
    pub fn load(dir: &Path) -> Result<Self, EpisodeError> {
        let meta = EpisodeMeta::load(dir)?;
        let path = dir.join(LOG);
        let contents = read_log(&path)?;
        let mut episode = Self {
            dir: dir.to_owned(),
            meta,
            frame_sets: Vec::new(),
            objects: Vec::new(),
            glove: Vec::new(),
            hands: Vec::new(),
            truth: Vec::new(),
            actions: Vec::new(),
            arm_states: Vec::new(),
            hand_states: Vec::new(),
            events: Vec::new(),
        };
        for (topic, _, data) in contents.messages {
            let bad = |e: serde_json::Error| EpisodeError::Log {
                path: path.clone(),
                detail: format!("a {} message: {e}", topic.name()),
            };
            match topic {
                Topic::FrameSet => episode
                    .frame_sets
                    .push(serde_json::from_slice(&data).map_err(bad)?),
                Topic::Objects => episode
                    .objects
                    .push(serde_json::from_slice(&data).map_err(bad)?),
                Topic::Glove => episode
                    .glove
                    .push(serde_json::from_slice(&data).map_err(bad)?),
                Topic::Hand => episode
                    .hands
                    .push(serde_json::from_slice(&data).map_err(bad)?),
                Topic::Truth => episode
                    .truth
                    .push(serde_json::from_slice(&data).map_err(bad)?),
                Topic::Action => episode
                    .actions
                    .push(serde_json::from_slice(&data).map_err(bad)?),
                Topic::ArmState => episode
                    .arm_states
                    .push(serde_json::from_slice(&data).map_err(bad)?),
                Topic::HandState => episode
                    .hand_states
                    .push(serde_json::from_slice(&data).map_err(bad)?),
                Topic::Event => episode
                    .events
                    .push(serde_json::from_slice(&data).map_err(bad)?),
            }
        }
        Ok(episode)
    }
}

/// Episodes under `root` (directories with an `episode.json`), by name.
pub fn scan(root: &Path) -> Result<Vec<(PathBuf, EpisodeMeta)>, EpisodeError> {
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(root) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(io_error(root)(e)),
    };
    for entry in entries {
        let dir = entry.map_err(io_error(root))?.path();
        if dir.join(META).is_file() {
            let meta = EpisodeMeta::load(&dir)?;
            out.push((dir, meta));
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

/// What [`recover`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovery {
    pub dir: PathBuf,
    pub frame_sets: u64,
    pub duration_s: f64,
    /// Where the log was cut, if it was.
    pub cut: Option<String>,
    /// Per camera: frames decoded from its video, and frames the log refers to that were lost.
    pub video_frames: Vec<(String, u64, u64)>,
}

/// Rebuilds an episode left `recording` by a crash: a complete log from every intact message
/// (a frame-set whose camera frames did not reach a video loses those cameras), each video
/// re-muxed from what decodes, status `recovered`.
pub fn recover(dir: &Path) -> Result<Recovery, EpisodeError> {
    let mut meta = EpisodeMeta::load(dir)?;
    let path = dir.join(LOG);
    let _lock = lock_log(&path)?;
    let contents = read_log(&path)?;
    // Videos first: the log must only refer to frames that exist.
    let mut decoded = Vec::new();
    for camera in &meta.cameras {
        let video = video_path(dir, camera);
        let temporary = dir.join(format!("{camera}.recovered.avi"));
        let mut writer = VideoRecorder::create(&temporary, meta.fps, meta.width, meta.height)?;
        if video.exists() {
            // Frame by frame: a long episode's video does not fit in memory decoded.
            let _ = for_each_frame(&video, |frame| writer.write(frame).map(|_| ()));
        }
        decoded.push(writer.frames());
        writer.finish()?;
        std::fs::rename(&temporary, &video).map_err(io_error(&video))?;
    }
    let mut lost_refs = vec![0u64; meta.cameras.len()];
    let temporary = dir.join(format!("{LOG}.recovered"));
    let file = File::create(&temporary).map_err(io_error(&temporary))?;
    let (mut log, channels) = open_log(
        file,
        &temporary,
        concat!("rig ", env!("CARGO_PKG_VERSION"), " (recovered)"),
    )?;
    let (mut frame_sets, mut last_t) = (0u64, 0.0f64);
    for (sequence, (topic, time, data)) in contents.messages.iter().enumerate() {
        let mut data = data.clone();
        if *topic == Topic::FrameSet {
            let mut set: FrameSetRecord =
                serde_json::from_slice(&data).map_err(|e| EpisodeError::Log {
                    path: path.clone(),
                    detail: e.to_string(),
                })?;
            for (c, frame) in set.frames.iter_mut().enumerate() {
                if frame
                    .as_ref()
                    .is_some_and(|f| f.video_frame >= decoded.get(c).copied().unwrap_or(0))
                {
                    *frame = None;
                    lost_refs[c] += 1;
                }
            }
            frame_sets += 1;
            last_t = set.t;
            data = serde_json::to_vec(&set).map_err(|e| EpisodeError::Log {
                path: path.clone(),
                detail: e.to_string(),
            })?;
        }
        log.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channels[topic],
                sequence: sequence as u32 + 1,
                log_time: *time,
                publish_time: *time,
            },
            &data,
        )
        .map_err(log_error(&temporary))?;
    }
    log.finish().map_err(log_error(&temporary))?;
    drop(log);
    std::fs::rename(&temporary, &path).map_err(io_error(&path))?;
    meta.status = EpisodeStatus::Recovered;
    meta.frame_sets = frame_sets;
    meta.duration_s = last_t;
    meta.notes.push(format!(
        "recovered after the recorder stopped without finishing: {frame_sets} frame-sets ({last_t:.2} s) intact{}",
        contents
            .cut
            .as_ref()
            .map(|c| format!("; the log was cut ({c})"))
            .unwrap_or_default()
    ));
    meta.store(dir)?;
    Ok(Recovery {
        dir: dir.to_owned(),
        frame_sets,
        duration_s: last_t,
        cut: contents.cut,
        video_frames: meta
            .cameras
            .iter()
            .zip(decoded.iter().zip(&lost_refs))
            .map(|(c, (d, l))| (c.clone(), *d, *l))
            .collect(),
    })
}

/// Recovers every episode under `root` left `recording`, except those another recorder is still
/// writing (returned second).
pub fn recover_all(root: &Path) -> Result<(Vec<Recovery>, Vec<PathBuf>), EpisodeError> {
    let (mut out, mut busy) = (Vec::new(), Vec::new());
    for (dir, meta) in scan(root)? {
        if meta.status == EpisodeStatus::Recording {
            match recover(&dir) {
                Ok(r) => out.push(r),
                Err(EpisodeError::Busy { .. }) => busy.push(dir),
                Err(e) => return Err(e),
            }
        }
    }
    Ok((out, busy))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(name: &str) -> EpisodeMeta {
        EpisodeMeta {
            name: name.into(),
            kind: EpisodeKind::Mocap,
            task: "pick up the bottle".into(),
            objects: vec!["bottle".into()],
            cameras: vec!["cam00".into()],
            fps: 30.0,
            width: 64,
            height: 48,
            started_unix_ms: 0,
            status: EpisodeStatus::Complete,
            outcome: None,
            frame_sets: 0,
            duration_s: 0.0,
            simulated: true,
            notes: Vec::new(),
        }
    }

    fn set(index: u64, video_frame: u64) -> FrameSetRecord {
        FrameSetRecord {
            index,
            pulse: index,
            t: index as f64 / 30.0,
            frames: vec![Some(CameraFrameRecord {
                video_frame,
                received_s: 0.0,
                markers: vec![MarkerRecord {
                    id: 3,
                    corners: [[1.0, 2.0]; 4],
                }],
            })],
        }
    }

    #[test]
    fn a_disk_running_full_stops_the_writer_and_what_was_written_is_kept() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut writer = EpisodeWriter::create(root.path(), meta("full"), 0)
            .unwrap_or_else(|e| panic!("create: {e}"));
        for k in 0..5 {
            writer
                .write(Topic::FrameSet, k as f64 / 30.0, &set(k, k))
                .unwrap_or_else(|e| panic!("write: {e}"));
        }
        writer
            .sync()
            .unwrap_or_else(|e| panic!("plenty of space: {e}"));
        // The disk now has less free than the recorder keeps.
        writer.min_free_bytes = u64::MAX;
        let Err(error) = writer.sync() else {
            panic!("the disk should be full")
        };
        assert!(matches!(error, EpisodeError::DiskFull { .. }), "{error}");
        assert!(error.to_string().contains("recording stopped"), "{error}");
        let meta = writer
            .finish(EpisodeStatus::Stopped, None, vec![error.to_string()])
            .unwrap_or_else(|e| panic!("finish: {e}"));
        assert_eq!((meta.status, meta.frame_sets), (EpisodeStatus::Stopped, 5));
        let episode =
            Episode::load(&root.path().join("full")).unwrap_or_else(|e| panic!("load: {e}"));
        assert_eq!(episode.frame_sets.len(), 5);
        assert_eq!(episode.frame_sets[4], set(4, 4));
        assert!(episode.meta.notes[0].contains("MB free"));
    }

    /// Every channel of the log declares its record type's JSON Schema, and the messages on it
    /// have the fields it names.
    #[test]
    fn the_log_declares_each_topics_schema() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut writer = EpisodeWriter::create(root.path(), meta("schemas"), 0)
            .unwrap_or_else(|e| panic!("create: {e}"));
        writer
            .write(Topic::FrameSet, 0.0, &set(0, 0))
            .unwrap_or_else(|e| panic!("write: {e}"));
        let event = EventRecord {
            t: 0.5,
            text: "e-stop".into(),
        };
        writer
            .write(Topic::Event, 0.5, &event)
            .unwrap_or_else(|e| panic!("write: {e}"));
        writer
            .finish(EpisodeStatus::Complete, None, Vec::new())
            .unwrap_or_else(|e| panic!("finish: {e}"));
        let bytes = std::fs::read(root.path().join("schemas").join(LOG))
            .unwrap_or_else(|e| panic!("read: {e}"));
        let mut seen = Vec::new();
        for message in mcap::MessageStream::new(&bytes).unwrap_or_else(|e| panic!("{e}")) {
            let m = message.unwrap_or_else(|e| panic!("{e}"));
            let topic = Topic::from_name(&m.channel.topic)
                .unwrap_or_else(|| panic!("topic {}", m.channel.topic));
            let declared = m
                .channel
                .schema
                .as_ref()
                .unwrap_or_else(|| panic!("{} has no schema", m.channel.topic));
            assert_eq!(declared.encoding, "jsonschema");
            let schema: serde_json::Value = serde_json::from_slice(&declared.data)
                .unwrap_or_else(|e| panic!("{}: {e}", m.channel.topic));
            assert_eq!(schema, topic.schema());
            let data: serde_json::Value =
                serde_json::from_slice(&m.data).unwrap_or_else(|e| panic!("{e}"));
            let fields: Vec<&String> = data
                .as_object()
                .map(|o| o.keys().collect())
                .unwrap_or_default();
            let properties = schema["properties"]
                .as_object()
                .unwrap_or_else(|| panic!("{schema}"));
            assert!(
                fields.iter().all(|f| properties.contains_key(*f)),
                "{}: {fields:?} against {schema}",
                m.channel.topic
            );
            let required = schema["required"].as_array().cloned().unwrap_or_default();
            assert!(
                required
                    .iter()
                    .all(|r| r.as_str().is_some_and(|r| data.get(r).is_some())),
                "{}: {data} lacks one of {required:?}",
                m.channel.topic
            );
            seen.push(schema["title"].as_str().unwrap_or_default().to_owned());
        }
        assert_eq!(seen, ["FrameSetRecord", "EventRecord"]);
    }

    #[test]
    fn an_episode_being_recorded_is_not_recovered_under_its_recorder() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut writer = EpisodeWriter::create(root.path(), meta("live"), 0)
            .unwrap_or_else(|e| panic!("create: {e}"));
        writer
            .write(Topic::FrameSet, 0.0, &set(0, 0))
            .unwrap_or_else(|e| panic!("write: {e}"));
        writer.sync().unwrap_or_else(|e| panic!("sync: {e}"));
        let (recovered, busy) = recover_all(root.path()).unwrap_or_else(|e| panic!("scan: {e}"));
        assert!(recovered.is_empty());
        assert_eq!(busy, vec![root.path().join("live")]);
        // Its recorder gone (the lock goes with the process), it is recovered.
        drop(writer);
        let (recovered, busy) = recover_all(root.path()).unwrap_or_else(|e| panic!("scan: {e}"));
        assert_eq!((recovered.len(), busy.len()), (1, 0));
    }

    #[test]
    fn a_disk_without_room_is_refused_before_anything_is_written() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let Err(error) = EpisodeWriter::create(root.path(), meta("none"), u64::MAX) else {
            panic!("the disk should be full")
        };
        assert!(matches!(error, EpisodeError::DiskFull { .. }), "{error}");
        assert!(!root.path().join("none").exists());
    }

    #[test]
    fn a_log_cut_mid_chunk_is_recovered_up_to_its_last_intact_chunk() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut m = meta("cut");
        (m.width, m.height) = (320, 240);
        let mut writer =
            EpisodeWriter::create(root.path(), m, 0).unwrap_or_else(|e| panic!("create: {e}"));
        let dir = writer.dir().to_owned();
        let mut video = VideoRecorder::create(&video_path(&dir, "cam00"), 30.0, 320, 240)
            .unwrap_or_else(|e| panic!("video: {e}"));
        // Noise, as a camera's JPEG frames are tens of kilobytes (OpenCV's writer passes its
        // buffer to the system every 32 KB or so).
        let mut image = Mat::new_rows_cols_with_default(
            240,
            320,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(0.0),
        )
        .unwrap_or_else(|e| panic!("image: {e}"));
        opencv::core::set_rng_seed(7).unwrap_or_else(|e| panic!("seed: {e}"));
        opencv::core::randu(
            &mut image,
            &opencv::core::Scalar::all(0.0),
            &opencv::core::Scalar::all(255.0),
        )
        .unwrap_or_else(|e| panic!("noise: {e}"));
        let log = dir.join(LOG);
        let mut lengths = Vec::new();
        for k in 0..20 {
            let frame = video.write(&image).unwrap_or_else(|e| panic!("frame: {e}"));
            writer
                .write(Topic::FrameSet, k as f64 / 30.0, &set(k, frame))
                .unwrap_or_else(|e| panic!("write: {e}"));
            if k % 5 == 4 && k < 15 {
                writer.sync().unwrap_or_else(|e| panic!("sync: {e}"));
                lengths.push(
                    std::fs::metadata(&log)
                        .unwrap_or_else(|e| panic!("log: {e}"))
                        .len(),
                );
            }
        }
        // The crash: the writers are never finished (frame-sets 15–19 never left the process),
        // and the chunk of frame-sets 10–14 is cut in the middle.
        writer.crash();
        std::mem::forget(video);
        let file = std::fs::OpenOptions::new()
            .write(true)
            .open(&log)
            .unwrap_or_else(|e| panic!("open: {e}"));
        file.set_len((lengths[1] + lengths[2]) / 2)
            .unwrap_or_else(|e| panic!("cut: {e}"));
        let recovery = recover(&dir).unwrap_or_else(|e| panic!("recover: {e}"));
        assert_eq!(recovery.frame_sets, 10, "{recovery:?}");
        let episode =
            Episode::load(&dir).unwrap_or_else(|e| panic!("load the recovered episode: {e}"));
        assert_eq!(episode.meta.status, EpisodeStatus::Recovered);
        assert_eq!(episode.frame_sets.len(), 10);
        assert!(episode.meta.notes[0].contains("10 frame-sets"));
        // The video kept all but at most the last of the 20 frames written.
        assert!(recovery.video_frames[0].1 >= 19, "{recovery:?}");
        assert_eq!(recovery.video_frames[0].2, 0);
        assert_eq!(
            read_video(&video_path(&dir, "cam00"))
                .unwrap_or_else(|e| panic!("video: {e}"))
                .len() as u64,
            recovery.video_frames[0].1
        );
    }
}
