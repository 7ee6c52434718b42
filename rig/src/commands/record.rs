//! `rig record`: episodes on the (simulated) rig, crash-safe, with the unfinished ones of an
//! earlier crash recovered before a new one starts.

use std::io::Write;
use std::path::Path;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use drivers::arm::Arm;

use crate::cli::{EpisodeArgs, MappingArg, OutcomeArg, RecordMocapArgs, RecordTeleopArgs};
use capture::pipeline::summary::RecordingSummary;
use capture::pipeline::{Control, GloveInput, RecordSettings};
use episode::{self, EpisodeKind, Outcome};
use teleop::recording::{Recorded, Recording};

impl From<OutcomeArg> for Outcome {
    fn from(o: OutcomeArg) -> Self {
        match o {
            OutcomeArg::Success => Outcome::Success,
            OutcomeArg::Failure => Outcome::Failure,
        }
    }
}

/// Recovers the episodes under `root` that a crash left unfinished, saying what it found. An
/// episode that cannot be recovered, or a directory whose `episode.json` cannot be read, is left
/// as it is with a warning: it does not stop a new recording.
pub fn recover_unfinished(root: &Path, out: &mut dyn Write) -> anyhow::Result<usize> {
    let found = episode::recover_all(root)?;
    for skipped in &found.skipped {
        writeln!(out, "warning: {skipped}: skipped, left as it is")?;
        tracing::warn!("{skipped}: skipped, left as it is");
    }
    for failed in &found.failed {
        writeln!(out, "warning: {failed}")?;
        tracing::warn!("{failed}");
    }
    for dir in &found.busy {
        writeln!(
            out,
            "{}: another recorder is still writing it; left alone",
            dir.display()
        )?;
    }
    for r in &found.recovered {
        writeln!(out, "{r}")?;
    }
    Ok(found.recovered.len())
}

/// The default episode name.
pub fn default_name(prefix: &str) -> String {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    format!("{prefix}-{now}")
}

/// Creates the directory of episodes and recovers what a crash left unfinished in it.
pub(crate) fn prepare(episode: &EpisodeArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    std::fs::create_dir_all(&episode.out).with_context(|| {
        format!(
            "cannot create the episode directory {}",
            episode.out.display()
        )
    })?;
    recover_unfinished(&episode.out, out)?;
    Ok(())
}

/// `rig record teleop --config RIG.toml`: the rig file's cameras and objects recorded while its
/// arm and hand are teleoperated from its glove stream.
fn teleop_on_robot(
    args: &RecordTeleopArgs,
    path: &Path,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    prepare(&args.episode, out)?;
    let rig_file = rigfile::RigFile::read(path)?;
    let resolved =
        args.teleop
            .with_settings_of(&rig_file)?
            .resolve(false, None, MappingArg::Relative)?;
    // The whole rig file is checked before the robot is opened (and the arm enabled).
    let mut pipeline = rig_file.capture(Some(args.seconds))?;
    crate::commands::teleop::run_duration(args.seconds)?;
    let robot = teleop::devices::Robot::open(&rig_file.robot(true)?)?;
    crate::signals::estop_on_signal(robot.runtime.handle(), &resolved.controls.estop)?;
    let glove = robot.wait_for_glove(Duration::from_secs(5))?;
    // The teleop loop owns the glove's socket; the capture follows the same samples.
    pipeline.glove = GloveInput::Subscribed(glove.subscribe());
    pipeline.kind = EpisodeKind::Teleop;
    let (sender, receiver) = std::sync::mpsc::channel();
    pipeline.robot = Some(receiver);
    let title = capture::pipeline::pipeline_title(&pipeline);
    let settings = record_settings(&args.episode, "teleop");
    writeln!(
        out,
        "recording {} into {} ({title}; {}, {}; deadman {}; up to {} s)",
        settings.name,
        args.episode.out.display(),
        Arm::device(&robot.arm),
        drivers::hand::Hand::device(&robot.hand),
        resolved.controls.deadman.describe(),
        args.seconds
    )?;
    let duration = crate::commands::teleop::run_duration(args.seconds)?;
    let recording = Recording {
        pipeline,
        settings: &settings,
        estop: &resolved.controls.estop,
    };
    capture_with_teleop(
        recording,
        (&title, args.episode.progress, args.output.json),
        || {
            let result = teleop::summary::on_robot(
                &robot,
                &resolved.config,
                &resolved.controls,
                duration,
                Some(&sender),
            );
            drop(sender);
            result
        },
        || {},
        out,
    )?;
    Ok(())
}

/// Records `recording` with `teleop` beside it ([`teleop::recording::beside_capture`]), the
/// progress printed once a second (or every frame-set with `progress`), then prints both reports.
fn capture_with_teleop(
    recording: Recording<'_>,
    (title, progress, json): (&str, bool, bool),
    teleop: impl FnOnce() -> teleop::Result<teleop::summary::TeleopSummary> + Send,
    started: impl FnOnce(),
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let every = (recording.pipeline.fps.round() as u64).max(1);
    let settings = recording.settings;
    let mut show = |p: &capture::pipeline::Progress| {
        if progress || p.sets.is_multiple_of(every) {
            print_progress(p, json);
        }
    };
    let Recorded {
        capture: mut report,
        teleop: summary,
    } = teleop::recording::beside_capture(recording, &mut show, teleop, started)?;
    capture::pipeline::print(title, &report, out)?;
    write!(out, "{summary}")?;
    if json {
        let summary = serde_json::to_value(RecordingSummary::of(&report, settings, false))?;
        writeln!(
            std::io::stdout().lock(),
            "{}",
            serde_json::to_string_pretty(&summary)?
        )?;
    }
    if let Some(stopped) = report.stopped.take() {
        anyhow::bail!(
            "the recording stopped early: {stopped}; the episode {} keeps what was written",
            settings.root.join(&settings.name).display()
        );
    }
    Ok(())
}

/// Where and how the episode is recorded; its name defaults to `prefix-<unix time>`.
pub(crate) fn record_settings(episode: &EpisodeArgs, prefix: &str) -> RecordSettings {
    RecordSettings {
        root: episode.out.clone(),
        name: episode.name.clone().unwrap_or_else(|| default_name(prefix)),
        min_free_bytes: episode.min_free_mb.saturating_mul(1_000_000),
        outcome: episode.outcome.map(Outcome::from),
        video_codec: episode.video_codec,
        log_images: episode.log_images.map(|rate_hz| episode::ImageOptions {
            rate_hz,
            ..Default::default()
        }),
    }
}

/// One line of a recording's progress on stdout (on stderr with `--json`, whose stdout is the
/// summary's).
fn print_progress(p: &capture::pipeline::Progress, json: bool) {
    let _ = if json {
        writeln!(std::io::stderr().lock(), "{p}")
    } else {
        writeln!(std::io::stdout().lock(), "{p}")
    };
}

/// `rig record mocap` (with `--json`: the human text on stderr, the summary on `out`).
pub fn mocap(args: &RecordMocapArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.output.json {
        return mocap_to(args, &mut std::io::stderr().lock(), Some(out));
    }
    mocap_to(args, out, None)
}

/// `rig record mocap`: the human text on `out`, the JSON summary on `json` if given.
fn mocap_to(
    args: &RecordMocapArgs,
    out: &mut dyn Write,
    json: Option<&mut dyn Write>,
) -> anyhow::Result<()> {
    if args.console {
        // Before anything is started or created: the console cannot run here.
        crate::usage::require_terminal(
            "--console",
            "run without it for one progress line a second (or --progress for one per frame-set)",
        )?;
    }
    let (pipeline, _trigger_emulator, title) = crate::commands::capture::from_args(
        &args.rig,
        &args.view,
        args.seconds,
        "rig record mocap",
    )?;
    prepare(&args.episode, out)?;
    let settings = record_settings(&args.episode, "mocap");
    if args.console {
        return crate::console::record(pipeline, &title, &settings, out);
    }
    let signals = crate::signals::SignalStop::watch()?;
    writeln!(
        out,
        "recording {} into {} ({title}, up to {} s)",
        settings.name,
        args.episode.out.display(),
        args.seconds,
    )?;
    out.flush()?;
    let every = if args.episode.progress {
        1
    } else {
        (pipeline.fps.round() as u64).max(1)
    };
    let mut report = {
        let mut watch = |p: &capture::pipeline::Progress| {
            if p.sets.is_multiple_of(every) {
                print_progress(p, json.is_some());
            }
            if signals.signalled() {
                Control::Stop
            } else {
                Control::Continue
            }
        };
        capture::pipeline::run(pipeline, Some(&settings), &mut watch)?
    };
    capture::pipeline::print(&title, &report, out)?;
    if signals.signalled() {
        writeln!(
            out,
            "  stopped by a signal: the episode {} is finished with {} frame-sets",
            args.episode.out.join(&settings.name).display(),
            report.episode.as_ref().map_or(0, |m| m.frame_sets)
        )?;
    }
    if let Some(json) = json {
        let summary = serde_json::to_value(RecordingSummary::of(
            &report,
            &settings,
            signals.signalled(),
        ))?;
        writeln!(json, "{}", serde_json::to_string_pretty(&summary)?)?;
    }
    if let Some(stopped) = report.stopped.take() {
        anyhow::bail!(
            "the recording stopped early: {stopped}; the episode {} keeps what was written",
            args.episode.out.join(&settings.name).display()
        );
    }
    Ok(())
}

/// `rig record teleop --sim`: the simulated rig's robot teleoperated by a scripted operator's
/// glove while the cameras track the object the robot's hand carries. With `--json` the human
/// text goes to stderr and the summary to stdout.
pub fn teleop(args: &RecordTeleopArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.output.json {
        return teleop_to(args, &mut std::io::stderr().lock());
    }
    teleop_to(args, out)
}

/// `rig record teleop`, its human text on `out`.
fn teleop_to(args: &RecordTeleopArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if let Some(path) = &args.config {
        return teleop_on_robot(args, path, out);
    }
    anyhow::ensure!(
        args.sim,
        "rig record teleop needs --sim (the simulated rig) or --config RIG.toml (a real rig: docs/rig-file.md, docs/teleop.md)"
    );
    anyhow::ensure!(
        args.cameras.cameras > 0 && (1.0..=120.0).contains(&args.cameras.fps) && args.seconds > 0.0,
        "--cameras must be at least 1, --fps between 1 and 120, --seconds positive"
    );
    prepare(&args.episode, out)?;
    let plan = args.cameras.plan(args.seconds, &args.object)?;
    let t_world_pelvis = plan.t_world_pelvis();
    let resolved = args.teleop.resolve(
        true,
        Some((plan.t_world_base(), t_world_pelvis)),
        MappingArg::Absolute,
    )?;
    let sim = plan.start(&resolved.config)?;
    if let Some(q) = &sim.approached {
        writeln!(
            out,
            "approached the operator's mapped wrist: joints [{}] rad",
            q.0.iter()
                .map(|v| format!("{v:.3}"))
                .collect::<Vec<_>>()
                .join(", ")
        )?;
    }
    crate::signals::estop_on_signal(sim.rig.runtime.handle(), &resolved.controls.estop)?;
    let (sender, receiver) = std::sync::mpsc::channel();
    let (pipeline, _trigger) = sim.pipeline(receiver)?;
    let (fps, lead) = (args.cameras.fps, simrig::teleop_capture::LEAD);
    let settings = record_settings(&args.episode, "teleop");
    writeln!(
        out,
        "recording {} into {} (simulated rig: {} cameras {}×{} at {fps} Hz, {} retargeting, {} wrist mapping, deadman {}; {lead} s to engage, then {} s of the task; the object moves by a kinematic grasp: it follows the hand once the fingers close, no contact physics)",
        settings.name,
        args.episode.out.display(),
        args.cameras.cameras,
        args.cameras.width,
        args.cameras.height,
        resolved.config.retargeter.name(),
        match resolved.config.mapping.mode {
            teleop::wrist::MappingMode::Relative { .. } => "relative",
            teleop::wrist::MappingMode::Absolute { .. } => "absolute",
        },
        resolved.controls.deadman.describe(),
        args.seconds
    )?;
    out.flush()?;
    let duration = crate::commands::teleop::run_duration(sim.teleop_s())?;
    let recording = Recording {
        pipeline,
        settings: &settings,
        estop: &resolved.controls.estop,
    };
    capture_with_teleop(
        recording,
        ("simulated teleop", args.episode.progress, args.output.json),
        || {
            let result = sim.rig.teleop(
                &resolved.config,
                duration,
                &resolved.controls,
                Some(&sender),
            );
            drop(sender);
            result
        },
        || sim.engage(),
        out,
    )?;
    let episode = episode::Episode::load(&args.episode.out.join(&settings.name))?;
    print_episode(&episode, out)
}

/// What an episode holds, on one line.
fn print_episode(episode: &episode::Episode, out: &mut dyn Write) -> anyhow::Result<()> {
    writeln!(
        out,
        "  episode {}: {} frame-sets, {} actions sent, {} arm states, {} hand states, events: {}",
        episode.meta.name,
        episode.frame_sets.len(),
        episode.actions.len(),
        episode.arm_states.len(),
        episode.hand_states.len(),
        if episode.events.is_empty() {
            "none".to_owned()
        } else {
            episode
                .events
                .iter()
                .map(|e| format!("{:.2} s {}", e.t, e.text))
                .collect::<Vec<_>>()
                .join("; ")
        }
    )?;
    Ok(())
}
