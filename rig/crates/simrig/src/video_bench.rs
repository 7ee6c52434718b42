//! `rig bench video`: what each recording codec costs, on the simulated rig's own frames.
//!
//! One camera of the simulated ring films a task demo; its frames are rendered once, then written
//! with each [`VideoCodec`] through the recorder the capture uses. Per codec: the file's bytes
//! per frame (and the bit rate at the capture's rate, and per minute for 16 cameras), the CPU
//! time per frame of the writer (user + system, every thread of the process: FFmpeg's encoders
//! run threads of their own), and the time to decode a frame back.

use std::path::Path;
use std::time::{Duration, Instant};

use calibration::render::{RenderSettings, Renderer};
use episode::{VideoCodec, VideoRecorder, for_each_frame};
use opencv::core::Mat;
use sim::objects::ObjectKind;

use crate::pipeline::sim_cameras;
use crate::scene::Demonstration;
use crate::{Error, Result};

/// How the codecs are measured.
#[derive(Debug, Clone)]
pub struct VideoBenchConfig {
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub codecs: Vec<VideoCodec>,
}

/// One codec's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoBenchRow {
    pub codec: VideoCodec,
    pub frames: usize,
    pub bytes_per_frame: f64,
    /// At the configured frame rate, Mbit/s per camera.
    pub mbit_per_s: f64,
    /// Sixteen cameras for a minute, GB.
    pub gb_per_minute_16: f64,
    /// The writer's CPU time per frame (all threads), ms.
    pub cpu_ms_per_frame: f64,
    /// The writer's wall time per frame, ms.
    pub wall_ms_per_frame: f64,
    /// Decoding the whole video back, wall time per frame, ms.
    pub decode_ms_per_frame: f64,
    /// The decoded frames against the rendered ones: the mean PSNR, dB (OpenCV's 361 for identical
    /// frames: lossless).
    pub psnr_db: f64,
}

/// The process's CPU time so far (user + system, all threads).
pub(crate) fn cpu_time() -> Duration {
    let usage = nix::sys::resource::getrusage(nix::sys::resource::UsageWho::RUSAGE_SELF);
    usage.map_or(Duration::ZERO, |u| {
        let tv = |t: nix::sys::time::TimeVal| {
            Duration::from_secs(t.tv_sec().max(0) as u64)
                + Duration::from_micros(t.tv_usec().max(0) as u64)
        };
        tv(u.user_time()) + tv(u.system_time())
    })
}

/// The PSNR of `decoded` against `original` (the renderer's frames are grey; the videos decode
/// to BGR), dB; NaN if they cannot be compared.
fn psnr_of(original: &Mat, decoded: &Mat) -> f64 {
    use opencv::prelude::*;
    let grey = if decoded.channels() == 3 && original.channels() == 1 {
        let mut grey = Mat::default();
        if opencv::imgproc::cvt_color_def(decoded, &mut grey, opencv::imgproc::COLOR_BGR2GRAY)
            .is_err()
        {
            return f64::NAN;
        }
        grey
    } else {
        decoded.clone()
    };
    opencv::core::psnr(original, &grey, 255.0).unwrap_or(f64::NAN)
}

/// Renders the frames: one camera of the ring, a bottle demo, `frames` frames at `fps`.
fn render_frames(config: &VideoBenchConfig) -> Result<Vec<Mat>> {
    let camera = sim_cameras(6, config.width, config.height)
        .into_iter()
        .next()
        .ok_or(Error::NoCameras)?;
    let seconds = config.frames as f64 / config.fps;
    let demo = Demonstration::for_task(ObjectKind::Bottle, 0, seconds.max(1.0));
    let mut renderer = Renderer::new();
    let settings = RenderSettings::default();
    (0..config.frames)
        .map(|k| {
            let surfaces = demo.surfaces(k as f64 / config.fps);
            renderer
                .render(&camera, &surfaces, &settings, k as u64)
                .map_err(|source| Error::Render {
                    camera: camera.name.clone(),
                    index: k as u64,
                    source,
                })
        })
        .collect()
}

/// Writes and reads back the frames with each codec in `dir`.
pub fn run(config: &VideoBenchConfig, dir: &Path) -> Result<Vec<VideoBenchRow>> {
    let frames = render_frames(config)?;
    let n = frames.len().max(1) as f64;
    let mut rows = Vec::new();
    for &codec in &config.codecs {
        let path = dir.join(format!("bench-{codec}.avi"));
        let (cpu0, wall0) = (cpu_time(), Instant::now());
        let mut video =
            VideoRecorder::create_with(&path, config.fps, config.width, config.height, codec)?;
        for frame in &frames {
            video.write(frame)?;
        }
        video.finish()?;
        let (cpu, wall) = (cpu_time() - cpu0, wall0.elapsed());
        let bytes = std::fs::metadata(&path)
            .map_err(|source| Error::BenchVideo {
                path: path.clone(),
                source,
            })?
            .len() as f64;
        let decode0 = Instant::now();
        let mut decoded = 0usize;
        let mut psnr = Vec::with_capacity(frames.len());
        for_each_frame(&path, |image| {
            if let Some(original) = frames.get(decoded) {
                psnr.push(psnr_of(original, image));
            }
            decoded += 1;
            Ok(())
        })?;
        let decode = decode0.elapsed();
        let bytes_per_frame = bytes / n;
        rows.push(VideoBenchRow {
            codec,
            frames: decoded,
            bytes_per_frame,
            mbit_per_s: bytes_per_frame * 8.0 * config.fps / 1e6,
            gb_per_minute_16: bytes_per_frame * config.fps * 60.0 * 16.0 / 1e9,
            cpu_ms_per_frame: cpu.as_secs_f64() * 1e3 / n,
            wall_ms_per_frame: wall.as_secs_f64() * 1e3 / n,
            decode_ms_per_frame: decode.as_secs_f64() * 1e3 / n,
            psnr_db: psnr.iter().sum::<f64>() / psnr.len().max(1) as f64,
        });
        let _ = std::fs::remove_file(&path);
    }
    Ok(rows)
}

/// The figures as a Markdown table.
pub fn markdown(config: &VideoBenchConfig, rows: &[VideoBenchRow]) -> String {
    let mut out = format!(
        "{} frames of {}×{} at {} fps (one simulated camera, a bottle demo)\n\n\
         | codec | frames read back | KB per frame | Mbit/s per camera | GB per minute, 16 cameras | CPU ms per frame | wall ms per frame | decode ms per frame | PSNR, dB |\n\
         |---|---|---|---|---|---|---|---|---|\n",
        config.frames, config.width, config.height, config.fps
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {:.1} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} |\n",
            r.codec,
            r.frames,
            r.bytes_per_frame / 1e3,
            r.mbit_per_s,
            r.gb_per_minute_16,
            r.cpu_ms_per_frame,
            r.wall_ms_per_frame,
            r.decode_ms_per_frame,
            // OpenCV gives 361 dB for identical images.
            if r.psnr_db.is_nan() {
                "–".into()
            } else if r.psnr_db >= 100.0 {
                "lossless".into()
            } else {
                format!("{:.1}", r.psnr_db)
            }
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_codec_is_measured_and_reads_back_whole() {
        let config = VideoBenchConfig {
            frames: 8,
            width: 160,
            height: 120,
            fps: 30.0,
            codecs: VideoCodec::ALL.to_vec(),
        };
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let rows = run(&config, dir.path()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(rows.len(), 3);
        for r in &rows {
            assert_eq!(r.frames, 8, "{r:?}");
            assert!(
                r.bytes_per_frame > 0.0 && r.cpu_ms_per_frame >= 0.0,
                "{r:?}"
            );
        }
        assert!(markdown(&config, &rows).contains("| h264 | 8 |"));
    }
}
