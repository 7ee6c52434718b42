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

use std::path::Path;
use std::sync::mpsc::Sender;
use std::time::{Duration, Instant};

use anyhow::Context;
use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::hand::Hand;
use drivers::pacer::{LoopPacer, SystemClock};
use drivers::safety::{SafeArm, SafetyConfig};
use retarget::geometry::{ArmBase, Flange, Transform};
use retarget::repr::{ChannelMatrix, FrameRecord, RobotActionFrame, Trajectory};
use retarget::robots::{AllegroHand, AllegroJoints, HandSide, IkOptions, XArm6, XArm6Joints};
use serde::{Deserialize, Serialize};

use episode::RobotRecord;

use crate::session::{EStop, StateLog, emergency_stop};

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
    pub fn from_trajectory(t: &Trajectory<RobotActionFrame>) -> anyhow::Result<Self> {
        let m = t.to_matrix()?;
        Ok(Self {
            rate_hz: t.rate_hz(),
            channels: RobotActionFrame::channel_names(),
            frames: (0..m.frames()).map(|i| m.row(i).to_vec()).collect(),
        })
    }

    pub fn load(path: &Path) -> anyhow::Result<Trajectory<RobotActionFrame>> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let file: TrajectoryFile = serde_json::from_str(&text)
            .with_context(|| format!("{} is not an R trajectory file", path.display()))?;
        if !file.channels.is_empty() && file.channels != RobotActionFrame::channel_names() {
            anyhow::bail!(
                "{}: the channels are not R's 25 channels in order",
                path.display()
            );
        }
        if let Some((i, row)) = file
            .frames
            .iter()
            .enumerate()
            .find(|(_, r)| r.len() != RobotActionFrame::CHANNELS)
        {
            anyhow::bail!(
                "{}: frame {i} has {} channels, R has 25",
                path.display(),
                row.len()
            );
        }
        let data: Vec<f32> = file.frames.iter().flatten().copied().collect();
        let matrix = ChannelMatrix::new(file.frames.len(), RobotActionFrame::CHANNELS, data)?;
        Trajectory::from_matrix(&matrix, file.rate_hz)
            .with_context(|| format!("in {}", path.display()))
    }

    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        std::fs::write(path, serde_json::to_string(self)?)
            .with_context(|| format!("cannot write {}", path.display()))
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
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.speed.is_finite() && self.speed > 0.0 && self.speed <= 10.0,
            "--speed must be in (0, 10] (1 plays at the recorded rate), got {}",
            self.speed
        );
        anyhow::ensure!(
            (50.0..=1000.0).contains(&self.stream_hz),
            "the replay stream rate must be in [50, 1000] Hz, got {}",
            self.stream_hz
        );
        anyhow::ensure!(
            self.approach_speed > 0.0 && self.approach_speed <= self.safety.max_joint_speed,
            "the approach speed must be in (0, {}] rad/s, got {}",
            self.safety.max_joint_speed,
            self.approach_speed
        );
        anyhow::ensure!(
            self.abort_deviation > 0.0 && self.abort_deviation <= 1.0,
            "the tracking abort threshold must be in (0, 1] rad, got {}",
            self.abort_deviation
        );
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
) -> anyhow::Result<Plan> {
    anyhow::ensure!(!trajectory.is_empty(), "the trajectory has no frames");
    config.validate()?;
    let arm = XArm6::builtin()?;
    let hand = AllegroHand::builtin(HandSide::Right)?;
    let margin = config.safety.joint_margin;
    let dt = 1.0 / (trajectory.rate_hz() * config.speed);
    let mut plan = Plan {
        rate_hz: trajectory.rate_hz(),
        arm: Vec::with_capacity(trajectory.len()),
        hand: Vec::with_capacity(trajectory.len()),
        peak_joint_speed: 0.0,
    };
    let mut q = *seed;
    let ws = config.safety.workspace;
    for (k, frame) in trajectory.frames().iter().enumerate() {
        let p = frame.wrist.translation();
        for (i, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
            anyhow::ensure!(
                (ws.min[i]..=ws.max[i]).contains(&p[i]),
                "frame {k}: wrist {axis} = {:.4} m is outside the workspace [{}, {}] m",
                p[i],
                ws.min[i],
                ws.max[i]
            );
        }
        let target: Transform<ArmBase, Flange> = frame.wrist.relabel();
        let solution = arm.inverse_kinematics(&target, &q, &IkOptions::default());
        let solved = match solution {
            Ok(s) => s,
            Err(e) => {
                // Name the joint closest to its limit in the last solved frame: the one the
                // trajectory was driving into its limit.
                let closest = arm
                    .tree()
                    .actuated_joints()
                    .zip(q.0)
                    .filter_map(|(j, v)| {
                        j.limits()
                            .map(|l| (j.name(), v, (v - l.lower).min(l.upper - v)))
                    })
                    .min_by(|a, b| a.2.total_cmp(&b.2));
                match closest {
                    Some((name, v, room)) if k > 0 => anyhow::bail!(
                        "frame {k}: the wrist target is unreachable within the joint limits ({e}); in frame {} joint {name} was at {v:.4} rad, {room:.4} rad from its limit",
                        k - 1
                    ),
                    _ => anyhow::bail!(
                        "frame {k}: the wrist target is unreachable within the joint limits ({e})"
                    ),
                }
            }
        };
        for (joint, v) in arm.tree().actuated_joints().zip(solved.0) {
            if let Some(l) = joint.limits() {
                anyhow::ensure!(
                    (l.lower + margin..=l.upper - margin).contains(&v),
                    "frame {k}: joint {} = {v:.4} rad is within {margin} rad of its limit [{}, {}]",
                    joint.name(),
                    l.lower,
                    l.upper
                );
            }
        }
        if k > 0 {
            for (i, (a, b)) in solved.0.iter().zip(q.0).enumerate() {
                let speed = (a - b).abs() / dt;
                plan.peak_joint_speed = plan.peak_joint_speed.max(speed);
                anyhow::ensure!(
                    speed <= config.safety.max_joint_speed && speed.is_finite(),
                    "frame {k}: joint {} would move at {speed:.3} rad/s (limit {} rad/s at speed {})",
                    XArm6::JOINT_NAMES[i],
                    config.safety.max_joint_speed,
                    config.speed
                );
            }
        }
        // An R file holds f32: a hand joint the retargeter put at its limit reads back up to
        // half an f32 step past it. That much is snapped onto the limit; more is refused.
        let hand_joints = AllegroJoints(
            hand.tree()
                .clamped(&frame.hand.0)?
                .try_into()
                .map_err(|_| anyhow::anyhow!("frame {k}: the hand has 16 joints"))?,
        );
        if hand_joints
            .0
            .iter()
            .zip(frame.hand.0)
            .any(|(a, b)| (a - b).abs() > F32_ROUNDING)
        {
            hand.check_limits(&frame.hand)
                .with_context(|| format!("frame {k}: hand"))?;
        }
        plan.arm.push(solved);
        plan.hand.push(hand_joints);
        q = solved;
    }
    Ok(plan)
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
) -> anyhow::Result<ReplayReport> {
    let event = |text: String| {
        if let Some(r) = record {
            let _ = r.send(RobotRecord::Event {
                at: Instant::now(),
                text,
            });
        }
    };
    let kinematics = XArm6::builtin()?;
    let mut states = StateLog::default();
    // Approach the first pose slowly with a queued move.
    let first = plan.arm[0];
    let started = Instant::now();
    let stopped = |at: &str| -> anyhow::Error {
        emergency_stop(runtime, arm, hand);
        let text = format!("replay stopped by the e-stop {at}: the arm stopped, the hand off");
        event(text.clone());
        anyhow::anyhow!(text)
    };
    let estop_pressed = async {
        while !estop.triggered() {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    };
    // A stop, pause or error meanwhile (by anyone but us) ends the approach: nothing after it
    // sets a mode or a state again.
    let approached = runtime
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
            Ok::<bool, drivers::arm::ArmError>(true)
        })
        .map_err(|e| {
            let text = format!("replay aborted during the approach to the first pose: {e}");
            event(text.clone());
            anyhow::anyhow!(text)
        })?;
    if !approached {
        return Err(stopped("during the approach to the first pose"));
    }
    hand.set_targets(&plan.hand[0])?;
    let approach = started.elapsed();
    event(format!(
        "approached the first pose in {:.2} s; streaming {} frames",
        approach.as_secs_f64(),
        plan.arm.len()
    ));

    let mut pacer = LoopPacer::new(config.stream_hz, SystemClock::default())?;
    let total = (plan.arm.len() - 1) as f64 / (plan.rate_hz * config.speed);
    let start = Instant::now();
    let mut last_frame = 0usize;
    let mut squared = 0.0;
    let mut count = 0usize;
    let mut worst = 0.0f64;
    let mut hand_squared = 0.0;
    let mut hand_count = 0usize;
    let mut previous_command: Option<XArm6Joints> = None;
    let period = 1.0 / config.stream_hz;
    let mut cycle = 0u64;
    // The arm stopped (if it is not already), the hand left holding its targets, the reason.
    let lost = |k: usize, e: &dyn std::fmt::Display| -> anyhow::Error {
        if let Err(stop) = runtime.block_on(arm.stop()) {
            tracing::error!("the arm did not confirm the stop: {stop}");
        }
        let text = format!(
            "replay stopped at frame {k} of {}: {e}; the arm stopped, the hand holding",
            plan.arm.len()
        );
        event(text.clone());
        anyhow::anyhow!(text)
    };
    loop {
        pacer.wait();
        // Trajectory time advances one period per cycle: after a stall the replay runs late
        // rather than jumping (the safety layer would refuse the jump).
        let t = (cycle as f64 * period).min(total);
        cycle += 1;
        let x = t * plan.rate_hz * config.speed;
        let k = (x.floor() as usize).min(plan.arm.len() - 1);
        if estop.triggered() {
            arm.disarm_streaming();
            return Err(stopped(&format!("at frame {k} of {}", plan.arm.len())));
        }
        let next = (k + 1).min(plan.arm.len() - 1);
        let command = interpolate(&plan.arm[k], &plan.arm[next], x - k as f64);
        // Fresh, finite, expected state or no command at all.
        let state = match arm.check_state() {
            Ok(state) => state,
            Err(e) => return Err(lost(k, &e)),
        };
        // Tracking: the state measured now against the previous cycle's command.
        if let Some(previous) = previous_command {
            for (i, (m, c)) in state.joints.0.iter().zip(previous.0).enumerate() {
                let e = (m - c).abs();
                worst = worst.max(e);
                squared += e * e;
                count += 1;
                if !(..=config.abort_deviation).contains(&e) {
                    runtime.block_on(arm.stop())?;
                    let text = format!(
                        "replay stopped at frame {k}: joint {} is {e:.3} rad from its command (limit {} rad)",
                        XArm6::JOINT_NAMES[i],
                        config.abort_deviation
                    );
                    event(text.clone());
                    anyhow::bail!(text);
                }
            }
        }
        if let Err(e) = runtime.block_on(arm.servo_joints(&command)) {
            return Err(lost(k, &e));
        }
        if let Some(r) = record {
            let _ = r.send(RobotRecord::Action {
                at: Instant::now(),
                flange: *kinematics.flange_pose(&command)?.isometry(),
                hand: plan.hand[last_frame],
                clamped: false,
            });
            states.send(arm, hand, r);
        }
        previous_command = Some(command);
        if k != last_frame {
            if let Some(state) = hand.state() {
                for (m, c) in state.positions.0.iter().zip(plan.hand[last_frame].0) {
                    hand_squared += (m - c).powi(2);
                    hand_count += 1;
                }
            }
            hand.set_targets(&plan.hand[k])?;
            last_frame = k;
        }
        if t >= total {
            break;
        }
    }
    arm.disarm_streaming();
    Ok(ReplayReport {
        frames: plan.arm.len(),
        approach,
        duration: start.elapsed(),
        arm_rms: if count > 0 {
            (squared / count as f64).sqrt()
        } else {
            0.0
        },
        arm_max: worst,
        hand_rms: if hand_count > 0 {
            (hand_squared / hand_count as f64).sqrt()
        } else {
            0.0
        },
        loop_summary: pacer.stats().to_string(),
    })
}

/// A demonstration trajectory: the arm sweeps J1 and lifts while the hand closes to a grasp and
/// opens again (R at 30 Hz, `seconds` long).
pub fn demo_trajectory(seconds: f64) -> anyhow::Result<Trajectory<RobotActionFrame>> {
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
