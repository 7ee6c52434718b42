//! Streams servo joint targets to the xArm emulator at 250 Hz on the shared loop pacer and reports
//! the achieved rate, the inter-command period and its jitter, and the command round trip.
//! `RIG_BENCH_SECONDS` sets the length (default 10 s).

use std::time::Duration;

use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::pacer::{LoopPacer, SystemClock};
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use drivers::xarm::emulator::{EmulatorConfig, XArmEmulator};

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` passes nothing useful: run briefly.
    let seconds: f64 = std::env::var("RIG_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(if std::env::args().any(|a| a == "--bench") {
            10.0
        } else {
            0.5
        });
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("{e}"));
    let (emulator, arm) = runtime.block_on(async {
        let emulator = XArmEmulator::start(EmulatorConfig::default())
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let a = emulator.addresses();
        let arm = XArmDriver::connect(DriverConfig::for_emulator(&a))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        arm.motion_enable(true)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        arm.set_mode(ArmMode::Servo)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        arm.set_state(ArmStateCommand::Run)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        (emulator, arm)
    });
    let start = runtime
        .block_on(arm.joints())
        .unwrap_or_else(|e| panic!("{e}"));
    let mut pacer = LoopPacer::new(250.0, SystemClock::default()).unwrap_or_else(|e| panic!("{e}"));
    let cycles = (seconds * 250.0) as usize;
    let mut failures = 0;
    for k in 0..cycles {
        pacer.wait();
        let mut q = start;
        q.0[0] += 0.2 * (std::f64::consts::TAU * 0.5 * k as f64 / 250.0).sin();
        let sent = pacer.section("servo_j round trip", |_| {
            runtime.block_on(arm.servo_joints(&q))
        });
        if sent.is_err() {
            failures += 1;
        }
    }
    let stats = pacer.stats();
    println!(
        "xarm servo stream, {seconds} s at 250 Hz against the in-process emulator: {stats}; {failures} failed commands"
    );
    let status = runtime
        .block_on(arm.status())
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!status.error.is_set(), "controller error {}", status.error);
    assert_eq!(failures, 0);
    drop(arm);
    runtime.block_on(emulator.shutdown());
    std::thread::sleep(Duration::from_millis(10));
}
