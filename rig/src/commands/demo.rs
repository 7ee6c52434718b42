//! `rig demo`: the main job on the simulated rig, one step after another, each printing its
//! figures: the robot models' forward kinematics (xArm6, both Allegro hands), the human hand
//! model in its named postures, a demonstration's O / H / R records stacked into the learned
//! retargeter's time × channel matrices; the xArm6 driver and safety layer, the Allegro PD driver
//! and the glove stream, each against its device's emulator; teleoperation and replay on the
//! simulated rig; camera calibration and tracking with synthetic cameras; the live capture with
//! the trigger box emulator, recording a human demo and a robot teleop demo and exporting them as
//! a LeRobot dataset and as training arrays; and the physics world with a scripted task demo,
//! retargeted, replayed and evaluated.

use std::f64::consts::FRAC_PI_3;
use std::io::Write;

use anyhow::Context;
use nalgebra::Vector3;
use retarget::geometry::{Rpy, Transform};
use retarget::hand::{HandPoint, HandPose, HandShape, HumanHand};
use retarget::repr::{
    ChannelMatrix, FrameRecord, HumanHandFrame, ObjectFrame, RobotActionFrame, Trajectory,
};
use retarget::robots::{AllegroHand, AllegroJoints, Finger, HandSide, XArm6, XArm6Joints};

use crate::cli::DemoArgs;
use crate::cli_values::{MethodArg, RetargeterArg};

/// Rate of the demonstration trajectory, as the capture system records.
const CAPTURE_RATE_HZ: f64 = 30.0;

pub fn run(args: &DemoArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    writeln!(out, "rig demo: the simulated rig")?;
    writeln!(
        out,
        "Runs today: robot models and kinematics, the human hand model, the O / H / R records, the\nxArm6 driver and safety layer, the Allegro hand's PD driver and the glove stream, each against\nthe emulator of its device; teleoperation and replay; camera calibration and tracking with\nsynthetic cameras; the live capture pipeline with the trigger box emulator, recording episodes\nof a human demo and of a robot teleop demo and exporting them as a LeRobot dataset and as\ntraining arrays; the physics world with a scripted task demo, retargeted, replayed and\nevaluated.\n"
    )?;
    arm_kinematics(out)?;
    hand_kinematics(out)?;
    human_hand(out)?;
    demonstration(out)?;
    arm_on_the_emulator(out)?;
    hand_on_the_emulator(out)?;
    glove_stream(out)?;
    teleoperation(out)?;
    vision(out)?;
    record_and_export(args, out)?;
    physics_world(args, out)?;
    writeln!(out, "demo finished")?;
    Ok(())
}

fn arm_kinematics(out: &mut dyn Write) -> anyhow::Result<()> {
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
        arm.check_limits(&q)
            .with_context(|| format!("demo pose {name}"))?;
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

fn hand_kinematics(out: &mut dyn Write) -> anyhow::Result<()> {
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

fn human_hand(out: &mut dyn Write) -> anyhow::Result<()> {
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
fn demonstration(out: &mut dyn Write) -> anyhow::Result<()> {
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

/// The xArm6 driver, behind the safety layer, against the controller emulator over loopback TCP:
/// the same code and wire protocol as on the real arm.
fn arm_on_the_emulator(out: &mut dyn Write) -> anyhow::Result<()> {
    use drivers::arm::{Arm, ArmMode, ArmStateCommand};
    use drivers::pacer::{LoopPacer, SystemClock};
    use drivers::safety::{SafeArm, SafetyConfig};
    use drivers::xarm::driver::{DriverConfig, XArmDriver};
    use drivers::xarm::emulator::{EmulatorConfig, XArmEmulator, state};
    use std::sync::Arc;
    use std::time::{Duration, Instant};

    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    let emulator = runtime.block_on(XArmEmulator::start(EmulatorConfig::default()))?;
    let a = emulator.addresses();
    let driver = runtime.block_on(XArmDriver::connect(DriverConfig::for_emulator(&a)))?;
    let version = driver.version();
    let arm = SafeArm::new(Arc::new(driver), XArm6::builtin()?, SafetyConfig::default());
    writeln!(
        out,
        "xArm6 on the emulated controller (command {}, real-time reports {}): firmware v{}.{}.{}, arm {}",
        a.command, a.real_time, version.major, version.minor, version.revision, version.arm_sn
    )?;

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
    let error = joints
        .0
        .iter()
        .zip(target.0)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    writeln!(
        out,
        "  queued joint move: done in {:.2} s, largest joint error {:.1e} rad",
        started.elapsed().as_secs_f64(),
        error
    )?;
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
    writeln!(
        out,
        "  queued linear move of {:.0} mm: done in {:.2} s, TCP {:.3} mm from the target",
        (goal.translation() - start.translation()).norm() * 1000.0,
        started.elapsed().as_secs_f64(),
        reached.distance_to(&goal).0 * 1000.0
    )?;

    runtime.block_on(async {
        arm.set_mode(ArmMode::Servo).await?;
        arm.set_state(ArmStateCommand::Run).await?;
        arm.arm_streaming().await
    })?;
    let base = runtime.block_on(arm.joints())?;
    let mut pacer = LoopPacer::new(250.0, SystemClock::default())?;
    for k in 0..500 {
        pacer.wait();
        let mut q = base;
        q.0[0] += 0.15 * (std::f64::consts::TAU * 0.5 * k as f64 / 250.0).sin();
        pacer.section("servo", |_| runtime.block_on(arm.servo_joints(&q)))?;
    }
    let stats = pacer.stats();
    writeln!(
        out,
        "  servo stream through the safety layer: {} targets at {:.1} Hz, period jitter p99 {:.0} µs, round trip mean {:.0} µs",
        stats.iterations,
        stats.achieved_hz,
        stats.jitter_p99.as_secs_f64() * 1e6,
        stats
            .sections
            .first()
            .map_or(0.0, |s| s.mean.as_secs_f64() * 1e6)
    )?;
    let silent = Instant::now();
    let paused = loop {
        if emulator.with_controller(|c| c.state()) == state::PAUSED {
            break silent.elapsed();
        }
        if silent.elapsed() > Duration::from_secs(2) {
            anyhow::bail!("the watchdog did not pause the emulated arm");
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    writeln!(
        out,
        "  streaming stopped: the watchdog paused the arm after {:.0} ms (timeout {} ms)\n",
        paused.as_secs_f64() * 1000.0,
        arm.config().watchdog_timeout.as_millis()
    )?;
    runtime.block_on(arm.stop())?;
    drop(arm);
    runtime.block_on(emulator.shutdown());
    Ok(())
}

/// The Allegro driver with its host-side PD loop against the hand emulator on the in-process CAN
/// bus (SocketCAN on a real rig).
fn hand_on_the_emulator(out: &mut dyn Write) -> anyhow::Result<()> {
    use drivers::allegro::driver::{AllegroDriver, HandConfig};
    use drivers::allegro::emulator::{
        AllegroEmulator, DynamicsConfig, EmulatorConfig, SimpleJointDynamics,
    };
    use drivers::can::CanNetwork;
    use drivers::hand::Hand;
    use std::time::{Duration, Instant};

    let network = CanNetwork::new("in-process CAN");
    let dynamics = DynamicsConfig::allegro_v4(HandSide::Right)?;
    let emulator = AllegroEmulator::spawn(
        network.node(),
        EmulatorConfig::default(),
        Box::new(SimpleJointDynamics::new(dynamics, &AllegroJoints::home())),
    );
    // The simulated rig tolerates 10 missing periods before the cut-off (3 on a real hand):
    // the emulated hand shares a small machine's cores with everything else.
    let hand_config = HandConfig {
        missing_periods: 10.0,
        ..HandConfig::default_for(HandSide::Right)
    };
    let hand = AllegroDriver::start(network.node(), hand_config)?;
    let status = hand.status();
    writeln!(
        out,
        "Allegro hand on the emulated CAN bus: {} (hardware 0x{:04X}), serial {}",
        status.profile, status.info.hardware_version, status.serial
    )?;
    let home = AllegroJoints::home();
    hand.set_targets(&home)?;
    std::thread::sleep(Duration::from_millis(300));
    let mut step = home;
    for q in &mut step.0 {
        *q += 0.3;
    }
    hand.set_targets(&step)?;
    let started = Instant::now();
    let settled = loop {
        let error = emulator
            .positions()
            .iter()
            .zip(step.0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if error < 0.02 {
            break Some(started.elapsed());
        }
        if started.elapsed() > Duration::from_secs(2) {
            break None;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    match settled {
        Some(t) => writeln!(
            out,
            "  step of 0.3 rad on all 16 joints: within 0.02 rad after {:.0} ms",
            t.as_secs_f64() * 1000.0
        )?,
        None => writeln!(out, "  step of 0.3 rad: did not settle within 2 s")?,
    }
    let stats = hand.status().loop_stats;
    writeln!(
        out,
        "  PD loop driven by the position frames: {:.1} Hz, period jitter p99 {:.0} µs, compute mean {:.0} µs",
        stats.achieved_hz,
        stats.jitter_p99.as_secs_f64() * 1e6,
        stats
            .sections
            .first()
            .map_or(0.0, |s| s.mean.as_secs_f64() * 1e6)
    )?;
    emulator.pause_position_stream(true);
    let cut = Instant::now();
    while hand.status().running && cut.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_millis(1));
    }
    let fault = hand
        .status()
        .fault
        .map(|f| f.to_string())
        .unwrap_or_default();
    writeln!(
        out,
        "  position stream cut: {fault}; servo off, zero torque\n"
    )?;
    Ok(())
}

/// The glove emulator streams the hand model as Xsens MVN datagrams over UDP; the receiver turns
/// them back into hand samples.
fn glove_stream(out: &mut dyn Write) -> anyhow::Result<()> {
    use drivers::glove::emulator::{GloveEmulator, GloveEmulatorConfig, HandModelSource};
    use drivers::glove::hands::PositionUnits;
    use drivers::glove::{GloveReceiver, SourceFilter};

    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    runtime.block_on(async {
        let receiver = GloveReceiver::bind(
            ([127, 0, 0, 1], 0).into(),
            PositionUnits::Auto,
            SourceFilter::Only([127, 0, 0, 1].into()),
        )
        .await?;
        let mut samples = receiver.subscribe();
        let mut config = GloveEmulatorConfig::to(receiver.local_address());
        config.samples = Some(240);
        let emulator = GloveEmulator::start(config, Box::new(HandModelSource::default())).await?;
        receiver.set_source(SourceFilter::OnlyAddr(emulator.local_address()));
        let mut closest = f64::MAX;
        let mut widest = 0.0f64;
        while let Ok(Ok(sample)) =
            tokio::time::timeout(std::time::Duration::from_millis(500), samples.recv()).await
        {
            if let Some(right) = sample.right {
                let d = right
                    .fingers
                    .distance(HandPoint::FirstTip, HandPoint::SecondTip);
                closest = closest.min(d);
                widest = widest.max(d);
            }
        }
        emulator.finish().await?;
        let stats = receiver.stats();
        writeln!(
            out,
            "Glove stream (MVN over UDP {}): {} samples in {} datagrams, {} lost, {} rejected",
            receiver.local_address(),
            stats.samples,
            stats.datagrams,
            stats.lost,
            stats.rejected
        )?;
        writeln!(
            out,
            "  right thumb-index distance over the grasp: {:.4} .. {:.4} m\n",
            closest, widest
        )?;
        anyhow::Ok(())
    })
}

/// Three seconds of teleoperation on the simulated rig: the glove emulator's scripted hand drives
/// the arm and the hand.
fn teleoperation(out: &mut dyn Write) -> anyhow::Result<()> {
    let rig = simrig::rig::SimRig::start()?;
    writeln!(
        out,
        "Teleoperation on the simulated rig (glove → fingertip IK + wrist clutch → safety → xArm6 + Allegro), 3 s:"
    )?;
    let summary = crate::commands::teleop::run_on(&rig, 3.0)?;
    crate::commands::teleop::print(&summary, out)?;

    // Then a replay of a 3 s robot trajectory R, checked first over its whole length.
    use drivers::arm::Arm;
    let trajectory = teleop::replay::demo_trajectory(3.0)?;
    let config = teleop::replay::ReplayConfig::default();
    let seed = rig.runtime.block_on(rig.arm.joints())?;
    let plan = teleop::replay::preflight(&trajectory, &seed, &config)?;
    let report = teleop::replay::execute(
        rig.runtime.handle(),
        &plan,
        &config,
        &rig.arm,
        &rig.hand,
        None,
        &teleop::session::EStop::default(),
    )?;
    writeln!(
        out,
        "Replay of a {}-frame R trajectory after its pre-flight: arm joint tracking RMS {:.5} rad (max {:.5}), hand joint RMS {:.4} rad\n",
        report.frames, report.arm_rms, report.arm_max, report.hand_rms
    )?;
    Ok(())
}

/// Synthetic cameras: calibrate a ring of eight from rendered board images (the same path as
/// `rig calibrate cameras`), then track the marker cube with the result.
fn vision(out: &mut dyn Write) -> anyhow::Result<()> {
    use calibration::render::{RenderSettings, Renderer};
    use calibration::tracking::{ObjectModel, Track, TrackerOptions};
    let dir = std::env::temp_dir().join(format!("rig-demo-vision-{}", std::process::id()));
    let result = (|| -> anyhow::Result<()> {
        let truth = calibration::synthetic::ring_rig(8, 1.8, 1280, 800, 900.0, 21);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let board_file = dir.join("charuco_5x7_80mm.toml");
        std::fs::write(
            &board_file,
            include_str!("../../../assets/boards/charuco_5x7_80mm.toml"),
        )
        .with_context(|| format!("writing {}", board_file.display()))?;
        let board = calibration::board::Board::load(&board_file)?;
        let poses = calibration::synthetic::board_motion(40, (0.4, 0.56), (1.2, 0.8), 0.8, 22);
        let started = std::time::Instant::now();
        let written = calibration::synthetic::write_board_images(
            &truth,
            &board,
            &poses,
            &RenderSettings::default(),
            &dir.join("board"),
        )?;
        writeln!(
            out,
            "Vision: {written} synthetic 1280 × 800 images of {} from 8 cameras on a 1.8 m ring, rendered in {:.1} s; calibrating:",
            board_file
                .file_name()
                .map(|n| n.to_string_lossy())
                .unwrap_or_default(),
            started.elapsed().as_secs_f64()
        )?;
        let (t, r) = (poses[0].translation.vector, poses[0].rotation.scaled_axis());
        let calibration_file = dir.join("calibration.toml");
        let args = crate::cli::CamerasArgs {
            board: board_file,
            images: dir.join("board"),
            out: calibration_file.clone(),
            world_frame: None,
            board_pose: Some(format!("{},{},{},{},{},{}", t.x, t.y, t.z, r.x, r.y, r.z)),
            fix_intrinsics: false,
            intrinsics_views: 25,
        };
        let mut printed = Vec::new();
        crate::commands::vision::calibrate_cameras(&args, &mut printed)?;
        let text = String::from_utf8_lossy(&printed);
        if let Some(line) = text.lines().find(|l| l.starts_with("reprojection RMS")) {
            writeln!(out, "  {line}")?;
        }
        let (cameras, _) = calibration::aniposelib::load(&calibration_file)?;
        let worst = cameras
            .iter()
            .zip(&truth)
            .map(|(c, t)| (c.centre() - t.centre()).norm())
            .fold(0.0, f64::max);
        let worst_angle = cameras
            .iter()
            .zip(&truth)
            .map(|(c, t)| c.t_cam_world.rotation.angle_to(&t.t_cam_world.rotation))
            .fold(0.0, f64::max);
        writeln!(
            out,
            "  camera centres within {:.2} mm and orientations within {:.3}° of the truth",
            worst * 1e3,
            worst_angle.to_degrees()
        )?;
        // Track the marker cube along a path over the table with the calibrated cameras.
        let model = ObjectModel::from_toml(
            include_str!("../../../assets/objects/marker_cube.toml"),
            "marker_cube.toml",
        )?;
        let mut det = calibration::markers::detector(model.dictionary, &Default::default())?;
        let mut renderer = Renderer::new();
        let mut errors = Vec::new();
        let mut previous = None;
        let started = std::time::Instant::now();
        for frame in 0..10 {
            let s = frame as f64 * 0.3;
            let pose = nalgebra::Isometry3::new(
                Vector3::new(0.25 * s.sin(), 0.15 * s.cos(), 0.2),
                Vector3::new(0.2 * s, 0.1, 0.4 * s),
            );
            let scene = calibration::synthetic::object_surfaces(&model, 0.1, &pose)?;
            let mut detections = Vec::new();
            for cam in &truth {
                detections.push(det.detect(&renderer.render(
                    cam,
                    &scene,
                    &RenderSettings::default(),
                    frame,
                )?)?);
            }
            if let Track::Tracked { t_world_object, .. } = calibration::tracking::track(
                &cameras,
                &model,
                &detections,
                previous.as_ref(),
                &TrackerOptions::default(),
            )? {
                errors.push((t_world_object.translation.vector - pose.translation.vector).norm());
                previous = Some(t_world_object);
            }
        }
        errors.sort_by(f64::total_cmp);
        writeln!(
            out,
            "  tracked the marker cube in {} of 10 frame-sets (render + detect + track {:.1} s): median position error {:.2} mm\n",
            errors.len(),
            started.elapsed().as_secs_f64(),
            errors.get(errors.len() / 2).copied().unwrap_or(f64::NAN) * 1e3
        )?;
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// A human demo recorded on the simulated rig, crash-safe, then exported.
fn record_and_export(args: &DemoArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let root = match &args.keep {
        Some(dir) => dir.clone(),
        None => tempfile_dir("rig-demo-episodes")?,
    };
    let result = (|| -> anyhow::Result<()> {
        let config = simrig::pipeline::SimCaptureConfig {
            cameras: 8,
            seconds: 4.0,
            object: "bottle".into(),
            ..Default::default()
        };
        let episodes = root.join("episodes");
        let settings = capture::pipeline::RecordSettings {
            root: episodes.clone(),
            name: crate::commands::record::default_name("demo-bottle"),
            min_free_bytes: 100_000_000,
            outcome: Some(episode::Outcome::Success),
        };
        writeln!(
            out,
            "Recording a human demo on the simulated rig (trigger → cameras → detection → frame-sets →\ntracking and the glove's hand → the episode log and videos; the scripted demonstrator picks\nup the bottle{}):",
            if args.keep.is_some() {
                ""
            } else {
                "; written to a temporary directory, `--keep DIR` keeps it"
            }
        )?;
        let report = simrig::pipeline::run_sim(&config, Some(&settings), &mut |_| {
            capture::pipeline::Control::Continue
        })?;
        capture::pipeline::print(&config.title(), &report, out)?;
        let dir = episodes.join(&settings.name);
        let episode = episode::Episode::load(&dir)?;
        let size: u64 = std::fs::read_dir(&dir)?
            .filter_map(|e| e.ok()?.metadata().ok())
            .map(|m| m.len())
            .sum();
        writeln!(
            out,
            "  {}: log.mcap ({} frame-sets, {} glove samples, {} object poses) and {} videos, {:.1} MB",
            dir.display(),
            episode.frame_sets.len(),
            episode.glove.len(),
            episode.objects.len(),
            episode.meta.cameras.len(),
            size as f64 / 1e6
        )?;
        let loaded = std::slice::from_ref(&episode);
        let dataset = root.join("dataset");
        let mut log = Vec::new();
        let info = dataset::export::lerobot(
            loaded,
            &["cam00".into(), "cam04".into()],
            &dataset,
            &mut log,
        )?;
        writeln!(
            out,
            "  LeRobot v3 dataset {}: {} frames at {:?} Hz, videos of cam00 and cam04",
            dataset.display(),
            info.total_frames,
            info.fps
        )?;
        let arrays = root.join("trajectories");
        dataset::export::trajectories(loaded, &arrays)?;
        writeln!(
            out,
            "  training arrays {}: O (9) and H (81) per frame\n",
            arrays
                .join(format!("{}.parquet", episode.meta.name))
                .display()
        )?;

        // A robot teleop demo of the same task, recorded and exported the same way.
        writeln!(
            out,
            "Recording a robot teleop demo on the simulated rig (the demonstrator's glove drives the xArm6\nand the Allegro through the teleop loop; the cameras track the bottle the robot's hand carries):"
        )?;
        let name = crate::commands::record::default_name("demo-teleop");
        let mut teleop =
            crate::cli::RecordTeleopArgs::simulated(episodes.clone(), Some(name.clone()), 6.0);
        teleop.episode.min_free_mb = 100;
        teleop.episode.outcome = Some(crate::cli::OutcomeArg::Success);
        let mut quiet = Vec::new();
        crate::commands::record::teleop(&teleop, &mut quiet)?;
        // The recorder's summary without its per-second progress lines.
        for line in String::from_utf8_lossy(&quiet).lines() {
            if line.starts_with("  ") {
                writeln!(out, "{line}")?;
            }
        }
        let episode = episode::Episode::load(&episodes.join(&name))?;
        dataset::export::trajectories(std::slice::from_ref(&episode), &arrays)?;
        writeln!(
            out,
            "  training arrays {}: O (9), H (81), R (25) and the measured state (22) per frame\n",
            arrays.join(format!("{name}.parquet")).display()
        )?;
        Ok(())
    })();
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
    result
}

/// A scripted task demo recorded on the simulated rig, retargeted by the two baselines and
/// replayed in the physics world through the emulators: the evaluation table for one episode.
fn physics_world(args: &DemoArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let root = match &args.keep {
        Some(dir) => dir.join("physics"),
        None => tempfile_dir("rig-demo-physics")?,
    };
    let result = (|| -> anyhow::Result<()> {
        writeln!(
            out,
            "\nThe physics world (rapier3d): the bottle task demonstrated by the scripted human (4 cameras,\nthe glove), then retargeted by the Fingertip and Fingertip + Midjoint baselines and replayed\nthrough the xArm and Allegro emulators, whose fingers are the world's bodies:"
        )?;
        let demos = root.join("demos");
        crate::commands::simulate::demos(
            &crate::cli::SimulateDemosArgs {
                task: sim::objects::ObjectKind::Bottle,
                kind: crate::cli::DemoKind::Mocap,
                count: 1,
                first_seed: 0,
                out: demos.clone(),
                cameras: 4,
                width: 640,
                height: 480,
                fps: 30.0,
                seconds: 10.0,
                no_rehearsal: false,
            },
            out,
        )?;
        crate::commands::eval::eval(
            &crate::cli::EvalArgs {
                task: vec![sim::objects::ObjectKind::Bottle],
                method: vec![
                    MethodArg::Retarget(RetargeterArg::Fingertip),
                    MethodArg::Retarget(RetargeterArg::FingertipMidjoint),
                ],
                episodes: vec![demos],
                noise: 0.0,
                models: None,
                limit: None,
                seed: 0,
                out: root.join("eval"),
                latent: Default::default(),
                accept_damaged: false,
            },
            out,
        )
    })();
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
    result
}

fn tempfile_dir(prefix: &str) -> anyhow::Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("{prefix}-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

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
