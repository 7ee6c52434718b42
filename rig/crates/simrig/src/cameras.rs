//! The simulated rig's cameras for a recording computed on simulated time (the scripted robot
//! demonstrator in the physics world): per frame-set, every camera renders the object where the
//! world has it, records the image to its video, and detects the markers, one thread per camera;
//! then the multi-view tracker measures the object's pose from the detections, as the live
//! capture does. Nothing here reads the wall clock, so the same world gives the same bytes.

use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use calibration::camera::Camera;
use calibration::markers::{DetectorConfig, Marker};
use calibration::render::{RenderSettings, Renderer, Surface};
use calibration::tracking::{ObjectModel, Track, TrackerOptions};
use nalgebra::Isometry3;

use crate::{Error, Result};
use episode::{
    CameraFrameRecord, MarkerRecord, ObjectPoseRecord, PoseRecord, VideoRecorder, video_path,
};

/// One frame to render: its index (the video frame and the noise seed) and the scene.
type Job = (u64, Arc<Vec<Surface>>);

struct Lane {
    jobs: Sender<Job>,
    results: Receiver<Result<Vec<Marker>>>,
    worker: JoinHandle<Result<()>>,
}

/// What the cameras made of one frame-set.
#[derive(Debug, Clone, PartialEq)]
pub struct Captured {
    /// Per camera: its video frame and detections.
    pub frames: Vec<Option<CameraFrameRecord>>,
    /// The tracker's verdict on the object.
    pub object: ObjectPoseRecord,
    /// The tracked pose, when tracked.
    pub pose: Option<Isometry3<f64>>,
}

/// The cameras of an offline recording, each on a thread of its own.
pub struct OfflineCameras {
    cameras: Vec<Camera>,
    lanes: Vec<Lane>,
    model: ObjectModel,
    options: TrackerOptions,
    previous: Option<Isometry3<f64>>,
}

impl std::fmt::Debug for OfflineCameras {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OfflineCameras")
            .field("cameras", &self.cameras.len())
            .field("object", &self.model.name)
            .finish_non_exhaustive()
    }
}

impl OfflineCameras {
    /// Starts a worker per camera. With `videos` (an episode directory) each camera records its
    /// images there at `fps`, as the live capture does.
    pub fn start(
        cameras: Vec<Camera>,
        model: ObjectModel,
        options: TrackerOptions,
        videos: Option<(&Path, f64)>,
    ) -> Result<Self> {
        if cameras.is_empty() {
            return Err(Error::NoCameras);
        }
        let dictionary = model.dictionary;
        let mut lanes = Vec::with_capacity(cameras.len());
        for (c, camera) in cameras.iter().enumerate() {
            let mut video = match videos {
                Some((dir, fps)) => Some(VideoRecorder::create(
                    &video_path(dir, &camera.name),
                    fps,
                    camera.intrinsics.width,
                    camera.intrinsics.height,
                )?),
                None => None,
            };
            let (jobs, job_rx) = channel::<Job>();
            let (result_tx, results) = channel();
            let thread_camera = camera.name.clone();
            let camera = camera.clone();
            let worker = std::thread::Builder::new()
                .name(format!("camera-{c}"))
                .spawn(move || -> Result<()> {
                    let mut detector =
                        calibration::markers::detector(dictionary, &DetectorConfig::default())?;
                    let mut renderer = Renderer::new();
                    let settings = RenderSettings::default();
                    let name = camera.name.clone();
                    let mut one = |index: u64, surfaces: &[Surface]| -> Result<_> {
                        let seed = drivers::capture::frame_seed(c as u64, index);
                        let image = renderer
                            .render(&camera, surfaces, &settings, seed)
                            .map_err(|source| Error::Render {
                                camera: name.clone(),
                                index,
                                source,
                            })?;
                        if let Some(v) = video.as_mut() {
                            v.write(&image)?;
                        }
                        Ok(detector.detect(&image)?)
                    };
                    for (index, surfaces) in job_rx {
                        if result_tx.send(one(index, &surfaces)).is_err() {
                            break;
                        }
                    }
                    if let Some(v) = video {
                        v.finish()?;
                    }
                    Ok(())
                })
                .map_err(|source| Error::CameraThread {
                    camera: thread_camera,
                    source,
                })?;
            lanes.push(Lane {
                jobs,
                results,
                worker,
            });
        }
        Ok(Self {
            cameras,
            lanes,
            model,
            options,
            previous: None,
        })
    }

    /// Frame `index` of `surfaces`, `t` s on the episode's timeline: rendered, recorded and
    /// detected by every camera, then tracked.
    pub fn capture(&mut self, index: u64, t: f64, surfaces: Vec<Surface>) -> Result<Captured> {
        let surfaces = Arc::new(surfaces);
        for (lane, camera) in self.lanes.iter().zip(&self.cameras) {
            lane.jobs
                .send((index, surfaces.clone()))
                .map_err(|_| Error::CameraStopped {
                    camera: camera.name.clone(),
                })?;
        }
        let mut detections = Vec::with_capacity(self.lanes.len());
        for (lane, camera) in self.lanes.iter().zip(&self.cameras) {
            let markers = lane.results.recv().map_err(|_| Error::CameraStopped {
                camera: camera.name.clone(),
            })??;
            detections.push(markers);
        }
        let frames = detections
            .iter()
            .map(|markers| {
                Some(CameraFrameRecord {
                    video_frame: index,
                    received_s: t,
                    markers: markers.iter().map(MarkerRecord::from).collect(),
                })
            })
            .collect();
        let track = calibration::tracking::track(
            &self.cameras,
            &self.model,
            &detections,
            self.previous.as_ref(),
            &self.options,
        )?;
        let name = self.model.name.clone();
        let (object, pose) = match track {
            Track::Tracked {
                t_world_object,
                rms,
                cameras,
                ..
            } => (
                ObjectPoseRecord {
                    name,
                    pose: Some(PoseRecord::from_isometry(&t_world_object)),
                    cameras: cameras.len(),
                    rms_px: Some(rms),
                    lost_reason: None,
                },
                Some(t_world_object),
            ),
            Track::Lost { reason } => (
                ObjectPoseRecord {
                    name,
                    pose: None,
                    cameras: 0,
                    rms_px: None,
                    lost_reason: Some(reason),
                },
                None,
            ),
        };
        self.previous = pose;
        Ok(Captured {
            frames,
            object,
            pose,
        })
    }

    /// Stops the workers and closes the videos.
    pub fn finish(self) -> Result<()> {
        for (lane, camera) in self.lanes.into_iter().zip(&self.cameras) {
            drop(lane.jobs);
            lane.worker.join().map_err(|_| Error::CameraPanicked {
                camera: camera.name.clone(),
            })??;
        }
        Ok(())
    }
}
