//! `rig simulate demos`: scripted demonstrations of the paper's tasks on the simulated rig.

use std::io::Write;
use std::time::Instant;

use crate::cli::{DemoKind, EpisodeArgs, OutcomeArg, SimulateDemosArgs};
use simrig::demos::{DemoEvent, MocapDemoOptions, TeleopDemosOptions, median};

/// Seconds a rehearsal runs on after the demo (the object comes to rest).
const REHEARSAL_SETTLE: f64 = 1.0;

/// Robot demos: the scripted robot demonstrator ([`simrig::robot_demo`]) on each seed's demo.
fn teleop_demos(
    args: &SimulateDemosArgs,
    kind: sim::objects::ObjectKind,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let filmed = if args.cameras == 0 {
        "O the engine's pose, no cameras".to_string()
    } else {
        format!(
            "O tracked from {} cameras {}×{}",
            args.cameras, args.width, args.height
        )
    };
    writeln!(
        out,
        "{} robot teleop demos of the {} task into {} (the Allegro on the demo's palm path in the physics world, {filmed}, {} Hz, {} s each; seeds {}…{})",
        args.count,
        kind.name(),
        args.out.display(),
        args.fps,
        args.seconds,
        args.first_seed,
        args.first_seed + args.count - 1
    )?;
    let options = TeleopDemosOptions {
        kind,
        out: args.out.clone(),
        count: args.count,
        first_seed: args.first_seed,
        cameras: args.cameras,
        width: args.width,
        height: args.height,
        fps: args.fps,
        seconds: args.seconds,
        settle: REHEARSAL_SETTLE,
        min_free_bytes: 500_000_000,
    };
    let report = simrig::demos::teleop_demos(&options, &mut |event| match event {
        DemoEvent::Kept { name } => writeln!(out, "  {name}: already recorded, kept"),
        DemoEvent::Recorded {
            index,
            name,
            demo: r,
            tracked_share,
            wall_s: wall,
        } => {
            let tracking = match tracked_share {
                Some(share) => format!(
                    ", object tracked in {:.0} % (position error median {:.2} mm)",
                    share * 100.0,
                    median(&r.position_errors) * 1e3
                ),
                None => String::new(),
            };
            writeln!(
                out,
                "  [{index}/{}] {name}: {} frame-sets{tracking}, {}, {wall:.1} s wall ({:.2} simulated s per wall s)",
                args.count,
                r.frames,
                simrig::robot_demo::verdict(r.success, &r.outcome, r.place_error),
                r.simulated_s / wall
            )?;
            out.flush()
        }
    })?;
    let (recorded, wall) = (report.recorded, report.wall_s);
    writeln!(
        out,
        "{recorded} robot demos in {wall:.0} s ({:.1} s each, {:.2} simulated s per wall s{}); teleop success {} of {recorded} (picked {})",
        wall / recorded.max(1) as f64,
        report.simulated_s / wall,
        if report.tracked_shares.is_empty() {
            String::new()
        } else {
            format!(
                "; object tracked in {:.0} % of frame-sets, median over demos",
                median(&report.tracked_shares) * 100.0
            )
        },
        report.succeeded,
        report.picked
    )?;
    Ok(())
}

/// Records one mocap demo (and its rehearsal unless `--no-rehearsal`).
fn record_one(
    args: &SimulateDemosArgs,
    episode: &EpisodeArgs,
    seed: u64,
    name: &str,
) -> anyhow::Result<(
    simrig::demos::MocapDemo,
    Option<experiments::eval::Rehearsal>,
)> {
    let episode = EpisodeArgs {
        name: Some(name.to_owned()),
        ..episode.clone()
    };
    let settings = crate::commands::record::record_settings(&episode, "mocap");
    let demo = simrig::demos::record_mocap(
        &MocapDemoOptions {
            kind: args.task,
            seed,
            cameras: args.cameras,
            width: args.width,
            height: args.height,
            fps: args.fps,
            seconds: args.seconds,
        },
        &settings,
    )?;
    let rehearsal = if args.no_rehearsal {
        None
    } else {
        let demo = simrig::scene::Demonstration::for_task(args.task, seed, args.seconds);
        Some(experiments::eval::rehearse(&demo, REHEARSAL_SETTLE)?)
    };
    Ok((demo, rehearsal))
}

pub fn demos(args: &SimulateDemosArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let kind = args.task;
    anyhow::ensure!(args.count > 0, "--count must be at least 1");
    let episode = EpisodeArgs {
        out: args.out.clone(),
        name: None,
        min_free_mb: 500,
        outcome: Some(OutcomeArg::Success),
        progress: false,
        video_codec: Default::default(),
        log_images: None,
    };
    crate::commands::record::prepare(&episode, out)?;
    if args.kind == DemoKind::Teleop {
        return teleop_demos(args, kind, out);
    }
    writeln!(
        out,
        "{} mocap demos of the {} task into {} ({} cameras {}×{} at {} Hz, {} s each; seeds {}…{})",
        args.count,
        kind.name(),
        args.out.display(),
        args.cameras,
        args.width,
        args.height,
        args.fps,
        args.seconds,
        args.first_seed,
        args.first_seed + args.count - 1
    )?;
    let started = Instant::now();
    let mut todo = Vec::new();
    for i in 0..args.count {
        let seed = args.first_seed + i;
        let name = simrig::demos::demo_name(kind, "mocap", seed);
        let dir = args.out.join(&name);
        if !dir.join("episode.json").exists() {
            todo.push((i, seed, name));
            continue;
        }
        // Kept only when whole: a demo a crash cut short (recovered as far as it was written)
        // would be evaluated as a shorter demo.
        let meta = episode::EpisodeMeta::load(&dir)?;
        anyhow::ensure!(
            meta.status == episode::EpisodeStatus::Complete,
            "{}: {:?}, not a whole demo ({} frame-sets, {:.1} s of {} s); move it out of {} to record seed {seed} again",
            dir.display(),
            meta.status,
            meta.frame_sets,
            meta.duration_s,
            args.seconds,
            args.out.display()
        );
        writeln!(out, "  {name}: already recorded, kept")?;
    }
    let workers = args.jobs.unwrap_or(1).clamp(1, todo.len().max(1));
    let (sender, receiver) = std::sync::mpsc::channel();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut tracked_fraction = Vec::new();
    let mut rehearsals = Vec::new();
    std::thread::scope(|scope| -> anyhow::Result<()> {
        for _ in 0..workers {
            let (sender, next, todo, episode) = (sender.clone(), &next, &todo, &episode);
            scope.spawn(move || {
                while let Some((i, seed, name)) =
                    todo.get(next.fetch_add(1, std::sync::atomic::Ordering::SeqCst))
                {
                    let recorded = record_one(args, episode, *seed, name);
                    if sender.send((*i, name.clone(), recorded)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(sender);
        for (i, name, recorded) in receiver {
            let (demo, rehearsal) = match recorded {
                Ok(done) => done,
                Err(e) => {
                    // No new demo starts; those under way end.
                    next.store(todo.len(), std::sync::atomic::Ordering::SeqCst);
                    return Err(e);
                }
            };
            tracked_fraction.push(demo.tracked_share);
            writeln!(
                out,
                "  [{}/{}] {name}: {} frame-sets, object tracked in {:.0} %, position error median {:.2} mm, {:.1} s wall",
                i + 1,
                args.count,
                demo.sets,
                demo.tracked_share * 100.0,
                demo.position_error_median * 1e3,
                demo.wall_s
            )?;
            if let Some(r) = rehearsal {
                writeln!(
                    out,
                    "        Allegro rehearsal: {}",
                    simrig::robot_demo::verdict(r.success, &r.outcome, r.place_error)
                )?;
                rehearsals.push(r);
            }
            out.flush()?;
        }
        Ok(())
    })?;
    let wall = started.elapsed().as_secs_f64();
    writeln!(
        out,
        "{} demos in {wall:.0} s ({:.1} s each); object tracked in {:.0} % of frame-sets (median over demos)",
        tracked_fraction.len(),
        wall / tracked_fraction.len().max(1) as f64,
        median(&tracked_fraction) * 100.0
    )?;
    if !rehearsals.is_empty() {
        let count = |f: fn(&experiments::eval::Rehearsal) -> bool| {
            rehearsals.iter().filter(|r| f(r)).count()
        };
        writeln!(
            out,
            "Allegro rehearsals: {} of {} succeeded (picked {}, placed {}; success also needs the object within {:.0} cm of the demo's place)",
            count(|r| r.success),
            rehearsals.len(),
            count(|r| r.outcome.picked),
            count(|r| r.outcome.placed),
            sim::tasks::PLACE_TOLERANCE * 100.0
        )?;
    }
    Ok(())
}
