//! The LeRobot dataset's videos: one MP4 per selected camera, the episodes one after the other,
//! frame k of an episode the video frame its frame-set k refers to, encoded by `ffmpeg`
//! ([`super::encode`]); and the cameras' image statistics, from the frames LeRobot would sample.

use std::path::Path;

use opencv::core::{Mat, Scalar};
use opencv::prelude::*;
use opencv::videoio::{CAP_FFMPEG, VideoCapture};

use super::encode::{FfmpegEncoder, LerobotProgress, VideoEncoding};
use super::frames::EpisodeFrames;
use super::stats::{FeatureStats, ImageSamples, downsample_stride, sample_indices};
use crate::{Error, Result};

/// What [`write_videos`] wrote.
pub(super) struct Videos {
    /// Per episode, per selected camera: where the episode is in the camera's video, s.
    pub spans: Vec<Vec<(f64, f64)>>,
    /// Per selected camera: its image statistics over the episodes.
    pub stats: Vec<FeatureStats>,
}

/// Writes `out/videos/observation.images.<camera>/chunk-000/file-000.mp4` for each camera of
/// `selected` (`camera_index[e][s]` is camera `s`'s index in episode `e`), all `frames` at the
/// first episode's rate and size, reporting each frame to `progress`.
pub(super) fn write_videos(
    frames: &[EpisodeFrames],
    selected: &[String],
    camera_index: &[Vec<usize>],
    out: &Path,
    encoding: &VideoEncoding,
    progress: &mut dyn FnMut(LerobotProgress<'_>),
) -> Result<Videos> {
    let mut spans: Vec<Vec<(f64, f64)>> = vec![Vec::new(); frames.len()];
    let mut stats = Vec::new();
    let Some(first) = frames.first() else {
        return Ok(Videos { spans, stats });
    };
    let fps = first.fps;
    for (s, name) in selected.iter().enumerate() {
        let key = format!("observation.images.{name}");
        let path = out.join(format!("videos/{key}/chunk-000/file-000.mp4"));
        let mut encoder = FfmpegEncoder::start(encoding, &path, fps, first.width, first.height)?;
        let mut at = 0u64;
        let mut episode_stats = Vec::new();
        for (e, f) in frames.iter().enumerate() {
            let (n, samples) = append_camera(&mut encoder, f, camera_index[e][s], progress)?;
            spans[e].push((at as f64 / fps, (at + n) as f64 / fps));
            at += n;
            episode_stats.push(samples.stats());
        }
        encoder.finish()?;
        stats.push(FeatureStats::aggregate(&episode_stats));
        let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        progress(LerobotProgress::VideoDone {
            key: &key,
            frames: at,
            bytes,
        });
    }
    Ok(Videos { spans, stats })
}

/// A frame's pixels as one contiguous BGR buffer.
fn bgr_bytes(frame: &Mat) -> Result<Vec<u8>> {
    if frame.is_continuous() {
        Ok(frame.data_bytes()?.to_vec())
    } else {
        Ok(frame.try_clone()?.data_bytes()?.to_vec())
    }
}

/// Appends one episode's frames of one camera to `encoder`: frame k is the video frame the
/// frame-set k refers to; a camera missing from a set repeats its previous frame (black at the
/// start). Returns the frames written and the image samples of the frames LeRobot would sample.
fn append_camera(
    encoder: &mut FfmpegEncoder,
    frames: &EpisodeFrames,
    camera: usize,
    progress: &mut dyn FnMut(LerobotProgress<'_>),
) -> Result<(u64, ImageSamples)> {
    let name = &frames.cameras[camera];
    let path = episode::video_path(&frames.dir, name);
    let mut capture = VideoCapture::from_file(path.to_string_lossy().as_ref(), CAP_FFMPEG)?;
    if !capture.is_opened()? {
        return Err(Error::VideoOpen { path });
    }
    let (width, height) = (frames.width as usize, frames.height as usize);
    let black = Mat::new_rows_cols_with_default(
        frames.height as i32,
        frames.width as i32,
        opencv::core::CV_8UC3,
        Scalar::all(0.0),
    )?;
    let mut current = bgr_bytes(&black)?;
    let sampled = sample_indices(frames.video_frames[camera].len());
    let stride = downsample_stride(frames.width, frames.height);
    let mut samples = ImageSamples::default();
    let mut next = 0u64;
    let mut written = 0u64;
    for (k, wanted) in frames.video_frames[camera].iter().enumerate() {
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
                    current = bgr_bytes(&m)?;
                }
            }
        }
        encoder.write(&current)?;
        // `sampled` may name a frame twice (short episodes); LeRobot samples it twice too.
        for _ in sampled.iter().filter(|&&i| i == k) {
            samples.add_bgr(&current, width, height, stride);
        }
        written += 1;
        progress(LerobotProgress::Frame);
    }
    Ok((written, samples))
}
