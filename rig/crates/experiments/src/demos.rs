//! The evaluation's held-out mocap demos of a task (`rig simulate demos --kind mocap`): the
//! simulated capture films each seed's scripted demonstration, and the scripted Allegro grasp
//! rehearses it in the physics world ([`crate::eval::rehearse`]: can a robot hand do this demo at
//! all?), several demos at once.

use std::path::{Path, PathBuf};
use std::time::Instant;

use episode::{EpisodeMeta, EpisodeStatus};
use simrig::demos::{DemoSet, MocapDemo, RecordSettings, demo_name};
use simrig::scene::Demonstration;

use crate::eval::Rehearsal;
use crate::{Error, Result};

/// Seconds a rehearsal runs on after the demo (the object comes to rest).
pub const REHEARSAL_SETTLE: f64 = 1.0;

/// Which mocap demos to record, where, and how.
#[derive(Debug, Clone, PartialEq)]
pub struct MocapDemosOptions {
    pub set: DemoSet,
    /// Rehearse each demo with the Allegro.
    pub rehearse: bool,
    /// Demos recorded at once (at least one).
    pub jobs: usize,
    /// How each episode is written; its `name` is replaced by the demo's.
    pub record: RecordSettings,
}

/// What [`mocap_demos`] tells its progress callback.
#[derive(Debug)]
pub enum MocapEvent<'a> {
    /// The episode `name` was recorded whole before; it is kept.
    Kept { name: &'a str },
    /// The `index`-th demo (from 1) was recorded as the episode `name`, and rehearsed.
    Recorded {
        index: u64,
        name: &'a str,
        demo: &'a MocapDemo,
        rehearsal: Option<&'a Rehearsal>,
    },
}

/// What a run of [`mocap_demos`] recorded.
#[derive(Debug, Clone)]
pub struct MocapDemosReport {
    /// Each recorded demo's share of frame-sets whose object was tracked (those kept from
    /// before not counted).
    pub tracked_shares: Vec<f64>,
    pub rehearsals: Vec<Rehearsal>,
    /// Wall seconds of the whole run.
    pub wall_s: f64,
}

/// A demo recorded before is kept only when whole: one a crash cut short (recovered as far as
/// it was written) would be evaluated as a shorter demo.
fn kept(dir: &Path, seed: u64, options: &MocapDemosOptions) -> Result<bool> {
    if !dir.join("episode.json").exists() {
        return Ok(false);
    }
    let meta = EpisodeMeta::load(dir).map_err(|source| Error::LoadEpisode {
        path: dir.to_owned(),
        source: Box::new(source),
    })?;
    if meta.status != EpisodeStatus::Complete {
        return Err(Error::CutDemo {
            dir: dir.to_owned(),
            status: format!("{:?}", meta.status),
            frame_sets: meta.frame_sets,
            duration_s: meta.duration_s,
            seconds: options.set.seconds,
            root: options.record.root.clone(),
            seed,
        });
    }
    Ok(true)
}

/// Records (and rehearses) one demo.
fn record_one(
    options: &MocapDemosOptions,
    seed: u64,
    name: &str,
) -> Result<(MocapDemo, Option<Rehearsal>)> {
    let settings = RecordSettings {
        name: name.to_owned(),
        ..options.record.clone()
    };
    let demo = simrig::demos::record_mocap(&options.set.mocap(seed), &settings)?;
    let rehearsal = if options.rehearse {
        let demo = Demonstration::for_task(options.set.kind, seed, options.set.seconds);
        Some(crate::eval::rehearse(&demo, REHEARSAL_SETTLE)?)
    } else {
        None
    };
    Ok((demo, rehearsal))
}

/// Records the mocap demo of each seed not yet recorded whole under `options.record.root`,
/// `options.jobs` at once, telling `progress` about each (in the order they end); a demo cut
/// short by a crash is refused, naming it. A progress callback that fails stops the run.
pub fn mocap_demos(
    options: &MocapDemosOptions,
    progress: &mut dyn FnMut(&MocapEvent) -> std::io::Result<()>,
) -> Result<MocapDemosReport> {
    let started = Instant::now();
    let mut todo: Vec<(u64, u64, String)> = Vec::new();
    for (index, seed) in options.set.seeds() {
        let name = demo_name(options.set.kind, "mocap", seed);
        let dir: PathBuf = options.record.root.join(&name);
        if kept(&dir, seed, options)? {
            progress(&MocapEvent::Kept { name: &name }).map_err(Error::Progress)?;
        } else {
            todo.push((index, seed, name));
        }
    }
    let mut report = MocapDemosReport {
        tracked_shares: Vec::new(),
        rehearsals: Vec::new(),
        wall_s: 0.0,
    };
    crate::pool::run_ordered(
        &todo,
        options.jobs,
        "demo",
        &|_, (_, seed, name)| record_one(options, *seed, name),
        &mut |i, (demo, rehearsal), _| {
            let (index, _, name) = &todo[i];
            progress(&MocapEvent::Recorded {
                index: *index,
                name,
                demo,
                rehearsal: rehearsal.as_ref(),
            })
            .map_err(Error::Progress)?;
            report.tracked_shares.push(demo.tracked_share);
            report.rehearsals.extend(rehearsal.clone());
            Ok(())
        },
        Error::Progress,
    )?;
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}
