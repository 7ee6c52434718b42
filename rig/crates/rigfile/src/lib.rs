#![doc = include_str!("../README.md")]

mod error;

pub use error::{Error, MissingKey, Result};

use std::path::{Path, PathBuf};
use std::time::Duration;

use capture::Pipeline;
use capture::setup::{CameraSetup, CaptureSetup, GloveStream, Models, Replay, RoiOptions};
use drivers::allegro::driver::HandConfig;
use drivers::allegro::settings::PdSettings;
use drivers::glove::hands::PositionUnits;
use drivers::realtime::RealtimeConfig;
use drivers::source::SourceFilter;
use drivers::xarm::driver::DriverConfig;
use retarget::robots::HandSide;
use serde::Deserialize;
use teleop::devices::{ArmConfig, GloveConfig, HandBus, HandDevice, Robot, RobotConfig};

/// A rig file, read and parsed; its sections are checked when a command asks for them.
#[derive(Debug)]
pub struct RigFile {
    path: PathBuf,
    sections: Sections,
}

/// Every section of a rig file. The capture's keys are optional here: [`RigFile::capture`]
/// requires them.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Sections {
    #[serde(default)]
    calibration: Option<PathBuf>,
    #[serde(default)]
    objects: Option<Vec<PathBuf>>,
    #[serde(default)]
    task: Option<String>,
    #[serde(default)]
    fps: Option<f64>,
    #[serde(default)]
    sync_tolerance_ms: Option<f64>,
    /// Markers are searched for around the tracked ones, and in the whole frame every this
    /// many frames (1: every frame whole); 10 by default.
    #[serde(default)]
    full_detection_every: Option<u32>,
    /// Folder replays: "in-step" (image k of every folder is frame-set k, as fast as the machine
    /// allows) or "realtime" (each folder at `fps`, grouped by timestamp like live cameras).
    #[serde(default)]
    replay: Option<String>,
    #[serde(default)]
    trigger: Option<TriggerSection>,
    #[serde(default)]
    glove: Option<GloveSection>,
    #[serde(default)]
    cameras: Option<Vec<CameraSection>>,
    #[serde(default)]
    arm: Option<ArmSection>,
    #[serde(default)]
    hand: Option<HandSection>,
    #[serde(default)]
    deadman: Option<DeadmanSection>,
    #[serde(default)]
    realtime: Option<RealtimeSection>,
}

/// The capture's keys, present.
#[derive(Debug)]
struct CaptureKeys<'a> {
    calibration: &'a Path,
    objects: &'a [PathBuf],
    fps: f64,
    cameras: &'a [CameraSection],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TriggerSection {
    port: String,
}

/// `[glove]`: where the MVN stream arrives, and its position units.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GloveSection {
    listen: std::net::SocketAddr,
    /// The MVN host: an IP or IP:port. Required: datagrams from anywhere else are dropped.
    #[serde(default)]
    source: Option<String>,
    #[serde(default)]
    units: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraSection {
    name: String,
    source: String,
    #[serde(default)]
    width: Option<u32>,
    #[serde(default)]
    height: Option<u32>,
    #[serde(default)]
    exposure: Option<f64>,
    #[serde(default)]
    external_trigger: Option<bool>,
}

impl CameraSection {
    /// The camera as the capture's setup takes it.
    fn setup(&self) -> CameraSetup {
        CameraSetup {
            name: self.name.clone(),
            source: self.source.clone(),
            width: self.width,
            height: self.height,
            exposure: self.exposure,
            external_trigger: self.external_trigger,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmSection {
    host: std::net::IpAddr,
    #[serde(default)]
    command_port: Option<u16>,
    #[serde(default)]
    real_time_port: Option<u16>,
    #[serde(default)]
    tcp_offset: Option<[f64; 6]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct HandSection {
    can: String,
    #[serde(default)]
    side: Option<String>,
    /// The PD gains: a vendor preset's name (`drivers::allegro::gains::GainPreset`).
    #[serde(default)]
    gains: Option<String>,
    /// 16 proportional gains (duty per rad, CAN order) replacing the preset's.
    #[serde(default)]
    kp: Option<Vec<f64>>,
    /// 16 derivative gains (duty per rad/s, CAN order) replacing the preset's.
    #[serde(default)]
    kd: Option<Vec<f64>>,
    /// A clamp of the position error before the P term, rad (none: the vendor's law).
    #[serde(default)]
    max_error: Option<f64>,
}

/// The driver's settings for `side` with `[hand]`'s PD settings applied, checked once (`what`
/// names the file in the errors).
fn hand_config(hand: &HandSection, side: HandSide, what: &str) -> Result<HandConfig> {
    let pd = PdSettings {
        gains: hand.gains.clone(),
        kp: hand.kp.clone(),
        kd: hand.kd.clone(),
        max_error: hand.max_error,
    };
    pd.apply(HandConfig::default_for(side))
        .map_err(|e| Error::invalid(format!("{what}: [hand] {e}")))
}

/// `[deadman]`: the pendant of a real rig.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeadmanSection {
    pub listen: std::net::SocketAddr,
    pub source: String,
    /// Relative to the rig file once read ([`RigFile::deadman`]).
    pub key_file: PathBuf,
}

/// `[realtime]`: how the control threads are scheduled (docs/realtime.md).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RealtimeSection {
    /// SCHED_FIFO for the control threads (false: SCHED_OTHER).
    #[serde(default = "yes")]
    enabled: bool,
    /// The PD loop's priority, 4–98; the other control threads run up to 3 below.
    #[serde(default)]
    priority: Option<u8>,
    /// mlockall once the first control thread is promoted.
    #[serde(default = "yes")]
    lock_memory: bool,
}

fn yes() -> bool {
    true
}

/// A capture described by the rig file at `path` ([`RigFile::read`], then [`RigFile::capture`]).
pub fn load(path: &Path, seconds: Option<f64>) -> Result<Pipeline> {
    RigFile::read(path)?.capture(seconds)
}

/// The robot of the rig file at `path`, connected ([`RigFile::robot`], then [`Robot::open`]).
pub fn open_robot(path: &Path, glove: bool) -> Result<Robot> {
    Ok(Robot::open(&RigFile::read(path)?.robot(glove)?)?)
}

/// The joints of the rig file's arm at `path`, read without a command that changes the
/// controller ([`RigFile::arm`], then [`Robot::read_arm`]).
pub fn read_arm(path: &Path) -> Result<teleop::devices::ArmReading> {
    let (file, arm) = RigFile::read(path)?.arm()?;
    Ok(Robot::read_arm(&file, &arm)?)
}

impl RigFile {
    /// Reads and parses the rig file at `path` (the errors name it).
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Read {
            path: path.to_owned(),
            source,
        })?;
        let sections = toml::from_str(&text).map_err(|source| Error::Parse {
            path: path.to_owned(),
            source: Box::new(source),
        })?;
        Ok(Self {
            path: path.to_owned(),
            sections,
        })
    }

    /// The file's name, as the errors give it.
    fn what(&self) -> String {
        self.path.display().to_string()
    }

    /// A path of the file, relative to the file's folder unless absolute.
    fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_owned()
        } else {
            self.path.parent().unwrap_or(Path::new(".")).join(p)
        }
    }

    /// `[deadman]`, its key file resolved, if the file has one.
    pub fn deadman(&self) -> Option<DeadmanSection> {
        self.sections.deadman.as_ref().map(|d| DeadmanSection {
            listen: d.listen,
            source: d.source.clone(),
            key_file: self.resolve(&d.key_file),
        })
    }

    /// `[realtime]`, checked (the default when the file has none).
    pub fn realtime(&self) -> Result<RealtimeConfig> {
        let Some(r) = &self.sections.realtime else {
            return Ok(RealtimeConfig::default());
        };
        let config = RealtimeConfig {
            enabled: r.enabled,
            priority: r.priority.unwrap_or(RealtimeConfig::default().priority),
            lock_memory: r.lock_memory,
        };
        config.check().map_err(|source| Error::Realtime {
            file: self.what(),
            source,
        })?;
        Ok(config)
    }

    /// The capture's required keys, or the error naming the first one missing.
    fn capture_keys(&self) -> Result<CaptureKeys<'_>> {
        let s = &self.sections;
        let missing = |key: &'static str| Error::Missing {
            file: self.what(),
            source: MissingKey(key),
        };
        Ok(CaptureKeys {
            calibration: s
                .calibration
                .as_deref()
                .ok_or_else(|| missing("calibration"))?,
            objects: s.objects.as_deref().ok_or_else(|| missing("objects"))?,
            fps: s.fps.ok_or_else(|| missing("fps"))?,
            cameras: s.cameras.as_deref().ok_or_else(|| missing("cameras"))?,
        })
    }

    /// The capture the file describes, its sources opened. `seconds` bounds it (`None`: until
    /// the sources end or the operator stops it).
    pub fn capture(&self, seconds: Option<f64>) -> Result<Pipeline> {
        let keys = self.capture_keys()?;
        let what = self.what();
        check_values(&self.sections, &keys, &what, seconds)?;
        if keys.cameras.is_empty() {
            return Err(Error::invalid(format!("{what}: no [[cameras]]")));
        }
        if keys.objects.is_empty() {
            return Err(Error::invalid(format!("{what}: no objects to track")));
        }
        // The glove's settings are checked before any camera opens.
        let glove = match &self.sections.glove {
            None => None,
            Some(g) => {
                let g = glove_config(g, &what)?;
                Some(GloveStream {
                    address: g.listen,
                    units: g.units,
                    source: g.source,
                })
            }
        };
        let base = self.path.parent().unwrap_or(Path::new("."));
        // The models load before the replay mode is checked, the cameras open after it.
        let models = Models::load(&what, base, keys.calibration, keys.objects)?;
        let replay = match self.sections.replay.as_deref().unwrap_or("in-step") {
            "in-step" => Replay::InStep,
            "realtime" => Replay::Realtime,
            other => {
                return Err(Error::invalid(format!(
                    "{what}: replay {other:?}: in-step or realtime"
                )));
            }
        };
        let setup = CaptureSetup {
            source: what,
            base: base.to_owned(),
            calibration: keys.calibration.to_owned(),
            objects: keys.objects.to_vec(),
            task: self.sections.task.clone(),
            fps: keys.fps,
            sync_tolerance: self
                .sections
                .sync_tolerance_ms
                .map(|t| Duration::from_secs_f64(t / 1000.0)),
            replay,
            trigger: self.sections.trigger.as_ref().map(|t| t.port.clone()),
            cameras: keys.cameras.iter().map(CameraSection::setup).collect(),
            glove,
            detection: RoiOptions {
                full_every: self
                    .sections
                    .full_detection_every
                    .unwrap_or(RoiOptions::default().full_every),
                ..RoiOptions::default()
            },
        };
        Ok(setup.open_with(models, seconds)?)
    }

    /// The robot's sections checked (`[arm]`, `[hand]`, and `[glove]` when `glove`), in the
    /// order an operator fixes them; nothing connects.
    pub fn robot(&self, glove: bool) -> Result<RobotConfig> {
        let what = self.what();
        let arm_section = self.arm_section()?;
        let hand_section = self.sections.hand.as_ref().ok_or_else(|| {
            Error::invalid(format!(
                "{what} has no [hand] section (can = the interface)"
            ))
        })?;
        let side = match hand_section.side.as_deref().unwrap_or("right") {
            "right" => HandSide::Right,
            "left" => HandSide::Left,
            other => {
                return Err(Error::invalid(format!(
                    "{what}: [hand] side {other:?}: right or left"
                )));
            }
        };
        // The hand's PD settings and the arm's are checked before anything connects.
        let hand_config = hand_config(hand_section, side, &what)?;
        let arm = arm_config(arm_section, &what)?;
        if hand_section.can.trim().is_empty() {
            return Err(Error::invalid(format!(
                "{what}: [hand] can is empty: the SocketCAN interface (e.g. \"can0\") or \"emulated\""
            )));
        }
        let bus = if hand_section.can == "emulated" {
            HandBus::Emulated
        } else {
            HandBus::SocketCan(hand_section.can.clone())
        };
        // The glove's settings are checked before anything connects.
        let glove = match (glove, &self.sections.glove) {
            (false, _) => None,
            (true, None) => {
                return Err(Error::invalid(format!(
                    "{what} has no [glove] section (listen = the MVN stream's address)"
                )));
            }
            (true, Some(g)) => Some(glove_config(g, &what)?),
        };
        Ok(RobotConfig {
            file: what,
            arm,
            hand: HandDevice {
                bus,
                side,
                config: hand_config,
            },
            glove,
        })
    }

    /// `[arm]` checked, for the read-only connection of `rig replay --dry-run`.
    pub fn arm(&self) -> Result<(String, ArmConfig)> {
        let what = self.what();
        let arm = arm_config(self.arm_section()?, &what)?;
        Ok((what, arm))
    }

    /// `[arm]`, or the error saying the file has none.
    fn arm_section(&self) -> Result<&ArmSection> {
        self.sections.arm.as_ref().ok_or_else(|| {
            Error::invalid(format!(
                "{} has no [arm] section (host = the xArm's address)",
                self.what()
            ))
        })
    }
}

/// `[arm]` checked: the driver settings and the TCP offset, every value named on failure.
fn arm_config(arm: &ArmSection, what: &str) -> Result<ArmConfig> {
    for (key, port) in [
        ("command_port", arm.command_port),
        ("real_time_port", arm.real_time_port),
    ] {
        if port == Some(0) {
            return Err(Error::invalid(format!(
                "{what}: [arm] {key} = 0: a port is 1 to 65535"
            )));
        }
    }
    if arm.host.is_unspecified() || arm.host.is_multicast() {
        return Err(Error::invalid(format!(
            "{what}: [arm] host = {}: the controller's own address",
            arm.host
        )));
    }
    let tcp_offset = match arm.tcp_offset {
        None => None,
        Some(v) => Some(
            teleop::devices::tcp_offset(v).map_err(|e| Error::TcpOffset {
                key: format!(
                    "{what}: [arm] tcp_offset = [{}]",
                    v.map(|x| x.to_string()).join(", ")
                ),
                source: Box::new(e),
            })?,
        ),
    };
    let defaults = DriverConfig::default();
    let driver = DriverConfig {
        host: arm.host,
        command_port: arm.command_port.unwrap_or(defaults.command_port),
        real_time_port: arm.real_time_port.unwrap_or(defaults.real_time_port),
        ..defaults
    };
    Ok(ArmConfig { driver, tcp_offset })
}

/// `[glove]` checked: its units, and its source, required so that only the rig's MVN host
/// drives it (`what` names the file in the errors).
fn glove_config(glove: &GloveSection, what: &str) -> Result<GloveConfig> {
    let units = match glove.units.as_deref().unwrap_or("auto") {
        "auto" => PositionUnits::Auto,
        "metres" | "meters" | "m" => PositionUnits::Metres,
        "centimetres" | "centimeters" | "cm" => PositionUnits::Centimetres,
        other => {
            return Err(Error::invalid(format!(
                "{what}: glove units {other:?}: auto, metres or centimetres"
            )));
        }
    };
    let source = glove.source.as_deref().ok_or_else(|| {
        Error::invalid(format!(
            "{what}: [glove] source is required: the MVN host's address (e.g. source = \"192.168.1.20\"); datagrams from any other sender are dropped"
        ))
    })?;
    let source: SourceFilter = source.parse().map_err(|e| Error::GloveSource {
        key: format!("{what}: [glove] source = {source:?}"),
        source: e,
    })?;
    Ok(GloveConfig {
        listen: glove.listen,
        units,
        source,
    })
}

/// The highest camera image side a rig file may ask for, pixels.
const MAX_IMAGE_SIDE: u32 = 8192;

/// The rig file's numbers, checked before anything is opened; each error names the file (`what`)
/// and the key. `seconds` is the capture's length from the command line.
fn check_values(
    file: &Sections,
    keys: &CaptureKeys<'_>,
    what: &str,
    seconds: Option<f64>,
) -> Result<()> {
    let fps = keys.fps;
    if !(fps.is_finite() && fps > 0.0 && fps <= 240.0) {
        return Err(Error::invalid(format!(
            "{what}: fps = {}: must be more than 0 and at most 240",
            fps
        )));
    }
    if let Some(s) = seconds {
        // As the command line's --seconds: more than 0, at most a day.
        if !(s > 0.0 && s <= 86_400.0) {
            return Err(Error::invalid(format!(
                "{what}: the capture's seconds = {s}: must be more than 0 and at most 86400 s (one day)"
            )));
        }
    }
    // Frames of one set must not be grouped across frames: at most one frame period.
    let frame_ms = 1000.0 / fps;
    if let Some(t) = file.sync_tolerance_ms
        && !(t > 0.0 && t <= frame_ms)
    {
        return Err(Error::invalid(format!(
            "{what}: sync_tolerance_ms = {t}: must be more than 0 and at most {frame_ms:.1} (one frame at {} fps)",
            fps
        )));
    }
    // A new marker is found within this many frames: at most 10 s of them.
    let most = (fps * 10.0).ceil().max(1.0) as u32;
    if let Some(n) = file.full_detection_every
        && !(1..=most).contains(&n)
    {
        return Err(Error::invalid(format!(
            "{what}: full_detection_every = {n}: must be at least 1 (every frame searched whole) and at most {most} (10 s at {fps} fps): a marker that comes into view is found within that many frames"
        )));
    }
    if let Some(t) = &file.trigger
        && t.port.trim().is_empty()
    {
        return Err(Error::invalid(format!(
            "{what}: [trigger] port is empty: the trigger box's serial port (e.g. /dev/ttyACM0)"
        )));
    }
    let mut names = std::collections::HashSet::new();
    for (i, c) in keys.cameras.iter().enumerate() {
        if c.name.trim().is_empty() {
            return Err(Error::invalid(format!(
                "{what}: [[cameras]] number {}: the name is empty",
                i + 1
            )));
        }
        if !names.insert(c.name.as_str()) {
            return Err(Error::invalid(format!(
                "{what}: camera {}: listed twice in [[cameras]]",
                c.name
            )));
        }
        for (key, side) in [("width", c.width), ("height", c.height)] {
            if let Some(side) = side
                && !(16..=MAX_IMAGE_SIDE).contains(&side)
            {
                return Err(Error::invalid(format!(
                    "{what}: camera {}: {key} = {side}: must be from 16 to {MAX_IMAGE_SIDE} pixels",
                    c.name
                )));
            }
        }
        // Backend units: V4L2 counts 100 µs steps (up to 10 s here); some OpenCV backends take
        // log2 seconds, down to -20.
        if let Some(exposure) = c.exposure
            && !(-20.0..=100_000.0).contains(&exposure)
        {
            return Err(Error::invalid(format!(
                "{what}: camera {}: exposure = {exposure}: must be between -20 and 100000 (backend units; V4L2: 100 µs steps)",
                c.name
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The message and its sources joined by ": ", as the rig prints an error.
    fn chain(error: &Error) -> String {
        let mut text = error.to_string();
        let mut next = std::error::Error::source(error);
        while let Some(e) = next {
            text += &format!(": {e}");
            next = e.source();
        }
        text
    }

    fn file(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("rig.toml");
        std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
        (dir, path)
    }

    #[test]
    fn realtime_is_read_checked_and_defaulted() {
        let (_d, path) = file("[realtime]\npriority = 60\nlock_memory = false\n");
        let config = RigFile::read(&path)
            .and_then(|f| f.realtime())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            config,
            RealtimeConfig {
                enabled: true,
                priority: 60,
                lock_memory: false
            }
        );
        let (_d, path) = file("");
        let none = RigFile::read(&path)
            .and_then(|f| f.realtime())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(none, RealtimeConfig::default());
        let (_d, path) = file("[realtime]\nenabled = false\n");
        let off = RigFile::read(&path)
            .and_then(|f| f.realtime())
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(!off.enabled);
        let (_d, path) = file("[realtime]\npriority = 99\n");
        let error = RigFile::read(&path)
            .and_then(|f| f.realtime())
            .err()
            .unwrap_or_else(|| panic!("priority 99 accepted"));
        let text = chain(&error);
        assert!(
            text.starts_with(&format!(
                "the rig file {}: [realtime] priority: realtime priority 99 is out of range",
                path.display()
            )),
            "{text}"
        );
        let (_d, path) = file("[realtime]\npriorty = 60\n");
        let error = RigFile::read(&path)
            .err()
            .unwrap_or_else(|| panic!("a misspelt key accepted"));
        assert!(
            chain(&error).contains("unknown field `priorty`"),
            "{}",
            chain(&error)
        );
    }
}
