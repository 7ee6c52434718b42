//! `rig export lerobot` and `rig export trajectories`: datasets from recorded episodes.

use std::io::Write;

use dataset::export::{
    LerobotOptions, LerobotProgress, VideoEncoding, collect_episodes_with, damaged,
};
use indicatif::{ProgressBar, ProgressStyle};

/// The export's choices from the command line's.
fn lerobot_options(args: &crate::cli::ExportArgs) -> LerobotOptions {
    LerobotOptions {
        cameras: args.cameras.clone(),
        video: VideoEncoding {
            codec: args.vcodec,
            pix_fmt: args.pix_fmt.clone(),
            g: Some(args.keyframe_interval),
            crf: Some(args.crf),
            preset: args.preset.clone(),
            fast_decode: args.fast_decode,
            ffmpeg: args.ffmpeg.clone(),
        },
    }
}

/// A progress bar over the frames encoded (all cameras), and a line per finished video on
/// `out`. The bar draws on stderr, and only on a terminal.
fn video_progress(out: &mut dyn Write) -> (ProgressBar, impl FnMut(LerobotProgress<'_>) + '_) {
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template(
            "{msg} [{bar:30}] {pos}/{len} frames, {elapsed} elapsed, ETA {eta}",
        )
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let handle = bar.clone();
    let report = move |p: LerobotProgress<'_>| match p {
        LerobotProgress::Videos { frames, cameras } => {
            bar.set_length(frames);
            bar.set_message(format!("encoding {cameras} videos"));
        }
        LerobotProgress::Frame => bar.inc(1),
        LerobotProgress::VideoDone { key, frames, bytes } => {
            // A failed write of this line is not worth failing the export for.
            let line = format!(
                "  video {key}: {frames} frames, {:.2} MB",
                bytes as f64 / 1e6
            );
            bar.suspend(|| writeln!(out, "{line}").ok());
        }
    };
    (handle, report)
}

/// `rig export lerobot`.
/// `rig export lerobot`: the human text on `out`; what `meta/info.json` says, for `--json`.
pub fn lerobot(
    args: &crate::cli::ExportArgs,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    let episodes = collect_episodes_with(
        &args.episodes,
        args.include_failures,
        damaged(args.accept_damaged),
    )?;
    let options = lerobot_options(args);
    let encoding = &options.video;
    writeln!(
        out,
        "exporting {} episodes as a LeRobot v3 dataset into {} (videos: {}, {}, keyframe every {} frames, crf {}{})",
        episodes.len(),
        args.out.display(),
        encoding.codec,
        encoding.pix_fmt,
        args.keyframe_interval,
        args.crf,
        encoding
            .effective_preset()
            .map(|p| format!(", preset {p}"))
            .unwrap_or_default()
    )?;
    let info = {
        let (bar, mut report) = video_progress(out);
        let info = dataset::export::lerobot_with(&episodes, &options, &args.out, &mut report);
        bar.finish_and_clear();
        info?
    };
    // The rate as info.json has it (30.0).
    writeln!(
        out,
        "wrote {} episodes, {} frames at {:?} Hz, {} tasks",
        info.total_episodes, info.total_frames, info.fps, info.total_tasks
    )?;
    Ok(serde_json::json!({ "dataset": args.out, "info": info }))
}

/// `rig export trajectories`.
pub fn trajectories(
    args: &crate::cli::ExportArgs,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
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
    Ok(serde_json::json!({ "out": args.out, "index": index }))
}
