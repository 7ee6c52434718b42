//! `rig kinematics fk`: forward kinematics of the shipped (or a given) robot model.

use std::io::Write;

use anyhow::Context;
use retarget::kinematics::KinematicTree;
use retarget::robots::{AllegroHand, AllegroJoints, HandSide, XArm6, XArm6Joints};
use serde::Serialize;

use crate::cli::{FkArgs, RobotKind};

/// The flange pose as `rig kinematics fk --robot xarm6` prints it.
#[derive(Debug, Serialize)]
pub struct FlangePoseJson {
    /// Metres, base frame.
    pub position: [f64; 3],
    /// Roll, pitch, yaw in radians: R = Rz(yaw)·Ry(pitch)·Rx(roll).
    pub rpy: [f64; 3],
    /// Unit quaternion [w, x, y, z].
    pub quaternion: [f64; 4],
}

/// Parses comma-separated joint values; the error names the value at fault.
pub fn parse_joints(values: &[String]) -> anyhow::Result<Vec<f64>> {
    values
        .iter()
        .enumerate()
        .map(|(i, text)| {
            let text = text.trim();
            text.parse::<f64>()
                .with_context(|| format!("--joints: value {} ({text:?}) is not a number", i + 1))
        })
        .collect()
}

/// Checks the joint vector against the model (count, finite values, and limits unless told not
/// to) and returns it as an array of the robot's size.
fn checked<const N: usize>(
    tree: &KinematicTree,
    q: &[f64],
    ignore_limits: bool,
) -> anyhow::Result<[f64; N]> {
    if ignore_limits {
        tree.check_joint_vector(q)?;
    } else {
        tree.check_limits(q)?;
    }
    q.try_into()
        .with_context(|| format!("{} needs {N} joint values", tree.name()))
}

pub fn fk(args: &FkArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let q = parse_joints(&args.joints)?;
    let text = match args.robot {
        RobotKind::Xarm6 => {
            let arm = match &args.urdf {
                Some(path) => XArm6::from_urdf_file(path)?,
                None => XArm6::builtin()?,
            };
            let q = XArm6Joints(checked(arm.tree(), &q, args.ignore_limits)?);
            let pose = arm.flange_pose(&q)?;
            let t = pose.translation();
            let r = pose.quaternion();
            serde_json::to_string_pretty(&FlangePoseJson {
                position: [t.x, t.y, t.z],
                rpy: pose.rpy().to_array(),
                quaternion: [r.w, r.i, r.j, r.k],
            })?
        }
        RobotKind::AllegroRight | RobotKind::AllegroLeft => {
            let side = if args.robot == RobotKind::AllegroRight {
                HandSide::Right
            } else {
                HandSide::Left
            };
            let hand = match &args.urdf {
                Some(path) => AllegroHand::from_urdf_file(side, path)?,
                None => AllegroHand::builtin(side)?,
            };
            let q = AllegroJoints(checked(hand.tree(), &q, args.ignore_limits)?);
            let tips = hand.fingertips(&q)?;
            serde_json::to_string_pretty(&serde_json::json!({ "fingertips": tips }))?
        }
    };
    writeln!(out, "{text}")?;
    Ok(())
}
