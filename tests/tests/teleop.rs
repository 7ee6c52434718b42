//! Teleoperation on the simulated rig: the glove emulator's scripted hand drives the xArm6 and
//! Allegro emulators through the real drivers, transports and safety layer.

use std::time::{Duration, Instant};

use drivers::xarm::emulator::state;
use rig::sim::SimRig;
use rig::teleop::{self, EStop, TeleopConfig};

/// Each test runs a whole simulated rig: one at a time on this machine's two cores.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

#[test]
fn teleop_runs_without_watchdog_trips_and_reports_its_latency() {
    let _serial = one_at_a_time();
    let rig = SimRig::start().unwrap_or_else(|e| panic!("{e:#}"));
    let summary = rig::commands::teleop::run_on(&rig, 3.0).unwrap_or_else(|e| panic!("{e:#}"));
    let mut text = Vec::new();
    rig::commands::teleop::print(&summary, &mut text).unwrap_or_else(|e| panic!("{e}"));
    println!("{}", String::from_utf8_lossy(&text));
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

#[test]
fn cutting_the_glove_stream_pauses_the_arm_within_150_ms() {
    let _serial = one_at_a_time();
    let rig = SimRig::start().unwrap_or_else(|e| panic!("{e:#}"));
    let estop = EStop::default();
    let config = TeleopConfig::default();
    let paused_after = std::thread::scope(|scope| {
        let running = scope.spawn(|| {
            teleop::run(
                rig.runtime.handle(),
                &config,
                &rig.arm,
                &rig.hand,
                &rig.glove,
                Duration::from_secs(10),
                &estop,
            )
        });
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
        let report = report.unwrap_or_else(|e| panic!("{e:#}"));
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
    assert!(!rig.hand_emulator.servo_on());
}
