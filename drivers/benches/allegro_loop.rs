//! The Allegro PD loop against the hand emulator on the in-process CAN bus: achieved rate,
//! period jitter and compute time per cycle. `RIG_BENCH_SECONDS` sets the length (default 10 s).

use std::time::{Duration, Instant};

use drivers::allegro::driver::{AllegroDriver, HandConfig};
use drivers::allegro::emulator::{
    AllegroEmulator, DynamicsConfig, EmulatorConfig, SimpleJointDynamics,
};
use drivers::can::CanNetwork;
use drivers::hand::Hand;
use retarget::robots::{AllegroJoints, HandSide};

fn main() {
    let seconds: f64 = std::env::var("RIG_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(if std::env::args().any(|a| a == "--bench") {
            10.0
        } else {
            0.5
        });
    let network = CanNetwork::new("in-process CAN");
    let dynamics = DynamicsConfig::allegro_v4(HandSide::Right).unwrap_or_else(|e| panic!("{e}"));
    let _emulator = AllegroEmulator::spawn(
        network.node(),
        EmulatorConfig::default(),
        Box::new(SimpleJointDynamics::new(dynamics, &AllegroJoints::home())),
    );
    let hand = AllegroDriver::start(network.node(), HandConfig::default_for(HandSide::Right))
        .unwrap_or_else(|e| panic!("{e}"));
    let home = AllegroJoints::home();
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        let t = start.elapsed().as_secs_f64();
        let mut target = home;
        for q in &mut target.0 {
            *q += 0.15 * (std::f64::consts::TAU * t).sin();
        }
        hand.set_targets(&target).unwrap_or_else(|e| panic!("{e}"));
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = hand.status();
    println!(
        "allegro PD loop, {seconds} s against the emulator: {}",
        status.loop_stats
    );
    assert!(status.running, "{:?}", status.fault);
}
