//! The teleop benchmark under capture load (`rig bench teleop`): the teleop loop on the
//! simulated rig alone, then while the capture pipeline records the simulated cameras on the same
//! machine, as a robot teleop demo is recorded on a real rig. Each run gives the arm loop's
//! overruns and period, the glove → servo command and glove → torque frame latencies, the Allegro
//! PD loop's period jitter, and the capture's drops; [`BenchTable`] sets the medians of several
//! runs side by side.

use std::fmt;
use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use capture::pipeline::{CaptureReport, RecordSettings};
use drivers::hand::Hand;
use drivers::pacer::LoopStats;
use teleop::recording::{Recorded, Recording};
use teleop::summary::TeleopSummary;
use teleop::{Controls, TeleopConfig};

use crate::rig::SimRig;
use crate::teleop_capture::TeleopCapturePlan;
use crate::{Error, Result};

/// One run's figures.
#[derive(Debug, Clone)]
pub struct LoopFigures {
    /// Cameras recording beside teleop (0: teleop alone).
    pub cameras: usize,
    /// The teleop arm loop.
    pub arm_loop: LoopStats,
    /// The teleop run's latencies and tracking.
    pub teleop: TeleopSummary,
    /// The Allegro PD loop (driven by the hand's position frames) over the rig's life.
    pub pd_loop: LoopStats,
    /// Camera frames the capture dropped (late, duplicate or missing in their frame-set, or
    /// dropped by a worker or the tracker's queue because it was behind), and frame-sets
    /// recorded.
    pub capture_drops: u64,
    pub frame_sets: u64,
}

/// Teleop on a fresh simulated rig for `duration`, nothing else running (`rig teleop --sim`).
pub fn idle(config: &TeleopConfig, controls: &Controls, duration: Duration) -> Result<LoopFigures> {
    let rig = SimRig::start()?;
    let teleop = rig.teleop(config, duration, controls, None)?;
    Ok(figures(&rig, teleop, None))
}

/// Teleop while the capture records `plan`'s cameras into an episode under `root` (`rig record
/// teleop --sim`); the episode is left there.
pub fn loaded(
    plan: TeleopCapturePlan,
    config: &TeleopConfig,
    controls: &Controls,
    root: &Path,
) -> Result<LoopFigures> {
    let sim = plan.start(config)?;
    let (sender, receiver) = mpsc::channel();
    let (pipeline, _trigger) = sim.pipeline(receiver)?;
    let settings = RecordSettings {
        root: root.to_owned(),
        name: format!("bench-{}", pipeline.cameras.len()),
        min_free_bytes: 100_000_000,
        outcome: None,
        video_codec: Default::default(),
        log_images: None,
    };
    let duration = Duration::from_secs_f64(sim.teleop_s());
    let recording = Recording {
        pipeline,
        settings: &settings,
        estop: &controls.estop,
    };
    let Recorded { capture, teleop } = teleop::recording::beside_capture(
        recording,
        &mut |_| {},
        || {
            let result = sim.rig.teleop(config, duration, controls, Some(&sender));
            drop(sender);
            result
        },
        || sim.engage(),
    )?;
    if let Some(stopped) = &capture.stopped {
        return Err(Error::StoppedEarly {
            episode: settings.name.clone(),
            stopped: stopped.clone(),
        });
    }
    Ok(figures(&sim.rig, teleop, Some(&capture)))
}

/// The figures of a finished run on `rig`.
fn figures(rig: &SimRig, teleop: TeleopSummary, capture: Option<&CaptureReport>) -> LoopFigures {
    let (cameras, capture_drops, frame_sets) = capture.map_or((0, 0, 0), |c| {
        let assembly: u64 = c
            .counts
            .iter()
            .map(|k| k.late + k.duplicate + k.missing)
            .sum();
        let workers: u64 = c.worker_drops.iter().sum();
        (c.counts.len(), assembly + workers + c.result_drops, c.sets)
    });
    LoopFigures {
        cameras,
        arm_loop: teleop.report.loop_stats.clone(),
        pd_loop: rig.hand.status().loop_stats,
        teleop,
        capture_drops,
        frame_sets,
    }
}

/// The medians of several idle and loaded runs, side by side.
#[derive(Debug, Clone)]
pub struct BenchTable {
    pub idle: Vec<LoopFigures>,
    pub loaded: Vec<LoopFigures>,
}

/// The median of `values` (NaN for none).
fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    match values.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => values[n / 2],
        n => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}

/// A row of the table: its label and how to read it off a run.
type Row = (&'static str, fn(&LoopFigures) -> f64);

const ROWS: [Row; 12] = [
    ("arm loop overruns", |f| f.arm_loop.overruns as f64),
    ("arm loop rate, Hz", |f| f.arm_loop.achieved_hz),
    ("arm loop period p99, ms", |f| ms(f.arm_loop.period_p99)),
    ("arm loop period max, ms", |f| ms(f.arm_loop.period_max)),
    ("glove → servo p50, ms", |f| f.teleop.arm_latency.p50_ms),
    ("glove → servo p99, ms", |f| f.teleop.arm_latency.p99_ms),
    ("glove → servo max, ms", |f| f.teleop.arm_latency.max_ms),
    ("glove → torque p99, ms", |f| f.teleop.hand_latency.p99_ms),
    ("PD loop jitter p99, ms", |f| ms(f.pd_loop.jitter_p99)),
    ("PD loop jitter max, ms", |f| ms(f.pd_loop.jitter_max)),
    ("capture drops", |f| f.capture_drops as f64),
    ("frame-sets recorded", |f| f.frame_sets as f64),
];

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

impl BenchTable {
    /// The median of a row over the runs.
    pub fn median(runs: &[LoopFigures], row: fn(&LoopFigures) -> f64) -> f64 {
        median(runs.iter().map(row).collect())
    }

    /// The loaded runs' median glove → servo p99, overruns and PD jitter p99, ms, against the
    /// targets of a 2-core machine (p99 < 5 ms, 0 overruns, jitter p99 < 0.5 ms).
    pub fn meets_targets(&self) -> bool {
        let servo = Self::median(&self.loaded, |f| f.teleop.arm_latency.p99_ms);
        let overruns = Self::median(&self.loaded, |f| f.arm_loop.overruns as f64);
        let jitter = Self::median(&self.loaded, |f| ms(f.pd_loop.jitter_p99));
        servo < 5.0 && overruns == 0.0 && jitter < 0.5
    }
}

impl fmt::Display for BenchTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let cameras = self.loaded.first().map_or(0, |r| r.cameras);
        writeln!(
            f,
            "{:<28} {:>12} {:>16}",
            format!("median of {} + {} runs", self.idle.len(), self.loaded.len()),
            "idle",
            format!("{cameras} cameras")
        )?;
        for (label, row) in ROWS {
            let (idle, loaded) = (
                Self::median(&self.idle, row),
                Self::median(&self.loaded, row),
            );
            writeln!(f, "{label:<28} {idle:>12.2} {loaded:>16.2}")?;
        }
        if let Some(run) = self.loaded.last().or(self.idle.last()) {
            writeln!(f, "scheduling: {}", run.teleop.scheduling)?;
        }
        write!(
            f,
            "targets (loaded: glove → servo p99 < 5 ms, 0 overruns, PD jitter p99 < 0.5 ms): {}",
            if self.meets_targets() {
                "met"
            } else {
                "NOT met"
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_of_odd_and_even_counts() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(Vec::new()).is_nan());
    }
}
