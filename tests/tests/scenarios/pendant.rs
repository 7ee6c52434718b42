//! The deadman pendant against an attacker on the same network: forged "pressed" datagrams from
//! another sender, with a wrong key, with an altered tag, replays of captured genuine datagrams,
//! version-1 datagrams. None of them may press the switch; the genuine (emulated) pendant does.
//! And the rig refuses a pendant without its key before anything connects.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use drivers::deadman::{
    DATAGRAM_LEN, Deadman, DeadmanState, PendantCounts, PendantDatagram, PendantEmulator,
    PendantError, PendantKey, SourceFilter,
};
use proptest::prelude::*;

fn key(byte: u8) -> PendantKey {
    PendantKey::from_bytes(&[byte; 32]).unwrap_or_else(|e| panic!("{e}"))
}

fn listen(source: SourceFilter, key: PendantKey) -> (Deadman, SocketAddr) {
    let deadman = Deadman::pendant(
        ([127, 0, 0, 1], 0).into(),
        source,
        key,
        Duration::from_millis(100),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let address = deadman.local_address().unwrap_or_else(|| panic!("listens"));
    (deadman, address)
}

fn udp() -> UdpSocket {
    UdpSocket::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"))
}

/// Polls until `done` holds or 5 s pass; returns whether it held.
fn until(done: impl Fn() -> bool) -> bool {
    let deadline = Instant::now() + Duration::from_secs(5);
    while !done() {
        if Instant::now() > deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    true
}

/// Sends `datagrams` and checks after each that the switch did not read pressed (the genuine
/// pendant is silent, so an accepted "pressed" would read pressed for the whole timeout).
fn attack(deadman: &Deadman, from: &UdpSocket, to: SocketAddr, datagrams: &[Vec<u8>]) {
    for d in datagrams {
        from.send_to(d, to).unwrap_or_else(|e| panic!("{e}"));
        assert!(!deadman.state().enabled(), "{:?}", deadman.counts());
    }
}

#[test]
fn a_forged_sender_cannot_press_the_switch_even_with_the_key() {
    let k = key(1);
    let (deadman, address) = listen(SourceFilter::Only([127, 0, 0, 1].into()), k.clone());
    let pendant = PendantEmulator::start(address, Duration::from_millis(10), false, k.clone())
        .unwrap_or_else(|e| panic!("{e}"));
    deadman.set_source(SourceFilter::OnlyAddr(pendant.local_address()));
    assert!(until(|| deadman.state() == DeadmanState::Released));
    // The pendant goes quiet: from now on only a forged datagram could change the switch.
    pendant.set_silent(true);
    assert!(until(|| matches!(
        deadman.state(),
        DeadmanState::Silent { .. }
    )));
    let accepted = deadman.counts().accepted;
    // The worst case: the key has leaked, the datagrams are authentic and far ahead.
    let forger = udp();
    let forged: Vec<Vec<u8>> = (0..200u64)
        .map(|i| {
            PendantDatagram {
                pressed: true,
                sequence: u64::MAX / 2 + i,
            }
            .encode(&k)
            .to_vec()
        })
        .collect();
    attack(&deadman, &forger, address, &forged);
    assert!(
        until(|| deadman.counts().spoofed == 200),
        "{:?}",
        deadman.counts()
    );
    let counts = deadman.counts();
    println!("forged pressed datagrams from another sender: 200 sent, {counts:?}");
    assert_eq!(counts.accepted, accepted, "{counts:?}");
    assert!(!deadman.state().enabled());
    let refusal = deadman.last_refusal().unwrap_or_default();
    let forger_address = forger.local_addr().unwrap_or_else(|e| panic!("{e}"));
    assert!(
        refusal.contains(&forger_address.to_string()) && refusal.contains("not the pendant"),
        "{refusal}"
    );
    // The genuine pendant still presses it: nothing forged moved its sequence floor.
    pendant.set_pressed(true);
    pendant.set_silent(false);
    assert!(until(|| deadman.state() == DeadmanState::Pressed));
}

#[test]
fn wrong_keys_altered_tags_replays_and_version_1_never_press_the_switch() {
    let k = key(2);
    // The attacker has the pendant's IP (UDP source addresses are easy to forge on a LAN): only
    // the tag and the sequence stand in the way.
    let (deadman, address) = listen(SourceFilter::Only([127, 0, 0, 1].into()), k.clone());
    // Captured traffic: the genuine pendant, held down, through a relay that keeps a copy.
    let relay = udp();
    relay
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap_or_else(|e| panic!("{e}"));
    let relay_address = relay.local_addr().unwrap_or_else(|e| panic!("{e}"));
    let pendant = PendantEmulator::start(relay_address, Duration::from_millis(5), true, k.clone())
        .unwrap_or_else(|e| panic!("{e}"));
    let mut captured = Vec::new();
    let mut buffer = [0u8; 128];
    while captured.len() < 30 {
        let n = relay.recv(&mut buffer).unwrap_or_else(|e| panic!("{e}"));
        relay
            .send_to(&buffer[..n], address)
            .unwrap_or_else(|e| panic!("{e}"));
        captured.push(buffer[..n].to_vec());
    }
    drop(pendant);
    assert!(
        until(|| deadman.counts().accepted == 30),
        "{:?}",
        deadman.counts()
    );
    // The genuine datagrams pressed it; now the pendant is gone and the switch times out.
    assert!(until(|| matches!(
        deadman.state(),
        DeadmanState::Silent { .. }
    )));
    let last = PendantDatagram::decode(&captured[29], &k)
        .unwrap_or_else(|e| panic!("{e}"))
        .sequence;

    let attacker = udp();
    // Replays of every captured (genuine, pressed) datagram.
    attack(&deadman, &attacker, address, &captured);
    // Another key, far ahead (it must not raise the sequence floor either).
    let wrong_key: Vec<Vec<u8>> = (0..20u64)
        .map(|i| {
            PendantDatagram {
                pressed: true,
                sequence: u64::MAX - i,
            }
            .encode(&key(3))
            .to_vec()
        })
        .collect();
    attack(&deadman, &attacker, address, &wrong_key);
    // A captured datagram with a higher sequence written in (the tag no longer matches), and
    // one with its tag cut short.
    let mut altered = captured[0].clone();
    altered[8..16].copy_from_slice(&(last + 1000).to_le_bytes());
    let cut = captured[0][..40].to_vec();
    attack(&deadman, &attacker, address, &[altered.clone(), cut]);
    // Version 1: pressed, any sequence, no tag.
    let v1: Vec<Vec<u8>> = (0..10u32)
        .map(|i| {
            let mut d = vec![b'R', b'D', b'M', b'S', 1, 1, 0, 0];
            d.extend_from_slice(&(1_000_000 + i).to_le_bytes());
            d
        })
        .collect();
    attack(&deadman, &attacker, address, &v1);
    let want = PendantCounts {
        accepted: 30,
        malformed: 1,
        version1: 10,
        spoofed: 0,
        forged: 21,
        replayed: 30,
    };
    assert!(until(|| deadman.counts() == want), "{:?}", deadman.counts());
    println!(
        "attacks sent: 30 replays, 20 wrong-key, 1 altered, 1 cut, 10 version-1; {:?}",
        deadman.counts()
    );
    assert!(!deadman.state().enabled());
    assert_eq!(
        PendantDatagram::decode(&altered, &k),
        Err(PendantError::Tag)
    );
    assert!(
        deadman
            .last_refusal()
            .is_some_and(|r| r.contains("version-1")),
        "{:?}",
        deadman.last_refusal()
    );
    // The genuine pendant's next datagram still gets through.
    attacker
        .send_to(
            &PendantDatagram {
                pressed: true,
                sequence: last + 1,
            }
            .encode(&k),
            address,
        )
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(until(|| deadman.state() == DeadmanState::Pressed));
}

fn rig_file(dir: &std::path::Path, deadman: &str) -> std::path::PathBuf {
    let path = dir.join("rig.toml");
    std::fs::write(&path, deadman).unwrap_or_else(|e| panic!("{e}"));
    path
}

#[test]
fn the_rig_refuses_a_pendant_without_its_key_or_address_before_it_listens() {
    use rig::cli::{MappingArg, TeleopOptions};
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let resolve = |options: &TeleopOptions| {
        options
            .resolve(false, None, MappingArg::Relative)
            .map(|r| r.controls.deadman.describe())
            .map_err(|e| format!("{e:#}"))
    };
    // A free port for the pendant's listener.
    let port = udp().local_addr().unwrap_or_else(|e| panic!("{e}")).port();
    let pendant = TeleopOptions {
        deadman: Some(rig::cli_values::DeadmanArg::Pendant(
            ([127, 0, 0, 1], port).into(),
        )),
        ..TeleopOptions::default()
    };
    let no_key = resolve(&pendant);
    assert!(
        no_key.as_ref().is_err_and(|e| e.contains("--deadman-key")),
        "{no_key:?}"
    );
    let key_file = dir.path().join("pendant.key");
    std::fs::write(&key_file, "ab".repeat(32)).unwrap_or_else(|e| panic!("{e}"));
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o644))
        .unwrap_or_else(|e| panic!("{e}"));
    let no_source = resolve(&TeleopOptions {
        deadman_key: Some(key_file.clone()),
        ..pendant.clone()
    });
    assert!(
        no_source
            .as_ref()
            .is_err_and(|e| e.contains("--deadman-source")),
        "{no_source:?}"
    );
    let keyed = TeleopOptions {
        deadman_key: Some(key_file.clone()),
        deadman_source: Some("127.0.0.1".into()),
        ..pendant.clone()
    };
    let exposed = resolve(&keyed);
    assert!(
        exposed
            .as_ref()
            .is_err_and(|e| e.contains("pendant.key") && e.contains("chmod 600")),
        "{exposed:?}"
    );
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600))
        .unwrap_or_else(|e| panic!("{e}"));
    let bad_source = resolve(&TeleopOptions {
        deadman_source: Some("0.0.0.0".into()),
        ..keyed.clone()
    });
    assert!(
        bad_source
            .as_ref()
            .is_err_and(|e| e.contains("--deadman-source")),
        "{bad_source:?}"
    );
    let ok = resolve(&keyed);
    assert_eq!(
        ok,
        Ok(format!("pendant on 127.0.0.1:{port} from 127.0.0.1"))
    );

    // The rig file's [deadman] (key file relative to it) fills what the command line leaves.
    let port = udp().local_addr().unwrap_or_else(|e| panic!("{e}")).port();
    let file = rig_file(
        dir.path(),
        &format!(
            "[deadman]\nlisten = \"127.0.0.1:{port}\"\nsource = \"127.0.0.1\"\nkey_file = \"pendant.key\"\n"
        ),
    );
    let from_file = TeleopOptions::default()
        .with_rig_file(&file)
        .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(
        resolve(&from_file),
        Ok(format!("pendant on 127.0.0.1:{port} from 127.0.0.1"))
    );
    // `--deadman none` on the command line still wins.
    let none = TeleopOptions {
        deadman: Some(rig::cli_values::DeadmanArg::None),
        ..TeleopOptions::default()
    }
    .with_rig_file(&file)
    .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(resolve(&none), Ok("none".into()));
    let typo = rig_file(
        dir.path(),
        "[deadman]\nlisten = \"127.0.0.1:1\"\nsorce = \"x\"\n",
    );
    let refused = TeleopOptions::default().with_rig_file(&typo);
    assert!(refused.is_err(), "{refused:?}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// Arbitrary bytes never panic the decoder, and never decode without the key's tag.
    #[test]
    fn arbitrary_bytes_never_panic_or_pass(bytes in proptest::collection::vec(any::<u8>(), 0..80)) {
        let k = key(9);
        if let Ok(d) = PendantDatagram::decode(&bytes, &k) {
            prop_assert_eq!(d.encode(&k).to_vec(), bytes);
        }
    }

    /// Datagrams with a valid header and random rest: refused (a 2^-256 tag guess aside).
    #[test]
    fn a_valid_header_with_random_bytes_is_refused(
        rest in proptest::collection::vec(any::<u8>(), DATAGRAM_LEN - 6..=DATAGRAM_LEN - 6),
        pressed in any::<bool>(),
    ) {
        let mut bytes = vec![b'R', b'D', b'M', b'S', 2, u8::from(pressed)];
        bytes.extend_from_slice(&rest);
        prop_assert!(PendantDatagram::decode(&bytes, &key(9)).is_err());
    }

    /// Every encoded datagram decodes with its key, and with no other.
    #[test]
    fn datagrams_round_trip(sequence in any::<u64>(), pressed in any::<bool>(), other in 0u8..255) {
        let d = PendantDatagram { pressed, sequence };
        let bytes = d.encode(&key(other));
        prop_assert_eq!(PendantDatagram::decode(&bytes, &key(other)), Ok(d));
        prop_assert_eq!(PendantDatagram::decode(&bytes, &key(other + 1)), Err(PendantError::Tag));
    }
}
