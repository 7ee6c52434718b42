//! A capture described by its files and devices ([`CaptureSetup`]), opened into a [`Pipeline`]:
//! the calibration and the objects' models loaded ([`Models`]), every camera's source opened
//! (a device, or a folder of images replayed in step or in real time), and the clock chosen
//! (the trigger box, in-step folder replay, or free-running cameras). The rig file (`rig`)
//! checks its values and builds one; every error names the file the setup came from.

use std::path::{Path, PathBuf};
use std::time::Duration;

use calibration::camera::Camera;
pub use calibration::roi::RoiOptions;
use calibration::tracking::{ObjectModel, TrackerOptions};
use drivers::capture::{Device, DeviceSettings, FolderSource, FrameSource, VideoCaptureSource};
use drivers::glove::SourceFilter;
use drivers::glove::hands::PositionUnits;

use crate::pipeline::{CameraInput, Clock, GloveInput, Pipeline};
use crate::{Error, Result};

/// How cameras that replay folders of images are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Replay {
    /// Image k of every folder is frame-set k, as fast as the machine allows.
    #[default]
    InStep,
    /// Each folder at the setup's fps, grouped by timestamp like live cameras.
    Realtime,
}

/// One camera of a setup: its name in the calibration, its source and the device's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSetup {
    /// The camera's name, as in the calibration.
    pub name: String,
    /// A V4L2 index, device path, video file, RTSP URL or GStreamer pipeline, or
    /// `folder:<dir>` (relative to [`CaptureSetup::base`] unless absolute) of images.
    pub source: String,
    /// The image width asked of the device, pixels.
    pub width: Option<u32>,
    /// The image height asked of the device, pixels.
    pub height: Option<u32>,
    /// The exposure asked of the device, in the backend's units.
    pub exposure: Option<f64>,
    /// Whether the device waits for the trigger box's pulse.
    pub external_trigger: Option<bool>,
}

/// The MVN stream a setup receives its hand from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GloveStream {
    /// This machine's address the stream arrives on.
    pub address: std::net::SocketAddr,
    /// How the stream's positions are to be read.
    pub units: PositionUnits,
    /// The senders accepted (the MVN host).
    pub source: SourceFilter,
}

/// A capture as its files describe it; [`CaptureSetup::open`] opens it. The values are the
/// caller's to check (the rig file checks its own before it builds one).
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureSetup {
    /// What the setup came from (the rig file), named first in every error.
    pub source: String,
    /// The folder relative paths are resolved against.
    pub base: PathBuf,
    /// The calibration file (aniposelib), as the setup gives it.
    pub calibration: PathBuf,
    /// The objects' model files, as the setup gives them; the first is the task's object.
    pub objects: Vec<PathBuf>,
    /// The task; `None`: "handle the" and the first object's name.
    pub task: Option<String>,
    /// The frame rate, Hz.
    pub fps: f64,
    /// Free-running frames within this are one frame-set; `None`: a third of a frame.
    pub sync_tolerance: Option<Duration>,
    /// How folder replays are paced.
    pub replay: Replay,
    /// The trigger box's serial port; `None`: free-running cameras, software sync.
    pub trigger: Option<String>,
    /// The cameras, in order.
    pub cameras: Vec<CameraSetup>,
    /// Where the hand comes from; `None`: no hand.
    pub glove: Option<GloveStream>,
    /// Where the cameras' markers are searched for (around the tracked ones, the whole frame
    /// at intervals).
    pub detection: RoiOptions,
}

/// The calibrated cameras and the tracked objects' models of a setup, every object on one
/// marker dictionary.
#[derive(Debug, Clone)]
pub struct Models {
    /// Every camera of the calibration file.
    pub calibrated: Vec<Camera>,
    /// The objects, in the setup's order.
    pub objects: Vec<ObjectModel>,
}

impl Models {
    /// Loads the calibration and the objects' models named by `file` (relative paths from
    /// `base`), checking each path is given and every object uses the first one's dictionary.
    pub fn load(file: &str, base: &Path, calibration: &Path, objects: &[PathBuf]) -> Result<Self> {
        let file = file.to_owned();
        if calibration.as_os_str().is_empty() {
            return Err(Error::CalibrationEmpty { file });
        }
        if let Some(index) = objects.iter().position(|o| o.as_os_str().is_empty()) {
            return Err(Error::ObjectPathEmpty { file, index });
        }
        let (calibrated, _) =
            calibration::aniposelib::load(&resolve(base, calibration)).map_err(|source| {
                Error::CalibrationFile {
                    file: file.clone(),
                    path: calibration.to_owned(),
                    source: Box::new(source),
                }
            })?;
        let objects = objects
            .iter()
            .enumerate()
            .map(|(index, o)| {
                ObjectModel::load(&resolve(base, o)).map_err(|source| Error::ObjectFile {
                    file: file.clone(),
                    index,
                    path: o.clone(),
                    source: Box::new(source),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        if let Some(other) = objects
            .iter()
            .find(|o| o.dictionary != objects[0].dictionary)
        {
            return Err(Error::MixedDictionaries {
                file,
                first: objects[0].name.clone(),
                first_dictionary: objects[0].dictionary,
                other: other.name.clone(),
                other_dictionary: other.dictionary,
            });
        }
        Ok(Self {
            calibrated,
            objects,
        })
    }
}

impl CaptureSetup {
    /// The capture, its models loaded and its sources opened. `seconds` bounds it (`None`:
    /// until the sources end or the operator stops it).
    pub fn open(&self, seconds: Option<f64>) -> Result<Pipeline> {
        let models = Models::load(&self.source, &self.base, &self.calibration, &self.objects)?;
        self.open_with(models, seconds)
    }

    /// The capture of `models` (loaded by [`Models::load`] from this setup's files), its
    /// cameras opened in order.
    pub fn open_with(&self, models: Models, seconds: Option<f64>) -> Result<Pipeline> {
        if self.cameras.is_empty() || models.objects.is_empty() {
            return Err(Error::NothingToCapture {
                cameras: self.cameras.len(),
                objects: models.objects.len(),
            });
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(Error::SetupFps {
                file: self.source.clone(),
                fps: self.fps,
            });
        }
        let (cameras, replay) = self.open_cameras(&models.calibrated)?;
        let frames = seconds.map(|s| (s * self.fps).round().max(1.0) as u64);
        let clock = self.clock(frames, replay);
        let glove = match self.glove {
            None => GloveInput::None,
            Some(g) => GloveInput::Receive {
                address: g.address,
                units: g.units,
                source: g.source,
            },
        };
        let objects = models.objects;
        Ok(Pipeline {
            cameras,
            task: self
                .task
                .clone()
                .unwrap_or_else(|| format!("handle the {}", objects[0].name)),
            objects,
            truth: None,
            clock,
            glove,
            fps: self.fps,
            queue_depth: 2,
            view: None,
            t_world_pelvis: None,
            kind: episode::EpisodeKind::Mocap,
            tracker: TrackerOptions::default(),
            detection: self.detection,
            robot: None,
        })
    }

    /// Every camera's source opened, each with its calibration; and the shortest folder replay
    /// when every camera replays a folder.
    fn open_cameras(&self, calibrated: &[Camera]) -> Result<(Vec<CameraInput>, Option<usize>)> {
        let mut cameras = Vec::new();
        let mut replay: Option<usize> = Some(usize::MAX);
        for c in &self.cameras {
            let camera = calibrated
                .iter()
                .find(|k| k.name == c.name)
                .cloned()
                .ok_or_else(|| Error::CameraNotCalibrated {
                    file: self.source.clone(),
                    camera: c.name.clone(),
                    calibration: self.calibration.clone(),
                    calibrated: calibrated.iter().map(|k| k.name.clone()).collect(),
                })?;
            let source: Box<dyn FrameSource> = match c.source.strip_prefix("folder:") {
                Some(dir) => {
                    let folder = FolderSource::open(
                        &c.name,
                        &resolve(&self.base, Path::new(dir)),
                        self.fps,
                    )?;
                    replay = replay.map(|n| n.min(folder.len()));
                    match self.replay {
                        Replay::Realtime => Box::new(folder.paced()),
                        Replay::InStep => Box::new(folder),
                    }
                }
                None => {
                    replay = None;
                    Box::new(open_device(c, self.fps)?)
                }
            };
            cameras.push(CameraInput { camera, source });
        }
        Ok((cameras, replay))
    }

    /// What paces the capture: the trigger box, in-step folder replay, or free-running cameras.
    fn clock(&self, frames: Option<u64>, replay: Option<usize>) -> Clock {
        let fps = self.fps;
        match (&self.trigger, replay) {
            // Folders recorded together replay in step: image k of every camera is one frame-set.
            (None, Some(shortest)) if self.replay == Replay::InStep => Clock::Stepped {
                pulses: frames.unwrap_or(u64::MAX).min(shortest as u64),
            },
            (Some(port), _) => Clock::Trigger {
                port: port.clone(),
                fps,
                pulses: frames,
            },
            (None, _) => Clock::FreeRun {
                tolerance: self
                    .sync_tolerance
                    .unwrap_or_else(|| Duration::from_secs_f64(1000.0 / fps / 3.0 / 1000.0)),
                frames,
            },
        }
    }
}

/// A path of the setup, relative to `base` unless absolute.
fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_owned()
    } else {
        base.join(p)
    }
}

/// A camera device (V4L2 index, path or URL) opened with its settings; what the backend refused
/// is logged.
fn open_device(c: &CameraSetup, fps: f64) -> Result<VideoCaptureSource> {
    let device = match c.source.parse::<i32>() {
        Ok(index) => Device::Index(index),
        Err(_) => Device::Url(c.source.clone()),
    };
    let settings = DeviceSettings {
        width: c.width,
        height: c.height,
        fps: Some(fps),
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
    Ok(source)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup(base: &Path) -> CaptureSetup {
        CaptureSetup {
            source: "rig.toml".into(),
            base: base.to_owned(),
            calibration: "calibration.toml".into(),
            objects: vec!["cube.toml".into()],
            task: None,
            fps: 30.0,
            sync_tolerance: None,
            replay: Replay::InStep,
            trigger: None,
            cameras: vec![CameraSetup {
                name: "cam00".into(),
                source: "folder:images".into(),
                width: None,
                height: None,
                exposure: None,
                external_trigger: None,
            }],
            glove: None,
            detection: RoiOptions::default(),
        }
    }

    #[test]
    fn an_empty_calibration_path_is_refused_naming_the_file() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let mut s = setup(dir.path());
        s.calibration = PathBuf::new();
        let message = s
            .open(None)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert_eq!(
            message,
            "rig.toml: calibration is empty: the calibration file from `rig calibrate cameras`"
        );
    }

    #[test]
    fn a_missing_calibration_file_names_the_key_and_the_cause() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let error = setup(dir.path()).open(None).err();
        let Some(Error::CalibrationFile { file, path, .. }) = error else {
            panic!("{error:?}");
        };
        assert_eq!(
            (file.as_str(), path.as_path()),
            ("rig.toml", Path::new("calibration.toml"))
        );
    }

    #[test]
    fn a_default_tolerance_is_a_third_of_a_frame() {
        let s = setup(Path::new("."));
        let Clock::FreeRun { tolerance, frames } = s.clock(Some(30), None) else {
            panic!("not free-running");
        };
        assert_eq!(frames, Some(30));
        assert!((tolerance.as_secs_f64() - 1.0 / 90.0).abs() < 1e-9);
    }
}
