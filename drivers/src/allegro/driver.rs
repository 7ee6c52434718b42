//! The Allegro hand driver: the official drivers' start-up sequence, then a PD loop on the host
//! that runs when the four position frames of a period have arrived (333 Hz with the 3 ms
//! period), not on a timer.
//!
//! Each cycle: encoder counts → radians (the hardware profile), a first-order low-pass on
//! positions and on the finite-difference velocities (bilinear transform with the cut-off
//! pre-warped, 30 Hz by default, as the ROS 2 driver's `LowpassFilter`), τ = Kp·(q* − q) − Kd·q̇
//! in normalised units (no clamp of the error, as the vendor drivers, unless
//! [`HandConfig::max_error`] sets one), a total-torque clamp, the per-joint PWM clamps, four
//! SET_TORQUE frames. The gains are the vendor's sets ([`gains`](crate::allegro::gains)). New
//! targets set between two position sets are applied at once with the latest filtered state (the
//! filters step only on measurements), so a target reaches the motors within a fraction of a
//! period instead of waiting for the next set. Safety: position frames missing for more than three
//! periods, a fault bit in HAND_INFO, a joint over its temperature limit, a bus failure or
//! shutdown → zero torque and servo off, and the fault is reported by [`Hand::status`] and by every
//! later [`Hand::set_targets`].

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use retarget::robots::{AllegroHand, AllegroJoints, HandSide};

use crate::allegro::codec::{AllegroMessage, HandInfo, HandProfile, msg};
use crate::allegro::gains::{self, GainPreset};
use crate::can::{CanBus, CanFrame};
use crate::hand::{Hand, HandError, HandFault, HandState, HandStatus};
use crate::lockstep::{DeviceClock, Role};
use crate::pacer::EventRate;

/// Settings of the driver. Gains are normalised (duty per rad, duty per rad/s).
#[derive(Debug, Clone, PartialEq)]
pub struct HandConfig {
    pub side: HandSide,
    /// 0–3, the low bits of every CAN id.
    pub device_id: u8,
    /// Position stream period, ms (3 → 333 Hz).
    pub period_ms: u16,
    /// Temperature stream period, ms (0 disables the over-temperature check).
    pub temperature_period_ms: u16,
    /// How often HAND_INFO is asked for, to watch its fault bits.
    pub info_poll: Duration,
    /// Duty per rad, CAN order ([`GainPreset`] has the vendor's sets).
    pub kp: [f64; 16],
    /// Duty per rad/s, CAN order.
    pub kd: [f64; 16],
    /// The position error is clamped to ±this before the P term, rad; ∞ (the default): no
    /// clamp, as the vendor drivers. A clamp caps the P torque at Kp·max_error, so a target
    /// inside an object grips no harder than one max_error deep.
    pub max_error: f64,
    /// The total normalised torque of a joint is clamped to ±this (before the per-joint PWM
    /// clamps of the profile).
    pub max_torque: f64,
    /// Low-pass cut-off for positions and velocities, Hz: more than 0 and below half the
    /// position stream's rate.
    pub filter_cutoff_hz: f64,
    /// The hand is switched off after this many periods without a complete position set.
    pub missing_periods: f64,
    /// °C.
    pub max_temperature: u8,
    /// For each start-up reply.
    pub reply_timeout: Duration,
    /// What the PD loop and the watchdogs take their time from: the machine's clock, or a
    /// simulated rig's lockstep (where the PD loop is an actor: [`crate::lockstep`]).
    pub clock: DeviceClock,
}

impl HandConfig {
    /// The ROS 2 V4 driver's default gains ([`GainPreset::DEFAULT`]: the ROS 1 fallback gains
    /// / 1200), no error clamp.
    pub fn default_for(side: HandSide) -> Self {
        let gains = GainPreset::DEFAULT.gains();
        Self {
            side,
            device_id: 0,
            period_ms: 3,
            temperature_period_ms: 500,
            info_poll: Duration::from_millis(100),
            kp: gains.kp,
            kd: gains.kd,
            max_error: f64::INFINITY,
            max_torque: 0.65,
            filter_cutoff_hz: 30.0,
            missing_periods: 3.0,
            max_temperature: 65,
            reply_timeout: Duration::from_millis(500),
            clock: DeviceClock::Wall,
        }
    }
}

/// First-order low-pass, bilinear (Tustin) discretisation with the cut-off pre-warped, so that
/// the gain at the cut-off is exactly −3 dB: the analogue design frequency is
/// ωa = (2/T)·tan(ωd·T/2), so K = ωa·T/2 = tan(π·fc·T), and
/// y[n] = a·y[n−1] + b·(x[n] + x[n−1]) with a = (1 − K)/(1 + K), b = K/(1 + K) (the ROS 2 V4
/// driver's `LowpassFilter`, `allegro_hand_utility/src/utility.cpp`).
#[derive(Debug, Clone, Copy)]
struct LowPass {
    a: f64,
    b: f64,
    x: f64,
    y: f64,
    primed: bool,
    /// No filtering (a cut-off that cannot be designed).
    bypass: bool,
}

impl LowPass {
    /// The filter for `cutoff_hz` at the sample period `dt` s. A cut-off that is not more than 0
    /// and below the Nyquist frequency 1/(2·dt) (the driver refuses those at start) gives a
    /// pass-through instead of coefficients that are not finite.
    fn new(cutoff_hz: f64, dt: f64) -> Self {
        let k = (std::f64::consts::PI * cutoff_hz * dt).tan();
        let bypass = !(cutoff_valid(cutoff_hz, dt) && k.is_finite());
        Self {
            a: (1.0 - k) / (1.0 + k),
            b: k / (1.0 + k),
            x: 0.0,
            y: 0.0,
            primed: false,
            bypass,
        }
    }

    fn update(&mut self, x: f64) -> f64 {
        if !self.primed || self.bypass {
            self.x = x;
            self.y = x;
            self.primed = true;
            return x;
        }
        self.y = self.a * self.y + self.b * (x + self.x);
        self.x = x;
        self.y
    }
}

/// Whether a low-pass cut-off can be designed at the sample period `dt` s: more than 0 and below
/// the Nyquist frequency (NaN fails).
fn cutoff_valid(cutoff_hz: f64, dt: f64) -> bool {
    cutoff_hz > 0.0 && cutoff_hz * dt < 0.5
}

/// The PD controller of one hand: pure computation, no I/O (benchmarked on its own).
#[derive(Debug, Clone)]
pub struct PdController {
    config: HandConfig,
    profile: HandProfile,
    position_filters: [LowPass; 16],
    velocity_filters: [LowPass; 16],
    previous: Option<[f64; 16]>,
    velocities: [f64; 16],
    dt: f64,
    /// [`HandConfig::max_error`] where it is more than 0 (∞: no clamp), else 0.
    error_limit: f64,
    /// [`HandConfig::max_torque`] where it is more than 0, else 0.
    torque_limit: f64,
}

/// One PD cycle's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdOutput {
    pub positions: [f64; 16],
    pub velocities: [f64; 16],
    pub torques: [f64; 16],
    pub pwm: [i16; 16],
}

impl PdController {
    /// The controller of `config` (checked by [`check_config`] where a driver starts; here a
    /// clamp that is NaN or not more than 0 gives no torque rather than a panic).
    pub fn new(config: HandConfig, profile: HandProfile) -> Self {
        let dt = f64::from(config.period_ms.max(1)) / 1000.0;
        let filter = LowPass::new(config.filter_cutoff_hz, dt);
        let positive = |limit: f64| if limit > 0.0 { limit } else { 0.0 };
        Self {
            error_limit: positive(config.max_error),
            torque_limit: positive(config.max_torque),
            config,
            profile,
            position_filters: [filter; 16],
            velocity_filters: [filter; 16],
            previous: None,
            velocities: [0.0; 16],
            dt,
        }
    }

    /// The control law on the latest filtered state (no new measurement: the filters are not
    /// stepped), for new targets between two position sets. `None` before the first set.
    pub fn retarget(&self, targets: &[f64; 16]) -> Option<PdOutput> {
        let positions = self.previous?;
        let mut out = PdOutput {
            positions,
            velocities: self.velocities,
            torques: [0.0; 16],
            pwm: [0; 16],
        };
        for j in 0..16 {
            let pwm = self.torque(j, targets[j], positions[j], self.velocities[j]);
            out.torques[j] = pwm as f64 / self.profile.pwm_full_scale;
            out.pwm[j] = pwm;
        }
        Some(out)
    }

    /// The PWM of one joint. A NaN error or torque stays NaN through the clamps and is sent as 0
    /// by the profile.
    fn torque(&self, joint: usize, target: f64, q: f64, v: f64) -> i16 {
        let error = (target - q).clamp(-self.error_limit, self.error_limit);
        let tau = (self.config.kp[joint] * error - self.config.kd[joint] * v)
            .clamp(-self.torque_limit, self.torque_limit);
        self.profile.torque_to_pwm(joint, tau)
    }

    /// One cycle from raw encoder counts (CAN order) and the targets.
    pub fn update(&mut self, counts: &[i16; 16], targets: &[f64; 16]) -> PdOutput {
        let mut out = PdOutput {
            positions: [0.0; 16],
            velocities: [0.0; 16],
            torques: [0.0; 16],
            pwm: [0; 16],
        };
        for j in 0..16 {
            let raw = self.profile.counts_to_radians(counts[j]);
            let q = self.position_filters[j].update(raw);
            let v_raw = self.previous.map_or(0.0, |p| (q - p[j]) / self.dt);
            let v = self.velocity_filters[j].update(v_raw);
            let pwm = self.torque(j, targets[j], q, v);
            out.positions[j] = q;
            out.velocities[j] = v;
            out.torques[j] = pwm as f64 / self.profile.pwm_full_scale;
            out.pwm[j] = pwm;
        }
        self.previous = Some(out.positions);
        self.velocities = out.velocities;
        out
    }
}

#[derive(Debug)]
struct Shared {
    targets: AllegroJoints,
    /// Targets set since the last torques went out.
    new_targets: bool,
    state: Option<HandState>,
    fault: Option<HandFault>,
    running: bool,
    clamped_targets: u64,
    bad_frames: u64,
    ignored_frames: u64,
    bus: crate::can::BusCounters,
    timing: EventRate,
}

/// A running Allegro hand. Dropping it shuts the hand down (zero torque, servo off).
pub struct AllegroDriver {
    device: String,
    info: HandInfo,
    serial: String,
    profile: HandProfile,
    model: AllegroHand,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl std::fmt::Debug for AllegroDriver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AllegroDriver")
            .field("device", &self.device)
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

fn side_name(side: HandSide) -> &'static str {
    side.name()
}

impl AllegroDriver {
    /// Runs the start-up sequence on `bus` and starts the PD loop: servo off, HAND_INFO and
    /// SERIAL (the hardware version selects the profile; an unknown one is refused), the stream
    /// periods, servo on. Until targets are set the hand holds where it is.
    pub fn start(mut bus: impl CanBus + 'static, config: HandConfig) -> Result<Self, HandError> {
        let device = format!(
            "Allegro {} hand on {}",
            side_name(config.side),
            bus.interface()
        );
        let bus_error = |source| HandError::Bus {
            device: device.clone(),
            source,
        };
        if let Err(detail) = check_config(&config) {
            return Err(HandError::Config { device, detail });
        }
        let model = AllegroHand::builtin(config.side).map_err(|e| HandError::Config {
            device: device.clone(),
            detail: e.to_string(),
        })?;
        let id = config.device_id;
        // Drain what is queued, then the official sequence.
        while bus.recv(Duration::ZERO).map_err(bus_error)?.is_some() {}
        bus.send(&AllegroMessage::SystemOff.encode(id))
            .map_err(bus_error)?;
        let info = match request(&mut bus, &config, msg::HAND_INFO, &device)? {
            AllegroMessage::HandInfo(info) => info,
            _ => unreachable_reply(&device)?,
        };
        let profile = HandProfile::for_hardware(info.hardware_version).map_err(|source| {
            HandError::Codec {
                device: device.clone(),
                source,
            }
        })?;
        if info.side != config.side {
            return Err(HandError::WrongSide {
                device,
                expected: side_name(config.side),
                found: side_name(info.side),
            });
        }
        let serial_chars = match request(&mut bus, &config, msg::SERIAL, &device)? {
            AllegroMessage::Serial(chars) => chars,
            _ => unreachable_reply(&device)?,
        };
        let serial = String::from_utf8_lossy(&serial_chars)
            .trim_end_matches('\0')
            .to_string();
        let profile = profile.with_serial(&serial_chars);
        bus.send(
            &AllegroMessage::SetPeriod {
                position_ms: config.period_ms,
                imu_ms: 0,
                temperature_ms: config.temperature_period_ms,
            }
            .encode(id),
        )
        .map_err(bus_error)?;
        bus.send(&AllegroMessage::SystemOn.encode(id))
            .map_err(bus_error)?;
        tracing::info!(
            "{device}: {} (hardware 0x{:04X}, firmware 0x{:04X}, serial {serial}) running",
            profile.name,
            info.hardware_version,
            info.firmware_version
        );

        let period = Duration::from_millis(u64::from(config.period_ms));
        let shared = Arc::new(Mutex::new(Shared {
            targets: AllegroJoints::default(),
            new_targets: false,
            state: None,
            fault: None,
            running: true,
            clamped_targets: 0,
            bad_frames: 0,
            ignored_frames: 0,
            bus: bus.counters(),
            timing: EventRate::new(period),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        // On a lockstep the PD loop is an actor from now on.
        let actor = match &config.clock {
            DeviceClock::Lockstep(clock) => Some(clock.actor(Role::Driver)),
            DeviceClock::Wall => None,
        };
        let thread = {
            let shared = shared.clone();
            let stop = stop.clone();
            let name = device.clone();
            let config = config.clone();
            std::thread::Builder::new()
                .name("allegro-pd".into())
                .spawn(move || {
                    crate::realtime::promote(crate::realtime::Role::HandPd);
                    let _actor = actor.map(|a| a.on_this_thread());
                    control_loop(&mut bus, &config, profile, &shared, &stop, &name)
                })
                .map_err(|e| HandError::Config {
                    device: device.clone(),
                    detail: format!("cannot start the control thread: {e}"),
                })?
        };
        Ok(Self {
            device,
            info,
            serial,
            profile,
            model,
            shared,
            stop,
            thread: Mutex::new(Some(thread)),
        })
    }

    pub fn profile(&self) -> &HandProfile {
        &self.profile
    }
}

/// The settings a driver can run with, or what is wrong with the first one that is not (NaN
/// fails every check).
pub fn check_config(config: &HandConfig) -> Result<(), String> {
    if config.period_ms == 0 || config.device_id > 3 {
        return Err(format!(
            "period_ms must be positive and device_id 0–3 (got {} and {})",
            config.period_ms, config.device_id
        ));
    }
    gains::check_table("kp", &config.kp).map_err(|e| e.to_string())?;
    gains::check_table("kd", &config.kd).map_err(|e| e.to_string())?;
    if config.max_error.is_nan() || config.max_error <= 0.0 {
        return Err(format!(
            "max_error = {}: must be more than 0 rad (∞: no clamp)",
            config.max_error
        ));
    }
    if !(config.max_torque > 0.0 && config.max_torque.is_finite()) {
        return Err(format!(
            "max_torque = {}: must be a finite normalised torque of more than 0",
            config.max_torque
        ));
    }
    if !(config.missing_periods.is_finite() && (1.0..=1000.0).contains(&config.missing_periods)) {
        return Err(format!(
            "missing_periods = {}: must be from 1 to 1000 periods",
            config.missing_periods
        ));
    }
    let dt = f64::from(config.period_ms) / 1000.0;
    if !cutoff_valid(config.filter_cutoff_hz, dt) {
        return Err(format!(
            "filter_cutoff_hz = {}: must be more than 0 and below {:.1} Hz (half the {} ms position stream's rate)",
            config.filter_cutoff_hz,
            0.5 / dt,
            config.period_ms
        ));
    }
    Ok(())
}

fn unreachable_reply<T>(device: &str) -> Result<T, HandError> {
    Err(HandError::Config {
        device: device.to_owned(),
        detail: "a start-up reply of the wrong kind".into(),
    })
}

/// The hand's tick on a lockstep (the emulator's), the PD loop's turn when nothing has arrived.
const LOCKSTEP_TICK: Duration = Duration::from_millis(1);

/// Sends a remote request and waits for the data frame of the same id.
fn request(
    bus: &mut impl CanBus,
    config: &HandConfig,
    message: u16,
    device: &str,
) -> Result<AllegroMessage, HandError> {
    let (device_id, timeout, clock) = (config.device_id, config.reply_timeout, &config.clock);
    let what = if message == msg::HAND_INFO {
        "HAND_INFO"
    } else {
        "SERIAL"
    };
    bus.send(&AllegroMessage::Request { message }.encode(device_id))
        .map_err(|source| HandError::Bus {
            device: device.to_owned(),
            source,
        })?;
    let deadline = clock.now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(clock.now());
        if left.is_zero() {
            return Err(HandError::NoReply {
                device: device.to_owned(),
                what,
                waited_ms: timeout.as_millis() as u64,
            });
        }
        // On a lockstep the hand answers on its next tick: the caller's actor waits for it
        // instead of the bus.
        let lockstep = clock.is_lockstep();
        let wait = if lockstep { Duration::ZERO } else { left };
        let Some(frame) = bus.recv(wait).map_err(|source| HandError::Bus {
            device: device.to_owned(),
            source,
        })?
        else {
            if lockstep {
                clock.sleep_until_blocking(clock.now() + LOCKSTEP_TICK);
            }
            continue;
        };
        if frame.is_remote() || frame.id() >> 2 != message || (frame.id() & 3) as u8 != device_id {
            continue;
        }
        return AllegroMessage::decode(&frame)
            .map(|(_, m)| m)
            .map_err(|source| HandError::Codec {
                device: device.to_owned(),
                source,
            });
    }
}

/// The PD thread: ticks until a fault or shutdown, then switches the hand off and records why.
fn control_loop(
    bus: &mut dyn CanBus,
    config: &HandConfig,
    profile: HandProfile,
    shared: &Mutex<Shared>,
    stop: &AtomicBool,
    device: &str,
) {
    let mut pd_loop = ControlLoop::new(bus, config, profile, shared);
    let fault = pd_loop.run_until_fault(stop);
    pd_loop.switch_off();
    if fault != HandFault::ShutDown {
        tracing::error!("{device}: switched off: {fault}");
    }
    let mut s = lock(shared);
    s.running = false;
    s.fault = Some(fault);
    s.bus = pd_loop.bus.counters();
}

/// The PD loop's state between two frames: the controller, the position set being gathered and
/// the clocks of the watchdogs. Everything lives here so that a tick allocates nothing.
struct ControlLoop<'a> {
    bus: &'a mut dyn CanBus,
    config: &'a HandConfig,
    profile: HandProfile,
    shared: &'a Mutex<Shared>,
    id: u8,
    period: Duration,
    allowed_silence: Duration,
    pd: PdController,
    counts: [i16; 16],
    /// One bit per finger whose position frame of this set has arrived.
    mask: u8,
    last_set: Instant,
    last_info: Instant,
    cycle: u64,
    targets_initialised: bool,
}

impl<'a> ControlLoop<'a> {
    /// A loop that has seen no frame yet; its watchdogs count from now.
    fn new(
        bus: &'a mut dyn CanBus,
        config: &'a HandConfig,
        profile: HandProfile,
        shared: &'a Mutex<Shared>,
    ) -> Self {
        let period = Duration::from_millis(u64::from(config.period_ms));
        Self {
            id: config.device_id,
            period,
            allowed_silence: period.mul_f64(config.missing_periods),
            pd: PdController::new(config.clone(), profile),
            counts: [0i16; 16],
            mask: 0u8,
            last_set: config.clock.now(),
            last_info: config.clock.now(),
            cycle: 0u64,
            targets_initialised: false,
            bus,
            config,
            profile,
            shared,
        }
    }

    /// Runs ticks until shutdown is asked for or something goes wrong; returns why it stopped.
    fn run_until_fault(&mut self, stop: &AtomicBool) -> HandFault {
        loop {
            if stop.load(Ordering::SeqCst) {
                break HandFault::ShutDown;
            }
            if let Err(fault) = self.tick() {
                break fault;
            }
        }
    }

    /// One wait for a frame, then the PD cycle or early targets it allows, then the watchdogs.
    fn tick(&mut self) -> Result<(), HandFault> {
        let clock = &self.config.clock;
        let frame = if let DeviceClock::Lockstep(lockstep) = clock {
            // An actor: what has arrived, else a sleep to the hand's next tick (the same grid:
            // the hand's frames of a tick are handled in that tick).
            let frame = self.bus.recv(Duration::ZERO).map_err(bus_fault)?;
            if frame.is_none() {
                clock.sleep_until_blocking(lockstep.next_on_grid(clock.now(), LOCKSTEP_TICK));
            }
            frame
        } else {
            // Short waits, so that a silent stream is noticed within a fraction of a period.
            self.bus.recv(self.period / 4).map_err(bus_fault)?
        };
        let now = clock.now();
        if let Some(frame) = frame {
            self.take_frame(&frame)?;
        }
        if self.mask == 0x0F {
            self.run_cycle(now)?;
        } else if self.targets_initialised {
            self.apply_new_targets()?;
        }
        self.check_position_stream(now)?;
        self.poll_hand_info(now)
    }

    /// Files one received frame: position counts, fault checks, or a counted bad / ignored frame.
    fn take_frame(&mut self, frame: &CanFrame) -> Result<(), HandFault> {
        match AllegroMessage::decode(frame) {
            Err(_) => lock(self.shared).bad_frames += 1,
            Ok((device_id, _)) if device_id != self.id => lock(self.shared).ignored_frames += 1,
            Ok((_, AllegroMessage::FingerPose { finger, counts: c })) => {
                let f = finger as usize;
                self.counts[4 * f..4 * f + 4].copy_from_slice(&c);
                self.mask |= 1 << f;
            }
            Ok((_, AllegroMessage::HandInfo(info))) => {
                if let Some(fault) = hardware_fault(&info) {
                    return Err(fault);
                }
            }
            Ok((_, AllegroMessage::Temperature { finger, celsius })) => {
                if let Some(fault) = over_temperature(finger, &celsius, self.config.max_temperature)
                {
                    return Err(fault);
                }
            }
            Ok(_) => lock(self.shared).ignored_frames += 1,
        }
        Ok(())
    }

    /// A complete position set: the PD cycle, its torques out, and the new state published.
    fn run_cycle(&mut self, now: Instant) -> Result<(), HandFault> {
        self.mask = 0;
        let clock = &self.config.clock;
        let started = clock.now();
        let targets = self.take_targets();
        let out = self.pd.update(&self.counts, &targets.0);
        send_torques(self.bus, self.id, &out.pwm).map_err(bus_fault)?;
        let torques_sent = clock.now();
        self.cycle += 1;
        self.last_set = now;
        let mut s = lock(self.shared);
        s.timing.tick(now);
        s.timing
            .work(clock.now().saturating_duration_since(started));
        s.bus = self.bus.counters();
        s.state = Some(HandState {
            positions: AllegroJoints(out.positions),
            velocities: out.velocities,
            torques: out.torques,
            targets,
            received: now,
            torques_sent,
            cycle: self.cycle,
        });
        Ok(())
    }

    /// The targets for this cycle (on the first, where the hand is unless targets were set
    /// before it), marked as consumed.
    fn take_targets(&mut self) -> AllegroJoints {
        let mut s = lock(self.shared);
        if !self.targets_initialised && s.new_targets {
            self.targets_initialised = true;
        } else if !self.targets_initialised {
            // Hold where the hand is until told otherwise.
            let held: [f64; 16] =
                std::array::from_fn(|j| self.profile.counts_to_radians(self.counts[j]));
            s.targets = AllegroJoints(held);
            self.targets_initialised = true;
        }
        s.new_targets = false;
        s.targets
    }

    /// New targets between two position sets: applied now with the latest filtered state
    /// instead of waiting up to a period for the next set.
    fn apply_new_targets(&mut self) -> Result<(), HandFault> {
        let fresh = {
            let mut s = lock(self.shared);
            std::mem::take(&mut s.new_targets).then_some(s.targets)
        };
        if let Some(targets) = fresh
            && let Some(out) = self.pd.retarget(&targets.0)
        {
            send_torques(self.bus, self.id, &out.pwm).map_err(bus_fault)?;
            let torques_sent = self.config.clock.now();
            let mut s = lock(self.shared);
            if let Some(state) = s.state.as_mut() {
                state.targets = targets;
                state.torques = out.torques;
                state.torques_sent = torques_sent;
            }
        }
        Ok(())
    }

    /// The position-stream watchdog: too long without a complete set is a fault.
    fn check_position_stream(&self, now: Instant) -> Result<(), HandFault> {
        let silent = now.saturating_duration_since(self.last_set);
        if silent > self.allowed_silence {
            return Err(HandFault::PositionStreamLost {
                silent_ms: silent.as_secs_f64() * 1000.0,
                periods: silent.as_secs_f64() / self.period.as_secs_f64(),
                period_ms: self.config.period_ms,
            });
        }
        Ok(())
    }

    /// Asks for HAND_INFO once per poll interval, to watch its fault bits.
    fn poll_hand_info(&mut self, now: Instant) -> Result<(), HandFault> {
        if now.saturating_duration_since(self.last_info) >= self.config.info_poll {
            self.last_info = now;
            self.bus
                .send(
                    &AllegroMessage::Request {
                        message: msg::HAND_INFO,
                    }
                    .encode(self.id),
                )
                .map_err(bus_fault)?;
        }
        Ok(())
    }

    /// Zero torque, streams off, servo off, whatever went wrong (send errors are ignored).
    fn switch_off(&mut self) {
        let id = self.id;
        for f in 0..4u8 {
            let _ = self.bus.send(
                &AllegroMessage::SetTorque {
                    finger: f,
                    pwm: [0; 4],
                }
                .encode(id),
            );
        }
        let _ = self.bus.send(
            &AllegroMessage::SetPeriod {
                position_ms: 0,
                imu_ms: 0,
                temperature_ms: 0,
            }
            .encode(id),
        );
        let _ = self.bus.send(&AllegroMessage::SystemOff.encode(id));
    }
}

/// A bus failure as the fault that stops the loop.
fn bus_fault(error: crate::can::CanError) -> HandFault {
    HandFault::Bus(error.to_string())
}

/// The fault that HAND_INFO's status bits report, if any.
fn hardware_fault(info: &HandInfo) -> Option<HandFault> {
    if !(info.status.high_temperature() || info.status.internal_communication_fault()) {
        return None;
    }
    let mut detail = Vec::new();
    if info.status.high_temperature() {
        detail.push("high temperature");
    }
    if info.status.internal_communication_fault() {
        detail.push("internal communication fault");
    }
    Some(HandFault::HardwareFault {
        status: info.status.0,
        detail: detail.join(", "),
    })
}

/// The first joint of a temperature frame over `limit`, as a fault.
fn over_temperature(finger: u8, celsius: &[u8; 4], limit: u8) -> Option<HandFault> {
    celsius
        .iter()
        .enumerate()
        .find(|(_, c)| **c > limit)
        .map(|(joint, c)| HandFault::OverTemperature {
            finger,
            joint: joint as u8,
            celsius: *c,
            limit,
        })
}

/// The four SET_TORQUE frames of one cycle.
fn send_torques(bus: &mut dyn CanBus, id: u8, pwm: &[i16; 16]) -> Result<(), crate::can::CanError> {
    for f in 0..4u8 {
        let finger = std::array::from_fn(|j| pwm[4 * f as usize + j]);
        bus.send(
            &AllegroMessage::SetTorque {
                finger: f,
                pwm: finger,
            }
            .encode(id),
        )?;
    }
    Ok(())
}

impl Hand for AllegroDriver {
    fn device(&self) -> &str {
        &self.device
    }

    fn set_targets(&self, targets: &AllegroJoints) -> Result<AllegroJoints, HandError> {
        let mut applied = *targets;
        let mut clamped = 0;
        for (q, joint) in applied
            .0
            .iter_mut()
            .zip(self.model.tree().actuated_joints())
        {
            if !q.is_finite() {
                return Err(HandError::Config {
                    device: self.device.clone(),
                    detail: format!("joint {} target {q} is not a finite number", joint.name()),
                });
            }
            if let Some(l) = joint.limits()
                && !l.contains(*q)
            {
                *q = l.clamp(*q);
                clamped += 1;
            }
        }
        let mut s = lock(&self.shared);
        if let Some(fault) = &s.fault {
            return Err(HandError::Fault {
                device: self.device.clone(),
                fault: fault.clone(),
            });
        }
        if clamped > 0 {
            s.clamped_targets += clamped;
            tracing::warn!(
                "{}: {clamped} joint targets clamped into the joint limits ({} so far)",
                self.device,
                s.clamped_targets
            );
        }
        s.targets = applied;
        s.new_targets = true;
        Ok(applied)
    }

    fn state(&self) -> Option<HandState> {
        lock(&self.shared).state
    }

    fn status(&self) -> HandStatus {
        let s = lock(&self.shared);
        HandStatus {
            running: s.running,
            info: self.info,
            serial: self.serial.clone(),
            profile: self.profile.name,
            fault: s.fault.clone(),
            clamped_targets: s.clamped_targets,
            bad_frames: s.bad_frames,
            ignored_frames: s.ignored_frames,
            bus: s.bus,
            loop_stats: s.timing.stats(),
        }
    }

    fn shutdown(&self) -> Result<(), HandError> {
        self.stop.store(true, Ordering::SeqCst);
        let handle = self.thread.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(handle) = handle {
            let _ = handle.join();
        }
        Ok(())
    }
}

impl Drop for AllegroDriver {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_low_pass_settles_on_a_constant() {
        let mut f = LowPass::new(30.0, 0.003);
        assert_eq!(f.update(1.0), 1.0);
        for _ in 0..200 {
            f.update(2.0);
        }
        assert!((f.update(2.0) - 2.0).abs() < 1e-9);
    }

    #[test]
    fn new_targets_between_sets_use_the_last_state_without_stepping_the_filters() {
        let config = HandConfig::default_for(HandSide::Right);
        let mut pd = PdController::new(config, HandProfile::v4());
        assert!(
            pd.retarget(&[0.0; 16]).is_none(),
            "no state before the first set"
        );
        let counts = [1000i16; 16];
        let held = pd.update(&counts, &[0.0; 16]);
        let mut targets = held.positions;
        targets[5] += 0.1;
        let early = pd
            .retarget(&targets)
            .unwrap_or_else(|| panic!("a state exists"));
        assert_eq!(early.positions, held.positions);
        assert_eq!(early.pwm[5], 60);
        // The next measured cycle continues the filters as if nothing happened in between.
        let mut twin =
            PdController::new(HandConfig::default_for(HandSide::Right), HandProfile::v4());
        twin.update(&counts, &[0.0; 16]);
        assert_eq!(pd.update(&counts, &targets), twin.update(&counts, &targets));
    }

    #[test]
    fn pd_pushes_toward_the_target_within_the_clamps() {
        let config = HandConfig::default_for(HandSide::Right);
        let mut pd = PdController::new(config, HandProfile::v4());
        let counts = [0i16; 16];
        let mut targets = [0.0; 16];
        targets[1] = 0.1;
        targets[2] = -5.0;
        let out = pd.update(&counts, &targets);
        // 0.5 duty/rad × 0.1 rad = 0.05 duty = 60 PWM counts.
        assert_eq!(out.pwm[1], 60);
        // No error clamp (the vendor's law): 0.5 × −5 rad = −2.5 duty, cut by the total-torque
        // clamp (0.65) and then joint 2's PWM limit, 450 counts. (With the old ±0.5 rad clamp
        // this was −300.)
        assert_eq!(out.pwm[2], -450);
        assert_eq!(out.pwm[0], 0);
    }

    /// The duty a joint held at `q` = 0 pushes with toward a target `depth` rad inside an object.
    fn grip(max_error: f64, joint: usize, depth: f64) -> f64 {
        let config = HandConfig {
            max_error,
            ..HandConfig::default_for(HandSide::Right)
        };
        let mut pd = PdController::new(config, HandProfile::v4());
        let mut targets = [0.0; 16];
        targets[joint] = depth;
        pd.update(&[0; 16], &targets).torques[joint]
    }

    #[test]
    fn an_error_clamp_caps_the_grip_on_a_target_inside_an_object() {
        // Joint 1 (index proximal): Kp 0.5 duty/rad, PWM limit 675 = 0.5625 duty.
        let unclamped: Vec<f64> = [0.3, 0.5, 0.8, 1.2]
            .map(|d| grip(f64::INFINITY, 1, d))
            .into();
        let clamped: Vec<f64> = [0.3, 0.5, 0.8, 1.2].map(|d| grip(0.5, 1, d)).into();
        println!(
            "grip (duty) at 0.3/0.5/0.8/1.2 rad: no clamp {unclamped:?}, ±0.5 rad {clamped:?}"
        );
        assert_eq!(unclamped, [0.15, 0.25, 0.4, 0.5625]);
        assert_eq!(clamped, [0.15, 0.25, 0.25, 0.25]);
        // The setting still clamps where a rig file asks for it.
        assert_eq!(grip(0.15, 1, 0.8), 0.075);
        // A NaN clamp gives no push instead of a panic in the loop.
        assert_eq!(grip(f64::NAN, 1, 0.8), 0.0);
    }

    /// |H(e^{jωT})| of a first-order section y = a·y₋₁ + b·(x + x₋₁).
    fn gain_at(f: &LowPass, hz: f64, dt: f64) -> f64 {
        let w = std::f64::consts::TAU * hz * dt;
        // H = b (1 + z⁻¹) / (1 − a z⁻¹), z⁻¹ = e^{−jw}.
        let (num_re, num_im) = (f.b * (1.0 + w.cos()), -f.b * w.sin());
        let (den_re, den_im) = (1.0 - f.a * w.cos(), f.a * w.sin());
        (num_re.hypot(num_im)) / (den_re.hypot(den_im))
    }

    #[test]
    fn the_low_pass_is_3_db_down_exactly_at_the_cutoff() {
        let dt = 0.003;
        let half_power = std::f64::consts::FRAC_1_SQRT_2;
        for cutoff in [5.0, 30.0, 100.0, 150.0] {
            let f = LowPass::new(cutoff, dt);
            let g = gain_at(&f, cutoff, dt);
            assert!((g - half_power).abs() < 1e-12, "{cutoff} Hz: gain {g}");
        }
        // In time: a 30 Hz sine through the filter at 333 Hz, amplitude after the transient.
        let mut f = LowPass::new(30.0, dt);
        let mut peak = 0.0f64;
        for n in 0..20_000 {
            let y = f.update((std::f64::consts::TAU * 30.0 * n as f64 * dt).sin());
            if n > 10_000 {
                peak = peak.max(y.abs());
            }
        }
        let db = 20.0 * peak.log10();
        println!("30 Hz at 333 Hz: steady amplitude {peak:.5} ({db:.3} dB)");
        // The sampled peak of a sine 11 samples per period lies below the true one by at most
        // 1 − cos(π/11) ≈ 4 %.
        assert!(
            peak <= half_power + 1e-9 && peak > half_power * 0.95,
            "{peak}"
        );
        // Without pre-warping (K = π·fc·T) the same design is 3 dB down at 29.2 Hz instead.
        let k: f64 = std::f64::consts::PI * 30.0 * dt;
        let unwarped = LowPass {
            a: (1.0 - k) / (1.0 + k),
            b: k / (1.0 + k),
            ..LowPass::new(30.0, dt)
        };
        let at_30 = gain_at(&unwarped, 30.0, dt);
        let corner = 2.0 * k.atan() / (std::f64::consts::TAU * dt);
        println!("unwarped: {at_30:.4} at 30 Hz, 3 dB corner at {corner:.2} Hz");
        assert!(at_30 < half_power - 1e-3 && (corner - 29.24).abs() < 0.01);
    }

    #[test]
    fn a_cutoff_that_cannot_be_designed_is_refused_at_start_and_bypassed_in_the_filter() {
        let base = HandConfig::default_for(HandSide::Right);
        assert_eq!(check_config(&base), Ok(()));
        for cutoff in [0.0, -1.0, f64::NAN, 166.7, 1000.0] {
            let config = HandConfig {
                filter_cutoff_hz: cutoff,
                ..base.clone()
            };
            let err = check_config(&config).err().unwrap_or_default();
            assert!(
                err.starts_with(&format!("filter_cutoff_hz = {cutoff}: ")),
                "{err}"
            );
            let mut f = LowPass::new(cutoff, 0.003);
            assert_eq!((f.update(1.0), f.update(3.0)), (1.0, 3.0));
        }
        for (config, setting) in [
            (
                HandConfig {
                    max_error: 0.0,
                    ..base.clone()
                },
                "max_error = 0",
            ),
            (
                HandConfig {
                    max_torque: f64::NAN,
                    ..base.clone()
                },
                "max_torque = NaN",
            ),
            (
                HandConfig {
                    missing_periods: -2.0,
                    ..base.clone()
                },
                "missing_periods = -2",
            ),
        ] {
            let err = check_config(&config).err().unwrap_or_default();
            assert!(err.starts_with(setting), "{err}");
        }
        let mut kd = base.kd;
        kd[15] = f64::INFINITY;
        let err = check_config(&HandConfig { kd, ..base })
            .err()
            .unwrap_or_default();
        assert!(err.starts_with("kd[15] (thumb joint 3) = inf"), "{err}");
    }

    /// A 0.3 rad step on every joint, the PD closed around the emulator's joint dynamics at 3 ms
    /// (no bus, no threads) for 1.5 s: the cycle from which every joint stays within 0.02 rad
    /// of the target (`None`: never for 10 cycles in a row), the largest overshoot, and the
    /// largest error over the last 0.3 s.
    fn step_response(gains: gains::PdGains) -> (Option<usize>, f64, f64) {
        use crate::allegro::emulator::{DynamicsConfig, JointDynamics, SimpleJointDynamics};
        let config = HandConfig {
            kp: gains.kp,
            kd: gains.kd,
            ..HandConfig::default_for(HandSide::Right)
        };
        let profile = HandProfile::v4();
        let dynamics =
            DynamicsConfig::allegro_v4(HandSide::Right).unwrap_or_else(|e| panic!("{e}"));
        let home = AllegroJoints::home();
        let mut hand = SimpleJointDynamics::new(dynamics, &home);
        let mut pd = PdController::new(config, profile);
        let targets = home.0.map(|q| q + 0.3);
        let counts = |q: [f64; 16]| q.map(|x| (x / profile.radians_per_count).round() as i16);
        let (mut inside, mut settled, mut overshoot, mut tail) = (0, None, 0.0f64, 0.0f64);
        for cycle in 0..500 {
            let out = pd.update(&counts(hand.positions()), &targets);
            hand.step(&out.pwm.map(|p| p as f64 / profile.pwm_full_scale), 0.003);
            let q = hand.positions();
            let error = (0..16)
                .map(|j| (q[j] - targets[j]).abs())
                .fold(0.0, f64::max);
            overshoot = overshoot.max((0..16).map(|j| q[j] - targets[j]).fold(0.0, f64::max));
            inside = if error < 0.02 { inside + 1 } else { 0 };
            if inside == 10 && settled.is_none() {
                settled = Some(cycle - 9);
            } else if inside == 0 {
                settled = None;
            }
            if cycle >= 400 {
                tail = tail.max(error);
            }
        }
        (settled, overshoot, tail)
    }

    #[test]
    fn the_vendor_presets_on_the_emulated_joints() {
        for preset in GainPreset::ALL {
            let (cycles, overshoot, tail) = step_response(preset.gains());
            println!(
                "{}: 0.3 rad step within 0.02 rad from cycle {cycles:?} (×3 ms), overshoot {overshoot:.3} rad, largest error over the last 0.3 s {tail:.3} rad",
                preset.name(),
            );
            if preset == GainPreset::Ros1V4 {
                // Kd 0.125–0.25 duty/(rad/s) on the emulator's assumed 2·10⁻⁴ kg·m² joints is
                // Kd·T/J ≈ 1.3–2.6 per 3 ms period: more damping than one sample can carry, so the
                // joints chatter around the target. The real hand's effective inertia is not
                // known (the emulator's is assumed); here only: bounded, no runaway.
                assert!(
                    tail < 0.2 && overshoot < 0.2,
                    "{}: {tail} {overshoot}",
                    preset.name()
                );
            } else {
                let cycles = cycles.unwrap_or_else(|| panic!("{} does not settle", preset.name()));
                assert!(cycles * 3 < 600, "{}: {cycles} cycles", preset.name());
            }
        }
    }
}
