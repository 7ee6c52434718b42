//! `rig simulate demos`: scripted demonstrations of the paper's tasks on the simulated rig.

use std::io::Write;

use crate::cli::{DemoKind, EpisodeArgs, OutcomeArg, SimulateDemosArgs};
use experiments::demos::{MocapDemosOptions, MocapEvent, REHEARSAL_SETTLE};
use simrig::demos::{DemoEvent, DemoSet, TeleopDemosOptions, median};

/// The seeds `--count` and `--first-seed` ask for, filmed as the command line says.
fn demo_set(args: &SimulateDemosArgs) -> DemoSet {
    DemoSet {
        kind: args.task,
        count: args.count,
        first_seed: args.first_seed,
        cameras: args.cameras,
        width: args.width,
        height: args.height,
        fps: args.fps,
        seconds: args.seconds,
    }
}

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
        set: demo_set(args),
        out: args.out.clone(),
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
    let options = MocapDemosOptions {
        set: demo_set(args),
        rehearse: !args.no_rehearsal,
        jobs: args.jobs.unwrap_or(1),
        record: crate::commands::record::record_settings(&episode, "mocap"),
    };
    let report = experiments::demos::mocap_demos(&options, &mut |event| match event {
        MocapEvent::Kept { name } => writeln!(out, "  {name}: already recorded, kept"),
        MocapEvent::Recorded {
            index,
            name,
            demo,
            rehearsal,
        } => {
            writeln!(
                out,
                "  [{index}/{}] {name}: {} frame-sets, object tracked in {:.0} %, position error median {:.2} mm, {:.1} s wall",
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
            }
            out.flush()
        }
    })?;
    let (tracked_fraction, rehearsals) = (&report.tracked_shares, &report.rehearsals);
    let wall = report.wall_s;
    writeln!(
        out,
        "{} demos in {wall:.0} s ({:.1} s each); object tracked in {:.0} % of frame-sets (median over demos)",
        tracked_fraction.len(),
        wall / tracked_fraction.len().max(1) as f64,
        median(tracked_fraction) * 100.0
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
