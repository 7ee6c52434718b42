//! Reading image folders: one image per file, one folder per camera, same file stem = same
//! instant. Errors name the file or folder at fault.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use opencv::core::Mat;
use opencv::imgcodecs;
use opencv::prelude::*;

use crate::CalibrationError;

const EXTENSIONS: [&str; 8] = ["png", "jpg", "jpeg", "bmp", "tif", "tiff", "pgm", "ppm"];

fn io(path: &Path) -> impl Fn(std::io::Error) -> CalibrationError + '_ {
    move |source| CalibrationError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The image files in `dir`, sorted by name; an error when there are none.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>, CalibrationError> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let path = entry.map_err(io(dir))?.path();
        let is_image = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()));
        if path.is_file() && is_image {
            out.push(path);
        }
    }
    out.sort();
    if out.is_empty() {
        return Err(CalibrationError::Calibration {
            what: dir.display().to_string(),
            detail: format!(
                "no images in this folder (looked for {})",
                EXTENSIONS.join(", ")
            ),
        });
    }
    Ok(out)
}

/// Loads an image as 8-bit grey.
pub fn load_grey(path: &Path) -> Result<Mat, CalibrationError> {
    let unreadable = |detail: String| CalibrationError::Vision {
        what: path.display().to_string(),
        detail,
    };
    if !path.is_file() {
        return Err(unreadable("no such file".into()));
    }
    let image = imgcodecs::imread(path, imgcodecs::IMREAD_GRAYSCALE)
        .map_err(|e| unreadable(format!("cannot read the image: {e}")))?;
    if image.empty() {
        return Err(unreadable(
            "cannot read the image (not an image, or a format OpenCV does not know)".into(),
        ));
    }
    Ok(image)
}

/// Writes an 8-bit image (PNG, JPEG, … by extension).
pub fn save(path: &Path, image: &Mat) -> Result<(), CalibrationError> {
    let fail = |detail: String| CalibrationError::Vision {
        what: path.display().to_string(),
        detail,
    };
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let ok = imgcodecs::imwrite(path, image, &opencv::core::Vector::new())
        .map_err(|e| fail(format!("cannot write the image: {e}")))?;
    if ok {
        Ok(())
    } else {
        Err(fail(
            "OpenCV could not write the image (check the extension)".into(),
        ))
    }
}

/// A multi-camera image set: `dir/<camera>/<stem>.<ext>`.
#[derive(Debug, Clone)]
pub struct ImageSet {
    /// Camera names (the folder names), sorted.
    pub cameras: Vec<String>,
    /// Frame stems, sorted: the union over cameras.
    pub frames: Vec<String>,
    /// `files[camera][frame]`.
    pub files: Vec<Vec<Option<PathBuf>>>,
}

impl ImageSet {
    pub fn open(dir: &Path) -> Result<Self, CalibrationError> {
        let mut folders = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(io(dir))? {
            let path = entry.map_err(io(dir))?.path();
            if path.is_dir() {
                folders.push(path);
            }
        }
        folders.sort();
        if folders.is_empty() {
            return Err(CalibrationError::Calibration {
                what: dir.display().to_string(),
                detail: "expected one folder per camera in it, found none".into(),
            });
        }
        let mut per_camera: Vec<BTreeMap<String, PathBuf>> = Vec::new();
        let mut cameras = Vec::new();
        for folder in &folders {
            let mut stems = BTreeMap::new();
            for file in list_images(folder)? {
                let stem = file
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                stems.insert(stem, file);
            }
            cameras.push(
                folder
                    .file_name()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default(),
            );
            per_camera.push(stems);
        }
        let mut frames: Vec<String> = per_camera.iter().flat_map(|m| m.keys().cloned()).collect();
        frames.sort();
        frames.dedup();
        let files = per_camera
            .iter()
            .map(|m| frames.iter().map(|f| m.get(f).cloned()).collect())
            .collect();
        Ok(Self {
            cameras,
            frames,
            files,
        })
    }
}

/// `(width, height)` of an image.
pub fn size(image: &Mat) -> (u32, u32) {
    (image.cols().max(0) as u32, image.rows().max(0) as u32)
}
