//! The xArm6 driver and safety layer against the controller emulator, over loopback TCP.

use std::sync::Arc;
use std::time::{Duration, Instant};

use drivers::arm::{Arm, ArmError, ArmMode, ArmStateCommand, SafetyViolation};
use drivers::safety::{SafeArm, SafetyConfig};
use drivers::xarm::codes::ControllerError;
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use drivers::xarm::emulator::{EmulatorConfig, XArmEmulator, state};
use nalgebra::Vector3;
use retarget::geometry::{ArmBase, Rpy, Tcp, Transform};
use retarget::robots::{XArm6, XArm6Joints};

async fn emulator() -> XArmEmulator {
    XArmEmulator::start(EmulatorConfig::default())
        .await
        .unwrap_or_else(|e| panic!("{e}"))
}

async fn driver(emulator: &XArmEmulator) -> XArmDriver {
    let a = emulator.addresses();
    let config = DriverConfig::for_emulator(&a);
    XArmDriver::connect(config)
        .await
        .unwrap_or_else(|e| panic!("{e}"))
}

async fn ready(arm: &dyn Arm, mode: ArmMode) {
    arm.motion_enable(true)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    arm.set_mode(mode).await.unwrap_or_else(|e| panic!("{e}"));
    arm.set_state(ArmStateCommand::Run)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
}

/// A real-time sample that arrived at least one packet period after this call.
async fn fresh_sample(arm: &XArmDriver) -> drivers::arm::ArmStateSample {
    let seen = arm.latest_state().map_or(0, |s| s.sequence);
    let deadline = Instant::now() + Duration::from_secs(1);
    loop {
        match arm.latest_state() {
            Some(s) if s.sequence >= seen + 2 => return s,
            _ => assert!(Instant::now() < deadline, "no fresh real-time sample"),
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

/// These tests run real-time loops (the emulator's 250 Hz tick, streams, a watchdog): one at a
/// time, so that they do not compete for this machine's two cores.
async fn one_at_a_time() -> tokio::sync::MutexGuard<'static, ()> {
    static LOCK: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());
    LOCK.lock().await
}

fn xarm() -> XArm6 {
    XArm6::builtin().unwrap_or_else(|e| panic!("{e}"))
}

fn max_abs_diff(a: &XArm6Joints, b: &XArm6Joints) -> f64 {
    a.0.iter()
        .zip(b.0)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn enable_move_in_joint_and_cartesian_space_and_read_back() {
    let _serial = one_at_a_time().await;
    let emu = emulator().await;
    let arm = driver(&emu).await;
    assert_eq!(arm.version().major, 2);
    ready(&arm, ArmMode::Position).await;

    let target = XArm6Joints([0.4, -0.2, -1.0, 0.2, 1.2, -0.3]);
    arm.move_joints(&target, 1.5, 15.0)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    arm.wait_until_idle(Duration::from_secs(10))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let joints = arm.joints().await.unwrap_or_else(|e| panic!("{e}"));
    assert!(max_abs_diff(&joints, &target) < 1e-5, "{joints:?}");
    let pose = arm.tcp_pose().await.unwrap_or_else(|e| panic!("{e}"));
    let fk = xarm()
        .flange_pose(&joints)
        .unwrap_or_else(|e| panic!("{e}"));
    let (dp, dr) = pose.relabel::<ArmBase, Tcp>().distance_to(&fk.relabel());
    assert!(dp < 1e-6 && dr < 1e-5, "pose vs FK: {dp} m, {dr} rad");

    let goal: Transform<ArmBase, Tcp> = Transform::from_parts(
        pose.translation() + Vector3::new(0.05, -0.04, 0.03),
        pose.quaternion(),
    );
    arm.move_line(&goal, 0.2, 2.0)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    arm.wait_until_idle(Duration::from_secs(10))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let reached = arm.tcp_pose().await.unwrap_or_else(|e| panic!("{e}"));
    let (dp, dr) = reached.distance_to(&goal);
    assert!(dp < 1e-5 && dr < 1e-4, "linear move: {dp} m, {dr} rad");

    // The real-time report stream keeps the newest state: a packet sent after the motion ended
    // carries the final joints.
    let sample = fresh_sample(&arm).await;
    assert!(sample.received.elapsed() < Duration::from_millis(200));
    assert!(max_abs_diff(&sample.joints, &arm.joints().await.unwrap_or_default()) < 1e-5);
    emu.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_five_seconds_of_servo_targets_at_250_hz() {
    let _serial = one_at_a_time().await;
    let emu = emulator().await;
    let arm = driver(&emu).await;
    ready(&arm, ArmMode::Servo).await;
    let start = arm.joints().await.unwrap_or_else(|e| panic!("{e}"));
    let mut interval = tokio::time::interval(Duration::from_millis(4));
    // After a stall the stream goes on from where it was: no burst of targets, no jump.
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last = start;
    for k in 0..1250 {
        interval.tick().await;
        let t = k as f64 * 0.004;
        let mut q = start;
        // About 0.1 m/s at the TCP: a scheduling stall that bursts several targets into one
        // controller tick stays under the 1.2 m/s servo guard.
        q.0[0] += 0.1 * (2.0 * std::f64::consts::PI * 0.5 * t).sin();
        q.0[4] += 0.05 * (2.0 * std::f64::consts::PI * 0.5 * t).sin();
        arm.servo_joints(&q)
            .await
            .unwrap_or_else(|e| panic!("target {k}: {e}"));
        last = q;
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    let status = arm.status().await.unwrap_or_else(|e| panic!("{e}"));
    assert!(!status.error.is_set(), "{status:?}");
    let joints = arm.joints().await.unwrap_or_else(|e| panic!("{e}"));
    assert!(
        max_abs_diff(&joints, &last) < 1e-5,
        "{joints:?} vs {last:?}"
    );
    // Cartesian streaming too: 1 mm steps down, paced afresh (a burst of missed ticks would
    // send several steps into one controller tick, and the controller's speed guard trips).
    let pose = arm.tcp_pose().await.unwrap_or_else(|e| panic!("{e}"));
    let mut target = pose;
    interval.reset();
    for k in 1..=50 {
        interval.tick().await;
        target = Transform::from_parts(
            pose.translation() - Vector3::new(0.0, 0.0, 0.001 * k as f64),
            pose.quaternion(),
        );
        arm.servo_cartesian(&target)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    let reached = arm.tcp_pose().await.unwrap_or_else(|e| panic!("{e}"));
    assert!(reached.distance_to(&target).0 < 1e-5);
    emu.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn controller_errors_are_typed_and_the_arm_recovers() {
    let _serial = one_at_a_time().await;
    let emu = emulator().await;
    let arm = driver(&emu).await;
    ready(&arm, ArmMode::Position).await;

    // A joint target outside the limits: C23, state 4, mode 0.
    let beyond = XArm6Joints([0.0, 2.5, -1.0, 0.0, 1.0, 0.0]);
    let err = arm.move_joints(&beyond, 1.0, 10.0).await;
    assert!(
        matches!(
            err,
            Err(ArmError::Controller {
                error: ControllerError::C23,
                ..
            })
        ),
        "{err:?}"
    );
    let text = err.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(text.contains("C23 (Joints Angle Exceed Limit)"), "{text}");
    assert_eq!(
        emu.with_controller(|c| (c.state(), c.mode())),
        (state::STOPPED, 0)
    );

    // Recovery: clean error, enable, state 0.
    arm.clean_error().await.unwrap_or_else(|e| panic!("{e}"));
    ready(&arm, ArmMode::Servo).await;
    let status = arm.status().await.unwrap_or_else(|e| panic!("{e}"));
    assert!(
        !status.error.is_set() && status.state == state::READY,
        "{status:?}"
    );

    // A servo jump too fast for the TCP guard: C60 on the next command.
    let mut jump = arm.joints().await.unwrap_or_else(|e| panic!("{e}"));
    jump.0[0] += 0.8;
    arm.servo_joints(&jump)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    tokio::time::sleep(Duration::from_millis(50)).await;
    let err = arm.servo_joints(&jump).await;
    assert!(
        matches!(
            err,
            Err(ArmError::Controller {
                error: ControllerError::C60,
                ..
            })
        ),
        "{err:?}"
    );
    arm.clean_error().await.unwrap_or_else(|e| panic!("{e}"));
    ready(&arm, ArmMode::Position).await;
    let here = arm.joints().await.unwrap_or_else(|e| panic!("{e}"));
    let mut next = here;
    next.0[5] += 0.1;
    arm.move_joints(&next, 1.0, 10.0)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    arm.wait_until_idle(Duration::from_secs(5))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    emu.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn many_clients_share_one_controller() {
    let _serial = one_at_a_time().await;
    let emu = emulator().await;
    let first = driver(&emu).await;
    let second = driver(&emu).await;
    ready(&first, ArmMode::Position).await;
    let target = XArm6Joints([-0.3, -0.2, -1.0, 0.0, 1.2, 0.0]);
    first
        .move_joints(&target, 1.5, 15.0)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    // The second client sees the motion the first one commanded.
    second
        .wait_until_idle(Duration::from_secs(10))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let seen = second.joints().await.unwrap_or_else(|e| panic!("{e}"));
    assert!(max_abs_diff(&seen, &target) < 1e-5);
    for arm in [&first, &second] {
        let sample = fresh_sample(arm).await;
        assert!(max_abs_diff(&sample.joints, &target) < 1e-5);
    }
    emu.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_connection_is_reported_and_reconnect_is_explicit() {
    let _serial = one_at_a_time().await;
    let emu = emulator().await;
    let addresses = emu.addresses();
    let arm = driver(&emu).await;
    emu.shutdown().await;
    let err = arm.joints().await;
    assert!(
        matches!(err, Err(ArmError::ConnectionLost { .. })),
        "{err:?}"
    );
    assert!(arm.connection_lost());
    // Still lost until reconnect is asked for.
    assert!(matches!(
        arm.joints().await,
        Err(ArmError::ConnectionLost { .. })
    ));

    let config = EmulatorConfig {
        host: addresses.command.ip(),
        command_port: addresses.command.port(),
        normal_port: addresses.normal.port(),
        rich_port: addresses.rich.port(),
        real_time_port: addresses.real_time.port(),
        ..EmulatorConfig::default()
    };
    let emu = XArmEmulator::start(config)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    arm.reconnect().await.unwrap_or_else(|e| panic!("{e}"));
    assert!(!arm.connection_lost());
    assert!(arm.joints().await.is_ok());
    emu.shutdown().await;
}

fn safe(arm: XArmDriver) -> SafeArm<XArmDriver> {
    SafeArm::new(Arc::new(arm), xarm(), SafetyConfig::default())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_watchdog_pauses_the_arm_within_150_ms() {
    let _serial = one_at_a_time().await;
    let emu = emulator().await;
    let arm = safe(driver(&emu).await);
    ready(&arm, ArmMode::Servo).await;
    arm.arm_streaming().await.unwrap_or_else(|e| panic!("{e}"));
    let mut q = arm.joints().await.unwrap_or_else(|e| panic!("{e}"));
    let mut last_target = Instant::now();
    for _ in 0..50 {
        tokio::time::sleep(Duration::from_millis(4)).await;
        q.0[0] += 0.002;
        arm.servo_joints(&q).await.unwrap_or_else(|e| panic!("{e}"));
        last_target = Instant::now();
    }
    let paused_after = loop {
        if emu.with_controller(|c| c.state()) == state::PAUSED {
            break last_target.elapsed();
        }
        assert!(
            last_target.elapsed() < Duration::from_secs(2),
            "never paused"
        );
        tokio::time::sleep(Duration::from_millis(1)).await;
    };
    assert!(
        paused_after < Duration::from_millis(150),
        "paused after {paused_after:?}"
    );
    // Not before the timeout (less the few microseconds between the layer's clock and ours).
    assert!(
        paused_after >= Duration::from_millis(99),
        "paused early: {paused_after:?}"
    );
    // Further targets are refused until streaming is re-armed ...
    let err = arm.servo_joints(&q).await;
    assert!(
        matches!(
            err,
            Err(ArmError::Safety {
                violation: SafetyViolation::WatchdogTripped { .. },
                ..
            })
        ),
        "{err:?}"
    );
    // ... which re-seeds from the current pose: no jump on resume.
    arm.arm_streaming().await.unwrap_or_else(|e| panic!("{e}"));
    let here = arm.joints().await.unwrap_or_else(|e| panic!("{e}"));
    assert!(max_abs_diff(&here, &q) < 1e-4);
    q.0[0] += 0.002;
    arm.servo_joints(&q).await.unwrap_or_else(|e| panic!("{e}"));
    emu.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unsafe_targets_are_refused_before_anything_is_sent() {
    let _serial = one_at_a_time().await;
    let emu = emulator().await;
    let arm = safe(driver(&emu).await);
    ready(&arm, ArmMode::Servo).await;
    arm.arm_streaming().await.unwrap_or_else(|e| panic!("{e}"));
    let here = arm.joints().await.unwrap_or_else(|e| panic!("{e}"));
    let sent = emu.with_controller(|c| c.requests());

    let mut step = here;
    step.0[1] += 0.05; // 12.5 rad/s at 250 Hz
    let err = arm.servo_joints(&step).await;
    assert!(
        matches!(
            err,
            Err(ArmError::Safety { violation: SafetyViolation::JointStep { ref joint, .. }, .. }) if joint == "joint2"
        ),
        "{err:?}"
    );

    let mut nan = here;
    nan.0[3] = f64::NAN;
    let err = arm.servo_joints(&nan).await;
    assert!(
        matches!(
            err,
            Err(ArmError::Safety {
                violation: SafetyViolation::NonFinite { .. },
                ..
            })
        ),
        "{err:?}"
    );

    let pose = arm.tcp_pose().await.unwrap_or_else(|e| panic!("{e}"));
    let sent_after_reads = emu.with_controller(|c| c.requests());
    let far: Transform<ArmBase, Tcp> = Transform::from_parts(
        pose.translation() + Vector3::new(0.012, 0.0, 0.0),
        pose.quaternion(),
    );
    let err = arm.servo_cartesian(&far).await;
    let text = err.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(
        text.contains("12.00 mm") && text.contains("8.00 mm"),
        "{text}"
    );

    let outside: Transform<ArmBase, Tcp> = Transform::from_rpy(
        Vector3::new(0.3, 0.0, 1.2),
        Rpy::new(std::f64::consts::PI, 0.0, 0.0),
    );
    let err = arm.move_line(&outside, 0.1, 1.0).await;
    let text = err.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(
        text.contains("TCP z = 1.2000 m is outside the workspace"),
        "{text}"
    );

    let beyond = XArm6Joints([0.0, 2.09, -1.0, 0.0, 1.0, 0.0]);
    let err = arm.move_joints(&beyond, 1.0, 10.0).await;
    let text = err.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(
        text.contains("joint joint2 target 2.0900 rad is outside the safe range"),
        "{text}"
    );

    // One read (tcp_pose) went through; none of the refused commands did.
    assert_eq!(sent_after_reads, sent + 1);
    assert_eq!(emu.with_controller(|c| c.requests()), sent_after_reads);
    emu.shutdown().await;
}
