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
//!
//! [`run`] drives the [`TeleopDevices`]: the hand worker retargets on its own thread, the arm
//! loop is an `ArmSession` whose fields are the state one cycle hands the next (the clutch, the
//! watchdogs' latches, the hand targets waiting for their PD cycle, the report) and whose
//! methods are the steps of a cycle, in order. A cycle allocates nothing beyond what the report
//! keeps and the recorder is sent.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use drivers::arm::{Arm, ArmError, ArmMode, ArmStateCommand};
use drivers::deadman::Deadman;
use drivers::glove::{GloveReceiver, GloveSample};
use drivers::hand::Hand;
use drivers::pacer::{LoopPacer, LoopStats, SystemClock};
use drivers::realtime::Role;
use drivers::safety::SafeArm;
use nalgebra::{Isometry3, Translation3};
use retarget::fit::HandFit;
use retarget::geometry::{ArmBase, Flange, Pelvis, Tcp, Transform, Wrist};
use retarget::repr::HumanHandFrame;
use retarget::retargeting::{IkConfig, Retargeter, RetargeterConfig};
use retarget::robots::{AllegroHand, AllegroJoints, HandSide, IkOptions, XArm6, XArm6Joints};

use episode::RobotRecord;

use crate::wrist::{MappingConfig, WristMapping, WristTarget};
use crate::{Error, Result};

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
    /// The glove stream's rate, Hz: the retargeter's velocity bound is per sample.
    pub glove_rate_hz: f64,
    /// The operator's hand against the nominal hand.
    pub hand_fit: HandFitChoice,
}

/// How the operator's hand size is known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HandFitChoice {
    /// Given (`--hand-scale S`).
    Fixed(HandFit),
    /// Calibrated from the first glove sample, the operator holding the hand flat
    /// (`--hand-scale flat`); a sample that is not a flat hand ends teleop with the reason.
    FromFlatHand,
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 250.0,
            side: HandSide::Right,
            retargeter: RetargeterConfig::Fingertip(IkConfig::default()),
            mapping: MappingConfig::default(),
            glove_timeout: Duration::from_millis(100),
            glove_rate_hz: 120.0,
            hand_fit: HandFitChoice::Fixed(HandFit::default()),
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
    /// Samples whose fit exceeded the retargeter's residual bound: their best fit was applied.
    pub best_fits: u64,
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
    /// Samples whose fit exceeded the retargeter's residual bound (their best fit was applied).
    best_fits: u64,
    /// What stopped the worker: teleop ends with it.
    fatal: Option<Error>,
}

/// The hand worker's log, also after a panic on the other side.
fn lock(log: &Mutex<HandLog>) -> MutexGuard<'_, HandLog> {
    log.lock().unwrap_or_else(|p| p.into_inner())
}

/// The operator's hand on the configured side, if the sample has it.
fn hand_of(sample: &GloveSample, side: HandSide) -> Option<HumanHandFrame> {
    match side {
        HandSide::Right => sample.right,
        HandSide::Left => sample.left,
    }
}

/// The devices teleop drives: the arm behind its safety layer, the hand, the glove stream, and
/// the runtime their I/O runs on.
pub struct TeleopDevices<'a, A: Arm + 'static> {
    pub runtime: &'a tokio::runtime::Handle,
    pub arm: &'a SafeArm<A>,
    pub hand: &'a dyn Hand,
    pub glove: &'a GloveReceiver,
}

impl<A: Arm + 'static> Clone for TeleopDevices<'_, A> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<A: Arm + 'static> Copy for TeleopDevices<'_, A> {}

impl<A: Arm + 'static> std::fmt::Debug for TeleopDevices<'_, A> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TeleopDevices")
            .field("arm", &self.arm.device())
            .field("hand", &self.hand.device())
            .finish_non_exhaustive()
    }
}

/// The hand worker's retargeter: the configured method at the glove's rate, the operator's fit
/// set when it is given.
fn build_retargeter(config: &TeleopConfig) -> retarget::Result<Box<dyn Retargeter>> {
    let model = AllegroHand::builtin(config.side)?;
    let mut retargeter = config
        .retargeter
        .clone()
        .with_frame_rate_hz(config.glove_rate_hz)
        .build(model)?;
    if let HandFitChoice::Fixed(fit) = config.hand_fit {
        retargeter.set_hand_fit(fit)?;
    }
    Ok(retargeter)
}

/// Counts a sample applied with its best fit; true for the first and then every 120th (a
/// warning a second at the glove's rate, not one a sample).
fn note_best_fit(log: &Mutex<HandLog>) -> bool {
    let mut log = lock(log);
    log.best_fits += 1;
    log.best_fits % 120 == 1
}

/// Retargets every glove sample as it arrives and sets the hand's targets (the hand's own PD
/// loop runs at 333 Hz in its driver): the hand does not wait for the arm's loop tick.
fn hand_worker<A: Arm + 'static>(
    devices: &TeleopDevices<'_, A>,
    config: &TeleopConfig,
    deadman: &Deadman,
    stop: &AtomicBool,
    log: &Mutex<HandLog>,
) {
    let TeleopDevices {
        runtime,
        hand,
        glove,
        ..
    } = *devices;
    let mut retargeter = match build_retargeter(config) {
        Ok(r) => r,
        Err(cause) => {
            lock(log).fatal = Some(Error::Retargeter {
                cause: Box::new(cause),
            });
            return;
        }
    };
    let mut calibrated = matches!(config.hand_fit, HandFitChoice::Fixed(_));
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
        let Some(human) = hand_of(&sample, config.side) else {
            continue;
        };
        if !calibrated {
            let fit = HandFit::from_flat_hand(&human.fingers)
                .and_then(|fit| retargeter.set_hand_fit(fit).map(|()| fit));
            match fit {
                Ok(fit) => tracing::info!(
                    "the operator's hand: {:.3} × the nominal hand (from the flat hand)",
                    fit.hand_scale
                ),
                Err(cause) => {
                    lock(log).fatal = Some(Error::HandCalibration {
                        cause: Box::new(cause),
                    });
                    return;
                }
            }
            calibrated = true;
        }
        if !deadman.state().enabled() {
            // The deadman holds the hand where it is.
            continue;
        }
        match retargeter.retarget(&human.fingers) {
            Ok(out) => {
                if out.fit_failed && note_best_fit(log) {
                    tracing::warn!(
                        "the hand's fit exceeds the retargeter's residual bound: its best fit is applied (counted)"
                    );
                }
                match hand.set_targets(&out.joints) {
                    Ok(applied) => {
                        lock(log)
                            .set
                            .push((sample.sample_counter, Instant::now(), applied))
                    }
                    Err(cause) => {
                        lock(log).fatal = Some(Error::HandTargets { cause });
                        return;
                    }
                }
            }
            Err(e) => {
                lock(log).failures += 1;
                tracing::warn!("{e}; the hand keeps its previous targets");
            }
        }
    }
}

/// Runs teleop for `duration` (or until the e-stop): the arm loop at the configured rate and the
/// hand retargeted as samples arrive, each on a thread of its own that asks for real-time
/// scheduling ([`drivers::realtime`]). With `record`, the
/// actions sent and the measured states go there as they happen.
pub fn run<A: Arm + 'static>(
    devices: TeleopDevices<'_, A>,
    config: &TeleopConfig,
    duration: Duration,
    controls: &Controls,
    record: Option<&Sender<RobotRecord>>,
) -> Result<TeleopReport> {
    let stop = AtomicBool::new(false);
    let log = Mutex::new(HandLog::default());
    std::thread::scope(|scope| {
        let spawn = |name: &str| std::thread::Builder::new().name(name.into());
        spawn("teleop-hand")
            .spawn_scoped(scope, || {
                drivers::realtime::promote(Role::HandWorker);
                hand_worker(&devices, config, &controls.deadman, &stop, &log)
            })
            .map_err(Error::Thread)?;
        // The arm loop on a thread of its own, so that its real-time priority ends with it.
        let arm = spawn("teleop-arm")
            .spawn_scoped(scope, || {
                drivers::realtime::promote(Role::ArmLoop);
                ArmSession::new(devices, config, controls, record, &log)
                    .and_then(|session| session.run(duration))
            })
            .map_err(|e| {
                stop.store(true, Ordering::SeqCst);
                Error::Thread(e)
            })?;
        let result = arm
            .join()
            .unwrap_or(Err(Error::Panicked("teleop arm loop")));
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

/// The arm loop's state from one cycle to the next: the clutch, the watchdogs' latches, the hand
/// targets waiting for their first PD cycle, and what the run measured so far. Nothing in a
/// cycle allocates but the report's samples and the recorder's messages.
struct ArmSession<'a, A: Arm + 'static> {
    devices: TeleopDevices<'a, A>,
    config: &'a TeleopConfig,
    controls: &'a Controls,
    record: Option<&'a Sender<RobotRecord>>,
    log: &'a Mutex<HandLog>,
    states: StateLog,
    mapping: WristMapping,
    flange_from_tcp: Isometry3<f64>,
    /// The nominal cycle, s.
    dt: f64,
    pacer: LoopPacer<SystemClock>,
    report: TeleopReport,
    /// The glove's nominal sample period (120 Hz).
    glove_period: Duration,
    /// The glove sample before the latest (where the interpolation starts) and the latest.
    previous: Option<GloveSample>,
    latest: Option<GloveSample>,
    /// The glove watchdog paused the arm.
    paused: bool,
    /// The deadman holds both devices.
    held: bool,
    cycle: u64,
    /// Hand targets waiting for their first PD cycle (the log's first `seen_hand` are taken),
    /// and when that cycle's torques went out.
    seen_hand: usize,
    pending: VecDeque<(u32, AllegroJoints)>,
    torque_times: HashMap<u32, Instant>,
}

impl<'a, A: Arm + 'static> ArmSession<'a, A> {
    /// Allocates the logs that grow with the run up front (up to ten minutes' worth), so that
    /// neither the loop nor the hand worker reallocates them while holding its deadline (and
    /// the hand worker never holds the log's lock through a reallocation the loop waits on).
    fn reserve(&mut self, duration: Duration) {
        let cycles = (duration.as_secs_f64().min(600.0) * self.config.rate_hz) as usize;
        self.report.events.reserve(cycles);
        self.report.arm_tracking_errors.reserve(cycles);
        self.torque_times.reserve(cycles);
        lock(self.log).set.reserve(cycles);
    }

    /// The session before its first cycle: the clutch disengaged, the pacer at the loop rate.
    fn new(
        devices: TeleopDevices<'a, A>,
        config: &'a TeleopConfig,
        controls: &'a Controls,
        record: Option<&'a Sender<RobotRecord>>,
        log: &'a Mutex<HandLog>,
    ) -> Result<Self> {
        let mapping = WristMapping::new(MappingConfig {
            side: config.side,
            ..config.mapping.clone()
        });
        let flange_from_tcp = devices.arm.tcp_offset().isometry().inverse();
        let pacer = LoopPacer::new(
            config.rate_hz,
            SystemClock {
                spin: Duration::from_micros(100),
            },
        )?;
        let report = TeleopReport {
            loop_stats: pacer.stats(),
            samples: 0,
            glove_timeouts: 0,
            arm_errors: 0,
            first_arm_error: None,
            last_arm_error: None,
            retarget_failures: 0,
            best_fits: 0,
            events: Vec::new(),
            arm_tracking_errors: Vec::new(),
            stopped_by_estop: false,
            deadman_releases: 0,
            clamped_targets: 0,
            limited_targets: 0,
        };
        Ok(Self {
            devices,
            config,
            controls,
            record,
            log,
            states: StateLog::default(),
            mapping,
            flange_from_tcp,
            dt: 1.0 / config.rate_hz,
            pacer,
            report,
            glove_period: Duration::from_secs_f64(1.0 / 120.0),
            previous: None,
            latest: None,
            paused: false,
            held: false,
            cycle: 0,
            seen_hand: 0,
            pending: VecDeque::new(),
            torque_times: HashMap::new(),
        })
    }

    /// Streams for `duration` from now, the e-stop or a fault ending it sooner.
    fn run(mut self, duration: Duration) -> Result<TeleopReport> {
        self.reserve(duration);
        self.start_streaming()?;
        let started = Instant::now();
        while started.elapsed() < duration {
            let now = self.pacer.wait();
            self.cycle += 1;
            if self.estop_pressed() {
                break;
            }
            self.step(now)?;
        }
        Ok(self.finish())
    }

    /// Sends `text` to the recorder as an event, when recording.
    fn event(&self, text: String) {
        if let Some(r) = self.record {
            let _ = r.send(RobotRecord::Event {
                at: Instant::now(),
                text,
            });
        }
    }

    /// Servo mode, armed from the current pose.
    fn start_streaming(&self) -> Result<()> {
        let arm = self.devices.arm;
        self.devices
            .runtime
            .block_on(async {
                arm.wait_for_state().await?;
                arm.set_mode(ArmMode::Servo).await?;
                arm.set_state(ArmStateCommand::Run).await?;
                arm.arm_streaming().await
            })
            .map_err(|cause| Error::StartStreaming { cause })
    }

    /// The e-stop: once pressed the run ends (and [`Self::finish`] stops both devices).
    fn estop_pressed(&mut self) -> bool {
        if !self.controls.estop.triggered() {
            return false;
        }
        self.report.stopped_by_estop = true;
        self.event("e-stop: arm stopped, hand off".into());
        true
    }

    /// One cycle after the e-stop check: the watchdogs, the clutch, then one servo command.
    fn step(&mut self, now: Instant) -> Result<()> {
        self.check_arm_state()?;
        if let Some(r) = self.record {
            self.states.send(self.devices.arm, self.devices.hand, r);
        }
        self.take_hand_targets()?;
        self.match_torque_times();
        let fresh = self.take_fresh_sample();
        let Some(current) = self.latest else {
            return Ok(());
        };
        let Some(human) = hand_of(&current, self.config.side) else {
            return Ok(());
        };
        if self.glove_silent(now, &current) || self.deadman_released(now) {
            return Ok(());
        }
        self.resume_if_stopped()?;
        if !self.mapping.engaged() {
            let tcp = self.devices.runtime.block_on(self.devices.arm.tcp_pose())?;
            self.mapping.engage(&human.wrist, &tcp);
        }
        if fresh.is_some() {
            self.report.samples += 1;
        }
        let wrist = self.interpolated_wrist(now, &current, &human);
        self.mapping.advance(self.dt);
        let Some(wanted) = self.mapping.target(&wrist) else {
            return Ok(());
        };
        let target = self.limit(wanted);
        let servo_sent = self.servo(&target)?;
        if let Some(sample) = fresh {
            self.report.events.push(SampleEvent {
                sample_counter: sample.sample_counter,
                received: sample.received,
                servo_sent,
                hand_targets_set: servo_sent,
                torques_sent: None,
            });
        }
        self.sample_tracking_error(&target.tcp);
        Ok(())
    }

    /// The arm's state stream: fresh, finite, in a state the rig asked for, or teleop ends with
    /// the arm stopped.
    fn check_arm_state(&self) -> Result<()> {
        let TeleopDevices { runtime, arm, .. } = self.devices;
        let Err(cause) = arm.check_state() else {
            return Ok(());
        };
        if let Err(stop) = runtime.block_on(arm.stop()) {
            tracing::error!("the arm did not confirm the stop: {stop}");
        }
        let error = Error::StateLost { cause };
        let text = error.to_string();
        tracing::error!("{text}");
        self.event(text);
        Err(error)
    }

    /// Queues the targets the hand worker set since the last cycle; a hand fault ends teleop.
    fn take_hand_targets(&mut self) -> Result<()> {
        let mut log = lock(self.log);
        if let Some(fatal) = log.fatal.take() {
            return Err(fatal);
        }
        self.pending
            .extend(log.set[self.seen_hand..].iter().map(|(c, _, q)| (*c, *q)));
        self.seen_hand = log.set.len();
        Ok(())
    }

    /// Pairs the oldest queued targets with the PD cycle that applies them (when its torques
    /// went out); targets superseded before any PD cycle used them are dropped.
    fn match_torque_times(&mut self) {
        let Some(state) = self.devices.hand.state() else {
            return;
        };
        while let Some((counter, targets)) = self.pending.front() {
            if state.targets == *targets {
                self.torque_times.insert(*counter, state.torques_sent);
                self.pending.pop_front();
            } else if self.pending.len() > 1 {
                // Superseded before a PD cycle used it.
                self.pending.pop_front();
            } else {
                break;
            }
        }
    }

    /// The glove's newest sample if it is new since the last cycle (it becomes the latest, the
    /// latest the previous).
    fn take_fresh_sample(&mut self) -> Option<GloveSample> {
        let mut fresh = None;
        if let Some(sample) = self.devices.glove.latest()
            && self
                .latest
                .is_none_or(|l| l.sample_counter != sample.sample_counter)
        {
            self.previous = self.latest;
            self.latest = Some(sample);
            fresh = Some(sample);
        }
        fresh
    }

    /// Disarms the stream and pauses the arm; a refused pause is counted as an arm error.
    fn pause_arm(&mut self) {
        let TeleopDevices { runtime, arm, .. } = self.devices;
        arm.disarm_streaming();
        if let Err(e) = runtime.block_on(arm.set_state(ArmStateCommand::Pause)) {
            self.report.arm_error(e.to_string());
        }
    }

    /// The glove watchdog: true while the latest sample is older than the timeout (the first
    /// such cycle pauses the arm, the hand holding).
    fn glove_silent(&mut self, now: Instant, current: &GloveSample) -> bool {
        if now.saturating_duration_since(current.received) <= self.config.glove_timeout {
            return false;
        }
        if !self.paused {
            self.paused = true;
            self.report.glove_timeouts += 1;
            self.pause_arm();
            let text = format!(
                "glove stream silent for more than {:?}: arm paused, hand holding",
                self.config.glove_timeout
            );
            tracing::warn!("{text}");
            self.event(text);
        }
        true
    }

    /// The deadman: true while it is released or silent (the first such cycle lets the clutch
    /// go and pauses the arm, the hand holding).
    fn deadman_released(&mut self, now: Instant) -> bool {
        let deadman = self.controls.deadman.state_at(now);
        if deadman.enabled() {
            return false;
        }
        if !self.held {
            self.held = true;
            if self.mapping.engaged() {
                self.report.deadman_releases += 1;
            }
            self.mapping.disengage();
            self.pause_arm();
            let text = format!(
                "deadman {} {deadman}: arm paused, hand holding",
                self.controls.deadman.describe()
            );
            tracing::warn!("{text}");
            self.event(text);
        }
        true
    }

    /// The stream is back, the deadman pressed again: re-arms from the current pose and lets
    /// the clutch re-engage there (refused if someone else stopped the arm meanwhile).
    fn resume_if_stopped(&mut self) -> Result<()> {
        if !(self.paused || self.held) {
            return Ok(());
        }
        if let Err(cause) = self
            .devices
            .runtime
            .block_on(self.devices.arm.arm_streaming())
        {
            let error = Error::Resume { cause };
            self.event(error.to_string());
            return Err(error);
        }
        self.mapping.disengage();
        if self.held {
            self.event(format!(
                "deadman {}: pressed, engaging",
                self.controls.deadman.describe()
            ));
        }
        self.paused = false;
        self.held = false;
        Ok(())
    }

    /// This cycle's wrist: between glove samples it moves from the previous sample toward the
    /// latest over one glove period.
    fn interpolated_wrist(
        &self,
        now: Instant,
        current: &GloveSample,
        human: &HumanHandFrame,
    ) -> Transform<Pelvis, Wrist> {
        match self.previous.and_then(|p| hand_of(&p, self.config.side)) {
            Some(prev) => {
                let s = (now
                    .saturating_duration_since(current.received)
                    .as_secs_f64()
                    / self.glove_period.as_secs_f64())
                .clamp(0.0, 1.0);
                lerp_pose(&prev.wrist, &human.wrist, s)
            }
            None => human.wrist,
        }
    }

    /// Holds the mapped target to the speed limits and counts what the limits changed.
    fn limit(&mut self, wanted: WristTarget) -> WristTarget {
        let target = self.mapping.limit(wanted, self.dt);
        self.report.clamped_targets += u64::from(target.clamped);
        self.report.limited_targets += u64::from(target.limited);
        target
    }

    /// Sends the servo target (the pacer's "servo" section) and records it; a lost or stalled
    /// command port ends teleop, a refused command is counted. Returns when it went out.
    fn servo(&mut self, target: &WristTarget) -> Result<Instant> {
        let TeleopDevices { runtime, arm, .. } = self.devices;
        let tcp = &target.tcp;
        let sent = self
            .pacer
            .section("servo", |_| runtime.block_on(arm.servo_cartesian(tcp)));
        let servo_sent = Instant::now();
        match sent {
            // The command port is gone or stalled: nothing reaches the arm, say so and end.
            Err(
                cause @ (ArmError::ConnectionLost { .. }
                | ArmError::Timeout { .. }
                | ArmError::Io { .. }),
            ) => {
                let error = Error::CommandLost { cause };
                self.event(error.to_string());
                return Err(error);
            }
            Err(e) => {
                self.report.arm_error(e.to_string());
            }
            Ok(()) => self.record_action(target, servo_sent),
        }
        Ok(servo_sent)
    }

    /// Hands the recorder the action just sent: the flange, the hand's newest targets, whether
    /// the workspace clamped it.
    fn record_action(&self, target: &WristTarget, servo_sent: Instant) {
        if let Some(r) = self.record {
            let hand_targets = lock(self.log).set.last().map(|(_, _, q)| *q);
            let _ = r.send(RobotRecord::Action {
                at: servo_sent,
                flange: target.tcp.isometry() * self.flange_from_tcp,
                hand: hand_targets
                    .or_else(|| self.devices.hand.state().map(|s| s.targets))
                    .unwrap_or_default(),
                clamped: target.clamped,
            });
        }
    }

    /// Every 10th cycle: how far the measured TCP is from this cycle's target.
    fn sample_tracking_error(&mut self, target: &Transform<ArmBase, Tcp>) {
        if self.cycle.is_multiple_of(10)
            && let Some(state) = self.devices.arm.latest_state()
        {
            self.report
                .arm_tracking_errors
                .push((state.tcp.translation() - target.translation()).norm());
        }
    }

    /// After the last cycle: the arm stopped and the hand off (e-stop) or the stream disarmed,
    /// and the report completed with the hand's timings.
    fn finish(mut self) -> TeleopReport {
        let TeleopDevices {
            runtime, arm, hand, ..
        } = self.devices;
        if self.report.stopped_by_estop {
            emergency_stop(runtime, arm, hand);
        } else {
            arm.disarm_streaming();
        }
        let log = lock(self.log);
        let set_times: HashMap<u32, Instant> = log.set.iter().map(|(c, t, _)| (*c, *t)).collect();
        for e in &mut self.report.events {
            if let Some(t) = set_times.get(&e.sample_counter) {
                e.hand_targets_set = *t;
            }
            e.torques_sent = self.torque_times.get(&e.sample_counter).copied();
        }
        self.report.retarget_failures = log.failures;
        self.report.best_fits = log.best_fits;
        self.report.loop_stats = self.pacer.stats();
        self.report
    }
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
) -> Result<Option<XArm6Joints>> {
    let mapping = WristMapping::new(MappingConfig {
        side: config.side,
        ..config.mapping.clone()
    });
    let sample = glove.latest().ok_or(Error::NoGloveSample)?;
    let human = hand_of(&sample, config.side).ok_or(Error::NoGloveHand { side: config.side })?;
    let Some(tcp) = mapping.mapped(&human.wrist) else {
        return Ok(None);
    };
    let kinematics = XArm6::builtin()?;
    let flange: Transform<ArmBase, Flange> =
        Transform::from_isometry(tcp.isometry() * arm.tcp_offset().isometry().inverse());
    let seed = runtime.block_on(arm.joints())?;
    let joints = kinematics
        .inverse_kinematics(&flange, &seed, &IkOptions::default())
        .map_err(|source| Error::WristUnreachable {
            tcp: tcp.translation(),
            source: Box::new(source),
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
        .map_err(|cause| Error::ApproachAborted { cause })?;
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
