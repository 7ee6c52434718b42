//! The trigger box driver against the emulator on a pseudo-terminal: the protocol, pulses,
//! a garbled line, a lost line and an unplugged box.

use std::time::Duration;

use drivers::trigger::driver::{PulseEvent, TriggerBox, TriggerError};
use drivers::trigger::emulator::{FIRMWARE, TriggerEmulator};

fn connect() -> (TriggerEmulator, TriggerBox) {
    let emulator = TriggerEmulator::start(16).unwrap_or_else(|e| panic!("emulator: {e}"));
    let path = emulator.path().to_string_lossy().into_owned();
    let (trigger, info) = TriggerBox::open(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((info.firmware.as_str(), info.outputs), (FIRMWARE, 16));
    (emulator, trigger)
}

fn next_pulse(events: &std::sync::mpsc::Receiver<PulseEvent>) -> drivers::trigger::driver::Pulse {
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
