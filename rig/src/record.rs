//! `rig record`: episodes on the (simulated) rig, crash-safe, with the unfinished ones of an
//! earlier crash recovered before a new one starts.

use std::io::Write;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::Context;

use crate::capture::{Control, RecordSettings};
use crate::cli::{OutcomeArg, RecordMocapArgs};
use crate::episode::{self, Outcome};

impl From<OutcomeArg> for Outcome {
    fn from(o: OutcomeArg) -> Self {
        match o {
            OutcomeArg::Success => Outcome::Success,
            OutcomeArg::Failure => Outcome::Failure,
        }
    }
}

/// Recovers the episodes under `root` that a crash left unfinished, saying what it found.
pub fn recover_unfinished(root: &Path, out: &mut dyn Write) -> anyhow::Result<usize> {
    let (recovered, busy) = episode::recover_all(root)?;
    for dir in &busy {
        writeln!(
            out,
            "{}: another recorder is still writing it; left alone",
            dir.display()
        )?;
    }
    for r in &recovered {
        let videos: Vec<String> = r
            .video_frames
            .iter()
            .map(|(camera, frames, lost)| {
                if *lost > 0 {
                    format!("{camera} {frames} ({lost} referenced frames lost)")
                } else {
                    format!("{camera} {frames}")
                }
            })
            .collect();
        writeln!(
            out,
            "recovered {}: the recorder had stopped without finishing it; {} frame-sets ({:.2} s) intact{}; video frames: {}",
            r.dir.display(),
            r.frame_sets,
            r.duration_s,
            r.cut
                .as_ref()
                .map(|c| format!(", the log's last chunk was cut ({c})"))
                .unwrap_or_default(),
            videos.join(", ")
        )?;
    }
    Ok(recovered.len())
}

/// The default episode name.
pub fn default_name(prefix: &str) -> String {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    format!("{prefix}-{now}")
}

/// `rig record mocap`.
pub fn mocap(args: &RecordMocapArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let (pipeline, _trigger_emulator, title) =
        crate::capture::from_args(&args.rig, &args.view, args.seconds, "rig record mocap")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create the episode directory {}", args.out.display()))?;
    recover_unfinished(&args.out, out)?;
    let settings = RecordSettings {
        root: args.out.clone(),
        name: args.name.clone().unwrap_or_else(|| default_name("mocap")),
        min_free_bytes: args.min_free_mb.saturating_mul(1_000_000),
        outcome: args.outcome.map(Outcome::from),
    };
    if args.console {
        return crate::console::record(pipeline, &title, &settings, out);
    }
    writeln!(
        out,
        "recording {} into {} ({title}, up to {} s)",
        settings.name,
        args.out.display(),
        args.seconds,
    )?;
    out.flush()?;
    let every = if args.progress {
        1
    } else {
        (pipeline.fps.round() as u64).max(1)
    };
    let mut report = {
        let mut watch = |p: &crate::capture::Progress| {
            if p.sets.is_multiple_of(every) {
                let mut stdout = std::io::stdout().lock();
                let _ = writeln!(
                    stdout,
                    "frame-set {} / {}  t {:.2} s  dropped {}  partial {}  object {}  hand {}",
                    p.sets,
                    p.pulses,
                    p.t,
                    p.dropped,
                    p.partial,
                    if p.task_object_tracked {
                        "tracked"
                    } else {
                        "lost"
                    },
                    p.hand_age
                        .map(|a| format!("{:.1} ms old", a * 1e3))
                        .unwrap_or_else(|| "none".into())
                );
                let _ = stdout.flush();
            }
            Control::Continue
        };
        crate::capture::run(pipeline, Some(&settings), &mut watch)?
    };
    crate::capture::print(&title, &report, out)?;
    if let Some(stopped) = report.stopped.take() {
        anyhow::bail!(
            "the recording stopped early: {stopped}; the episode {} keeps what was written",
            args.out.join(&settings.name).display()
        );
    }
    Ok(())
}
