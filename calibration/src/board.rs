//! Calibration boards described in TOML: ChArUco boards and grids of markers, in metres.
//!
//! ```toml
//! kind = "charuco"
//! squares_x = 5
//! squares_y = 7
//! square_length = 0.04
//! marker_length = 0.02
//! dictionary = "DICT_6X6_250"
//! ```
//!
//! The board frame is OpenCV's: origin at a board corner, x along `squares_x`, y along
//! `squares_y`, z out of the board's back (the board lies in z = 0).

use std::path::Path;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::CalibrationError;

/// The marker dictionaries of OpenCV's ArUco module and AprilTag, by their OpenCV names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Dictionary {
    #[serde(rename = "DICT_4X4_50")]
    Dict4x4_50,
    #[serde(rename = "DICT_4X4_100")]
    Dict4x4_100,
    #[serde(rename = "DICT_4X4_250")]
    Dict4x4_250,
    #[serde(rename = "DICT_4X4_1000")]
    Dict4x4_1000,
    #[serde(rename = "DICT_5X5_50")]
    Dict5x5_50,
    #[serde(rename = "DICT_5X5_100")]
    Dict5x5_100,
    #[serde(rename = "DICT_5X5_250")]
    Dict5x5_250,
    #[serde(rename = "DICT_5X5_1000")]
    Dict5x5_1000,
    #[serde(rename = "DICT_6X6_50")]
    Dict6x6_50,
    #[serde(rename = "DICT_6X6_100")]
    Dict6x6_100,
    #[serde(rename = "DICT_6X6_250")]
    Dict6x6_250,
    #[serde(rename = "DICT_6X6_1000")]
    Dict6x6_1000,
    #[serde(rename = "DICT_7X7_50")]
    Dict7x7_50,
    #[serde(rename = "DICT_7X7_100")]
    Dict7x7_100,
    #[serde(rename = "DICT_7X7_250")]
    Dict7x7_250,
    #[serde(rename = "DICT_7X7_1000")]
    Dict7x7_1000,
    #[serde(rename = "DICT_ARUCO_ORIGINAL")]
    ArucoOriginal,
    #[serde(rename = "DICT_APRILTAG_16h5")]
    AprilTag16h5,
    #[serde(rename = "DICT_APRILTAG_25h9")]
    AprilTag25h9,
    #[serde(rename = "DICT_APRILTAG_36h10")]
    AprilTag36h10,
    #[serde(rename = "DICT_APRILTAG_36h11")]
    AprilTag36h11,
    /// AprilTag 3's own families, detected by the AprilTag library.
    #[serde(rename = "tag36h11")]
    Tag36h11,
    #[serde(rename = "tag25h9")]
    Tag25h9,
    #[serde(rename = "tag16h5")]
    Tag16h5,
    #[serde(rename = "tagStandard41h12")]
    TagStandard41h12,
}

impl Dictionary {
    /// How many distinct markers the dictionary has.
    pub fn size(self) -> u32 {
        use Dictionary::*;
        match self {
            Dict4x4_50 | Dict5x5_50 | Dict6x6_50 | Dict7x7_50 => 50,
            Dict4x4_100 | Dict5x5_100 | Dict6x6_100 | Dict7x7_100 => 100,
            Dict4x4_250 | Dict5x5_250 | Dict6x6_250 | Dict7x7_250 => 250,
            Dict4x4_1000 | Dict5x5_1000 | Dict6x6_1000 | Dict7x7_1000 => 1000,
            ArucoOriginal => 1024,
            AprilTag16h5 => 30,
            AprilTag25h9 => 35,
            AprilTag36h10 => 2320,
            AprilTag36h11 | Tag36h11 => 587,
            Tag25h9 => 35,
            Tag16h5 => 30,
            TagStandard41h12 => 2115,
        }
    }

    /// The detector library that reads this dictionary.
    pub fn backend(self) -> DictionaryBackend {
        use Dictionary::*;
        use opencv::aruco::PREDEFINED_DICTIONARY_NAME as P;
        let cv = |p: P| DictionaryBackend::OpenCv(p as i32);
        match self {
            Dict4x4_50 => cv(P::DICT_4X4_50),
            Dict4x4_100 => cv(P::DICT_4X4_100),
            Dict4x4_250 => cv(P::DICT_4X4_250),
            Dict4x4_1000 => cv(P::DICT_4X4_1000),
            Dict5x5_50 => cv(P::DICT_5X5_50),
            Dict5x5_100 => cv(P::DICT_5X5_100),
            Dict5x5_250 => cv(P::DICT_5X5_250),
            Dict5x5_1000 => cv(P::DICT_5X5_1000),
            Dict6x6_50 => cv(P::DICT_6X6_50),
            Dict6x6_100 => cv(P::DICT_6X6_100),
            Dict6x6_250 => cv(P::DICT_6X6_250),
            Dict6x6_1000 => cv(P::DICT_6X6_1000),
            Dict7x7_50 => cv(P::DICT_7X7_50),
            Dict7x7_100 => cv(P::DICT_7X7_100),
            Dict7x7_250 => cv(P::DICT_7X7_250),
            Dict7x7_1000 => cv(P::DICT_7X7_1000),
            ArucoOriginal => cv(P::DICT_ARUCO_ORIGINAL),
            AprilTag16h5 => cv(P::DICT_APRILTAG_16h5),
            AprilTag25h9 => cv(P::DICT_APRILTAG_25h9),
            AprilTag36h10 => cv(P::DICT_APRILTAG_36h10),
            AprilTag36h11 => cv(P::DICT_APRILTAG_36h11),
            Tag36h11 => DictionaryBackend::AprilTag("tag36h11"),
            Tag25h9 => DictionaryBackend::AprilTag("tag25h9"),
            Tag16h5 => DictionaryBackend::AprilTag("tag16h5"),
            TagStandard41h12 => DictionaryBackend::AprilTag("tagStandard41h12"),
        }
    }

    /// Parses the name used in board files and on the command line (`DICT_6X6_250`, `tag36h11`).
    pub fn from_name(name: &str) -> Result<Self, String> {
        #[derive(Deserialize)]
        struct Wrapper {
            d: Dictionary,
        }
        toml::from_str::<Wrapper>(&format!("d = {name:?}"))
            .map(|w| w.d)
            .map_err(|_| {
                format!(
                    "unknown dictionary {name:?}: use an OpenCV name such as DICT_6X6_250 or DICT_APRILTAG_36h11, \
                     or an AprilTag family: tag36h11, tag25h9, tag16h5, tagStandard41h12"
                )
            })
    }

    /// The name used in board files.
    pub fn name(self) -> String {
        toml::Value::try_from(self)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_else(|| format!("{self:?}"))
    }
}

impl std::str::FromStr for Dictionary {
    type Err = String;

    fn from_str(name: &str) -> Result<Self, String> {
        Self::from_name(name)
    }
}

/// Which library detects a dictionary's markers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DictionaryBackend {
    /// OpenCV's contrib ArUco module, with its predefined dictionary number.
    OpenCv(i32),
    /// The AprilTag library, with its family name.
    AprilTag(&'static str),
}

/// A ChArUco board: a chessboard with a marker in every white square.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CharucoBoard {
    pub squares_x: u32,
    pub squares_y: u32,
    /// m.
    pub square_length: f64,
    /// m.
    pub marker_length: f64,
    pub dictionary: Dictionary,
}

/// A grid of markers (an ArUco or AprilTag grid board).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerGrid {
    pub markers_x: u32,
    pub markers_y: u32,
    /// m.
    pub marker_length: f64,
    /// Gap between neighbouring markers, m.
    pub marker_separation: f64,
    pub dictionary: Dictionary,
    /// Id of the first marker (the others follow row by row).
    #[serde(default)]
    pub first_id: u32,
}

/// A board, as its TOML file describes it (`kind = "charuco" | "grid"`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Board {
    Charuco(CharucoBoard),
    Grid(MarkerGrid),
}

impl Board {
    /// Reads and validates a board file; errors name the file and the field.
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let text = crate::read_text(path)?;
        Self::from_toml(&text, &path.display().to_string())
    }

    pub fn from_toml(text: &str, what: &str) -> Result<Self, CalibrationError> {
        let board: Board = toml::from_str(text).map_err(|e| CalibrationError::Toml {
            what: what.to_owned(),
            detail: e.to_string(),
        })?;
        board.validate().map_err(|detail| CalibrationError::Board {
            what: what.to_owned(),
            detail,
        })?;
        Ok(board)
    }

    /// The board's own consistency: positive sizes, markers that fit their squares, enough
    /// markers in the dictionary.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "{name} must be a positive length in metres, got {v}"
                ))
            }
        };
        match self {
            Board::Charuco(b) => {
                if b.squares_x < 2 || b.squares_y < 2 {
                    return Err(format!(
                        "a ChArUco board needs at least 2 × 2 squares, got {} × {}",
                        b.squares_x, b.squares_y
                    ));
                }
                positive("square_length", b.square_length)?;
                positive("marker_length", b.marker_length)?;
                if matches!(b.dictionary.backend(), DictionaryBackend::AprilTag(_)) {
                    return Err(format!(
                        "a ChArUco board needs an OpenCV dictionary, {} is an AprilTag family \
                         (use DICT_APRILTAG_36h11, or a marker grid)",
                        b.dictionary.name()
                    ));
                }
                if b.marker_length >= b.square_length {
                    return Err(format!(
                        "marker_length {} must be smaller than square_length {}",
                        b.marker_length, b.square_length
                    ));
                }
            }
            Board::Grid(g) => {
                if g.markers_x < 1 || g.markers_y < 1 {
                    return Err("a marker grid needs at least one marker".into());
                }
                positive("marker_length", g.marker_length)?;
                positive("marker_separation", g.marker_separation)?;
            }
        }
        let (first, count) = (self.first_id(), self.marker_count());
        let size = self.dictionary().size();
        if first + count > size {
            return Err(format!(
                "the board needs marker ids {first} .. {} but {:?} has {size} markers",
                first + count - 1,
                self.dictionary()
            ));
        }
        Ok(())
    }

    /// Advice on boards that work but invite trouble.
    pub fn warnings(&self) -> Vec<String> {
        match self {
            Board::Charuco(b) if b.squares_y % 2 == 0 => vec![format!(
                "{} rows of squares: OpenCV 4.6 and later versions disagree on the chessboard parity of \
                 ChArUco boards with an even number of rows; prefer an odd number (e.g. 5 × 7), or print \
                 the board with the OpenCV that detects it",
                b.squares_y
            )],
            _ => Vec::new(),
        }
    }

    pub fn dictionary(&self) -> Dictionary {
        match self {
            Board::Charuco(b) => b.dictionary,
            Board::Grid(g) => g.dictionary,
        }
    }

    fn first_id(&self) -> u32 {
        match self {
            Board::Charuco(_) => 0,
            Board::Grid(g) => g.first_id,
        }
    }

    /// Markers on the board.
    pub fn marker_count(&self) -> u32 {
        match self {
            // One marker per white square: half of them, rounded down.
            Board::Charuco(b) => b.squares_x * b.squares_y / 2,
            Board::Grid(g) => g.markers_x * g.markers_y,
        }
    }

    /// Every point a detector reports, indexed by its point id: the ChArUco corners (by corner
    /// id), or for a grid the four corners of each marker (`4 · (id − first_id) + corner`).
    pub fn points(&self) -> Vec<Point3<f64>> {
        self.object_points().into_iter().map(|(_, p)| p).collect()
    }

    /// The ChArUco corners (inner chessboard corners, ids row by row from 0) in the board frame,
    /// or the four corners of every marker of a grid (ids row by row, corners clockwise from the
    /// top-left as OpenCV orders them).
    pub fn object_points(&self) -> Vec<(u32, Point3<f64>)> {
        match self {
            Board::Charuco(b) => {
                let mut out = Vec::new();
                for y in 0..b.squares_y - 1 {
                    for x in 0..b.squares_x - 1 {
                        let id = y * (b.squares_x - 1) + x;
                        out.push((
                            id,
                            Point3::new(
                                (x + 1) as f64 * b.square_length,
                                (y + 1) as f64 * b.square_length,
                                0.0,
                            ),
                        ));
                    }
                }
                out
            }
            Board::Grid(g) => {
                let mut out = Vec::new();
                let step = g.marker_length + g.marker_separation;
                for y in 0..g.markers_y {
                    for x in 0..g.markers_x {
                        let id = g.first_id + y * g.markers_x + x;
                        let (x0, y0) = (x as f64 * step, y as f64 * step);
                        let l = g.marker_length;
                        for (dx, dy) in [(0.0, 0.0), (l, 0.0), (l, l), (0.0, l)] {
                            out.push((id, Point3::new(x0 + dx, y0 + dy, 0.0)));
                        }
                    }
                }
                out
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CHARUCO: &str = r#"
        kind = "charuco"
        squares_x = 5
        squares_y = 7
        square_length = 0.04
        marker_length = 0.02
        dictionary = "DICT_6X6_250"
    "#;

    #[test]
    fn the_example_board_loads_with_its_corners() -> Result<(), CalibrationError> {
        let board = Board::from_toml(CHARUCO, "example")?;
        assert_eq!(board.marker_count(), 17);
        assert!(board.warnings().is_empty());
        let corners = board.object_points();
        assert_eq!(corners.len(), 4 * 6);
        assert_eq!(corners[0], (0, Point3::new(0.04, 0.04, 0.0)));
        assert_eq!(corners[23], (23, Point3::new(0.16, 0.24, 0.0)));
        Ok(())
    }

    #[test]
    fn a_grid_lists_four_corners_per_marker() -> Result<(), CalibrationError> {
        let text = r#"
            kind = "grid"
            markers_x = 3
            markers_y = 2
            marker_length = 0.05
            marker_separation = 0.01
            dictionary = "DICT_APRILTAG_36h11"
            first_id = 10
        "#;
        let board = Board::from_toml(text, "grid")?;
        let points = board.object_points();
        assert_eq!(points.len(), 24);
        assert_eq!(points[4].0, 11);
        assert!((points[4].1 - Point3::new(0.06, 0.0, 0.0)).norm() < 1e-12);
        assert!((points[6].1 - Point3::new(0.11, 0.05, 0.0)).norm() < 1e-12);
        Ok(())
    }

    #[test]
    fn bad_boards_name_the_field() {
        let too_big = CHARUCO.replace("marker_length = 0.02", "marker_length = 0.05");
        let err = Board::from_toml(&too_big, "board.toml")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains("board.toml") && err.contains("marker_length 0.05"),
            "{err}"
        );
        let unknown = CHARUCO.replace("DICT_6X6_250", "DICT_9X9_1");
        let err = Board::from_toml(&unknown, "board.toml")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("DICT_9X9_1"), "{err}");
        let extra = format!("{CHARUCO}\ncolour = \"red\"\n");
        let err = Board::from_toml(&extra, "board.toml")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("colour"), "{err}");
        let crowded = CHARUCO
            .replace("squares_x = 5", "squares_x = 15")
            .replace("squares_y = 7", "squares_y = 9")
            .replace("DICT_6X6_250", "DICT_6X6_50");
        let err = Board::from_toml(&crowded, "board.toml")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("has 50 markers"), "{err}");
        let even = CHARUCO.replace("squares_y = 7", "squares_y = 8");
        let board = Board::from_toml(&even, "even").unwrap_or_else(|e| panic!("{e}"));
        assert!(board.warnings()[0].contains("parity"));
    }
}
