//! What a capture measured and tells: [`CaptureReport`] (with [`ObjectReport`] and the CPU time
//! per stage, [`StageTimes`]), the [`Progress`] its watcher hears after each frame-set and the
//! [`Control`] the watcher answers, and [`print()`], the report as `rig capture` prints it.

use std::time::Duration;

use calibration::roi::RoiCounts;
use calibration::tracking::ObjectModel;
use drivers::capture::sync::CameraCounts;
use episode::EpisodeMeta;

/// One object's tracking over the capture.
#[derive(Debug, Clone, Default)]
pub struct ObjectReport {
    pub name: String,
    pub tracked: u64,
    pub lost: u64,
    /// Position error of tracked sets vs the truth, m.
    pub position_errors: Vec<f64>,
    /// Orientation error, rad.
    pub angle_errors: Vec<f64>,
}

/// What a capture measured.
#[derive(Debug, Clone)]
pub struct CaptureReport {
    pub pulses: u64,
    /// Per camera: delivered / late / duplicate / missing from the assembler...
    pub counts: Vec<CameraCounts>,
    /// ... and pulses its worker dropped because it was behind...
    pub worker_drops: Vec<u64>,
    /// ... and detections the tracker's queue dropped because the tracker was behind (all cameras).
    pub result_drops: u64,
    pub sets: u64,
    pub partial_sets: u64,
    /// Per object, the demonstration's object first.
    pub objects: Vec<ObjectReport>,
    /// Frame-sets with a glove hand (interpolated or held), and the oldest sample held, s.
    pub hands: u64,
    pub max_hand_age: f64,
    /// Glove samples received (decoded).
    pub glove_samples: u64,
    pub wall: Duration,
    /// Longest any queue got.
    pub max_queue: usize,
    /// Where the time went.
    pub stages: StageTimes,
    /// The recorded episode.
    pub episode: Option<EpisodeMeta>,
    /// Why the capture stopped before its end (disk full, a device lost), if it did.
    pub stopped: Option<String>,
}

impl CaptureReport {
    /// The demonstration's object.
    pub fn task_object(&self) -> &ObjectReport {
        &self.objects[0]
    }
}

impl CaptureReport {
    /// An empty report for a capture tracking `objects`.
    pub(super) fn new(objects: &[ObjectModel]) -> Self {
        Self {
            pulses: 0,
            counts: Vec::new(),
            worker_drops: Vec::new(),
            result_drops: 0,
            sets: 0,
            partial_sets: 0,
            objects: objects
                .iter()
                .map(|o| ObjectReport {
                    name: o.name.clone(),
                    ..ObjectReport::default()
                })
                .collect(),
            hands: 0,
            max_hand_age: 0.0,
            glove_samples: 0,
            wall: Duration::ZERO,
            max_queue: 0,
            stages: StageTimes::default(),
            episode: None,
            stopped: None,
        }
    }
}

/// The calling thread's CPU time (what a stage costs, whatever else shares the cores).
pub(super) fn thread_cpu() -> Duration {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID)
        .map(Duration::from)
        .unwrap_or_default()
}

/// CPU time spent in each stage, summed over the threads that run it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Camera workers: rendering the synthetic image (on a real rig: reading the camera).
    pub render: Duration,
    /// Camera workers: writing the frame into the episode's video.
    pub video: Duration,
    /// Camera workers: marker detection.
    pub detect: Duration,
    pub frames: u64,
    /// Main thread: the multi-view tracker for every object.
    pub track: Duration,
    /// Main thread: glove decoding and alignment.
    pub glove: Duration,
    /// Main thread: the episode log.
    pub log: Duration,
    pub sets: u64,
    /// Camera workers: what marker detection searched.
    pub search: RoiCounts,
}

impl StageTimes {
    /// Adds one camera frame's render, video and detection times.
    pub(super) fn add_frame(&mut self, render: Duration, video: Duration, detect: Duration) {
        self.render += render;
        self.video += video;
        self.detect += detect;
        self.frames += 1;
    }

    /// The camera workers' stages (`workers`) beside the main thread's own (`self`).
    pub(super) fn with_workers(self, workers: StageTimes) -> Self {
        StageTimes {
            track: self.track,
            glove: self.glove,
            log: self.log,
            sets: self.sets,
            ..workers
        }
    }
}

/// What a capture tells its watcher after each frame-set.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub sets: u64,
    pub pulses: u64,
    /// Simulated seconds of the last set.
    pub t: f64,
    pub dropped: u64,
    pub partial: u64,
    pub task_object_tracked: bool,
    pub hand_age: Option<f64>,
    pub glove_samples: u64,
}

/// What the watcher wants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    Continue,
    /// Stop now, finishing the episode.
    Stop,
}

/// The `f`-quantile of the sorted `v` (NaN when it is empty).
fn quantile(v: &[f64], f: f64) -> f64 {
    v.get(((v.len() as f64 - 1.0) * f).round() as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

/// Prints a report as `rig capture` does.
pub fn print(
    title: &str,
    report: &CaptureReport,
    out: &mut dyn std::io::Write,
) -> std::io::Result<()> {
    let cameras = report.counts.len() as u64;
    writeln!(
        out,
        "capture: {title} ({} pulses): {:.1} s wall, {:.1} frame-sets/s",
        report.pulses,
        report.wall.as_secs_f64(),
        report.sets as f64 / report.wall.as_secs_f64().max(1e-9)
    )?;
    let delivered: u64 = report.counts.iter().map(|c| c.delivered).sum();
    // Every pulse of every camera was delivered in a set, came late, or was dropped by its worker.
    let accounted: u64 = report
        .counts
        .iter()
        .zip(&report.worker_drops)
        .map(|(c, d)| c.delivered + c.late + d)
        .sum();
    writeln!(
        out,
        "  frame-sets {} ({} partial); frames delivered {delivered}, dropped by late cameras {}, by a late tracker {}, late {}; every camera accounted for: {}",
        report.sets,
        report.partial_sets,
        report.worker_drops.iter().sum::<u64>(),
        report.result_drops,
        report.counts.iter().map(|c| c.late).sum::<u64>(),
        accounted + report.result_drops == report.pulses * cameras
    )?;
    for o in &report.objects {
        let mut p = o.position_errors.clone();
        p.sort_by(f64::total_cmp);
        let mut a = o.angle_errors.clone();
        a.sort_by(f64::total_cmp);
        if p.is_empty() {
            writeln!(
                out,
                "  {:<6} tracked {} / lost {}",
                o.name, o.tracked, o.lost
            )?;
            continue;
        }
        writeln!(
            out,
            "  {:<6} tracked {} / lost {}; position error median {:.3} mm (p95 {:.3}), orientation median {:.3}° (p95 {:.3})",
            o.name,
            o.tracked,
            o.lost,
            quantile(&p, 0.5) * 1e3,
            quantile(&p, 0.95) * 1e3,
            quantile(&a, 0.5).to_degrees(),
            quantile(&a, 0.95).to_degrees(),
        )?;
    }
    writeln!(
        out,
        "  glove: {} samples, a hand for {} of {} frame-sets (oldest sample held {:.1} ms); longest queue {}",
        report.glove_samples,
        report.hands,
        report.sets,
        report.max_hand_age * 1e3,
        report.max_queue
    )?;
    let st = &report.stages;
    let per = |d: Duration, n: u64| d.as_secs_f64() * 1e3 / n.max(1) as f64;
    let main = (st.track + st.glove + st.log).as_secs_f64();
    let total = (st.render + st.video + st.detect).as_secs_f64().max(1e-9) + main;
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    // Detection and tracking alone (what a real rig runs): frame-sets per second of all cores.
    let per_set = (st.detect.as_secs_f64() / st.frames.max(1) as f64) * cameras as f64
        + st.track.as_secs_f64() / st.sets.max(1) as f64;
    writeln!(
        out,
        "  where the time goes (CPU per camera frame): render {:.2} ms, video {:.2} ms, detect {:.2} ms; per frame-set: track {:.2} ms, glove {:.2} ms, log {:.2} ms\n  CPU shares: rendering {:.0} %, detection {:.0} %, video {:.0} %, tracking + glove + log {:.0} %; detection + tracking alone would sustain {:.1} frame-sets/s on {cores} cores\n  detection searched {:.1} % of the pixels ({} of {} frames whole, the rest around the tracked markers)",
        per(st.render, st.frames),
        per(st.video, st.frames),
        per(st.detect, st.frames),
        per(st.track, st.sets),
        per(st.glove, st.sets),
        per(st.log, st.sets),
        100.0 * st.render.as_secs_f64() / total,
        100.0 * st.detect.as_secs_f64() / total,
        100.0 * st.video.as_secs_f64() / total,
        100.0 * main / total,
        cores as f64 / per_set.max(1e-9),
        100.0 * st.search.searched_share(),
        st.search.full_frames,
        st.search.frames,
    )?;
    if let Some(meta) = &report.episode {
        writeln!(
            out,
            "  recorded {:?}: {} frame-sets, {:.2} s, {:?}",
            meta.name, meta.frame_sets, meta.duration_s, meta.status
        )?;
    }
    if let Some(stopped) = &report.stopped {
        writeln!(out, "  stopped early: {stopped}")?;
    }
    Ok(())
}
