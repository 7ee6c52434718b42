//! Teleoperation: glove samples → wrist mapping + hand retargeting → safety layer → xArm6 servo
//! Cartesian streaming (interpolated between glove samples) and Allegro joint targets (the PD
//! loop runs in the hand driver). Watchdogs: a glove stream older than `glove_timeout` pauses
//! the arm and holds the hand; a released (or silent) deadman switch disengages the clutch and
//! holds both; an e-stop stops both from any state.
//!
//! The wrist mapping ([`crate::wrist`]) sits behind the clutch: engaging ties the current TCP to
//! the current human wrist, so nothing jumps when teleop starts, resumes after a glove dropout or
//! the deadman is pressed again.
//!
//! The arm's own state stream is watched too: every cycle asks the safety layer for a fresh,
//! finite, expected state ([`SafeArm::check_state`]). Real-time reports older than the safety
//! layer's `max_state_age` (100 ms), a stop, pause or reset by someone else end teleop with the
//! arm stopped, the hand holding its targets and an error naming the lost stream; an arm someone
//! else stopped is never re-armed (the approach aborts too).

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::deadman::Deadman;
use drivers::glove::{GloveReceiver, GloveSample};
use drivers::hand::Hand;
use drivers::pacer::{LoopPacer, LoopStats, SystemClock};
use drivers::safety::SafeArm;
use nalgebra::{Isometry3, Translation3};
use retarget::geometry::{ArmBase, Flange, Pelvis, Transform, Wrist};
use retarget::retargeting::{IkConfig, Retargeter, RetargeterConfig};
use retarget::robots::{AllegroHand, AllegroJoints, HandSide, IkOptions, XArm6, XArm6Joints};

use episode::RobotRecord;

use crate::wrist::{MappingConfig, WristMapping, WristTarget};

/// Settings of the teleop loop.
#[derive(Debug, Clone)]
pub struct TeleopConfig {
    /// Arm streaming rate, Hz (100–250).
    pub rate_hz: f64,
    pub side: HandSide,
    pub retargeter: RetargeterConfig,
    /// The human wrist → the TCP target (its `side` is this config's).
    pub mapping: MappingConfig,
    /// A glove sample older than this pauses the arm and holds the hand.
    pub glove_timeout: Duration,
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 250.0,
            side: HandSide::Right,
            retargeter: RetargeterConfig::Fingertip(IkConfig::default()),
            mapping: MappingConfig::default(),
            glove_timeout: Duration::from_millis(100),
        }
    }
}

/// The operator's inputs: the e-stop and the deadman switch.
#[derive(Debug, Clone)]
pub struct Controls {
    pub estop: EStop,
    pub deadman: Deadman,
}

impl Default for Controls {
    /// An e-stop and no deadman switch.
    fn default() -> Self {
        Self {
            estop: EStop::default(),
            deadman: Deadman::absent(),
        }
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
    pub first_arm_error: Option<String>,
    pub last_arm_error: Option<String>,
    /// Hand retargeting failures (the previous targets are kept and the failure counted).
    pub retarget_failures: u64,
    /// Per glove sample: when its first servo command and its hand targets went out.
    pub events: Vec<SampleEvent>,
    /// |commanded TCP − measured TCP| at the end of each cycle, m (sampled every 10th cycle).
    pub arm_tracking_errors: Vec<f64>,
    pub stopped_by_estop: bool,
    /// Times the deadman switch was released (or went silent) while teleop was engaged.
    pub deadman_releases: u64,
    /// Servo targets the workspace limits moved.
    pub clamped_targets: u64,
    /// Servo targets the speed limits held back.
    pub limited_targets: u64,
}

impl TeleopReport {
    fn arm_error(&mut self, error: String) {
        if self.first_arm_error.is_none() {
            tracing::warn!("{error}");
            self.first_arm_error = Some(error.clone());
        }
        self.arm_errors += 1;
        self.last_arm_error = Some(error);
    }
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
    deadman: &Deadman,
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
        if !deadman.state().enabled() {
            // The deadman holds the hand where it is.
            continue;
        }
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
/// configured rate, the hand retargeted on its own thread as samples arrive. With `record`, the
/// actions sent and the measured states go there as they happen.
#[allow(clippy::too_many_arguments)]
pub fn run<A: Arm + 'static>(
    runtime: &tokio::runtime::Handle,
    config: &TeleopConfig,
    arm: &SafeArm<A>,
    hand: &dyn Hand,
    glove: &GloveReceiver,
    duration: Duration,
    controls: &Controls,
    record: Option<&Sender<RobotRecord>>,
) -> anyhow::Result<TeleopReport> {
    let stop = AtomicBool::new(false);
    let log = Mutex::new(HandLog::default());
    std::thread::scope(|scope| {
        scope.spawn(|| hand_worker(runtime, config, hand, glove, &controls.deadman, &stop, &log));
        let result = arm_loop(
            runtime, config, arm, hand, glove, duration, controls, record, &log,
        );
        stop.store(true, Ordering::SeqCst);
        result
    })
}

/// Hands the recorder the arm's and the hand's newest measured states, once each.
#[derive(Debug, Default)]
pub(crate) struct StateLog {
    arm_sequence: Option<u64>,
    hand_cycle: Option<u64>,
}

impl StateLog {
    pub(crate) fn send<A: Arm + 'static>(
        &mut self,
        arm: &SafeArm<A>,
        hand: &dyn Hand,
        record: &Sender<RobotRecord>,
    ) {
        if let Some(s) = arm.latest_state()
            && self.arm_sequence != Some(s.sequence)
        {
            self.arm_sequence = Some(s.sequence);
            let _ = record.send(RobotRecord::Arm {
                at: s.received,
                joints: s.joints.0,
                tcp: *s.tcp.isometry(),
            });
        }
        if let Some(s) = hand.state()
            && self.hand_cycle != Some(s.cycle)
        {
            self.hand_cycle = Some(s.cycle);
            let _ = record.send(RobotRecord::Hand {
                at: s.received,
                positions: s.positions,
                velocities: s.velocities,
            });
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn arm_loop<A: Arm + 'static>(
    runtime: &tokio::runtime::Handle,
    config: &TeleopConfig,
    arm: &SafeArm<A>,
    hand: &dyn Hand,
    glove: &GloveReceiver,
    duration: Duration,
    controls: &Controls,
    record: Option<&Sender<RobotRecord>>,
    log: &Mutex<HandLog>,
) -> anyhow::Result<TeleopReport> {
    let event = |text: String| {
        if let Some(r) = record {
            let _ = r.send(RobotRecord::Event {
                at: Instant::now(),
                text,
            });
        }
    };
    let mut states = StateLog::default();
    let lock = || log.lock().unwrap_or_else(|p| p.into_inner());
    let mut mapping = WristMapping::new(MappingConfig {
        side: config.side,
        ..config.mapping.clone()
    });
    let flange_from_tcp = arm.tcp_offset().isometry().inverse();
    let dt = 1.0 / config.rate_hz;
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
        first_arm_error: None,
        last_arm_error: None,
        retarget_failures: 0,
        events: Vec::new(),
        arm_tracking_errors: Vec::new(),
        stopped_by_estop: false,
        deadman_releases: 0,
        clamped_targets: 0,
        limited_targets: 0,
    };

    // Servo mode, armed from the current pose.
    runtime
        .block_on(async {
            arm.wait_for_state().await?;
            arm.set_mode(ArmMode::Servo).await?;
            arm.set_state(ArmStateCommand::Run).await?;
            arm.arm_streaming().await
        })
        .map_err(|e| anyhow::anyhow!("teleop could not start streaming: {e}"))?;

    let started = Instant::now();
    let mut previous: Option<GloveSample> = None;
    let mut latest: Option<GloveSample> = None;
    let mut paused = false;
    let mut held = false;
    let mut cycle = 0u64;
    // Hand targets waiting for their first PD cycle, and when that cycle's torques went out.
    let mut seen_hand = 0usize;
    let mut pending: VecDeque<(u32, AllegroJoints)> = VecDeque::new();
    let mut torque_times: HashMap<u32, Instant> = HashMap::new();
    let glove_period = Duration::from_secs_f64(1.0 / 120.0);
    while started.elapsed() < duration {
        let now = pacer.wait();
        cycle += 1;
        if controls.estop.triggered() {
            report.stopped_by_estop = true;
            event("e-stop: arm stopped, hand off".into());
            break;
        }
        // The arm's state stream: fresh, finite, in a state the rig asked for, or teleop ends.
        if let Err(e) = arm.check_state() {
            if let Err(stop) = runtime.block_on(arm.stop()) {
                tracing::error!("the arm did not confirm the stop: {stop}");
            }
            let text = format!("teleop stopped: {e}; the arm stopped, the hand holding");
            tracing::error!("{text}");
            event(text.clone());
            anyhow::bail!(text);
        }
        if let Some(r) = record {
            states.send(arm, hand, r);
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
                    report.arm_error(e.to_string());
                }
                let text = format!(
                    "glove stream silent for more than {:?}: arm paused, hand holding",
                    config.glove_timeout
                );
                tracing::warn!("{text}");
                event(text);
            }
            continue;
        }
        // The deadman: released or silent, the clutch lets go and both devices hold.
        let deadman = controls.deadman.state_at(now);
        if !deadman.enabled() {
            if !held {
                held = true;
                if mapping.engaged() {
                    report.deadman_releases += 1;
                }
                mapping.disengage();
                arm.disarm_streaming();
                if let Err(e) = runtime.block_on(arm.set_state(ArmStateCommand::Pause)) {
                    report.arm_error(e.to_string());
                }
                let text = format!(
                    "deadman {} {deadman}: arm paused, hand holding",
                    controls.deadman.describe()
                );
                tracing::warn!("{text}");
                event(text);
            }
            continue;
        }
        if paused || held {
            // The stream is back, the deadman pressed again: re-arm from the current pose and
            // re-engage the clutch there (refused if someone else stopped the arm meanwhile).
            if let Err(e) = runtime.block_on(arm.arm_streaming()) {
                let text = format!("teleop stopped: cannot resume: {e}");
                event(text.clone());
                anyhow::bail!(text);
            }
            mapping.disengage();
            if held {
                event(format!(
                    "deadman {}: pressed, engaging",
                    controls.deadman.describe()
                ));
            }
            paused = false;
            held = false;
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
        mapping.advance(dt);
        let Some(wanted) = mapping.target(&wrist) else {
            continue;
        };
        let WristTarget {
            tcp: target,
            clamped,
            limited,
        } = mapping.limit(wanted, dt);
        report.clamped_targets += u64::from(clamped);
        report.limited_targets += u64::from(limited);
        let sent = pacer.section("servo", |_| runtime.block_on(arm.servo_cartesian(&target)));
        let servo_sent = Instant::now();
        match sent {
            // The command port is gone or stalled: nothing reaches the arm, say so and end.
            Err(
                e @ (drivers::arm::ArmError::ConnectionLost { .. }
                | drivers::arm::ArmError::Timeout { .. }
                | drivers::arm::ArmError::Io { .. }),
            ) => {
                let text = format!("teleop stopped: {e}; the hand holding");
                event(text.clone());
                anyhow::bail!(text);
            }
            Err(e) => {
                report.arm_error(e.to_string());
            }
            Ok(()) => {
                if let Some(r) = record {
                    let hand_targets = lock().set.last().map(|(_, _, q)| *q);
                    let _ = r.send(RobotRecord::Action {
                        at: servo_sent,
                        flange: target.isometry() * flange_from_tcp,
                        hand: hand_targets
                            .or_else(|| hand.state().map(|s| s.targets))
                            .unwrap_or_default(),
                        clamped,
                    });
                }
            }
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

/// Before teleop in the absolute mapping: a slow joint move (mode 0) to where the mapping puts
/// the TCP for the glove's current wrist, so that engaging starts with almost no correction to
/// work off. Returns the joints reached, `None` in the relative mapping (nothing to approach).
pub fn approach<A: Arm + 'static>(
    runtime: &tokio::runtime::Handle,
    config: &TeleopConfig,
    arm: &SafeArm<A>,
    glove: &GloveReceiver,
    speed: f64,
) -> anyhow::Result<Option<XArm6Joints>> {
    let mapping = WristMapping::new(MappingConfig {
        side: config.side,
        ..config.mapping.clone()
    });
    let sample = glove
        .latest()
        .context("no glove sample: the approach needs the operator's wrist")?;
    let human = match config.side {
        HandSide::Right => sample.right,
        HandSide::Left => sample.left,
    }
    .with_context(|| format!("the glove stream has no {:?} hand", config.side))?;
    let Some(tcp) = mapping.mapped(&human.wrist) else {
        return Ok(None);
    };
    let kinematics = XArm6::builtin()?;
    let flange: Transform<ArmBase, Flange> =
        Transform::from_isometry(tcp.isometry() * arm.tcp_offset().isometry().inverse());
    let seed = runtime.block_on(arm.joints())?;
    let joints = kinematics
        .inverse_kinematics(&flange, &seed, &IkOptions::default())
        .with_context(|| {
            let p = tcp.translation();
            format!(
                "the operator's wrist maps to a TCP at ({:.3}, {:.3}, {:.3}) m that the arm cannot reach: check the registrations and --offset",
                p.x, p.y, p.z
            )
        })?;
    // A stop, pause or error by anyone else meanwhile aborts the approach; nothing re-arms.
    runtime
        .block_on(async {
            arm.wait_for_state().await?;
            arm.set_mode(ArmMode::Position).await?;
            arm.set_state(ArmStateCommand::Run).await?;
            arm.move_joints(&joints, speed, 2.0).await?;
            arm.wait_until_idle(Duration::from_secs(60)).await
        })
        .map_err(|e| anyhow::anyhow!("the teleop approach was aborted: {e}"))?;
    Ok(Some(joints))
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
