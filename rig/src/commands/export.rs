//! `rig export lerobot` and `rig export trajectories`: datasets from recorded episodes.

use std::io::Write;

use dataset::export::{collect_episodes_with, damaged};

/// `rig export lerobot`.
pub fn lerobot(args: &crate::cli::ExportArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let episodes = collect_episodes_with(
        &args.episodes,
        args.include_failures,
        damaged(args.accept_damaged),
    )?;
    writeln!(
        out,
        "exporting {} episodes as a LeRobot v3 dataset into {}",
        episodes.len(),
        args.out.display()
    )?;
    let info = dataset::export::lerobot(&episodes, &args.cameras, &args.out, out)?;
    // The rate as info.json has it (30.0).
    writeln!(
        out,
        "wrote {} episodes, {} frames at {:?} Hz, {} tasks",
        info.total_episodes, info.total_frames, info.fps, info.total_tasks
    )?;
    Ok(())
}

/// `rig export trajectories`.
pub fn trajectories(args: &crate::cli::ExportArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let episodes = collect_episodes_with(
        &args.episodes,
        args.include_failures,
        damaged(args.accept_damaged),
    )?;
    let index = dataset::export::trajectories(&episodes, &args.out)?;
    for e in &index.episodes {
        writeln!(
            out,
            "{}: {} frames, object tracked in {} (carried with the hand in {} more), hand in {}",
            args.out.join(&e.file).display(),
            e.frames,
            e.object_tracked,
            e.object_carried,
            e.hand_valid
        )?;
    }
    Ok(())
}
