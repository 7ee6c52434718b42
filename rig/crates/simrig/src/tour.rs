//! Steps of `rig demo`. The models' (the xArm6, both Allegro hands, the human hand, a
//! demonstration's O / H / R records), which print their tables; and the devices': the xArm6
//! driver and its safety layer, the Allegro PD driver and the glove stream, each against the
//! emulator of its device over its real transport, each returning a report whose `Display` is
//! what the demo prints.

use std::f64::consts::FRAC_PI_3;
use std::fmt;
use std::io::Write;
use std::sync::Arc;
use std::time::{Duration, Instant};

use drivers::allegro::driver::{AllegroDriver, HandConfig};
use drivers::allegro::emulator::{
    AllegroEmulator, DynamicsConfig, EmulatorConfig as HandEmulatorConfig, SimpleJointDynamics,
};
use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::can::CanNetwork;
use drivers::glove::emulator::{GloveEmulator, GloveEmulatorConfig, HandModelSource};
use drivers::glove::hands::PositionUnits;
use drivers::glove::{GloveReceiver, SourceFilter};
use drivers::hand::Hand;
use drivers::pacer::{LoopPacer, SystemClock};
use drivers::safety::{SafeArm, SafetyConfig};
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use drivers::xarm::emulator::{EmulatorConfig, XArmEmulator, state};
use nalgebra::Vector3;
use retarget::geometry::{Rpy, Transform};
use retarget::hand::{HandPoint, HandPose, HandShape, HumanHand};
use retarget::repr::{
    ChannelMatrix, FrameRecord, HumanHandFrame, ObjectFrame, RobotActionFrame, Trajectory,
};
use retarget::robots::{AllegroHand, AllegroJoints, Finger, HandSide, XArm6, XArm6Joints};

use crate::{Error, Result};

/// Rate of the demonstration trajectory, as the capture system records.
const CAPTURE_RATE_HZ: f64 = 30.0;

/// The xArm6 model: its flange pose and manipulability in four poses.
pub fn arm_kinematics(out: &mut dyn Write) -> Result<()> {
    let arm = XArm6::builtin()?;
    let names: Vec<&str> = arm.tree().joint_names().collect();
    writeln!(
        out,
        "xArm6 (built-in model, {} joints {} .. {}): flange pose in the base frame",
        names.len(),
        names.first().copied().unwrap_or_default(),
        names.last().copied().unwrap_or_default()
    )?;
    writeln!(
        out,
        "  {:<10} {:<38} {:<26} {:<26} manipulability",
        "pose", "joints (rad)", "position (m)", "rpy (rad)"
    )?;
    let poses = [
        ("zero", [0.0; 6]),
        ("J1 = 60°", [FRAC_PI_3, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ("ready", [0.0, -0.3, -1.2, 0.0, 1.5, 0.0]),
        ("reach", [0.5, 0.4, -1.0, 0.3, 0.7, -0.4]),
    ];
    for (name, q) in poses {
        let q = XArm6Joints(q);
        arm.check_limits(&q)?;
        let pose = arm.flange_pose(&q)?;
        let jac = arm.flange_jacobian(&q)?;
        // Yoshikawa's measure: zero at a singularity.
        let manipulability = (jac * jac.transpose()).determinant().max(0.0).sqrt();
        writeln!(
            out,
            "  {:<10} {:<38} {:<26} {:<26} {:.4}",
            name,
            fmt_values(&q.0, 2),
            fmt_values(pose.translation().as_slice(), 4),
            fmt_values(&pose.rpy().to_array(), 4),
            manipulability
        )?;
    }
    writeln!(out)?;
    Ok(())
}

/// Both Allegro models: their fingertips at the drivers' home pose.
pub fn hand_kinematics(out: &mut dyn Write) -> Result<()> {
    let home = AllegroJoints::home();
    writeln!(
        out,
        "Allegro V4 hands at the drivers' home pose: fingertips (tip-sphere centres) in the palm frame (m)"
    )?;
    for side in [HandSide::Right, HandSide::Left] {
        let hand = AllegroHand::builtin(side)?;
        hand.check_limits(&home)?;
        let tips = hand.fingertips(&home)?;
        let cells: Vec<String> = Finger::ALL
            .iter()
            .map(|f| {
                format!(
                    "{} {}",
                    f.name(),
                    fmt_values(tips.get(*f).coords.as_slice(), 4)
                )
            })
            .collect();
        writeln!(out, "  {:<6} {}", side.name(), cells.join("  "))?;
    }
    writeln!(out)?;
    Ok(())
}

/// The human hand model: fingertip distances in its named postures.
pub fn human_hand(out: &mut dyn Write) -> Result<()> {
    let hand = HumanHand::new(HandSide::Right, HandShape::default());
    writeln!(
        out,
        "Human hand model (right, adult): fingertip distances (m) in named postures"
    )?;
    writeln!(
        out,
        "  {:<14} {:>12} {:>12} {:>14} {:>16}",
        "posture", "thumb-index", "thumb-little", "index-little", "wrist-middle tip"
    )?;
    let postures = [
        ("flat", HandPose::flat()),
        ("relaxed", HandPose::relaxed()),
        ("pinch", HandPose::pinch()),
        ("power grasp", HandPose::power_grasp(1.0)),
    ];
    for (name, pose) in postures {
        let p = hand.points(&pose);
        writeln!(
            out,
            "  {:<14} {:>12.4} {:>12.4} {:>14.4} {:>16.4}",
            name,
            p.distance(HandPoint::FirstTip, HandPoint::SecondTip),
            p.distance(HandPoint::FirstTip, HandPoint::FifthTip),
            p.distance(HandPoint::SecondTip, HandPoint::FifthTip),
            p.get(HandPoint::ThirdTip).coords.norm()
        )?;
    }
    writeln!(out)?;
    Ok(())
}

/// A one-second synthetic demonstration: the human hand closes from relaxed to a pinch while the
/// wrist moves toward an object; the robot's action follows the arm's flange along a J1 sweep.
pub fn demonstration(out: &mut dyn Write) -> Result<()> {
    let hand = HumanHand::new(HandSide::Right, HandShape::default());
    let arm = XArm6::builtin()?;
    let allegro = AllegroHand::builtin(HandSide::Right)?;
    let frames = CAPTURE_RATE_HZ as usize;
    let (mut o, mut h, mut r) = (Vec::new(), Vec::new(), Vec::new());
    for t in 0..frames {
        let s = t as f64 / (frames - 1) as f64;
        let relaxed = HandPose::relaxed().to_array();
        let pinch = HandPose::pinch().to_array();
        let mut angles = [0.0; 20];
        for i in 0..20 {
            angles[i] = relaxed[i] + s * (pinch[i] - relaxed[i]);
        }
        o.push(ObjectFrame {
            pose: Transform::from_rpy(Vector3::new(0.5, 0.0, 0.05 + 0.1 * s), Rpy::default()),
        });
        h.push(HumanHandFrame {
            wrist: Transform::from_rpy(
                Vector3::new(0.35 + 0.1 * s, -0.2, 0.25),
                Rpy::new(0.0, 0.3 * s, 0.0),
            ),
            fingers: hand.points(&HandPose::from_array(&angles)),
        });
        let q = XArm6Joints([0.4 * s, -0.3, -1.2, 0.0, 1.5, 0.0]);
        let flange = arm.flange_pose(&q)?;
        // The hand's wrist sits on the flange in this demo (no mounting plate).
        r.push(RobotActionFrame {
            wrist: flange.relabel(),
            hand: AllegroJoints::home(),
        });
    }
    let o = Trajectory::new(CAPTURE_RATE_HZ, o)?;
    let h = Trajectory::new(CAPTURE_RATE_HZ, h)?;
    let r = Trajectory::new(CAPTURE_RATE_HZ, r)?;
    let (mo, mh, mr) = (o.to_matrix()?, h.to_matrix()?, r.to_matrix()?);
    let ohr = ChannelMatrix::hstack(&[&mo, &mh, &mr])?;
    writeln!(
        out,
        "Demonstration records ({:.2} s at {CAPTURE_RATE_HZ} Hz): O {} x {}, H {} x {}, R {} x {}; O|H|R stacked {} x {}",
        h.duration(),
        mo.frames(),
        mo.channels(),
        mh.frames(),
        mh.channels(),
        mr.frames(),
        mr.channels(),
        ohr.frames(),
        ohr.channels()
    )?;
    // Round trip through the flat f32 layout, as a dataset or a model would store it.
    let back = Trajectory::<HumanHandFrame>::from_matrix(&mh, CAPTURE_RATE_HZ)?;
    let worst = back
        .frames()
        .iter()
        .zip(h.frames())
        .flat_map(|(a, b)| a.fingers.0.iter().zip(b.fingers.0.iter()))
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max);
    let first = h
        .frames()
        .first()
        .map(|f| *f.fingers.get(HandPoint::FirstTip));
    let last = h
        .frames()
        .last()
        .map(|f| *f.fingers.get(HandPoint::FirstTip));
    if let (Some(first), Some(last)) = (first, last) {
        writeln!(
            out,
            "  thumb tip moves {:.4} m in the wrist frame; f32 round trip of H: worst point error {:.2e} m",
            (last - first).norm(),
            worst
        )?;
    }
    let tips = allegro.fingertips(&AllegroJoints::home())?;
    let spread = (tips.thumb - tips.index).norm();
    writeln!(
        out,
        "  R channels: {} (wrist pose + {} Allegro joints); thumb-index distance at the home pose {:.4} m\n",
        RobotActionFrame::CHANNELS,
        AllegroHand::JOINT_NAMES.len(),
        spread
    )?;
    Ok(())
}

/// Values as `[a, b, …]` with `decimals` decimals.
fn fmt_values(values: &[f64], decimals: usize) -> String {
    let cells: Vec<String> = values
        .iter()
        .map(|v| {
            // Round first so that tiny negatives print as 0, not -0 (-0.0 + 0.0 is +0.0).
            let scale = 10f64.powi(decimals as i32);
            format!("{:.*}", decimals, (v * scale).round() / scale + 0.0)
        })
        .collect();
    format!("[{}]", cells.join(", "))
}

/// The xArm6 step: queued joint and linear moves, a servo stream through the safety layer, and
/// the controller's watchdog pausing the arm once the stream stops.
#[derive(Debug, Clone)]
pub struct ArmTour {
    /// The emulator's command and real-time report addresses.
    pub command_address: String,
    pub report_address: String,
    /// The firmware version and the arm's serial number the controller reported.
    pub firmware: String,
    pub arm_serial: String,
    /// The queued joint move: its duration, s, and its largest joint error, rad.
    pub joint_move_s: f64,
    pub joint_error: f64,
    /// The queued linear move: its length, m, its duration, s, and the TCP's distance from the
    /// goal, m.
    pub line_length: f64,
    pub line_move_s: f64,
    pub line_error: f64,
    /// The servo stream: targets sent, their rate, the period jitter p99 and the mean round trip,
    /// s.
    pub servo_targets: u64,
    pub servo_hz: f64,
    pub servo_jitter_p99: f64,
    pub servo_round_trip: f64,
    /// How long after the last target the watchdog paused the arm, and its timeout, s.
    pub paused_after: f64,
    pub watchdog_timeout: f64,
}

/// Runs the xArm6 driver and its safety layer against the emulated controller on loopback TCP.
pub fn arm_on_the_emulator() -> Result<ArmTour> {
    let runtime = tokio::runtime::Runtime::new().map_err(Error::Runtime)?;
    let emulator = runtime
        .block_on(XArmEmulator::start(EmulatorConfig::default()))
        .map_err(Error::ArmEmulator)?;
    let a = emulator.addresses();
    let driver = runtime.block_on(XArmDriver::connect(DriverConfig::for_emulator(&a)))?;
    let version = driver.version();
    let arm = SafeArm::new(Arc::new(driver), XArm6::builtin()?, SafetyConfig::default());
    runtime.block_on(async {
        arm.motion_enable(true).await?;
        arm.set_mode(ArmMode::Position).await?;
        arm.set_state(ArmStateCommand::Run).await
    })?;

    let target = XArm6Joints([0.3, -0.2, -1.0, 0.2, 1.2, -0.3]);
    let started = Instant::now();
    let joints = runtime.block_on(async {
        arm.move_joints(&target, 1.0, 10.0).await?;
        arm.wait_until_idle(Duration::from_secs(20)).await?;
        arm.joints().await
    })?;
    let joint_move_s = started.elapsed().as_secs_f64();
    let joint_error = joints
        .0
        .iter()
        .zip(target.0)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);

    let start = runtime.block_on(arm.tcp_pose())?;
    let goal = Transform::from_parts(
        start.translation() + Vector3::new(0.05, 0.0, -0.03),
        start.quaternion(),
    );
    let started = Instant::now();
    let reached = runtime.block_on(async {
        arm.move_line(&goal, 0.1, 1.0).await?;
        arm.wait_until_idle(Duration::from_secs(20)).await?;
        arm.tcp_pose().await
    })?;
    let line_move_s = started.elapsed().as_secs_f64();

    runtime.block_on(async {
        arm.set_mode(ArmMode::Servo).await?;
        arm.set_state(ArmStateCommand::Run).await?;
        arm.arm_streaming().await
    })?;
    let base = runtime.block_on(arm.joints())?;
    let mut pacer = LoopPacer::new(250.0, SystemClock::default()).map_err(Error::Rate)?;
    for k in 0..500 {
        pacer.wait();
        let mut q = base;
        q.0[0] += 0.15 * (std::f64::consts::TAU * 0.5 * k as f64 / 250.0).sin();
        pacer.section("servo", |_| runtime.block_on(arm.servo_joints(&q)))?;
    }
    let stats = pacer.stats();
    let silent = Instant::now();
    let paused_after = loop {
        if emulator.with_controller(|c| c.state()) == state::PAUSED {
            break silent.elapsed();
        }
        if silent.elapsed() > Duration::from_secs(2) {
            return Err(Error::WatchdogSilent);
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let tour = ArmTour {
        command_address: a.command.to_string(),
        report_address: a.real_time.to_string(),
        firmware: format!("{}.{}.{}", version.major, version.minor, version.revision),
        arm_serial: version.arm_sn.to_string(),
        joint_move_s,
        joint_error,
        line_length: (goal.translation() - start.translation()).norm(),
        line_move_s,
        line_error: reached.distance_to(&goal).0,
        servo_targets: stats.iterations,
        servo_hz: stats.achieved_hz,
        servo_jitter_p99: stats.jitter_p99.as_secs_f64(),
        servo_round_trip: stats.sections.first().map_or(0.0, |s| s.mean.as_secs_f64()),
        paused_after: paused_after.as_secs_f64(),
        watchdog_timeout: arm.config().watchdog_timeout.as_secs_f64(),
    };
    runtime.block_on(arm.stop())?;
    drop(arm);
    runtime.block_on(emulator.shutdown());
    Ok(tour)
}

impl fmt::Display for ArmTour {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "xArm6 on the emulated controller (command {}, real-time reports {}): firmware v{}, arm {}",
            self.command_address, self.report_address, self.firmware, self.arm_serial
        )?;
        writeln!(
            f,
            "  queued joint move: done in {:.2} s, largest joint error {:.1e} rad",
            self.joint_move_s, self.joint_error
        )?;
        writeln!(
            f,
            "  queued linear move of {:.0} mm: done in {:.2} s, TCP {:.3} mm from the target",
            self.line_length * 1000.0,
            self.line_move_s,
            self.line_error * 1000.0
        )?;
        writeln!(
            f,
            "  servo stream through the safety layer: {} targets at {:.1} Hz, period jitter p99 {:.0} µs, round trip mean {:.0} µs",
            self.servo_targets,
            self.servo_hz,
            self.servo_jitter_p99 * 1e6,
            self.servo_round_trip * 1e6
        )?;
        writeln!(
            f,
            "  streaming stopped: the watchdog paused the arm after {:.0} ms (timeout {:.0} ms)",
            self.paused_after * 1000.0,
            self.watchdog_timeout * 1000.0
        )
    }
}

/// The Allegro step: a step response of the host-side PD loop, its timing, and the cut-off when
/// the hand's position stream stops.
#[derive(Debug, Clone)]
pub struct HandTour {
    /// The hand's profile, hardware version and serial number as it reported them.
    pub profile: String,
    pub hardware_version: u16,
    pub serial: String,
    /// When all 16 joints came within 0.02 rad of a 0.3 rad step, s (None: not within 2 s).
    pub settled_after: Option<f64>,
    /// The PD loop: its rate, period jitter p99 and mean compute time, s.
    pub pd_hz: f64,
    pub pd_jitter_p99: f64,
    pub pd_compute: f64,
    /// The driver's fault once the position stream was cut.
    pub fault: String,
}

/// Runs the Allegro driver with its host-side PD loop against the hand emulator on the
/// in-process CAN bus (SocketCAN on a real rig).
pub fn hand_on_the_emulator() -> Result<HandTour> {
    let network = CanNetwork::new("in-process CAN");
    let dynamics = DynamicsConfig::allegro_v4(HandSide::Right)?;
    let emulator = AllegroEmulator::spawn(
        network.node(),
        HandEmulatorConfig::default(),
        Box::new(SimpleJointDynamics::new(dynamics, &AllegroJoints::home())),
    );
    // The simulated rig tolerates 10 missing periods before the cut-off (3 on a real hand):
    // the emulated hand shares a small machine's cores with everything else.
    let hand_config = HandConfig {
        missing_periods: 10.0,
        ..HandConfig::default_for(HandSide::Right)
    };
    let hand = AllegroDriver::start(network.node(), hand_config).map_err(Error::HandDriver)?;
    let status = hand.status();
    let home = AllegroJoints::home();
    hand.set_targets(&home).map_err(Error::HandDriver)?;
    std::thread::sleep(Duration::from_millis(300));
    let mut step = home;
    for q in &mut step.0 {
        *q += 0.3;
    }
    hand.set_targets(&step).map_err(Error::HandDriver)?;
    let started = Instant::now();
    let settled_after = loop {
        let error = emulator
            .positions()
            .iter()
            .zip(step.0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if error < 0.02 {
            break Some(started.elapsed().as_secs_f64());
        }
        if started.elapsed() > Duration::from_secs(2) {
            break None;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let stats = hand.status().loop_stats;
    emulator.pause_position_stream(true);
    let cut = Instant::now();
    while hand.status().running && cut.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(HandTour {
        profile: status.profile.to_string(),
        hardware_version: status.info.hardware_version,
        serial: status.serial.to_string(),
        settled_after,
        pd_hz: stats.achieved_hz,
        pd_jitter_p99: stats.jitter_p99.as_secs_f64(),
        pd_compute: stats.sections.first().map_or(0.0, |s| s.mean.as_secs_f64()),
        fault: hand
            .status()
            .fault
            .map(|f| f.to_string())
            .unwrap_or_default(),
    })
}

impl fmt::Display for HandTour {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "Allegro hand on the emulated CAN bus: {} (hardware 0x{:04X}), serial {}",
            self.profile, self.hardware_version, self.serial
        )?;
        match self.settled_after {
            Some(t) => writeln!(
                f,
                "  step of 0.3 rad on all 16 joints: within 0.02 rad after {:.0} ms",
                t * 1000.0
            )?,
            None => writeln!(f, "  step of 0.3 rad: did not settle within 2 s")?,
        }
        writeln!(
            f,
            "  PD loop driven by the position frames: {:.1} Hz, period jitter p99 {:.0} µs, compute mean {:.0} µs",
            self.pd_hz,
            self.pd_jitter_p99 * 1e6,
            self.pd_compute * 1e6
        )?;
        writeln!(
            f,
            "  position stream cut: {}; servo off, zero torque",
            self.fault
        )
    }
}

/// The glove step: the emulator streams the hand model's grasp as Xsens MVN datagrams over UDP,
/// and the receiver turns them back into hand samples.
#[derive(Debug, Clone)]
pub struct GloveTour {
    /// The receiver's address.
    pub address: String,
    /// Samples and datagrams received, lost (sequence gaps) and rejected.
    pub samples: u64,
    pub datagrams: u64,
    pub lost: u64,
    pub rejected: u64,
    /// The right thumb–index distance over the grasp, m: its least and its largest.
    pub closest: f64,
    pub widest: f64,
}

/// Streams 240 samples of the hand model from the glove emulator to the receiver on loopback.
pub fn glove_stream() -> Result<GloveTour> {
    let runtime = tokio::runtime::Runtime::new().map_err(Error::Runtime)?;
    runtime.block_on(async {
        let receiver = GloveReceiver::bind(
            ([127, 0, 0, 1], 0).into(),
            PositionUnits::Auto,
            SourceFilter::Only([127, 0, 0, 1].into()),
        )
        .await
        .map_err(Error::GloveReceiver)?;
        let mut samples = receiver.subscribe();
        let mut config = GloveEmulatorConfig::to(receiver.local_address());
        config.samples = Some(240);
        let emulator = GloveEmulator::start(config, Box::new(HandModelSource::default()))
            .await
            .map_err(Error::GloveEmulator)?;
        receiver.set_source(SourceFilter::OnlyAddr(emulator.local_address()));
        let mut closest = f64::MAX;
        let mut widest = 0.0f64;
        while let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(500), samples.recv()).await
        {
            if let Some(right) = sample.right {
                let d = right
                    .fingers
                    .distance(HandPoint::FirstTip, HandPoint::SecondTip);
                closest = closest.min(d);
                widest = widest.max(d);
            }
        }
        emulator.finish().await.map_err(Error::GloveEmulator)?;
        let stats = receiver.stats();
        Ok(GloveTour {
            address: receiver.local_address().to_string(),
            samples: stats.samples,
            datagrams: stats.datagrams,
            lost: stats.lost,
            rejected: stats.rejected,
            closest,
            widest,
        })
    })
}

impl fmt::Display for GloveTour {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "Glove stream (MVN over UDP {}): {} samples in {} datagrams, {} lost, {} rejected",
            self.address, self.samples, self.datagrams, self.lost, self.rejected
        )?;
        writeln!(
            f,
            "  right thumb-index distance over the grasp: {:.4} .. {:.4} m",
            self.closest, self.widest
        )
    }
}
