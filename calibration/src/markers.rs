//! Fiducial marker detection behind one trait: ArUco (and OpenCV's AprilTag dictionaries) through
//! OpenCV's contrib ArUco module, AprilTag 3's families through the AprilTag library. Board
//! detection (ChArUco corners, grid corners) on top of either.
//!
//! Every corner is reported in OpenCV's pixel convention: the centre of the top-left pixel is
//! (0, 0). The four corners of a marker come in OpenCV's order: clockwise in the image from the
//! marker's top-left (as the marker is drawn), so corner 0 is the top-left of the printed marker.

use nalgebra::Point2;
use opencv::core::{Mat, Point2f, Ptr, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{aruco, imgproc};
use serde::{Deserialize, Serialize};

use crate::CalibrationError;
use crate::board::{Board, Dictionary, DictionaryBackend};

/// One detected marker.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub id: u32,
    /// Top-left, top-right, bottom-right, bottom-left of the printed marker, pixels.
    pub corners: [Point2<f64>; 4],
}

impl Marker {
    /// Mean side length, pixels.
    pub fn side(&self) -> f64 {
        corners_side(&self.corners)
    }
}

fn corners_side(corners: &[Point2<f64>; 4]) -> f64 {
    (0..4)
        .map(|i| (corners[(i + 1) % 4] - corners[i]).norm())
        .sum::<f64>()
        / 4.0
}

/// An 8-bit grey image's rows as slices, read without a call into OpenCV per pixel (the edge
/// refinement samples a few thousand points per marker).
struct GreyRows<'a> {
    rows: Vec<&'a [u8]>,
}

impl<'a> GreyRows<'a> {
    fn of(image: &'a Mat) -> Result<Self, CalibrationError> {
        let rows = (0..image.rows())
            .map(|r| image.at_row::<u8>(r).map_err(cv_error("image rows")))
            .collect::<Result<_, _>>()?;
        Ok(Self { rows })
    }

    /// Bilinear grey level at a sub-pixel position (OpenCV convention); `None` outside the image.
    fn sample(&self, x: f64, y: f64) -> Option<f64> {
        let (x0, y0) = (x.floor(), y.floor());
        // NaN fails the comparisons and reads as outside.
        if !(x0 >= 0.0 && y0 >= 0.0) {
            return None;
        }
        let (c, r) = (x0 as usize, y0 as usize);
        let (top, bottom) = (self.rows.get(r)?, self.rows.get(r + 1)?);
        let at = |row: &[u8], c: usize| row.get(c).map(|v| f64::from(*v));
        let (fx, fy) = (x - x0, y - y0);
        let upper = at(top, c)? * (1.0 - fx) + at(top, c + 1)? * fx;
        let lower = at(bottom, c)? * (1.0 - fx) + at(bottom, c + 1)? * fx;
        Some(upper * (1.0 - fy) + lower * fy)
    }
}

/// Edge-line refinement of a marker quad (see [`CornerRefinement::Edges`]); `None` when an edge
/// cannot be measured (too close to the image border, too little contrast).
fn refine_edges(
    image: &GreyRows<'_>,
    corners: &[Point2<f64>; 4],
    module: f64,
) -> Result<Option<[Point2<f64>; 4]>, CalibrationError> {
    // Profiles reach ±0.45 module across the edge: inside stays on the black border, outside on
    // the quiet zone.
    let reach = (0.45 * module).clamp(1.5, 6.0);
    let step = 0.25;
    let mut lines = Vec::with_capacity(4);
    let centre = corners
        .iter()
        .fold(nalgebra::Vector2::zeros(), |a, c| a + c.coords)
        / 4.0;
    for i in 0..4 {
        let (a, b) = (corners[i], corners[(i + 1) % 4]);
        let along = b - a;
        let length = along.norm();
        if length < 4.0 {
            return Ok(None);
        }
        let dir = along / length;
        let mut normal = nalgebra::Vector2::new(-dir.y, dir.x);
        if normal.dot(&(a.coords - centre)) < 0.0 {
            normal = -normal; // outwards
        }
        let samples = ((0.7 * length) / 1.5).ceil().max(4.0) as usize;
        let mut points = Vec::with_capacity(samples);
        for k in 0..samples {
            let t = 0.15 + 0.7 * k as f64 / (samples - 1) as f64;
            let base = a + along * t;
            // Intensity rises from the black border (inside) to the white quiet zone (outside):
            // the edge is where the profile crosses halfway between the two levels (the levels
            // from the profile's ends, so that noise averages out).
            let n = (2.0 * reach / step) as usize;
            let mut profile = Vec::with_capacity(n + 1);
            for j in 0..=n {
                let p = base + normal * (-reach + j as f64 * step);
                let Some(v) = image.sample(p.x, p.y) else {
                    return Ok(None);
                };
                profile.push(v);
            }
            let ends = (n / 5).max(1);
            let dark = profile[..ends].iter().sum::<f64>() / ends as f64;
            let bright = profile[n + 1 - ends..].iter().sum::<f64>() / ends as f64;
            if bright - dark < 30.0 {
                continue;
            }
            let half = (dark + bright) / 2.0;
            // The crossing nearest the profile's middle.
            let crossing = (0..n)
                .filter(|&j| {
                    (profile[j] - half) * (profile[j + 1] - half) <= 0.0
                        && profile[j + 1] != profile[j]
                })
                .min_by_key(|&j| (j as i64 * 2 + 1 - n as i64).abs());
            if let Some(j) = crossing {
                let f = (half - profile[j]) / (profile[j + 1] - profile[j]);
                let s = -reach + (j as f64 + f) * step;
                points.push(base + normal * s);
            }
        }
        if points.len() < 3 {
            return Ok(None);
        }
        lines.push(fit_line(&points));
    }
    let mut out = *corners;
    for i in 0..4 {
        // Corner i is where the edge before it (i − 1 → i) meets the edge after it (i → i + 1).
        let (p1, d1) = lines[(i + 3) % 4];
        let (p2, d2) = lines[i];
        let m = nalgebra::Matrix2::new(d1.x, -d2.x, d1.y, -d2.y);
        let Some(inv) = m.try_inverse() else {
            return Ok(None);
        };
        let ts = inv * (p2 - p1);
        let corner = p1 + d1 * ts.x;
        if (corner - corners[i]).norm() > 0.5 * module.max(2.0) {
            return Ok(None);
        }
        out[i] = corner;
    }
    Ok(Some(out))
}

/// Total least-squares line through points: `(a point on it, unit direction)`.
fn fit_line(points: &[Point2<f64>]) -> (Point2<f64>, nalgebra::Vector2<f64>) {
    let n = points.len() as f64;
    let mean = points
        .iter()
        .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
        / n;
    let mut cov = nalgebra::Matrix2::zeros();
    for p in points {
        let d = p.coords - mean;
        cov += d * d.transpose();
    }
    let eig = nalgebra::SymmetricEigen::new(cov);
    let k = if eig.eigenvalues[0] > eig.eigenvalues[1] {
        0
    } else {
        1
    };
    (Point2::from(mean), eig.eigenvectors.column(k).into_owned())
}

/// A detector of one dictionary's markers in 8-bit grey images.
pub trait MarkerDetector {
    fn dictionary(&self) -> Dictionary;
    /// The markers in `image` (8-bit, one channel).
    fn detect(&mut self, image: &Mat) -> Result<Vec<Marker>, CalibrationError>;
}

/// How ArUco corners are refined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CornerRefinement {
    /// Contour vertices: whole pixels.
    None,
    /// Line fits to the four edges of the marker's black border, intersected (the default): each
    /// edge is located to sub-pixel precision at the centroid of the intensity gradient along
    /// its normal, at many points along it. Unbiased at the marker's outer corners, where
    /// `cornerSubPix` (built for chessboard saddles) is pulled inwards by blur.
    Edges,
    /// `cornerSubPix` with a window suited to each marker's module size.
    Subpix,
    /// OpenCV's contour-line fit.
    Contour,
    /// OpenCV's AprilTag-style quad fit.
    AprilTag,
}

impl std::str::FromStr for CornerRefinement {
    type Err = String;

    /// The refinement by the name `rig detect --refinement` takes.
    fn from_str(name: &str) -> Result<Self, String> {
        Ok(match name {
            "edges" => Self::Edges,
            "subpix" => Self::Subpix,
            "contour" => Self::Contour,
            "apriltag" => Self::AprilTag,
            "none" => Self::None,
            other => {
                return Err(format!(
                    "{other:?}: use edges, subpix, contour, apriltag or none"
                ));
            }
        })
    }
}

/// Detector settings (one table for both libraries; each uses its own part).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// ArUco corner refinement.
    pub refinement: CornerRefinement,
    /// Fixed sub-pixel window half-size in pixels; by default 0.3 of the marker's module size
    /// (the rule OpenCV 4.9 adopted), between 2 and 10 px.
    pub subpix_window: Option<u32>,
    /// OpenCV's ArUco3 fast detection (for live pipelines; less recall on small markers).
    pub aruco3: bool,
    /// AprilTag quad decimation (1 = full resolution, the default: accuracy and recall first).
    pub decimation: f32,
    /// AprilTag worker threads.
    pub threads: u8,
    /// AprilTag edge refinement (only acts when decimating).
    pub refine_edges: bool,
    /// AprilTag Gaussian blur sigma before quad detection (0 = none).
    pub sigma: f32,
    /// AprilTag bits of error correction accepted (tag16h5, with its small Hamming distance,
    /// always gets none).
    pub max_hamming: u8,
    /// AprilTag detections with a lower decision margin are dropped (tag16h5 uses at least 40,
    /// which removes the false positives it is known for).
    pub min_decision_margin: f32,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            refinement: CornerRefinement::Edges,
            subpix_window: None,
            aruco3: false,
            decimation: 1.0,
            threads: 1,
            refine_edges: true,
            sigma: 0.0,
            max_hamming: 1,
            min_decision_margin: 0.0,
        }
    }
}

/// Builds the detector that reads `dictionary`.
pub fn detector(
    dictionary: Dictionary,
    config: &DetectorConfig,
) -> Result<Box<dyn MarkerDetector>, CalibrationError> {
    Ok(match dictionary.backend() {
        DictionaryBackend::OpenCv(_) => Box::new(ArucoDetector::new(dictionary, config)?),
        DictionaryBackend::AprilTag(_) => Box::new(AprilTagDetector::new(dictionary, config)?),
    })
}

pub(crate) fn cv_error(what: &str) -> impl Fn(opencv::Error) -> CalibrationError + '_ {
    move |e| CalibrationError::Vision {
        what: what.to_owned(),
        detail: e.to_string(),
    }
}

/// The OpenCV dictionary object of an OpenCV-backed dictionary.
pub(crate) fn opencv_dictionary(
    dictionary: Dictionary,
) -> Result<Ptr<aruco::Dictionary>, CalibrationError> {
    match dictionary.backend() {
        DictionaryBackend::OpenCv(number) => aruco::get_predefined_dictionary_i32(number)
            .map_err(cv_error("OpenCV ArUco dictionary")),
        DictionaryBackend::AprilTag(family) => Err(CalibrationError::Vision {
            what: format!("dictionary {family}"),
            detail: "an AprilTag family is not an OpenCV dictionary".into(),
        }),
    }
}

/// ArUco detection through OpenCV's contrib module.
pub struct ArucoDetector {
    dictionary: Dictionary,
    cv_dictionary: Ptr<aruco::Dictionary>,
    parameters: Ptr<aruco::DetectorParameters>,
    config: DetectorConfig,
    /// Cells across a marker, border included.
    cells: f64,
}

impl std::fmt::Debug for ArucoDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArucoDetector")
            .field("dictionary", &self.dictionary)
            .field("config", &self.config)
            .finish()
    }
}

impl ArucoDetector {
    pub fn new(dictionary: Dictionary, config: &DetectorConfig) -> Result<Self, CalibrationError> {
        let cv_dictionary = opencv_dictionary(dictionary)?;
        let mut parameters =
            aruco::DetectorParameters::create().map_err(cv_error("ArUco detector parameters"))?;
        // Our own sub-pixel pass replaces OpenCV 4.6's fixed-window one.
        let method = match config.refinement {
            CornerRefinement::None | CornerRefinement::Subpix | CornerRefinement::Edges => {
                aruco::CORNER_REFINE_NONE
            }
            CornerRefinement::Contour => aruco::CORNER_REFINE_CONTOUR,
            CornerRefinement::AprilTag => aruco::CORNER_REFINE_APRILTAG,
        };
        parameters.set_corner_refinement_method(method);
        parameters.set_use_aruco3_detection(config.aruco3);
        let cells = f64::from(cv_dictionary.marker_size()) + 2.0;
        Ok(Self {
            dictionary,
            cv_dictionary,
            parameters,
            config: *config,
            cells,
        })
    }

    /// Raw OpenCV output: corners and ids.
    fn detect_raw(
        &self,
        image: &Mat,
    ) -> Result<(Vector<Vector<Point2f>>, Vector<i32>), CalibrationError> {
        let mut corners: Vector<Vector<Point2f>> = Vector::new();
        let mut ids: Vector<i32> = Vector::new();
        let mut rejected: Vector<Vector<Point2f>> = Vector::new();
        aruco::detect_markers(
            image,
            &self.cv_dictionary,
            &mut corners,
            &mut ids,
            &self.parameters,
            &mut rejected,
        )
        .map_err(cv_error("ArUco detection"))?;
        Ok((corners, ids))
    }
}

impl MarkerDetector for ArucoDetector {
    fn dictionary(&self) -> Dictionary {
        self.dictionary
    }

    fn detect(&mut self, image: &Mat) -> Result<Vec<Marker>, CalibrationError> {
        check_grey(image)?;
        let (corners, ids) = self.detect_raw(image)?;
        let rows = if self.config.refinement == CornerRefinement::Edges && !ids.is_empty() {
            Some(GreyRows::of(image)?)
        } else {
            None
        };
        let mut out = Vec::with_capacity(ids.len());
        for (quad, id) in corners.iter().zip(ids.iter()) {
            let mut quad = quad;
            if self.config.refinement == CornerRefinement::Subpix {
                let side = (0..4)
                    .map(|i| {
                        let (a, b) = (
                            quad.get(i).unwrap_or_default(),
                            quad.get((i + 1) % 4).unwrap_or_default(),
                        );
                        (b - a).norm()
                    })
                    .sum::<f64>()
                    / 4.0;
                let window = self
                    .config
                    .subpix_window
                    .map(f64::from)
                    .unwrap_or((0.3 * side / self.cells).round())
                    .clamp(2.0, 10.0) as i32;
                imgproc::corner_sub_pix(
                    image,
                    &mut quad,
                    Size::new(window, window),
                    Size::new(-1, -1),
                    TermCriteria::new(3, 40, 0.001).map_err(cv_error("sub-pixel criteria"))?,
                )
                .map_err(cv_error("ArUco corner refinement"))?;
            }
            let p = |i: usize| {
                let c = quad.get(i).unwrap_or_default();
                Point2::new(f64::from(c.x), f64::from(c.y))
            };
            let mut corners = [p(0), p(1), p(2), p(3)];
            if let Some(rows) = &rows {
                let module = corners_side(&corners) / self.cells;
                for _ in 0..2 {
                    if let Some(refined) = refine_edges(rows, &corners, module)? {
                        corners = refined;
                    }
                }
            }
            out.push(Marker {
                id: id as u32,
                corners,
            });
        }
        Ok(out)
    }
}

/// AprilTag 3 detection through the AprilTag library.
pub struct AprilTagDetector {
    dictionary: Dictionary,
    detector: apriltag::Detector,
    config: DetectorConfig,
}

impl std::fmt::Debug for AprilTagDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AprilTagDetector")
            .field("dictionary", &self.dictionary)
            .field("config", &self.config)
            .finish()
    }
}

impl AprilTagDetector {
    pub fn new(dictionary: Dictionary, config: &DetectorConfig) -> Result<Self, CalibrationError> {
        let DictionaryBackend::AprilTag(name) = dictionary.backend() else {
            return Err(CalibrationError::Vision {
                what: format!("dictionary {}", dictionary.name()),
                detail: "not an AprilTag family (use the ArUco detector)".into(),
            });
        };
        let family: apriltag::Family = name.parse().map_err(|e| CalibrationError::Vision {
            what: format!("AprilTag family {name}"),
            detail: format!("{e:?}"),
        })?;
        let mut detector = apriltag::Detector::builder()
            .add_family_bits(
                family,
                if name == "tag16h5" {
                    0
                } else {
                    usize::from(config.max_hamming)
                },
            )
            .build()
            .map_err(|e| CalibrationError::Vision {
                what: format!("AprilTag detector for {name}"),
                detail: format!("{e:?}"),
            })?;
        detector.set_decimation(config.decimation.max(1.0));
        detector.set_thread_number(config.threads.max(1));
        detector.set_refine_edges(config.refine_edges);
        detector.set_sigma(config.sigma);
        Ok(Self {
            dictionary,
            detector,
            config: *config,
        })
    }
}

/// AprilTag (before its 2024 convention change, as the library we link) puts the centre of the
/// top-left pixel at (0.5, 0.5); OpenCV puts it at (0, 0).
pub const APRILTAG_TO_OPENCV: f64 = -0.5;

impl MarkerDetector for AprilTagDetector {
    fn dictionary(&self) -> Dictionary {
        self.dictionary
    }

    fn detect(&mut self, image: &Mat) -> Result<Vec<Marker>, CalibrationError> {
        check_grey(image)?;
        let (width, height) = (image.cols() as usize, image.rows() as usize);
        let mut buffer =
            apriltag::Image::zeros_with_stride(width, height, width.next_multiple_of(96)).map_err(
                |e| CalibrationError::Vision {
                    what: "AprilTag image".into(),
                    detail: format!("{e:?}"),
                },
            )?;
        let stride = buffer.stride();
        let bytes = buffer.as_slice_mut();
        for row in 0..height {
            let src = image
                .at_row::<u8>(row as i32)
                .map_err(cv_error("image row"))?;
            bytes[row * stride..row * stride + width].copy_from_slice(src);
        }
        let mut out = Vec::new();
        let min_margin = match self.dictionary {
            Dictionary::Tag16h5 => self.config.min_decision_margin.max(40.0),
            _ => self.config.min_decision_margin,
        };
        for d in self.detector.detect(&buffer) {
            if d.decision_margin() < min_margin {
                continue;
            }
            // AprilTag wraps its corners counter-clockwise from the tag's bottom-left (tag frame
            // x right, y down): p0 bottom-left, p1 bottom-right, p2 top-right, p3 top-left.
            let c = d.corners();
            let p =
                |i: usize| Point2::new(c[i][0] + APRILTAG_TO_OPENCV, c[i][1] + APRILTAG_TO_OPENCV);
            out.push(Marker {
                id: d.id() as u32,
                corners: [p(3), p(2), p(1), p(0)],
            });
        }
        out.sort_by_key(|m| m.id);
        Ok(out)
    }
}

fn check_grey(image: &Mat) -> Result<(), CalibrationError> {
    if image.typ() != opencv::core::CV_8UC1 || image.empty() {
        return Err(CalibrationError::Vision {
            what: "image".into(),
            detail: format!(
                "expected a non-empty 8-bit grey image, got type {} of {} × {}",
                image.typ(),
                image.cols(),
                image.rows()
            ),
        });
    }
    Ok(())
}

/// Board points seen in one image: `(point id, pixel)` (see [`Board::points`]).
pub type BoardPoints = Vec<(u32, Point2<f64>)>;

/// The board's points in an image, from the markers detected in it: ChArUco corners through
/// OpenCV's interpolation (each refined with `cornerSubPix`, two adjacent markers required), or
/// the corners of a grid's markers.
pub fn board_points(
    board: &Board,
    image: &Mat,
    markers: &[Marker],
) -> Result<BoardPoints, CalibrationError> {
    match board {
        Board::Charuco(b) => {
            let dictionary = opencv_dictionary(b.dictionary)?;
            let cv_board = aruco::CharucoBoard::create(
                b.squares_x as i32,
                b.squares_y as i32,
                b.square_length as f32,
                b.marker_length as f32,
                &dictionary,
            )
            .map_err(cv_error("ChArUco board"))?;
            let mut corners: Vector<Vector<Point2f>> = Vector::new();
            let mut ids: Vector<i32> = Vector::new();
            for m in markers {
                corners.push(
                    m.corners
                        .iter()
                        .map(|c| Point2f::new(c.x as f32, c.y as f32))
                        .collect(),
                );
                ids.push(m.id as i32);
            }
            if ids.is_empty() {
                return Ok(Vec::new());
            }
            let mut charuco_corners: Vector<Point2f> = Vector::new();
            let mut charuco_ids: Vector<i32> = Vector::new();
            aruco::interpolate_corners_charuco_def(
                &corners,
                &ids,
                image,
                &cv_board,
                &mut charuco_corners,
                &mut charuco_ids,
            )
            .map_err(cv_error("ChArUco corner interpolation"))?;
            // OpenCV 4.6's own refinement stops short of the saddle point (by up to 0.7 px on
            // exact images); refine again with a window that stays clear of the marker corners
            // nearest to each chessboard corner.
            if !charuco_corners.is_empty() {
                let px_per_m = markers.iter().map(Marker::side).sum::<f64>()
                    / markers.len() as f64
                    / b.marker_length;
                let clearance = (b.square_length - b.marker_length) / 2.0 * px_per_m;
                let window = (0.75 * clearance).floor().clamp(2.0, 10.0) as i32;
                imgproc::corner_sub_pix(
                    image,
                    &mut charuco_corners,
                    Size::new(window, window),
                    Size::new(-1, -1),
                    TermCriteria::new(3, 40, 0.001).map_err(cv_error("sub-pixel criteria"))?,
                )
                .map_err(cv_error("ChArUco corner refinement"))?;
            }
            let mut out: BoardPoints = charuco_ids
                .iter()
                .zip(charuco_corners.iter())
                .map(|(id, c)| (id as u32, Point2::new(f64::from(c.x), f64::from(c.y))))
                .collect();
            out.sort_by_key(|(id, _)| *id);
            Ok(out)
        }
        Board::Grid(g) => {
            let count = g.markers_x * g.markers_y;
            let mut out = BoardPoints::new();
            for m in markers {
                if m.id < g.first_id || m.id >= g.first_id + count {
                    continue;
                }
                let base = (m.id - g.first_id) * 4;
                for (k, c) in m.corners.iter().enumerate() {
                    out.push((base + k as u32, *c));
                }
            }
            out.sort_by_key(|(id, _)| *id);
            Ok(out)
        }
    }
}

/// An image of one marker for printing or rendering, 8-bit grey, with the square that detectors
/// report as its corners: `(offset, side)` in pixels from the image's top-left edge.
#[derive(Debug)]
pub struct MarkerImage {
    pub image: Mat,
    /// The detected square starts `offset` pixels in from the image's top-left edge...
    pub offset: u32,
    /// ... and is `side` pixels wide.
    pub side: u32,
}

/// Draws marker `id` of `dictionary`, `cell_px` pixels per cell. ArUco markers are the black
/// square itself; AprilTag images include the white ring (and, for tagStandard41h12, the data
/// outside the border) around the detected square.
pub fn marker_image(
    dictionary: Dictionary,
    id: u32,
    cell_px: u32,
) -> Result<MarkerImage, CalibrationError> {
    if id >= dictionary.size() {
        return Err(CalibrationError::Vision {
            what: format!("marker {id} of {}", dictionary.name()),
            detail: format!("the dictionary has {} markers", dictionary.size()),
        });
    }
    match dictionary.backend() {
        DictionaryBackend::OpenCv(_) => {
            let cv = opencv_dictionary(dictionary)?;
            let cells = cv.marker_size() as u32 + 2;
            let mut image = Mat::default();
            aruco::draw_marker(&cv, id as i32, (cells * cell_px) as i32, &mut image, 1)
                .map_err(cv_error("drawing a marker"))?;
            Ok(MarkerImage {
                image,
                offset: 0,
                side: cells * cell_px,
            })
        }
        DictionaryBackend::AprilTag(family) => {
            let (cells, total, border) = crate::apriltag_image::tag_cells(family, id)?;
            let n = total as usize;
            let mut small = Mat::new_rows_cols_with_default(
                total as i32,
                total as i32,
                opencv::core::CV_8UC1,
                0.into(),
            )
            .map_err(cv_error("marker image"))?;
            for (i, v) in cells.iter().enumerate() {
                *small
                    .at_2d_mut::<u8>((i / n) as i32, (i % n) as i32)
                    .map_err(cv_error("marker image"))? = *v;
            }
            let mut image = Mat::default();
            imgproc::resize(
                &small,
                &mut image,
                Size::new((total * cell_px) as i32, (total * cell_px) as i32),
                0.0,
                0.0,
                imgproc::INTER_NEAREST,
            )
            .map_err(cv_error("marker image"))?;
            Ok(MarkerImage {
                image,
                offset: (total - border) / 2 * cell_px,
                side: border * cell_px,
            })
        }
    }
}
