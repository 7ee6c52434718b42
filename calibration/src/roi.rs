//! Marker detection restricted to where the markers are about to be: a live camera's markers move
//! a few pixels between frames, so most of a frame need not be searched.
//!
//! [`RoiDetector`] wraps any [`MarkerDetector`]. Every `full_every`-th frame it searches the
//! whole image (that is where new markers are found: one that comes into view is seen within
//! `full_every` frames). On the frames between, it predicts each tracked marker's corners from
//! its last two detections (constant velocity), grows their bounding box by a margin of marker
//! sides plus the predicted motion, merges the boxes that overlap, and runs the wrapped detector
//! on each box alone. The detector sees the same pixels around every marker that it would in the
//! full image, so the corners it finds are the same. The caller may add boxes where markers are
//! expected from elsewhere ([`RoiDetector::detect_with`]): a multi-camera capture projects each
//! object it tracked into every camera ([`projected_box`]), so that a camera searches where
//! the other cameras see the object before it finds a marker there itself. A marker missing from its box (small and
//! blurred markers flicker, in the full image too) is still searched for where it is expected
//! until a full-frame search does not find it either.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point2, Vector2};
use opencv::core::{Mat, Rect};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use crate::CalibrationError;
use crate::board::Dictionary;
use crate::camera::Camera;
use crate::markers::{Marker, MarkerDetector, cv_error};
use crate::tracking::ObjectModel;

/// How [`RoiDetector`] restricts the search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoiOptions {
    /// Search the whole image every this many frames (1: every frame, no restriction).
    pub full_every: u32,
    /// The margin around a marker's predicted corners, in marker sides...
    pub margin_sides: f64,
    /// ... and at least this many pixels.
    pub min_margin_px: f64,
}

impl Default for RoiOptions {
    fn default() -> Self {
        Self {
            full_every: 10,
            margin_sides: 1.0,
            min_margin_px: 32.0,
        }
    }
}

impl RoiOptions {
    /// The options, or what is wrong with them.
    pub fn validated(self) -> Result<Self, CalibrationError> {
        let bad = |detail: String| CalibrationError::Vision {
            what: "region-of-interest detection".into(),
            detail,
        };
        if self.full_every == 0 {
            return Err(bad(
                "full_every must be at least 1 (1 searches every whole frame)".into(),
            ));
        }
        if !(self.margin_sides.is_finite() && self.margin_sides >= 0.0) {
            return Err(bad(format!(
                "margin_sides must be a number ≥ 0, got {}",
                self.margin_sides
            )));
        }
        if !(self.min_margin_px.is_finite() && self.min_margin_px >= 0.0) {
            return Err(bad(format!(
                "min_margin_px must be a number ≥ 0, got {}",
                self.min_margin_px
            )));
        }
        Ok(self)
    }
}

/// A box in pixels where markers are expected: `[x0, y0, x1, y1]`.
pub type PixelBox = [f64; 4];

/// Where `model`'s markers at `t_world_object` fall in `camera`'s image: the box around the
/// corners of the markers in front of the camera, or `None` when none falls in the image.
pub fn projected_box(
    camera: &Camera,
    model: &ObjectModel,
    t_world_object: &Isometry3<f64>,
) -> Option<PixelBox> {
    let (width, height) = (
        f64::from(camera.intrinsics.width),
        f64::from(camera.intrinsics.height),
    );
    let mut bounds: Option<PixelBox> = None;
    for marker in &model.markers {
        for corner in marker.corners_object() {
            let Ok(p) = camera.project_world(&(t_world_object * corner)) else {
                continue;
            };
            if !(p.x.is_finite() && p.y.is_finite()) {
                continue;
            }
            let b = bounds.get_or_insert([p.x, p.y, p.x, p.y]);
            *b = [b[0].min(p.x), b[1].min(p.y), b[2].max(p.x), b[3].max(p.y)];
        }
    }
    bounds.filter(|b| b[2] > 0.0 && b[3] > 0.0 && b[0] < width && b[1] < height)
}

/// A tracked marker: where it was last seen, how far it moved per frame, and the frames since.
#[derive(Debug, Clone, Copy)]
struct Track {
    corners: [Point2<f64>; 4],
    velocity: Vector2<f64>,
    /// Frames searched since it was last found (a small or blurred marker is missed now and
    /// then by the full-frame search too).
    missed: u32,
}

impl Track {
    /// Where it is expected, and how far that may be off from its motion alone.
    fn predicted(&self) -> ([Point2<f64>; 4], f64) {
        let frames = f64::from(self.missed + 1);
        (
            self.corners.map(|c| c + self.velocity * frames),
            self.velocity.norm() * frames,
        )
    }
}

fn centre(corners: &[Point2<f64>; 4]) -> Point2<f64> {
    Point2::from(corners.iter().map(|c| c.coords).sum::<Vector2<f64>>() / 4.0)
}

/// What a [`RoiDetector`] searched, over its frames.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RoiCounts {
    pub frames: u64,
    /// Frames searched whole.
    pub full_frames: u64,
    /// Pixels searched, and pixels in the frames.
    pub searched_px: u64,
    pub frame_px: u64,
}

impl std::ops::AddAssign for RoiCounts {
    /// Another detector's counts added (a capture's cameras together).
    fn add_assign(&mut self, other: Self) {
        self.frames += other.frames;
        self.full_frames += other.full_frames;
        self.searched_px += other.searched_px;
        self.frame_px += other.frame_px;
    }
}

impl RoiCounts {
    /// The share of the frames' pixels that was searched (1 for full-frame detection).
    pub fn searched_share(&self) -> f64 {
        self.searched_px as f64 / self.frame_px.max(1) as f64
    }
}

/// A detector that searches only around the markers it tracks, and the whole image every
/// `full_every` frames.
pub struct RoiDetector {
    inner: Box<dyn MarkerDetector>,
    options: RoiOptions,
    tracks: BTreeMap<u32, Track>,
    counts: RoiCounts,
}

impl std::fmt::Debug for RoiDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RoiDetector")
            .field("dictionary", &self.inner.dictionary())
            .field("options", &self.options)
            .field("tracked", &self.tracks.keys().collect::<Vec<_>>())
            .field("counts", &self.counts)
            .finish()
    }
}

impl RoiDetector {
    pub fn new(
        inner: Box<dyn MarkerDetector>,
        options: RoiOptions,
    ) -> Result<Self, CalibrationError> {
        Ok(Self {
            inner,
            options: options.validated()?,
            tracks: BTreeMap::new(),
            counts: RoiCounts::default(),
        })
    }

    pub fn counts(&self) -> RoiCounts {
        self.counts
    }

    /// The regions to search in a `width × height` image: the tracks' predicted boxes with
    /// their margins and the `hints` with the least margin, merged where they overlap, clipped
    /// to the image.
    fn regions(&self, width: i32, height: i32, hints: &[PixelBox]) -> Vec<Rect> {
        let clip = |[x0, y0, x1, y1]: PixelBox, margin: f64| {
            let x0 = ((x0 - margin).floor().max(0.0)) as i32;
            let y0 = ((y0 - margin).floor().max(0.0)) as i32;
            let x1 = ((x1 + margin).ceil().min(f64::from(width))) as i32;
            let y1 = ((y1 + margin).ceil().min(f64::from(height))) as i32;
            (x1 > x0 && y1 > y0).then(|| Rect::new(x0, y0, x1 - x0, y1 - y0))
        };
        let hinted = hints
            .iter()
            .filter(|b| b.iter().all(|v| v.is_finite()))
            .filter_map(|b| clip(*b, self.options.min_margin_px));
        let mut boxes: Vec<Rect> = self
            .tracks
            .values()
            .filter_map(|t| {
                let (p, motion) = t.predicted();
                let side = (0..4).map(|i| (p[(i + 1) % 4] - p[i]).norm()).sum::<f64>() / 4.0;
                let margin =
                    (self.options.margin_sides * side).max(self.options.min_margin_px) + motion;
                let (mut lo, mut hi) = (p[0].coords, p[0].coords);
                for c in &p[1..] {
                    lo = lo.inf(&c.coords);
                    hi = hi.sup(&c.coords);
                }
                // A prediction that is not a number or left the image gives no region.
                lo.iter()
                    .chain(hi.iter())
                    .all(|v| v.is_finite())
                    .then(|| clip([lo.x, lo.y, hi.x, hi.y], margin))
                    .flatten()
            })
            .chain(hinted)
            .collect();
        // Merge until no two overlap, so that every marker lies whole inside one region.
        let mut merged = true;
        while merged {
            merged = false;
            'outer: for i in 0..boxes.len() {
                for j in i + 1..boxes.len() {
                    if (boxes[i] & boxes[j]).area() > 0 {
                        let union = boxes[i] | boxes[j];
                        boxes[i] = union;
                        boxes.swap_remove(j);
                        merged = true;
                        break 'outer;
                    }
                }
            }
        }
        boxes
    }

    /// The markers inside `region` of `image`, in image pixels.
    fn detect_in(&mut self, image: &Mat, region: Rect) -> Result<Vec<Marker>, CalibrationError> {
        // The region's pixels, copied (a few kilobytes) so that the detector has a whole image.
        let view = Mat::roi(image, region)
            .and_then(|v| v.try_clone())
            .map_err(cv_error("image region"))?;
        let offset = Vector2::new(f64::from(region.x), f64::from(region.y));
        let mut markers = self.inner.detect(&view)?;
        for m in &mut markers {
            for c in &mut m.corners {
                *c += offset;
            }
        }
        Ok(markers)
    }

    /// Tracks `found` (each one's velocity from where it was before). A tracked marker that was
    /// not found is still searched for until the next full-frame search (`full`: this frame was
    /// one) does not find it either.
    fn update(&mut self, found: &[Marker], full: bool) {
        let mut tracks = BTreeMap::new();
        for m in found {
            let velocity = self
                .tracks
                .get(&m.id)
                .map(|t| (centre(&m.corners) - centre(&t.corners)) / f64::from(t.missed + 1))
                .unwrap_or_else(Vector2::zeros);
            tracks.insert(
                m.id,
                Track {
                    corners: m.corners,
                    velocity,
                    missed: 0,
                },
            );
        }
        if !full {
            for (id, t) in &self.tracks {
                tracks.entry(*id).or_insert(Track {
                    missed: t.missed + 1,
                    ..*t
                });
            }
        }
        self.tracks = tracks;
    }
}

impl RoiDetector {
    /// The markers in `image`, searched also in the `hints` (boxes where markers are expected,
    /// e.g. from the other cameras) on the frames that are not searched whole.
    pub fn detect_with(
        &mut self,
        image: &Mat,
        hints: &[PixelBox],
    ) -> Result<Vec<Marker>, CalibrationError> {
        let (width, height) = (image.cols(), image.rows());
        let frame_px = (width.max(0) as u64) * (height.max(0) as u64);
        let full = self
            .counts
            .frames
            .is_multiple_of(u64::from(self.options.full_every));
        self.counts.frames += 1;
        self.counts.frame_px += frame_px;
        let mut found = if full {
            self.counts.full_frames += 1;
            self.counts.searched_px += frame_px;
            self.inner.detect(image)?
        } else {
            let mut found = Vec::new();
            for region in self.regions(width, height, hints) {
                self.counts.searched_px += region.area().max(0) as u64;
                found.extend(self.detect_in(image, region)?);
            }
            found
        };
        found.sort_by_key(|m| m.id);
        self.update(&found, full);
        Ok(found)
    }
}

impl MarkerDetector for RoiDetector {
    fn dictionary(&self) -> Dictionary {
        self.inner.dictionary()
    }

    fn detect(&mut self, image: &Mat) -> Result<Vec<Marker>, CalibrationError> {
        self.detect_with(image, &[])
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

    use super::*;
    use crate::markers::{DetectorConfig, detector};
    use crate::render::{RenderSettings, Renderer, Surface};
    use crate::synthetic::{marker_cube, object_surfaces, ring_rig};

    /// A marker cube that slides across a camera's view while it turns, so that faces come
    /// into view and leave it, and a lone marker (id 9) that comes into the view from its
    /// side; returns the frames.
    fn moving_cube(frames: usize) -> Vec<Mat> {
        let camera = ring_rig(1, 1.2, 640, 480, 600.0, 3).remove(0);
        let cube = marker_cube(0.1, 0.07, Dictionary::Dict4x4_50, 1);
        let mut renderer = Renderer::new();
        let settings = RenderSettings::default();
        (0..frames)
            .map(|k| {
                let s = k as f64 / frames as f64;
                // From one side of the view to the other, through a half turn about z.
                let pose = Isometry3::from_parts(
                    Translation3::new(0.25 * (s - 0.5), 0.3 * (s - 0.5), 0.3),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 3.0 * s)
                        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.4),
                );
                let mut surfaces =
                    object_surfaces(&cube, 0.095, &pose).unwrap_or_else(|e| panic!("{e}"));
                let at = Point3::new(0.0, -1.25 + 0.9 * s, 0.3);
                let facing = Isometry3::face_towards(&at, &camera.centre(), &Vector3::z());
                surfaces.push(
                    Surface::marker(Dictionary::Dict4x4_50, 9, 0.06, facing, 10)
                        .unwrap_or_else(|e| panic!("{e}")),
                );
                renderer
                    .render(&camera, &surfaces, &settings, k as u64)
                    .unwrap_or_else(|e| panic!("{e}"))
            })
            .collect()
    }

    #[test]
    fn roi_detection_finds_what_full_frame_detection_finds_on_a_moving_marker_sequence() {
        let frames = moving_cube(60);
        let config = DetectorConfig::default();
        let full_detector =
            || detector(Dictionary::Dict4x4_50, &config).unwrap_or_else(|e| panic!("{e}"));
        let mut full = full_detector();
        let options = RoiOptions::default();
        let mut roi = RoiDetector::new(full_detector(), options).unwrap_or_else(|e| panic!("{e}"));
        let (mut matched, mut late) = (0usize, 0usize);
        let mut first_seen: BTreeMap<u32, usize> = BTreeMap::new();
        let mut ids_seen = std::collections::BTreeSet::new();
        let mut previous: Vec<u32> = Vec::new();
        for (k, frame) in frames.iter().enumerate() {
            let expected = full.detect(frame).unwrap_or_else(|e| panic!("{e}"));
            let got = roi.detect(frame).unwrap_or_else(|e| panic!("{e}"));
            for m in &expected {
                ids_seen.insert(m.id);
                first_seen.entry(m.id).or_insert(k);
            }
            for m in &got {
                // Nothing that full-frame detection does not find, at the same corners.
                let e = expected
                    .iter()
                    .find(|e| e.id == m.id)
                    .unwrap_or_else(|| panic!("frame {k}: marker {} only in a region", m.id));
                for (a, b) in m.corners.iter().zip(&e.corners) {
                    assert!(
                        (a - b).norm() < 0.05,
                        "frame {k}, marker {}: {a} vs {b}",
                        m.id
                    );
                }
                matched += 1;
            }
            for e in &expected {
                if !got.iter().any(|m| m.id == e.id) {
                    // Missed: only a marker the detector was not tracking (one that came into
                    // view), and only until the next full-frame search.
                    late += 1;
                    assert!(
                        !previous.contains(&e.id),
                        "frame {k}: marker {} lost from its region",
                        e.id
                    );
                    assert!(
                        !k.is_multiple_of(options.full_every as usize),
                        "frame {k}: marker {} missed on a full-frame search",
                        e.id
                    );
                }
            }
            previous = got.iter().map(|m| m.id).collect();
        }
        let counts = roi.counts();
        eprintln!(
            "{matched} markers matched, {late} missed until the next full search, markers {ids_seen:?} \
             first seen at {first_seen:?}, {:.1} % of the pixels searched",
            100.0 * counts.searched_share()
        );
        // The sequence shows faces coming into view, and most of each frame is not searched.
        assert!(ids_seen.len() >= 3, "{ids_seen:?}");
        assert!(first_seen.get(&9).is_some_and(|&k| k > 0), "{first_seen:?}");
        assert!(late > 0, "no marker came into view outside the regions");
        assert!(
            late <= 2 * options.full_every as usize,
            "{late} late of {matched}"
        );
        assert!(counts.searched_share() < 0.3, "{counts:?}");
        assert_eq!(counts.full_frames, 6);
    }

    #[test]
    fn full_every_one_is_full_frame_detection() {
        let frames = moving_cube(6);
        let config = DetectorConfig::default();
        let mut full = detector(Dictionary::Dict4x4_50, &config).unwrap_or_else(|e| panic!("{e}"));
        let inner = detector(Dictionary::Dict4x4_50, &config).unwrap_or_else(|e| panic!("{e}"));
        let options = RoiOptions {
            full_every: 1,
            ..RoiOptions::default()
        };
        let mut roi = RoiDetector::new(inner, options).unwrap_or_else(|e| panic!("{e}"));
        for frame in &frames {
            let mut expected = full.detect(frame).unwrap_or_else(|e| panic!("{e}"));
            expected.sort_by_key(|m| m.id);
            assert_eq!(
                roi.detect(frame).unwrap_or_else(|e| panic!("{e}")),
                expected
            );
        }
        assert_eq!(roi.counts().searched_share(), 1.0);
    }

    #[test]
    fn a_hint_finds_a_marker_that_came_into_view_before_the_next_full_search() {
        let frames = moving_cube(40);
        let config = DetectorConfig::default();
        let mut full = detector(Dictionary::Dict4x4_50, &config).unwrap_or_else(|e| panic!("{e}"));
        let options = RoiOptions {
            full_every: 1000,
            ..RoiOptions::default()
        };
        let new = |options| {
            RoiDetector::new(
                detector(Dictionary::Dict4x4_50, &config).unwrap_or_else(|e| panic!("{e}")),
                options,
            )
            .unwrap_or_else(|e| panic!("{e}"))
        };
        let (mut hinted, mut unhinted) = (new(options), new(options));
        let (mut appeared, mut found) = (0, 0);
        for (k, frame) in frames.iter().enumerate() {
            let expected = full.detect(frame).unwrap_or_else(|e| panic!("{e}"));
            // What the other cameras would give: the box around where marker 9 is.
            let hints: Vec<PixelBox> = expected
                .iter()
                .filter(|m| m.id == 9)
                .map(|m| {
                    let xs = m.corners.map(|c| c.x);
                    let ys = m.corners.map(|c| c.y);
                    let lo = |v: [f64; 4]| v.into_iter().fold(f64::INFINITY, f64::min);
                    let hi = |v: [f64; 4]| v.into_iter().fold(f64::NEG_INFINITY, f64::max);
                    [lo(xs), lo(ys), hi(xs), hi(ys)]
                })
                .collect();
            let with = hinted
                .detect_with(frame, &hints)
                .unwrap_or_else(|e| panic!("{e}"));
            let without = unhinted.detect(frame).unwrap_or_else(|e| panic!("{e}"));
            if k > 0 && !hints.is_empty() {
                appeared += 1;
                found += usize::from(with.iter().any(|m| m.id == 9));
                assert!(
                    !without.iter().any(|m| m.id == 9),
                    "frame {k}: found unhinted"
                );
            }
        }
        assert!(appeared >= 5, "marker 9 in view in {appeared} frames");
        assert_eq!(found, appeared);
    }

    #[test]
    fn an_objects_box_holds_its_markers_and_is_none_behind_the_camera() {
        let camera = ring_rig(1, 1.2, 640, 480, 600.0, 3).remove(0);
        let cube = marker_cube(0.1, 0.07, Dictionary::Dict4x4_50, 1);
        let pose = Isometry3::translation(0.0, 0.0, 0.3);
        let b = projected_box(&camera, &cube, &pose).unwrap_or_else(|| panic!("no box"));
        for m in &cube.markers {
            for c in m.corners_object() {
                let p = camera
                    .project_world(&(pose * c))
                    .unwrap_or_else(|e| panic!("{e}"));
                assert!(
                    p.x >= b[0] && p.x <= b[2] && p.y >= b[1] && p.y <= b[3],
                    "{p} {b:?}"
                );
            }
        }
        // Behind the camera: nothing to search.
        let behind = Isometry3::translation(2.4, 0.0, 2.5);
        assert_eq!(projected_box(&camera, &cube, &behind), None);
    }

    #[test]
    fn bad_options_are_refused() {
        for options in [
            RoiOptions {
                full_every: 0,
                ..RoiOptions::default()
            },
            RoiOptions {
                margin_sides: f64::NAN,
                ..RoiOptions::default()
            },
            RoiOptions {
                min_margin_px: -1.0,
                ..RoiOptions::default()
            },
        ] {
            assert!(options.validated().is_err(), "{options:?}");
        }
    }
}
