//! Teleoperation: glove samples → wrist mapping + hand retargeting → safety layer → xArm6 servo
//! Cartesian streaming (interpolated between glove samples) and Allegro joint targets (the PD
//! loop runs in the hand driver). Watchdogs: a glove stream older than `glove_timeout` pauses
//! the arm and holds the hand; an e-stop stops both from any state.
//!
//! The wrist mapping is relative, with a clutch: when teleop engages, the current TCP pose is
//! tied to the current human wrist pose, and from then on the TCP follows the human wrist's
//! motion (scaled) in the arm's base frame, so engaging never jumps.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::glove::{GloveReceiver, GloveSample};
use drivers::hand::Hand;
use drivers::pacer::{LoopPacer, LoopStats, SystemClock};
use drivers::safety::SafeArm;
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion};
use retarget::geometry::{ArmBase, Pelvis, Tcp, Transform, Wrist};
use retarget::hand::canonical_to_wrist;
use retarget::retargeting::{IkConfig, Retargeter, RetargeterConfig};
use retarget::robots::{AllegroHand, AllegroJoints, HandSide};

/// Settings of the teleop loop.
#[derive(Debug, Clone)]
pub struct TeleopConfig {
    /// Arm streaming rate, Hz (100–250).
    pub rate_hz: f64,
    pub side: HandSide,
    pub retargeter: RetargeterConfig,
    /// Human wrist displacement → TCP displacement.
    pub motion_scale: f64,
    /// The pelvis frame's axes in the arm's base frame (the teleoperator faces the robot's +x
    /// when this is the identity).
    pub base_from_pelvis: UnitQuaternion<f64>,
    /// A glove sample older than this pauses the arm and holds the hand.
    pub glove_timeout: Duration,
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 250.0,
            side: HandSide::Right,
            retargeter: RetargeterConfig::Fingertip(IkConfig::default()),
            motion_scale: 1.0,
            base_from_pelvis: UnitQuaternion::identity(),
            glove_timeout: Duration::from_millis(100),
        }
    }
}

/// The clutch: ties a human wrist pose to a TCP pose when engaged.
#[derive(Debug, Clone, Copy)]
pub struct WristMapping {
    base_from_pelvis: UnitQuaternion<f64>,
    scale: f64,
    /// Human wrist (in the base frame's axes) and TCP at the moment of engaging.
    anchor: Option<(Isometry3<f64>, Isometry3<f64>)>,
    /// The human wrist frame → the robot wrist frame's axes (the Allegro palm's).
    wrist_axes: Rotation3<f64>,
}

impl WristMapping {
    pub fn new(config: &TeleopConfig) -> Self {
        Self {
            base_from_pelvis: config.base_from_pelvis,
            scale: config.motion_scale,
            anchor: None,
            wrist_axes: canonical_to_wrist(config.side).rotation(),
        }
    }

    /// The human wrist with the robot wrist's axes, rotated into the base frame's orientation.
    fn human(&self, wrist: &Transform<Pelvis, Wrist>) -> Isometry3<f64> {
        let w = wrist.isometry();
        let rotation = self.base_from_pelvis
            * w.rotation
            * UnitQuaternion::from_rotation_matrix(&self.wrist_axes);
        let position = self.base_from_pelvis * w.translation.vector;
        Isometry3::from_parts(Translation3::from(position), rotation)
    }

    /// Engages the clutch at the current human wrist and TCP.
    pub fn engage(&mut self, wrist: &Transform<Pelvis, Wrist>, tcp: &Transform<ArmBase, Tcp>) {
        self.anchor = Some((self.human(wrist), *tcp.isometry()));
    }

    pub fn disengage(&mut self) {
        self.anchor = None;
    }

    pub fn engaged(&self) -> bool {
        self.anchor.is_some()
    }

    /// The TCP target for a human wrist pose, `None` while disengaged.
    pub fn target(&self, wrist: &Transform<Pelvis, Wrist>) -> Option<Transform<ArmBase, Tcp>> {
        let (human0, tcp0) = self.anchor?;
        let human = self.human(wrist);
        let position = tcp0.translation.vector
            + (human.translation.vector - human0.translation.vector) * self.scale;
        let rotation = human.rotation * human0.rotation.inverse() * tcp0.rotation;
        Some(Transform::from_isometry(Isometry3::from_parts(
            Translation3::from(position),
            rotation,
        )))
    }
}

/// Interpolates between two wrist poses.
fn lerp_pose(
    a: &Transform<Pelvis, Wrist>,
    b: &Transform<Pelvis, Wrist>,
    s: f64,
) -> Transform<Pelvis, Wrist> {
    let (a, b) = (a.isometry(), b.isometry());
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a.rotation.slerp(&b.rotation, s);
    Transform::from_isometry(Isometry3::from_parts(Translation3::from(t), r))
}

/// What a run measured.
#[derive(Debug, Clone)]
pub struct TeleopReport {
    pub loop_stats: LoopStats,
    /// Glove samples used.
    pub samples: u64,
    /// Times the glove watchdog paused the arm.
    pub glove_timeouts: u64,
    /// Arm commands refused by the safety layer or the controller.
    pub arm_errors: u64,
    pub last_arm_error: Option<String>,
    /// Hand retargeting failures (the previous targets are kept and the failure counted).
    pub retarget_failures: u64,
    /// Per glove sample: when its first servo command and its hand targets went out.
    pub events: Vec<SampleEvent>,
    /// |commanded TCP − measured TCP| at the end of each cycle, m (sampled every 10th cycle).
    pub arm_tracking_errors: Vec<f64>,
    pub stopped_by_estop: bool,
}

/// When one glove sample reached the devices.
#[derive(Debug, Clone, Copy)]
pub struct SampleEvent {
    pub sample_counter: u32,
    pub received: Instant,
    pub servo_sent: Instant,
    pub hand_targets_set: Instant,
    /// When the first Allegro torque frames computed from its targets went out.
    pub torques_sent: Option<Instant>,
}

/// An e-stop that stops both devices from any state.
#[derive(Debug, Clone, Default)]
pub struct EStop(Arc<AtomicBool>);

impl EStop {
    pub fn trigger(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn triggered(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// What the hand worker did with each glove sample.
#[derive(Debug, Default)]
struct HandLog {
    /// (sample counter, when the targets were set, the targets applied).
    set: Vec<(u32, Instant, AllegroJoints)>,
    failures: u64,
    fatal: Option<String>,
}

/// Retargets every glove sample as it arrives and sets the hand's targets (the hand's own PD
/// loop runs at 333 Hz in its driver): the hand does not wait for the arm's loop tick.
fn hand_worker(
    runtime: &tokio::runtime::Handle,
    config: &TeleopConfig,
    hand: &dyn Hand,
    glove: &GloveReceiver,
    stop: &AtomicBool,
    log: &Mutex<HandLog>,
) {
    let lock = || log.lock().unwrap_or_else(|p| p.into_inner());
    let mut retargeter: Box<dyn Retargeter> = match AllegroHand::builtin(config.side)
        .map_err(anyhow::Error::from)
        .and_then(|m| config.retargeter.build(m).map_err(anyhow::Error::from))
    {
        Ok(r) => r,
        Err(e) => {
            lock().fatal = Some(e.to_string());
            return;
        }
    };
    let mut samples = glove.subscribe();
    while !stop.load(Ordering::SeqCst) {
        let next = runtime.block_on(async {
            tokio::time::timeout(Duration::from_millis(20), samples.recv()).await
        });
        let sample = match next {
            Ok(Ok(sample)) => sample,
            Ok(Err(tokio::sync::broadcast::error::RecvError::Lagged(_))) | Err(_) => continue,
            Ok(Err(tokio::sync::broadcast::error::RecvError::Closed)) => break,
        };
        let Some(human) = (match config.side {
            HandSide::Right => sample.right,
            HandSide::Left => sample.left,
        }) else {
            continue;
        };
        match retargeter.retarget(&human.fingers) {
            Ok(out) => match hand.set_targets(&out.joints) {
                Ok(applied) => lock()
                    .set
                    .push((sample.sample_counter, Instant::now(), applied)),
                Err(e) => {
                    lock().fatal = Some(e.to_string());
                    return;
                }
            },
            Err(e) => {
                lock().failures += 1;
                tracing::warn!("{e}; the hand keeps its previous targets");
            }
        }
    }
}

/// Runs teleop for `duration` (or until the e-stop): the arm loop on this thread at the
/// configured rate, the hand retargeted on its own thread as samples arrive.
pub fn run<A: Arm + 'static>(
    runtime: &tokio::runtime::Handle,
    config: &TeleopConfig,
    arm: &SafeArm<A>,
    hand: &dyn Hand,
    glove: &GloveReceiver,
    duration: Duration,
    estop: &EStop,
) -> anyhow::Result<TeleopReport> {
    let stop = AtomicBool::new(false);
    let log = Mutex::new(HandLog::default());
    std::thread::scope(|scope| {
        scope.spawn(|| hand_worker(runtime, config, hand, glove, &stop, &log));
        let result = arm_loop(runtime, config, arm, hand, glove, duration, estop, &log);
        stop.store(true, Ordering::SeqCst);
        result
    })
}

#[allow(clippy::too_many_arguments)]
fn arm_loop<A: Arm + 'static>(
    runtime: &tokio::runtime::Handle,
    config: &TeleopConfig,
    arm: &SafeArm<A>,
    hand: &dyn Hand,
    glove: &GloveReceiver,
    duration: Duration,
    estop: &EStop,
    log: &Mutex<HandLog>,
) -> anyhow::Result<TeleopReport> {
    let lock = || log.lock().unwrap_or_else(|p| p.into_inner());
    let mut mapping = WristMapping::new(config);
    let mut pacer = LoopPacer::new(
        config.rate_hz,
        SystemClock {
            spin: Duration::from_micros(100),
        },
    )?;
    let mut report = TeleopReport {
        loop_stats: pacer.stats(),
        samples: 0,
        glove_timeouts: 0,
        arm_errors: 0,
        last_arm_error: None,
        retarget_failures: 0,
        events: Vec::new(),
        arm_tracking_errors: Vec::new(),
        stopped_by_estop: false,
    };

    // Servo mode, armed from the current pose.
    runtime.block_on(async {
        arm.set_mode(ArmMode::Servo).await?;
        arm.set_state(ArmStateCommand::Run).await?;
        arm.arm_streaming().await
    })?;

    let started = Instant::now();
    let mut previous: Option<GloveSample> = None;
    let mut latest: Option<GloveSample> = None;
    let mut paused = false;
    let mut cycle = 0u64;
    // Hand targets waiting for their first PD cycle, and when that cycle's torques went out.
    let mut seen_hand = 0usize;
    let mut pending: VecDeque<(u32, AllegroJoints)> = VecDeque::new();
    let mut torque_times: HashMap<u32, Instant> = HashMap::new();
    let glove_period = Duration::from_secs_f64(1.0 / 120.0);
    while started.elapsed() < duration {
        let now = pacer.wait();
        cycle += 1;
        if estop.triggered() {
            report.stopped_by_estop = true;
            break;
        }
        {
            let log = lock();
            if let Some(fatal) = &log.fatal {
                anyhow::bail!("{fatal}");
            }
            pending.extend(log.set[seen_hand..].iter().map(|(c, _, q)| (*c, *q)));
            seen_hand = log.set.len();
        }
        if let Some(state) = hand.state() {
            while let Some((counter, targets)) = pending.front() {
                if state.targets == *targets {
                    torque_times.insert(*counter, state.torques_sent);
                    pending.pop_front();
                } else if pending.len() > 1 {
                    // Superseded before a PD cycle used it.
                    pending.pop_front();
                } else {
                    break;
                }
            }
        }
        let mut fresh = None;
        if let Some(sample) = glove.latest()
            && latest.is_none_or(|l| l.sample_counter != sample.sample_counter)
        {
            previous = latest;
            latest = Some(sample);
            fresh = Some(sample);
        }
        let Some(current) = latest else {
            continue;
        };
        let Some(human) = (match config.side {
            HandSide::Right => current.right,
            HandSide::Left => current.left,
        }) else {
            continue;
        };

        // The glove watchdog.
        if now.saturating_duration_since(current.received) > config.glove_timeout {
            if !paused {
                paused = true;
                report.glove_timeouts += 1;
                arm.disarm_streaming();
                if let Err(e) = runtime.block_on(arm.set_state(ArmStateCommand::Pause)) {
                    report.arm_errors += 1;
                    report.last_arm_error = Some(e.to_string());
                }
                tracing::warn!(
                    "glove stream silent for more than {:?}: arm paused, hand holding",
                    config.glove_timeout
                );
            }
            continue;
        }
        if paused {
            // The stream is back: re-arm from the current pose and re-engage the clutch.
            runtime.block_on(arm.arm_streaming())?;
            mapping.disengage();
            paused = false;
        }
        if !mapping.engaged() {
            let tcp = runtime.block_on(arm.tcp_pose())?;
            mapping.engage(&human.wrist, &tcp);
        }
        if fresh.is_some() {
            report.samples += 1;
        }

        // Between glove samples the wrist moves from the previous sample toward the latest over
        // one glove period.
        let wrist = match previous.and_then(|p| match config.side {
            HandSide::Right => p.right,
            HandSide::Left => p.left,
        }) {
            Some(prev) => {
                let s = (now
                    .saturating_duration_since(current.received)
                    .as_secs_f64()
                    / glove_period.as_secs_f64())
                .clamp(0.0, 1.0);
                lerp_pose(&prev.wrist, &human.wrist, s)
            }
            None => human.wrist,
        };
        let Some(target) = mapping.target(&wrist) else {
            continue;
        };
        let sent = pacer.section("servo", |_| runtime.block_on(arm.servo_cartesian(&target)));
        let servo_sent = Instant::now();
        if let Err(e) = sent {
            report.arm_errors += 1;
            report.last_arm_error = Some(e.to_string());
        }
        if let Some(sample) = fresh {
            report.events.push(SampleEvent {
                sample_counter: sample.sample_counter,
                received: sample.received,
                servo_sent,
                hand_targets_set: servo_sent,
                torques_sent: None,
            });
        }
        if cycle.is_multiple_of(10)
            && let Some(state) = arm.latest_state()
        {
            report
                .arm_tracking_errors
                .push((state.tcp.translation() - target.translation()).norm());
        }
    }
    if report.stopped_by_estop {
        emergency_stop(runtime, arm, hand);
    } else {
        arm.disarm_streaming();
    }
    let log = lock();
    let set_times: HashMap<u32, Instant> = log.set.iter().map(|(c, t, _)| (*c, *t)).collect();
    for e in &mut report.events {
        if let Some(t) = set_times.get(&e.sample_counter) {
            e.hand_targets_set = *t;
        }
        e.torques_sent = torque_times.get(&e.sample_counter).copied();
    }
    report.retarget_failures = log.failures;
    report.loop_stats = pacer.stats();
    Ok(report)
}

/// Stops the arm (state 4) and switches the hand off, whatever state they are in.
pub fn emergency_stop<A: Arm + 'static>(
    runtime: &tokio::runtime::Handle,
    arm: &SafeArm<A>,
    hand: &dyn Hand,
) {
    if let Err(e) = runtime.block_on(arm.stop()) {
        tracing::error!("e-stop: the arm did not confirm the stop: {e}");
    }
    if let Err(e) = hand.shutdown() {
        tracing::error!("e-stop: the hand did not confirm the shutdown: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use retarget::geometry::Rpy;

    #[test]
    fn the_clutch_engages_without_a_jump_and_follows_relative_motion() {
        let config = TeleopConfig::default();
        let mut mapping = WristMapping::new(&config);
        let wrist: Transform<Pelvis, Wrist> =
            Transform::from_rpy(Vector3::new(0.35, -0.2, 0.1), Rpy::new(0.3, 0.0, 1.6));
        let tcp: Transform<ArmBase, Tcp> =
            Transform::from_rpy(Vector3::new(0.4, 0.0, 0.3), Rpy::new(3.1, 0.0, 0.0));
        assert!(mapping.target(&wrist).is_none());
        mapping.engage(&wrist, &tcp);
        let at_engage = mapping.target(&wrist).unwrap_or_else(|| panic!("engaged"));
        let (dp, dr) = at_engage.distance_to(&tcp);
        assert!(dp < 1e-12 && dr < 1e-9);
        let moved: Transform<Pelvis, Wrist> = Transform::from_parts(
            wrist.translation() + Vector3::new(0.01, 0.02, -0.03),
            wrist.quaternion(),
        );
        let target = mapping.target(&moved).unwrap_or_else(|| panic!("engaged"));
        let delta = target.translation() - tcp.translation();
        assert!((delta - Vector3::new(0.01, 0.02, -0.03)).norm() < 1e-12);
        assert!(
            target.distance_to(&tcp).1 < 1e-9,
            "a pure translation keeps the orientation"
        );
    }
}
