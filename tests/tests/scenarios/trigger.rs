//! The trigger box driver against the emulator on a pseudo-terminal: the protocol, pulses,
//! a garbled line, a lost line and an unplugged box; and a capture whose trigger fails (a missing
//! port, a device that answers garbage, a box unplugged or gone silent mid-capture), which must
//! end with an error naming the port within 2 s, not hang.

use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use drivers::trigger::driver::{PulseEvent, TriggerBox, TriggerError};
use drivers::trigger::emulator::{FIRMWARE, TriggerEmulator};

fn connect() -> (TriggerEmulator, TriggerBox) {
    let emulator = TriggerEmulator::start(16).unwrap_or_else(|e| panic!("emulator: {e}"));
    let path = emulator.path().to_string_lossy().into_owned();
    let (trigger, info) = TriggerBox::open(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((info.firmware.as_str(), info.outputs), (FIRMWARE, 16));
    (emulator, trigger)
}

fn next_pulse(events: &Receiver<PulseEvent>) -> drivers::trigger::driver::Pulse {
    match events.recv_timeout(Duration::from_secs(5)) {
        Ok(PulseEvent::Pulse(p)) => p,
        other => panic!("expected a pulse, got {other:?}"),
    }
}

#[test]
fn pulses_are_numbered_and_spaced_by_the_rate() {
    let (_emulator, mut trigger) = connect();
    let events = trigger
        .take_pulses()
        .unwrap_or_else(|| panic!("no pulse stream"));
    trigger.start(100.0).unwrap_or_else(|e| panic!("{e}"));
    let pulses: Vec<_> = (0..20).map(|_| next_pulse(&events)).collect();
    for (k, p) in pulses.iter().enumerate() {
        assert_eq!(p.id, k as u64);
    }
    for w in pulses.windows(2) {
        assert_eq!(w[1].box_time_us - w[0].box_time_us, 10_000, "{w:?}");
    }
    assert!(trigger.count().unwrap_or_else(|e| panic!("{e}")) >= 20);
    match trigger.start(30.0) {
        Err(TriggerError::Refused { reason, .. }) => {
            assert!(reason.contains("already running"), "{reason}")
        }
        other => panic!("a second START should be refused: {other:?}"),
    }
    let fired = trigger.stop().unwrap_or_else(|e| panic!("{e}"));
    assert!(fired >= 20, "{fired}");
    assert_eq!(
        trigger
            .stats()
            .garbled
            .load(std::sync::atomic::Ordering::Relaxed),
        0
    );
    // A rate out of range is refused before it reaches the box.
    assert!(matches!(
        trigger.start(1000.0),
        Err(TriggerError::Refused { .. })
    ));
}

#[test]
fn a_garbled_line_is_counted_and_a_lost_one_is_a_gap() {
    let (emulator, mut trigger) = connect();
    let events = trigger
        .take_pulses()
        .unwrap_or_else(|| panic!("no pulse stream"));
    trigger.start(200.0).unwrap_or_else(|e| panic!("{e}"));
    let first = next_pulse(&events);
    emulator.garble_next_pulse();
    // Wait until the garbled line has gone by: the pulse after it arrives with a gap.
    let mut last = first;
    while trigger
        .stats()
        .garbled
        .load(std::sync::atomic::Ordering::Relaxed)
        == 0
    {
        last = next_pulse(&events);
    }
    let after = next_pulse(&events);
    assert!(after.id > last.id, "{last:?} then {after:?}");
    emulator.lose_next_pulse();
    let before_gaps = trigger
        .stats()
        .gaps
        .load(std::sync::atomic::Ordering::Relaxed);
    let mut previous = after;
    loop {
        let p = next_pulse(&events);
        if p.id > previous.id + 1 {
            break;
        }
        previous = p;
    }
    let gaps = trigger
        .stats()
        .gaps
        .load(std::sync::atomic::Ordering::Relaxed);
    assert!(gaps > before_gaps, "gaps {before_gaps} → {gaps}");
    assert_eq!(
        trigger
            .stats()
            .garbled
            .load(std::sync::atomic::Ordering::Relaxed),
        1
    );
    trigger.stop().unwrap_or_else(|e| panic!("{e}"));
}

#[test]
fn an_unplugged_box_ends_the_stream_naming_its_port() {
    let (mut emulator, mut trigger) = connect();
    let port = trigger.port().to_owned();
    let events = trigger
        .take_pulses()
        .unwrap_or_else(|| panic!("no pulse stream"));
    trigger.start(50.0).unwrap_or_else(|e| panic!("{e}"));
    next_pulse(&events);
    emulator.unplug();
    let error = loop {
        match events.recv_timeout(Duration::from_secs(5)) {
            Ok(PulseEvent::Pulse(_)) => continue,
            Ok(PulseEvent::Disconnected(e)) => break e,
            Err(e) => panic!("the stream should end with a disconnection: {e}"),
        }
    };
    assert!(
        error.to_string().contains(&port) && error.to_string().contains("disconnected"),
        "{error}"
    );
    let next = trigger.count();
    assert!(
        next.as_ref().is_err_and(|e| e.to_string().contains(&port)),
        "{next:?}"
    );
}

#[test]
fn a_missing_port_is_named() {
    let error = TriggerBox::open("/dev/rig-no-such-trigger")
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        error.contains("/dev/rig-no-such-trigger") && error.contains("cannot open"),
        "{error}"
    );
}

#[test]
fn a_port_that_answers_garbage_is_refused_within_the_greeting() {
    let emulator = TriggerEmulator::start(16).unwrap_or_else(|e| panic!("emulator: {e}"));
    emulator.speak_garbage();
    let path = emulator.path().to_string_lossy().into_owned();
    let started = Instant::now();
    let error = TriggerBox::open(&path)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    let took = started.elapsed();
    assert!(
        error.contains(&path) && error.contains("garbled") && error.contains("HELLO"),
        "{error}"
    );
    assert!(took < Duration::from_secs(2), "refused after {took:?}");
}

/// A small simulated capture on the trigger box at `port` (no glove), run on its own thread: the
/// capture's result arrives on the channel, and `first_set` hears of its first frame-set.
fn capture_on(port: &str) -> (Receiver<Result<u64, String>>, Receiver<()>) {
    let config = simrig::pipeline::SimCaptureConfig {
        cameras: 2,
        width: 64,
        height: 48,
        fps: 30.0,
        seconds: 30.0,
        ..simrig::pipeline::SimCaptureConfig::default()
    };
    let (mut pipeline, _) =
        simrig::pipeline::sim_pipeline(&config).unwrap_or_else(|e| panic!("{e:#}"));
    pipeline.clock = capture::pipeline::Clock::Trigger {
        port: port.to_owned(),
        fps: config.fps,
        pulses: Some(900),
    };
    pipeline.glove = capture::pipeline::GloveInput::None;
    let (result_tx, result) = std::sync::mpsc::channel();
    let (set_tx, first_set) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let outcome = capture::pipeline::run(pipeline, None, &mut |_| {
            let _ = set_tx.send(());
            capture::pipeline::Control::Continue
        });
        let _ = result_tx.send(outcome.map(|r| r.sets).map_err(|e| format!("{e:#}")));
    });
    (result, first_set)
}

/// The capture's error, which must come within `limit` (a hang fails here, not forever).
fn capture_error(result: &Receiver<Result<u64, String>>, limit: Duration) -> String {
    match result.recv_timeout(limit) {
        Ok(Err(e)) => e,
        Ok(Ok(sets)) => panic!("the capture should fail, it ended with {sets} frame-sets"),
        Err(RecvTimeoutError::Timeout) => panic!("no result within {limit:?}: the capture hangs"),
        Err(RecvTimeoutError::Disconnected) => panic!("the capture thread panicked"),
    }
}

#[test]
fn a_capture_on_a_missing_trigger_port_fails_naming_it_within_2_s() {
    let started = Instant::now();
    let (result, _) = capture_on("/nonexistent/tty");
    let error = capture_error(&result, Duration::from_secs(2));
    assert!(
        error.contains("/nonexistent/tty") && error.contains("cannot open"),
        "{error}"
    );
    println!(
        "missing trigger port: capture failed after {:?}: {error}",
        started.elapsed()
    );
}

#[test]
fn a_capture_on_a_port_that_answers_garbage_fails_naming_it_within_2_s() {
    let emulator = TriggerEmulator::start(16).unwrap_or_else(|e| panic!("emulator: {e}"));
    emulator.speak_garbage();
    let path = emulator.path().to_string_lossy().into_owned();
    let started = Instant::now();
    let (result, _) = capture_on(&path);
    let error = capture_error(&result, Duration::from_secs(2));
    assert!(
        error.contains(&path) && error.contains("garbled"),
        "{error}"
    );
    println!(
        "garbage on the trigger port: capture failed after {:?}: {error}",
        started.elapsed()
    );
}

#[test]
fn a_trigger_unplugged_mid_capture_ends_it_naming_the_port() {
    let mut emulator = TriggerEmulator::start(16).unwrap_or_else(|e| panic!("emulator: {e}"));
    let path = emulator.path().to_string_lossy().into_owned();
    let (result, first_set) = capture_on(&path);
    first_set
        .recv_timeout(Duration::from_secs(20))
        .unwrap_or_else(|e| panic!("no frame-set from the trigger box: {e}"));
    let unplugged = Instant::now();
    emulator.unplug();
    let error = capture_error(&result, Duration::from_secs(2));
    assert!(
        error.contains(&path) && error.contains("disconnected"),
        "{error}"
    );
    println!(
        "trigger unplugged: capture failed {:?} later: {error}",
        unplugged.elapsed()
    );
}

#[test]
fn a_trigger_gone_silent_mid_capture_ends_it_naming_the_port() {
    let emulator = TriggerEmulator::start(16).unwrap_or_else(|e| panic!("emulator: {e}"));
    let path = emulator.path().to_string_lossy().into_owned();
    let (result, first_set) = capture_on(&path);
    first_set
        .recv_timeout(Duration::from_secs(20))
        .unwrap_or_else(|e| panic!("no frame-set from the trigger box: {e}"));
    // From now on no pulse line reaches the host intact.
    let silenced = Instant::now();
    emulator.speak_garbage();
    let error = capture_error(&result, Duration::from_secs(4));
    assert!(
        error.contains(&path) && error.contains("no pulse for 2 s"),
        "{error}"
    );
    println!(
        "trigger silent: capture failed {:?} later: {error}",
        silenced.elapsed()
    );
}
