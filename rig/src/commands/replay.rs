//! `rig replay TRAJECTORY [--sim] [--dry-run] [--speed S]`.

use std::io::Write;

use drivers::arm::Arm;

use crate::cli::ReplayArgs;
use crate::replay::{self, ReplayConfig, TrajectoryFile};
use crate::sim::SimRig;

pub fn replay(args: &ReplayArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let trajectory = TrajectoryFile::load(&args.trajectory)?;
    let config = ReplayConfig {
        speed: args.speed,
        ..ReplayConfig::default()
    };
    anyhow::ensure!(
        args.sim || args.dry_run,
        "rig replay drives real hardware only through a rig configuration, which is not implemented yet; use --sim or --dry-run"
    );
    let rig = if args.sim {
        Some(SimRig::start()?)
    } else {
        None
    };
    let seed = match &rig {
        Some(rig) => rig.runtime.block_on(rig.arm.joints())?,
        None => retarget::robots::XArm6Joints([0.0, -0.3, -1.2, 0.0, 1.5, 0.0]),
    };
    let plan = replay::preflight(&trajectory, &seed, &config)?;
    writeln!(
        out,
        "pre-flight passed: {} frames at {} Hz ({:.2} s at speed {}), peak joint speed {:.3} rad/s",
        plan.arm.len(),
        plan.rate_hz,
        trajectory.duration() / config.speed,
        config.speed,
        plan.peak_joint_speed
    )?;
    if args.dry_run {
        return Ok(());
    }
    let Some(rig) = rig else {
        return Ok(());
    };
    let report = replay::execute(rig.runtime.handle(), &plan, &config, &rig.arm, &rig.hand)?;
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
