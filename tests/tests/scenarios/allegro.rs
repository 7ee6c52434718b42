//! The Allegro driver and its host-side PD loop against the hand emulator on the in-process CAN
//! bus: start-up, step and sine tracking, the safety cut-offs, the requests' DLC and the gain
//! presets.

use std::time::{Duration, Instant};

use drivers::allegro::codec::AllegroMessage;
use drivers::allegro::driver::{AllegroDriver, HandConfig};
use drivers::allegro::emulator::{
    AllegroEmulator, DynamicsConfig, EmulatorConfig, SimpleJointDynamics,
};
use drivers::allegro::gains::GainPreset;
use drivers::allegro::settings::PdSettings;
use drivers::can::{CanBus, CanFrame, CanNetwork};
use drivers::hand::{Hand, HandError, HandFault};
use retarget::robots::{AllegroJoints, HandSide};

/// The tests run real-time threads (a 1 kHz emulator, the PD loop): one at a time, so that they
/// do not compete for this machine's two cores.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

fn emulated_hand(config: EmulatorConfig) -> (CanNetwork, AllegroEmulator) {
    let network = CanNetwork::new("in-process CAN");
    let dynamics = DynamicsConfig::allegro_v4(config.side).unwrap_or_else(|e| panic!("{e}"));
    let emulator = AllegroEmulator::spawn(
        network.node(),
        config,
        Box::new(SimpleJointDynamics::new(dynamics, &AllegroJoints::home())),
    );
    (network, emulator)
}

/// The driver with a tolerant cut-off (20 missing periods): this machine is a small virtual
/// machine whose vCPUs can stall for tens of milliseconds, and the tests below are about other
/// things than the cut-off, which has its own test with the real 3 periods.
fn start(network: &CanNetwork) -> AllegroDriver {
    let config = HandConfig {
        missing_periods: 20.0,
        ..HandConfig::default_for(HandSide::Right)
    };
    AllegroDriver::start(network.node(), config).unwrap_or_else(|e| panic!("{e}"))
}

fn wait_cycles(hand: &AllegroDriver, cycles: u64) {
    let deadline = Instant::now() + Duration::from_secs(5);
    let first = hand.state().map_or(0, |s| s.cycle);
    while hand.state().map_or(0, |s| s.cycle) < first + cycles {
        assert!(
            Instant::now() < deadline,
            "the PD loop is not running: {:?}",
            hand.status()
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn wait_servo_off(emulator: &AllegroEmulator) {
    rig_tests::wait_until_servo_off(emulator, Duration::from_secs(1), "the servo stayed on");
    assert_eq!(emulator.applied_pwm(), [0; 16]);
}

fn max_error(a: &[f64; 16], b: &[f64; 16]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn a_step_of_0_3_rad_on_every_joint_settles_within_300_ms() {
    let _serial = one_at_a_time();
    let (network, emulator) = emulated_hand(EmulatorConfig::default());
    let hand = start(&network);
    let status = hand.status();
    assert_eq!(status.profile, "Allegro V4");
    assert_eq!(status.serial, "SAH040RE");
    let home = AllegroJoints::home();
    hand.set_targets(&home).unwrap_or_else(|e| panic!("{e}"));
    wait_cycles(&hand, 100);
    let mut step = home;
    for q in &mut step.0 {
        *q += 0.3;
    }
    let applied = hand.set_targets(&step).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(applied, step, "the step stays within the joint limits");
    let started = hand.state().map_or(0, |s| s.cycle);
    // Settled: every joint within 0.02 rad, for 10 cycles in a row.
    let mut settled_at = None;
    let mut inside = 0;
    while hand.state().map_or(0, |s| s.cycle) < started + 200 {
        let before = hand.state().map_or(0, |s| s.cycle);
        let error = max_error(&emulator.positions(), &step.0);
        if error < 0.02 {
            inside += 1;
            if inside == 10 && settled_at.is_none() {
                settled_at = Some(before - started - 9);
            }
        } else {
            inside = 0;
            settled_at = None;
        }
        wait_cycles(&hand, 1);
    }
    let cycles = settled_at.unwrap_or_else(|| {
        panic!(
            "not settled: error {:.4} rad",
            max_error(&emulator.positions(), &step.0)
        )
    });
    let settle_ms = cycles as f64 * 3.0;
    println!(
        "step of 0.3 rad: settled within 0.02 rad after {cycles} PD cycles ({settle_ms:.0} ms)"
    );
    assert!(settle_ms < 300.0, "settled after {settle_ms} ms");
}

#[test]
fn tracks_a_1_hz_sine() {
    let _serial = one_at_a_time();
    let (network, emulator) = emulated_hand(EmulatorConfig::default());
    let hand = start(&network);
    let home = AllegroJoints::home();
    hand.set_targets(&home).unwrap_or_else(|e| panic!("{e}"));
    wait_cycles(&hand, 50);
    let t0 = Instant::now();
    let mut squared = 0.0;
    let mut samples = 0usize;
    let mut worst = 0.0f64;
    while t0.elapsed() < Duration::from_secs(3) {
        let t = t0.elapsed().as_secs_f64();
        let mut target = home;
        for q in &mut target.0 {
            *q += 0.2 * (std::f64::consts::TAU * t).sin();
        }
        // Near a limit the applied target is the clamped one: track that.
        let target = hand.set_targets(&target).unwrap_or_else(|e| panic!("{e}"));
        wait_cycles(&hand, 1);
        if t > 1.0 {
            // After the start-up transient; the error of the true angles against the target.
            let truth = emulator.positions();
            for (a, b) in truth.iter().zip(target.0) {
                squared += (a - b) * (a - b);
                worst = worst.max((a - b).abs());
            }
            samples += 16;
        }
    }
    let rms = (squared / samples as f64).sqrt();
    println!(
        "1 Hz sine of ±0.2 rad on every joint: RMS tracking error {rms:.4} rad, worst {worst:.4} rad over {} samples",
        samples / 16
    );
    assert!(rms < 0.08, "RMS error {rms}");
    let stats = hand.status().loop_stats;
    println!("PD loop: {stats}");
}

#[test]
fn losing_the_position_stream_cuts_torque_and_servo_within_3_periods() {
    let _serial = one_at_a_time();
    let (network, emulator) = emulated_hand(EmulatorConfig::default());
    let hand = AllegroDriver::start(network.node(), HandConfig::default_for(HandSide::Right))
        .unwrap_or_else(|e| panic!("{e}"));
    wait_cycles(&hand, 50);
    assert!(emulator.servo_on());
    emulator.pause_position_stream(true);
    rig_tests::wait_until_servo_off(&emulator, Duration::from_secs(2), "the servo stayed on");
    let (last_set, off) = emulator.stream_and_servo_off_times();
    let gap = match (last_set, off) {
        (Some(a), Some(b)) => b.saturating_duration_since(a),
        other => panic!("{other:?}"),
    };
    println!(
        "position stream lost: servo off {:.2} ms after the last position set",
        gap.as_secs_f64() * 1000.0
    );
    // More than three missing 3 ms periods trip the cut-off (measured ~10 ms: the detection
    // step is a quarter period and the emulator reads its bus every millisecond); the upper
    // bound leaves room for a stall of this virtual machine.
    assert!(gap > Duration::from_millis(9), "cut off early: {gap:?}");
    assert!(gap <= Duration::from_millis(25), "{gap:?}");
    match hand.status().fault {
        Some(HandFault::PositionStreamLost { periods, .. }) => assert!(periods > 3.0, "{periods}"),
        other => panic!("{other:?}"),
    }
    assert_eq!(emulator.applied_pwm(), [0; 16]);
    let status = hand.status();
    assert!(!status.running);
    assert!(
        matches!(status.fault, Some(HandFault::PositionStreamLost { .. })),
        "{status:?}"
    );
    let err = hand.set_targets(&AllegroJoints::home());
    assert!(matches!(err, Err(HandError::Fault { .. })), "{err:?}");
    let text = err.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(text.contains("position frames missing"), "{text}");
}

#[test]
fn a_fault_bit_or_an_over_temperature_switches_the_hand_off() {
    let _serial = one_at_a_time();
    let (network, emulator) = emulated_hand(EmulatorConfig::default());
    let hand = start(&network);
    wait_cycles(&hand, 20);
    emulator.set_fault_bits(0x04);
    let deadline = Instant::now() + Duration::from_secs(2);
    while hand.status().running {
        assert!(Instant::now() < deadline, "still running");
        std::thread::sleep(Duration::from_millis(2));
    }
    let fault = hand
        .status()
        .fault
        .map(|f| f.to_string())
        .unwrap_or_default();
    assert!(fault.contains("internal communication fault"), "{fault}");
    wait_servo_off(&emulator);
    drop(hand);
    drop(emulator);

    let (network, emulator) = emulated_hand(EmulatorConfig::default());
    let hand = start(&network);
    wait_cycles(&hand, 20);
    emulator.set_temperature(13, 80);
    let deadline = Instant::now() + Duration::from_secs(3);
    while hand.status().running {
        assert!(Instant::now() < deadline, "still running");
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = hand.status();
    assert_eq!(
        status.fault,
        Some(HandFault::OverTemperature {
            finger: 3,
            joint: 1,
            celsius: 80,
            limit: 65
        })
    );
    wait_servo_off(&emulator);
}

#[test]
fn targets_outside_the_limits_are_clamped_and_counted() {
    let _serial = one_at_a_time();
    let (network, _emulator) = emulated_hand(EmulatorConfig::default());
    let hand = start(&network);
    let mut wild = AllegroJoints::home();
    wild.0[0] = 2.0;
    wild.0[12] = -1.0;
    let applied = hand.set_targets(&wild).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(applied.0[0], 0.47);
    assert_eq!(applied.0[12], 0.263);
    assert_eq!(hand.status().clamped_targets, 2);
    let mut nan = AllegroJoints::home();
    nan.0[5] = f64::NAN;
    assert!(hand.set_targets(&nan).is_err());
}

#[test]
fn start_up_refuses_unknown_hardware_the_wrong_side_and_silence() {
    let _serial = one_at_a_time();
    let (network, _emulator) = emulated_hand(EmulatorConfig {
        hardware_version: 0x0302,
        ..EmulatorConfig::default()
    });
    let err = AllegroDriver::start(network.node(), HandConfig::default_for(HandSide::Right))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("hardware version 0x0302"), "{err}");

    let (network, _emulator) = emulated_hand(EmulatorConfig {
        side: HandSide::Left,
        ..EmulatorConfig::default()
    });
    let err = AllegroDriver::start(network.node(), HandConfig::default_for(HandSide::Right))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("is a left hand, the configuration says right"),
        "{err}"
    );

    let empty = CanNetwork::new("empty bus");
    let err = AllegroDriver::start(empty.node(), HandConfig::default_for(HandSide::Right))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("no HAND_INFO reply within 500 ms"), "{err}");
    assert!(err.contains("empty bus"), "{err}");
}

#[test]
fn the_driver_sends_its_requests_with_dlc_0_and_the_emulator_answers_any_dlc() {
    let _serial = one_at_a_time();
    let (network, emulator) = emulated_hand(EmulatorConfig::default());
    let hand = start(&network);
    // HAND_INFO and SERIAL at start, then HAND_INFO every 100 ms.
    let deadline = Instant::now() + Duration::from_secs(3);
    while emulator.requests_by_dlc()[0] < 4 {
        assert!(
            Instant::now() < deadline,
            "requests: {:?}",
            emulator.requests_by_dlc()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let by_dlc = emulator.requests_by_dlc();
    println!("remote requests from the driver by DLC: {by_dlc:?}");
    assert_eq!(by_dlc[1..], [0; 8], "requests with a DLC other than 0");
    drop(hand);
    drop(emulator);

    // A request with the reply's length (as this driver sent them before) is answered too.
    let (network, emulator) = emulated_hand(EmulatorConfig::default());
    let mut host = network.node();
    let request = CanFrame::remote(0x200, 7).unwrap_or_else(|| panic!("valid"));
    host.send(&request).unwrap_or_else(|e| panic!("{e}"));
    let deadline = Instant::now() + Duration::from_secs(2);
    let reply = loop {
        assert!(Instant::now() < deadline, "no HAND_INFO reply");
        let frame = host
            .recv(Duration::from_millis(50))
            .unwrap_or_else(|e| panic!("{e}"));
        if let Some(frame) = frame
            && !frame.is_remote()
            && frame.id() == 0x200
        {
            break frame;
        }
    };
    assert!(matches!(
        AllegroMessage::decode(&reply),
        Ok((0, AllegroMessage::HandInfo(_)))
    ));
    assert_eq!(emulator.requests_by_dlc()[7], 1);
}

#[test]
fn gains_from_a_preset_drive_the_hand_and_bad_ones_are_refused_at_start() {
    let _serial = one_at_a_time();
    let (network, emulator) = emulated_hand(EmulatorConfig::default());
    let settings = PdSettings {
        gains: Some("ros2-v4".into()),
        max_error: Some(0.5),
        ..PdSettings::default()
    };
    let config = settings
        .apply(HandConfig {
            missing_periods: 20.0,
            ..HandConfig::default_for(HandSide::Right)
        })
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(config.kp, GainPreset::Ros2V4.gains().kp);
    let hand = AllegroDriver::start(network.node(), config).unwrap_or_else(|e| panic!("{e}"));
    let mut target = AllegroJoints::home();
    for q in &mut target.0 {
        *q += 0.2;
    }
    let target = hand.set_targets(&target).unwrap_or_else(|e| panic!("{e}"));
    wait_cycles(&hand, 250);
    let error = max_error(&emulator.positions(), &target.0);
    println!("ros2-v4 gains: 0.2 rad step, error after 250 cycles {error:.4} rad");
    assert!(error < 0.03, "error {error}");
    drop(hand);

    let mut kp = GainPreset::Ros2V4.gains().kp;
    kp[7] = f64::NAN;
    let err = AllegroDriver::start(
        network.node(),
        HandConfig {
            kp,
            ..HandConfig::default_for(HandSide::Right)
        },
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(
        err.contains("invalid configuration: kp[7] (middle joint 3) = NaN"),
        "{err}"
    );
}

#[test]
fn the_rig_files_hand_pd_settings_are_checked_before_anything_connects() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let file = dir.path().join("rig.toml");
    let robot = |hand_extra: &str| {
        std::fs::write(
            &file,
            format!("[arm]\nhost = \"127.0.0.1\"\n\n[hand]\ncan = \"emulated\"\n{hand_extra}"),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        rigfile::RigFile::read(&file)
            .and_then(|f| f.robot(false))
            .map(|_| String::new())
            .unwrap_or_else(|e| format!("{e:#}"))
    };
    assert_eq!(robot("gains = \"ros1-v4\"\nmax_error = 0.15\n"), "");
    let what = file.display();
    assert_eq!(
        robot("gains = \"ros1\"\n"),
        format!(
            "{what}: [hand] gains = \"ros1\": not a preset (the presets: ros2-v4-defaults, ros2-v4, ros1-v4, ros1-v4-fallback)"
        )
    );
    let mut kd = vec!["0.01"; 16];
    kd[13] = "-0.5";
    assert_eq!(
        robot(&format!("kd = [{}]\n", kd.join(", "))),
        format!(
            "{what}: [hand] kd[13] (thumb joint 1) = -0.5: must be a finite number, at least 0"
        )
    );
    assert!(
        robot("kp = [0.5, 0.5]\n").ends_with(
            "kp: 2 entries, expected 16 (one per joint, CAN order: index, middle, ring, thumb)"
        ),
        "{}",
        robot("kp = [0.5, 0.5]\n")
    );
    assert!(robot("max_error = nan\n").contains("[hand] max_error = NaN: must be a finite angle"));
}
