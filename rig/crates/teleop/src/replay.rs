//! Replay of a robot trajectory R (25 channels per frame: wrist pose in the arm base frame, 16
//! Allegro joints) on the arm and hand.
//!
//! Pre-flight over the whole trajectory before anything moves: IK of every wrist target within the
//! joint limits (less the safety margin), joint speeds at the replay speed, the workspace box, the
//! hand's joint limits; any failure names the frame and the joint or axis. Then a slow approach
//! move (mode 0) to the first pose, time-parametrised servo streaming at 250 Hz interpolating the
//! IK solutions, hand targets at the trajectory's rate, and tracking monitored every cycle: a
//! deviation beyond the threshold stops the arm. The e-stop (Ctrl-C in `rig replay`) stops the
//! arm and switches the hand off, during the approach or the streaming.
//!
//! Motion only on fresh, expected state: every cycle first asks the safety layer for the arm's
//! state ([`SafeArm::check_state`]); reports older than `max_state_age` (100 ms), non-finite
//! reports (dropped by the driver, so the state ages), a stop, pause or reset by someone else end
//! the replay with the arm stopped, the hand holding its targets, and an error naming the lost
//! stream, not a joint deviation measured on stale state. A stop during the approach aborts it;
//! nothing re-arms an arm someone else stopped.
//!
//! [`preflight`] runs each frame through the checks of a `FrameChecks` (workspace, IK, joint
//! margins, joint speeds, hand joints); [`execute`] is a `Replay`: the approach, then the
//! streaming loop with its tracking check, servo command and hand frame steps.

use std::path::Path;
use std::sync::mpsc::Sender;
use std::time::Duration;

use drivers::arm::{Arm, ArmError, ArmMode, ArmStateCommand};
use drivers::hand::Hand;
use drivers::lockstep::PacerClock;
use drivers::pacer::LoopPacer;
use drivers::safety::{SafeArm, SafetyConfig};
use retarget::geometry::{ArmBase, Flange, Transform};
use retarget::repr::{ChannelMatrix, FrameRecord, RobotActionFrame, Trajectory};
use retarget::robots::{AllegroHand, AllegroJoints, HandSide, IkOptions, XArm6, XArm6Joints};
use serde::{Deserialize, Serialize};

use episode::RobotRecord;

use crate::session::{EStop, StateLog, emergency_stop};
use crate::{Error, Result};

/// The file form of an R trajectory: rows of 25 channels (see [`RobotActionFrame`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryFile {
    pub rate_hz: f64,
    /// The channel names, in order (checked when present).
    #[serde(default)]
    pub channels: Vec<String>,
    pub frames: Vec<Vec<f32>>,
}

impl TrajectoryFile {
    pub fn from_trajectory(t: &Trajectory<RobotActionFrame>) -> Result<Self> {
        let m = t.to_matrix()?;
        Ok(Self {
            rate_hz: t.rate_hz(),
            channels: RobotActionFrame::channel_names(),
            frames: (0..m.frames()).map(|i| m.row(i).to_vec()).collect(),
        })
    }

    pub fn load(path: &Path) -> Result<Trajectory<RobotActionFrame>> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::ReadTrajectory {
            path: path.to_owned(),
            source,
        })?;
        let file: TrajectoryFile =
            serde_json::from_str(&text).map_err(|source| Error::NotATrajectory {
                path: path.to_owned(),
                source,
            })?;
        if !file.channels.is_empty() && file.channels != RobotActionFrame::channel_names() {
            return Err(Error::TrajectoryChannels {
                path: path.to_owned(),
            });
        }
        if let Some((i, row)) = file
            .frames
            .iter()
            .enumerate()
            .find(|(_, r)| r.len() != RobotActionFrame::CHANNELS)
        {
            return Err(Error::FrameChannels {
                path: path.to_owned(),
                frame: i,
                found: row.len(),
            });
        }
        let data: Vec<f32> = file.frames.iter().flatten().copied().collect();
        let matrix = ChannelMatrix::new(file.frames.len(), RobotActionFrame::CHANNELS, data)?;
        Trajectory::from_matrix(&matrix, file.rate_hz).map_err(|source| Error::InTrajectory {
            path: path.to_owned(),
            source: Box::new(source),
        })
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        std::fs::write(path, serde_json::to_string(self)?).map_err(|source| {
            Error::WriteTrajectory {
                path: path.to_owned(),
                source,
            }
        })
    }
}

/// Replay settings.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// 1 plays at the recorded rate; 0.5 at half speed.
    pub speed: f64,
    pub stream_hz: f64,
    pub safety: SafetyConfig,
    /// Speed of the approach move to the first pose, rad/s.
    pub approach_speed: f64,
    /// A measured joint further than this from its command stops the replay, rad.
    pub abort_deviation: f64,
}

impl ReplayConfig {
    /// Checks every number before anything is opened, naming the flag or the setting.
    pub fn validate(&self) -> Result<()> {
        if !(self.speed.is_finite() && self.speed > 0.0 && self.speed <= 10.0) {
            return Err(Error::ReplaySpeed { speed: self.speed });
        }
        if !(50.0..=1000.0).contains(&self.stream_hz) {
            return Err(Error::StreamRate { hz: self.stream_hz });
        }
        if !(self.approach_speed > 0.0 && self.approach_speed <= self.safety.max_joint_speed) {
            return Err(Error::ApproachSpeed {
                speed: self.approach_speed,
                max: self.safety.max_joint_speed,
            });
        }
        if !(self.abort_deviation > 0.0 && self.abort_deviation <= 1.0) {
            return Err(Error::AbortDeviation {
                threshold: self.abort_deviation,
            });
        }
        Ok(())
    }
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            speed: 1.0,
            stream_hz: 250.0,
            safety: SafetyConfig::default(),
            approach_speed: 0.3,
            abort_deviation: 0.1,
        }
    }
}

/// The pre-flight's result: the arm joints of every frame.
#[derive(Debug, Clone)]
pub struct Plan {
    pub rate_hz: f64,
    pub arm: Vec<XArm6Joints>,
    pub hand: Vec<AllegroJoints>,
    /// The largest joint speed at the replay speed, rad/s.
    pub peak_joint_speed: f64,
}

/// How far past a hand joint's limit a value may read and still count as at the limit, rad: an
/// f32's rounding at the Allegro's largest limits (≈ 1.2e-7) with room to spare.
const F32_ROUNDING: f64 = 1e-6;

/// Checks the whole trajectory and solves the IK of every wrist target, seeded from `seed` (the
/// arm's current joints). Errors name the frame and the joint or axis.
pub fn preflight(
    trajectory: &Trajectory<RobotActionFrame>,
    seed: &XArm6Joints,
    config: &ReplayConfig,
) -> Result<Plan> {
    if trajectory.is_empty() {
        return Err(Error::EmptyTrajectory);
    }
    config.validate()?;
    let checks = FrameChecks {
        arm: XArm6::builtin()?,
        hand: AllegroHand::builtin(HandSide::Right)?,
        config,
        dt: 1.0 / (trajectory.rate_hz() * config.speed),
    };
    let mut plan = Plan {
        rate_hz: trajectory.rate_hz(),
        arm: Vec::with_capacity(trajectory.len()),
        hand: Vec::with_capacity(trajectory.len()),
        peak_joint_speed: 0.0,
    };
    let mut q = *seed;
    for (k, frame) in trajectory.frames().iter().enumerate() {
        checks.workspace(k, frame)?;
        let solved = checks.solve(k, frame, &q)?;
        checks.joint_margins(k, &solved)?;
        if k > 0 {
            checks.joint_speeds(k, &solved, &q, &mut plan.peak_joint_speed)?;
        }
        let hand_joints = checks.hand_joints(k, frame)?;
        plan.arm.push(solved);
        plan.hand.push(hand_joints);
        q = solved;
    }
    Ok(plan)
}

/// What the pre-flight checks each frame against: the models, the limits, the time between
/// frames.
struct FrameChecks<'a> {
    arm: XArm6,
    hand: AllegroHand,
    config: &'a ReplayConfig,
    /// The time from one frame to the next at the replay speed, s.
    dt: f64,
}

impl FrameChecks<'_> {
    /// The wrist inside the safety layer's workspace box, each axis.
    fn workspace(&self, k: usize, frame: &RobotActionFrame) -> Result<()> {
        let ws = self.config.safety.workspace;
        let p = frame.wrist.translation();
        for (i, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
            if !(ws.min[i]..=ws.max[i]).contains(&p[i]) {
                return Err(Error::OutsideWorkspace {
                    frame: k,
                    axis,
                    value: p[i],
                    min: ws.min[i],
                    max: ws.max[i],
                });
            }
        }
        Ok(())
    }

    /// The IK of the wrist target seeded from the previous frame's joints `q`; unreachable, it
    /// names the joint that was closest to its limit in the previous frame.
    fn solve(&self, k: usize, frame: &RobotActionFrame, q: &XArm6Joints) -> Result<XArm6Joints> {
        let target: Transform<ArmBase, Flange> = frame.wrist.relabel();
        let cause = match self
            .arm
            .inverse_kinematics(&target, q, &IkOptions::default())
        {
            Ok(solved) => return Ok(solved),
            Err(e) => Box::new(e),
        };
        // Name the joint closest to its limit in the last solved frame: the one the
        // trajectory was driving into its limit.
        let closest = self
            .arm
            .tree()
            .actuated_joints()
            .zip(q.0)
            .filter_map(|(j, v)| {
                j.limits()
                    .map(|l| (j.name(), v, (v - l.lower).min(l.upper - v)))
            })
            .min_by(|a, b| a.2.total_cmp(&b.2));
        Err(match closest {
            Some((name, value, room)) if k > 0 => Error::UnreachableNearLimit {
                frame: k,
                cause,
                joint: name.to_owned(),
                value,
                room,
            },
            _ => Error::Unreachable { frame: k, cause },
        })
    }

    /// Every solved joint at least the safety margin inside its limits.
    fn joint_margins(&self, k: usize, solved: &XArm6Joints) -> Result<()> {
        let margin = self.config.safety.joint_margin;
        for (joint, v) in self.arm.tree().actuated_joints().zip(solved.0) {
            if let Some(l) = joint.limits()
                && !(l.lower + margin..=l.upper - margin).contains(&v)
            {
                return Err(Error::JointMargin {
                    frame: k,
                    joint: joint.name().to_owned(),
                    value: v,
                    margin,
                    lower: l.lower,
                    upper: l.upper,
                });
            }
        }
        Ok(())
    }

    /// The joint speeds from the previous frame's joints `q` within the safety layer's limit at
    /// the replay speed; `peak` keeps the largest seen.
    fn joint_speeds(
        &self,
        k: usize,
        solved: &XArm6Joints,
        q: &XArm6Joints,
        peak: &mut f64,
    ) -> Result<()> {
        let limit = self.config.safety.max_joint_speed;
        for (i, (a, b)) in solved.0.iter().zip(q.0).enumerate() {
            let speed = (a - b).abs() / self.dt;
            *peak = peak.max(speed);
            if !(speed <= limit && speed.is_finite()) {
                return Err(Error::JointSpeed {
                    frame: k,
                    joint: XArm6::JOINT_NAMES[i],
                    speed,
                    limit,
                    replay_speed: self.config.speed,
                });
            }
        }
        Ok(())
    }

    /// The frame's hand joints within the hand's limits, snapped onto a limit they pass by no
    /// more than an f32's rounding.
    fn hand_joints(&self, k: usize, frame: &RobotActionFrame) -> Result<AllegroJoints> {
        // An R file holds f32: a hand joint the retargeter put at its limit reads back up to
        // half an f32 step past it. That much is snapped onto the limit; more is refused.
        let hand_joints = AllegroJoints(
            self.hand
                .tree()
                .clamped(&frame.hand.0)?
                .try_into()
                .map_err(|_| Error::HandJointCount { frame: k })?,
        );
        if hand_joints
            .0
            .iter()
            .zip(frame.hand.0)
            .any(|(a, b)| (a - b).abs() > F32_ROUNDING)
        {
            self.hand
                .check_limits(&frame.hand)
                .map_err(|source| Error::HandLimits {
                    frame: k,
                    source: Box::new(source),
                })?;
        }
        Ok(hand_joints)
    }
}

/// What a replay measured.
#[derive(Debug, Clone)]
pub struct ReplayReport {
    pub frames: usize,
    pub approach: Duration,
    pub duration: Duration,
    /// |measured − commanded| arm joints, rad.
    pub arm_rms: f64,
    pub arm_max: f64,
    /// |measured − target| hand joints at the end of each frame, rad.
    pub hand_rms: f64,
    pub loop_summary: String,
}

fn interpolate(a: &XArm6Joints, b: &XArm6Joints, s: f64) -> XArm6Joints {
    XArm6Joints(std::array::from_fn(|i| a.0[i] + s * (b.0[i] - a.0[i])))
}

/// Executes a checked plan on the arm and hand. With `record`, every command sent (as R: the
/// flange of the commanded joints and the hand targets), the measured arm and hand and the
/// events (approach, abort) go there as they happen. Once `estop` is triggered the arm is
/// stopped and the hand switched off, and the replay ends with an error saying where.
pub fn execute<A: Arm + 'static>(
    runtime: &tokio::runtime::Handle,
    plan: &Plan,
    config: &ReplayConfig,
    arm: &SafeArm<A>,
    hand: &dyn Hand,
    record: Option<&Sender<RobotRecord>>,
    estop: &EStop,
) -> Result<ReplayReport> {
    let mut replay = Replay {
        runtime,
        plan,
        config,
        arm,
        hand,
        record,
        estop,
        kinematics: XArm6::builtin()?,
        states: StateLog::default(),
    };
    let approach = replay.approach()?;
    replay.stream(approach)
}

/// One replay: the plan, the devices, the recorder and the e-stop.
struct Replay<'a, A: Arm + 'static> {
    runtime: &'a tokio::runtime::Handle,
    plan: &'a Plan,
    config: &'a ReplayConfig,
    arm: &'a SafeArm<A>,
    hand: &'a dyn Hand,
    record: Option<&'a Sender<RobotRecord>>,
    estop: &'a EStop,
    kinematics: XArm6,
    states: StateLog,
}

/// The streaming's tracking sums: measured against commanded arm joints, measured against
/// target hand joints.
#[derive(Debug, Default)]
struct Tracking {
    squared: f64,
    count: usize,
    worst: f64,
    hand_squared: f64,
    hand_count: usize,
}

impl<'a, A: Arm + 'static> Replay<'a, A> {
    /// Sends `text` to the recorder as an event, when recording.
    fn event(&self, text: String) {
        if let Some(r) = self.record {
            let _ = r.send(RobotRecord::Event {
                at: self.arm.clock().now(),
                text,
            });
        }
    }

    /// The e-stop's end of the replay: the arm stopped, the hand off, the `error` saying where
    /// (recorded as an event).
    fn stopped(&self, error: Error) -> Error {
        emergency_stop(self.runtime, self.arm, self.hand);
        self.event(error.to_string());
        error
    }

    /// A lost state stream or command port at frame `k`: the arm stopped (if it is not already),
    /// the hand left holding its targets, the error giving the reason.
    fn lost(&self, k: usize, cause: ArmError) -> Error {
        if let Err(stop) = self.runtime.block_on(self.arm.stop()) {
            tracing::error!("the arm did not confirm the stop: {stop}");
        }
        let error = Error::ReplayLost {
            frame: k,
            frames: self.plan.arm.len(),
            cause,
        };
        self.event(error.to_string());
        error
    }

    /// Approaches the first pose slowly with a queued move, arms servo streaming there and
    /// sets the hand's first targets. Returns how long that took.
    fn approach(&self) -> Result<Duration> {
        let (arm, config, estop) = (self.arm, self.config, self.estop);
        let first = self.plan.arm[0];
        let clock = arm.clock();
        let started = clock.now();
        // On the machine's clock whatever the arm's: a flag polled, not a wait of the replay.
        let estop_pressed = async {
            while !estop.triggered() {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        };
        // A stop, pause or error meanwhile (by anyone but us) ends the approach: nothing after
        // it sets a mode or a state again.
        let approached = self
            .runtime
            .block_on(async {
                arm.wait_for_state().await?;
                arm.set_mode(ArmMode::Position).await?;
                arm.set_state(ArmStateCommand::Run).await?;
                arm.move_joints(&first, config.approach_speed, 2.0).await?;
                tokio::select! {
                    idle = arm.wait_until_idle(Duration::from_secs(60)) => idle?,
                    () = estop_pressed => return Ok(false),
                }
                arm.set_mode(ArmMode::Servo).await?;
                arm.set_state(ArmStateCommand::Run).await?;
                arm.arm_streaming().await?;
                Ok::<bool, ArmError>(true)
            })
            .map_err(|cause| {
                let error = Error::ReplayApproachAborted { cause };
                self.event(error.to_string());
                error
            })?;
        if !approached {
            return Err(self.stopped(Error::EStopDuringApproach));
        }
        self.hand.set_targets(&self.plan.hand[0])?;
        let approach = clock.now().saturating_duration_since(started);
        self.event(format!(
            "approached the first pose in {:.2} s; streaming {} frames",
            approach.as_secs_f64(),
            self.plan.arm.len()
        ));
        Ok(approach)
    }

    /// Streams the plan's joints interpolated at the stream rate, to its last frame, each cycle
    /// on fresh state and within the tracking limit.
    fn stream(&mut self, approach: Duration) -> Result<ReplayReport> {
        let (plan, config) = (self.plan, self.config);
        let frames = plan.arm.len();
        let clock = self.arm.clock();
        let mut pacer = LoopPacer::new(config.stream_hz, PacerClock::new(clock.clone()))?;
        let total = (frames - 1) as f64 / (plan.rate_hz * config.speed);
        let start = clock.now();
        let mut tracking = Tracking::default();
        let mut last_frame = 0usize;
        let mut previous_command: Option<XArm6Joints> = None;
        let period = 1.0 / config.stream_hz;
        let mut cycle = 0u64;
        loop {
            pacer.wait();
            // Trajectory time advances one period per cycle: after a stall the replay runs late
            // rather than jumping (the safety layer would refuse the jump).
            let t = (cycle as f64 * period).min(total);
            cycle += 1;
            let x = t * plan.rate_hz * config.speed;
            let k = (x.floor() as usize).min(frames - 1);
            if self.estop.triggered() {
                self.arm.disarm_streaming();
                return Err(self.stopped(Error::EStopAtFrame { frame: k, frames }));
            }
            let next = (k + 1).min(frames - 1);
            let command = interpolate(&plan.arm[k], &plan.arm[next], x - k as f64);
            // Fresh, finite, expected state or no command at all.
            let state = self.arm.check_state().map_err(|e| self.lost(k, e))?;
            // Tracking: the state measured now against the previous cycle's command.
            if let Some(previous) = previous_command {
                self.check_tracking(k, &state.joints, &previous, &mut tracking)?;
            }
            self.send(k, &command, last_frame)?;
            previous_command = Some(command);
            if k != last_frame {
                self.next_hand_frame(k, last_frame, &mut tracking)?;
                last_frame = k;
            }
            if t >= total {
                break;
            }
        }
        self.arm.disarm_streaming();
        Ok(ReplayReport {
            frames,
            approach,
            duration: clock.now().saturating_duration_since(start),
            arm_rms: if tracking.count > 0 {
                (tracking.squared / tracking.count as f64).sqrt()
            } else {
                0.0
            },
            arm_max: tracking.worst,
            hand_rms: if tracking.hand_count > 0 {
                (tracking.hand_squared / tracking.hand_count as f64).sqrt()
            } else {
                0.0
            },
            loop_summary: pacer.stats().to_string(),
        })
    }

    /// Adds the measured joints' deviation from the previous command to the sums; a joint
    /// beyond the abort threshold stops the arm and the replay.
    fn check_tracking(
        &self,
        k: usize,
        measured: &XArm6Joints,
        previous: &XArm6Joints,
        tracking: &mut Tracking,
    ) -> Result<()> {
        for (i, (m, c)) in measured.0.iter().zip(previous.0).enumerate() {
            let e = (m - c).abs();
            tracking.worst = tracking.worst.max(e);
            tracking.squared += e * e;
            tracking.count += 1;
            if !(..=self.config.abort_deviation).contains(&e) {
                self.runtime.block_on(self.arm.stop())?;
                let error = Error::TrackingDeviation {
                    frame: k,
                    joint: XArm6::JOINT_NAMES[i],
                    deviation: e,
                    limit: self.config.abort_deviation,
                };
                self.event(error.to_string());
                return Err(error);
            }
        }
        Ok(())
    }

    /// Sends the servo command (a refused or lost one ends the replay) and records it with the
    /// hand targets of `hand_frame` and the newest measured states.
    fn send(&mut self, k: usize, command: &XArm6Joints, hand_frame: usize) -> Result<()> {
        if let Err(e) = self.runtime.block_on(self.arm.servo_joints(command)) {
            return Err(self.lost(k, e));
        }
        if let Some(r) = self.record {
            let _ = r.send(RobotRecord::Action {
                at: self.arm.clock().now(),
                flange: *self.kinematics.flange_pose(command)?.isometry(),
                hand: self.plan.hand[hand_frame],
                clamped: false,
            });
            self.states.send(self.arm, self.hand, r);
        }
        Ok(())
    }

    /// Frame `k` reached: the hand measured against frame `last_frame`'s targets, then given
    /// frame `k`'s.
    fn next_hand_frame(&self, k: usize, last_frame: usize, tracking: &mut Tracking) -> Result<()> {
        if let Some(state) = self.hand.state() {
            for (m, c) in state.positions.0.iter().zip(self.plan.hand[last_frame].0) {
                tracking.hand_squared += (m - c).powi(2);
                tracking.hand_count += 1;
            }
        }
        self.hand.set_targets(&self.plan.hand[k])?;
        Ok(())
    }
}

/// A demonstration trajectory: the arm sweeps J1 and lifts while the hand closes to a grasp and
/// opens again (R at 30 Hz, `seconds` long).
pub fn demo_trajectory(seconds: f64) -> Result<Trajectory<RobotActionFrame>> {
    let arm = XArm6::builtin()?;
    let rate = 30.0;
    let n = (seconds * rate) as usize + 1;
    let home = AllegroJoints::home();
    let mut grasp = home;
    for j in [1, 2, 3, 5, 6, 7, 9, 10, 11] {
        grasp.0[j] += 0.5;
    }
    let mut frames = Vec::with_capacity(n);
    for k in 0..n {
        let s = k as f64 / (n - 1) as f64;
        let bump = (std::f64::consts::PI * s).sin();
        let q = XArm6Joints([
            0.3 * bump,
            -0.3 - 0.15 * bump,
            -1.2 + 0.1 * bump,
            0.0,
            1.5,
            0.0,
        ]);
        let wrist = arm.flange_pose(&q)?.relabel();
        let hand = AllegroJoints(std::array::from_fn(|j| {
            home.0[j] + bump * (grasp.0[j] - home.0[j])
        }));
        frames.push(RobotActionFrame { wrist, hand });
    }
    Ok(Trajectory::new(rate, frames)?)
}
