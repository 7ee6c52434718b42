//! Motion only on fresh, finite, expected arm state: replay and teleop on the devices of a rig
//! file whose arm is the xArm6 emulator behind a misbehaving-controller proxy
//! (`rig_tests::proxy`). The report stream closed, stalled, garbled or carrying NaN joints stops
//! the arm within 100 ms of the last fresh report (asserted ≤ 150 ms: the watchdog looks every
//! 10 ms and a loaded two-core machine adds a few more) and ends the run naming the stream; a
//! stop by another client ends it and nothing re-arms the arm; a dead command port ends it
//! naming the port; `--dry-run` sends nothing that changes the controller; a bad `tcp_offset`
//! is refused before anything connects.

use std::time::{Duration, Instant};

use drivers::arm::{Arm, ArmStateCommand};
use drivers::hand::Hand;
use drivers::xarm::codec::Register;
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use drivers::xarm::emulator::state;
use rig_tests::EmulatedRobot;
use rig_tests::proxy::{ArmProxy, CommandFault, Logged, ReportFault};
use teleop::devices::Robot;
use teleop::replay::{self, ReplayConfig};
use teleop::session::{Controls, EStop, TeleopConfig};

/// Real-time loops on a two-core machine: one test at a time.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// The limit the tests hold the stop to: the safety layer's 100 ms plus its 10 ms look and room
/// for a scheduling hiccup.
const STOP_WITHIN: Duration = Duration::from_millis(150);

/// The robot of a rig file: the arm behind the proxy, the hand emulated, the glove streaming.
struct Bench {
    robot: Robot,
    proxy: ArmProxy,
    emulated: EmulatedRobot,
    _dir: tempfile::TempDir,
}

fn rig_file(emulated: &EmulatedRobot, proxy: &ArmProxy, arm_extra: &str) -> String {
    let sections = emulated.sections("emulated");
    let rest = sections
        .find("[hand]")
        .map(|i| &sections[i..])
        .unwrap_or_else(|| panic!("no [hand] in {sections}"));
    format!(
        "[arm]\nhost = \"127.0.0.1\"\ncommand_port = {}\nreal_time_port = {}\n{arm_extra}\n{rest}",
        proxy.command_address().port(),
        proxy.real_time_address().port()
    )
}

fn bench(glove: bool) -> Bench {
    let emulated = EmulatedRobot::start();
    let proxy = emulated
        .runtime
        .block_on(ArmProxy::start(emulated.arm.addresses()))
        .unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, rig_file(&emulated, &proxy, "")).unwrap_or_else(|e| panic!("{e}"));
    let robot = rigfile::open_robot(&path, glove).unwrap_or_else(|e| panic!("{e:#}"));
    Bench {
        robot,
        proxy,
        emulated,
        _dir: dir,
    }
}

/// Another SDK client on the emulator's own command port (the pendant, a second program).
fn other_client(bench: &Bench) -> XArmDriver {
    bench
        .emulated
        .runtime
        .block_on(XArmDriver::connect(DriverConfig::for_emulator(
            &bench.emulated.arm.addresses(),
        )))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn plan(bench: &Bench, seconds: f64) -> replay::Plan {
    let trajectory = replay::demo_trajectory(seconds).unwrap_or_else(|e| panic!("{e:#}"));
    let seed = bench
        .robot
        .runtime
        .block_on(bench.robot.arm.joints())
        .unwrap_or_else(|e| panic!("{e}"));
    replay::preflight(&trajectory, &seed, &ReplayConfig::default())
        .unwrap_or_else(|e| panic!("{e:#}"))
}

/// Runs `plan` and calls `fault` once the streaming has sent 100 servo targets (0.4 s); returns
/// the replay's error and when the fault was set.
fn replay_with_fault(
    bench: &Bench,
    plan: &replay::Plan,
    wait_for: Register,
    fault: impl FnOnce(&Bench) -> Instant + Send,
) -> (String, Instant, Instant) {
    let estop = EStop::default();
    let (result, fault_at) = std::thread::scope(|scope| {
        let running = scope.spawn(|| {
            replay::execute(
                bench.robot.runtime.handle(),
                plan,
                &ReplayConfig::default(),
                &bench.robot.arm,
                &bench.robot.hand,
                None,
                &estop,
            )
            // The app's words: the error and its causes, as anyhow's `{:#}` prints them.
            .map_err(anyhow::Error::from)
        });
        let count = if wait_for == Register::MOVE_SERVOJ {
            100
        } else {
            1
        };
        assert!(
            bench
                .proxy
                .wait_for_requests(wait_for, count, Duration::from_secs(20)),
            "the replay never sent {count} {wait_for:?}"
        );
        let fault_at = fault(bench);
        let result = running
            .join()
            .unwrap_or_else(|_| panic!("the replay panicked"));
        (result, fault_at)
    });
    let ended = Instant::now();
    let err = match result {
        Ok(report) => panic!("the replay ran to its end despite the fault: {report:?}"),
        Err(e) => format!("{e:#}"),
    };
    (err, fault_at, ended)
}

fn after(log: &[Logged], t: Instant) -> impl Iterator<Item = &Logged> {
    log.iter().filter(move |l| l.at >= t)
}

/// Nothing that arms the controller again was sent from `t` on.
fn assert_no_rearm(proxy: &ArmProxy, t: Instant) {
    let log = proxy.requests();
    for l in after(&log, t) {
        let rearm = (l.register == Register::SET_STATE && l.params.first() == Some(&0))
            || [
                Register::SET_MODE,
                Register::MOTION_EN,
                Register::SET_TCP_OFFSET,
                Register::CLEAN_ERR,
                Register::MOVE_JOINT,
                Register::MOVE_SERVOJ,
                Register::MOVE_SERVO_CART,
            ]
            .contains(&l.register);
        assert!(!rearm, "{:?} sent after the stop: {l:?}", l.register);
    }
}

/// The stop's figures: from the last intact report to the last servo target and to the stop
/// command (set state 4); both within [`STOP_WITHIN`].
fn assert_stopped_in_time(bench: &Bench, servo: Register, what: &str) -> (f64, f64) {
    let last_good = bench
        .proxy
        .last_good_report()
        .unwrap_or_else(|| panic!("no report went through"));
    let log = bench.proxy.requests();
    let last_servo = log
        .iter()
        .filter(|l| l.register == servo)
        .map(|l| l.at)
        .max()
        .unwrap_or_else(|| panic!("no servo target"));
    let stop = after(&log, last_good)
        .find(|l| l.register == Register::SET_STATE && l.params.first() == Some(&4))
        .map(|l| l.at)
        .unwrap_or_else(|| panic!("{what}: the arm was never stopped: {log:?}"));
    let ms = |t: Instant| t.saturating_duration_since(last_good).as_secs_f64() * 1000.0;
    println!(
        "{what}: last fresh report -> last servo target {:.1} ms, -> stop command {:.1} ms",
        ms(last_servo),
        ms(stop)
    );
    assert!(
        last_servo.saturating_duration_since(last_good) <= STOP_WITHIN,
        "{what}: servo targets went on {:.1} ms after the last fresh report",
        ms(last_servo)
    );
    assert!(
        stop.saturating_duration_since(last_good) <= STOP_WITHIN,
        "{what}: stopped {:.1} ms after the last fresh report",
        ms(stop)
    );
    assert_no_rearm(&bench.proxy, stop);
    (ms(last_servo), ms(stop))
}

/// The hand was left holding (its PD loop still running, not switched off); with `exactly`, on
/// the very targets it had (teleop's hand driver may still be easing onto its last target).
fn assert_hand_holding(bench: &Bench, exactly: bool) {
    let before = bench
        .robot
        .hand
        .state()
        .unwrap_or_else(|| panic!("the hand has no state"));
    std::thread::sleep(Duration::from_millis(100));
    let now = bench
        .robot
        .hand
        .state()
        .unwrap_or_else(|| panic!("the hand has no state"));
    assert!(now.cycle > before.cycle, "the hand's PD loop stopped");
    if exactly {
        assert_eq!(now.targets, before.targets, "the hand moved on");
    }
}

fn replay_report_fault(fault: ReportFault, named: &[&str]) {
    let _serial = one_at_a_time();
    let bench = bench(false);
    let plan = plan(&bench, 4.0);
    let (err, _, _) = replay_with_fault(&bench, &plan, Register::MOVE_SERVOJ, |b| {
        b.proxy.set_report_fault(fault)
    });
    println!("{fault:?}: {err}");
    assert!(
        err.contains("replay stopped at frame") && err.contains("real-time reports stopped"),
        "{err}"
    );
    for n in named {
        assert!(err.contains(n), "{fault:?}: {n:?} not in: {err}");
    }
    assert!(!err.contains("from its command"), "blames a joint: {err}");
    assert_stopped_in_time(&bench, Register::MOVE_SERVOJ, &format!("replay, {fault:?}"));
    assert_hand_holding(&bench, true);
}

#[test]
fn a_closed_report_stream_stops_the_replay_within_100_ms() {
    replay_report_fault(ReportFault::Close, &["closed"]);
}

#[test]
fn a_stalled_report_stream_stops_the_replay_within_100_ms() {
    replay_report_fault(ReportFault::Stall, &[]);
}

#[test]
fn a_garbled_report_stream_stops_the_replay_within_100_ms() {
    replay_report_fault(ReportFault::Garble, &["garbled"]);
}

#[test]
fn nan_joints_in_the_reports_stop_the_replay_within_100_ms() {
    replay_report_fault(ReportFault::NanJoints, &["rejected", "joint 2 = NaN"]);
}

#[test]
fn a_stop_by_another_client_during_the_approach_aborts_the_replay_for_good() {
    let _serial = one_at_a_time();
    let bench = bench(false);
    let mut plan = plan(&bench, 2.0);
    let start = bench.emulated.arm.with_controller(|c| c.joints());
    // The first pose half a radian of J1 away: a 1.7 s approach at 0.3 rad/s.
    plan.arm[0].0[0] = start.0[0] + 0.5;
    let other = other_client(&bench);
    let (err, stopped_at, _) = replay_with_fault(&bench, &plan, Register::MOVE_JOINT, |b| {
        let deadline = Instant::now() + Duration::from_secs(10);
        while b.emulated.arm.with_controller(|c| c.joints()).0[0] < start.0[0] + 0.05 {
            assert!(Instant::now() < deadline, "the approach never started");
            std::thread::sleep(Duration::from_millis(1));
        }
        b.emulated
            .runtime
            .block_on(other.set_state(ArmStateCommand::Stop))
            .unwrap_or_else(|e| panic!("{e}"));
        Instant::now()
    });
    println!("external stop during the approach: {err}");
    assert!(
        err.contains("aborted during the approach") && err.contains("state 4"),
        "{err}"
    );
    assert_no_rearm(&bench.proxy, stopped_at);
    // And it stays stopped: nothing set a state again.
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(
        bench.emulated.arm.with_controller(|c| c.state()),
        state::STOPPED
    );
    // A later arming call is refused too (latched).
    let again = bench
        .robot
        .runtime
        .block_on(bench.robot.arm.set_state(ArmStateCommand::Run));
    let text = again.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(text.contains("does not re-arm"), "{text}");
    assert_no_rearm(&bench.proxy, stopped_at);
}

#[test]
fn a_stop_by_another_client_while_streaming_ends_the_replay_for_good() {
    let _serial = one_at_a_time();
    let bench = bench(false);
    let plan = plan(&bench, 4.0);
    let other = other_client(&bench);
    let (err, stopped_at, _) = replay_with_fault(&bench, &plan, Register::MOVE_SERVOJ, |b| {
        b.emulated
            .runtime
            .block_on(other.set_state(ArmStateCommand::Stop))
            .unwrap_or_else(|e| panic!("{e}"));
        Instant::now()
    });
    println!("external stop while streaming: {err}");
    assert!(
        err.contains("replay stopped at frame") && err.contains("without the rig asking"),
        "{err}"
    );
    let log = bench.proxy.requests();
    let servo_after = after(&log, stopped_at)
        .filter(|l| l.register == Register::MOVE_SERVOJ)
        .count();
    // The one in flight when the other client stopped it, refused by the controller.
    assert!(
        servo_after <= 1,
        "{servo_after} servo targets after the stop"
    );
    for l in after(&log, stopped_at) {
        assert!(
            !(l.register == Register::SET_STATE && l.params.first() == Some(&0))
                && l.register != Register::SET_MODE
                && l.register != Register::MOTION_EN,
            "re-armed: {l:?}"
        );
    }
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(
        bench.emulated.arm.with_controller(|c| c.state()),
        state::STOPPED
    );
}

#[test]
fn a_closed_command_port_ends_the_replay_naming_it() {
    let _serial = one_at_a_time();
    let bench = bench(false);
    let plan = plan(&bench, 4.0);
    let (err, fault_at, ended) = replay_with_fault(&bench, &plan, Register::MOVE_SERVOJ, |b| {
        b.proxy.set_command_fault(CommandFault::Close)
    });
    println!("command port closed: {err}");
    assert!(
        err.contains("replay stopped at frame") && err.contains("connection lost"),
        "{err}"
    );
    let took = ended - fault_at;
    assert!(
        took < Duration::from_secs(1),
        "ended {took:?} after the fault"
    );
}

#[test]
fn a_stalled_command_port_ends_the_replay_naming_it() {
    let _serial = one_at_a_time();
    let bench = bench(false);
    let plan = plan(&bench, 4.0);
    let (err, fault_at, ended) = replay_with_fault(&bench, &plan, Register::MOVE_SERVOJ, |b| {
        b.proxy.set_command_fault(CommandFault::Stall)
    });
    println!("command port stalled: {err}");
    assert!(
        err.contains("replay stopped at frame") && err.contains("no reply to"),
        "{err}"
    );
    // The servo target's command timeout (2 s); meanwhile the servo watchdog's pause waits its
    // own 2 s, and the stop after it 2 s more: the port is dead, each is tried once.
    let took = ended - fault_at;
    assert!(
        took < Duration::from_secs(8),
        "ended {took:?} after the fault"
    );
    let delivered = after(&bench.proxy.requests(), fault_at)
        .filter(|l| l.delivered)
        .count();
    assert_eq!(delivered, 0);
}

/// Teleop on the bench until `fault` (set once 100 servo targets went out) ends it.
fn teleop_with_fault(bench: &Bench, fault: impl FnOnce(&Bench) -> Instant + Send) -> String {
    let glove = bench
        .robot
        .wait_for_glove(Duration::from_secs(5))
        .unwrap_or_else(|e| panic!("{e:#}"));
    let config = TeleopConfig {
        side: bench.robot.side,
        ..TeleopConfig::default()
    };
    let controls = Controls::default();
    let result = std::thread::scope(|scope| {
        let running = scope.spawn(|| {
            let devices = teleop::TeleopDevices {
                runtime: bench.robot.runtime.handle(),
                arm: &bench.robot.arm,
                hand: &bench.robot.hand,
                glove,
            };
            teleop::run(devices, &config, Duration::from_secs(20), &controls, None)
                .map_err(anyhow::Error::from)
        });
        assert!(
            bench
                .proxy
                .wait_for_requests(Register::MOVE_SERVO_CART, 100, Duration::from_secs(20)),
            "teleop never streamed"
        );
        fault(bench);
        running.join().unwrap_or_else(|_| panic!("teleop panicked"))
    });
    match result {
        Ok(report) => panic!("teleop ran to its end despite the fault: {report:?}"),
        Err(e) => format!("{e:#}"),
    }
}

fn teleop_report_fault(fault: ReportFault, named: &[&str]) {
    let _serial = one_at_a_time();
    let bench = bench(true);
    let err = teleop_with_fault(&bench, |b| b.proxy.set_report_fault(fault));
    println!("teleop, {fault:?}: {err}");
    assert!(
        err.contains("teleop stopped") && err.contains("real-time reports stopped"),
        "{err}"
    );
    for n in named {
        assert!(err.contains(n), "{fault:?}: {n:?} not in: {err}");
    }
    assert_stopped_in_time(
        &bench,
        Register::MOVE_SERVO_CART,
        &format!("teleop, {fault:?}"),
    );
    assert_hand_holding(&bench, false);
}

#[test]
fn a_stalled_report_stream_stops_teleop_within_100_ms() {
    teleop_report_fault(ReportFault::Stall, &[]);
}

#[test]
fn nan_joints_in_the_reports_stop_teleop_within_100_ms() {
    teleop_report_fault(ReportFault::NanJoints, &["joint 2 = NaN"]);
}

#[test]
fn a_closed_report_stream_stops_teleop_within_100_ms() {
    teleop_report_fault(ReportFault::Close, &["closed"]);
}

#[test]
fn a_stop_by_another_client_ends_teleop_for_good() {
    let _serial = one_at_a_time();
    let bench = bench(true);
    let other = other_client(&bench);
    let mut stopped_at = None;
    let err = teleop_with_fault(&bench, |b| {
        b.emulated
            .runtime
            .block_on(other.set_state(ArmStateCommand::Stop))
            .unwrap_or_else(|e| panic!("{e}"));
        let t = Instant::now();
        stopped_at = Some(t);
        t
    });
    println!("teleop, external stop: {err}");
    assert!(
        err.contains("teleop stopped") && err.contains("without the rig asking"),
        "{err}"
    );
    let stopped_at = stopped_at.unwrap_or_else(|| panic!("no stop"));
    for l in after(&bench.proxy.requests(), stopped_at) {
        assert!(
            !(l.register == Register::SET_STATE && l.params.first() == Some(&0))
                && l.register != Register::SET_MODE
                && l.register != Register::MOTION_EN,
            "re-armed: {l:?}"
        );
    }
    assert_eq!(
        bench.emulated.arm.with_controller(|c| c.state()),
        state::STOPPED
    );
}

#[test]
fn a_closed_command_port_ends_teleop_naming_it() {
    let _serial = one_at_a_time();
    let bench = bench(true);
    let err = teleop_with_fault(&bench, |b| b.proxy.set_command_fault(CommandFault::Close));
    println!("teleop, command port closed: {err}");
    assert!(
        err.contains("teleop stopped") && err.contains("connection lost"),
        "{err}"
    );
}

/// `rig replay --dry-run --config`: the arm is read, nothing that changes it is sent.
#[test]
fn the_dry_run_reads_the_arm_and_sends_nothing_that_changes_it() {
    let _serial = one_at_a_time();
    let emulated = EmulatedRobot::start();
    let proxy = emulated
        .runtime
        .block_on(ArmProxy::start(emulated.arm.addresses()))
        .unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("rig.toml");
    std::fs::write(
        &path,
        rig_file(
            &emulated,
            &proxy,
            "tcp_offset = [0.0, 0.0, 0.05, 0.0, -1.5708, 3.1416]",
        ),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    // The command: `rig replay TRAJECTORY --config RIG --dry-run`.
    let mut out = Vec::new();
    rig::commands::replay::replay(
        &rig::cli::ReplayArgs {
            trajectory: rig_tests::asset("trajectories/demo_grasp_r.json"),
            sim: false,
            config: Some(path.clone()),
            dry_run: true,
            speed: 1.0,
            record: None,
            name: None,
        },
        &mut out,
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    let text = String::from_utf8_lossy(&out);
    println!("{text}");
    assert!(
        text.contains("read-only") && text.contains("pre-flight passed"),
        "{text}"
    );
    let reading = rigfile::read_arm(&path).unwrap_or_else(|e| panic!("{e:#}"));
    let truth = emulated.arm.with_controller(|c| c.joints());
    for (read, true_value) in reading.joints.0.iter().zip(truth.0) {
        // f32 on the wire.
        assert!((read - true_value).abs() < 1e-6, "{reading:?} vs {truth:?}");
    }
    let sent: Vec<Register> = proxy.requests().iter().map(|l| l.register).collect();
    assert!(!sent.is_empty());
    for register in &sent {
        assert!(
            [Register::GET_VERSION, Register::GET_JOINT_POS].contains(register),
            "the dry run sent {register:?}: {sent:?}"
        );
    }
    // The controller is as it was at power-on: stopped, motors off.
    assert_eq!(emulated.arm.with_controller(|c| c.state()), state::STOPPED);
}

/// A `tcp_offset` that is not finite or leaves the envelope is refused, naming the file and the
/// key, before anything connects (and on the dry run too).
#[test]
fn a_bad_tcp_offset_is_refused_before_anything_connects() {
    let _serial = one_at_a_time();
    let emulated = EmulatedRobot::start();
    let proxy = emulated
        .runtime
        .block_on(ArmProxy::start(emulated.arm.addresses()))
        .unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("rig.toml");
    for (offset, named) in [
        ("[nan, 0.0, 0.05, 0.0, 0.0, 0.0]", "x = NaN"),
        ("[0.0, 0.0, 10.0, 0.0, 0.0, 0.0]", "z = 10 m"),
        ("[0.0, 0.0, 50.0, 0.0, 0.0, 0.0]", "metres, not millimetres"),
        ("[0.25, 0.2, 0.0, 0.0, 0.0, 0.0]", "more than 0.3 m"),
        ("[0.0, 0.0, 0.05, 0.0, inf, 0.0]", "pitch = inf"),
        ("[0.0, 0.0, 0.05, 0.0, 0.0, 100.0]", "yaw = 100 rad"),
    ] {
        std::fs::write(
            &path,
            rig_file(&emulated, &proxy, &format!("tcp_offset = {offset}")),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        for err in [
            rigfile::open_robot(&path, false).err(),
            rigfile::read_arm(&path).err(),
        ] {
            // As the rig prints it: the message and its sources.
            let err = err
                .map(|e| format!("{:#}", anyhow::Error::from(e)))
                .unwrap_or_else(|| panic!("{offset} was accepted"));
            assert!(
                err.contains("rig.toml") && err.contains("tcp_offset") && err.contains(named),
                "{offset}: {err}"
            );
        }
    }
    // Nothing connected, nothing sent.
    assert!(proxy.requests().is_empty(), "{:?}", proxy.requests());
    assert_eq!(emulated.arm.with_controller(|c| c.requests()), 0);
}

/// The control experiment: the same stalled stream with the freshness check switched off (the
/// old behaviour, `max_state_age` an hour) streams blind for seconds and ends, if at all,
/// blaming a joint. This is what the tests above would see without the fix (the NaN reports
/// are dropped by the driver, so they too leave a stale state behind).
#[test]
fn without_the_freshness_check_the_replay_streams_blind() {
    let _serial = one_at_a_time();
    let bench = bench(false);
    let plan = plan(&bench, 3.0);
    let blind = drivers::safety::SafeArm::new(
        bench.robot.arm.inner().clone(),
        retarget::robots::XArm6::builtin().unwrap_or_else(|e| panic!("{e}")),
        drivers::safety::SafetyConfig {
            max_state_age: Duration::from_secs(3600),
            ..drivers::safety::SafetyConfig::default()
        },
    );
    let estop = EStop::default();
    let result = std::thread::scope(|scope| {
        let running = scope.spawn(|| {
            replay::execute(
                bench.robot.runtime.handle(),
                &plan,
                &ReplayConfig::default(),
                &blind,
                &bench.robot.hand,
                None,
                &estop,
            )
            // The app's words: the error and its causes, as anyhow's `{:#}` prints them.
            .map_err(anyhow::Error::from)
        });
        assert!(
            bench
                .proxy
                .wait_for_requests(Register::MOVE_SERVOJ, 100, Duration::from_secs(20))
        );
        bench.proxy.set_report_fault(ReportFault::Stall);
        running
            .join()
            .unwrap_or_else(|_| panic!("the replay panicked"))
    });
    let last_good = bench
        .proxy
        .last_good_report()
        .unwrap_or_else(|| panic!("no report"));
    let blind_for = bench
        .proxy
        .requests_to(Register::MOVE_SERVOJ)
        .iter()
        .map(|l| l.at.saturating_duration_since(last_good))
        .max()
        .unwrap_or_default();
    println!(
        "without the check: servo targets for {:.0} ms after the last fresh report; {}",
        blind_for.as_secs_f64() * 1000.0,
        match &result {
            Ok(r) => format!("ended Ok, tracking RMS {:.4} rad", r.arm_rms),
            Err(e) => format!("ended with: {e:#}"),
        }
    );
    // Until the stale state drifts a joint past the tracking abort (J1 moves fast here; on a
    // slow trajectory that took 6-8 s), and then the wrong culprit is named.
    assert!(blind_for > 2 * STOP_WITHIN, "{blind_for:?}");
    if let Err(e) = result {
        assert!(!format!("{e:#}").contains("real-time reports"), "{e:#}");
    }
}

/// Bad numbers on the command line are refused before the rig file's arm is even connected:
/// `rig teleop --config R --seconds=-1` (and NaN, 1e300) once enabled the motors and made a 7 s
/// approach before panicking; `rig replay --speed` likewise.
#[test]
fn bad_numbers_are_refused_before_anything_connects() {
    let _serial = one_at_a_time();
    let emulated = EmulatedRobot::start();
    let proxy = emulated
        .runtime
        .block_on(ArmProxy::start(emulated.arm.addresses()))
        .unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, rig_file(&emulated, &proxy, "")).unwrap_or_else(|e| panic!("{e}"));
    for seconds in [-1.0, 0.0, f64::NAN, f64::INFINITY, 1e300] {
        let args = rig::cli::TeleopArgs {
            sim: false,
            config: Some(path.clone()),
            seconds,
            teleop: rig::cli::TeleopOptions {
                deadman: Some(rig::cli_values::DeadmanArg::None),
                ..rig::cli::TeleopOptions::default()
            },
        };
        let err = rig::commands::teleop::teleop(&args, &mut Vec::new())
            .err()
            .map(|e| format!("{e:#}"))
            .unwrap_or_else(|| panic!("--seconds {seconds} accepted"));
        assert!(err.contains("--seconds"), "{seconds}: {err}");
    }
    for speed in [-1.0, 0.0, f64::NAN, 1e9] {
        let err = rig::commands::replay::replay(
            &rig::cli::ReplayArgs {
                trajectory: rig_tests::asset("trajectories/demo_grasp_r.json"),
                sim: false,
                config: Some(path.clone()),
                dry_run: false,
                speed,
                record: None,
                name: None,
            },
            &mut Vec::new(),
        )
        .err()
        .map(|e| format!("{e:#}"))
        .unwrap_or_else(|| panic!("--speed {speed} accepted"));
        assert!(err.contains("--speed"), "{speed}: {err}");
    }
    assert!(proxy.requests().is_empty(), "{:?}", proxy.requests());
    assert_eq!(emulated.arm.with_controller(|c| c.requests()), 0);
}
