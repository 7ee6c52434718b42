//! xArm codec per frame, and the command round trip against the emulator over loopback TCP.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::xarm::codec::{ProtocolId, Request, RequestFrame};
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use drivers::xarm::emulator::{EmulatorConfig, XArmEmulator};
use drivers::xarm::report::{Report, ReportKind};

fn codec(c: &mut Criterion) {
    let servo = Request::ServoJ {
        joints: [0.1, -0.2, -1.0, 0.3, 1.2, -0.4, 0.0],
        speed: 0.0,
        acceleration: 0.0,
        move_time: 0.0,
    };
    c.bench_function("xarm_encode_servoj_frame", |b| {
        b.iter(|| {
            black_box(&servo)
                .frame(42, ProtocolId::PRIVATE_KEEPALIVE)
                .encode()
        })
    });
    let bytes = servo.frame(42, ProtocolId::PRIVATE_KEEPALIVE).encode();
    c.bench_function("xarm_decode_servoj_frame", |b| {
        b.iter(|| {
            let mut buffer = black_box(&bytes).clone();
            match RequestFrame::take(&mut buffer) {
                Ok(Some(frame)) => Request::decode(frame.register, &frame.params).ok(),
                _ => None,
            }
        })
    });
    let report = Report::default();
    c.bench_function("xarm_encode_rich_report", |b| {
        b.iter(|| black_box(&report).encode(ReportKind::Rich))
    });
    let packet = report.encode(ReportKind::Rich);
    c.bench_function("xarm_decode_rich_report", |b| {
        b.iter(|| Report::decode(black_box(&packet), ReportKind::Rich))
    });
}

fn round_trip(c: &mut Criterion) {
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(rt) => rt,
        Err(e) => panic!("{e}"),
    };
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
    c.bench_function("xarm_round_trip_get_state", |b| {
        b.iter(|| runtime.block_on(arm.request(&Request::GetState)))
    });
    let q = runtime
        .block_on(arm.joints())
        .unwrap_or_else(|e| panic!("{e}"));
    c.bench_function("xarm_round_trip_servo_j", |b| {
        b.iter(|| runtime.block_on(arm.servo_joints(black_box(&q))))
    });
    drop(arm);
    runtime.block_on(emulator.shutdown());
}

criterion_group!(benches, codec, round_trip);
criterion_main!(benches);
