//! Multi-view rigid tracking of a marker-tagged object.
//!
//! An object is a set of square markers at known poses on it (an [`ObjectModel`], read from
//! TOML). Per frame-set: each camera that sees its markers gives candidate poses (IPPE for each
//! square, both of its solutions); the candidate that best explains every camera's corners, or the
//! previous pose when it explains them better, starts a joint Levenberg–Marquardt fit of the
//! object pose to all corners in all cameras with a Huber loss; cameras whose corners stay far
//! off are dropped and the fit repeated. A result below the quality bar is reported as lost,
//! never guessed.
//!
//! ```toml
//! name = "bottle"
//! dictionary = "DICT_4X4_50"
//! [[markers]]
//! id = 0
//! length = 0.04                 # black square, m
//! position = [0.0, -0.045, 0.1] # marker centre in the object frame, m
//! rotation = [1.5708, 0.0, 0.0] # marker frame in the object frame, Rodrigues vector, rad
//! ```
//! A marker's frame is OpenCV's: centred, x to the right, y up, z out of the marker.

use std::path::Path;

use nalgebra::{
    Isometry3, Matrix6, Point2, Point3, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6,
};
use serde::{Deserialize, Serialize};

use crate::CalibrationError;
use crate::board::Dictionary;
use crate::camera::Camera;
use crate::lie::{left_update, skew};
use crate::markers::Marker;
use crate::pnp::square_poses;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MarkerEntry {
    id: u32,
    length: f64,
    position: [f64; 3],
    #[serde(default)]
    rotation: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    name: String,
    dictionary: Dictionary,
    markers: Vec<MarkerEntry>,
}

/// One marker on an object.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerPlacement {
    pub id: u32,
    /// Side of the black square, m.
    pub length: f64,
    pub t_object_marker: Isometry3<f64>,
}

impl MarkerPlacement {
    /// The four corners in the marker frame, in detection order (top-left, top-right,
    /// bottom-right, bottom-left of the printed marker).
    pub fn corners_marker(&self) -> [Point3<f64>; 4] {
        let h = self.length / 2.0;
        [
            Point3::new(-h, h, 0.0),
            Point3::new(h, h, 0.0),
            Point3::new(h, -h, 0.0),
            Point3::new(-h, -h, 0.0),
        ]
    }

    /// The four corners in the object frame.
    pub fn corners_object(&self) -> [Point3<f64>; 4] {
        self.corners_marker().map(|c| self.t_object_marker * c)
    }
}

/// A rigid object with markers on it.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectModel {
    pub name: String,
    pub dictionary: Dictionary,
    pub markers: Vec<MarkerPlacement>,
}

impl ObjectModel {
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let text = crate::read_text(path)?;
        Self::from_toml(&text, &path.display().to_string())
    }

    pub fn from_toml(text: &str, what: &str) -> Result<Self, CalibrationError> {
        let file: ModelFile = toml::from_str(text).map_err(|e| CalibrationError::Toml {
            what: what.to_owned(),
            detail: e.to_string(),
        })?;
        let invalid = |detail: String| CalibrationError::Toml {
            what: what.to_owned(),
            detail,
        };
        if file.markers.is_empty() {
            return Err(invalid(
                "an object model needs at least one [[markers]] entry".into(),
            ));
        }
        let mut markers = Vec::new();
        for m in &file.markers {
            if !(m.length.is_finite() && m.length > 0.0) {
                return Err(invalid(format!(
                    "marker {}: length must be positive metres, got {}",
                    m.id, m.length
                )));
            }
            if m.id >= file.dictionary.size() {
                return Err(invalid(format!(
                    "marker {}: {} has only {} markers",
                    m.id,
                    file.dictionary.name(),
                    file.dictionary.size()
                )));
            }
            if markers.iter().any(|p: &MarkerPlacement| p.id == m.id) {
                return Err(invalid(format!("marker {} is listed twice", m.id)));
            }
            markers.push(MarkerPlacement {
                id: m.id,
                length: m.length,
                t_object_marker: Isometry3::from_parts(
                    Translation3::new(m.position[0], m.position[1], m.position[2]),
                    UnitQuaternion::from_scaled_axis(Vector3::from(m.rotation)),
                ),
            });
        }
        Ok(Self {
            name: file.name,
            dictionary: file.dictionary,
            markers,
        })
    }

    pub fn to_toml(&self) -> Result<String, CalibrationError> {
        let file = ModelFile {
            name: self.name.clone(),
            dictionary: self.dictionary,
            markers: self
                .markers
                .iter()
                .map(|m| {
                    let r = m.t_object_marker.rotation.scaled_axis();
                    let t = m.t_object_marker.translation.vector;
                    MarkerEntry {
                        id: m.id,
                        length: m.length,
                        position: [t.x, t.y, t.z],
                        rotation: [r.x, r.y, r.z],
                    }
                })
                .collect(),
        };
        toml::to_string(&file).map_err(|e| CalibrationError::Toml {
            what: format!("object {}", self.name),
            detail: e.to_string(),
        })
    }

    pub fn marker(&self, id: u32) -> Option<&MarkerPlacement> {
        self.markers.iter().find(|m| m.id == id)
    }
}

/// Settings of the tracker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerOptions {
    /// Huber threshold, pixels.
    pub robust_px: f64,
    /// A camera whose corner RMS exceeds this after the fit is dropped, pixels.
    pub camera_outlier_px: f64,
    /// A pose whose RMS exceeds this is reported lost, pixels.
    pub max_rms_px: f64,
    /// Fewest corners a pose needs (4 = one marker in one camera).
    pub min_points: usize,
    /// Fewest cameras a pose needs. One camera's view of a small marker leaves the depth poorly
    /// determined (centimetres at 17 px per marker): 2 reports such a set lost instead.
    pub min_cameras: usize,
}

impl Default for TrackerOptions {
    fn default() -> Self {
        Self {
            robust_px: 1.0,
            camera_outlier_px: 3.0,
            max_rms_px: 2.0,
            min_points: 4,
            min_cameras: 1,
        }
    }
}

/// The outcome for one frame-set.
#[derive(Debug, Clone, PartialEq)]
pub enum Track {
    Tracked {
        t_world_object: Isometry3<f64>,
        /// Corner reprojection RMS over the cameras used, pixels (per point).
        rms: f64,
        /// Indices of the cameras whose corners entered the fit.
        cameras: Vec<usize>,
        /// Cameras that saw markers but were rejected.
        rejected: Vec<usize>,
        points: usize,
    },
    Lost {
        reason: String,
    },
}

#[derive(Debug, Clone, Copy)]
struct Corner {
    camera: usize,
    object: Point3<f64>,
    pixel: Point2<f64>,
}

/// Tracks `model` in one frame-set: `detections[c]` are the markers camera `c` found.
pub fn track(
    cameras: &[Camera],
    model: &ObjectModel,
    detections: &[Vec<Marker>],
    previous: Option<&Isometry3<f64>>,
    options: &TrackerOptions,
) -> Result<Track, CalibrationError> {
    let mut corners = Vec::new();
    // Per camera, its largest marker of the object (the best-conditioned square for IPPE).
    let mut largest: Vec<Option<(&MarkerPlacement, &Marker)>> = vec![None; cameras.len()];
    for (c, markers) in detections.iter().enumerate().take(cameras.len()) {
        for m in markers {
            let Some(placement) = model.marker(m.id) else {
                continue;
            };
            let object = placement.corners_object();
            for (o, px) in object.iter().zip(&m.corners) {
                corners.push(Corner {
                    camera: c,
                    object: *o,
                    pixel: *px,
                });
            }
            if largest[c].is_none_or(|(_, best)| m.side() > best.side()) {
                largest[c] = Some((placement, m));
            }
        }
    }
    if corners.len() < options.min_points {
        return Ok(Track::Lost {
            reason: format!(
                "{} corners of {} seen ({} needed)",
                corners.len(),
                model.name,
                options.min_points
            ),
        });
    }
    // The previous pose starts the fit when it still explains the corners; otherwise each
    // camera's largest marker proposes poses (both IPPE solutions).
    let mut candidates: Vec<Isometry3<f64>> = Vec::new();
    let previous_fits = previous.is_some_and(|p| {
        let sq: f64 = corners.iter().map(|c| error(cameras, c, p).powi(2)).sum();
        (sq / corners.len() as f64).sqrt() < options.camera_outlier_px
    });
    if let (true, Some(p)) = (previous_fits, previous) {
        candidates.push(*p);
    } else {
        candidates.extend(previous.copied());
        for (camera, best) in cameras.iter().zip(&largest) {
            let Some((placement, m)) = best else { continue };
            for t_cam_marker in
                square_poses(&camera.intrinsics, &placement.corners_marker(), &m.corners)?
            {
                candidates.push(
                    camera.t_cam_world.inverse()
                        * t_cam_marker
                        * placement.t_object_marker.inverse(),
                );
            }
        }
    }
    let start = candidates
        .iter()
        .map(|t| (t, cost(cameras, &corners, t, options.robust_px)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(t, _)| *t);
    let Some(mut pose) = start else {
        return Ok(Track::Lost {
            reason: format!("no camera gave a pose of {}", model.name),
        });
    };
    let mut used: Vec<bool> = vec![true; cameras.len()];
    let mut rejected = Vec::new();
    for _round in 0..3 {
        let active: Vec<Corner> = corners.iter().copied().filter(|c| used[c.camera]).collect();
        pose = fit(cameras, &active, pose, options.robust_px);
        // Per-camera RMS.
        let mut per = vec![(0.0, 0usize); cameras.len()];
        for c in &active {
            per[c.camera].0 += error(cameras, c, &pose).powi(2);
            per[c.camera].1 += 1;
        }
        let bad: Vec<usize> = (0..cameras.len())
            .filter(|&c| {
                per[c].1 > 0 && (per[c].0 / per[c].1 as f64).sqrt() > options.camera_outlier_px
            })
            .collect();
        let remaining = (0..cameras.len())
            .filter(|&c| per[c].1 > 0 && !bad.contains(&c))
            .count();
        if bad.is_empty() || remaining == 0 {
            break;
        }
        for c in bad {
            used[c] = false;
            rejected.push(c);
        }
    }
    let active: Vec<Corner> = corners.iter().copied().filter(|c| used[c.camera]).collect();
    let rms = (active
        .iter()
        .map(|c| error(cameras, c, &pose).powi(2))
        .sum::<f64>()
        / active.len().max(1) as f64)
        .sqrt();
    let mut cams: Vec<usize> = active.iter().map(|c| c.camera).collect();
    cams.dedup();
    cams.sort_unstable();
    cams.dedup();
    if active.len() < options.min_points || rms.is_nan() || rms > options.max_rms_px {
        return Ok(Track::Lost {
            reason: format!(
                "best pose of {} leaves {rms:.2} px RMS over {} corners (limit {} px)",
                model.name,
                active.len(),
                options.max_rms_px
            ),
        });
    }
    if cams.len() < options.min_cameras {
        return Ok(Track::Lost {
            reason: format!(
                "{} is seen by {} camera(s), the tracker needs {}",
                model.name,
                cams.len(),
                options.min_cameras
            ),
        });
    }
    rejected.sort_unstable();
    Ok(Track::Tracked {
        t_world_object: pose,
        rms,
        cameras: cams,
        rejected,
        points: active.len(),
    })
}

fn error(cameras: &[Camera], c: &Corner, pose: &Isometry3<f64>) -> f64 {
    cameras[c.camera]
        .project_world(&(pose * c.object))
        .map_or(1e3, |p| (p - c.pixel).norm())
}

fn cost(cameras: &[Camera], corners: &[Corner], pose: &Isometry3<f64>, huber: f64) -> f64 {
    corners
        .iter()
        .map(|c| {
            let e = error(cameras, c, pose);
            if e > huber {
                huber * (e - huber / 2.0)
            } else {
                0.5 * e * e
            }
        })
        .sum()
}

/// Levenberg–Marquardt over the six pose parameters (left increments of T_world_object).
fn fit(
    cameras: &[Camera],
    corners: &[Corner],
    mut pose: Isometry3<f64>,
    huber: f64,
) -> Isometry3<f64> {
    let mut lambda = 1e-3;
    let mut current = cost(cameras, corners, &pose, huber);
    for _ in 0..50 {
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        for c in corners {
            let camera = &cameras[c.camera];
            let p_world = pose * c.object;
            let p_cam = camera.t_cam_world * p_world;
            let Ok((px, j_point)) = camera.intrinsics.project_with_jacobian(&p_cam) else {
                continue;
            };
            let r = px - c.pixel;
            let w = if r.norm() > huber {
                huber / r.norm()
            } else {
                1.0
            };
            let j_rot = j_point * camera.t_cam_world.rotation.to_rotation_matrix().matrix();
            let mut j = SMatrix::<f64, 2, 6>::zeros();
            j.fixed_view_mut::<2, 3>(0, 0)
                .copy_from(&(-j_rot * skew(&p_world.coords)));
            j.fixed_view_mut::<2, 3>(0, 3).copy_from(&j_rot);
            h += w * j.transpose() * j;
            g += w * j.transpose() * r;
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut damped = h;
            for d in 0..6 {
                damped[(d, d)] += lambda * h[(d, d)].max(1e-9);
            }
            let Some(step) = damped.cholesky().map(|ch| ch.solve(&(-g))) else {
                lambda *= 10.0;
                continue;
            };
            let candidate = left_update(&pose, &step);
            let new_cost = cost(cameras, corners, &candidate, huber);
            if new_cost < current {
                let decrease = current - new_cost;
                pose = candidate;
                current = new_cost;
                lambda = (lambda / 3.0).max(1e-12);
                improved = decrease > 1e-12 * current.max(1e-12);
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    pose
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_file_round_trips_and_bad_entries_are_named() -> Result<(), CalibrationError> {
        let text = r#"
            name = "cube"
            dictionary = "DICT_4X4_50"
            [[markers]]
            id = 3
            length = 0.04
            position = [0.0, 0.0, 0.05]
        "#;
        let model = ObjectModel::from_toml(text, "cube.toml")?;
        assert_eq!(model.markers.len(), 1);
        let again = ObjectModel::from_toml(&model.to_toml()?, "again")?;
        assert_eq!(again, model);
        let bad = text.replace("id = 3", "id = 70");
        let message = ObjectModel::from_toml(&bad, "cube.toml")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            message.contains("cube.toml") && message.contains("marker 70"),
            "{message}"
        );
        Ok(())
    }
}
