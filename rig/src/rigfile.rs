//! The rig file: which cameras, trigger box, glove stream, calibration and objects a capture on
//! real hardware uses (`rig capture --config`, `rig record mocap --config`).
//!
//! ```toml
//! calibration = "calibration.toml"           # from `rig calibrate cameras` (aniposelib)
//! objects = ["objects/bottle.toml"]          # tracked; the first is the task's object (O)
//! task = "pick up the bottle"
//! fps = 30.0
//!
//! [trigger]                                  # without it: free-running cameras, software sync
//! port = "/dev/ttyACM0"
//!
//! [glove]                                    # the MVN stream; without it: no hand
//! listen = "192.168.1.10:9763"               # this machine's address on the rig's network
//! source = "192.168.1.20"                    # the MVN host (IP or IP:port): required, other
//!                                            # senders are dropped
//! units = "auto"                             # auto, metres or centimetres
//!
//! [[cameras]]
//! name = "cam00"                             # as in the calibration
//! source = "0"                               # V4L2 index, device path, video file, RTSP URL,
//!                                            # GStreamer pipeline, or folder:<dir> of images
//! width = 1280
//! height = 800
//! exposure = 50                              # backend units
//! external_trigger = true
//! ```
//!
//! Relative paths are relative to the rig file. Without a `[trigger]`, frames are grouped by
//! timestamp within `sync_tolerance_ms` (default: a third of a frame), except when every camera
//! replays a folder: then image k of every folder is frame-set k (`replay = "realtime"` replays
//! each folder at `fps` and groups by timestamp, as live cameras).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use drivers::capture::{Device, DeviceSettings, FolderSource, FrameSource, VideoCaptureSource};
use serde::Deserialize;

use capture::{CameraInput, Clock, GloveInput, Pipeline};
use teleop::devices::{GloveSection, glove_source, glove_units};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    calibration: PathBuf,
    objects: Vec<PathBuf>,
    #[serde(default)]
    task: Option<String>,
    fps: f64,
    #[serde(default)]
    sync_tolerance_ms: Option<f64>,
    /// Folder replays: "in-step" (image k of every folder is frame-set k, as fast as the machine
    /// allows) or "realtime" (each folder at `fps`, grouped by timestamp like live cameras).
    #[serde(default)]
    replay: Option<String>,
    #[serde(default)]
    trigger: Option<TriggerSection>,
    #[serde(default)]
    glove: Option<GloveSection>,
    cameras: Vec<CameraSection>,
    /// The robot's sections, read by `teleop::devices` (teleop, replay).
    #[serde(default, rename = "arm")]
    _arm: Option<toml::Table>,
    #[serde(default, rename = "hand")]
    _hand: Option<toml::Table>,
    /// The deadman pendant, read by `rig teleop` / `rig record teleop`.
    #[serde(default, rename = "deadman")]
    _deadman: Option<toml::Table>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TriggerSection {
    port: String,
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

/// A capture described by a rig file. `seconds` bounds it (`None`: until the sources end or the
/// operator stops it).
pub fn load(path: &Path, seconds: Option<f64>) -> anyhow::Result<Pipeline> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the rig file {}", path.display()))?;
    let file: RigFile = toml::from_str(&text)
        .with_context(|| format!("the rig file {} is not valid", path.display()))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let resolve = |p: &Path| {
        if p.is_absolute() {
            p.to_owned()
        } else {
            base.join(p)
        }
    };
    let what = path.display();
    check_values(&file, &what.to_string(), seconds)?;
    if file.cameras.is_empty() {
        bail!("{what}: no [[cameras]]");
    }
    if file.objects.is_empty() {
        bail!("{what}: no objects to track");
    }
    // The glove's settings are checked before any camera opens.
    let glove = match &file.glove {
        None => GloveInput::None,
        Some(g) => GloveInput::Receive {
            address: g.listen,
            units: glove_units(g.units.as_deref(), &what.to_string())?,
            source: glove_source(g, &what.to_string())?,
        },
    };
    if file.calibration.as_os_str().is_empty() {
        bail!("{what}: calibration is empty: the calibration file from `rig calibrate cameras`");
    }
    if let Some(k) = file.objects.iter().position(|o| o.as_os_str().is_empty()) {
        bail!("{what}: objects[{k}] is empty: an object model file");
    }
    let (calibrated, _) = calibration::aniposelib::load(&resolve(&file.calibration))
        .with_context(|| format!("{what}: calibration = {:?}", file.calibration))?;
    let objects = file
        .objects
        .iter()
        .enumerate()
        .map(|(k, o)| {
            calibration::tracking::ObjectModel::load(&resolve(o))
                .with_context(|| format!("{what}: objects[{k}] = {o:?}"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    if let Some(other) = objects
        .iter()
        .find(|o| o.dictionary != objects[0].dictionary)
    {
        bail!(
            "{what}: every object must use one marker dictionary ({} uses {}, {} uses {})",
            objects[0].name,
            objects[0].dictionary.name(),
            other.name,
            other.dictionary.name()
        );
    }
    let mut cameras = Vec::new();
    // The shortest folder replay, when every camera replays a folder.
    let mut replay: Option<usize> = Some(usize::MAX);
    let realtime = match file.replay.as_deref().unwrap_or("in-step") {
        "in-step" => false,
        "realtime" => true,
        other => bail!("{what}: replay {other:?}: in-step or realtime"),
    };
    for c in &file.cameras {
        let camera = calibrated
            .iter()
            .find(|k| k.name == c.name)
            .cloned()
            .with_context(|| {
                format!(
                    "{what}: camera {} is not in the calibration {} (it has {})",
                    c.name,
                    file.calibration.display(),
                    calibrated
                        .iter()
                        .map(|k| k.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })?;
        let source: Box<dyn FrameSource> = match c.source.strip_prefix("folder:") {
            Some(dir) => {
                let folder = FolderSource::open(&c.name, &resolve(Path::new(dir)), file.fps)?;
                replay = replay.map(|n| n.min(folder.len()));
                if realtime {
                    Box::new(folder.paced())
                } else {
                    Box::new(folder)
                }
            }
            None => {
                replay = None;
                let device = match c.source.parse::<i32>() {
                    Ok(index) => Device::Index(index),
                    Err(_) => Device::Url(c.source.clone()),
                };
                let settings = DeviceSettings {
                    width: c.width,
                    height: c.height,
                    fps: Some(file.fps),
                    exposure: c.exposure,
                    external_trigger: c.external_trigger,
                };
                let source = VideoCaptureSource::open(&c.name, &device, &settings)?;
                if !source.refused().is_empty() {
                    tracing::warn!(
                        "camera {}: the backend refused {}",
                        c.name,
                        source.refused().join(", ")
                    );
                }
                Box::new(source)
            }
        };
        cameras.push(CameraInput { camera, source });
    }
    let frames = seconds.map(|s| (s * file.fps).round().max(1.0) as u64);
    let clock = match (&file.trigger, replay) {
        // Folders recorded together replay in step: image k of every camera is one frame-set.
        (None, Some(shortest)) if !realtime => Clock::Stepped {
            pulses: frames.unwrap_or(u64::MAX).min(shortest as u64),
        },
        (Some(t), _) => Clock::Trigger {
            port: t.port.clone(),
            fps: file.fps,
            pulses: frames,
        },
        (None, _) => Clock::FreeRun {
            tolerance: Duration::from_secs_f64(
                file.sync_tolerance_ms.unwrap_or(1000.0 / file.fps / 3.0) / 1000.0,
            ),
            frames,
        },
    };
    Ok(Pipeline {
        cameras,
        task: file
            .task
            .unwrap_or_else(|| format!("handle the {}", objects[0].name)),
        objects,
        truth: None,
        clock,
        glove,
        fps: file.fps,
        queue_depth: 2,
        view: None,
        t_world_pelvis: None,
        kind: episode::EpisodeKind::Mocap,
        tracker: calibration::tracking::TrackerOptions::default(),
        robot: None,
    })
}

/// The highest camera image side a rig file may ask for, pixels.
const MAX_IMAGE_SIDE: u32 = 8192;

/// The rig file's numbers, checked before anything is opened; each error names the file (`what`)
/// and the key. `seconds` is the capture's length from the command line.
fn check_values(file: &RigFile, what: &str, seconds: Option<f64>) -> anyhow::Result<()> {
    if !(file.fps.is_finite() && file.fps > 0.0 && file.fps <= 240.0) {
        bail!(
            "{what}: fps = {}: must be more than 0 and at most 240",
            file.fps
        );
    }
    if let Some(s) = seconds {
        crate::cli_values::duration(s, &format!("{what}: the capture's seconds"))?;
    }
    // Frames of one set must not be grouped across frames: at most one frame period.
    let frame_ms = 1000.0 / file.fps;
    if let Some(t) = file.sync_tolerance_ms
        && !(t > 0.0 && t <= frame_ms)
    {
        bail!(
            "{what}: sync_tolerance_ms = {t}: must be more than 0 and at most {frame_ms:.1} (one frame at {} fps)",
            file.fps
        );
    }
    if let Some(t) = &file.trigger
        && t.port.trim().is_empty()
    {
        bail!("{what}: [trigger] port is empty: the trigger box's serial port (e.g. /dev/ttyACM0)");
    }
    let mut names = std::collections::HashSet::new();
    for (i, c) in file.cameras.iter().enumerate() {
        if c.name.trim().is_empty() {
            bail!("{what}: [[cameras]] number {}: the name is empty", i + 1);
        }
        if !names.insert(c.name.as_str()) {
            bail!("{what}: camera {}: listed twice in [[cameras]]", c.name);
        }
        for (key, side) in [("width", c.width), ("height", c.height)] {
            if let Some(side) = side
                && !(16..=MAX_IMAGE_SIDE).contains(&side)
            {
                bail!(
                    "{what}: camera {}: {key} = {side}: must be from 16 to {MAX_IMAGE_SIDE} pixels",
                    c.name
                );
            }
        }
        // Backend units: V4L2 counts 100 µs steps (up to 10 s here); some OpenCV backends take
        // log2 seconds, down to -20.
        if let Some(exposure) = c.exposure
            && !(-20.0..=100_000.0).contains(&exposure)
        {
            bail!(
                "{what}: camera {}: exposure = {exposure}: must be between -20 and 100000 (backend units; V4L2: 100 µs steps)",
                c.name
            );
        }
    }
    Ok(())
}
