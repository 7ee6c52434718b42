//! The glove stream end to end over UDP loopback: the emulator streams the hand model as MVN
//! datagrams, the receiver turns them back into hand samples.

use std::net::SocketAddr;
use std::time::Duration;

use drivers::glove::GloveReceiver;
use drivers::glove::emulator::{GloveEmulator, GloveEmulatorConfig, HandModelSource, MotionSource};
use drivers::glove::hands::PositionUnits;
use retarget::geometry::{Pelvis, Transform, Wrist};
use retarget::robots::HandSide;

async fn receiver(units: PositionUnits) -> GloveReceiver {
    let any: SocketAddr = ([127, 0, 0, 1], 0).into();
    GloveReceiver::bind(any, units)
        .await
        .unwrap_or_else(|e| panic!("{e}"))
}

/// Streams `samples` samples and collects what arrives.
async fn stream(
    config: GloveEmulatorConfig,
    receiver: &GloveReceiver,
) -> Vec<drivers::glove::GloveSample> {
    let mut subscription = receiver.subscribe();
    let expected = config.samples.unwrap_or(0) as usize;
    let emulator = GloveEmulator::start(config, Box::new(HandModelSource::default()))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let sent = emulator.finish().await.unwrap_or_else(|e| panic!("{e}"));
    let mut got = Vec::new();
    while let Ok(Ok(sample)) =
        tokio::time::timeout(Duration::from_millis(300), subscription.recv()).await
    {
        got.push(sample);
    }
    assert!(got.len() <= expected && sent as usize <= expected);
    got
}

/// The worst point error against the hand model's truth, metres.
fn worst_error(samples: &[drivers::glove::GloveSample], rate_hz: f64) -> f64 {
    let source = HandModelSource::default();
    let mut worst = 0.0f64;
    for sample in samples {
        let t = sample.sample_counter as f64 / rate_hz;
        let hands = source.hands_at(t);
        let body = HandModelSource::default().frame(t);
        let pelvis = body
            .segments
            .iter()
            .find(|(id, _)| *id == 1)
            .map(|(_, p)| *p)
            .unwrap_or_default();
        for (side, pose, hand) in hands {
            let (got, model) = match side {
                HandSide::Right => (sample.right, &source.right),
                HandSide::Left => (sample.left, &source.left),
            };
            let got = got
                .unwrap_or_else(|| panic!("no {side:?} hand in sample {}", sample.sample_counter));
            let truth = model.points(&pose);
            for (a, b) in got.fingers.0.iter().zip(truth.0.iter()) {
                worst = worst.max((a - b).norm());
            }
            let wrist: Transform<Pelvis, Wrist> = Transform::from_isometry(pelvis.inverse() * hand);
            worst = worst.max(got.wrist.distance_to(&wrist).0);
        }
    }
    worst
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hand_samples_arrive_over_udp_with_loss_counted() {
    let rx = receiver(PositionUnits::Auto).await;
    let mut config = GloveEmulatorConfig::to(rx.local_address());
    config.samples = Some(240);
    config.drop_every = Some(10);
    let samples = stream(config, &rx).await;
    let stats = rx.stats();
    println!("glove stream: {stats:?}");
    assert_eq!(samples.len(), 216, "{stats:?}");
    // Samples 9, 19, …: 23 gaps between the first and the last complete sample (239 is dropped).
    assert_eq!(stats.lost, 23, "{stats:?}");
    assert_eq!(stats.rejected, 0);
    // Every sample spans two datagrams (63 segments > one 1500-byte datagram).
    assert_eq!(stats.datagrams, 216 * 2 + stats.scale_datagrams);
    let worst = worst_error(&samples, 120.0);
    println!("worst point error against the hand model: {worst:.2e} m");
    assert!(worst < 1e-5, "{worst}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn centimetres_are_detected_and_fingertips_estimated_without_scale_information() {
    let rx = receiver(PositionUnits::Auto).await;
    let mut config = GloveEmulatorConfig::to(rx.local_address());
    config.samples = Some(60);
    config.units_per_metre = 100.0;
    config.scale_every = None;
    config.max_datagram = 24 + 32 * 25; // three datagrams a sample
    let samples = stream(config, &rx).await;
    assert_eq!(samples.len(), 60, "{:?}", rx.stats());
    // Without scale information the tips come from the default tip lengths along the distal
    // bone: exact for the model's default shape, whose straight T-pose finger it assumes.
    let worst = worst_error(&samples, 120.0);
    assert!(worst < 1e-4, "{worst}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn implausible_units_are_refused_with_a_clear_error() {
    let rx = receiver(PositionUnits::Auto).await;
    let mut config = GloveEmulatorConfig::to(rx.local_address());
    config.samples = Some(10);
    config.units_per_metre = 10.0; // decimetres: the pelvis at 9.5
    let samples = stream(config, &rx).await;
    assert!(samples.is_empty());
    assert_eq!(rx.stats().bad_samples, 10);
    let error = rx.last_error().unwrap_or_default();
    assert!(error.contains("the pelvis is 9.5"), "{error}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_and_truncated_datagrams_are_rejected_and_counted() {
    let rx = receiver(PositionUnits::Metres).await;
    let socket = tokio::net::UdpSocket::bind("127.0.0.1:0")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let mut config = GloveEmulatorConfig::to(rx.local_address());
    config.samples = Some(1);
    let frame = HandModelSource::default().frame(0.0);
    let real = drivers::glove::emulator::sample_datagrams(&frame, 5, 0, &config);
    let mut junk: Vec<Vec<u8>> = vec![
        vec![],
        b"hello".to_vec(),
        b"MXTP0".to_vec(),
        vec![0xFF; 300],
        real[0][..30].to_vec(),
        real[1][..real[1].len() - 1].to_vec(),
    ];
    // A seeded stream of random bytes, some with a valid magic.
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    for i in 0..50 {
        let mut d: Vec<u8> = (0..(i * 7 % 200))
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        if i % 2 == 0 && d.len() >= 6 {
            d[..6].copy_from_slice(b"MXTP02");
        }
        junk.push(d);
    }
    for d in &junk {
        socket
            .send_to(d, rx.local_address())
            .await
            .unwrap_or_else(|e| panic!("{e}"));
    }
    // A real sample still gets through afterwards.
    let mut subscription = rx.subscribe();
    for d in &real {
        socket
            .send_to(d, rx.local_address())
            .await
            .unwrap_or_else(|e| panic!("{e}"));
    }
    let sample = tokio::time::timeout(Duration::from_secs(2), subscription.recv()).await;
    assert!(
        matches!(sample, Ok(Ok(ref s)) if s.sample_counter == 5),
        "{sample:?}"
    );
    let stats = rx.stats();
    assert_eq!(stats.datagrams, junk.len() as u64 + 2);
    assert!(stats.rejected >= 30, "{stats:?}");
    // Only the real sample made a hand sample; nothing panicked, and the reasons are kept.
    assert_eq!(stats.samples, 1, "{stats:?}");
    assert!(rx.last_error().is_some());
}
