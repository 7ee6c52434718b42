//! The Motion-JPEG video writer: each frame a JPEG from libjpeg-turbo (OpenCV's `imencode`),
//! in an AVI 1.0 file whose every frame reaches the operating system as it is written.
//!
//! Why not OpenCV's `VideoWriter`: its own Motion-JPEG encoder costs 3–4 ms per 640×480 frame and
//! (OpenCV 4.6) writes grey videos that FFmpeg cannot decode; its FFmpeg back-end is fast but
//! holds 32 KiB of the file in memory, which a killed recorder loses (tens of frames of a quiet
//! scene), and takes no quality setting. No well-kept Rust crate writes AVI. The container is
//! small: the RIFF header lists (`hdrl`: `avih`, `strl` with `strh` and the `strf` bitmap header,
//! FourCC `MJPG`), the `movi` list of `00dc` chunks, one per frame, and the `idx1` index written
//! at the end. Until then the sizes in the headers are 0, which FFmpeg's AVI reader takes as
//! "to the end of the file", so a cut file reads up to its last whole frame; [`MjpegWriter::finish`]
//! writes the index and the sizes and syncs the file.

use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use opencv::core::{Mat, Vector};

use crate::EpisodeError;

/// JPEG quality of the frames (libjpeg's scale): sensor noise and marker edges kept.
pub(crate) const JPEG_QUALITY: i32 = 90;

/// AVI 1.0 offsets are 32-bit: the writer stops short of 4 GiB with an error.
const MAX_BYTES: u64 = 0xFFFF_0000;

/// Where the header fields patched at the end are (byte offsets in the file).
const RIFF_SIZE_AT: u64 = 4;
const AVIH_FRAMES_AT: u64 = 48;
const STRH_LENGTH_AT: u64 = 140;
const MOVI_SIZE_AT: u64 = 216;
/// The `movi` FourCC, which the index's offsets count from.
const MOVI_AT: u64 = 220;

/// An AVI of Motion-JPEG frames being written.
#[derive(Debug)]
pub(crate) struct MjpegWriter {
    path: PathBuf,
    file: File,
    /// Bytes written so far (the file's end).
    end: u64,
    /// Per frame: its chunk's offset from `movi` and its JPEG's length.
    index: Vec<(u32, u32)>,
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> EpisodeError + '_ {
    move |source| EpisodeError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The file's header, up to and including the `movi` FourCC (224 bytes), sizes left 0.
fn header(fps: f64, width: u32, height: u32) -> Vec<u8> {
    // The frame rate as rate / scale, exact for whole and 1/1000 rates.
    let scale = 1000u32;
    let rate = (fps * f64::from(scale))
        .round()
        .clamp(1.0, f64::from(u32::MAX)) as u32;
    let micros = (1e6 / fps).round().clamp(0.0, f64::from(u32::MAX)) as u32;
    let mut h = Vec::with_capacity(224);
    let u32le = |h: &mut Vec<u8>, v: u32| h.extend_from_slice(&v.to_le_bytes());
    h.extend_from_slice(b"RIFF");
    u32le(&mut h, 0);
    h.extend_from_slice(b"AVI LIST");
    u32le(&mut h, 192); // hdrl: "hdrl" + avih (8 + 56) + strl list (8 + 116)
    h.extend_from_slice(b"hdrlavih");
    u32le(&mut h, 56);
    for v in [
        micros, 0, 0, 0x10, /* AVIF_HASINDEX */
        0, 0, 1, 0, width, height, 0, 0, 0, 0,
    ] {
        u32le(&mut h, v);
    }
    h.extend_from_slice(b"LIST");
    u32le(&mut h, 116); // "strl" + strh (8 + 56) + strf (8 + 40)
    h.extend_from_slice(b"strlstrh");
    u32le(&mut h, 56);
    h.extend_from_slice(b"vidsMJPG");
    // flags, priority + language, initial frames, scale, rate, start, length, buffer size,
    // quality (-1: default), sample size
    for v in [0, 0, 0, scale, rate, 0, 0, 0, u32::MAX, 0] {
        u32le(&mut h, v);
    }
    // rcFrame: left, top, right, bottom (16-bit each)
    for v in [0u16, 0, width as u16, height as u16] {
        h.extend_from_slice(&v.to_le_bytes());
    }
    h.extend_from_slice(b"strf");
    u32le(&mut h, 40);
    // BITMAPINFOHEADER: size, width, height, planes (1) + bit count (24), compression,
    // image size, pixels per metre x and y, colours used, important
    for v in [40, width, height, 1 | (24 << 16)] {
        u32le(&mut h, v);
    }
    h.extend_from_slice(b"MJPG");
    for v in [width * height * 3, 0, 0, 0, 0] {
        u32le(&mut h, v);
    }
    h.extend_from_slice(b"LIST");
    u32le(&mut h, 0);
    h.extend_from_slice(b"movi");
    debug_assert_eq!(h.len() as u64, MOVI_AT + 4);
    h
}

impl MjpegWriter {
    /// Creates the file (replacing one there) and writes its header.
    pub(crate) fn create(
        path: &Path,
        fps: f64,
        width: u32,
        height: u32,
    ) -> Result<Self, EpisodeError> {
        // The header's frame rectangle holds 16-bit sides.
        let sides = 1..=65_535;
        if !(fps.is_finite() && fps > 0.0 && sides.contains(&width) && sides.contains(&height)) {
            return Err(EpisodeError::Video {
                path: path.to_owned(),
                detail: format!("a video of {width} × {height} at {fps} fps cannot be written"),
            });
        }
        let mut file = File::create(path).map_err(io_error(path))?;
        let header = header(fps, width, height);
        file.write_all(&header).map_err(io_error(path))?;
        Ok(Self {
            path: path.to_owned(),
            file,
            end: header.len() as u64,
            index: Vec::new(),
        })
    }

    /// Encodes `image` (8-bit grey or BGR) and appends it, handed to the system at once.
    pub(crate) fn write(&mut self, image: &Mat) -> Result<(), EpisodeError> {
        let mut jpeg = Vector::<u8>::new();
        let params = Vector::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, JPEG_QUALITY]);
        opencv::imgcodecs::imencode(".jpg", image, &mut jpeg, &params).map_err(|e| {
            EpisodeError::Video {
                path: self.path.clone(),
                detail: format!("JPEG encoding: {}", e.message),
            }
        })?;
        let length = jpeg.len() as u64;
        let padded = length + (length & 1);
        let next_end = self.end + 8 + padded + 16 * (self.index.len() as u64 + 1) + 8;
        if next_end > MAX_BYTES {
            return Err(EpisodeError::Video {
                path: self.path.clone(),
                detail: format!(
                    "the video reached the 4 GiB that an AVI holds ({} frames); record shorter episodes",
                    self.index.len()
                ),
            });
        }
        let mut chunk = Vec::with_capacity(8 + padded as usize);
        chunk.extend_from_slice(b"00dc");
        chunk.extend_from_slice(&(length as u32).to_le_bytes());
        chunk.extend_from_slice(jpeg.as_slice());
        if length & 1 == 1 {
            chunk.push(0);
        }
        self.file.write_all(&chunk).map_err(io_error(&self.path))?;
        self.index
            .push(((self.end - MOVI_AT) as u32, length as u32));
        self.end += chunk.len() as u64;
        Ok(())
    }

    /// Writes the index and the header's sizes, and syncs the file to the disk.
    pub(crate) fn finish(mut self) -> Result<(), EpisodeError> {
        let path = self.path.clone();
        let mut idx = Vec::with_capacity(8 + 16 * self.index.len());
        idx.extend_from_slice(b"idx1");
        idx.extend_from_slice(&((16 * self.index.len()) as u32).to_le_bytes());
        for (offset, length) in &self.index {
            idx.extend_from_slice(b"00dc");
            idx.extend_from_slice(&0x10u32.to_le_bytes()); // AVIIF_KEYFRAME
            idx.extend_from_slice(&offset.to_le_bytes());
            idx.extend_from_slice(&length.to_le_bytes());
        }
        let movi_size = (self.end - MOVI_AT) as u32;
        self.file.write_all(&idx).map_err(io_error(&path))?;
        let total = self.end + idx.len() as u64;
        let frames = self.index.len() as u32;
        for (at, value) in [
            (RIFF_SIZE_AT, (total - 8) as u32),
            (AVIH_FRAMES_AT, frames),
            (STRH_LENGTH_AT, frames),
            (MOVI_SIZE_AT, movi_size),
        ] {
            self.file
                .seek(SeekFrom::Start(at))
                .and_then(|_| self.file.write_all(&value.to_le_bytes()))
                .map_err(io_error(&path))?;
        }
        self.file.sync_all().map_err(io_error(&path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_video_the_header_cannot_describe_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("bad.avi");
        for (fps, width, height) in [
            (f64::NAN, 640, 480),
            (0.0, 640, 480),
            (30.0, 0, 480),
            (30.0, 640, 70_000),
        ] {
            let Err(error) = MjpegWriter::create(&path, fps, width, height) else {
                panic!("{width} × {height} at {fps} fps was accepted");
            };
            assert!(error.to_string().contains("bad.avi"), "{error}");
        }
        assert!(!path.exists());
    }

    #[test]
    fn the_header_fields_sit_where_finish_patches_them() {
        let h = header(30.0, 640, 480);
        assert_eq!(h.len(), 224);
        let at = |offset: u64, tag: &[u8]| &h[offset as usize..offset as usize + tag.len()] == tag;
        // The patched fields follow these tags.
        assert!(at(0, b"RIFF") && at(8, b"AVI LIST"));
        assert!(at(24, b"avih") && at(AVIH_FRAMES_AT - 16, &33_333u32.to_le_bytes()));
        assert!(at(100, b"strh") && at(108, b"vidsMJPG"));
        assert!(at(STRH_LENGTH_AT - 12, &1000u32.to_le_bytes()));
        assert!(at(STRH_LENGTH_AT - 8, &30_000u32.to_le_bytes()));
        assert!(at(MOVI_SIZE_AT - 4, b"LIST") && at(MOVI_AT, b"movi"));
    }
}
