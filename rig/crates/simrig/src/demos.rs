//! Scripted demonstrations of the paper's tasks recorded on the simulated rig (`rig simulate
//! demos`): robot teleop demos by the robot demonstrator, one per seed, and a mocap demo filmed
//! by the simulated capture.

use std::path::PathBuf;
use std::time::Instant;

use capture::Control;
/// How a demo's episode is written (the capture's settings, which [`record_mocap`] takes).
pub use capture::RecordSettings;
use sim::objects::ObjectKind;

use crate::Error;
use crate::pipeline::SimCaptureConfig;
use crate::robot_demo::RobotDemo;
use crate::scene::Demonstration;

/// The median of `values` (the upper one of an even count), NaN when there are none.
pub fn median(values: &[f64]) -> f64 {
    capture::pipeline::summary::median(values).unwrap_or(f64::NAN)
}

/// The episode name of the demo of `kind` by `demonstrator` ("teleop", "mocap") for `seed`.
pub fn demo_name(kind: ObjectKind, demonstrator: &str, seed: u64) -> String {
    format!("{}-{demonstrator}-{seed:04}", kind.name())
}

/// A run of demos of one task: which seeds, and how each is filmed.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoSet {
    /// The task's object.
    pub kind: ObjectKind,
    /// Demos to record, seeds `first_seed`, `first_seed + 1`, …
    pub count: u64,
    pub first_seed: u64,
    /// Cameras filming each demo (none, for a robot demo: the object's pose is the engine's).
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Seconds of each demonstration.
    pub seconds: f64,
}

impl DemoSet {
    /// Each demo's place in the run (from 1) and its seed.
    pub fn seeds(&self) -> impl Iterator<Item = (u64, u64)> + '_ {
        (0..self.count).map(|i| (i + 1, self.first_seed + i))
    }

    /// The mocap demo of `seed`, filmed as this run's.
    pub fn mocap(&self, seed: u64) -> MocapDemoOptions {
        MocapDemoOptions {
            kind: self.kind,
            seed,
            cameras: self.cameras,
            width: self.width,
            height: self.height,
            fps: self.fps,
            seconds: self.seconds,
        }
    }
}

/// Which robot teleop demos to record, where, and how they are filmed.
#[derive(Debug, Clone, PartialEq)]
pub struct TeleopDemosOptions {
    pub set: DemoSet,
    /// The directory of episodes.
    pub out: PathBuf,
    /// Seconds the physics world runs on after the demo (the object comes to rest).
    pub settle: f64,
    /// Free disk space an episode needs to start, bytes.
    pub min_free_bytes: u64,
}

/// What [`teleop_demos`] tells its progress callback after each seed.
#[derive(Debug)]
pub enum DemoEvent<'a> {
    /// The episode `name` was recorded before; it is kept and not recorded again.
    Kept { name: &'a str },
    /// The `index`-th demo (from 1) was recorded as the episode `name`.
    Recorded {
        index: u64,
        name: &'a str,
        demo: &'a RobotDemo,
        /// The share of frame-sets whose object was tracked (`None` without cameras).
        tracked_share: Option<f64>,
        /// Wall seconds it took.
        wall_s: f64,
    },
}

/// What a run of [`teleop_demos`] recorded, over all its demos.
#[derive(Debug, Clone, PartialEq)]
pub struct TeleopDemosReport {
    /// Demos recorded (those kept from before not counted).
    pub recorded: usize,
    /// Of them, those the task's criteria call a success.
    pub succeeded: usize,
    /// Of them, those whose object was picked up.
    pub picked: usize,
    /// Simulated seconds, all demos together.
    pub simulated_s: f64,
    /// Wall seconds of the whole run.
    pub wall_s: f64,
    /// Each filmed demo's share of frame-sets whose object was tracked.
    pub tracked_shares: Vec<f64>,
}

/// Records the robot demonstrator's teleop demo ([`crate::robot_demo::record`]) of each seed
/// not yet recorded under `options.out`, telling `progress` about each; a progress callback
/// that fails stops the run with its error.
pub fn teleop_demos(
    options: &TeleopDemosOptions,
    progress: &mut dyn FnMut(&DemoEvent) -> std::io::Result<()>,
) -> crate::Result<TeleopDemosReport> {
    let started = Instant::now();
    let mut report = TeleopDemosReport {
        recorded: 0,
        succeeded: 0,
        picked: 0,
        simulated_s: 0.0,
        wall_s: 0.0,
        tracked_shares: Vec::new(),
    };
    let set = &options.set;
    for (index, seed) in set.seeds() {
        let name = demo_name(set.kind, "teleop", seed);
        if options.out.join(&name).join("episode.json").exists() {
            progress(&DemoEvent::Kept { name: &name }).map_err(Error::Progress)?;
            continue;
        }
        let one = Instant::now();
        let demo = Demonstration::for_task(set.kind, seed, set.seconds);
        let r = crate::robot_demo::record(
            &demo,
            &name,
            &options.out,
            set.fps,
            options.settle,
            options.min_free_bytes,
            crate::pipeline::sim_cameras(set.cameras, set.width, set.height),
        )?;
        let wall_s = one.elapsed().as_secs_f64();
        report.recorded += 1;
        report.succeeded += r.success as usize;
        report.picked += r.outcome.picked as usize;
        report.simulated_s += r.simulated_s;
        let tracked_share = r
            .tracked
            .map(|(tracked, sets)| tracked as f64 / sets.max(1) as f64);
        report.tracked_shares.extend(tracked_share);
        progress(&DemoEvent::Recorded {
            index,
            name: &name,
            demo: &r,
            tracked_share,
            wall_s,
        })
        .map_err(Error::Progress)?;
    }
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}

/// One mocap demo of a task: what the simulated capture films and how long it is.
#[derive(Debug, Clone, PartialEq)]
pub struct MocapDemoOptions {
    /// The task's object.
    pub kind: ObjectKind,
    /// The demo's variation.
    pub seed: u64,
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Seconds of the demonstration.
    pub seconds: f64,
}

/// What a mocap demo recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct MocapDemo {
    /// Frame-sets recorded.
    pub sets: u64,
    /// The share of frame-sets whose task object was tracked.
    pub tracked_share: f64,
    /// The median of the tracked positions' errors against the true ones, m.
    pub position_error_median: f64,
    /// Wall seconds the capture took.
    pub wall_s: f64,
}

/// Records the mocap demo of `options` as the episode `settings` names, with the simulated
/// capture; a recording that stops early is an error.
pub fn record_mocap(
    options: &MocapDemoOptions,
    settings: &RecordSettings,
) -> crate::Result<MocapDemo> {
    let config = SimCaptureConfig {
        cameras: options.cameras,
        width: options.width,
        height: options.height,
        fps: options.fps,
        seconds: options.seconds,
        task: Some((options.kind, options.seed)),
        ..SimCaptureConfig::default()
    };
    let (pipeline, _trigger) = crate::pipeline::sim_pipeline(&config)?;
    let one = Instant::now();
    let report = capture::pipeline::run(pipeline, Some(settings), &mut |_| Control::Continue)?;
    if let Some(stopped) = report.stopped {
        return Err(Error::StoppedEarly {
            episode: settings.name.clone(),
            stopped,
        });
    }
    let object = report.task_object();
    Ok(MocapDemo {
        sets: report.sets,
        tracked_share: object.tracked as f64 / (object.tracked + object.lost).max(1) as f64,
        position_error_median: median(&object.position_errors),
        wall_s: one.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_takes_the_upper_middle() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 3.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn demo_names_carry_the_task_and_the_seed() {
        assert_eq!(
            demo_name(ObjectKind::Bottle, "teleop", 7),
            "bottle-teleop-0007"
        );
    }
}
