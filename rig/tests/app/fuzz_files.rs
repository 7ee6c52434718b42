//! Fuzzing of the rig's file parsers on the stable toolchain (issue 22): proptest over arbitrary
//! bytes and over valid files mutated, at the byte level (truncated, bytes flipped, inserted or
//! removed, 32-bit fields set to extremes) and at the value level (one key of a valid file set
//! to NaN, an infinity, a negative, a huge or a mistyped value).
//!
//! Targets: R trajectory files ([`TrajectoryFile::load`]), the rig file ([`rigfile::load`]),
//! the robot's sections of a rig file ([`rigfile::open_robot`], which must refuse a file before it
//! reaches a device), `episode.json` ([`EpisodeMeta::load`], [`episode::scan`]) and the
//! episode log ([`Episode::load`]) on arbitrary bytes, on a valid `log.mcap` cut at every
//! offset, and with random edits.
//!
//! The properties: a loader never panics and never hangs; what it refuses is an error that names
//! the file; what it accepts survives a save and a load unchanged; a damaged log never gives
//! back more, or other, records than were written.
//!
//! Cases per property: `FUZZ_CASES` (a short run by default, for CI); `scripts/fuzz.sh` runs
//! long ones. No failure-persistence files are written: an input a run finds is kept as a named
//! regression test at the end.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use episode::{
    self, CameraFrameRecord, Damaged, Episode, EpisodeKind, EpisodeMeta, EpisodeStatus,
    EpisodeWriter, EventRecord, FrameSetRecord, GloveRecord, MarkerRecord, ObjectPoseRecord,
    ObjectsRecord, Outcome, PoseRecord, Topic,
};
use proptest::prelude::*;
use proptest::sample::Index;

use teleop::replay::TrajectoryFile;

/// Cases per property: `FUZZ_CASES` when set, else `default` (sized for a short CI run).
/// (proptest's own `PROPTEST_CASES`, when set, overrides every property's count alike.)
fn config(default: u32) -> ProptestConfig {
    let cases = std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default);
    ProptestConfig {
        cases,
        // Mutated files that could reach a device or the network are skipped, not failed.
        max_global_rejects: cases.saturating_mul(4).max(1024),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// As [`config`], for a property whose cases cost milliseconds (files, processes): a long run's
/// `FUZZ_CASES` divided by `divisor`, and never fewer than `default`.
fn config_scaled(default: u32, divisor: u32) -> ProptestConfig {
    let scaled = std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
        .map_or(default, |n| (n / divisor).max(default));
    ProptestConfig {
        cases: scaled,
        max_global_rejects: scaled.saturating_mul(4).max(1024),
        ..config(default)
    }
}

fn asset(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../assets")
        .join(path)
}

fn temp_dir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap_or_else(|e| panic!("cannot create a temporary directory: {e}"))
}

fn write(path: &Path, bytes: &[u8]) {
    std::fs::write(path, bytes).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
}

// ---------------------------------------------------------------------------------------------
// Byte-level mutations.

#[derive(Debug, Clone)]
enum Mutation {
    Truncate(Index),
    Flip(Index, u8),
    Insert(Index, Vec<u8>),
    Remove(Index, usize),
    /// A little-endian 32-bit field (MCAP lengths, counts and ids) set to a value, often extreme.
    U32(Index, u32),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let extreme = prop_oneof![
        Just(0u32),
        Just(1),
        Just(0x7FFF_FFFF),
        Just(u32::MAX),
        any::<u32>()
    ];
    prop_oneof![
        any::<Index>().prop_map(Mutation::Truncate),
        (any::<Index>(), 1u8..=255).prop_map(|(i, m)| Mutation::Flip(i, m)),
        (any::<Index>(), prop::collection::vec(any::<u8>(), 1..12))
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        (any::<Index>(), 1usize..12).prop_map(|(i, n)| Mutation::Remove(i, n)),
        (any::<Index>(), extreme).prop_map(|(i, v)| Mutation::U32(i, v)),
    ]
}

fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    prop::collection::vec(mutation(), 1..4)
}

fn apply(bytes: &mut Vec<u8>, mutations: &[Mutation]) {
    for m in mutations {
        let len = bytes.len();
        match m {
            Mutation::Truncate(i) => bytes.truncate(i.index(len + 1)),
            Mutation::Flip(i, mask) if len > 0 => bytes[i.index(len)] ^= mask,
            Mutation::Insert(i, b) => {
                let at = i.index(len + 1);
                bytes.splice(at..at, b.iter().copied());
            }
            Mutation::Remove(i, n) if len > 0 => {
                let at = i.index(len);
                bytes.drain(at..(at + n).min(len));
            }
            Mutation::U32(i, v) if len >= 4 => {
                let at = i.index(len - 3);
                bytes[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            _ => {}
        }
    }
}

/// Values a key of a valid file is set to: non-finite, negative, zero, huge, mistyped.
fn bad_value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("nan".to_owned()),
        Just("inf".to_owned()),
        Just("-inf".to_owned()),
        Just("-1.0".to_owned()),
        Just("-1".to_owned()),
        Just("0".to_owned()),
        Just("0.0".to_owned()),
        Just("1e-320".to_owned()),
        Just("1e300".to_owned()),
        Just("-1e300".to_owned()),
        Just("4294967296".to_owned()),
        Just("9223372036854775807".to_owned()),
        Just("\"\"".to_owned()),
        Just("\"x\"".to_owned()),
        Just("[]".to_owned()),
        Just("true".to_owned()),
        (-1e6f64..1e6).prop_map(|v| format!("{v:?}")),
        any::<i64>().prop_map(|v| v.to_string()),
    ]
}

// ---------------------------------------------------------------------------------------------
// R trajectory files.

fn check_trajectory(dir: &Path, bytes: &[u8]) -> Result<(), TestCaseError> {
    let path = dir.join("r.json");
    write(&path, bytes);
    match TrajectoryFile::load(&path) {
        Ok(trajectory) => {
            prop_assert!(trajectory.rate_hz().is_finite() && trajectory.rate_hz() > 0.0);
            // What loads saves and loads again to the same frames.
            let file = TrajectoryFile::from_trajectory(&trajectory)
                .map_err(|e| TestCaseError::fail(format!("{e:#}")))?;
            let again = dir.join("r2.json");
            file.save(&again)
                .map_err(|e| TestCaseError::fail(format!("{e:#}")))?;
            let back =
                TrajectoryFile::load(&again).map_err(|e| TestCaseError::fail(format!("{e:#}")))?;
            let back_file = TrajectoryFile::from_trajectory(&back)
                .map_err(|e| TestCaseError::fail(format!("{e:#}")))?;
            prop_assert_eq!(back.len(), trajectory.len());
            for (a, b) in file.frames.iter().zip(&back_file.frames) {
                for (x, y) in a.iter().zip(b) {
                    prop_assert!((x - y).abs() <= 1e-5 * (1.0 + x.abs()), "{} != {}", x, y);
                }
            }
        }
        Err(e) => {
            let text = format!("{e:#}");
            prop_assert!(
                text.contains("r.json"),
                "the error does not name the file: {}",
                text
            );
        }
    }
    Ok(())
}

/// R trajectory files of any shape: rows of 24 to 26 channels, extreme values and rates.
fn trajectory_json() -> impl Strategy<Value = String> {
    let value = prop_oneof![
        6 => -1.0f64..1.0,
        1 => Just(1e38),
        1 => Just(3.5e38),
        1 => Just(-1e300),
        1 => Just(0.0),
    ];
    let row = prop::collection::vec(value, 24..=26);
    let rate = prop_oneof![
        Just(0.0),
        Just(-30.0),
        Just(1e300),
        Just(1e-300),
        Just(30.0),
        -1e3f64..1e3
    ];
    (
        rate,
        prop::collection::vec(row, 0..6),
        prop_oneof![Just(0usize), Just(25), 0usize..30],
    )
        .prop_map(|(rate, frames, channels)| {
            let mut names = rig_channel_names();
            names.resize(channels, "extra".to_owned());
            serde_json::json!({ "rate_hz": rate, "channels": names, "frames": frames }).to_string()
        })
}

fn rig_channel_names() -> Vec<String> {
    use retarget::repr::FrameRecord as _;
    retarget::repr::RobotActionFrame::channel_names()
}

proptest! {
    #![proptest_config(config_scaled(128, 4))]

    #[test]
    fn trajectory_files_from_arbitrary_bytes(bytes in prop_oneof![
        prop::collection::vec(any::<u8>(), 0..300),
        "\\{\"rate_hz\": [0-9eE.+-]{0,8}, \"frames\": \\[\\[[0-9, .eE+-]{0,80}\\]\\]\\}".prop_map(String::into_bytes),
    ]) {
        let dir = temp_dir();
        check_trajectory(dir.path(), &bytes)?;
    }

    #[test]
    fn trajectory_files_of_any_shape(text in trajectory_json()) {
        let dir = temp_dir();
        check_trajectory(dir.path(), text.as_bytes())?;
    }

    #[test]
    fn the_shipped_trajectory_mutated(edits in mutations()) {
        let mut bytes = std::fs::read(asset("trajectories/demo_grasp_r.json"))
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        apply(&mut bytes, &edits);
        let dir = temp_dir();
        check_trajectory(dir.path(), &bytes)?;
    }
}

// ---------------------------------------------------------------------------------------------
// The rig file.

/// A valid rig file's setting: the calibration, the object, two cameras replaying folders.
struct RigFixture {
    dir: tempfile::TempDir,
    cameras: Vec<String>,
}

impl RigFixture {
    fn new() -> Self {
        let dir = temp_dir();
        let cameras = calibration::synthetic::ring_rig(2, 1.8, 64, 48, 50.0, 3);
        calibration::aniposelib::save(
            &dir.path().join("calibration.toml"),
            &cameras,
            &calibration::aniposelib::Metadata {
                adjusted: true,
                error: 0.1,
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let names: Vec<String> = cameras.iter().map(|c| c.name.clone()).collect();
        for name in &names {
            let folder = dir.path().join("images").join(name);
            std::fs::create_dir_all(&folder).unwrap_or_else(|e| panic!("{e}"));
            // The loader lists the images; it does not read them.
            write(&folder.join("000.png"), b"");
        }
        Self {
            dir,
            cameras: names,
        }
    }

    /// The file with `overrides` (key, value) replacing or adding top-level, `[glove]`,
    /// `[trigger]` or `[[cameras]]` keys (`camera.width` …).
    fn text(&self, overrides: &[(String, String)]) -> String {
        let get = |key: &str, default: &str| -> String {
            overrides
                .iter()
                .rev()
                .find(|(k, _)| k == key)
                .map(|(_, v)| v.clone())
                .unwrap_or_else(|| default.to_owned())
        };
        let object = format!(
            "{:?}",
            asset("objects/marker_cube.toml").display().to_string()
        );
        let mut text = String::new();
        let _ = writeln!(
            text,
            "calibration = {}",
            get("calibration", "\"calibration.toml\"")
        );
        let _ = writeln!(text, "objects = {}", get("objects", &format!("[{object}]")));
        let _ = writeln!(text, "task = {}", get("task", "\"fuzz\""));
        let _ = writeln!(text, "fps = {}", get("fps", "30.0"));
        let _ = writeln!(
            text,
            "sync_tolerance_ms = {}",
            get("sync_tolerance_ms", "10.0")
        );
        let _ = writeln!(text, "replay = {}", get("replay", "\"in-step\""));
        let _ = writeln!(
            text,
            "full_detection_every = {}",
            get("full_detection_every", "10")
        );
        if overrides.iter().any(|(k, _)| k == "trigger.port") {
            let _ = writeln!(text, "\n[trigger]\nport = {}", get("trigger.port", ""));
        }
        let _ = writeln!(
            text,
            "\n[glove]\nlisten = {}\nsource = {}\nunits = {}",
            get("glove.listen", "\"127.0.0.1:9763\""),
            get("glove.source", "\"127.0.0.1\""),
            get("glove.units", "\"auto\"")
        );
        for name in &self.cameras {
            let _ = writeln!(
                text,
                "\n[[cameras]]\nname = \"{name}\"\nsource = \"folder:images/{name}\"\nwidth = {}\nheight = {}\nexposure = {}\nexternal_trigger = {}",
                get("camera.width", "64"),
                get("camera.height", "48"),
                get("camera.exposure", "50.0"),
                get("camera.external_trigger", "false"),
            );
        }
        text
    }

    /// Loads `text` as the rig file: it must not panic; an error must name the file.
    fn load(&self, text: &[u8], seconds: Option<f64>) -> Result<Option<String>, TestCaseError> {
        let path = self.dir.path().join("rig.toml");
        write(&path, text);
        match rigfile::load(&path, seconds) {
            Ok(_) => Ok(None),
            Err(e) => {
                // The rig file, or the file it names that failed (the calibration, an object).
                let message = format!("{e:#}");
                let text = String::from_utf8_lossy(text);
                let named = text
                    .split('"')
                    .skip(1)
                    .step_by(2)
                    .filter(|p| p.len() >= 4)
                    .any(|p| message.contains(p));
                // An empty path names the folder it resolved to (found: `calibration = ""`).
                let resolved = message.contains(&self.dir.path().display().to_string());
                prop_assert!(
                    message.contains("rig.toml") || named || resolved,
                    "the error does not name the file: {}",
                    message
                );
                Ok(Some(message))
            }
        }
    }
}

const RIG_KEYS: [&str; 15] = [
    "calibration",
    "objects",
    "task",
    "fps",
    "sync_tolerance_ms",
    "replay",
    "full_detection_every",
    "trigger.port",
    "glove.listen",
    "glove.source",
    "glove.units",
    "camera.width",
    "camera.height",
    "camera.exposure",
    "camera.external_trigger",
];

fn seconds() -> impl Strategy<Value = Option<f64>> {
    proptest::option::of(prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(-1.0),
        Just(0.0),
        Just(1e300),
        0.0f64..10.0
    ])
}

/// Whether a mutated rig file still replays its folders: any other camera source would open a
/// device or a URL, which a test must not. The lines naming a source are the valid file's.
fn sources_intact(valid: &str, text: &str) -> bool {
    let sources = |t: &str| -> Vec<String> {
        t.split('\n')
            .filter(|l| l.contains("source"))
            .map(str::to_owned)
            .collect()
    };
    sources(valid) == sources(text)
}

proptest! {
    #![proptest_config(config_scaled(96, 20))]

    #[test]
    fn rig_files_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        static FIXTURE: OnceLock<RigFixture> = OnceLock::new();
        let fixture = FIXTURE.get_or_init(RigFixture::new);
        // Arbitrary bytes never make a camera section with a device source.
        prop_assume!(!String::from_utf8_lossy(&bytes).contains("source"));
        fixture.load(&bytes, None)?;
    }

    /// One or two keys of a valid file set to bad values, and the run's length: never a panic
    /// (a rate, a tolerance or a duration that reaches `Duration::from_secs_f64`).
    #[test]
    fn rig_files_with_bad_values(
        overrides in prop::collection::vec((prop::sample::select(RIG_KEYS.to_vec()), bad_value()), 1..3),
        realtime in any::<bool>(),
        seconds in seconds(),
    ) {
        static FIXTURE: OnceLock<RigFixture> = OnceLock::new();
        let fixture = FIXTURE.get_or_init(RigFixture::new);
        let mut overrides: Vec<(String, String)> =
            overrides.into_iter().map(|(k, v)| (k.to_owned(), v)).collect();
        if realtime {
            // Realtime folder replays group frames by timestamp: the tolerance is used.
            overrides.insert(0, ("replay".into(), "\"realtime\"".into()));
        }
        fixture.load(fixture.text(&overrides).as_bytes(), seconds)?;
    }

    #[test]
    fn rig_files_mutated(edits in mutations(), realtime in any::<bool>()) {
        static FIXTURE: OnceLock<RigFixture> = OnceLock::new();
        let fixture = FIXTURE.get_or_init(RigFixture::new);
        let overrides = if realtime { vec![("replay".to_owned(), "\"realtime\"".to_owned())] } else { vec![] };
        let valid = fixture.text(&overrides);
        let mut bytes = valid.clone().into_bytes();
        apply(&mut bytes, &edits);
        prop_assume!(sources_intact(&valid, &String::from_utf8_lossy(&bytes)));
        fixture.load(&bytes, Some(1.0))?;
    }
}

#[test]
fn the_rig_fixture_is_valid() {
    let fixture = RigFixture::new();
    for replay in ["\"in-step\"", "\"realtime\""] {
        let text = fixture.text(&[("replay".into(), replay.into())]);
        assert_eq!(
            fixture
                .load(text.as_bytes(), Some(1.0))
                .unwrap_or_else(|e| panic!("{e}")),
            None,
            "{text}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// The robot's sections of a rig file.

/// The robot file with `overrides` of `[arm]` and `[hand]` keys. The arm's address is this
/// machine's, on a port nothing listens on: a file that passes validation fails at the connect,
/// at once, and never reaches a device.
fn robot_text(port: u16, overrides: &[(String, String)]) -> String {
    let get = |key: &str, default: String| -> String {
        overrides
            .iter()
            .rev()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.clone())
            .unwrap_or(default)
    };
    format!(
        "calibration = \"calibration.toml\"\nobjects = []\nfps = 30.0\ncameras = []\n\n[arm]\nhost = \"127.0.0.1\"\ncommand_port = {}\nreal_time_port = {}\ntcp_offset = {}\n\n[hand]\ncan = {}\nside = {}\n",
        get("arm.command_port", port.to_string()),
        get("arm.real_time_port", port.to_string()),
        get(
            "arm.tcp_offset",
            "[0.0, 0.0, 0.05, 0.0, -1.5708, 3.1416]".into()
        ),
        get("hand.can", "\"emulated\"".into()),
        get("hand.side", "\"right\"".into()),
    )
}

/// A local port with nothing listening on it (bound, then released).
fn closed_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("no free port: {e}"))
}

/// Opens the robot of a file, which must fail (nothing listens at its address) without a panic.
fn check_robot_file(text: &[u8]) -> Result<(), TestCaseError> {
    let s = String::from_utf8_lossy(text);
    // Only this machine's address: a mutated address could reach a host on the network.
    let hosts: Vec<&str> = s.match_indices("host").map(|(i, _)| &s[i..]).collect();
    prop_assume!(
        hosts
            .iter()
            .all(|h| h.starts_with("host = \"127.0.0.1\"\n"))
    );
    let dir = temp_dir();
    let path = dir.path().join("rig.toml");
    write(&path, text);
    match rigfile::open_robot(&path, false) {
        Ok(_) => prop_assert!(false, "a robot opened with no controller listening"),
        Err(e) => {
            let message = format!("{e:#}");
            prop_assert!(
                message.contains("rig.toml"),
                "the error does not name the file: {}",
                message
            );
        }
    }
    Ok(())
}

const ROBOT_KEYS: [&str; 5] = [
    "arm.command_port",
    "arm.real_time_port",
    "arm.tcp_offset",
    "hand.can",
    "hand.side",
];

fn tcp_offset() -> impl Strategy<Value = String> {
    let v = prop_oneof![
        Just("nan".to_owned()),
        Just("inf".to_owned()),
        Just("10.0".to_owned()),
        Just("-1e300".to_owned()),
        (-1.0f64..1.0).prop_map(|v| format!("{v:?}")),
    ];
    prop::collection::vec(v, 0..8).prop_map(|v| format!("[{}]", v.join(", ")))
}

proptest! {
    #![proptest_config(config_scaled(48, 50))]

    #[test]
    fn robot_files_with_bad_values(
        overrides in prop::collection::vec(
            (prop::sample::select(ROBOT_KEYS.to_vec()), prop_oneof![bad_value(), tcp_offset()]), 1..3),
    ) {
        let overrides: Vec<(String, String)> =
            overrides.into_iter().map(|(k, v)| (k.to_owned(), v)).collect();
        check_robot_file(robot_text(closed_port(), &overrides).as_bytes())?;
    }

    #[test]
    fn robot_files_mutated(edits in mutations()) {
        let mut bytes = robot_text(closed_port(), &[]).into_bytes();
        apply(&mut bytes, &edits);
        check_robot_file(&bytes)?;
    }
}

// ---------------------------------------------------------------------------------------------
// episode.json.

fn meta(name: &str) -> EpisodeMeta {
    EpisodeMeta {
        name: name.to_owned(),
        kind: EpisodeKind::Mocap,
        task: "fuzz the loaders".to_owned(),
        objects: vec!["cube".to_owned()],
        cameras: vec!["cam00".to_owned(), "cam01".to_owned()],
        fps: 30.0,
        width: 64,
        height: 48,
        started_unix_ms: 1_700_000_000_000,
        status: EpisodeStatus::Complete,
        outcome: Some(Outcome::Success),
        frame_sets: 3,
        duration_s: 0.1,
        simulated: true,
        t_world_pelvis: None,
        notes: vec!["a note".to_owned()],
    }
}

/// Two metadata equal but for the last bit of their floats (JSON number parsing).
fn same_meta(a: &EpisodeMeta, b: &EpisodeMeta) -> bool {
    let close = |x: f64, y: f64| x == y || (x - y).abs() <= 1e-12 * x.abs().max(y.abs());
    let mut a2 = a.clone();
    a2.fps = b.fps;
    a2.duration_s = b.duration_s;
    a2 == *b && close(a.fps, b.fps) && close(a.duration_s, b.duration_s)
}

fn check_meta(bytes: &[u8]) -> Result<(), TestCaseError> {
    let dir = temp_dir();
    write(&dir.path().join(episode::META), bytes);
    match EpisodeMeta::load(dir.path()) {
        Ok(m) => {
            m.store(dir.path())
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            let back =
                EpisodeMeta::load(dir.path()).map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert!(same_meta(&m, &back), "{:?} != {:?}", m, back);
        }
        Err(e) => {
            let message = e.to_string();
            prop_assert!(
                message.contains(episode::META),
                "the error does not name the file: {}",
                message
            );
        }
    }
    Ok(())
}

const META_KEYS: [&str; 15] = [
    "name",
    "kind",
    "task",
    "objects",
    "cameras",
    "fps",
    "width",
    "height",
    "started_unix_ms",
    "status",
    "outcome",
    "frame_sets",
    "duration_s",
    "simulated",
    "notes",
];

fn json_value() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::json;
    prop_oneof![
        Just(json!(null)),
        Just(json!(-1)),
        Just(json!(0)),
        Just(json!(4_294_967_296u64)),
        Just(json!(u64::MAX)),
        Just(json!(-1e300)),
        Just(json!(1e300)),
        Just(json!(0.5)),
        Just(json!("")),
        Just(json!("recording")),
        Just(json!("bogus")),
        Just(json!("../../escape")),
        Just(json!([])),
        Just(json!(["cam00", 3])),
        Just(json!({})),
        Just(json!(true)),
    ]
}

proptest! {
    #![proptest_config(config_scaled(128, 4))]

    #[test]
    fn episode_json_from_arbitrary_bytes(bytes in prop_oneof![
        prop::collection::vec(any::<u8>(), 0..200),
        "\\{\"name\": \"[a-z]{0,4}\", \"fps\": [0-9eE.+-]{0,6}[,}]{0,2}".prop_map(String::into_bytes),
    ]) {
        check_meta(&bytes)?;
    }

    #[test]
    fn episode_json_mutated(edits in mutations()) {
        let mut bytes = serde_json::to_vec_pretty(&meta("e")).map_err(|e| TestCaseError::fail(e.to_string()))?;
        apply(&mut bytes, &edits);
        check_meta(&bytes)?;
    }

    #[test]
    fn episode_json_with_bad_values(
        changes in prop::collection::vec((prop::sample::select(META_KEYS.to_vec()), json_value(), any::<bool>()), 1..3),
    ) {
        let mut value = serde_json::to_value(meta("e")).map_err(|e| TestCaseError::fail(e.to_string()))?;
        if let Some(object) = value.as_object_mut() {
            for (key, v, remove) in changes {
                if remove {
                    object.remove(key);
                } else {
                    object.insert(key.to_owned(), v);
                }
            }
        }
        check_meta(value.to_string().as_bytes())?;
    }
}

// ---------------------------------------------------------------------------------------------
// The episode log.

const FRAMES: u64 = 12;

/// A complete episode of [`FRAMES`] frame-sets with glove samples, object poses and events, its
/// log in several chunks (an offline episode closes one every 0.2 s of its timeline).
fn write_episode(root: &Path, name: &str) -> PathBuf {
    let fail = |e: episode::EpisodeError| -> ! { panic!("{e}") };
    let meta = EpisodeMeta {
        frame_sets: 0,
        duration_s: 0.0,
        notes: Vec::new(),
        ..meta(name)
    };
    let mut writer = EpisodeWriter::create_offline(root, meta, 0).unwrap_or_else(|e| fail(e));
    for i in 0..FRAMES {
        let t = i as f64 / 30.0;
        let set = FrameSetRecord {
            index: i,
            pulse: i,
            t,
            frames: vec![
                Some(CameraFrameRecord {
                    video_frame: i,
                    received_s: t + 0.001,
                    markers: vec![MarkerRecord {
                        id: 7,
                        corners: [[1.0, 2.0], [3.0, 2.0], [3.0, 4.0], [1.0, 4.0]],
                    }],
                }),
                None,
            ],
        };
        writer
            .write(Topic::FrameSet, t, &set)
            .unwrap_or_else(|e| fail(e));
        let glove = GloveRecord {
            counter: i as u32,
            time_code_ms: (i * 33) as u32,
            t,
            right: Some((0..8).map(|k| k as f32 * 0.01).collect()),
            left: None,
        };
        writer
            .write(Topic::Glove, t, &glove)
            .unwrap_or_else(|e| fail(e));
        let objects = ObjectsRecord {
            index: i,
            t,
            objects: vec![ObjectPoseRecord {
                name: "cube".into(),
                pose: Some(PoseRecord {
                    position: [0.1, 0.2, t],
                    quaternion: [0.0, 0.0, 0.0, 1.0],
                }),
                cameras: 1,
                rms_px: Some(0.4),
                lost_reason: None,
            }],
        };
        writer
            .write(Topic::Objects, t, &objects)
            .unwrap_or_else(|e| fail(e));
        if i % 6 == 0 {
            let event = EventRecord {
                t,
                text: format!("event {i}"),
            };
            writer
                .write(Topic::Event, t, &event)
                .unwrap_or_else(|e| fail(e));
        }
        writer.maybe_flush().unwrap_or_else(|e| fail(e));
    }
    writer
        .finish(EpisodeStatus::Complete, Some(Outcome::Success), Vec::new())
        .unwrap_or_else(|e| fail(e));
    root.join(name)
}

/// An intact episode, read back.
struct LogFixture {
    _root: tempfile::TempDir,
    dir: PathBuf,
    log: Vec<u8>,
    episode: Episode,
}

impl LogFixture {
    fn new() -> Self {
        let root = temp_dir();
        let dir = write_episode(root.path(), "e");
        let log = std::fs::read(dir.join(episode::LOG)).unwrap_or_else(|e| panic!("{e}"));
        let episode = Episode::load(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(episode.frame_sets.len() as u64, FRAMES);
        Self {
            _root: root,
            dir,
            log,
            episode,
        }
    }

    /// Loads the episode with `log` as its log, as `rig export` does and with
    /// `--accept-damaged`: no panic; an error names the log; a log that loads without a damage
    /// report holds every record as written; what a damaged log gives back is never more
    /// records than were written, nor records of a topic that was not.
    fn check(&self, log: &[u8]) -> Result<Option<Episode>, TestCaseError> {
        self.check_with(log, true)
    }

    /// As [`LogFixture::check`]; `refuse`: also as `rig export` does without the flag.
    fn check_with(&self, log: &[u8], refuse: bool) -> Result<Option<Episode>, TestCaseError> {
        write(&self.dir.join(episode::LOG), log);
        let o = &self.episode;
        match refuse.then(|| Episode::load(&self.dir)) {
            None => {}
            Some(Ok(e)) => {
                prop_assert!(e.damage.is_none());
                prop_assert!(
                    e.frame_sets == o.frame_sets
                        && e.glove == o.glove
                        && e.objects == o.objects
                        && e.events == o.events,
                    "a damaged log loaded as whole, with other records than were written"
                );
            }
            Some(Err(e)) => {
                let message = e.to_string();
                prop_assert!(
                    message.contains(episode::LOG),
                    "the error does not name the log: {}",
                    message
                );
            }
        }
        let Ok(e) = Episode::load_with(&self.dir, Damaged::Accept) else {
            return Ok(None);
        };
        prop_assert!(e.frame_sets.len() <= o.frame_sets.len());
        prop_assert!(e.glove.len() <= o.glove.len());
        prop_assert!(e.objects.len() <= o.objects.len());
        prop_assert!(e.events.len() <= o.events.len());
        prop_assert!(e.hands.is_empty() && e.truth.is_empty() && e.actions.is_empty());
        if let Some(damage) = &e.damage {
            prop_assert_eq!(damage.frame_sets, e.frame_sets.len() as u64);
        } else {
            prop_assert_eq!(
                e.frame_sets.len(),
                o.frame_sets.len(),
                "frame-sets lost silently"
            );
        }
        Ok(Some(e))
    }

    /// As [`LogFixture::check`], for a log cut short: what `--accept-damaged` reads is exactly the
    /// first records, and the damage report counts the frame-sets lost.
    fn check_cut(&self, log: &[u8], refuse: bool) -> Result<bool, TestCaseError> {
        let Some(e) = self.check_with(log, refuse)? else {
            return Ok(false);
        };
        let o = &self.episode;
        prop_assert_eq!(&e.frame_sets[..], &o.frame_sets[..e.frame_sets.len()]);
        prop_assert_eq!(&e.glove[..], &o.glove[..e.glove.len()]);
        prop_assert_eq!(&e.objects[..], &o.objects[..e.objects.len()]);
        prop_assert_eq!(&e.events[..], &o.events[..e.events.len()]);
        if let Some(damage) = &e.damage {
            prop_assert_eq!(damage.lost(), Some(FRAMES - e.frame_sets.len() as u64));
        }
        Ok(true)
    }
}

/// The MCAP magic.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A valid log cut at every offset: each cut loads (a prefix of the records) or is an error
/// naming the log; none panics.
#[test]
fn a_log_cut_at_every_offset() {
    let fixture = LogFixture::new();
    let started = std::time::Instant::now();
    let (mut loaded, mut refused) = (0, 0);
    for cut in 0..fixture.log.len() {
        let ok = fixture
            .check_cut(&fixture.log[..cut], cut % 8 == 0)
            .unwrap_or_else(|e| panic!("cut at {cut} of {}: {e}", fixture.log.len()));
        if ok {
            loaded += 1;
        } else {
            refused += 1;
        }
    }
    println!(
        "log of {} bytes cut at every offset: {loaded} read a prefix with --accept-damaged, {refused} unreadable, {:.1} s",
        fixture.log.len(),
        started.elapsed().as_secs_f64()
    );
}

proptest! {
    #![proptest_config(config_scaled(128, 20))]

    /// Run in a child process by [`logs_from_arbitrary_bytes`].
    #[test]
    #[ignore = "run in a child process by logs_from_arbitrary_bytes"]
    fn child_logs_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..600), magic in any::<bool>()) {
        static FIXTURE: OnceLock<LogFixture> = OnceLock::new();
        let fixture = FIXTURE.get_or_init(LogFixture::new);
        let bytes = if magic { [MAGIC, &bytes].concat() } else { bytes };
        announce(&bytes);
        fixture.check(&bytes)?;
    }

    /// Run in a child process by [`logs_mutated`].
    #[test]
    #[ignore = "run in a child process by logs_mutated"]
    fn child_logs_mutated(edits in mutations()) {
        static FIXTURE: OnceLock<LogFixture> = OnceLock::new();
        let fixture = FIXTURE.get_or_init(LogFixture::new);
        let mut bytes = fixture.log.clone();
        apply(&mut bytes, &edits);
        announce(&format!("{edits:?} on the fixture log of {} bytes", fixture.log.len()));
        fixture.check(&bytes)?;
    }

    /// A damaged `episode.json` or log beside a valid episode: scanning the folder never panics.
    #[test]
    fn a_damaged_sibling_episode(meta_bytes in prop::collection::vec(any::<u8>(), 0..64), edits in mutations()) {
        let root = temp_dir();
        write_episode(root.path(), "good");
        let bad = root.path().join("bad");
        std::fs::create_dir_all(&bad).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let mut text = serde_json::to_vec(&meta("bad")).map_err(|e| TestCaseError::fail(e.to_string()))?;
        apply(&mut text, &edits);
        write(&bad.join(episode::META), if meta_bytes.len() % 2 == 0 { &text } else { &meta_bytes });
        let _ = episode::scan(root.path());
        let _ = Episode::load(&root.path().join("good"));
    }
}

// ---------------------------------------------------------------------------------------------
// Inputs that abort the process (a failed allocation) rather than panic: run in a child.

/// Prints the input a child is about to try, so that its parent can name the one it died on.
fn announce(input: &impl std::fmt::Debug) {
    if std::env::var_os(CHILD).is_some() {
        eprintln!("FUZZ INPUT {input:?}");
    }
}

const CHILD: &str = "RIG_FUZZ_CHILD";

/// Runs the ignored test `name` of this binary in a child process. An abort there (an
/// allocation of a length read from the file, which no `catch_unwind` sees) fails this test with
/// the input the child was on, instead of ending the whole run.
fn in_child(name: &str) {
    let exe = std::env::current_exe().unwrap_or_else(|e| panic!("no test binary: {e}"));
    // The test's full name in this binary: its module path without the crate's name.
    let module = module_path!().split_once("::").map_or("", |(_, m)| m);
    let name = &format!("{module}::{name}");
    let out = std::process::Command::new(exe)
        .args([
            name.as_str(),
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD, "1")
        .output()
        .unwrap_or_else(|e| panic!("cannot run {name} in a child process: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("1 passed") || !out.status.success(),
        "{name} did not run in the child:\n{stdout}"
    );
    if !out.status.success() {
        let last = stderr
            .lines()
            .rev()
            .find(|l| l.starts_with("FUZZ INPUT"))
            .unwrap_or("(no input announced)");
        let tail: Vec<&str> = stderr
            .lines()
            .filter(|l| !l.starts_with("FUZZ INPUT"))
            .rev()
            .take(30)
            .collect();
        panic!(
            "{name} failed in its child process ({}); the input it was on: {last}\n{}\n{stdout}",
            out.status,
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
}

#[test]
fn logs_from_arbitrary_bytes() {
    in_child("child_logs_from_arbitrary_bytes");
}

#[test]
fn logs_mutated() {
    in_child("child_logs_mutated");
}

#[test]
fn a_log_with_a_record_of_a_million_terabytes() {
    in_child("child_a_log_with_a_record_of_a_million_terabytes");
}

/// Found by `logs_mutated` (four bytes of the fixture log's first chunk set to 0xFF): a record
/// inside a zstd chunk whose length field is huge. The loader read logs with the mcap crate's
/// `MessageStream`, which sets no `record_length_limit` and reserves the declared length before
/// reading it: the allocation failure aborted `rig export`, `rig eval` and `rig retarget` on the
/// damaged log (now read with a limit, `episode::read_log`). Here the smallest such log, built by
/// hand: a header, then a chunk of one zstd frame whose raw block holds a message record of 2⁶⁰
/// bytes.
fn a_log_with_a_huge_record() -> Vec<u8> {
    fn string(out: &mut Vec<u8>, s: &str) {
        out.extend((s.len() as u32).to_le_bytes());
        out.extend(s.as_bytes());
    }
    fn record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
        out.push(opcode);
        out.extend((body.len() as u64).to_le_bytes());
        out.extend(body);
    }
    // The chunk's records: a message record declaring 2⁶⁰ bytes, and a few of them.
    let mut records = vec![0x05];
    records.extend((1u64 << 60).to_le_bytes());
    records.extend([0, 0, 0, 0]);
    // One zstd frame: magic, single-segment descriptor with a one-byte content size, one raw
    // block (last) of the records.
    let mut zstd = vec![0x28, 0xB5, 0x2F, 0xFD, 0x20, records.len() as u8];
    let block = ((records.len() as u32) << 3) | 1;
    zstd.extend(&block.to_le_bytes()[..3]);
    zstd.extend(&records);
    let mut log = MAGIC.to_vec();
    let mut header = Vec::new();
    string(&mut header, "");
    string(&mut header, "fuzz");
    record(&mut log, 0x01, &header);
    let mut chunk = Vec::new();
    chunk.extend(0u64.to_le_bytes()); // message start time
    chunk.extend(0u64.to_le_bytes()); // message end time
    chunk.extend((records.len() as u64).to_le_bytes());
    chunk.extend(0u32.to_le_bytes()); // no CRC
    string(&mut chunk, "zstd");
    chunk.extend((zstd.len() as u64).to_le_bytes());
    chunk.extend(&zstd);
    record(&mut log, 0x06, &chunk);
    log
}

#[test]
#[ignore = "run in a child process by a_log_with_a_record_of_a_million_terabytes"]
fn child_a_log_with_a_record_of_a_million_terabytes() {
    let root = temp_dir();
    let dir = root.path().join("e");
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    let meta = EpisodeMeta {
        frame_sets: 0,
        ..meta("e")
    };
    write(
        &dir.join(episode::META),
        &serde_json::to_vec(&meta).unwrap_or_else(|e| panic!("{e}")),
    );
    write(&dir.join(episode::LOG), &a_log_with_a_huge_record());
    announce(&"a log whose chunk holds a record of 2^60 bytes");
    let result = Episode::load(&dir);
    assert!(result.is_err(), "a log with a 2^60-byte record loaded");
}

/// A log reader with the options the loader uses (`episode::read_log`): mcap's sans-io reader
/// with a record length limit and chunk CRCs checked. Returns the messages' data and the error
/// that stopped it.
/// The messages of a log (the `rig.*` ones: the Foxglove copies beside them are left out) and
/// the reader's error, if any.
fn read_limited(log: &[u8]) -> (Vec<Vec<u8>>, Option<String>) {
    use mcap::sans_io::{LinearReaderOptions, MessageReadEvent, MessageReader};
    let mut reader = MessageReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(64 << 20),
    );
    let mut rest: &[u8] = log;
    let mut messages = Vec::new();
    while let Some(event) = reader.next_event() {
        match event {
            Ok(MessageReadEvent::ReadRequest(n)) => {
                let n = n.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            Ok(MessageReadEvent::Message(m)) => {
                let foxglove = m
                    .channel
                    .schema
                    .as_ref()
                    .is_some_and(|s| s.name.starts_with("foxglove."));
                if !foxglove {
                    messages.push(m.data.into_owned());
                }
            }
            Err(e) => return (messages, Some(e.to_string())),
        }
    }
    (messages, None)
}

/// The fix, shown on the same log: the mcap crate's own reader with a record length limit
/// refuses the record instead of allocating it, and reads a whole log as whole.
/// (Measured while fuzzing: with chunk CRCs checked, 3 of the fixture log's 12 780 single-bit
/// flips still change a message unnoticed, against 499 without.)
#[test]
fn a_record_length_limit_refuses_the_huge_record() {
    let (messages, error) = read_limited(&a_log_with_a_huge_record());
    assert!(messages.is_empty());
    let error = error.unwrap_or_else(|| panic!("the huge record was not refused"));
    assert!(
        error.contains("too large") || error.contains("length"),
        "{error}"
    );
    let fixture = LogFixture::new();
    let (messages, error) = read_limited(&fixture.log);
    assert_eq!(error, None);
    let o = &fixture.episode;
    assert_eq!(
        messages.len(),
        o.frame_sets.len() + o.glove.len() + o.objects.len() + o.events.len()
    );
}
