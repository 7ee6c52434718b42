//! The safety layer: an [`Arm`] around an [`Arm`] that refuses what would leave the limits before
//! anything is sent, and pauses the arm when a servo stream goes silent.
//!
//! Checks: finite values; joint targets inside the URDF limits shrunk by a margin; per servo cycle
//! at most `max_joint_speed × servo_period` on every joint and `max_cartesian_step` of TCP motion;
//! TCP targets inside a workspace box; queued moves no faster than the configured speeds. The
//! watchdog: once streaming is armed, a gap of more than `watchdog_timeout` between servo targets
//! pauses the arm (set state 3) and refuses further targets until [`SafeArm::arm_streaming`] is
//! called again, which re-seeds the target from the current pose so that nothing jumps on resume.
//!
//! Motion only on fresh, finite, expected state:
//! - a servo target (and arming) is refused unless the newest real-time report is younger than
//!   `max_state_age`; the same watchdog task, while streaming is armed, **stops** the arm (state 4)
//!   once the newest report is older than that and keeps the reason ([`SafeArm::check_state`]).
//!   A stop rather than a pause: the rig is blind, so the queue is cleared and nothing resumes
//!   until someone brings the arm up again; a pause would keep the last target alive for a
//!   resume that nothing could check;
//! - a stop, pause or reset the rig did not ask for (another SDK client, the pendant, an e-stop;
//!   states 3 to 6 in the reports while armed, or seen while waiting for a move) is latched as an
//!   external stop: from then on every call that would arm the controller again (motion enable,
//!   set mode, set state 0, TCP offset, clean error, arming the stream) is refused. The rig's own
//!   bring-up (before its first successful set state 0) is free; its own pauses and stops may be
//!   resumed.
//!
//! Every limit comparison is written so that NaN fails it (`(..=limit).contains(&v)` is false
//! for NaN, where `v > limit` would be false too and let it through).

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use async_trait::async_trait;
use nalgebra::Isometry3;
use retarget::geometry::{ArmBase, Flange, Tcp, Transform};
use retarget::robots::{XArm6, XArm6Joints};
use tokio::task::JoinHandle;

use crate::arm::{
    Arm, ArmError, ArmMode, ArmStateCommand, ArmStateSample, ArmStatus, SafetyViolation,
};

/// An axis-aligned box for the TCP position in the base frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Default for WorkspaceBox {
    /// The controller's own TCP-limit table for the xArm6: x, y ±0.75 m, z −0.4 … 1.0 m. A lab
    /// sets its table and obstacles here.
    fn default() -> Self {
        Self {
            min: [-0.75, -0.75, -0.4],
            max: [0.75, 0.75, 1.0],
        }
    }
}

/// Limits of the safety layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyConfig {
    /// The URDF joint limits are shrunk by this much on each side, rad.
    pub joint_margin: f64,
    /// rad/s, for servo steps and queued joint moves.
    pub max_joint_speed: f64,
    /// m/s, for queued linear moves.
    pub max_linear_speed: f64,
    /// The nominal servo cycle, which turns speeds into per-cycle steps.
    pub servo_period: Duration,
    /// Largest TCP motion per servo cycle, m (the vendor's examples: "must be < 10 mm").
    pub max_cartesian_step: f64,
    pub workspace: WorkspaceBox,
    /// Longest gap between servo targets before the arm is paused.
    pub watchdog_timeout: Duration,
    /// Oldest real-time report that servo streaming goes on with; beyond it the arm is stopped.
    pub max_state_age: Duration,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            joint_margin: 0.01,
            max_joint_speed: 1.5,
            max_linear_speed: 0.5,
            servo_period: Duration::from_millis(4),
            max_cartesian_step: 0.008,
            workspace: WorkspaceBox::default(),
            watchdog_timeout: Duration::from_millis(100),
            max_state_age: Duration::from_millis(100),
        }
    }
}

#[derive(Debug, Default)]
struct Stream {
    armed: bool,
    /// The last target sent (joints when known) and its TCP pose.
    joints: Option<XArm6Joints>,
    tcp: Option<Isometry3<f64>>,
    last_sent: Option<Instant>,
    tripped: Option<SafetyViolation>,
    /// When streaming was armed: reports that arrived before say nothing of the armed state.
    armed_at: Option<Instant>,
    /// Consecutive reports since arming in a state the rig did not ask for, and the last one
    /// counted (its sequence number: the watchdog may look twice at one report).
    foreign_reports: u32,
    last_foreign: Option<u64>,
    /// Who put the controller where it is.
    own: Ownership,
}

/// What the rig itself asked of the controller since its last set state 0.
#[derive(Debug, Default, Clone, Copy)]
struct Ownership {
    /// A set state 0 succeeded: from then on a stop, pause or reset is either ours or someone
    /// else's.
    session: bool,
    paused: bool,
    stopped: bool,
    /// Motion enable, set mode, TCP offset, collision sensitivity, clean error (state 5).
    reset: bool,
    /// Someone else stopped, paused or reset the controller (the state seen): never re-armed.
    external: Option<u8>,
}

impl Ownership {
    /// Whether the rig itself put the controller in `state`.
    fn ours(&self, state: u8) -> bool {
        match state {
            0..=2 => true,
            3 => self.paused,
            4 | 6 => self.stopped,
            5 => self.reset,
            _ => false,
        }
    }
}

/// The safety decorator.
pub struct SafeArm<A: Arm + 'static> {
    inner: Arc<A>,
    kinematics: XArm6,
    config: SafetyConfig,
    device: String,
    tcp_offset: Mutex<Isometry3<f64>>,
    stream: Arc<Mutex<Stream>>,
    watchdog: Mutex<Option<JoinHandle<()>>>,
}

impl<A: Arm + 'static> std::fmt::Debug for SafeArm<A> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SafeArm")
            .field("device", &self.device)
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl<A: Arm + 'static> SafeArm<A> {
    /// Wraps `inner`; `kinematics` gives the joint limits and the forward kinematics.
    pub fn new(inner: Arc<A>, kinematics: XArm6, config: SafetyConfig) -> Self {
        let device = inner.device().to_owned();
        Self {
            inner,
            kinematics,
            config,
            device,
            tcp_offset: Mutex::new(Isometry3::identity()),
            stream: Arc::new(Mutex::new(Stream::default())),
            watchdog: Mutex::new(None),
        }
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    pub fn inner(&self) -> &Arc<A> {
        &self.inner
    }

    /// The TCP in the flange frame, as last set (identity until then).
    pub fn tcp_offset(&self) -> Transform<Flange, Tcp> {
        Transform::from_isometry(*lock(&self.tcp_offset))
    }

    fn refuse(&self, violation: SafetyViolation) -> ArmError {
        ArmError::Safety {
            device: self.device.clone(),
            violation,
        }
    }

    fn check_joints(&self, q: &XArm6Joints) -> Result<(), ArmError> {
        let names = XArm6::JOINT_NAMES;
        for (i, v) in q.0.iter().enumerate() {
            if !v.is_finite() {
                return Err(self.refuse(SafetyViolation::NonFinite {
                    what: format!("joint {} target ({v})", names[i]),
                }));
            }
        }
        for (joint, v) in self.kinematics.tree().actuated_joints().zip(q.0) {
            if let Some(limits) = joint.limits() {
                let (lower, upper) = (
                    limits.lower + self.config.joint_margin,
                    limits.upper - self.config.joint_margin,
                );
                if !(lower..=upper).contains(&v) {
                    return Err(self.refuse(SafetyViolation::JointLimit {
                        joint: joint.name().to_owned(),
                        value: v,
                        lower,
                        upper,
                    }));
                }
            }
        }
        Ok(())
    }

    fn check_pose(&self, pose: &Isometry3<f64>) -> Result<(), ArmError> {
        let t = pose.translation.vector;
        let r = pose.rotation.coords;
        if t.iter().chain(r.iter()).any(|v| !v.is_finite()) {
            return Err(self.refuse(SafetyViolation::NonFinite {
                what: "TCP target".into(),
            }));
        }
        let WorkspaceBox { min, max } = self.config.workspace;
        for (i, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
            if !(min[i]..=max[i]).contains(&t[i]) {
                return Err(self.refuse(SafetyViolation::Workspace {
                    axis,
                    value: t[i],
                    min: min[i],
                    max: max[i],
                }));
            }
        }
        Ok(())
    }

    fn tcp_of(&self, q: &XArm6Joints) -> Result<Isometry3<f64>, ArmError> {
        let flange = self
            .kinematics
            .flange_pose(q)
            .map_err(|source| ArmError::Kinematics {
                device: self.device.clone(),
                source: Box::new(source),
            })?;
        Ok(flange.isometry() * *lock(&self.tcp_offset))
    }

    fn check_speed(&self, speed: f64, limit: f64, what: &str) -> Result<(), ArmError> {
        if !speed.is_finite() {
            return Err(self.refuse(SafetyViolation::NonFinite {
                what: format!("{what} speed ({speed})"),
            }));
        }
        if !(..=limit).contains(&speed) {
            return Err(self.refuse(SafetyViolation::Speed {
                what: what.to_owned(),
                requested: speed,
                limit,
            }));
        }
        Ok(())
    }

    /// The streaming checks against the last target; returns nothing but refuses.
    fn check_stream_step(
        &self,
        stream: &Stream,
        joints: Option<&XArm6Joints>,
        tcp: &Isometry3<f64>,
    ) -> Result<(), ArmError> {
        if let Some(v) = &stream.tripped {
            return Err(self.refuse(v.clone()));
        }
        if !stream.armed {
            return Err(self.refuse(SafetyViolation::NotArmed));
        }
        let max_step = self.config.max_joint_speed * self.config.servo_period.as_secs_f64();
        if let (Some(q), Some(last)) = (joints, &stream.joints) {
            for (i, (a, b)) in q.0.iter().zip(last.0).enumerate() {
                let step = (a - b).abs();
                if !(..=max_step).contains(&step) {
                    return Err(self.refuse(SafetyViolation::JointStep {
                        joint: XArm6::JOINT_NAMES[i].to_owned(),
                        step,
                        limit: max_step,
                        speed_limit: self.config.max_joint_speed,
                    }));
                }
            }
        }
        if let Some(last) = &stream.tcp {
            let step = (tcp.translation.vector - last.translation.vector).norm();
            if !(..=self.config.max_cartesian_step).contains(&step) {
                return Err(self.refuse(SafetyViolation::CartesianStep {
                    step_mm: step * 1000.0,
                    limit_mm: self.config.max_cartesian_step * 1000.0,
                }));
            }
        }
        Ok(())
    }

    /// Arms servo streaming: checks that the controller is where the rig left it (never
    /// re-arming an arm someone else stopped) and that the real-time state is fresh, reads the
    /// current joints and pose, makes them the reference for the step checks, sends them as the
    /// servo target (so that resuming does not jump to a stale target), sets the state to run,
    /// and starts the watchdog.
    pub async fn arm_streaming(&self) -> Result<(), ArmError> {
        self.guard_arming().await?;
        self.wait_fresh().await.map_err(|v| self.refuse(v))?;
        let joints = self.inner.joints().await?;
        if let Some(v) = joints.0.iter().find(|v| !v.is_finite()) {
            return Err(self.refuse(SafetyViolation::NonFinite {
                what: format!("the measured joints ({v})"),
            }));
        }
        let tcp = self.tcp_of(&joints)?;
        self.inner.servo_joints(&joints).await?;
        self.inner.set_state(ArmStateCommand::Run).await?;
        {
            let mut s = lock(&self.stream);
            let now = self.inner.clock().now();
            let own = Ownership {
                session: true,
                ..Ownership::default()
            };
            *s = Stream {
                armed: true,
                joints: Some(joints),
                tcp: Some(tcp),
                last_sent: Some(now),
                tripped: None,
                armed_at: Some(now),
                foreign_reports: 0,
                last_foreign: None,
                own,
            };
        }
        let mut watchdog = lock(&self.watchdog);
        if watchdog.as_ref().is_none_or(|h| h.is_finished()) {
            *watchdog = Some(tokio::spawn(run_watchdog(
                self.inner.clone(),
                self.stream.clone(),
                self.config,
            )));
        }
        Ok(())
    }

    /// Stops watching the stream (for example before switching back to queued moves).
    pub fn disarm_streaming(&self) {
        lock(&self.stream).armed = false;
    }

    /// The watchdog's verdict, once it has paused or stopped the arm.
    pub fn watchdog_tripped(&self) -> Option<SafetyViolation> {
        lock(&self.stream).tripped.clone()
    }

    /// What keeps the arm from moving now, if anything: a watchdog verdict (servo gap, stale
    /// reports, an external stop), an external stop seen earlier, no report or a stale one.
    /// Returns the newest (fresh, finite) state otherwise. Loops call it every cycle so that
    /// they end naming the lost stream, not a joint deviation measured on stale state.
    pub fn check_state(&self) -> Result<ArmStateSample, ArmError> {
        {
            let s = lock(&self.stream);
            if let Some(v) = &s.tripped {
                return Err(self.refuse(v.clone()));
            }
            if let Some(state) = s.own.external {
                return Err(self.refuse(SafetyViolation::ExternalStop { state }));
            }
        }
        fresh_state(&*self.inner, self.config.max_state_age).map_err(|v| self.refuse(v))
    }

    /// As [`check_state`](Self::check_state), but right after connecting, when the first report
    /// may still be on its way, waits for it (up to five times `max_state_age`).
    pub async fn wait_for_state(&self) -> Result<ArmStateSample, ArmError> {
        match self.check_state() {
            Err(ArmError::Safety {
                violation: SafetyViolation::NoState,
                ..
            }) => self.wait_fresh().await.map_err(|v| self.refuse(v)),
            other => other,
        }
    }

    /// The newest report once it is fresh; a missing one is waited for (five `max_state_age`).
    async fn wait_fresh(&self) -> Result<ArmStateSample, SafetyViolation> {
        let clock = self.inner.clock();
        let deadline = clock.now() + 5 * self.config.max_state_age;
        loop {
            match fresh_state(&*self.inner, self.config.max_state_age) {
                Err(SafetyViolation::NoState) if clock.now() < deadline => {
                    clock.sleep(Duration::from_millis(2)).await;
                }
                other => return other,
            }
        }
    }

    /// Refuses to arm the controller again once someone else stopped, paused or reset it. Before
    /// the rig's first set state 0 (its bring-up) anything goes.
    async fn guard_arming(&self) -> Result<(), ArmError> {
        let own = {
            let s = lock(&self.stream);
            if let Some(state) = s.own.external {
                return Err(self.refuse(SafetyViolation::ExternalStop { state }));
            }
            s.own
        };
        if !own.session {
            return Ok(());
        }
        let status = self.inner.status().await?;
        if status.error.is_set() {
            return Err(ArmError::Controller {
                device: self.device.clone(),
                error: status.error,
                warning: status.warning,
            });
        }
        if own.ours(status.state) {
            return Ok(());
        }
        Err(self.refuse(self.latch_external(status.state)))
    }

    /// Someone else put the controller in `state`: stream disarmed, arming refused from now on.
    fn latch_external(&self, state: u8) -> SafetyViolation {
        let mut s = lock(&self.stream);
        s.armed = false;
        s.own.external = Some(state);
        tracing::error!(
            "{}: the controller went to state {state} without the rig asking: not re-arming it",
            self.device
        );
        SafetyViolation::ExternalStop { state }
    }

    /// Notes a system reset the rig is about to ask for (state 5 follows).
    fn resetting(&self) {
        let mut s = lock(&self.stream);
        s.armed = false;
        s.own.reset = true;
    }

    /// A servo target the controller refused as not ready: if someone else stopped, paused or
    /// reset it meanwhile, that is the error (latched); otherwise the controller's own.
    async fn explain(&self, error: ArmError) -> ArmError {
        if !matches!(error, ArmError::Rejected { .. } | ArmError::NotReady { .. }) {
            return error;
        }
        let own = lock(&self.stream).own;
        match self.inner.status().await {
            Ok(status) if own.session && !status.error.is_set() && !own.ours(status.state) => {
                self.refuse(self.latch_external(status.state))
            }
            _ => error,
        }
    }

    /// A stale or missing state found by a servo call: latched, the arm stopped at once.
    async fn blind(&self, violation: SafetyViolation) -> ArmError {
        let first = {
            let mut s = lock(&self.stream);
            let first = s.armed && s.tripped.is_none();
            if first {
                s.armed = false;
                s.tripped = Some(violation.clone());
                s.own.stopped = true;
            }
            first
        };
        if first {
            tracing::error!("{}: {violation}", self.device);
            if let Err(e) = self.inner.set_state(ArmStateCommand::Stop).await {
                tracing::error!("{}: could not stop the arm: {e}", self.device);
            }
        }
        self.refuse(violation)
    }
}

/// The newest real-time report if it is younger than `limit`, else why not.
fn fresh_state<A: Arm + ?Sized>(
    inner: &A,
    limit: Duration,
) -> Result<ArmStateSample, SafetyViolation> {
    let sample = inner.latest_state().ok_or(SafetyViolation::NoState)?;
    let age = inner
        .clock()
        .now()
        .saturating_duration_since(sample.received);
    if age > limit {
        return Err(SafetyViolation::StaleState {
            age_ms: age.as_secs_f64() * 1000.0,
            limit_ms: limit.as_secs_f64() * 1000.0,
            detail: inner.report_problem(),
        });
    }
    Ok(sample)
}

/// What the watchdog does about a verdict.
enum Action {
    Pause,
    Stop,
    Nothing,
}

/// One look at the stream while it is armed: the verdict and what to do, if anything is wrong.
fn watch_once<A: Arm + ?Sized>(
    inner: &A,
    s: &mut Stream,
    config: &SafetyConfig,
) -> Option<(SafetyViolation, Action)> {
    if !s.armed || s.tripped.is_some() {
        return None;
    }
    let timeout = config.watchdog_timeout;
    let now = inner.clock().now();
    if let Some(t) = s.last_sent
        && now.saturating_duration_since(t) > timeout
    {
        let silent = now.saturating_duration_since(t);
        s.own.paused = true;
        return Some((
            SafetyViolation::WatchdogTripped {
                silent_ms: silent.as_secs_f64() * 1000.0,
                timeout_ms: timeout.as_secs_f64() * 1000.0,
            },
            Action::Pause,
        ));
    }
    let sample = match fresh_state(inner, config.max_state_age) {
        Ok(sample) => sample,
        Err(SafetyViolation::NoState)
            if s.armed_at
                .is_some_and(|t| now.saturating_duration_since(t) <= config.max_state_age) =>
        {
            return None;
        }
        Err(v) => {
            s.own.stopped = true;
            return Some((v, Action::Stop));
        }
    };
    // Only reports that arrived after arming, and two in a row: one in flight while the rig
    // set state 0 may still show the reset before it.
    if s.armed_at.is_some_and(|t| sample.received > t) && !s.own.ours(sample.state) {
        if s.last_foreign == Some(sample.sequence) {
            return None;
        }
        s.last_foreign = Some(sample.sequence);
        s.foreign_reports += 1;
        if s.foreign_reports >= 2 {
            s.own.external = Some(sample.state);
            return Some((
                SafetyViolation::ExternalStop {
                    state: sample.state,
                },
                Action::Nothing,
            ));
        }
    } else {
        s.foreign_reports = 0;
    }
    None
}

async fn run_watchdog<A: Arm + 'static>(
    inner: Arc<A>,
    stream: Arc<Mutex<Stream>>,
    config: SafetyConfig,
) {
    let check =
        (config.watchdog_timeout.min(config.max_state_age) / 10).max(Duration::from_millis(1));
    loop {
        // On a lockstep: a sleeper outside it, on simulated time.
        inner.clock().sleep(check).await;
        let verdict = {
            let mut s = lock(&stream);
            let verdict = watch_once(&*inner, &mut s, &config);
            if let Some((v, _)) = &verdict {
                s.armed = false;
                s.tripped = Some(v.clone());
            }
            verdict
        };
        let Some((violation, action)) = verdict else {
            continue;
        };
        tracing::warn!("{}: {violation}", inner.device());
        let (state, what) = match action {
            Action::Pause => (ArmStateCommand::Pause, "pause"),
            Action::Stop => (ArmStateCommand::Stop, "stop"),
            Action::Nothing => continue,
        };
        if let Err(e) = inner.set_state(state).await {
            tracing::error!(
                "{}: the watchdog could not {what} the arm: {e}",
                inner.device()
            );
        }
    }
}

impl<A: Arm + 'static> Drop for SafeArm<A> {
    fn drop(&mut self) {
        if let Some(handle) = lock(&self.watchdog).take() {
            handle.abort();
        }
    }
}

#[async_trait]
impl<A: Arm + 'static> Arm for SafeArm<A> {
    fn device(&self) -> &str {
        &self.device
    }

    async fn motion_enable(&self, enable: bool) -> Result<(), ArmError> {
        if enable {
            self.guard_arming().await?;
            self.resetting();
        } else {
            let mut s = lock(&self.stream);
            s.armed = false;
            s.own.stopped = true;
        }
        self.inner.motion_enable(enable).await
    }

    async fn set_mode(&self, mode: ArmMode) -> Result<(), ArmError> {
        self.guard_arming().await?;
        self.resetting();
        self.inner.set_mode(mode).await
    }

    async fn set_state(&self, state: ArmStateCommand) -> Result<(), ArmError> {
        match state {
            ArmStateCommand::Run => {
                self.guard_arming().await?;
                self.inner.set_state(state).await?;
                let mut s = lock(&self.stream);
                s.own = Ownership {
                    session: true,
                    ..Ownership::default()
                };
                Ok(())
            }
            ArmStateCommand::Pause => {
                {
                    let mut s = lock(&self.stream);
                    s.armed = false;
                    s.own.paused = true;
                }
                self.inner.set_state(state).await
            }
            ArmStateCommand::Stop => {
                {
                    let mut s = lock(&self.stream);
                    s.armed = false;
                    s.own.stopped = true;
                }
                self.inner.set_state(state).await
            }
        }
    }

    async fn status(&self) -> Result<ArmStatus, ArmError> {
        self.inner.status().await
    }

    async fn move_joints(
        &self,
        target: &XArm6Joints,
        speed: f64,
        acceleration: f64,
    ) -> Result<(), ArmError> {
        self.check_joints(target)?;
        self.check_pose(&self.tcp_of(target)?)?;
        self.check_speed(speed, self.config.max_joint_speed, "joint (rad/s)")?;
        self.inner.move_joints(target, speed, acceleration).await
    }

    async fn move_line(
        &self,
        target: &Transform<ArmBase, Tcp>,
        speed: f64,
        acceleration: f64,
    ) -> Result<(), ArmError> {
        self.check_pose(target.isometry())?;
        self.check_speed(speed, self.config.max_linear_speed, "linear (m/s)")?;
        self.inner.move_line(target, speed, acceleration).await
    }

    async fn wait_until_idle(&self, timeout: Duration) -> Result<(), ArmError> {
        match self.inner.wait_until_idle(timeout).await {
            Err(ArmError::Stopped { device, state }) => {
                let own = lock(&self.stream).own;
                if !own.session || own.ours(state) {
                    Err(ArmError::Stopped { device, state })
                } else {
                    Err(self.refuse(self.latch_external(state)))
                }
            }
            other => other,
        }
    }

    async fn servo_joints(&self, target: &XArm6Joints) -> Result<(), ArmError> {
        self.check_joints(target)?;
        let tcp = self.tcp_of(target)?;
        self.check_pose(&tcp)?;
        self.check_stream_step(&lock(&self.stream), Some(target), &tcp)?;
        if let Err(v) = fresh_state(&*self.inner, self.config.max_state_age) {
            return Err(self.blind(v).await);
        }
        if let Err(e) = self.inner.servo_joints(target).await {
            return Err(self.explain(e).await);
        }
        let mut s = lock(&self.stream);
        s.joints = Some(*target);
        s.tcp = Some(tcp);
        s.last_sent = Some(self.inner.clock().now());
        Ok(())
    }

    async fn servo_cartesian(&self, target: &Transform<ArmBase, Tcp>) -> Result<(), ArmError> {
        let tcp = *target.isometry();
        self.check_pose(&tcp)?;
        self.check_stream_step(&lock(&self.stream), None, &tcp)?;
        if let Err(v) = fresh_state(&*self.inner, self.config.max_state_age) {
            return Err(self.blind(v).await);
        }
        if let Err(e) = self.inner.servo_cartesian(target).await {
            return Err(self.explain(e).await);
        }
        let mut s = lock(&self.stream);
        // The controller solves the IK: the joints of this target are not known here.
        s.joints = None;
        s.tcp = Some(tcp);
        s.last_sent = Some(self.inner.clock().now());
        Ok(())
    }

    async fn joints(&self) -> Result<XArm6Joints, ArmError> {
        self.inner.joints().await
    }

    async fn tcp_pose(&self) -> Result<Transform<ArmBase, Tcp>, ArmError> {
        self.inner.tcp_pose().await
    }

    async fn set_tcp_offset(&self, offset: &Transform<Flange, Tcp>) -> Result<(), ArmError> {
        let iso = offset.isometry();
        let t = iso.translation.vector;
        if t.iter()
            .chain(iso.rotation.coords.iter())
            .any(|v| !v.is_finite())
        {
            return Err(self.refuse(SafetyViolation::NonFinite {
                what: "TCP offset".into(),
            }));
        }
        self.guard_arming().await?;
        self.resetting();
        self.inner.set_tcp_offset(offset).await?;
        *lock(&self.tcp_offset) = *offset.isometry();
        Ok(())
    }

    async fn set_collision_sensitivity(&self, level: u8) -> Result<(), ArmError> {
        self.guard_arming().await?;
        self.resetting();
        self.inner.set_collision_sensitivity(level).await
    }

    async fn clean_error(&self) -> Result<(), ArmError> {
        self.guard_arming().await?;
        self.resetting();
        self.inner.clean_error().await
    }

    async fn clean_warning(&self) -> Result<(), ArmError> {
        self.inner.clean_warning().await
    }

    async fn stop(&self) -> Result<(), ArmError> {
        {
            let mut s = lock(&self.stream);
            s.armed = false;
            s.own.stopped = true;
        }
        self.inner.stop().await
    }

    fn latest_state(&self) -> Option<ArmStateSample> {
        self.inner.latest_state()
    }

    fn clock(&self) -> crate::lockstep::DeviceClock {
        self.inner.clock()
    }

    fn report_problem(&self) -> Option<String> {
        self.inner.report_problem()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_rigs_own_stops_pauses_and_resets_are_its_own() {
        let mut own = Ownership {
            session: true,
            ..Ownership::default()
        };
        for state in 0..=2 {
            assert!(own.ours(state), "{state}");
        }
        for state in 3..=15 {
            assert!(!own.ours(state), "{state}");
        }
        own.paused = true;
        assert!(own.ours(3) && !own.ours(4) && !own.ours(5));
        own.stopped = true;
        assert!(own.ours(4) && own.ours(6) && !own.ours(5));
        own.reset = true;
        assert!(own.ours(5) && !own.ours(7));
    }
}
