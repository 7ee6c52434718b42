//! `rig capture`: a capture on the simulated rig (`--sim`) or a rig file's cameras (`--config`),
//! tracked and summarised, not recorded; and the capture any command line asks for.

use std::io::Write;

use capture::pipeline::summary::CaptureSummary;
use capture::{Control, Pipeline, pipeline_title, print, run};
use drivers::trigger::emulator::TriggerEmulator;
use simrig::pipeline::{SimCaptureConfig, sim_pipeline};

impl crate::cli::SimRigArgs {
    /// The simulated capture these arguments ask for (`command` names the command in messages).
    pub fn config(&self, seconds: f64, command: &str) -> anyhow::Result<SimCaptureConfig> {
        if !self.sim {
            anyhow::bail!(
                "{command} needs --sim (the simulated rig) or --config RIG.toml (cameras, trigger box and glove of a real rig; see `docs/rig-file.md`)"
            );
        }
        if self.cameras == 0
            || !(0.1..=240.0).contains(&self.fps)
            || !seconds.is_finite()
            || seconds <= 0.0
        {
            anyhow::bail!(
                "--cameras must be at least 1, --fps between 0.1 and 240, --seconds positive"
            );
        }
        Ok(SimCaptureConfig {
            cameras: self.cameras,
            width: self.width,
            height: self.height,
            fps: self.fps,
            seconds,
            realtime: self.realtime,
            object: self.object.clone(),
            task: self.task.map(|kind| (kind, self.seed)),
            ..SimCaptureConfig::default()
        })
    }
}

/// The capture a command line asks for: the simulated rig (`--sim`) or a rig file (`--config`),
/// with the live view when `--view` names one; its title; the trigger emulator to keep alive.
pub fn from_args(
    rig: &crate::cli::SimRigArgs,
    view: &crate::cli::ViewArgs,
    seconds: f64,
    command: &str,
) -> anyhow::Result<(Pipeline, Option<TriggerEmulator>, String)> {
    let (mut pipeline, emulator, title) = match rig.config.as_deref() {
        Some(_) if rig.sim => anyhow::bail!("--config and --sim exclude each other"),
        Some(file) => {
            let pipeline = rigfile::load(file, Some(seconds))?;
            let title = pipeline_title(&pipeline);
            (pipeline, None, title)
        }
        None => {
            let config = rig.config(seconds, command)?;
            let (pipeline, emulator) = sim_pipeline(&config)?;
            (pipeline, emulator, config.title())
        }
    };
    if let Some(target) = &view.view {
        let target = capture::liveview::ViewTarget::parse(target)?;
        pipeline.view = Some(capture::liveview::LiveView::open(
            &target,
            view.view_images_every,
        )?);
    }
    Ok((pipeline, emulator, title))
}

/// `rig capture` (with `--json`: the summary on `out`, the human text on stderr).
pub fn command(args: &crate::cli::CaptureArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    crate::summary::text_or_json(args.output.json, out, |out| capture(args, out))
}

/// `rig capture`: the human text on `out`; the summary for `--json`.
pub fn capture(
    args: &crate::cli::CaptureArgs,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    let (pipeline, _trigger_emulator, title) =
        from_args(&args.rig, &args.view, args.seconds, "rig capture")?;
    // SIGINT / SIGTERM end the capture as its planned end does: the summary is printed.
    let signals = crate::signals::SignalStop::watch()?;
    writeln!(
        out,
        "capturing: {title}, up to {} s (Ctrl-C ends it with the summary)",
        args.seconds
    )?;
    out.flush()?;
    let report = run(pipeline, None, &mut |_| {
        if signals.signalled() {
            Control::Stop
        } else {
            Control::Continue
        }
    })?;
    print(&title, &report, out)?;
    if signals.signalled() {
        writeln!(
            out,
            "  stopped by a signal after {} frame-sets",
            report.sets
        )?;
    }
    Ok(serde_json::to_value(CaptureSummary::of(
        &title,
        &report,
        signals.signalled(),
    ))?)
}
