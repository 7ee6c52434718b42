//! The glove stream end to end over UDP loopback: the emulator streams the hand model as MVN
//! datagrams, the receiver turns them back into hand samples.

use std::net::SocketAddr;
use std::time::Duration;

use drivers::glove::emulator::{GloveEmulator, GloveEmulatorConfig, HandModelSource, MotionSource};
use drivers::glove::hands::PositionUnits;
use drivers::glove::{GloveReceiver, SourceFilter};
use retarget::geometry::{Pelvis, Transform, Wrist};
use retarget::robots::HandSide;

/// A receiver on a free loopback port that takes every sender (the emulator's port is known
/// only once it runs).
async fn receiver(units: PositionUnits) -> GloveReceiver {
    receiver_from(units, SourceFilter::Any).await
}

async fn receiver_from(units: PositionUnits, source: SourceFilter) -> GloveReceiver {
    let local: SocketAddr = ([127, 0, 0, 1], 0).into();
    GloveReceiver::bind(local, units, source)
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

async fn udp() -> tokio::net::UdpSocket {
    tokio::net::UdpSocket::bind("127.0.0.1:0")
        .await
        .unwrap_or_else(|e| panic!("{e}"))
}

/// Sends the datagrams of sample `counter` of the hand model, moved by `shift` metres (a forger's
/// wrist somewhere else).
async fn send_sample(
    socket: &tokio::net::UdpSocket,
    to: SocketAddr,
    counter: u32,
    shift: f64,
    edit: impl Fn(&mut drivers::glove::emulator::BodyFrame),
) {
    let config = GloveEmulatorConfig::to(to);
    let mut frame = HandModelSource::default().frame(f64::from(counter % 1000) / 120.0);
    for (_, pose) in &mut frame.segments {
        pose.translation.vector.x += shift;
    }
    edit(&mut frame);
    for d in drivers::glove::emulator::sample_datagrams(&frame, counter, 0, &config) {
        socket
            .send_to(&d, to)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
    }
}

/// Polls `done` until it holds or 5 s pass.
async fn until(done: impl Fn() -> bool) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while !done() && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

/// Collects samples until `n` arrived or 2 s pass without one.
async fn collect(
    subscription: &mut tokio::sync::broadcast::Receiver<drivers::glove::GloveSample>,
    n: usize,
) -> Vec<drivers::glove::GloveSample> {
    let mut got = Vec::new();
    while got.len() < n {
        match tokio::time::timeout(Duration::from_secs(2), subscription.recv()).await {
            Ok(Ok(sample)) => got.push(sample),
            _ => break,
        }
    }
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_sender_is_dropped_and_counted_while_the_genuine_stream_keeps_flowing() {
    let (genuine, forger) = (udp().await, udp().await);
    let genuine_address = genuine.local_addr().unwrap_or_else(|e| panic!("{e}"));
    let forger_address = forger.local_addr().unwrap_or_else(|e| panic!("{e}"));
    let rx = receiver_from(
        PositionUnits::Metres,
        SourceFilter::OnlyAddr(genuine_address),
    )
    .await;
    let to = rx.local_address();
    let mut subscription = rx.subscribe();
    // The forger first (far-ahead counters, the wrist 0.2 m away), then both interleaved. Each
    // sample is waited for before the next (a loopback burst can overflow the socket buffer).
    let mut spoofed = 0;
    for i in 0..20u32 {
        send_sample(&forger, to, 1_000_000 + i, 0.2, |_| {}).await;
        spoofed += 2;
        until(|| rx.stats().spoofed == spoofed).await;
    }
    let mut got = Vec::new();
    for i in 0..40u32 {
        send_sample(&genuine, to, i, 0.0, |_| {}).await;
        got.extend(collect(&mut subscription, 1).await);
        send_sample(&forger, to, 1_000_100 + i, 0.2, |_| {}).await;
        spoofed += 2;
        until(|| rx.stats().spoofed == spoofed).await;
    }
    let stats = rx.stats();
    println!("forged samples sent: 60 (120 datagrams); genuine: 40; {stats:?}");
    let counters: Vec<u32> = got.iter().map(|s| s.sample_counter).collect();
    assert_eq!(counters, (0..40).collect::<Vec<_>>(), "{stats:?}");
    let stats = rx.stats();
    assert_eq!(stats.spoofed, 120, "{stats:?}");
    assert_eq!(stats.samples, 40, "{stats:?}");
    assert_eq!(stats.last_spoofed_from, Some(forger_address));
    let error = rx.last_error().unwrap_or_default();
    assert!(
        error.contains(&forger_address.to_string()) && error.contains("not the MVN host"),
        "{error}"
    );
    // The hand is the genuine one (fingertips estimated: no scale information was sent): the
    // forged wrist, 0.2 m away, never came through.
    let worst = worst_error(&got, 120.0);
    assert!(worst < 1e-4, "{worst}");

    // By host: another loopback address (Linux routes all of 127/8 to lo) is not the MVN host.
    match tokio::net::UdpSocket::bind("127.0.0.2:0").await {
        Ok(other_host) => {
            rx.set_source(SourceFilter::Only([127, 0, 0, 1].into()));
            send_sample(&other_host, to, 2_000_000, 0.2, |_| {}).await;
            send_sample(&genuine, to, 40, 0.0, |_| {}).await;
            let got = collect(&mut subscription, 1).await;
            assert_eq!(
                got.iter().map(|s| s.sample_counter).collect::<Vec<_>>(),
                [40]
            );
            until(|| rx.stats().spoofed == 122).await;
            assert_eq!(rx.stats().spoofed, 122, "{:?}", rx.stats());
        }
        Err(e) => println!("skipped the by-host check: cannot bind 127.0.0.2 ({e})"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_far_ahead_counter_from_another_sender_does_not_lock_out_the_genuine_one() {
    // Even taking every sender, one forged datagram far ahead must not make the genuine samples
    // look old: order is kept per sender.
    let rx = receiver(PositionUnits::Metres).await;
    let to = rx.local_address();
    let (genuine, forger) = (udp().await, udp().await);
    let mut subscription = rx.subscribe();
    send_sample(&forger, to, 2_000_000_000, 0.2, |_| {}).await;
    let forged = collect(&mut subscription, 1).await;
    assert_eq!(forged.len(), 1, "{:?}", rx.stats());
    let mut got = Vec::new();
    for i in 0..30u32 {
        send_sample(&genuine, to, i, 0.0, |_| {}).await;
        got.extend(collect(&mut subscription, 1).await);
    }
    println!(
        "after one forged far-ahead sample: {} of 30 genuine samples delivered; {:?}",
        got.len(),
        rx.stats()
    );
    assert_eq!(
        got.iter().map(|s| s.sample_counter).collect::<Vec<_>>(),
        (0..30).collect::<Vec<_>>()
    );
    // The genuine sender's own order still holds: its duplicates and old samples are dropped.
    send_sample(&genuine, to, 29, 0.0, |_| {}).await;
    send_sample(&genuine, to, 3, 0.0, |_| {}).await;
    send_sample(&genuine, to, 30, 0.0, |_| {}).await;
    let got = collect(&mut subscription, 1).await;
    assert_eq!(
        got.iter().map(|s| s.sample_counter).collect::<Vec<_>>(),
        [30]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn non_finite_positions_and_quaternions_are_refused() {
    use drivers::glove::codec::segment;
    let rx = receiver(PositionUnits::Metres).await;
    let to = rx.local_address();
    let socket = udp().await;
    let mut subscription = rx.subscribe();
    let set = |id: i32, value: f64, rotation: bool| {
        move |frame: &mut drivers::glove::emulator::BodyFrame| {
            for (segment_id, pose) in &mut frame.segments {
                if *segment_id == id {
                    if rotation {
                        pose.rotation = nalgebra::UnitQuaternion::new_unchecked(
                            nalgebra::Quaternion::new(value, 0.0, 0.0, 0.0),
                        );
                    } else {
                        pose.translation.vector.y = value;
                    }
                }
            }
        }
    };
    // The right wrist at NaN, at infinity; a finger segment at NaN; a NaN quaternion.
    send_sample(
        &socket,
        to,
        1,
        0.0,
        set(segment::RIGHT_HAND, f64::NAN, false),
    )
    .await;
    send_sample(
        &socket,
        to,
        2,
        0.0,
        set(segment::RIGHT_HAND, f64::INFINITY, false),
    )
    .await;
    send_sample(&socket, to, 3, 0.0, set(50, f64::NAN, false)).await;
    send_sample(
        &socket,
        to,
        4,
        0.0,
        set(segment::RIGHT_HAND, f64::NAN, true),
    )
    .await;
    send_sample(&socket, to, 5, 0.0, |_| {}).await;
    let got = collect(&mut subscription, 1).await;
    let stats = rx.stats();
    assert_eq!(
        got.iter().map(|s| s.sample_counter).collect::<Vec<_>>(),
        [5],
        "{stats:?}"
    );
    assert_eq!(stats.bad_samples, 4, "{stats:?}");
    assert!(got.iter().all(|s| {
        s.right.is_some_and(|r| {
            r.wrist
                .isometry()
                .translation
                .vector
                .iter()
                .all(|v| v.is_finite())
                && r.fingers
                    .0
                    .iter()
                    .all(|p| p.coords.iter().all(|v| v.is_finite()))
        })
    }));
    let error = rx.last_error().unwrap_or_default();
    assert!(error.contains("quaternion"), "{error}");
}

#[test]
fn a_rig_file_without_the_mvn_host_is_refused_before_anything_connects() {
    // An arm "controller" that records whether anyone connected.
    let arm = std::net::TcpListener::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
    arm.set_nonblocking(true).unwrap_or_else(|e| panic!("{e}"));
    let port = arm.local_addr().unwrap_or_else(|e| panic!("{e}")).port();
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("rig.toml");
    let robot = format!(
        "[arm]\nhost = \"127.0.0.1\"\ncommand_port = {port}\nreal_time_port = {port}\n\n[hand]\ncan = \"emulated\"\n\n"
    );
    for (glove, want) in [
        (
            "[glove]\nlisten = \"127.0.0.1:0\"\n",
            "[glove] source is required",
        ),
        (
            "[glove]\nlisten = \"127.0.0.1:0\"\nsource = \"0.0.0.0\"\n",
            "[glove] source = \"0.0.0.0\"",
        ),
        (
            "[glove]\nlisten = \"127.0.0.1:0\"\nsource = \"mvn-host\"\n",
            "[glove] source = \"mvn-host\"",
        ),
    ] {
        std::fs::write(&path, format!("{robot}{glove}")).unwrap_or_else(|e| panic!("{e}"));
        let refused = rigfile::open_robot(&path, true).map(|_| ());
        let message = refused.err().map(|e| format!("{e:#}")).unwrap_or_default();
        assert!(
            message.contains(want) && message.contains("rig.toml"),
            "{glove:?}: {message}"
        );
        assert!(
            arm.accept()
                .is_err_and(|e| e.kind() == std::io::ErrorKind::WouldBlock),
            "{glove:?}: the arm was connected to before the file was checked"
        );
    }
}

#[test]
fn a_capture_rig_file_without_the_mvn_host_is_refused_naming_the_key() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("rig.toml");
    std::fs::write(
        &path,
        "calibration = \"missing.toml\"\nobjects = [\"missing-object.toml\"]\nfps = 30.0\n\n[glove]\nlisten = \"127.0.0.1:0\"\n\n[[cameras]]\nname = \"cam00\"\nsource = \"folder:missing\"\n",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let refused = rigfile::load(&path, None).map(|_| ());
    let message = refused.err().map(|e| format!("{e:#}")).unwrap_or_default();
    assert!(
        message.contains("[glove] source is required") && message.contains("rig.toml"),
        "{message}"
    );
}
