//! Episodes on disk, written so that a crash loses at most the last fraction of a second.
//!
//! An episode is a directory:
//!
//! | file | what |
//! |---|---|
//! | `episode.json` | [`EpisodeMeta`]: task, cameras, rate, status, outcome; rewritten atomically |
//! | `log.mcap` | the MCAP log (JSON messages, zstd chunks): frame-sets with each camera's video frame index and detections, object poses, glove samples, the hand at each frame-set, and on the simulated rig the true object poses; beside them the same in Foxglove's own schemas ([`foxglove`]) |
//! | `camNN.avi` | one video per camera (OpenCV `VideoWriter`): Motion-JPEG, or FFV1 / H.264 by choice ([`VideoCodec`]) |
//!
//! While recording, `episode.json` says `recording`. The MCAP chunk is closed and handed to the
//! operating system every [`FLUSH_EVERY`] with a provisional end after it (`LogFile`), so the
//! file on disk is a complete MCAP file after every flush, and synced to the disk every second;
//! each camera worker writes its video frame before its detection reaches the log, and OpenCV's
//! own MJPEG writer hands every frame to the operating system as it goes. A recorder killed
//! mid-episode therefore leaves a log that stock MCAP readers read up to its last flush, and
//! videos without an index: [`recover`] reads every intact message, rewrites a complete log,
//! re-muxes each video from what decodes (replacing nothing until the copy is verified to hold at
//! least as much), and marks the episode `recovered`.
//!
//! [`Episode::load`] refuses a log that is not whole (cut, damaged, unfinished, fewer frame-sets
//! than `episode.json` counts) unless the caller accepts it ([`Damaged::Accept`]).

mod codec;
pub mod foxglove;
mod mjpeg;
mod robot;

pub use codec::VideoCodec;
pub use foxglove::{ImageOptions, ImageSink};
pub use robot::RobotRecord;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::videoio::{CAP_FFMPEG, VideoCapture, VideoWriter};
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
    #[error("{0} (`--accept-damaged` uses what is intact)")]
    Damaged(LogDamage),
    #[error("{path}: not recovered, the original kept as it is: {detail}")]
    NotRecovered { path: PathBuf, detail: String },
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
    /// Where the glove's pelvis frame is in the world (the glove's registration), when the rig
    /// knows it: the exporter carries an untracked object with the hand through it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_world_pelvis: Option<PoseRecord>,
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

type Log = mcap::Writer<LogFile>;

/// The end a log carries between its chunks: a DataEnd record (no CRC), a Footer that points to
/// no summary, and the magic. A log cut by a crash after any chunk is thereby a whole MCAP file
/// that stock readers (the Python `mcap` package, the `mcap` CLI) read linearly to its end.
const PROVISIONAL_END: [u8; 50] = {
    let mut end = [0u8; 50];
    // DataEnd: opcode 0x0F, length 4, data_section_crc 0 (not computed).
    end[0] = 0x0F;
    end[1] = 4;
    // Footer: opcode 0x02, length 20, summary_start 0, summary_offset_start 0, summary_crc 0.
    end[13] = 0x02;
    end[14] = 20;
    let mut k = 0;
    while k < 8 {
        end[42 + k] = mcap::MAGIC[k];
        k += 1;
    }
    end
};

/// Whether `bytes` end with a Footer record and the magic: the MCAP writer has finished the file.
fn ends_with_footer(bytes: &[u8]) -> bool {
    let n = bytes.len();
    n >= 37
        && bytes.ends_with(mcap::MAGIC)
        && bytes[n - 37] == 0x02
        && bytes[n - 36..n - 28] == 20u64.to_le_bytes()
}

/// Whether a log holds its summary (a finished log) rather than ending at a chunk with the
/// provisional end, or cut.
fn has_summary(bytes: &[u8]) -> bool {
    let n = bytes.len();
    ends_with_footer(bytes)
        && bytes[n - 28..n - 20]
            .try_into()
            .map(u64::from_le_bytes)
            .is_ok_and(|start| start != 0)
}

/// The log's file as the MCAP writer sees it. What the writer writes is held in memory and handed
/// to the operating system only when the writer flushes, which it does at the end of a chunk:
/// the chunk, its message indexes and [`PROVISIONAL_END`] go in one positioned write over the
/// previous provisional end. A process killed at any moment therefore leaves either the file as
/// it was after the previous flush or as it is after this one, each a complete MCAP file.
/// When the writer finishes (its own footer at the end), the file gets that end instead.
struct LogFile {
    file: File,
    /// Bytes `[0, committed)` are in the file (followed by the provisional end, if `provisional`).
    committed: u64,
    pending: Vec<u8>,
    /// The writer's position in the file.
    position: u64,
    provisional: bool,
}

impl LogFile {
    fn new(file: File) -> Self {
        Self {
            file,
            committed: 0,
            pending: Vec::new(),
            position: 0,
            provisional: false,
        }
    }

    fn end(&self) -> u64 {
        self.committed + self.pending.len() as u64
    }
}

impl Write for LogFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let at = self
            .position
            .checked_sub(self.committed)
            .and_then(|at| usize::try_from(at).ok())
            .ok_or_else(|| {
                std::io::Error::other("the log cannot rewrite what it has handed to the system")
            })?;
        let end = at + buf.len();
        if end > self.pending.len() {
            self.pending.resize(end, 0);
        }
        self.pending[at..end].copy_from_slice(buf);
        self.position += buf.len() as u64;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        use std::os::unix::fs::FileExt;
        if self.pending.is_empty() {
            return Ok(());
        }
        let finished = ends_with_footer(&self.pending);
        let data = self.pending.len() as u64;
        let mut bytes = std::mem::take(&mut self.pending);
        if !finished {
            bytes.extend_from_slice(&PROVISIONAL_END);
        }
        if let Err(e) = self.file.write_all_at(&bytes, self.committed) {
            // The disk is full (or failing): put the previous end back where it was (those
            // bytes were the file's already), so the file stays what it was after the last flush.
            if self.provisional {
                let _ = self.file.write_all_at(&PROVISIONAL_END, self.committed);
                let _ = self
                    .file
                    .set_len(self.committed + PROVISIONAL_END.len() as u64);
            } else {
                let _ = self.file.set_len(self.committed);
            }
            bytes.truncate(data as usize);
            self.pending = bytes;
            return Err(e);
        }
        self.committed += data;
        if finished {
            self.file.set_len(self.committed)?;
        }
        self.provisional = !finished;
        Ok(())
    }
}

impl std::io::Seek for LogFile {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        let target = match pos {
            std::io::SeekFrom::Start(p) => Some(p),
            std::io::SeekFrom::End(d) => self.end().checked_add_signed(d),
            std::io::SeekFrom::Current(d) => self.position.checked_add_signed(d),
        };
        match target {
            Some(t) if t >= self.committed => {
                self.position = t;
                Ok(t)
            }
            _ => Err(std::io::Error::other(
                "the log cannot rewrite what it has handed to the system",
            )),
        }
    }

    fn stream_position(&mut self) -> std::io::Result<u64> {
        Ok(self.position)
    }
}

/// A new log with zstd chunks and a JSON channel per topic, on the disk at once as a complete
/// (empty) MCAP file.
fn open_log(
    file: File,
    path: &Path,
    library: &str,
) -> Result<(Log, BTreeMap<Topic, u16>), EpisodeError> {
    let mut log = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .library(library)
        .create(LogFile::new(file))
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
    log.flush().map_err(log_error(path))?;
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
    /// The Foxglove messages' channels, rates and images.
    foxglove: foxglove::FoxgloveState,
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
    move |e| {
        // The I/O error under the MCAP one says what happened (the disk is full, …).
        let mut detail = e.to_string();
        let mut source = std::error::Error::source(&e);
        while let Some(cause) = source {
            detail = format!("{detail}: {cause}");
            source = cause.source();
        }
        EpisodeError::Log {
            path: path.to_owned(),
            detail,
        }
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
            foxglove: foxglove::FoxgloveState::default(),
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
        self.derive_foxglove(topic, t, &data, time)?;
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

    /// What the log's times are, as its `episode` metadata record says.
    fn clock(&self) -> &'static str {
        if self.offline.is_some() {
            "simulated: the episode's own timeline from started_unix_ms (0 is 1970-01-01), not the wall clock"
        } else {
            "wall: UNIX time (the host's clock at the episode's start, then its monotonic clock)"
        }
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
            ("clock".to_owned(), self.clock().to_owned()),
            (
                "started_unix_ms".to_owned(),
                self.meta.started_unix_ms.to_string(),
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

/// What writes a video: ours for Motion-JPEG, OpenCV's FFmpeg back-end for the others.
enum Writer {
    Mjpeg(mjpeg::MjpegWriter),
    OpenCv(VideoWriter),
}

impl Writer {
    fn open(
        path: &Path,
        codec: VideoCodec,
        fps: f64,
        size: Size,
        colour: bool,
    ) -> Result<Self, EpisodeError> {
        Ok(match codec {
            VideoCodec::Mjpeg => Writer::Mjpeg(mjpeg::MjpegWriter::create(
                path,
                fps,
                size.width as u32,
                size.height as u32,
            )?),
            VideoCodec::Ffv1 | VideoCodec::H264 => {
                Writer::OpenCv(open_writer(path, codec, fps, size, colour)?)
            }
        })
    }

    fn write(&mut self, path: &Path, frame: &Mat) -> Result<(), EpisodeError> {
        match self {
            Writer::Mjpeg(w) => w.write(frame),
            Writer::OpenCv(w) => w.write(frame).map_err(video_error(path)),
        }
    }

    fn finish(self, path: &Path) -> Result<(), EpisodeError> {
        match self {
            Writer::Mjpeg(w) => w.finish(),
            Writer::OpenCv(mut w) => w.release().map_err(video_error(path)),
        }
    }
}

/// One camera's video, written by its worker.
pub struct VideoRecorder {
    path: PathBuf,
    writer: Writer,
    codec: VideoCodec,
    fps: f64,
    size: Size,
    /// The video holds colour frames (it is grey until its first frame is colour).
    colour: bool,
    frames: u64,
    /// Some frames also go to the log as images, under this camera's name.
    images: Option<(ImageSink, String)>,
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

/// A writer of `codec` at `path`, grey or colour, opened or an error that says why not.
fn open_writer(
    path: &Path,
    codec: VideoCodec,
    fps: f64,
    size: Size,
    colour: bool,
) -> Result<VideoWriter, EpisodeError> {
    let fourcc = codec.fourcc().map_err(video_error(path))?;
    let writer = VideoWriter::new_with_backend(
        path.to_string_lossy().as_ref(),
        codec.backend(),
        fourcc,
        fps,
        size,
        colour,
    )
    .map_err(video_error(path))?;
    if !writer.is_opened().map_err(video_error(path))? {
        return Err(EpisodeError::Video {
            path: path.to_owned(),
            detail: format!(
                "OpenCV could not open it for writing {codec} (does the directory exist, is it writable; has OpenCV's FFmpeg back-end this encoder?)"
            ),
        });
    }
    Ok(writer)
}

impl VideoRecorder {
    /// A Motion-JPEG AVI (libjpeg-turbo's frames, each handed to the system as it is written).
    pub fn create(path: &Path, fps: f64, width: u32, height: u32) -> Result<Self, EpisodeError> {
        Self::create_with(path, fps, width, height, VideoCodec::Mjpeg)
    }

    /// An AVI in `codec` ([`VideoCodec`]: what a crash costs with each). The video is grey, as
    /// the cameras of a marker rig are, unless its first frame is colour.
    pub fn create_with(
        path: &Path,
        fps: f64,
        width: u32,
        height: u32,
        codec: VideoCodec,
    ) -> Result<Self, EpisodeError> {
        let size = Size::new(width as i32, height as i32);
        let writer = Writer::open(path, codec, fps, size, false)?;
        Ok(Self {
            path: path.to_owned(),
            writer,
            codec,
            fps,
            size,
            colour: false,
            frames: 0,
            images: None,
        })
    }

    /// Also hands frames to the log as `camera`'s images, at the sink's rate
    /// ([`EpisodeWriter::image_sink`]).
    pub fn with_images(mut self, sink: ImageSink, camera: &str) -> Self {
        self.images = Some((sink, camera.to_owned()));
        self
    }

    /// Writes a frame (grey or BGR, of the video's size); returns its index. A grey video
    /// takes a colour frame's luminance; a colour video (one whose first frame was colour, not
    /// grey in three equal channels as a grey video decodes) takes a grey frame as grey BGR.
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
        let is_colour = image.channels() == 3;
        if self.frames == 0 && is_colour && !self.colour && !is_grey_bgr(image) {
            // Nothing is written yet: OpenCV's writer is opened again, in colour (a JPEG
            // says its own).
            if let Writer::OpenCv(w) = &mut self.writer {
                w.release().map_err(video_error(&path))?;
                self.writer = Writer::open(&path, self.codec, self.fps, self.size, true)?;
            }
            self.colour = true;
        }
        let converted;
        let frame = if is_colour == self.colour {
            image
        } else {
            let mut other = Mat::default();
            let code = if self.colour {
                opencv::imgproc::COLOR_GRAY2BGR
            } else {
                opencv::imgproc::COLOR_BGR2GRAY
            };
            opencv::imgproc::cvt_color_def(image, &mut other, code).map_err(video_error(&path))?;
            converted = other;
            &converted
        };
        self.writer.write(&path, frame)?;
        if let Some((sink, camera)) = &self.images {
            sink.offer(camera, self.frames, frame)
                .map_err(video_error(&path))?;
        }
        self.frames += 1;
        Ok(self.frames - 1)
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Writes the index and closes the file.
    pub fn finish(self) -> Result<u64, EpisodeError> {
        self.writer.finish(&self.path)?;
        Ok(self.frames)
    }
}

/// Whether a BGR image's three channels are the same (a grey video decodes so).
fn is_grey_bgr(image: &Mat) -> bool {
    let mut channels = opencv::core::Vector::<Mat>::new();
    if opencv::core::split(image, &mut channels).is_err() || channels.len() != 3 {
        return false;
    }
    let differs = |a: usize, b: usize| {
        let (Ok(x), Ok(y)) = (channels.get(a), channels.get(b)) else {
            return true;
        };
        let mut diff = Mat::default();
        opencv::core::absdiff(&x, &y, &mut diff).is_err()
            || opencv::core::count_non_zero(&diff).map_or(true, |n| n > 0)
    };
    !differs(0, 1) && !differs(1, 2)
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
    /// What is wrong with its log, when it was loaded with [`Damaged::Accept`] and is not whole.
    pub damage: Option<LogDamage>,
}

/// What to do with an episode whose log is not whole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Damaged {
    /// Refuse it: [`EpisodeError::Damaged`].
    #[default]
    Refuse,
    /// Use what was read, with a warning that says what was lost.
    Accept,
}

/// Why an episode's log is not whole, and how much of it was read.
#[derive(Debug, Clone, PartialEq)]
pub struct LogDamage {
    pub path: PathBuf,
    pub reason: String,
    /// Messages read (all topics).
    pub messages: usize,
    /// Frame-sets read.
    pub frame_sets: u64,
    /// Frame-sets `episode.json` says the log holds (a finished episode).
    pub expected_frame_sets: Option<u64>,
}

impl LogDamage {
    /// Frame-sets lost, where `episode.json` says how many there were.
    pub fn lost(&self) -> Option<u64> {
        self.expected_frame_sets
            .map(|e| e.saturating_sub(self.frame_sets))
    }

    fn counts(&self) -> String {
        match self.expected_frame_sets {
            Some(e) => format!(
                "{} of its {e} frame-sets read ({} lost), {} messages",
                self.frame_sets,
                e.saturating_sub(self.frame_sets),
                self.messages
            ),
            None => format!(
                "{} frame-sets read (how many were written is not known), {} messages",
                self.frame_sets, self.messages
            ),
        }
    }
}

impl std::fmt::Display for LogDamage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {}; {}",
            self.path.display(),
            self.reason,
            self.counts()
        )
    }
}

/// What a log held.
#[derive(Debug, Default)]
struct LogContents {
    messages: Vec<(Topic, u64, Vec<u8>)>,
    /// The Foxglove messages, each placed after so many of `messages`.
    foxglove: Vec<foxglove::Kept>,
    /// The reason reading stopped before the end (a crash's cut).
    cut: Option<String>,
    /// The log ends with its summary and footer (the writer finished it).
    finished: bool,
    /// Its size, bytes.
    length: u64,
}

impl LogContents {
    fn frame_sets(&self) -> u64 {
        self.messages
            .iter()
            .filter(|(t, _, _)| *t == Topic::FrameSet)
            .count() as u64
    }
}

fn read_log(path: &Path) -> Result<LogContents, EpisodeError> {
    let bytes = std::fs::read(path).map_err(io_error(path))?;
    let mut out = LogContents {
        finished: has_summary(&bytes),
        length: bytes.len() as u64,
        ..LogContents::default()
    };
    // mcap's sans-io reader, with a bound on a record's length (a damaged length field must not
    // make it reserve terabytes) and each chunk's CRC checked; to the end of what is intact.
    use mcap::sans_io::{LinearReaderOptions, MessageReadEvent, MessageReader};
    let mut reader = MessageReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(MAX_RECORD_BYTES),
    );
    let mut rest: &[u8] = &bytes;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(MessageReadEvent::ReadRequest(n)) => {
                let n = n.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            Ok(MessageReadEvent::Message(m)) => {
                if let Some(topic) = Topic::from_name(&m.channel.topic) {
                    out.messages.push((topic, m.log_time, m.data.into_owned()));
                } else if let Some(schema) = m
                    .channel
                    .schema
                    .as_ref()
                    .and_then(|s| foxglove::schema_named(&s.name))
                {
                    out.foxglove.push(foxglove::Kept {
                        after: out.messages.len(),
                        topic: m.channel.topic.clone(),
                        schema,
                        time: m.log_time,
                        data: m.data.into_owned(),
                    });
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

/// The longest record the log reader takes (the recorder's chunks are about 1 MB).
const MAX_RECORD_BYTES: usize = 64 << 20;

/// What is wrong with a log read as `contents` for an episode described by `meta`, if anything.
fn damage(path: &Path, meta: &EpisodeMeta, contents: &LogContents) -> Option<LogDamage> {
    let frame_sets = contents.frame_sets();
    let finished = meta.status != EpisodeStatus::Recording;
    let reason = if let Some(cut) = &contents.cut {
        Some(format!(
            "the log is cut or damaged after its {} intact messages ({cut}; the file has {} bytes)",
            contents.messages.len(),
            contents.length
        ))
    } else if !finished {
        Some(format!(
            "the episode is still being recorded, or its recorder stopped without finishing it (status `recording`): `{}` recovers it on its next start",
            meta.kind.command()
        ))
    } else if !contents.finished {
        Some(format!(
            "the log ends without its summary at byte {} (cut after a chunk)",
            contents.length
        ))
    } else if frame_sets != meta.frame_sets {
        Some(format!(
            "episode.json counts {} frame-sets, the log holds {frame_sets}",
            meta.frame_sets
        ))
    } else {
        None
    };
    reason.map(|reason| LogDamage {
        path: path.to_owned(),
        reason,
        messages: contents.messages.len(),
        frame_sets,
        expected_frame_sets: finished.then_some(meta.frame_sets),
    })
}

impl Episode {
    /// Reads an episode directory (complete or recovered); one whose log is not whole (cut,
    /// damaged, unfinished, or holding fewer frame-sets than its metadata counts) is refused
    /// with [`EpisodeError::Damaged`].
    pub fn load(dir: &Path) -> Result<Self, EpisodeError> {
        Self::load_with(dir, Damaged::Refuse)
    }

    /// As [`Episode::load`]; with [`Damaged::Accept`] an episode whose log is not whole is read as
    /// far as it is intact, with a warning, and [`Episode::damage`] says what was lost.
    pub fn load_with(dir: &Path, damaged: Damaged) -> Result<Self, EpisodeError> {
        let meta = EpisodeMeta::load(dir)?;
        let path = dir.join(LOG);
        let contents = read_log(&path)?;
        let damage = damage(&path, &meta, &contents);
        if let Some(d) = &damage {
            match damaged {
                Damaged::Refuse => return Err(EpisodeError::Damaged(d.clone())),
                Damaged::Accept => tracing::warn!("{d}: using what was read (--accept-damaged)"),
            }
        }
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
            damage,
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

/// Episodes under `root` (directories with an `episode.json`), by name. One whose
/// `episode.json` cannot be read is skipped with a warning naming it (and left as it is).
pub fn scan(root: &Path) -> Result<Vec<(PathBuf, EpisodeMeta)>, EpisodeError> {
    let found = scan_all(root)?;
    for skipped in &found.skipped {
        tracing::warn!("{skipped}: skipped");
    }
    Ok(found.episodes)
}

/// What [`scan_all`] found.
#[derive(Debug, Default)]
pub struct Scan {
    /// The episodes, by name.
    pub episodes: Vec<(PathBuf, EpisodeMeta)>,
    /// Directories whose `episode.json` could not be read (left as they are).
    pub skipped: Vec<EpisodeError>,
}

/// As [`scan`], returning the episodes it skipped rather than logging them.
pub fn scan_all(root: &Path) -> Result<Scan, EpisodeError> {
    let mut out = Scan::default();
    let entries = match std::fs::read_dir(root) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(io_error(root)(e)),
    };
    for entry in entries {
        let dir = entry.map_err(io_error(root))?.path();
        if dir.join(META).is_file() {
            match EpisodeMeta::load(&dir) {
                Ok(meta) => out.episodes.push((dir, meta)),
                Err(e) => out.skipped.push(e),
            }
        }
    }
    out.episodes.sort_by(|a, b| a.0.cmp(&b.0));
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
    /// Per camera: frames the log may refer to (those that decode), and frames the log refers to
    /// that were lost.
    pub video_frames: Vec<(String, u64, u64)>,
    /// Files kept as they were (a re-muxed copy could not be written and verified), and why.
    pub kept: Vec<String>,
}

impl std::fmt::Display for Recovery {
    /// `recovered DIR: …; N frame-sets (T s) intact[, the log's last chunk was cut (…)]; video
    /// frames: cam00 120, …`, then a `warning:` line for each file kept as it was.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let videos: Vec<String> = self
            .video_frames
            .iter()
            .map(|(camera, frames, lost)| {
                if *lost > 0 {
                    format!("{camera} {frames} ({lost} referenced frames lost)")
                } else {
                    format!("{camera} {frames}")
                }
            })
            .collect();
        write!(
            f,
            "recovered {}: the recorder had stopped without finishing it; {} frame-sets ({:.2} s) intact{}; video frames: {}",
            self.dir.display(),
            self.frame_sets,
            self.duration_s,
            self.cut
                .as_ref()
                .map(|c| format!(", the log's last chunk was cut ({c})"))
                .unwrap_or_default(),
            videos.join(", ")
        )?;
        for kept in &self.kept {
            write!(f, "\nwarning: {kept}")?;
        }
        Ok(())
    }
}

/// Frames of a video that decode (0 when it does not open).
/// The codec of a camera video, as its FourCC says (none if it does not open or is not one of
/// ours).
pub fn video_codec(path: &Path) -> Option<VideoCodec> {
    let capture = VideoCapture::from_file(path.to_string_lossy().as_ref(), CAP_FFMPEG).ok()?;
    if !capture.is_opened().ok()? {
        return None;
    }
    let code = capture.get(opencv::videoio::CAP_PROP_FOURCC).ok()?;
    VideoCodec::of_fourcc(code as u32 as i32)
}

fn count_frames(path: &Path) -> u64 {
    let mut n = 0u64;
    let _ = for_each_frame(path, |_| {
        n += 1;
        Ok(())
    });
    n
}

/// Re-muxes a camera's video left without an index by a crash into `temporary`, then replaces
/// the original with it only once the copy is verified (re-opened and counted) to hold every
/// frame that decodes from the original. Returns the frames the log may refer to, and why the
/// original was kept as it is if it was.
fn remux_video(
    video: &Path,
    temporary: &Path,
    meta: &EpisodeMeta,
) -> Result<(u64, Option<String>), EpisodeError> {
    let readable = if video.exists() {
        count_frames(video)
    } else {
        0
    };
    if readable == 0 && video.exists() {
        return Ok((
            0,
            Some(format!(
                "{}: no frame decodes; kept as it is",
                video.display()
            )),
        ));
    }
    let written = (|| {
        // The copy keeps the original's codec (its FourCC says which).
        let codec = video_codec(video).unwrap_or_default();
        let mut writer =
            VideoRecorder::create_with(temporary, meta.fps, meta.width, meta.height, codec)?;
        if readable > 0 {
            // Frame by frame: a long episode's video does not fit in memory decoded.
            for_each_frame(video, |frame| writer.write(frame).map(|_| ()))?;
        }
        writer.finish()?;
        File::open(temporary)
            .and_then(|f| f.sync_all())
            .map_err(io_error(temporary))?;
        let verified = if readable > 0 {
            count_frames(temporary)
        } else {
            0
        };
        if verified < readable {
            return Err(EpisodeError::Video {
                path: temporary.to_owned(),
                detail: format!(
                    "the re-muxed copy holds {verified} of the {readable} frames that decode from the original (is the disk full?)"
                ),
            });
        }
        Ok(())
    })();
    match written.and_then(|()| std::fs::rename(temporary, video).map_err(io_error(video))) {
        Ok(()) => Ok((readable, None)),
        Err(e) => {
            let _ = std::fs::remove_file(temporary);
            Ok((
                readable,
                Some(format!(
                    "{}: kept as it is ({readable} frames decode from it through FFmpeg; it has no index): {e}",
                    video.display()
                )),
            ))
        }
    }
}

/// Rebuilds an episode left `recording` by a crash: a complete log from every intact message
/// (a frame-set whose camera frames did not reach a video loses those cameras), each video
/// re-muxed from what decodes, status `recovered`. Every rebuilt file is written beside the
/// original and replaces it only once it is verified to hold at least what the original gave;
/// a video that cannot be is kept as it is (said in the notes), and a log that cannot be leaves
/// the episode as it was ([`EpisodeError::NotRecovered`]).
pub fn recover(dir: &Path) -> Result<Recovery, EpisodeError> {
    let mut meta = EpisodeMeta::load(dir)?;
    let path = dir.join(LOG);
    let _lock = lock_log(&path)?;
    let contents = read_log(&path)?;
    // Videos first: the log must only refer to frames that exist.
    let mut decoded = Vec::new();
    let mut kept = Vec::new();
    for camera in &meta.cameras {
        let video = video_path(dir, camera);
        let temporary = dir.join(format!("{camera}.recovered.avi"));
        let (frames, kept_as_is) = remux_video(&video, &temporary, &meta)?;
        decoded.push(frames);
        kept.extend(kept_as_is);
    }
    let mut lost_refs = vec![0u64; meta.cameras.len()];
    let temporary = dir.join(format!("{LOG}.recovered"));
    let written = rewrite_log(&path, &temporary, &contents, &decoded, &mut lost_refs);
    let (frame_sets, last_t) = match written {
        Ok(counts) => counts,
        Err(e) => {
            let _ = std::fs::remove_file(&temporary);
            return Err(EpisodeError::NotRecovered {
                path,
                detail: e.to_string(),
            });
        }
    };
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
    meta.notes.extend(kept.iter().cloned());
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
        kept,
    })
}

/// Writes `contents` (the log at `path` as read) into a complete log at `temporary`, each
/// frame-set's camera frames past what `decoded` says decodes dropped (counted in `lost_refs`),
/// and verifies it reads back whole; returns its frame-sets and its last frame-set's time.
fn rewrite_log(
    path: &Path,
    temporary: &Path,
    contents: &LogContents,
    decoded: &[u64],
    lost_refs: &mut [u64],
) -> Result<(u64, f64), EpisodeError> {
    let file = File::create(temporary).map_err(io_error(temporary))?;
    let sync_handle = file.try_clone().map_err(io_error(temporary))?;
    let (mut log, channels) = open_log(
        file,
        temporary,
        concat!("rig ", env!("CARGO_PKG_VERSION"), " (recovered)"),
    )?;
    let (mut frame_sets, mut last_t) = (0u64, 0.0f64);
    let mut kept = contents.foxglove.iter().peekable();
    let mut foxglove_channels = BTreeMap::new();
    let mut sequence = 0u32;
    for (index, (topic, time, data)) in contents.messages.iter().enumerate() {
        while let Some(k) = kept.next_if(|k| k.after <= index) {
            sequence += 1;
            foxglove::write_kept(&mut log, temporary, &mut foxglove_channels, k, sequence)?;
        }
        sequence += 1;
        let mut data = data.clone();
        if *topic == Topic::FrameSet {
            let mut set: FrameSetRecord =
                serde_json::from_slice(&data).map_err(|e| EpisodeError::Log {
                    path: path.to_owned(),
                    detail: e.to_string(),
                })?;
            for (c, frame) in set.frames.iter_mut().enumerate() {
                if frame
                    .as_ref()
                    .is_some_and(|f| f.video_frame >= decoded.get(c).copied().unwrap_or(0))
                {
                    *frame = None;
                    if let Some(lost) = lost_refs.get_mut(c) {
                        *lost += 1;
                    }
                }
            }
            frame_sets += 1;
            last_t = set.t;
            data = serde_json::to_vec(&set).map_err(|e| EpisodeError::Log {
                path: path.to_owned(),
                detail: e.to_string(),
            })?;
        }
        log.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channels[topic],
                sequence,
                log_time: *time,
                publish_time: *time,
            },
            &data,
        )
        .map_err(log_error(temporary))?;
    }
    for k in kept {
        sequence += 1;
        foxglove::write_kept(&mut log, temporary, &mut foxglove_channels, k, sequence)?;
    }
    log.finish().map_err(log_error(temporary))?;
    log.into_inner().flush().map_err(io_error(temporary))?;
    sync_handle.sync_all().map_err(io_error(temporary))?;
    let copy = read_log(temporary)?;
    let (read, written) = (
        copy.messages.len() + copy.foxglove.len(),
        contents.messages.len() + contents.foxglove.len(),
    );
    if copy.cut.is_some() || !copy.finished || read != written {
        return Err(EpisodeError::Log {
            path: temporary.to_owned(),
            detail: format!(
                "the rewritten log reads back {read} of {written} messages{}{} (is the disk full?)",
                copy.cut
                    .as_ref()
                    .map(|c| format!(", cut ({c})"))
                    .unwrap_or_default(),
                if copy.finished {
                    ""
                } else {
                    ", without its summary"
                }
            ),
        });
    }
    Ok((frame_sets, last_t))
}

/// What [`recover_all`] did.
#[derive(Debug, Default)]
pub struct Recoveries {
    pub recovered: Vec<Recovery>,
    /// Being written by another recorder: left alone.
    pub busy: Vec<PathBuf>,
    /// Could not be recovered (kept as they are): each error names the file.
    pub failed: Vec<EpisodeError>,
    /// Directories whose `episode.json` could not be read (left as they are).
    pub skipped: Vec<EpisodeError>,
}

/// Recovers every episode under `root` left `recording`, except those another recorder is still
/// writing. An episode that cannot be recovered, or whose metadata cannot be read, is left as it
/// is and reported: it does not stop the others, nor a new recording.
pub fn recover_all(root: &Path) -> Result<Recoveries, EpisodeError> {
    let found = scan_all(root)?;
    let mut out = Recoveries {
        skipped: found.skipped,
        ..Recoveries::default()
    };
    for (dir, meta) in found.episodes {
        if meta.status == EpisodeStatus::Recording {
            match recover(&dir) {
                Ok(r) => out.recovered.push(r),
                Err(EpisodeError::Busy { .. }) => out.busy.push(dir),
                Err(e) => out.failed.push(e),
            }
        }
    }
    Ok(out)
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
            t_world_pelvis: None,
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
        let (mut seen, mut foxglove) = (Vec::new(), Vec::new());
        for message in mcap::MessageStream::new(&bytes).unwrap_or_else(|e| panic!("{e}")) {
            let m = message.unwrap_or_else(|e| panic!("{e}"));
            let Some(topic) = Topic::from_name(&m.channel.topic) else {
                // Foxglove's own (tests/tests/scenarios/foxglove.rs checks them).
                let schema = m.channel.schema.as_ref().map(|s| s.name.clone());
                foxglove.push((m.channel.topic.clone(), schema.unwrap_or_default()));
                continue;
            };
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
        assert_eq!(foxglove, [("/log".to_owned(), "foxglove.Log".to_owned())]);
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
        let found = recover_all(root.path()).unwrap_or_else(|e| panic!("scan: {e}"));
        assert!(found.recovered.is_empty());
        assert_eq!(found.busy, vec![root.path().join("live")]);
        // Its recorder gone (the lock goes with the process), it is recovered.
        drop(writer);
        let found = recover_all(root.path()).unwrap_or_else(|e| panic!("scan: {e}"));
        assert_eq!((found.recovered.len(), found.busy.len()), (1, 0));
    }

    /// An image of uniform noise (OpenCV's generator, seeded).
    pub(crate) fn noise_image(rows: i32, cols: i32, typ: i32, seed: i32) -> Mat {
        let mut image =
            Mat::new_rows_cols_with_default(rows, cols, typ, opencv::core::Scalar::all(0.0))
                .unwrap_or_else(|e| panic!("image: {e}"));
        opencv::core::set_rng_seed(seed).unwrap_or_else(|e| panic!("seed: {e}"));
        opencv::core::randu(
            &mut image,
            &opencv::core::Scalar::all(0.0),
            &opencv::core::Scalar::all(255.0),
        )
        .unwrap_or_else(|e| panic!("noise: {e}"));
        image
    }

    /// The frames ffprobe counts in a video (the FFmpeg tools, not our reader).
    fn ffprobe_frames(video: &Path) -> u64 {
        let output = std::process::Command::new("ffprobe")
            .args(["-v", "error", "-select_streams", "v:0", "-count_frames"])
            .args(["-show_entries", "stream=nb_read_frames", "-of", "csv=p=0"])
            .arg(video)
            .output()
            .unwrap_or_else(|e| panic!("ffprobe (scripts/setup.sh installs ffmpeg): {e}"));
        assert!(output.status.success(), "{output:?}");
        let text = String::from_utf8_lossy(&output.stdout).trim().to_owned();
        text.parse()
            .unwrap_or_else(|e| panic!("ffprobe said {text:?}: {e}"))
    }

    #[test]
    fn grey_frames_make_a_grey_video_and_colour_ones_a_colour_video_that_ffmpeg_reads() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let grey = noise_image(120, 160, opencv::core::CV_8UC1, 3);
        let mut grey_bgr = Mat::default();
        opencv::imgproc::cvt_color_def(&grey, &mut grey_bgr, opencv::imgproc::COLOR_GRAY2BGR)
            .unwrap_or_else(|e| panic!("{e}"));
        let mut colour = grey_bgr.clone();
        opencv::imgproc::rectangle(
            &mut colour,
            opencv::core::Rect::new(10, 10, 40, 40),
            opencv::core::Scalar::new(255.0, 0.0, 0.0, 0.0),
            -1,
            opencv::imgproc::LINE_8,
            0,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        // (first frame, then the rest, whether the video is colour)
        let cases = [
            ("grey", &grey, &grey_bgr, false),
            ("grey-bgr", &grey_bgr, &grey, false),
            ("colour", &colour, &grey, true),
        ];
        for (name, first, rest, colour) in cases {
            for codec in VideoCodec::ALL {
                let path = root.path().join(format!("{name}-{codec}.avi"));
                let mut video = VideoRecorder::create_with(&path, 30.0, 160, 120, codec)
                    .unwrap_or_else(|e| panic!("{e}"));
                video.write(first).unwrap_or_else(|e| panic!("{e}"));
                for _ in 0..4 {
                    video.write(rest).unwrap_or_else(|e| panic!("{e}"));
                }
                assert_eq!(video.finish().unwrap_or_else(|e| panic!("{e}")), 5);
                assert_eq!(ffprobe_frames(&path), 5, "{name} {codec}");
                let frames = read_video(&path).unwrap_or_else(|e| panic!("{e}"));
                assert_eq!(frames.len(), 5, "{name} {codec}");
                // The blue square survives in colour; a grey video decodes to equal channels.
                assert_eq!(!is_grey_bgr(&frames[0]), colour, "{name} {codec}");
            }
        }
    }

    /// A Motion-JPEG video whose recorder died (no index, no sizes in its header) still holds,
    /// for FFmpeg and for OpenCV, every frame that was written.
    #[test]
    fn a_motion_jpeg_video_never_finished_reads_to_its_last_frame() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let path = root.path().join("cut.avi");
        let mut frame = Mat::new_rows_cols_with_default(
            120,
            160,
            opencv::core::CV_8UC1,
            opencv::core::Scalar::all(90.0),
        )
        .unwrap_or_else(|e| panic!("image: {e}"));
        let mut video =
            VideoRecorder::create(&path, 30.0, 160, 120).unwrap_or_else(|e| panic!("{e}"));
        for k in 0..7 {
            opencv::imgproc::circle(
                &mut frame,
                opencv::core::Point::new(20 + 15 * k, 60),
                6,
                opencv::core::Scalar::all(250.0),
                -1,
                opencv::imgproc::LINE_8,
                0,
            )
            .unwrap_or_else(|e| panic!("{e}"));
            video.write(&frame).unwrap_or_else(|e| panic!("{e}"));
            // Each frame is in the file as soon as it is written.
            assert_eq!(count_frames(&path), k as u64 + 1);
        }
        // The recorder dies: no index, the header's sizes still 0.
        drop(video);
        assert_eq!(ffprobe_frames(&path), 7);
        let frames = read_video(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(frames.len(), 7);
        let mut grey = Mat::default();
        opencv::imgproc::cvt_color_def(&frames[6], &mut grey, opencv::imgproc::COLOR_BGR2GRAY)
            .unwrap_or_else(|e| panic!("{e}"));
        let psnr = opencv::core::psnr(&frame, &grey, 255.0).unwrap_or_else(|e| panic!("{e}"));
        assert!(psnr > 35.0, "the last frame decodes at {psnr:.1} dB");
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
        // Noise, as a camera's JPEG frames are tens of kilobytes.
        let image = noise_image(240, 320, opencv::core::CV_8UC3, 7);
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

    fn written(root: &Path, name: &str, sets: u64) -> EpisodeWriter {
        let mut writer =
            EpisodeWriter::create(root, meta(name), 0).unwrap_or_else(|e| panic!("create: {e}"));
        for k in 0..sets {
            writer
                .write(Topic::FrameSet, k as f64 / 30.0, &set(k, k))
                .unwrap_or_else(|e| panic!("write: {e}"));
        }
        writer
    }

    /// A recorder killed after a flush leaves a whole MCAP file: the strict reader (end magic
    /// and footer required) reads every flushed message, and nothing past them.
    #[test]
    fn a_killed_log_is_a_whole_mcap_file_up_to_its_last_flush() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut writer = written(root.path(), "killed", 7);
        writer.sync().unwrap_or_else(|e| panic!("sync: {e}"));
        for k in 7..10 {
            writer
                .write(Topic::FrameSet, k as f64 / 30.0, &set(k, k))
                .unwrap_or_else(|e| panic!("write: {e}"));
        }
        writer.crash();
        let bytes = std::fs::read(root.path().join("killed").join(LOG))
            .unwrap_or_else(|e| panic!("read: {e}"));
        assert!(bytes.ends_with(mcap::MAGIC));
        assert!(!has_summary(&bytes));
        let read: Vec<u64> = mcap::MessageStream::new(&bytes)
            .unwrap_or_else(|e| panic!("{e}"))
            .map(|m| {
                let m = m.unwrap_or_else(|e| panic!("a killed log: {e}"));
                serde_json::from_slice::<FrameSetRecord>(&m.data)
                    .unwrap_or_else(|e| panic!("{e}"))
                    .index
            })
            .collect();
        assert_eq!(read, (0..7).collect::<Vec<_>>());
        // A fresh log, before its first frame-set, is one too.
        let fresh = EpisodeWriter::create(root.path(), meta("fresh"), 0)
            .unwrap_or_else(|e| panic!("create: {e}"));
        let bytes = std::fs::read(fresh.dir().join(LOG)).unwrap_or_else(|e| panic!("read: {e}"));
        assert_eq!(
            mcap::MessageStream::new(&bytes)
                .unwrap_or_else(|e| panic!("{e}"))
                .count(),
            0
        );
        // Finished, the log has its summary and no provisional end left in it.
        let mut writer = written(root.path(), "finished", 3);
        writer.sync().unwrap_or_else(|e| panic!("sync: {e}"));
        writer
            .finish(EpisodeStatus::Complete, None, Vec::new())
            .unwrap_or_else(|e| panic!("finish: {e}"));
        let bytes = std::fs::read(root.path().join("finished").join(LOG))
            .unwrap_or_else(|e| panic!("read: {e}"));
        assert!(has_summary(&bytes));
        let summary = mcap::Summary::read(&bytes)
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("no summary"));
        assert_eq!(
            summary.stats.as_ref().map(|s| s.message_count),
            Some(3),
            "{summary:?}"
        );
    }

    #[test]
    fn a_damaged_log_of_a_complete_episode_is_refused_unless_accepted() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut writer = written(root.path(), "damaged", 0);
        let log = writer.dir().join(LOG);
        let mut lengths = Vec::new();
        for k in 0..90 {
            writer
                .write(Topic::FrameSet, k as f64 / 30.0, &set(k, k))
                .unwrap_or_else(|e| panic!("write: {e}"));
            if k % 10 == 9 {
                writer.sync().unwrap_or_else(|e| panic!("sync: {e}"));
                lengths.push(std::fs::metadata(&log).map(|m| m.len()).unwrap_or(0));
            }
        }
        writer
            .finish(EpisodeStatus::Complete, None, Vec::new())
            .unwrap_or_else(|e| panic!("finish: {e}"));
        let dir = root.path().join("damaged");
        assert_eq!(
            Episode::load(&dir)
                .unwrap_or_else(|e| panic!("whole: {e}"))
                .frame_sets
                .len(),
            90
        );
        // Cut in the middle of the fifth chunk: 40 frame-sets before it are intact.
        let file = std::fs::OpenOptions::new()
            .write(true)
            .open(&log)
            .unwrap_or_else(|e| panic!("open: {e}"));
        file.set_len((lengths[3] + lengths[4]) / 2)
            .unwrap_or_else(|e| panic!("cut: {e}"));
        let Err(error) = Episode::load(&dir) else {
            panic!("a cut log was read as whole")
        };
        let text = error.to_string();
        assert!(matches!(error, EpisodeError::Damaged(_)), "{text}");
        assert!(text.contains(&*log.to_string_lossy()), "{text}");
        assert!(
            text.contains("40 of its 90 frame-sets read (50 lost)"),
            "{text}"
        );
        assert!(text.contains("--accept-damaged"), "{text}");
        let episode =
            Episode::load_with(&dir, Damaged::Accept).unwrap_or_else(|e| panic!("accepted: {e}"));
        assert_eq!(episode.frame_sets.len(), 40);
        assert_eq!(episode.damage.as_ref().and_then(LogDamage::lost), Some(50));
        // Cut exactly after a chunk: a log without its summary, fewer frame-sets than counted.
        file.set_len(lengths[2])
            .unwrap_or_else(|e| panic!("cut: {e}"));
        let Err(error) = Episode::load(&dir) else {
            panic!("a log cut at a chunk was read as whole")
        };
        assert!(
            error.to_string().contains("30 of its 90 frame-sets read"),
            "{error}"
        );
        // An unfinished episode (its recorder killed) is refused too, naming the recovery.
        let unfinished = written(root.path(), "unfinished", 5);
        let dir = unfinished.dir().to_owned();
        unfinished.crash();
        let Err(error) = Episode::load(&dir) else {
            panic!("an unfinished episode was read as whole")
        };
        assert!(error.to_string().contains("rig record mocap"), "{error}");
    }

    #[test]
    fn a_damaged_episode_json_is_skipped_and_left_as_it_is() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        written(root.path(), "good", 2)
            .finish(EpisodeStatus::Complete, None, Vec::new())
            .unwrap_or_else(|e| panic!("finish: {e}"));
        let bad = root.path().join("bad");
        std::fs::create_dir(&bad).unwrap_or_else(|e| panic!("{e}"));
        std::fs::write(bad.join(META), "{\"name\": \"bad\", trunc")
            .unwrap_or_else(|e| panic!("{e}"));
        let found = scan_all(root.path()).unwrap_or_else(|e| panic!("scan: {e}"));
        assert_eq!(found.episodes.len(), 1);
        assert_eq!(found.skipped.len(), 1);
        assert!(
            found.skipped[0]
                .to_string()
                .contains(&*bad.join(META).to_string_lossy()),
            "{}",
            found.skipped[0]
        );
        let recoveries = recover_all(root.path()).unwrap_or_else(|e| panic!("recover: {e}"));
        assert_eq!(recoveries.skipped.len(), 1);
        assert_eq!(
            std::fs::read_to_string(bad.join(META)).unwrap_or_default(),
            "{\"name\": \"bad\", trunc"
        );
    }

    /// A video that nothing decodes from, and a log that cannot be rewritten, are kept as they
    /// are: recovery never replaces data with less of it.
    #[test]
    fn recovery_keeps_a_video_it_cannot_better() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut writer = written(root.path(), "undecodable", 3);
        writer.sync().unwrap_or_else(|e| panic!("sync: {e}"));
        let dir = writer.dir().to_owned();
        writer.crash();
        let video = video_path(&dir, "cam00");
        std::fs::write(&video, b"RIFF and then garbage").unwrap_or_else(|e| panic!("{e}"));
        let recovery = recover(&dir).unwrap_or_else(|e| panic!("recover: {e}"));
        assert_eq!(
            std::fs::read(&video).unwrap_or_default(),
            b"RIFF and then garbage"
        );
        assert_eq!(recovery.kept.len(), 1, "{recovery:?}");
        assert!(recovery.kept[0].contains("kept as it is"), "{recovery:?}");
        // The log no longer refers to frames that do not decode.
        assert_eq!(recovery.video_frames[0], ("cam00".to_owned(), 0, 3));
        let episode = Episode::load(&dir).unwrap_or_else(|e| panic!("load: {e}"));
        assert!(episode.frame_sets.iter().all(|s| s.frames[0].is_none()));
        assert!(
            episode
                .meta
                .notes
                .iter()
                .any(|n| n.contains("kept as it is")),
            "{:?}",
            episode.meta.notes
        );
        assert!(!dir.join("cam00.recovered.avi").exists());
    }
}
