//! A faithful xArm6 controller emulator: the state machine, queued and servo motion, errors, and
//! the reports, served over TCP on the real protocol so that our driver and the official SDK can
//! drive it.
//!
//! [`Controller`] is the controller itself, a plain synchronous state machine stepped with a time
//! step (tests can drive it directly); [`XArmEmulator`] serves it on a command port and three
//! report ports and steps it on a fixed tick.
//!
//! What it does, following the notes' §3.6 and §5:
//! - power-on in state 4, mode 0, motors disabled; motion enable, set mode, clean error, TCP offset
//!   and collision sensitivity are "system resets" (queue cleared, state 5) and set state 0 makes
//!   it ready (state 2);
//! - mode 0 queues joint and linear moves (trapezoidal profiles under the requested and the
//!   controller's speed and acceleration limits; linear moves interpolate the TCP and solve IK
//!   every tick); state 1 while moving, 2 when the queue is empty;
//! - mode 1 executes the latest servo target at the joints' maximum speed; a TCP faster than the
//!   servo-mode guard (1.2 m/s) raises C60;
//! - a target outside the joint limits raises C23, an unreachable Cartesian target W14 (not
//!   queued); any error puts the controller into state 4 and mode 0;
//! - the pose is the forward kinematics of the joints (from the URDF) with the TCP offset;
//!   torques are gravity torques of point masses at the link origins.
//!
//! Deliberate simplifications: servo commands outside mode 1 and queued moves outside mode 0 are
//! answered with the "invalid" status bit and ignored (a real controller executes some of them,
//! violently); modes other than 0 and 1 are refused the same way; no feedback packets are sent
//! (the SDK then polls the state, as it does with older firmware).

use std::collections::VecDeque;
use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use retarget::geometry::{ArmBase, Flange, Rpy, Tcp, Transform};
use retarget::robots::{IkOptions, XArm6, XArm6Joints};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinSet;

use crate::lockstep::{Actor, DeviceClock, Role};
use crate::xarm::codec::{
    CartesianPose, ProtocolId, ReplyFrame, Request, RequestFrame, Status, VersionInfo, f32_bytes,
};
use crate::xarm::codes::{ControllerError, ControllerWarning};
use crate::xarm::report::{Report, ReportCommon, ReportKind, ReportNormal, ReportRich};

/// Controller states (report byte 4 low nibble, register 13).
pub mod state {
    pub const MOVING: u8 = 1;
    pub const READY: u8 = 2;
    pub const PAUSED: u8 = 3;
    pub const STOPPED: u8 = 4;
    pub const SYSTEM_RESET: u8 = 5;
}

/// Settings of the emulated controller.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    pub host: IpAddr,
    /// 0 picks a free port (tests); the real controller uses 502, 30001, 30002, 30003.
    pub command_port: u16,
    pub normal_port: u16,
    pub rich_port: u16,
    pub real_time_port: u16,
    /// What register 1 answers.
    pub version: VersionInfo,
    /// Motion is integrated at this rate.
    pub tick_hz: f64,
    pub normal_report_hz: f64,
    pub rich_report_hz: f64,
    pub real_time_report_hz: f64,
    /// The controller's joint speed (rad/s) and acceleration (rad/s²) limits.
    pub max_joint_speed: f64,
    pub max_joint_acceleration: f64,
    /// Servo-mode TCP speed guard (m/s), C60 above it.
    pub servo_tcp_speed_limit: f64,
    /// Joints at power-on.
    pub initial_joints: XArm6Joints,
    /// Point masses (kg) at the origins of link1 … link6, for the torque estimate.
    pub link_masses: [f64; 6],
    /// What the tick and the report streams wait on: the machine's clock, or a simulated rig's
    /// lockstep (where they are actors: [`crate::lockstep`]).
    pub clock: DeviceClock,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            host: IpAddr::V4(Ipv4Addr::LOCALHOST),
            command_port: 0,
            normal_port: 0,
            rich_port: 0,
            real_time_port: 0,
            version: VersionInfo {
                axis: 6,
                robot_type: 6,
                arm_sn: "XI1202".into(),
                control_box_sn: "AC1302".into(),
                major: 2,
                minor: 6,
                revision: 0,
            },
            tick_hz: 250.0,
            normal_report_hz: 5.0,
            rich_report_hz: 5.0,
            real_time_report_hz: 100.0,
            max_joint_speed: std::f64::consts::PI,
            max_joint_acceleration: 20.0,
            servo_tcp_speed_limit: 1.2,
            initial_joints: XArm6Joints([0.0, -0.3, -1.2, 0.0, 1.5, 0.0]),
            // Roughly the xArm6 link masses (12.2 kg arm in all).
            link_masses: [2.2, 2.3, 2.0, 1.3, 1.1, 0.4],
            clock: DeviceClock::Wall,
        }
    }
}

impl EmulatorConfig {
    /// The real controller's ports on `host`.
    pub fn real_ports(host: IpAddr) -> Self {
        Self {
            host,
            command_port: super::COMMAND_PORT,
            normal_port: super::NORMAL_REPORT_PORT,
            rich_port: super::RICH_REPORT_PORT,
            real_time_port: super::REAL_TIME_REPORT_PORT,
            ..Self::default()
        }
    }
}

/// Time along a trapezoidal (or triangular) velocity profile over `distance`.
#[derive(Debug, Clone, Copy)]
struct Profile {
    distance: f64,
    speed: f64,
    acceleration: f64,
}

impl Profile {
    fn new(distance: f64, speed: f64, acceleration: f64) -> Self {
        Self {
            distance,
            speed,
            acceleration,
        }
    }

    fn duration(&self) -> f64 {
        if self.distance <= 0.0 {
            return 0.0;
        }
        let ramp = self.speed / self.acceleration;
        let ramp_distance = self.acceleration * ramp * ramp;
        if ramp_distance >= self.distance {
            2.0 * (self.distance / self.acceleration).sqrt()
        } else {
            2.0 * ramp + (self.distance - ramp_distance) / self.speed
        }
    }

    /// The fraction of the distance covered after `t` seconds.
    fn fraction(&self, t: f64) -> f64 {
        let total = self.duration();
        if total <= 0.0 || t >= total {
            return 1.0;
        }
        let a = self.acceleration;
        let peak = self.speed.min((a * self.distance).sqrt());
        let ramp = peak / a;
        let covered = if t < ramp {
            0.5 * a * t * t
        } else if t < total - ramp {
            0.5 * a * ramp * ramp + peak * (t - ramp)
        } else {
            let left = total - t;
            self.distance - 0.5 * a * left * left
        };
        (covered / self.distance).clamp(0.0, 1.0)
    }
}

#[derive(Debug, Clone)]
enum Motion {
    Joint {
        start: [f64; 6],
        target: [f64; 6],
        profile: Profile,
    },
    Line {
        start: Isometry3<f64>,
        target: Isometry3<f64>,
        profile: Profile,
    },
}

#[derive(Debug, Clone)]
enum Queued {
    Joint {
        target: [f64; 6],
        speed: f64,
        acceleration: f64,
    },
    /// TCP target.
    Line {
        target: Isometry3<f64>,
        speed: f64,
        acceleration: f64,
    },
}

/// The emulated controller.
#[derive(Debug)]
pub struct Controller {
    config: EmulatorConfig,
    arm: XArm6,
    state: u8,
    mode: u8,
    enabled: bool,
    error: ControllerError,
    warning: ControllerWarning,
    joints: [f64; 6],
    velocities: [f64; 6],
    queue: VecDeque<Queued>,
    active: Option<(Motion, f64)>,
    servo_target: Option<[f64; 6]>,
    /// The TCP offset in the flange frame.
    tcp_offset: Isometry3<f64>,
    tcp_offset_wire: CartesianPose,
    collision_sensitivity: u8,
    teach_sensitivity: u8,
    /// Last commanded TCP pose, for move_line's "keep this coordinate" (+∞).
    last_tcp_target: Option<CartesianPose>,
    tcp_speed: f64,
    counter: u32,
    requests: u64,
}

fn isometry_of(pose: &CartesianPose) -> Isometry3<f64> {
    let [r, p, y] = pose.rpy;
    Isometry3::from_parts(
        Vector3::from(pose.position).into(),
        UnitQuaternion::from_rotation_matrix(&Rpy::new(r, p, y).to_rotation()),
    )
}

fn pose_of(isometry: &Isometry3<f64>) -> CartesianPose {
    let (r, p, y) = isometry.rotation.euler_angles();
    let t = isometry.translation.vector;
    CartesianPose {
        position: [t.x, t.y, t.z],
        rpy: [r, p, y],
    }
}

impl Controller {
    pub fn new(config: EmulatorConfig) -> Result<Self, retarget::Error> {
        let arm = XArm6::builtin()?;
        Ok(Self {
            joints: config.initial_joints.0,
            config,
            arm,
            state: state::STOPPED,
            mode: 0,
            enabled: false,
            error: ControllerError(0),
            warning: ControllerWarning(0),
            velocities: [0.0; 6],
            queue: VecDeque::new(),
            active: None,
            servo_target: None,
            tcp_offset: Isometry3::identity(),
            tcp_offset_wire: CartesianPose::default(),
            collision_sensitivity: 3,
            teach_sensitivity: 3,
            last_tcp_target: None,
            tcp_speed: 0.0,
            counter: 0,
            requests: 0,
        })
    }

    pub fn state(&self) -> u8 {
        self.state
    }
    pub fn mode(&self) -> u8 {
        self.mode
    }
    pub fn error(&self) -> ControllerError {
        self.error
    }
    pub fn warning(&self) -> ControllerWarning {
        self.warning
    }
    pub fn joints(&self) -> XArm6Joints {
        XArm6Joints(self.joints)
    }

    /// Queued commands, the one being executed included.
    pub fn cmdnum(&self) -> u16 {
        (self.queue.len() + usize::from(self.active.is_some())) as u16
    }

    fn flange(&self, q: &[f64; 6]) -> Isometry3<f64> {
        self.arm
            .flange_pose(&XArm6Joints(*q))
            .map(|t| *t.isometry())
            .unwrap_or_else(|_| Isometry3::identity())
    }

    /// The TCP pose (flange with the offset) for joints `q`.
    fn tcp(&self, q: &[f64; 6]) -> Isometry3<f64> {
        self.flange(q) * self.tcp_offset
    }

    pub fn tcp_pose(&self) -> Transform<ArmBase, Tcp> {
        Transform::from_isometry(self.tcp(&self.joints))
    }

    fn ik_for_tcp(&self, tcp: &Isometry3<f64>, seed: &[f64; 6]) -> Option<[f64; 6]> {
        let flange: Transform<ArmBase, Flange> =
            Transform::from_isometry(tcp * self.tcp_offset.inverse());
        self.arm
            .inverse_kinematics(&flange, &XArm6Joints(*seed), &IkOptions::default())
            .ok()
            .map(|q| q.0)
    }

    /// The six arm joints of a 7-joint wire target, or C23 raised when they leave the limits.
    fn joint_target(&mut self, joints: &[f64; 7]) -> Option<[f64; 6]> {
        let target = [
            joints[0], joints[1], joints[2], joints[3], joints[4], joints[5],
        ];
        if self.within_limits(&target) {
            Some(target)
        } else {
            self.raise(ControllerError::C23);
            None
        }
    }

    fn within_limits(&self, q: &[f64; 6]) -> bool {
        self.arm.check_limits(&XArm6Joints(*q)).is_ok()
    }

    fn ready(&self) -> bool {
        self.enabled && !self.error.is_set() && matches!(self.state, 0..=3)
    }

    /// The status byte every reply carries.
    fn status(&self) -> u8 {
        let mut s = 0;
        if !self.enabled || matches!(self.state, state::STOPPED | state::SYSTEM_RESET) {
            s |= Status::NOT_READY;
        }
        if self.warning.is_set() {
            s |= Status::WARNING;
        }
        if self.error.is_set() {
            s |= Status::ERROR;
        }
        s
    }

    fn raise(&mut self, error: ControllerError) {
        tracing::info!(target: "xarm_emulator", "error {error}");
        self.error = error;
        self.state = state::STOPPED;
        self.mode = 0;
        self.clear_motion();
    }

    fn clear_motion(&mut self) {
        self.queue.clear();
        self.active = None;
        self.servo_target = None;
        self.velocities = [0.0; 6];
    }

    /// A "system reset": the queue is cleared and set state 0 is needed again.
    fn system_reset(&mut self) {
        self.clear_motion();
        self.state = state::SYSTEM_RESET;
    }

    /// Requests handled since power-on.
    pub fn requests(&self) -> u64 {
        self.requests
    }

    /// Handles one request; returns the extra status bits and the reply payload.
    pub fn handle(&mut self, request: &Request) -> (u8, Vec<u8>) {
        self.requests += 1;
        match request {
            Request::GetVersion => (0, self.config.version.encode()),
            Request::GetRobotSn => (0, self.robot_sn()),
            Request::MotionEnable { servo, enable } => self.motion_enable(*servo, *enable),
            Request::SetState(s) => self.set_state(*s),
            Request::GetState => (0, vec![self.state]),
            Request::GetCmdNum => (0, self.cmdnum().to_be_bytes().to_vec()),
            Request::GetErrorWarn => (0, vec![self.error.0, self.warning.0]),
            Request::CleanError => {
                self.error = ControllerError(0);
                self.system_reset();
                (0, Vec::new())
            }
            Request::CleanWarn => {
                self.warning = ControllerWarning(0);
                (0, Vec::new())
            }
            Request::SetMode { mode, .. } => self.set_mode(*mode),
            Request::MoveJoint {
                joints,
                speed,
                acceleration,
                ..
            } => self.queue_joint_move(joints, *speed, *acceleration),
            Request::MoveLine {
                pose,
                speed,
                acceleration,
                ..
            } => self.queue_line_move(pose, *speed, *acceleration),
            Request::ServoJ { joints, .. } => self.servo_joints(joints),
            Request::ServoCart {
                pose, tool_frame, ..
            } => self.servo_cartesian(pose, *tool_frame),
            Request::SetTcpOffset(offset) => self.set_tcp_offset(offset),
            Request::SetCollisionSensitivity(s) => self.set_collision_sensitivity(*s),
            Request::GetTcpPose => {
                let pose = pose_of(&self.tcp(&self.joints)).to_wire();
                (0, f32_bytes(&pose))
            }
            Request::GetJointPos { num } => (0, self.joint_state_payload(*num)),
            Request::GetJointTorques => (0, f32_bytes(&self.padded(&self.torques()))),
            Request::SetFeedbackType(_) | Request::FeedbackCheck => (0, Vec::new()),
            Request::Other { register, .. } => {
                tracing::debug!(target: "xarm_emulator", "unhandled register {register}");
                (0, Vec::new())
            }
        }
    }

    /// The robot SN reply: arm and control box serials, NUL-terminated, in 40 bytes.
    fn robot_sn(&self) -> Vec<u8> {
        let mut sn = format!(
            "{}\0{}\0",
            self.config.version.arm_sn, self.config.version.control_box_sn
        )
        .into_bytes();
        sn.resize(40, 0);
        sn
    }

    /// Motion enable: enabling is a system reset, disabling stops the arm.
    fn motion_enable(&mut self, servo: u8, enable: bool) -> (u8, Vec<u8>) {
        if servo != 8 && !(1..=6).contains(&servo) {
            return (Status::INVALID, Vec::new());
        }
        self.enabled = enable;
        if enable {
            self.system_reset();
        } else {
            self.clear_motion();
            self.state = state::STOPPED;
        }
        (0, Vec::new())
    }

    /// Set state: 0 runs (moving or ready), 3 pauses, 4 and 6 stop; others are invalid.
    fn set_state(&mut self, s: u8) -> (u8, Vec<u8>) {
        match s {
            0 => {
                if self.enabled && !self.error.is_set() {
                    self.state = if self.cmdnum() > 0 {
                        state::MOVING
                    } else {
                        state::READY
                    };
                }
            }
            3 => {
                if self.ready() {
                    self.state = state::PAUSED;
                }
            }
            4 | 6 => {
                self.clear_motion();
                self.state = state::STOPPED;
            }
            _ => return (Status::INVALID, Vec::new()),
        }
        (0, Vec::new())
    }

    /// Set mode: only 0 (queued) and 1 (servo) are emulated; a change is a system reset.
    fn set_mode(&mut self, mode: u8) -> (u8, Vec<u8>) {
        if !matches!(mode, 0 | 1) {
            return (Status::INVALID, Vec::new());
        }
        self.mode = mode;
        self.system_reset();
        (0, Vec::new())
    }

    /// Queues a joint move (mode 0 only) under the controller's speed and acceleration limits.
    fn queue_joint_move(
        &mut self,
        joints: &[f64; 7],
        speed: f64,
        acceleration: f64,
    ) -> (u8, Vec<u8>) {
        if self.mode != 0 || !self.ready() {
            return (Status::INVALID, Vec::new());
        }
        let Some(target) = self.joint_target(joints) else {
            return (0, Vec::new());
        };
        self.queue.push_back(Queued::Joint {
            target,
            speed: speed.clamp(1e-4, self.config.max_joint_speed),
            acceleration: acceleration.clamp(0.01, self.config.max_joint_acceleration),
        });
        self.state = state::MOVING;
        (0, 1u16.to_be_bytes().to_vec())
    }

    /// Queues a linear move (mode 0 only); an unreachable target raises W14 and is not queued.
    fn queue_line_move(
        &mut self,
        pose: &CartesianPose,
        speed: f64,
        acceleration: f64,
    ) -> (u8, Vec<u8>) {
        if self.mode != 0 || !self.ready() {
            return (Status::INVALID, Vec::new());
        }
        let pose = self.with_kept_coordinates(pose);
        let target = isometry_of(&pose);
        match self.ik_for_tcp(&target, &self.end_of_queue()) {
            Some(q) if self.within_limits(&q) => {}
            _ => {
                self.warning = ControllerWarning::W14;
                return (Status::INVALID, Vec::new());
            }
        }
        self.last_tcp_target = Some(pose);
        self.queue.push_back(Queued::Line {
            target,
            speed: speed.clamp(1e-4, 1.0),
            acceleration: acceleration.clamp(1e-3, 50.0),
        });
        self.state = state::MOVING;
        (0, 1u16.to_be_bytes().to_vec())
    }

    /// `pose` with each +∞ (non-finite) coordinate taken from the last commanded (or current) pose.
    fn with_kept_coordinates(&self, pose: &CartesianPose) -> CartesianPose {
        let base = self
            .last_tcp_target
            .unwrap_or_else(|| pose_of(&self.tcp(&self.end_of_queue())));
        let mut pose = *pose;
        for (v, b) in pose.position.iter_mut().zip(base.position) {
            if !v.is_finite() {
                *v = b;
            }
        }
        for (v, b) in pose.rpy.iter_mut().zip(base.rpy) {
            if !v.is_finite() {
                *v = b;
            }
        }
        pose
    }

    /// A mode-1 joint target: the latest one wins.
    fn servo_joints(&mut self, joints: &[f64; 7]) -> (u8, Vec<u8>) {
        if self.mode != 1 || !self.ready() {
            return (Status::INVALID, Vec::new());
        }
        let Some(target) = self.joint_target(joints) else {
            return (0, Vec::new());
        };
        self.servo_target = Some(target);
        (0, Vec::new())
    }

    /// A mode-1 Cartesian target (base or tool frame), solved by IK; C23 or C21 when it fails.
    fn servo_cartesian(&mut self, pose: &CartesianPose, tool_frame: bool) -> (u8, Vec<u8>) {
        if self.mode != 1 || !self.ready() {
            return (Status::INVALID, Vec::new());
        }
        let seed = self.servo_target.unwrap_or(self.joints);
        let mut target = isometry_of(pose);
        if tool_frame {
            target = self.tcp(&seed) * target;
        }
        match self.ik_for_tcp(&target, &seed) {
            Some(q) if self.within_limits(&q) => self.servo_target = Some(q),
            Some(_) => self.raise(ControllerError::C23),
            None => self.raise(ControllerError::C21),
        }
        (0, Vec::new())
    }

    /// A new TCP offset: mode 0 and a system reset, and move_line forgets its last target.
    fn set_tcp_offset(&mut self, offset: &CartesianPose) -> (u8, Vec<u8>) {
        self.tcp_offset = isometry_of(offset);
        self.tcp_offset_wire = *offset;
        self.last_tcp_target = None;
        self.mode = 0;
        self.system_reset();
        (0, Vec::new())
    }

    /// A collision sensitivity of 0–5: mode 0 and a system reset; above 5 is invalid.
    fn set_collision_sensitivity(&mut self, s: u8) -> (u8, Vec<u8>) {
        if s > 5 {
            return (Status::INVALID, Vec::new());
        }
        self.collision_sensitivity = s;
        self.mode = 0;
        self.system_reset();
        (0, Vec::new())
    }

    /// The joint-state reply: positions, then velocities and torques as the count asks (1–3).
    fn joint_state_payload(&self, num: Option<u8>) -> Vec<u8> {
        let mut values: Vec<f32> = self.padded(&self.joints);
        let count = num.map_or(1, |n| (n & 0x0F).clamp(1, 3));
        if count >= 2 {
            values.extend(self.padded(&self.velocities));
        }
        if count >= 3 {
            values.extend(self.padded(&self.torques()));
        }
        f32_bytes(&values)
    }

    fn padded(&self, six: &[f64; 6]) -> Vec<f32> {
        let mut v: Vec<f32> = six.iter().map(|x| *x as f32).collect();
        v.push(0.0);
        v
    }

    /// Where the joints will be when the queue has run: the seed for planning a new move.
    fn end_of_queue(&self) -> [f64; 6] {
        let mut q = match &self.active {
            Some((Motion::Joint { target, .. }, _)) => *target,
            _ => self.joints,
        };
        for queued in &self.queue {
            match queued {
                Queued::Joint { target, .. } => q = *target,
                Queued::Line { target, .. } => {
                    if let Some(solution) = self.ik_for_tcp(target, &q) {
                        q = solution;
                    }
                }
            }
        }
        q
    }

    /// Gravity torques of point masses at the link origins: τ = −Σ Jᵀ m g.
    fn torques(&self) -> [f64; 6] {
        let tree = self.arm.tree();
        let mut tau = [0.0; 6];
        let gravity = Vector3::new(0.0, 0.0, -9.81);
        for (i, mass) in self.config.link_masses.iter().enumerate() {
            let Ok(link) = tree.link_id(&format!("link{}", i + 1)) else {
                continue;
            };
            if let Ok(jac) = tree.position_jacobian(&self.joints, link, &Point3::origin()) {
                let force = gravity * *mass;
                for (j, t) in tau.iter_mut().enumerate() {
                    *t -= jac.column(j).dot(&force);
                }
            }
        }
        tau
    }

    /// Advances the motion by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        self.counter = self.counter.wrapping_add(1);
        let before = self.tcp(&self.joints).translation.vector;
        let previous = self.joints;
        if self.ready() && self.state != state::PAUSED {
            match self.mode {
                0 => self.step_queue(dt),
                1 => self.step_servo(dt),
                _ => {}
            }
        }
        for (v, (q, p)) in self
            .velocities
            .iter_mut()
            .zip(self.joints.iter().zip(previous))
        {
            *v = if dt > 0.0 { (q - p) / dt } else { 0.0 };
        }
        let after = self.tcp(&self.joints).translation.vector;
        // Over at least one controller cycle, as the controller's fixed-rate loop measures it: a
        // tick that comes a fraction of a cycle after the previous one (the emulator's thread
        // preempted between two ticks) must not fake a speed.
        let cycle = 1.0 / self.config.tick_hz.max(1.0);
        self.tcp_speed = if dt > 0.0 {
            (after - before).norm() / dt.max(cycle)
        } else {
            0.0
        };
        if self.mode == 1 && self.tcp_speed > self.config.servo_tcp_speed_limit {
            self.raise(ControllerError::C60);
        }
    }

    fn step_queue(&mut self, dt: f64) {
        if self.active.is_none() {
            let Some(next) = self.queue.pop_front() else {
                if self.state == state::MOVING {
                    self.state = state::READY;
                }
                return;
            };
            self.active = Some((self.plan(next), 0.0));
            self.state = state::MOVING;
        }
        let Some((motion, elapsed)) = self.active.as_mut() else {
            return;
        };
        *elapsed += dt;
        let t = *elapsed;
        let motion = motion.clone();
        let (done, q) = match &motion {
            Motion::Joint {
                start,
                target,
                profile,
            } => {
                let s = profile.fraction(t);
                let mut q = *start;
                for (i, v) in q.iter_mut().enumerate() {
                    *v += s * (target[i] - start[i]);
                }
                (s >= 1.0, Some(q))
            }
            Motion::Line {
                start,
                target,
                profile,
            } => {
                let s = profile.fraction(t);
                let position = start.translation.vector.lerp(&target.translation.vector, s);
                let rotation = start.rotation.slerp(&target.rotation, s);
                let pose = Isometry3::from_parts(position.into(), rotation);
                (s >= 1.0, self.ik_for_tcp(&pose, &self.joints))
            }
        };
        match q {
            Some(q) if self.within_limits(&q) => self.joints = q,
            Some(_) => return self.raise(ControllerError::C23),
            None => return self.raise(ControllerError::C21),
        }
        if done {
            self.active = None;
            if self.queue.is_empty() {
                self.state = state::READY;
            }
        }
    }

    fn plan(&self, queued: Queued) -> Motion {
        match queued {
            Queued::Joint {
                target,
                speed,
                acceleration,
            } => {
                let distance = self
                    .joints
                    .iter()
                    .zip(target)
                    .map(|(a, b)| (b - a).abs())
                    .fold(0.0, f64::max);
                Motion::Joint {
                    start: self.joints,
                    target,
                    profile: Profile::new(distance, speed, acceleration),
                }
            }
            Queued::Line {
                target,
                speed,
                acceleration,
            } => {
                let start = self.tcp(&self.joints);
                let distance = (target.translation.vector - start.translation.vector).norm();
                let angle = start.rotation.angle_to(&target.rotation);
                // A pure rotation runs at the same fraction of 180 °/s as the speed is of 1 m/s.
                let linear = Profile::new(distance, speed, acceleration);
                let angular = Profile::new(
                    angle,
                    speed * std::f64::consts::PI,
                    acceleration * std::f64::consts::PI,
                );
                let profile = if angular.duration() > linear.duration() {
                    angular
                } else {
                    linear
                };
                Motion::Line {
                    start,
                    target,
                    profile,
                }
            }
        }
    }

    fn step_servo(&mut self, dt: f64) {
        let Some(target) = self.servo_target else {
            return;
        };
        let max_step = self.config.max_joint_speed * dt;
        for (q, t) in self.joints.iter_mut().zip(target) {
            *q += (t - *q).clamp(-max_step, max_step);
        }
    }

    /// The report packet of this instant.
    pub fn report(&self) -> Report {
        let mask = if self.enabled { 0x3F } else { 0 };
        Report {
            common: ReportCommon {
                state: self.state,
                mode: self.mode,
                cmdnum: self.cmdnum(),
                joints: pad7(&self.joints),
                pose: pose_of(&self.tcp(&self.joints)),
                torques: pad7(&self.torques()),
            },
            normal: Some(ReportNormal {
                brakes: mask,
                enabled: mask,
                error: self.error,
                warning: self.warning,
                tcp_offset: self.tcp_offset_wire,
                payload_mass: 0.0,
                payload_com: [0.0; 3],
                collision_sensitivity: self.collision_sensitivity,
                teach_sensitivity: self.teach_sensitivity,
                gravity_direction: [0.0, 0.0, -1.0],
            }),
            rich: Some(ReportRich {
                robot_type: self.config.version.robot_type,
                axis: self.config.version.axis,
                firmware: format!(
                    "v{}.{}.{}",
                    self.config.version.major,
                    self.config.version.minor,
                    self.config.version.revision
                ),
                tcp_limits: [100.0, 0.001, 50.0, 0.0001, 1.0],
                joint_limits: [
                    500.0,
                    0.01,
                    self.config.max_joint_acceleration,
                    1e-4,
                    self.config.max_joint_speed,
                ],
                rotation_limits: [500.0, 20.0],
                temperatures: [35, 36, 37, 34, 33, 32, 0],
                tcp_speed: self.tcp_speed,
                joint_speeds: pad7(&self.velocities),
                counter: self.counter,
                ..Default::default()
            }),
            force_torque: None,
        }
    }
}

fn pad7(six: &[f64; 6]) -> [f64; 7] {
    [six[0], six[1], six[2], six[3], six[4], six[5], 0.0]
}

/// The addresses an emulator listens on.
#[derive(Debug, Clone, Copy)]
pub struct EmulatorAddresses {
    pub command: SocketAddr,
    pub normal: SocketAddr,
    pub rich: SocketAddr,
    pub real_time: SocketAddr,
}

/// The emulator serving a [`Controller`] over TCP. Dropping it (or [`shutdown`](Self::shutdown))
/// stops every task and closes every socket.
#[derive(Debug)]
pub struct XArmEmulator {
    controller: Arc<Mutex<Controller>>,
    addresses: EmulatorAddresses,
    tasks: JoinSet<()>,
}

fn lock(controller: &Mutex<Controller>) -> MutexGuard<'_, Controller> {
    // A panic while holding the lock leaves a usable controller: keep serving.
    controller
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl XArmEmulator {
    /// Binds every port and starts serving. Must be called inside a tokio runtime.
    pub async fn start(config: EmulatorConfig) -> io::Result<Self> {
        let bind = |port: u16| TcpListener::bind(SocketAddr::new(config.host, port));
        let command = bind(config.command_port)
            .await
            .map_err(|e| named(e, "command", config.command_port))?;
        let normal = bind(config.normal_port)
            .await
            .map_err(|e| named(e, "normal report", config.normal_port))?;
        let rich = bind(config.rich_port)
            .await
            .map_err(|e| named(e, "rich report", config.rich_port))?;
        let real_time = bind(config.real_time_port)
            .await
            .map_err(|e| named(e, "real-time report", config.real_time_port))?;
        let addresses = EmulatorAddresses {
            command: command.local_addr()?,
            normal: normal.local_addr()?,
            rich: rich.local_addr()?,
            real_time: real_time.local_addr()?,
        };
        let controller = Controller::new(config.clone())
            .map_err(|e| io::Error::other(format!("xArm emulator: {e}")))?;
        let controller = Arc::new(Mutex::new(controller));
        let mut tasks = JoinSet::new();
        tasks.spawn(serve_commands(command, controller.clone()));
        for (listener, kind, hz) in [
            (normal, ReportKind::Normal, config.normal_report_hz),
            (rich, ReportKind::Rich, config.rich_report_hz),
            (real_time, ReportKind::RealTime, config.real_time_report_hz),
        ] {
            tasks.spawn(serve_reports(
                listener,
                controller.clone(),
                kind,
                hz,
                config.clock.clone(),
            ));
        }
        match &config.clock {
            DeviceClock::Wall => tasks.spawn(run_ticks(controller.clone(), config.tick_hz)),
            DeviceClock::Lockstep(clock) => tasks.spawn(run_ticks_on(
                controller.clone(),
                config.tick_hz,
                clock.actor(Role::Device),
            )),
        };
        tracing::info!(
            target: "xarm_emulator",
            "xArm emulator listening: command {}, reports {} / {} / {}",
            addresses.command,
            addresses.normal,
            addresses.rich,
            addresses.real_time
        );
        Ok(Self {
            controller,
            addresses,
            tasks,
        })
    }

    pub fn addresses(&self) -> EmulatorAddresses {
        self.addresses
    }

    /// Runs `f` on the controller (for tests and the simulated rig).
    pub fn with_controller<T>(&self, f: impl FnOnce(&mut Controller) -> T) -> T {
        f(&mut lock(&self.controller))
    }

    /// Reads the arm's true TCP pose from any thread (the simulated rig's cameras see the arm
    /// through it).
    pub fn tcp_reader(&self) -> impl Fn() -> Transform<ArmBase, Tcp> + Send + Sync + 'static {
        let controller = self.controller.clone();
        move || lock(&controller).tcp_pose()
    }

    /// A reader of the arm's true joint angles (for a physics world that the arm carries).
    pub fn joint_reader(&self) -> impl Fn() -> XArm6Joints + Send + Sync + 'static {
        let controller = self.controller.clone();
        move || lock(&controller).joints()
    }

    pub async fn shutdown(mut self) {
        self.tasks.abort_all();
        while self.tasks.join_next().await.is_some() {}
    }
}

fn named(error: io::Error, what: &str, port: u16) -> io::Error {
    io::Error::new(
        error.kind(),
        format!("xArm emulator: cannot listen on the {what} port {port}: {error}"),
    )
}

async fn run_ticks(controller: Arc<Mutex<Controller>>, hz: f64) {
    let period = Duration::from_secs_f64(1.0 / hz.max(1.0));
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last = Instant::now();
    loop {
        interval.tick().await;
        let now = Instant::now();
        // The real elapsed time, even after a stall of this process: the joints catch up with
        // the targets at their speed limit, and the TCP speed guard sees the true speed.
        let dt = (now - last).as_secs_f64();
        last = now;
        lock(&controller).step(dt);
    }
}

/// The tick as an actor of a lockstep: every period of simulated time, by the period.
async fn run_ticks_on(controller: Arc<Mutex<Controller>>, hz: f64, actor: Actor) {
    let period = Duration::from_secs_f64(1.0 / hz.max(1.0));
    let mut next = actor.clock().now();
    loop {
        actor.sleep_until(next).await;
        lock(&controller).step(period.as_secs_f64());
        next += period;
    }
}

async fn serve_commands(listener: TcpListener, controller: Arc<Mutex<Controller>>) {
    let mut clients = JoinSet::new();
    loop {
        match listener.accept().await {
            Ok((stream, peer)) => {
                tracing::debug!(target: "xarm_emulator", "command client {peer}");
                clients.spawn(command_client(stream, controller.clone()));
            }
            Err(e) => {
                tracing::warn!(target: "xarm_emulator", "accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
    }
}

async fn command_client(mut stream: TcpStream, controller: Arc<Mutex<Controller>>) {
    let _ = stream.set_nodelay(true);
    let mut buffer = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        let n = match stream.read(&mut chunk).await {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        buffer.extend_from_slice(&chunk[..n]);
        let mut out = Vec::new();
        loop {
            let frame = match RequestFrame::take(&mut buffer) {
                Ok(Some(frame)) => frame,
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(target: "xarm_emulator", "closing a client: {e}");
                    return;
                }
            };
            if frame.protocol == ProtocolId::HEARTBEAT {
                continue;
            }
            let (extra, payload) = match Request::decode(frame.register, &frame.params) {
                Ok(request) => lock(&controller).handle(&request),
                Err(e) => {
                    tracing::debug!(target: "xarm_emulator", "{e}");
                    (Status::INVALID, Vec::new())
                }
            };
            let status = Status(lock(&controller).status() | extra);
            out.extend(
                ReplyFrame {
                    transaction: frame.transaction,
                    protocol: frame.protocol,
                    register: frame.register,
                    status,
                    payload,
                }
                .encode(),
            );
        }
        if !out.is_empty() && stream.write_all(&out).await.is_err() {
            return;
        }
    }
}

async fn serve_reports(
    listener: TcpListener,
    controller: Arc<Mutex<Controller>>,
    kind: ReportKind,
    hz: f64,
    clock: DeviceClock,
) {
    let mut clients = JoinSet::new();
    loop {
        if let Ok((stream, _)) = listener.accept().await {
            match &clock {
                DeviceClock::Wall => {
                    clients.spawn(report_client(stream, controller.clone(), kind, hz));
                }
                DeviceClock::Lockstep(lockstep) => {
                    // The stream is an actor before the connection counts as handled: time
                    // cannot move between the driver's connect and the first report.
                    let actor = lockstep.actor(Role::Device);
                    clients.spawn(report_client_on(
                        stream,
                        controller.clone(),
                        kind,
                        hz,
                        actor,
                    ));
                    clock.handled();
                }
            }
        }
    }
}

/// A report stream as an actor of a lockstep: each report is counted in flight until the
/// driver has read it.
async fn report_client_on(
    mut stream: TcpStream,
    controller: Arc<Mutex<Controller>>,
    kind: ReportKind,
    hz: f64,
    actor: Actor,
) {
    let _ = stream.set_nodelay(true);
    let period = Duration::from_secs_f64(1.0 / hz.max(0.2));
    let clock = DeviceClock::Lockstep(actor.clock().clone());
    let mut next = clock.now();
    loop {
        actor.sleep_until(next).await;
        let packet = lock(&controller).report().encode(kind);
        clock.sent();
        if stream.write_all(&packet).await.is_err() {
            clock.handled();
            return;
        }
        next += period;
    }
}

async fn report_client(
    mut stream: TcpStream,
    controller: Arc<Mutex<Controller>>,
    kind: ReportKind,
    hz: f64,
) {
    let _ = stream.set_nodelay(true);
    let mut interval = tokio::time::interval(Duration::from_secs_f64(1.0 / hz.max(0.2)));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        interval.tick().await;
        let packet = lock(&controller).report().encode(kind);
        if stream.write_all(&packet).await.is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn controller() -> Controller {
        Controller::new(EmulatorConfig::default()).unwrap_or_else(|e| panic!("{e}"))
    }

    fn run(c: &mut Controller, seconds: f64) {
        let steps = (seconds * 250.0) as usize;
        for _ in 0..steps {
            c.step(0.004);
        }
    }

    fn ready(c: &mut Controller, mode: u8) {
        c.handle(&Request::MotionEnable {
            servo: 8,
            enable: true,
        });
        c.handle(&Request::SetMode {
            mode,
            detection: Some(0),
        });
        c.handle(&Request::SetState(0));
        assert_eq!(c.state(), state::READY);
    }

    #[test]
    fn power_on_then_enable_mode_state() {
        let mut c = controller();
        assert_eq!(c.state(), state::STOPPED);
        assert_ne!(c.status() & Status::NOT_READY, 0);
        c.handle(&Request::MotionEnable {
            servo: 8,
            enable: true,
        });
        assert_eq!(c.state(), state::SYSTEM_RESET);
        c.handle(&Request::SetState(0));
        assert_eq!(c.state(), state::READY);
        assert_eq!(c.status(), 0);
    }

    #[test]
    fn profile_covers_the_distance_in_its_duration() {
        let p = Profile::new(1.0, 0.5, 2.0);
        assert!((p.duration() - 2.25).abs() < 1e-12);
        assert_eq!(p.fraction(0.0), 0.0);
        assert!((p.fraction(p.duration() / 2.0) - 0.5).abs() < 1e-9);
        assert_eq!(p.fraction(10.0), 1.0);
        let short = Profile::new(0.01, 1.0, 1.0);
        assert!((short.duration() - 0.2).abs() < 1e-12);
    }

    #[test]
    fn queued_joint_move_runs_to_completion() {
        let mut c = controller();
        ready(&mut c, 0);
        let target = [0.5, -0.3, -1.2, 0.0, 1.5, 0.0, 0.0];
        c.handle(&Request::MoveJoint {
            joints: target,
            speed: 1.0,
            acceleration: 10.0,
            move_time: 0.0,
            only_check: None,
        });
        assert_eq!(c.state(), state::MOVING);
        run(&mut c, 0.3);
        assert_eq!(c.state(), state::MOVING);
        run(&mut c, 0.5);
        assert_eq!(c.state(), state::READY);
        assert!((c.joints().0[0] - 0.5).abs() < 1e-9);
    }

    #[test]
    fn linear_move_reaches_the_tcp_target() {
        let mut c = controller();
        ready(&mut c, 0);
        let start = c.tcp_pose();
        let mut target = pose_of(start.isometry());
        target.position[0] += 0.05;
        target.position[2] -= 0.03;
        c.handle(&Request::MoveLine {
            pose: target,
            speed: 0.1,
            acceleration: 1.0,
            move_time: 0.0,
            options: None,
        });
        run(&mut c, 1.5);
        assert_eq!(c.state(), state::READY);
        let end = c.tcp_pose().translation();
        assert!((end - Vector3::from(target.position)).norm() < 1e-5);
    }

    #[test]
    fn joint_limit_raises_c23_and_recovers() {
        let mut c = controller();
        ready(&mut c, 0);
        c.handle(&Request::MoveJoint {
            joints: [0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            speed: 1.0,
            acceleration: 10.0,
            move_time: 0.0,
            only_check: None,
        });
        assert_eq!(c.error(), ControllerError::C23);
        assert_eq!((c.state(), c.mode()), (state::STOPPED, 0));
        assert_ne!(c.status() & Status::ERROR, 0);
        c.handle(&Request::CleanError);
        c.handle(&Request::MotionEnable {
            servo: 8,
            enable: true,
        });
        c.handle(&Request::SetState(0));
        assert_eq!(c.state(), state::READY);
        assert_eq!(c.status(), 0);
    }

    #[test]
    fn servo_jump_trips_the_speed_guard() {
        let mut c = controller();
        ready(&mut c, 1);
        let mut far = [0.0; 7];
        far[..6].copy_from_slice(&c.joints().0);
        far[0] += 1.0;
        c.handle(&Request::ServoJ {
            joints: far,
            speed: 0.0,
            acceleration: 0.0,
            move_time: 0.0,
        });
        run(&mut c, 0.1);
        assert_eq!(c.error(), ControllerError::C60);
        assert_eq!(c.mode(), 0);
    }

    #[test]
    fn a_tick_right_after_another_fakes_no_speed() {
        let mut c = controller();
        ready(&mut c, 1);
        let mut next = [0.0; 7];
        next[..6].copy_from_slice(&c.joints().0);
        // One normal cycle's step (5 mrad on J1, about 2 mm of TCP motion)...
        next[0] += 0.005;
        c.handle(&Request::ServoJ {
            joints: next,
            speed: 0.0,
            acceleration: 0.0,
            move_time: 0.0,
        });
        // ... taken in ticks 0.2 ms apart (the emulator's thread preempted between two ticks):
        // each moves π rad/s × 0.2 ms, which over 0.2 ms would read as more than 1.2 m/s.
        for _ in 0..5 {
            c.step(0.0002);
        }
        assert!(!c.error().is_set(), "{}", c.error());
        run(&mut c, 0.1);
        assert!(!c.error().is_set(), "{}", c.error());
        assert!((c.joints().0[0] - next[0]).abs() < 1e-9);
    }

    #[test]
    fn servo_small_steps_track() {
        let mut c = controller();
        ready(&mut c, 1);
        let start = c.joints().0;
        for k in 1..=100 {
            let mut q = [0.0; 7];
            q[..6].copy_from_slice(&start);
            q[0] += 0.002 * k as f64;
            c.handle(&Request::ServoJ {
                joints: q,
                speed: 0.0,
                acceleration: 0.0,
                move_time: 0.0,
            });
            c.step(0.004);
        }
        assert!(!c.error().is_set());
        assert!((c.joints().0[0] - start[0] - 0.2).abs() < 1e-9);
    }

    #[test]
    fn servo_outside_mode_1_is_invalid() {
        let mut c = controller();
        ready(&mut c, 0);
        let (extra, _) = c.handle(&Request::ServoJ {
            joints: [0.0; 7],
            speed: 0.0,
            acceleration: 0.0,
            move_time: 0.0,
        });
        assert_eq!(extra, Status::INVALID);
    }

    #[test]
    fn reports_are_consistent_with_the_kinematics() -> Result<(), crate::xarm::CodecError> {
        let c = controller();
        let report = Report::decode(&c.report().encode(ReportKind::Rich), ReportKind::Rich)?;
        let fk = XArm6::builtin()
            .and_then(|arm| arm.flange_pose(&c.joints()))
            .unwrap_or_else(|e| panic!("{e}"));
        let reported = Vector3::from(report.common.pose.position);
        assert!((reported - fk.translation()).norm() < 1e-6);
        // Holding the arm against gravity takes torque on the shoulder.
        assert!(report.common.torques[1].abs() > 1.0);
        Ok(())
    }
}
