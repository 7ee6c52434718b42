//! The live view: the capture in the rerun viewer (built with the `rerun` feature), to a viewer
//! it spawns, one it connects to, or an `.rrd` file.
//!
//! Entities: `world/<camera>` (pose and pinhole: the frustum), `world/<camera>/image` (every
//! n-th frame, JPEG) with `…/image/markers` (the detected squares and their ids),
//! `world/objects/<name>` (the tracked pose, its marker squares in the object frame) and
//! `world/hand` (the glove's finger points at each frame-set). Timelines: `frame_set` and
//! `time` (the episode's seconds).

use std::path::PathBuf;

use calibration::camera::Camera;
use calibration::markers::Marker;
use calibration::tracking::ObjectModel;
use nalgebra::Isometry3;
use opencv::core::Mat;
use retarget::repr::HumanHandFrame;

use crate::{Error, Result};

/// Where the live view goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ViewTarget {
    /// Start a viewer (the `rerun` binary on the PATH) and stream to it.
    Spawn,
    /// Stream to a running viewer at this URL (`rerun+http://127.0.0.1:9876/proxy`).
    Connect(String),
    /// Write an `.rrd` file to open later.
    Save(PathBuf),
}

impl ViewTarget {
    /// `spawn`, a `rerun+http://` URL, or a path ending in `.rrd`.
    pub fn parse(text: &str) -> Result<Self> {
        if text == "spawn" {
            Ok(Self::Spawn)
        } else if text.starts_with("rerun+http://") || text.starts_with("rerun://") {
            Ok(Self::Connect(text.to_owned()))
        } else if text.ends_with(".rrd") {
            Ok(Self::Save(PathBuf::from(text)))
        } else {
            Err(Error::ViewTarget {
                text: text.to_owned(),
            })
        }
    }
}

#[cfg(feature = "rerun")]
mod imp {
    use super::*;
    use opencv::prelude::*;

    /// The recording stream (cheap to clone, safe to log from every camera thread).
    #[derive(Debug, Clone)]
    pub struct LiveView {
        rec: rerun::RecordingStream,
        /// Images every this many frame-sets (markers, poses and hands every one).
        every: u64,
    }

    fn translation_rotation(pose: &Isometry3<f64>) -> rerun::Transform3D {
        let t = pose.translation.vector.map(|v| v as f32);
        let q = pose.rotation;
        rerun::Transform3D::from_translation_rotation(
            [t.x, t.y, t.z],
            rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
        )
    }

    impl LiveView {
        /// Opens the view at `target`, with camera images every `every` frame-sets.
        pub fn open(target: &ViewTarget, every: u64) -> Result<Self> {
            let builder = rerun::RecordingStreamBuilder::new("rig");
            let rec = match target {
                ViewTarget::Spawn => builder
                    .spawn()
                    .map_err(|source| Error::ViewerSpawn { source })?,
                ViewTarget::Connect(url) => {
                    builder.connect_grpc_opts(url.clone()).map_err(|source| {
                        Error::ViewerConnect {
                            url: url.clone(),
                            source,
                        }
                    })?
                }
                ViewTarget::Save(path) => builder.save(path).map_err(|source| Error::ViewSave {
                    path: path.clone(),
                    source,
                })?,
            };
            rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
            Ok(Self {
                rec,
                every: every.max(1),
            })
        }

        /// Sets the timelines to frame-set `index` at `t` seconds.
        fn at(&self, index: u64, t: f64) {
            self.rec.set_time_sequence("frame_set", index as i64);
            self.rec.set_duration_secs("time", t);
        }

        /// The cameras' poses and frusta, and the objects' marker squares (once).
        pub fn rig(&self, cameras: &[Camera], objects: &[ObjectModel]) -> Result<()> {
            for c in cameras {
                let path = format!("world/{}", c.name);
                self.rec.log_static(
                    path.as_str(),
                    &translation_rotation(&c.t_cam_world.inverse()),
                )?;
                let k = &c.intrinsics;
                self.rec.log_static(
                    path.as_str(),
                    &rerun::Pinhole::from_focal_length_and_resolution(
                        [k.fx as f32, k.fy as f32],
                        [k.width as f32, k.height as f32],
                    )
                    .with_principal_point([k.cx as f32, k.cy as f32])
                    .with_camera_xyz(rerun::components::ViewCoordinates::RDF),
                )?;
            }
            for o in objects {
                let squares: Vec<Vec<[f32; 3]>> = o
                    .markers
                    .iter()
                    .map(|m| {
                        let corners = m.corners_object();
                        let mut strip: Vec<[f32; 3]> = corners
                            .iter()
                            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
                            .collect();
                        strip.push(strip[0]);
                        strip
                    })
                    .collect();
                self.rec.log_static(
                    format!("world/objects/{}/markers", o.name),
                    &rerun::LineStrips3D::new(squares)
                        .with_labels(o.markers.iter().map(|m| m.id.to_string())),
                )?;
            }
            Ok(())
        }

        /// One camera's frame (from its worker thread).
        pub fn frame(
            &self,
            camera: &str,
            index: u64,
            t: f64,
            image: &Mat,
            markers: &[Marker],
        ) -> Result<()> {
            self.at(index, t);
            let path = format!("world/{camera}/image");
            if index.is_multiple_of(self.every) {
                let mut jpeg = opencv::core::Vector::<u8>::new();
                opencv::imgcodecs::imencode_def(".jpg", image, &mut jpeg)
                    .map_err(Error::ViewImage)?;
                self.rec.log(
                    path.as_str(),
                    &rerun::EncodedImage::from_file_contents(jpeg.to_vec()),
                )?;
            }
            let strips: Vec<Vec<[f32; 2]>> = markers
                .iter()
                .map(|m| {
                    let mut s: Vec<[f32; 2]> =
                        m.corners.iter().map(|p| [p.x as f32, p.y as f32]).collect();
                    s.push(s[0]);
                    s
                })
                .collect();
            self.rec.log(
                format!("{path}/markers"),
                &rerun::LineStrips2D::new(strips)
                    .with_labels(markers.iter().map(|m| m.id.to_string())),
            )?;
            Ok(())
        }

        /// The tracked objects and the hand at a frame-set (from the main thread).
        pub fn frame_set(
            &self,
            index: u64,
            t: f64,
            objects: &[(String, Option<Isometry3<f64>>)],
            hand: Option<(&HumanHandFrame, &Isometry3<f64>)>,
        ) -> Result<()> {
            self.at(index, t);
            for (name, pose) in objects {
                let path = format!("world/objects/{name}");
                // A lost object keeps its last pose in the view.
                if let Some(pose) = pose {
                    self.rec.log(path.as_str(), &translation_rotation(pose))?;
                }
            }
            if let Some((hand, t_world_pelvis)) = hand {
                let wrist = t_world_pelvis * hand.wrist.isometry();
                let points: Vec<[f32; 3]> = hand
                    .fingers
                    .0
                    .iter()
                    .map(|p| {
                        let w = wrist * p;
                        [w.x as f32, w.y as f32, w.z as f32]
                    })
                    .collect();
                self.rec.log(
                    "world/hand",
                    &rerun::Points3D::new(points).with_radii([0.004]),
                )?;
            }
            Ok(())
        }
    }
}

#[cfg(not(feature = "rerun"))]
mod imp {
    use super::*;

    /// Built without the `rerun` feature: no live view can be opened.
    #[derive(Debug, Clone)]
    pub enum LiveView {}

    impl LiveView {
        /// Fails: a live view needs the `rerun` feature.
        pub fn open(_target: &ViewTarget, _every: u64) -> Result<Self> {
            Err(Error::NoLiveView)
        }

        pub fn rig(&self, _cameras: &[Camera], _objects: &[ObjectModel]) -> Result<()> {
            match *self {}
        }

        pub fn frame(
            &self,
            _camera: &str,
            _index: u64,
            _t: f64,
            _image: &Mat,
            _markers: &[Marker],
        ) -> Result<()> {
            match *self {}
        }

        pub fn frame_set(
            &self,
            _index: u64,
            _t: f64,
            _objects: &[(String, Option<Isometry3<f64>>)],
            _hand: Option<(&HumanHandFrame, &Isometry3<f64>)>,
        ) -> Result<()> {
            match *self {}
        }
    }
}

pub use imp::LiveView;
