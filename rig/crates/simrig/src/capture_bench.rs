//! `rig bench capture`: what the capture costs per camera frame, all in, and how many frame-sets
//! per second it sustains, replaying recorded camera videos (no rendering in the loop).
//!
//! The simulated rig's cameras film a bottle demo once, into an episode's Motion-JPEG videos (a
//! camera's compressed stream). Then each detection mode replays those videos through the whole
//! capture, as fast as the machine allows (every pulse processed, nothing dropped): one worker
//! per camera decodes its video's frame, records it into a new episode's video, detects the
//! markers (the whole frame, or around the tracked markers with the whole frame at intervals),
//! and the main thread tracks the objects, aligns the glove and writes the log. Per run: the
//! process's CPU time (user + system, every thread) per camera frame, the wall time, the
//! frame-sets per second, the workers' stages per frame and the task object's tracking error
//! against the truth; [`CaptureBenchRow`] holds the medians over the runs.

use std::path::Path;
use std::time::{Duration, Instant};

use calibration::roi::RoiOptions;
use capture::pipeline::{CaptureReport, Clock, Control, RecordSettings};
use drivers::capture::{Device, DeviceSettings, VideoCaptureSource};

use crate::pipeline::{SimCaptureConfig, sim_pipeline};
use crate::video_bench::cpu_time;
use crate::{Error, Result};

/// How the capture is measured.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureBenchConfig {
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Frame-sets replayed per run.
    pub frame_sets: u64,
    /// Runs per detection mode (the medians are given).
    pub runs: usize,
    /// The detection modes: the whole frame searched every `full_every` frames.
    pub full_every: Vec<u32>,
}

impl Default for CaptureBenchConfig {
    /// The simulated rig's cameras (16 of 640 × 480 at 30 Hz), five seconds of them, three runs.
    fn default() -> Self {
        let rig = SimCaptureConfig::default();
        Self {
            cameras: rig.cameras,
            width: rig.width,
            height: rig.height,
            fps: rig.fps,
            frame_sets: 150,
            runs: 3,
            full_every: vec![1, RoiOptions::default().full_every],
        }
    }
}

/// One run's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureRun {
    /// The process's CPU time per camera frame, every thread: ms.
    pub cpu_ms_per_frame: f64,
    pub frame_sets_per_s: f64,
    /// The workers' stages per camera frame (thread CPU), ms: decoding the video...
    pub decode_ms: f64,
    /// ... recording the frame into the new episode's video...
    pub encode_ms: f64,
    /// ... and detecting the markers.
    pub detect_ms: f64,
    /// The main thread per camera frame (its time per frame-set over the cameras): tracking,
    /// the glove and the log, ms.
    pub main_ms: f64,
    /// The share of the pixels detection searched.
    pub searched: f64,
    /// The task object's median position and orientation errors against the truth, mm and °.
    pub position_mm: f64,
    pub angle_deg: f64,
    /// Frame-sets the task object was tracked in, of all.
    pub tracked: u64,
    pub frame_sets: u64,
}

/// A detection mode's medians over its runs.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureBenchRow {
    pub full_every: u32,
    pub runs: Vec<CaptureRun>,
    pub median: CaptureRun,
}

/// The median of `v` (NaN when empty).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// The field-by-field median of `runs`.
fn median_run(runs: &[CaptureRun]) -> CaptureRun {
    let m = |f: fn(&CaptureRun) -> f64| median(runs.iter().map(f).collect());
    CaptureRun {
        cpu_ms_per_frame: m(|r| r.cpu_ms_per_frame),
        frame_sets_per_s: m(|r| r.frame_sets_per_s),
        decode_ms: m(|r| r.decode_ms),
        encode_ms: m(|r| r.encode_ms),
        detect_ms: m(|r| r.detect_ms),
        main_ms: m(|r| r.main_ms),
        searched: m(|r| r.searched),
        position_mm: m(|r| r.position_mm),
        angle_deg: m(|r| r.angle_deg),
        tracked: m(|r| r.tracked as f64) as u64,
        frame_sets: m(|r| r.frame_sets as f64) as u64,
    }
}

/// The simulated capture the videos are filmed with (and whose truth the replays are held to).
fn sim_config(config: &CaptureBenchConfig) -> SimCaptureConfig {
    SimCaptureConfig {
        cameras: config.cameras,
        width: config.width,
        height: config.height,
        fps: config.fps,
        seconds: config.frame_sets as f64 / config.fps,
        task: Some((sim::objects::ObjectKind::Bottle, 0)),
        ..SimCaptureConfig::default()
    }
}

fn record_settings(root: &Path, name: &str) -> RecordSettings {
    RecordSettings {
        root: root.to_owned(),
        name: name.to_owned(),
        min_free_bytes: 0,
        outcome: None,
        video_codec: episode::VideoCodec::Mjpeg,
        log_images: None,
    }
}

/// Films the cameras' videos into `dir/source` (rendered once, for every run).
fn film(config: &CaptureBenchConfig, dir: &Path) -> Result<std::path::PathBuf> {
    let (pipeline, _trigger) = sim_pipeline(&sim_config(config))?;
    let report =
        capture::pipeline::run(pipeline, Some(&record_settings(dir, "source")), &mut |_| {
            Control::Continue
        })?;
    stopped_early(&report)?;
    Ok(dir.join("source"))
}

fn stopped_early(report: &CaptureReport) -> Result<()> {
    match &report.stopped {
        Some(why) => Err(Error::StoppedEarly {
            episode: report
                .episode
                .as_ref()
                .map_or_else(|| "the benchmark's capture".into(), |m| m.name.clone()),
            stopped: why.clone(),
        }),
        None => Ok(()),
    }
}

/// One replay of the videos in `source` with the whole frame searched every `full_every`
/// frames, recorded into `dir/<name>`.
fn replay(
    config: &CaptureBenchConfig,
    source: &Path,
    full_every: u32,
    dir: &Path,
    name: &str,
) -> Result<CaptureRun> {
    let (mut pipeline, _trigger) = sim_pipeline(&sim_config(config))?;
    for input in &mut pipeline.cameras {
        let video = episode::video_path(source, &input.camera.name);
        let device = Device::Url(video.to_string_lossy().into_owned());
        input.source = Box::new(
            VideoCaptureSource::open(&input.camera.name, &device, &DeviceSettings::default())
                .map_err(capture::Error::from)?,
        );
    }
    pipeline.clock = Clock::Stepped {
        pulses: config.frame_sets,
    };
    pipeline.detection = RoiOptions {
        full_every,
        ..RoiOptions::default()
    };
    let (cpu0, wall0) = (cpu_time(), Instant::now());
    let report = capture::pipeline::run(pipeline, Some(&record_settings(dir, name)), &mut |_| {
        Control::Continue
    })?;
    let (cpu, wall) = (cpu_time() - cpu0, wall0.elapsed());
    stopped_early(&report)?;
    let st = &report.stages;
    let frames = st.frames.max(1) as f64;
    let per_frame = |d: Duration| d.as_secs_f64() * 1e3 / frames;
    let object = report.task_object();
    Ok(CaptureRun {
        cpu_ms_per_frame: cpu.as_secs_f64() * 1e3 / frames,
        frame_sets_per_s: report.sets as f64 / wall.as_secs_f64().max(1e-9),
        decode_ms: per_frame(st.render),
        encode_ms: per_frame(st.video),
        detect_ms: per_frame(st.detect),
        main_ms: per_frame(st.track + st.glove + st.log),
        searched: st.search.searched_share(),
        position_mm: median(object.position_errors.clone()) * 1e3,
        angle_deg: median(object.angle_errors.clone()).to_degrees(),
        tracked: object.tracked,
        frame_sets: report.sets,
    })
}

/// Films the videos into `dir`, then replays them `runs` times per detection mode, the modes
/// taking turns so that a slow spell of the machine is shared between them; `progress` hears
/// each run as it ends.
pub fn run(
    config: &CaptureBenchConfig,
    dir: &Path,
    progress: &mut dyn FnMut(u32, usize, &CaptureRun),
) -> Result<Vec<CaptureBenchRow>> {
    let source = film(config, dir)?;
    let mut rows: Vec<CaptureBenchRow> = config
        .full_every
        .iter()
        .map(|&full_every| CaptureBenchRow {
            full_every,
            runs: Vec::new(),
            median: median_run(&[]),
        })
        .collect();
    for k in 0..config.runs {
        for row in &mut rows {
            let name = format!("replay-{}-{k}", row.full_every);
            let run = replay(config, &source, row.full_every, dir, &name)?;
            // Each replay's episode goes once measured: only the source stays.
            let _ = std::fs::remove_dir_all(dir.join(&name));
            progress(row.full_every, k, &run);
            row.runs.push(run);
        }
    }
    for row in &mut rows {
        row.median = median_run(&row.runs);
    }
    Ok(rows)
}

/// The medians as a Markdown table.
pub fn markdown(config: &CaptureBenchConfig, rows: &[CaptureBenchRow]) -> String {
    let mut out = format!(
        "{} cameras of {}×{}, {} frame-sets replayed from Motion-JPEG videos of a bottle demo, \
         recorded again (Motion-JPEG) with the log; medians of {} runs\n\n\
         | detection | CPU ms per camera frame, all in | frame-sets/s | decode ms | encode ms | detect ms | track + glove + log ms | pixels searched | task object tracked | median error |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        config.cameras, config.width, config.height, config.frame_sets, config.runs
    );
    for row in rows {
        let m = &row.median;
        out.push_str(&format!(
            "| {} | {:.2} | {:.1} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} % | {} of {} | {:.2} mm, {:.3}° |\n",
            if row.full_every == 1 {
                "whole frame, every frame".to_owned()
            } else {
                format!("around the markers, whole frame every {}", row.full_every)
            },
            m.cpu_ms_per_frame,
            m.frame_sets_per_s,
            m.decode_ms,
            m.encode_ms,
            m.detect_ms,
            m.main_ms,
            100.0 * m.searched,
            m.tracked,
            m.frame_sets,
            m.position_mm,
            m.angle_deg,
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_modes_replay_every_frame_set_and_track_alike() {
        let config = CaptureBenchConfig {
            cameras: 4,
            width: 320,
            height: 240,
            frame_sets: 12,
            runs: 1,
            ..CaptureBenchConfig::default()
        };
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let rows = run(&config, dir.path(), &mut |_, _, _| {}).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(rows.len(), 2);
        for row in &rows {
            assert_eq!(row.median.frame_sets, 12, "{row:?}");
            assert!(row.median.cpu_ms_per_frame > 0.0, "{row:?}");
        }
        // The whole frame every frame searches every pixel; the regions fewer.
        assert_eq!(rows[0].median.searched, 1.0);
        assert!(rows[1].median.searched < 1.0, "{:?}", rows[1]);
        assert_eq!(rows[0].median.tracked, rows[1].median.tracked);
        let table = markdown(&config, &rows);
        assert!(table.contains("whole frame every 10"), "{table}");
    }
}
