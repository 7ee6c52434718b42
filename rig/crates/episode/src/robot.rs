//! What a robot's control loop (teleop, replay, the robot demonstrator) hands the episode
//! recorder: the actions sent and the states measured, stamped with host time.

use std::time::Instant;

use nalgebra::Isometry3;
use retarget::robots::AllegroJoints;

use crate::{
    ActionRecord, ArmStateRecord, EpisodeError, EpisodeWriter, EventRecord, HandStateRecord,
    PoseRecord, Topic,
};

/// What the loop hands the episode recorder (`rig record teleop`), stamped with host time.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotRecord {
    /// The action actually sent: the servo target (as the flange pose, R's wrist) and the hand
    /// targets in force.
    Action {
        at: Instant,
        flange: Isometry3<f64>,
        hand: AllegroJoints,
        /// The workspace limits changed the target.
        clamped: bool,
    },
    /// The arm's measured state (one per report packet).
    Arm {
        at: Instant,
        joints: [f64; 6],
        tcp: Isometry3<f64>,
    },
    /// The hand's measured joints (when a loop cycle sees a new PD cycle).
    Hand {
        at: Instant,
        positions: AllegroJoints,
        velocities: [f64; 16],
    },
    /// A watchdog, the deadman, the e-stop.
    Event { at: Instant, text: String },
}

impl EpisodeWriter {
    /// Writes the robot records that have arrived into the episode (teleop, replay).
    pub fn write_robot(
        &mut self,
        robot: &std::sync::mpsc::Receiver<RobotRecord>,
        origin: Instant,
    ) -> Result<(), EpisodeError> {
        while let Ok(record) = robot.try_recv() {
            self.write_record(record, origin)?;
        }
        Ok(())
    }

    /// Writes one robot record into the episode, `origin` being the episode's t = 0.
    pub fn write_record(
        &mut self,
        record: RobotRecord,
        origin: Instant,
    ) -> Result<(), EpisodeError> {
        let t = |at: Instant| at.saturating_duration_since(origin).as_secs_f64();
        match record {
            RobotRecord::Action {
                at,
                flange,
                hand,
                clamped,
            } => self.write(
                Topic::Action,
                t(at),
                &ActionRecord {
                    t: t(at),
                    wrist: PoseRecord::from_isometry(&flange),
                    hand: hand.0.to_vec(),
                    clamped,
                },
            )?,
            RobotRecord::Arm { at, joints, tcp } => self.write(
                Topic::ArmState,
                t(at),
                &ArmStateRecord {
                    t: t(at),
                    joints,
                    tcp: PoseRecord::from_isometry(&tcp),
                },
            )?,
            RobotRecord::Hand {
                at,
                positions,
                velocities,
            } => self.write(
                Topic::HandState,
                t(at),
                &HandStateRecord {
                    t: t(at),
                    positions: positions.0.to_vec(),
                    velocities: velocities.to_vec(),
                },
            )?,
            RobotRecord::Event { at, text } => {
                self.write(Topic::Event, t(at), &EventRecord { t: t(at), text })?
            }
        }
        Ok(())
    }
}
