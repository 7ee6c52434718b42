//! `rig replay TRAJECTORY [--sim] [--dry-run] [--speed S]`.
//!
//! Everything is checked before a device is opened: the trajectory file, the numbers, the rig
//! file. `--dry-run --config` connects read-only (the joints are read for the plan's seed; no
//! enable, mode, state or TCP offset is sent).

use std::io::Write;

use drivers::arm::Arm;
use drivers::hand::Hand;
use drivers::safety::SafeArm;
use drivers::xarm::driver::XArmDriver;

use crate::cli::ReplayArgs;
use simrig::rig::SimRig;
use teleop::replay::{self, ReplayConfig, TrajectoryFile};
use teleop::replay_log::ReplayRecorder;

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
        Some(root) => Some(ReplayRecorder::start(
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
        let meta = recorder.finish(result.as_ref().err().map(|e| format!("{e:#}")))?;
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
