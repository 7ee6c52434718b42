//! The safety layer: an [`Arm`] around an [`Arm`] that refuses what would leave the limits before
//! anything is sent, and pauses the arm when a servo stream goes silent.
//!
//! Checks: finite values; joint targets inside the URDF limits shrunk by a margin; per servo cycle
//! at most `max_joint_speed × servo_period` on every joint and `max_cartesian_step` of TCP motion;
//! TCP targets inside a workspace box; queued moves no faster than the configured speeds. The
//! watchdog: once streaming is armed, a gap of more than `watchdog_timeout` between servo targets
//! pauses the arm (set state 3) and refuses further targets until [`SafeArm::arm_streaming`] is
//! called again, which re-seeds the target from the current pose so that nothing jumps on resume.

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
        if speed > limit {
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
                if step > max_step {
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
            if step > self.config.max_cartesian_step {
                return Err(self.refuse(SafetyViolation::CartesianStep {
                    step_mm: step * 1000.0,
                    limit_mm: self.config.max_cartesian_step * 1000.0,
                }));
            }
        }
        Ok(())
    }

    /// Arms servo streaming: reads the current joints and pose, makes them the reference for the
    /// step checks, sends them as the servo target (so that resuming does not jump to a stale
    /// target), sets the state to run, and starts the watchdog.
    pub async fn arm_streaming(&self) -> Result<(), ArmError> {
        let joints = self.inner.joints().await?;
        let tcp = self.tcp_of(&joints)?;
        self.inner.servo_joints(&joints).await?;
        self.inner.set_state(ArmStateCommand::Run).await?;
        {
            let mut s = lock(&self.stream);
            *s = Stream {
                armed: true,
                joints: Some(joints),
                tcp: Some(tcp),
                last_sent: Some(Instant::now()),
                tripped: None,
            };
        }
        let mut watchdog = lock(&self.watchdog);
        if watchdog.as_ref().is_none_or(|h| h.is_finished()) {
            *watchdog = Some(tokio::spawn(run_watchdog(
                self.inner.clone(),
                self.stream.clone(),
                self.config.watchdog_timeout,
            )));
        }
        Ok(())
    }

    /// Stops watching the stream (for example before switching back to queued moves).
    pub fn disarm_streaming(&self) {
        lock(&self.stream).armed = false;
    }

    /// The watchdog's verdict, once it has paused the arm.
    pub fn watchdog_tripped(&self) -> Option<SafetyViolation> {
        lock(&self.stream).tripped.clone()
    }
}

async fn run_watchdog<A: Arm + 'static>(
    inner: Arc<A>,
    stream: Arc<Mutex<Stream>>,
    timeout: Duration,
) {
    let check = (timeout / 10).max(Duration::from_millis(1));
    loop {
        tokio::time::sleep(check).await;
        let silent = {
            let mut s = lock(&stream);
            match s.last_sent {
                Some(t) if s.armed && s.tripped.is_none() && t.elapsed() > timeout => {
                    let silent = t.elapsed();
                    s.armed = false;
                    s.tripped = Some(SafetyViolation::WatchdogTripped {
                        silent_ms: silent.as_secs_f64() * 1000.0,
                        timeout_ms: timeout.as_secs_f64() * 1000.0,
                    });
                    Some(silent)
                }
                _ => None,
            }
        };
        if let Some(silent) = silent {
            tracing::warn!(
                "{}: no servo target for {:.0} ms: pausing the arm",
                inner.device(),
                silent.as_secs_f64() * 1000.0
            );
            if let Err(e) = inner.set_state(ArmStateCommand::Pause).await {
                tracing::error!(
                    "{}: the watchdog could not pause the arm: {e}",
                    inner.device()
                );
            }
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
        self.inner.motion_enable(enable).await
    }

    async fn set_mode(&self, mode: ArmMode) -> Result<(), ArmError> {
        if mode != ArmMode::Servo {
            self.disarm_streaming();
        }
        self.inner.set_mode(mode).await
    }

    async fn set_state(&self, state: ArmStateCommand) -> Result<(), ArmError> {
        self.inner.set_state(state).await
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
        self.inner.wait_until_idle(timeout).await
    }

    async fn servo_joints(&self, target: &XArm6Joints) -> Result<(), ArmError> {
        self.check_joints(target)?;
        let tcp = self.tcp_of(target)?;
        self.check_pose(&tcp)?;
        self.check_stream_step(&lock(&self.stream), Some(target), &tcp)?;
        self.inner.servo_joints(target).await?;
        let mut s = lock(&self.stream);
        s.joints = Some(*target);
        s.tcp = Some(tcp);
        s.last_sent = Some(Instant::now());
        Ok(())
    }

    async fn servo_cartesian(&self, target: &Transform<ArmBase, Tcp>) -> Result<(), ArmError> {
        let tcp = *target.isometry();
        self.check_pose(&tcp)?;
        self.check_stream_step(&lock(&self.stream), None, &tcp)?;
        self.inner.servo_cartesian(target).await?;
        let mut s = lock(&self.stream);
        // The controller solves the IK: the joints of this target are not known here.
        s.joints = None;
        s.tcp = Some(tcp);
        s.last_sent = Some(Instant::now());
        Ok(())
    }

    async fn joints(&self) -> Result<XArm6Joints, ArmError> {
        self.inner.joints().await
    }

    async fn tcp_pose(&self) -> Result<Transform<ArmBase, Tcp>, ArmError> {
        self.inner.tcp_pose().await
    }

    async fn set_tcp_offset(&self, offset: &Transform<Flange, Tcp>) -> Result<(), ArmError> {
        self.inner.set_tcp_offset(offset).await?;
        *lock(&self.tcp_offset) = *offset.isometry();
        Ok(())
    }

    async fn set_collision_sensitivity(&self, level: u8) -> Result<(), ArmError> {
        self.inner.set_collision_sensitivity(level).await
    }

    async fn clean_error(&self) -> Result<(), ArmError> {
        self.inner.clean_error().await
    }

    async fn clean_warning(&self) -> Result<(), ArmError> {
        self.inner.clean_warning().await
    }

    async fn stop(&self) -> Result<(), ArmError> {
        self.disarm_streaming();
        self.inner.stop().await
    }

    fn latest_state(&self) -> Option<ArmStateSample> {
        self.inner.latest_state()
    }
}
