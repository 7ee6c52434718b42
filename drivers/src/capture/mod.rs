//! Cameras: frame sources behind one trait (OpenCV `VideoCapture` devices and streams, video and
//! image-folder replay, the synthetic renderer), and frame-set assembly ([`sync`]).

pub mod queue;
pub mod sync;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio;

/// Errors of a camera, naming it.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("camera {camera}: cannot open {source_name}: {detail}")]
    Open {
        camera: String,
        source_name: String,
        detail: String,
    },
    #[error("camera {camera}: {detail}")]
    Read { camera: String, detail: String },
}

/// A frame as a source delivers it.
#[derive(Debug)]
pub struct CapturedFrame {
    /// 8-bit, grey or BGR.
    pub image: Mat,
    /// The source's frame counter, from 0.
    pub sequence: u64,
    /// The device's timestamp (or the replay position), when there is one.
    pub device_time: Option<Duration>,
    pub received: Instant,
}

/// A camera.
pub trait FrameSource: Send {
    /// The camera's name.
    fn camera(&self) -> &str;
    /// The next frame, blocking; `None` at the end of a replay.
    fn next_frame(&mut self) -> Result<Option<CapturedFrame>, CaptureError>;
    /// Trigger pulse `pulse` is about to expose the next frame. A camera on an external trigger
    /// line needs nothing (its next frame is that exposure); a synthetic one renders that instant.
    fn expose(&mut self, pulse: u64) {
        let _ = pulse;
    }
}

/// Where a `VideoCapture` reads from.
#[derive(Debug, Clone, PartialEq)]
pub enum Device {
    /// A V4L2 device index (`/dev/video<N>`).
    Index(i32),
    /// A device path, a video file, an RTSP URL or a GStreamer pipeline (`... ! appsink`).
    Url(String),
}

/// Settings requested from a device; each is applied where the backend allows, and the ones it
/// refuses are listed by [`VideoCaptureSource::refused`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DeviceSettings {
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub fps: Option<f64>,
    /// Backend units (V4L2: 100 µs steps; many UVC cameras want manual exposure first).
    pub exposure: Option<f64>,
    /// External trigger mode (`CAP_PROP_TRIGGER`, where the driver has it).
    pub external_trigger: Option<bool>,
}

/// A camera through OpenCV's `VideoCapture`.
pub struct VideoCaptureSource {
    name: String,
    capture: videoio::VideoCapture,
    sequence: u64,
    refused: Vec<&'static str>,
}

impl std::fmt::Debug for VideoCaptureSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoCaptureSource")
            .field("name", &self.name)
            .field("sequence", &self.sequence)
            .finish()
    }
}

impl VideoCaptureSource {
    pub fn open(
        name: &str,
        device: &Device,
        settings: &DeviceSettings,
    ) -> Result<Self, CaptureError> {
        let what = match device {
            Device::Index(i) => format!("video device {i}"),
            Device::Url(u) => u.clone(),
        };
        let fail = |detail: String| CaptureError::Open {
            camera: name.to_owned(),
            source_name: what.clone(),
            detail,
        };
        let capture = match device {
            Device::Index(i) => videoio::VideoCapture::new(*i, videoio::CAP_ANY),
            Device::Url(u) => {
                let api = if u.contains(" ! ") {
                    videoio::CAP_GSTREAMER
                } else {
                    videoio::CAP_ANY
                };
                videoio::VideoCapture::from_file(u, api)
            }
        }
        .map_err(|e| fail(e.to_string()))?;
        if !capture.is_opened().unwrap_or(false) {
            return Err(fail(
                "OpenCV could not open it (no such device, file or stream, or no backend for it)"
                    .into(),
            ));
        }
        let mut this = Self {
            name: name.to_owned(),
            capture,
            sequence: 0,
            refused: Vec::new(),
        };
        let requests = [
            (
                "width",
                videoio::CAP_PROP_FRAME_WIDTH,
                settings.width.map(f64::from),
            ),
            (
                "height",
                videoio::CAP_PROP_FRAME_HEIGHT,
                settings.height.map(f64::from),
            ),
            ("fps", videoio::CAP_PROP_FPS, settings.fps),
            ("exposure", videoio::CAP_PROP_EXPOSURE, settings.exposure),
            (
                "external trigger",
                videoio::CAP_PROP_TRIGGER,
                settings.external_trigger.map(|t| if t { 1.0 } else { 0.0 }),
            ),
        ];
        for (label, prop, value) in requests {
            if let Some(v) = value
                && !this.capture.set(prop, v).unwrap_or(false)
            {
                this.refused.push(label);
            }
        }
        Ok(this)
    }

    /// The settings the backend refused.
    pub fn refused(&self) -> &[&'static str] {
        &self.refused
    }
}

impl FrameSource for VideoCaptureSource {
    fn camera(&self) -> &str {
        &self.name
    }

    fn next_frame(&mut self) -> Result<Option<CapturedFrame>, CaptureError> {
        let mut image = Mat::default();
        let ok = self
            .capture
            .read(&mut image)
            .map_err(|e| CaptureError::Read {
                camera: self.name.clone(),
                detail: e.to_string(),
            })?;
        let received = Instant::now();
        if !ok || image.empty() {
            return Ok(None);
        }
        let position = self.capture.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(-1.0);
        let device_time = (position >= 0.0 && position.is_finite())
            .then(|| Duration::from_secs_f64(position / 1000.0));
        let sequence = self.sequence;
        self.sequence += 1;
        Ok(Some(CapturedFrame {
            image,
            sequence,
            device_time,
            received,
        }))
    }
}

/// Replays a folder of images in name order, at `fps` for the timestamps.
#[derive(Debug)]
pub struct FolderSource {
    name: String,
    files: Vec<PathBuf>,
    fps: f64,
    next: usize,
    /// Deliver image k no earlier than this + k / fps (a live camera's pace).
    paced_from: Option<Option<Instant>>,
}

impl FolderSource {
    pub fn open(name: &str, dir: &Path, fps: f64) -> Result<Self, CaptureError> {
        let fail = |detail: String| CaptureError::Open {
            camera: name.to_owned(),
            source_name: dir.display().to_string(),
            detail,
        };
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| fail(e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(
                        e.to_ascii_lowercase().as_str(),
                        "png" | "jpg" | "jpeg" | "bmp" | "tif" | "tiff" | "pgm"
                    )
                })
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(fail("no images in the folder".into()));
        }
        if !(fps.is_finite() && fps > 0.0) {
            return Err(fail(format!("the replay rate must be positive, got {fps}")));
        }
        Ok(Self {
            name: name.to_owned(),
            files,
            fps,
            next: 0,
            paced_from: None,
        })
    }

    /// Delivers the images at `fps` from the first one on, as a free-running camera would.
    pub fn paced(mut self) -> Self {
        self.paced_from = Some(None);
        self
    }
}

impl FolderSource {
    /// Images in the folder.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl FrameSource for FolderSource {
    fn camera(&self) -> &str {
        &self.name
    }

    fn next_frame(&mut self) -> Result<Option<CapturedFrame>, CaptureError> {
        let Some(path) = self.files.get(self.next) else {
            return Ok(None);
        };
        if let Some(from) = &mut self.paced_from {
            let start = *from.get_or_insert_with(Instant::now);
            let due = start + Duration::from_secs_f64(self.next as f64 / self.fps);
            // The camera's own frame period, not a synchronisation.
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        let image =
            opencv::imgcodecs::imread(path, opencv::imgcodecs::IMREAD_UNCHANGED).map_err(|e| {
                CaptureError::Read {
                    camera: self.name.clone(),
                    detail: format!("{}: {e}", path.display()),
                }
            })?;
        if image.empty() {
            return Err(CaptureError::Read {
                camera: self.name.clone(),
                detail: format!("{}: not an image OpenCV can read", path.display()),
            });
        }
        let sequence = self.next as u64;
        self.next += 1;
        Ok(Some(CapturedFrame {
            image,
            sequence,
            device_time: Some(Duration::from_secs_f64(sequence as f64 / self.fps)),
            received: Instant::now(),
        }))
    }
}

/// The render noise seed of frame `sequence` of the synthetic camera seeded `camera` (the same
/// rule for every synthetic camera, live or offline, so that a frame's image depends on these
/// two alone).
pub fn frame_seed(camera: u64, sequence: u64) -> u64 {
    camera.wrapping_mul(1_000_003).wrapping_add(sequence)
}

/// A synthetic camera: the renderer of `calibration` looking at a scene that a closure builds for
/// each frame time. Frames come as fast as they render; the timestamps are `sequence / fps`.
pub struct SyntheticSource {
    camera: calibration::camera::Camera,
    renderer: calibration::render::Renderer,
    settings: calibration::render::RenderSettings,
    scene: Box<dyn FnMut(Duration) -> Vec<calibration::render::Surface> + Send>,
    fps: f64,
    frames: Option<u64>,
    sequence: u64,
    seed: u64,
}

impl std::fmt::Debug for SyntheticSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SyntheticSource")
            .field("camera", &self.camera.name)
            .field("sequence", &self.sequence)
            .finish()
    }
}

impl SyntheticSource {
    /// `frames`: how many to deliver (`None`: without end).
    pub fn new(
        camera: calibration::camera::Camera,
        settings: calibration::render::RenderSettings,
        fps: f64,
        frames: Option<u64>,
        seed: u64,
        scene: impl FnMut(Duration) -> Vec<calibration::render::Surface> + Send + 'static,
    ) -> Self {
        Self {
            camera,
            renderer: calibration::render::Renderer::new(),
            settings,
            scene: Box::new(scene),
            fps,
            frames,
            sequence: 0,
            seed,
        }
    }
}

impl SyntheticSource {
    /// An external trigger: the next frame is exposed at pulse `k` (time `k / fps`).
    pub fn trigger(&mut self, k: u64) {
        self.sequence = k;
    }
}

impl FrameSource for SyntheticSource {
    fn camera(&self) -> &str {
        &self.camera.name
    }

    fn expose(&mut self, pulse: u64) {
        self.trigger(pulse);
    }

    fn next_frame(&mut self) -> Result<Option<CapturedFrame>, CaptureError> {
        if self.frames.is_some_and(|n| self.sequence >= n) {
            return Ok(None);
        }
        let t = Duration::from_secs_f64(self.sequence as f64 / self.fps);
        let surfaces = (self.scene)(t);
        let seed = frame_seed(self.seed, self.sequence);
        let image = self
            .renderer
            .render(&self.camera, &surfaces, &self.settings, seed)
            .map_err(|e| CaptureError::Read {
                camera: self.camera.name.clone(),
                detail: e.to_string(),
            })?;
        let sequence = self.sequence;
        self.sequence += 1;
        Ok(Some(CapturedFrame {
            image,
            sequence,
            device_time: Some(t),
            received: Instant::now(),
        }))
    }
}
