//! A capture's report for scripts (`rig capture --json`, `rig record … --json`): typed, so a
//! field cannot go missing from one command and not the other; and the one-line progress a
//! recording prints.

use std::fmt;
use std::path::PathBuf;

use episode::EpisodeMeta;
use serde::Serialize;

use super::report::{CaptureReport, Progress};
use super::settings::RecordSettings;

/// A capture's counts, as both commands give them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaptureCounts {
    pub frame_sets: u64,
    pub pulses: u64,
    pub partial_sets: u64,
    pub frames_dropped: u64,
    pub detections_dropped: u64,
    pub glove_samples: u64,
    pub sets_with_hand: u64,
    pub wall_s: f64,
    /// Why the capture stopped before its end, if it did.
    pub stopped_early: Option<String>,
    pub stopped_by_signal: bool,
}

impl CaptureCounts {
    /// The counts of `report`; `signalled`: a signal ended it.
    pub fn of(report: &CaptureReport, signalled: bool) -> Self {
        Self {
            frame_sets: report.sets,
            pulses: report.pulses,
            partial_sets: report.partial_sets,
            frames_dropped: report.worker_drops.iter().sum(),
            detections_dropped: report.result_drops,
            glove_samples: report.glove_samples,
            sets_with_hand: report.hands,
            wall_s: report.wall.as_secs_f64(),
            stopped_early: report.stopped.clone(),
            stopped_by_signal: signalled,
        }
    }
}

/// One object's tracking over a capture.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectSummary {
    pub name: String,
    pub tracked: u64,
    pub lost: u64,
    /// Against the simulated rig's truth (`None` on a real rig, which has none).
    pub median_position_error_m: Option<f64>,
    pub median_angle_error_rad: Option<f64>,
}

/// What `rig capture` measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaptureSummary {
    /// The capture's title (its cameras, trigger and glove).
    pub capture: String,
    #[serde(flatten)]
    pub counts: CaptureCounts,
    pub objects: Vec<ObjectSummary>,
}

/// The median of `values` (the upper one of an even count), `None` when there are none.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted.get(sorted.len() / 2).copied()
}

impl CaptureSummary {
    pub fn of(title: &str, report: &CaptureReport, signalled: bool) -> Self {
        Self {
            capture: title.to_owned(),
            counts: CaptureCounts::of(report, signalled),
            objects: report
                .objects
                .iter()
                .map(|o| ObjectSummary {
                    name: o.name.clone(),
                    tracked: o.tracked,
                    lost: o.lost,
                    median_position_error_m: median(&o.position_errors),
                    median_angle_error_rad: median(&o.angle_errors),
                })
                .collect(),
        }
    }
}

/// What a recording wrote: the episode, its counts and its metadata.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingSummary {
    /// The episode's directory and name.
    pub episode: PathBuf,
    pub name: String,
    #[serde(flatten)]
    pub counts: CaptureCounts,
    pub meta: Option<EpisodeMeta>,
}

impl RecordingSummary {
    pub fn of(report: &CaptureReport, settings: &RecordSettings, signalled: bool) -> Self {
        Self {
            episode: settings.root.join(&settings.name),
            name: settings.name.clone(),
            counts: CaptureCounts::of(report, signalled),
            meta: report.episode.clone(),
        }
    }
}

impl fmt::Display for Progress {
    /// `frame-set 30 / 31  t 1.00 s  dropped 0  partial 0  object tracked  hand 3.2 ms old`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "frame-set {} / {}  t {:.2} s  dropped {}  partial {}  object {}  hand {}",
            self.sets,
            self.pulses,
            self.t,
            self.dropped,
            self.partial,
            if self.task_object_tracked {
                "tracked"
            } else {
                "lost"
            },
            self.hand_age
                .map(|a| format!("{:.1} ms old", a * 1e3))
                .unwrap_or_else(|| "none".into())
        )
    }
}
