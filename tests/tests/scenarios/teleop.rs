//! Teleoperation on the simulated rig: the glove emulator's scripted hand drives the xArm6 and
//! Allegro emulators through the real drivers, transports and safety layer.

use std::time::{Duration, Instant};

use drivers::deadman::{Deadman, PendantEmulator, PendantKey, SourceFilter};
use drivers::hand::Hand;
use drivers::xarm::emulator::state;
use simrig::rig::SimRig;
use teleop::session::{Controls, TeleopConfig};

/// Each test runs a whole simulated rig: one at a time on this machine's two cores.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

#[test]
fn teleop_runs_without_watchdog_trips_and_reports_its_latency() {
    let _serial = one_at_a_time();
    let rig = SimRig::start().unwrap_or_else(|e| panic!("{e:#}"));
    let summary = rig
        .teleop(
            &TeleopConfig::default(),
            Duration::from_secs(3),
            &Controls::default(),
            None,
        )
        .unwrap_or_else(|e| panic!("{e:#}"));
    println!("{summary}");
    let r = &summary.report;
    assert_eq!(r.glove_timeouts, 0);
    assert_eq!(r.arm_errors, 0, "{:?}", r.last_arm_error);
    assert!(
        r.samples > 250,
        "{} glove samples in 3 s at 120 Hz",
        r.samples
    );
    assert!(summary.arm_latency.count > 250 && summary.hand_latency.count > 250);
    // The commanded TCP is followed (the emulator executes servo targets at full speed).
    assert!(
        summary.arm_tracking_rms < 0.005,
        "{}",
        summary.arm_tracking_rms
    );
}

/// The control threads ask for SCHED_FIFO and the run says what they got: FIFO where the OS
/// allows it (root here), else SCHED_OTHER with the reason; with real-time scheduling off, every
/// role says so and no thread is promoted.
#[test]
fn the_run_reports_how_its_control_threads_were_scheduled() {
    use drivers::realtime::{RealtimeConfig, Scheduling};
    let _serial = one_at_a_time();
    let run = |config: RealtimeConfig| {
        drivers::realtime::configure(config).unwrap_or_else(|e| panic!("{e}"));
        let rig = SimRig::start().unwrap_or_else(|e| panic!("{e:#}"));
        rig.teleop(
            &TeleopConfig::default(),
            Duration::from_millis(500),
            &Controls::default(),
            None,
        )
        .unwrap_or_else(|e| panic!("{e:#}"))
    };
    let off = run(RealtimeConfig::off());
    let (roles, _) = drivers::realtime::report();
    assert!(roles.len() >= 4, "{roles:?}");
    for r in &roles {
        assert_eq!(
            r.scheduling,
            Scheduling::Normal {
                reason: "real-time scheduling is off".into()
            },
            "{:?}",
            r.role
        );
    }
    assert!(
        off.to_string()
            .contains("device I/O runtime (real-time scheduling is off)"),
        "{off}"
    );
    let on = run(RealtimeConfig {
        lock_memory: false,
        ..RealtimeConfig::default()
    });
    let (roles, _) = drivers::realtime::report();
    for r in &roles {
        match &r.scheduling {
            Scheduling::Fifo { priority } => assert!((77..=80).contains(priority), "{r:?}"),
            Scheduling::Normal { reason } => assert!(reason.contains("refused"), "{r:?}"),
        }
    }
    assert!(
        on.scheduling.contains("teleop arm loop"),
        "{}",
        on.scheduling
    );
    drivers::realtime::configure(RealtimeConfig::default()).unwrap_or_else(|e| panic!("{e}"));
}

/// Teleop with the default settings until `seconds` pass or the e-stop.
fn run_teleop(rig: &SimRig, controls: &Controls, seconds: u64) -> teleop::TeleopReport {
    let devices = teleop::TeleopDevices {
        runtime: rig.runtime.handle(),
        arm: &rig.arm,
        hand: &rig.hand,
        glove: &rig.glove,
    };
    teleop::run(
        devices,
        &TeleopConfig::default(),
        Duration::from_secs(seconds),
        controls,
        None,
    )
    .unwrap_or_else(|e| panic!("{e:#}"))
}

#[test]
fn cutting_the_glove_stream_pauses_the_arm_within_150_ms() {
    let _serial = one_at_a_time();
    let rig = SimRig::start().unwrap_or_else(|e| panic!("{e:#}"));
    let controls = Controls::default();
    let estop = controls.estop.clone();
    let paused_after = std::thread::scope(|scope| {
        let running = scope.spawn(|| run_teleop(&rig, &controls, 10));
        std::thread::sleep(Duration::from_millis(1500));
        rig.glove_emulator.stop();
        let (_, last_sent) = rig
            .glove_emulator
            .last_sent()
            .unwrap_or_else(|| panic!("nothing sent"));
        let deadline = Instant::now() + Duration::from_secs(2);
        let paused = loop {
            if rig.arm_emulator.with_controller(|c| c.state()) == state::PAUSED {
                break last_sent.elapsed();
            }
            assert!(Instant::now() < deadline, "the arm was never paused");
            std::thread::sleep(Duration::from_millis(1));
        };
        estop.trigger();
        let report = running.join().unwrap_or_else(|_| panic!("teleop panicked"));
        assert_eq!(report.glove_timeouts, 1);
        assert!(report.stopped_by_estop);
        paused
    });
    println!(
        "glove stream cut: the arm paused {:.0} ms after the last glove datagram",
        paused_after.as_secs_f64() * 1000.0
    );
    assert!(
        paused_after < Duration::from_millis(150),
        "{paused_after:?}"
    );
    // The e-stop then stopped both devices.
    assert_eq!(
        rig.arm_emulator.with_controller(|c| c.state()),
        state::STOPPED
    );
    rig_tests::wait_until_servo_off(
        &rig.hand_emulator,
        Duration::from_secs(1),
        "the e-stop did not switch the hand off",
    );
}

/// Waits (polling the emulator, up to 5 s) until the arm is paused (`true`) or running again;
/// returns how long that took.
fn wait_for_pause(rig: &SimRig, paused: bool) -> Duration {
    let start = Instant::now();
    while (rig.arm_emulator.with_controller(|c| c.state()) == state::PAUSED) != paused {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "the arm never {}",
            if paused { "paused" } else { "resumed" }
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    start.elapsed()
}

#[test]
fn the_deadman_pauses_the_arm_and_holds_the_hand_and_resumes_without_a_jump() {
    let _serial = one_at_a_time();
    let rig = SimRig::start().unwrap_or_else(|e| panic!("{e:#}"));
    let key = PendantKey::ephemeral().unwrap_or_else(|e| panic!("{e}"));
    let deadman = Deadman::pendant(
        ([127, 0, 0, 1], 0).into(),
        SourceFilter::Only([127, 0, 0, 1].into()),
        key.clone(),
        Duration::from_millis(100),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let address = deadman.local_address().unwrap_or_else(|| panic!("listens"));
    let pendant = PendantEmulator::start(address, Duration::from_millis(10), true, key)
        .unwrap_or_else(|e| panic!("{e}"));
    let controls = Controls {
        estop: Default::default(),
        deadman,
    };
    let (released_after, silent_after, report) = std::thread::scope(|scope| {
        let running = scope.spawn(|| run_teleop(&rig, &controls, 20));
        // Teleop for a second, then the operator lets go of the pedal.
        std::thread::sleep(Duration::from_secs(1));
        assert_ne!(
            rig.arm_emulator.with_controller(|c| c.state()),
            state::PAUSED
        );
        pendant.set_pressed(false);
        let released_after = wait_for_pause(&rig, true);
        // The hand holds while the glove's hand keeps moving.
        let held = rig.hand.state().map(|s| s.targets);
        std::thread::sleep(Duration::from_millis(400));
        assert_eq!(rig.hand.state().map(|s| s.targets), held, "the hand moved");
        // Pressed again: teleop resumes from where the arm is.
        pendant.set_pressed(true);
        wait_for_pause(&rig, false);
        std::thread::sleep(Duration::from_secs(1));
        assert_ne!(
            rig.hand.state().map(|s| s.targets),
            held,
            "the hand resumed"
        );
        // A pendant that goes silent (cable pulled) counts as released.
        pendant.set_silent(true);
        let silent_after = wait_for_pause(&rig, true);
        controls.estop.trigger();
        let report = running.join().unwrap_or_else(|_| panic!("teleop panicked"));
        (released_after, silent_after, report)
    });
    println!(
        "deadman released: the arm paused after {:.0} ms; pendant silent: after {:.0} ms",
        released_after.as_secs_f64() * 1e3,
        silent_after.as_secs_f64() * 1e3
    );
    assert!(
        released_after < Duration::from_millis(100),
        "{released_after:?}"
    );
    // The 100 ms timeout, then at most a loop cycle and a datagram.
    assert!(
        silent_after < Duration::from_millis(250),
        "{silent_after:?}"
    );
    assert_eq!(report.deadman_releases, 2);
    assert_eq!(report.glove_timeouts, 0);
    // Re-engaging at the current pose: no step the safety layer or the controller refused.
    assert_eq!(report.arm_errors, 0, "{:?}", report.first_arm_error);
    assert!(report.stopped_by_estop);
}

/// Both hands held flat in front of the body, not moving.
#[derive(Debug)]
struct FlatHands;

impl drivers::glove::emulator::HandScript for FlatHands {
    fn hands_at(
        &self,
        _t: f64,
    ) -> [(
        retarget::robots::HandSide,
        retarget::hand::HandPose,
        nalgebra::Isometry3<f64>,
    ); 2] {
        use nalgebra::{Isometry3, Translation3, UnitQuaternion};
        use retarget::hand::HandPose;
        use retarget::robots::HandSide;
        let at = |y: f64, yaw: f64| {
            Isometry3::from_parts(
                Translation3::new(0.35, y, 1.05),
                UnitQuaternion::from_euler_angles(0.3, 0.0, yaw),
            )
        };
        [
            (
                HandSide::Right,
                HandPose::flat(),
                at(-0.2, std::f64::consts::FRAC_PI_2),
            ),
            (
                HandSide::Left,
                HandPose::flat(),
                at(0.25, -std::f64::consts::FRAC_PI_2),
            ),
        ]
    }
}

/// `--hand-scale flat`: an operator whose first sample is a flat hand (1.15 × the nominal
/// one) is calibrated and teleop runs; one whose hand is bent at the start is refused with the
/// reason, and the arm stops.
#[test]
fn the_operators_hand_size_is_calibrated_from_a_flat_hand_and_a_bent_one_is_refused() {
    use drivers::glove::emulator::HandModelSource;
    use retarget::hand::{HandShape, HumanHand};
    use retarget::robots::HandSide;
    use teleop::session::HandFitChoice;
    let _serial = one_at_a_time();
    let config = TeleopConfig {
        hand_fit: HandFitChoice::FromFlatHand,
        ..TeleopConfig::default()
    };
    let big = HandShape::default().scaled(1.15);
    let rig = SimRig::start_with(HandModelSource {
        right: HumanHand::new(HandSide::Right, big),
        left: HumanHand::new(HandSide::Left, big),
        script: Some(std::sync::Arc::new(FlatHands)),
        ..HandModelSource::default()
    })
    .unwrap_or_else(|e| panic!("{e:#}"));
    let summary = rig
        .teleop(&config, Duration::from_secs(1), &Controls::default(), None)
        .unwrap_or_else(|e| panic!("{e:#}"));
    assert!(summary.report.samples > 60, "{summary}");
    assert_eq!(summary.report.best_fits, 0, "{summary}");
    drop(rig);

    let rig = SimRig::start().unwrap_or_else(|e| panic!("{e:#}"));
    let refused = rig
        .teleop(&config, Duration::from_secs(1), &Controls::default(), None)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_else(|| panic!("a bent hand was taken for a flat one"));
    assert!(
        refused.starts_with("the operator's hand size: hold the hand flat when teleop starts"),
        "{refused}"
    );
}
