//! `rig replay TRAJECTORY [--sim] [--dry-run] [--speed S]`.
//!
//! Everything is checked before a device is opened: the trajectory file, the numbers, the rig
//! file. `--dry-run --config` connects read-only (the joints are read for the plan's seed; no
//! enable, mode, state or TCP offset is sent).

use std::io::Write;

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, Sender};

use anyhow::Context;
use drivers::arm::Arm;
use drivers::hand::Hand;
use drivers::safety::SafeArm;
use drivers::xarm::driver::XArmDriver;

use crate::cli::ReplayArgs;
use episode::RobotRecord;
use episode::{EpisodeKind, EpisodeMeta, EpisodeStatus, EpisodeWriter, Outcome};
use simrig::rig::SimRig;
use teleop::replay::{self, ReplayConfig, TrajectoryFile};

pub fn replay(args: &ReplayArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let trajectory = TrajectoryFile::load(&args.trajectory)?;
    let config = ReplayConfig {
        speed: args.speed,
        ..ReplayConfig::default()
    };
    config.validate()?;
    anyhow::ensure!(
        !(args.sim && args.config.is_some()),
        "give --sim or --config RIG.toml, not both"
    );
    anyhow::ensure!(
        args.sim || args.dry_run || args.config.is_some(),
        "rig replay needs --sim (the simulated rig), --config RIG.toml (a real rig's [arm] and [hand]: docs/teleop.md) or --dry-run"
    );
    let print_plan = |plan: &replay::Plan, out: &mut dyn Write| -> anyhow::Result<()> {
        writeln!(
            out,
            "pre-flight passed: {} frames at {} Hz ({:.2} s at speed {}), peak joint speed {:.3} rad/s",
            plan.arm.len(),
            plan.rate_hz,
            trajectory.duration() / config.speed,
            config.speed,
            plan.peak_joint_speed
        )?;
        Ok(())
    };
    if args.dry_run && !args.sim {
        // With a rig file the plan starts from the arm's current joints, read without a
        // command that changes the controller.
        let seed = match &args.config {
            Some(path) => {
                let reading = rigfile::read_arm(path)?;
                writeln!(
                    out,
                    "read the joints of the {} (read-only: no enable, mode, state or TCP offset sent)",
                    reading.device
                )?;
                reading.joints
            }
            None => retarget::robots::XArm6Joints([0.0, -0.3, -1.2, 0.0, 1.5, 0.0]),
        };
        let plan = replay::preflight(&trajectory, &seed, &config)?;
        return print_plan(&plan, out);
    }
    let sim = if args.sim {
        Some(SimRig::start()?)
    } else {
        None
    };
    let robot = match &args.config {
        Some(path) => Some(rigfile::open_robot(path, false)?),
        None => None,
    };
    let devices: Option<(&tokio::runtime::Runtime, &SafeArm<XArmDriver>, &dyn Hand)> =
        match (&sim, &robot) {
            (Some(rig), _) => Some((&rig.runtime, &rig.arm, &rig.hand)),
            (None, Some(robot)) => Some((&robot.runtime, &robot.arm, &robot.hand)),
            (None, None) => None,
        };
    let seed = match devices {
        Some((runtime, arm, _)) => runtime.block_on(arm.joints())?,
        None => retarget::robots::XArm6Joints([0.0, -0.3, -1.2, 0.0, 1.5, 0.0]),
    };
    let plan = replay::preflight(&trajectory, &seed, &config)?;
    print_plan(&plan, out)?;
    if args.dry_run {
        return Ok(());
    }
    let Some((runtime, arm, hand)) = devices else {
        return Ok(());
    };
    let recorder = match &args.record {
        Some(root) => Some(Recorder::start(
            root,
            args.name
                .clone()
                .unwrap_or_else(|| crate::commands::record::default_name("replay")),
            &args.trajectory,
            plan.rate_hz,
            arm.device().to_owned(),
            sim.is_some(),
        )?),
        None => None,
    };
    // Ctrl-C (or SIGTERM) stops the arm and switches the hand off, then the command returns.
    let estop = teleop::session::EStop::default();
    crate::signals::estop_on_signal(runtime.handle(), &estop)?;
    let result = replay::execute(
        runtime.handle(),
        &plan,
        &config,
        arm,
        hand,
        recorder.as_ref().map(|r| &r.sender),
        &estop,
    )
    .map_err(anyhow::Error::from);
    if let Some(recorder) = recorder {
        let meta = recorder.finish(result.as_ref().err())?;
        writeln!(
            out,
            "recorded the replay as episode {} ({:?}, {:?}, {:.2} s)",
            meta.name, meta.status, meta.outcome, meta.duration_s
        )?;
    }
    let report = result?;
    writeln!(
        out,
        "replayed {} frames in {:.2} s after a {:.2} s approach; arm joint tracking RMS {:.5} rad, max {:.5} rad; hand joint RMS {:.4} rad",
        report.frames,
        report.duration.as_secs_f64(),
        report.approach.as_secs_f64(),
        report.arm_rms,
        report.arm_max,
        report.hand_rms
    )?;
    writeln!(out, "  stream: {}", report.loop_summary)?;
    Ok(())
}

/// Writes a replay's records into an episode as they arrive (a thread owns the writer, so what
/// reached it is on disk within a second if the process dies).
struct Recorder {
    sender: Sender<RobotRecord>,
    thread: std::thread::JoinHandle<anyhow::Result<EpisodeWriter>>,
}

impl Recorder {
    fn start(
        root: &Path,
        name: String,
        trajectory: &Path,
        rate_hz: f64,
        arm: String,
        simulated: bool,
    ) -> anyhow::Result<Self> {
        std::fs::create_dir_all(root)
            .with_context(|| format!("cannot create the episode directory {}", root.display()))?;
        let meta = EpisodeMeta {
            name,
            kind: EpisodeKind::Replay,
            task: format!("replay of {}", trajectory.display()),
            objects: Vec::new(),
            cameras: Vec::new(),
            fps: rate_hz,
            width: 0,
            height: 0,
            started_unix_ms: 0,
            status: EpisodeStatus::Recording,
            outcome: None,
            frame_sets: 0,
            duration_s: 0.0,
            simulated,
            t_world_pelvis: None,
            notes: vec![format!("on the {arm}")],
        };
        let mut writer = EpisodeWriter::create(root, meta, 100_000_000)?;
        let (sender, receiver): (Sender<RobotRecord>, Receiver<RobotRecord>) =
            std::sync::mpsc::channel();
        let origin = std::time::Instant::now();
        let thread = std::thread::Builder::new()
            .name("replay-recorder".into())
            .spawn(move || -> anyhow::Result<EpisodeWriter> {
                // Every 50 ms: what has arrived into the log, then the flush / sync policy.
                loop {
                    match receiver.recv_timeout(std::time::Duration::from_millis(50)) {
                        Ok(record) => {
                            writer.write_record(record, origin)?;
                            writer.write_robot(&receiver, origin)?;
                        }
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                            return Ok(writer);
                        }
                    }
                    writer.maybe_flush()?;
                }
            })?;
        Ok(Self { sender, thread })
    }

    /// Finishes the episode: complete and a success when the replay ran to its end, stopped
    /// and a failure with the reason otherwise.
    fn finish(self, error: Option<&anyhow::Error>) -> anyhow::Result<EpisodeMeta> {
        let Self { sender, thread } = self;
        drop(sender);
        let writer = thread
            .join()
            .map_err(|_| anyhow::anyhow!("the replay recorder panicked"))??;
        let dir: PathBuf = writer.dir().to_owned();
        let meta = match error {
            None => writer.finish(EpisodeStatus::Complete, Some(Outcome::Success), Vec::new()),
            Some(e) => writer.finish(
                EpisodeStatus::Stopped,
                Some(Outcome::Failure),
                vec![format!("stopped: {e:#}")],
            ),
        }
        .with_context(|| format!("finishing the replay episode {}", dir.display()))?;
        Ok(meta)
    }
}
