//! An Allegro V4 hand emulator on a CAN bus: it answers HAND_INFO and SERIAL requests, honours
//! servo on/off and the stream periods, drives 16 joint dynamics from the PWM it receives, and
//! emits the four position frames every period, like the firmware.
//!
//! Remote requests are answered by identifier, whatever their DLC: the vendor drivers send DLC 0,
//! and the vendor's protocol pages ("AH V4 CAN protocol", wiki "CAN Protocol v4.0") say only that
//! a message marked RTR is answered when the host sends it as a remote frame; the data length
//! they give is the reply's. Nothing says the firmware checks a request's DLC, and CAN
//! controllers accept frames by identifier, so refusing other lengths would be a guess about the
//! firmware. The DLCs of the requests are counted ([`AllegroEmulator::requests_by_dlc`]), so that
//! a test can check what a driver sends.
//!
//! The joint dynamics are a separate piece ([`JointDynamics`]) so that a physics world can drive
//! the fingers instead. What the firmware does when torque frames stop is not documented; the
//! emulator keeps applying the last PWM (the host-side driver must cut it).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use retarget::robots::{AllegroHand, AllegroJoints, HandSide};

use crate::allegro::codec::{AllegroMessage, HandInfo, HandProfile, HandStatusBits, msg};
use crate::can::{CanBus, CanFrame};
use crate::lockstep::{Actor, DeviceClock, Role};
use crate::pacer::{LoopPacer, SystemClock};

/// Joint dynamics driven by the motors' commands.
pub trait JointDynamics: Send {
    /// Advances by `dt` seconds with the motors at normalised duty `duty` (PWM / full scale,
    /// CAN order); the dynamics own the motor model that turns duty into torque.
    fn step(&mut self, duty: &[f64; 16], dt: f64);
    /// Joint angles, rad.
    fn positions(&self) -> [f64; 16];
    /// Joint velocities, rad/s.
    fn velocities(&self) -> [f64; 16];
}

/// Gravity torque per joint (N·m) at the given joint angles.
pub type GravityModel = fn(&[f64; 16]) -> [f64; 16];

/// Parameters of [`SimpleJointDynamics`]: one rigid rotor per joint.
#[derive(Debug, Clone)]
pub struct DynamicsConfig {
    /// Effective inertia at the joint (link plus reflected motor inertia), kg·m².
    pub inertia: [f64; 16],
    /// Viscous damping (back-EMF and gear), N·m·s/rad.
    pub damping: [f64; 16],
    /// Coulomb friction, N·m.
    pub friction: [f64; 16],
    /// Joint torque at normalised duty 1.0, N·m.
    pub torque_per_unit: f64,
    /// Joint limits, rad; the joint stops there (inelastic).
    pub limits: [(f64, f64); 16],
    /// Gravity torque per joint at the current angle, N·m (optional; the palm orientation
    /// decides it, so it is a function the caller provides).
    pub gravity: Option<GravityModel>,
    /// Integration sub-step, s.
    pub substep: f64,
}

impl DynamicsConfig {
    /// Plausible Allegro V4 values (assumed, not measured: a 0.7 N·m joint at full duty,
    /// 2·10⁻⁴ kg·m² effective inertia, 0.012 N·m·s/rad damping, 3 mN·m friction) and the URDF's
    /// limits.
    pub fn allegro_v4(side: HandSide) -> Result<Self, retarget::Error> {
        let hand = AllegroHand::builtin(side)?;
        let mut limits = [(-1.0, 1.0); 16];
        for (l, joint) in limits.iter_mut().zip(hand.tree().actuated_joints()) {
            if let Some(j) = joint.limits() {
                *l = (j.lower, j.upper);
            }
        }
        Ok(Self {
            inertia: [2e-4; 16],
            damping: [0.012; 16],
            friction: [0.003; 16],
            torque_per_unit: 0.7,
            limits,
            gravity: None,
            substep: 0.0005,
        })
    }
}

/// Sixteen independent joints: J q̈ = τ − b q̇ − f sign(q̇) (+ gravity), semi-implicit Euler, stops
/// at the joint limits.
#[derive(Debug, Clone)]
pub struct SimpleJointDynamics {
    config: DynamicsConfig,
    q: [f64; 16],
    v: [f64; 16],
}

impl SimpleJointDynamics {
    pub fn new(config: DynamicsConfig, initial: &AllegroJoints) -> Self {
        let mut q = initial.0;
        for (x, (lo, hi)) in q.iter_mut().zip(config.limits) {
            *x = x.clamp(lo, hi);
        }
        Self {
            config,
            q,
            v: [0.0; 16],
        }
    }
}

impl JointDynamics for SimpleJointDynamics {
    fn step(&mut self, duty: &[f64; 16], dt: f64) {
        let c = &self.config;
        let torques = duty.map(|d| d * c.torque_per_unit);
        let steps = (dt / c.substep).ceil().max(1.0) as usize;
        let h = dt / steps as f64;
        for _ in 0..steps {
            let gravity = c.gravity.map(|g| g(&self.q)).unwrap_or([0.0; 16]);
            for j in 0..16 {
                let drive = torques[j] + gravity[j] - c.damping[j] * self.v[j];
                // Coulomb friction: holds a joint at rest until the drive exceeds it.
                let net = if self.v[j].abs() < 1e-6 && drive.abs() <= c.friction[j] {
                    self.v[j] = 0.0;
                    0.0
                } else {
                    let direction = if self.v[j].abs() >= 1e-6 {
                        self.v[j].signum()
                    } else {
                        drive.signum()
                    };
                    drive - c.friction[j] * direction
                };
                self.v[j] += h * net / c.inertia[j];
                self.q[j] += h * self.v[j];
                let (lo, hi) = c.limits[j];
                if self.q[j] < lo || self.q[j] > hi {
                    self.q[j] = self.q[j].clamp(lo, hi);
                    self.v[j] = 0.0;
                }
            }
        }
    }

    fn positions(&self) -> [f64; 16] {
        self.q
    }

    fn velocities(&self) -> [f64; 16] {
        self.v
    }
}

/// Identity and behaviour of the emulated hand.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    pub device_id: u8,
    pub side: HandSide,
    /// 0x04xx for a V4 hand.
    pub hardware_version: u16,
    pub firmware_version: u16,
    pub serial: [u8; 8],
    /// Joint temperatures at start, °C.
    pub temperature: u8,
    /// What the 1 ms tick waits on: the machine's clock, or a simulated rig's lockstep (where
    /// the hand is an actor: [`crate::lockstep`]).
    pub clock: DeviceClock,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            device_id: 0,
            side: HandSide::Right,
            hardware_version: 0x0401,
            firmware_version: 0x0010,
            serial: *b"SAH040RE",
            temperature: 32,
            clock: DeviceClock::Wall,
        }
    }
}

#[derive(Debug)]
struct Shared {
    servo_on: bool,
    position_ms: u16,
    temperature_ms: u16,
    pwm: [i16; 16],
    positions: [f64; 16],
    velocities: [f64; 16],
    paused: bool,
    status_fault_bits: u8,
    temperatures: [u8; 16],
    position_sets_sent: u64,
    torque_frames: u64,
    /// Remote requests received, by DLC (0–8).
    requests_by_dlc: [u64; 9],
    last_position_set: Option<std::time::Instant>,
    servo_off_at: Option<std::time::Instant>,
}

/// The running emulator (its own thread). Dropping it stops the thread.
pub struct AllegroEmulator {
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for AllegroEmulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AllegroEmulator").finish_non_exhaustive()
    }
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

impl AllegroEmulator {
    /// Starts the hand on `bus` with joint dynamics `dynamics`.
    pub fn spawn(
        mut bus: impl CanBus + 'static,
        config: EmulatorConfig,
        mut dynamics: Box<dyn JointDynamics>,
    ) -> Self {
        let shared = Arc::new(Mutex::new(Shared {
            servo_on: false,
            position_ms: 0,
            temperature_ms: 0,
            pwm: [0; 16],
            positions: dynamics.positions(),
            velocities: dynamics.velocities(),
            paused: false,
            status_fault_bits: 0,
            temperatures: [config.temperature; 16],
            position_sets_sent: 0,
            torque_frames: 0,
            requests_by_dlc: [0; 9],
            last_position_set: None,
            servo_off_at: None,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        // On a lockstep the hand is an actor from now on (its first turn comes after whoever
        // runs now).
        let actor = match &config.clock {
            DeviceClock::Lockstep(clock) => Some(clock.actor(Role::Device)),
            DeviceClock::Wall => None,
        };
        let thread = {
            let shared = shared.clone();
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("allegro-emulator".into())
                .spawn(move || {
                    // The hand's firmware has hardware of its own; here it runs real-time too,
                    // below the control loops (it may step a physics world each tick).
                    crate::realtime::promote(crate::realtime::Role::HandFirmware);
                    let mut ticks = Ticks::new(actor);
                    run(
                        &mut bus,
                        &config,
                        dynamics.as_mut(),
                        &shared,
                        &stop,
                        &mut ticks,
                    )
                })
                .ok()
        };
        Self {
            shared,
            stop,
            thread,
        }
    }

    /// Stops (or resumes) the position frames, as a cable fault would.
    pub fn pause_position_stream(&self, paused: bool) {
        lock(&self.shared).paused = paused;
    }

    /// Sets HAND_INFO status fault bits (0x02 high temperature, 0x04 communication fault).
    pub fn set_fault_bits(&self, bits: u8) {
        lock(&self.shared).status_fault_bits = bits & 0x06;
    }

    pub fn set_temperature(&self, joint: usize, celsius: u8) {
        if let Some(t) = lock(&self.shared).temperatures.get_mut(joint) {
            *t = celsius;
        }
    }

    pub fn servo_on(&self) -> bool {
        lock(&self.shared).servo_on
    }

    /// The PWM the motors run with (zero while the servo is off).
    pub fn applied_pwm(&self) -> [i16; 16] {
        let s = lock(&self.shared);
        if s.servo_on { s.pwm } else { [0; 16] }
    }

    /// The true joint angles, rad.
    pub fn positions(&self) -> [f64; 16] {
        lock(&self.shared).positions
    }

    pub fn position_sets_sent(&self) -> u64 {
        lock(&self.shared).position_sets_sent
    }

    pub fn torque_frames(&self) -> u64 {
        lock(&self.shared).torque_frames
    }

    /// The remote requests for this device received so far, counted by DLC (index 0–8).
    pub fn requests_by_dlc(&self) -> [u64; 9] {
        lock(&self.shared).requests_by_dlc
    }

    /// When the last position set went out, and when the servo was switched off after it.
    pub fn stream_and_servo_off_times(
        &self,
    ) -> (Option<std::time::Instant>, Option<std::time::Instant>) {
        let s = lock(&self.shared);
        (s.last_position_set, s.servo_off_at)
    }
}

impl Drop for AllegroEmulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The emulator's tick; position frames go out every `position_ms` of these.
const TICK: Duration = Duration::from_millis(1);

/// The emulator's 1 ms ticks: paced on the machine's clock, or its turns as an actor of a
/// lockstep on the clock's 1 ms grid.
enum Ticks {
    Wall(Box<LoopPacer<SystemClock>>),
    Lockstep(Actor),
}

impl Ticks {
    fn new(actor: Option<Actor>) -> Self {
        match actor {
            Some(actor) => Self::Lockstep(actor),
            // No spinning: the emulated hand needs its 1 ms tick, not microsecond precision,
            // and a spinning thread would starve the rest of a small machine.
            None => Self::Wall(Box::new(
                LoopPacer::new(
                    1.0 / TICK.as_secs_f64(),
                    SystemClock {
                        spin: Duration::ZERO,
                    },
                )
                .unwrap_or_else(|_| unreachable!("the tick's rate is a positive constant")),
            )),
        }
    }

    /// Waits for the next tick; returns the clock it is on.
    fn wait(&mut self) {
        match self {
            Self::Wall(pacer) => {
                pacer.wait();
            }
            Self::Lockstep(actor) => {
                let clock = actor.clock();
                actor.sleep_until_blocking(clock.next_on_grid(clock.now(), TICK));
            }
        }
    }
}

fn run(
    bus: &mut dyn CanBus,
    config: &EmulatorConfig,
    dynamics: &mut dyn JointDynamics,
    shared: &Mutex<Shared>,
    stop: &AtomicBool,
    ticks: &mut Ticks,
) {
    let profile =
        HandProfile::for_hardware(config.hardware_version).unwrap_or_else(|_| HandProfile::v4());
    let clock = &config.clock;
    let mut ms: u64 = 0;
    while !stop.load(Ordering::SeqCst) {
        ticks.wait();
        ms += 1;
        // Every pending frame.
        while let Ok(Some(frame)) = bus.recv(Duration::ZERO) {
            let Ok((device, message)) = AllegroMessage::decode(&frame) else {
                continue;
            };
            if device != config.device_id {
                continue;
            }
            let reply = take_frame(&frame, message, config, &profile, shared);
            if let Some(reply) = reply {
                let _ = bus.send(&reply.encode(config.device_id));
            }
        }

        let (torques, position_ms, temperature_ms, paused) = {
            let s = lock(shared);
            let torques: [f64; 16] = std::array::from_fn(|j| {
                if s.servo_on {
                    s.pwm[j] as f64 / profile.pwm_full_scale
                } else {
                    0.0
                }
            });
            (torques, s.position_ms, s.temperature_ms, s.paused)
        };
        dynamics.step(&torques, TICK.as_secs_f64());
        let mut s = lock(shared);
        s.positions = dynamics.positions();
        s.velocities = dynamics.velocities();
        let positions = s.positions;
        let temperatures = s.temperatures;
        if position_ms > 0 && !paused && ms.is_multiple_of(u64::from(position_ms)) {
            s.position_sets_sent += 1;
            s.last_position_set = Some(clock.now());
            drop(s);
            for f in 0..4 {
                let _ = bus.send(&pose_frame(f, &positions, &profile).encode(config.device_id));
            }
        } else {
            drop(s);
        }
        if temperature_ms > 0 && ms.is_multiple_of(u64::from(temperature_ms)) {
            for f in 0..4u8 {
                let celsius = std::array::from_fn(|j| temperatures[4 * f as usize + j]);
                let _ = bus.send(
                    &AllegroMessage::Temperature { finger: f, celsius }.encode(config.device_id),
                );
            }
        }
    }
}

/// One frame for this device: its effect on the hand, and the reply it asks for. Remote
/// requests are counted by DLC.
fn take_frame(
    frame: &CanFrame,
    message: AllegroMessage,
    config: &EmulatorConfig,
    profile: &HandProfile,
    shared: &Mutex<Shared>,
) -> Option<AllegroMessage> {
    let mut s = lock(shared);
    if frame.is_remote()
        && let Some(count) = s.requests_by_dlc.get_mut(frame.len())
    {
        *count += 1;
    }
    match message {
        AllegroMessage::SystemOn => {
            s.servo_on = true;
            s.servo_off_at = None;
            None
        }
        AllegroMessage::SystemOff => {
            if s.servo_on {
                s.servo_off_at = Some(config.clock.now());
            }
            s.servo_on = false;
            None
        }
        AllegroMessage::SetTorque { finger, pwm } => {
            let f = finger as usize;
            s.pwm[4 * f..4 * f + 4].copy_from_slice(&pwm);
            s.torque_frames += 1;
            None
        }
        AllegroMessage::SetPeriod {
            position_ms,
            temperature_ms,
            ..
        } => {
            s.position_ms = position_ms;
            s.temperature_ms = temperature_ms;
            None
        }
        AllegroMessage::Request { message } => match message {
            msg::HAND_INFO => Some(AllegroMessage::HandInfo(HandInfo {
                hardware_version: config.hardware_version,
                firmware_version: config.firmware_version,
                side: config.side,
                temperature: s.temperatures.iter().copied().max().unwrap_or(0),
                status: HandStatusBits(u8::from(s.servo_on) | s.status_fault_bits),
            })),
            msg::SERIAL => Some(AllegroMessage::Serial(config.serial)),
            m if (msg::FINGER_POSE..msg::FINGER_POSE + 4).contains(&m) => {
                let f = (m - msg::FINGER_POSE) as usize;
                Some(pose_frame(f, &s.positions, profile))
            }
            _ => None,
        },
        _ => None,
    }
}

fn pose_frame(finger: usize, positions: &[f64; 16], profile: &HandProfile) -> AllegroMessage {
    let counts = std::array::from_fn(|j| {
        let q = positions[4 * finger + j] / profile.radians_per_count;
        q.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
    });
    AllegroMessage::FingerPose {
        finger: finger as u8,
        counts,
    }
}
