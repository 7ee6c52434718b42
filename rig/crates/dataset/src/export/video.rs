//! The LeRobot dataset's videos: one MP4 per selected camera, the episodes one after the other,
//! frame k of an episode the video frame its frame-set k refers to.

use std::io::Write;
use std::path::Path;

use opencv::core::{Mat, Scalar, Size};
use opencv::prelude::*;
use opencv::videoio::{CAP_FFMPEG, VideoCapture, VideoWriter};

use super::frames::EpisodeFrames;
use crate::{Error, Result};

/// What [`write_videos`] wrote.
pub(super) struct Videos {
    /// The codec of the last video written ("h264" when no camera was selected).
    pub codec: &'static str,
    /// Per episode, per selected camera: where the episode is in the camera's video, s.
    pub spans: Vec<Vec<(f64, f64)>>,
}

/// Writes `out/videos/observation.images.<camera>/chunk-000/file-000.mp4` for each camera of
/// `selected` (`camera_index[e][s]` is camera `s`'s index in episode `e`), all `frames` at the
/// first episode's rate and size, logging one line per video.
pub(super) fn write_videos(
    frames: &[EpisodeFrames],
    selected: &[String],
    camera_index: &[Vec<usize>],
    out: &Path,
    log: &mut dyn Write,
) -> Result<Videos> {
    let mut codec = "h264";
    let mut spans: Vec<Vec<(f64, f64)>> = vec![Vec::new(); frames.len()];
    let Some(first) = frames.first() else {
        return Ok(Videos { codec, spans });
    };
    let fps = first.fps;
    for (s, name) in selected.iter().enumerate() {
        let key = format!("observation.images.{name}");
        let path = out.join(format!("videos/{key}/chunk-000/file-000.mp4"));
        let (mut writer, used) = open_mp4(&path, fps, first.width, first.height)?;
        codec = used;
        let mut at = 0u64;
        for (e, f) in frames.iter().enumerate() {
            let n = append_camera(&mut writer, f, camera_index[e][s])?;
            spans[e].push((at as f64 / fps, (at + n) as f64 / fps));
            at += n;
        }
        writer.release()?;
        writeln!(log, "  video {key}: {at} frames ({codec})").map_err(Error::Log)?;
    }
    Ok(Videos { codec, spans })
}

/// The video's codec: H.264 where FFmpeg has an encoder for it, else MPEG-4 part 2.
fn open_mp4(path: &Path, fps: f64, width: u32, height: u32) -> Result<(VideoWriter, &'static str)> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|source| Error::Create {
            path: parent.to_owned(),
            source,
        })?;
    }
    let size = Size::new(width as i32, height as i32);
    for (code, name) in [
        (['a', 'v', 'c', '1'], "h264"),
        (['m', 'p', '4', 'v'], "mpeg4"),
    ] {
        let fourcc = VideoWriter::fourcc(code[0], code[1], code[2], code[3])?;
        if let Ok(writer) = VideoWriter::new_with_backend(
            path.to_string_lossy().as_ref(),
            CAP_FFMPEG,
            fourcc,
            fps,
            size,
            true,
        ) && writer.is_opened().unwrap_or(false)
        {
            return Ok((writer, name));
        }
    }
    Err(Error::NoEncoder {
        path: path.to_owned(),
    })
}

/// Appends one episode's frames of one camera to `writer`: frame k is the video frame the
/// frame-set k refers to; a camera missing from a set repeats its previous frame (black at the
/// start). Returns the frames written.
fn append_camera(writer: &mut VideoWriter, frames: &EpisodeFrames, camera: usize) -> Result<u64> {
    let name = &frames.cameras[camera];
    let path = episode::video_path(&frames.dir, name);
    let mut capture = VideoCapture::from_file(path.to_string_lossy().as_ref(), CAP_FFMPEG)?;
    if !capture.is_opened()? {
        return Err(Error::VideoOpen { path });
    }
    let mut next = 0u64;
    let mut current = Mat::new_rows_cols_with_default(
        frames.height as i32,
        frames.width as i32,
        opencv::core::CV_8UC3,
        Scalar::all(0.0),
    )?;
    let mut written = 0;
    for wanted in &frames.video_frames[camera] {
        if let Some(wanted) = *wanted {
            while next <= wanted {
                let mut m = Mat::default();
                if !capture.read(&mut m)? || m.empty() {
                    return Err(Error::VideoEnds {
                        path,
                        frames: next,
                        wanted,
                    });
                }
                next += 1;
                if next > wanted {
                    current = m;
                }
            }
        }
        writer.write(&current)?;
        written += 1;
    }
    Ok(written)
}
