//! Bad numbers are refused before anything runs: every class of bad value (negative, zero, NaN,
//! infinite, huge) on the flags that reach a device, allocate or run for a time, the rig file's
//! values, and registration pairs that cannot determine a pose. Each must exit non-zero with a
//! message naming the flag (or the file and key, or the line), without a panic and without
//! hanging.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The longest a refused command may take: parsing is instant; a command that got past the
/// check would start emulators, record or train, and is killed here as a hang.
const DEADLINE: Duration = Duration::from_secs(20);

/// How `rig ARGS` ended.
#[derive(Debug)]
enum Outcome {
    Exited { success: bool, stderr: String },
    Hung,
}

fn run(args: &[String]) -> Outcome {
    let mut child = match Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(args)
        .env("RIG_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
    {
        Ok(child) => child,
        Err(e) => panic!("cannot run rig: {e}"),
    };
    let mut stderr = child.stderr.take();
    // Read stderr on its own thread so that a chatty child cannot block on a full pipe.
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        if let Some(s) = stderr.as_mut() {
            let _ = s.read_to_string(&mut text);
        }
        text
    });
    let started = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(status)) => {
                return Outcome::Exited {
                    success: status.success(),
                    stderr: reader.join().unwrap_or_default(),
                };
            }
            Ok(None) if started.elapsed() < DEADLINE => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Ok(None) | Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                return Outcome::Hung;
            }
        }
    }
}

/// Tallies of the bad inputs tried.
#[derive(Debug, Default)]
struct Tally {
    tried: usize,
    clear: usize,
    panics: usize,
    hangs: usize,
    failures: Vec<String>,
}

impl Tally {
    /// Runs `rig ARGS`, expecting a refusal whose message contains every one of `names`.
    fn refused(&mut self, args: &[String], names: &[&str]) {
        self.tried += 1;
        match run(args) {
            Outcome::Hung => {
                self.hangs += 1;
                self.failures
                    .push(format!("{args:?}: still running after {DEADLINE:?}"));
            }
            Outcome::Exited { success, stderr } => {
                if stderr.contains("panicked") {
                    self.panics += 1;
                    self.failures.push(format!("{args:?}: panicked: {stderr}"));
                } else if success {
                    self.failures.push(format!("{args:?}: accepted"));
                } else if names.iter().all(|n| stderr.contains(n)) {
                    self.clear += 1;
                } else {
                    self.failures.push(format!(
                        "{args:?}: the message does not name {names:?}: {stderr}"
                    ));
                }
            }
        }
    }

    fn check(&self, what: &str) {
        println!(
            "{what}: {} bad inputs tried, {} clear errors, {} panics, {} hangs",
            self.tried, self.clear, self.panics, self.hangs
        );
        assert!(
            self.failures.is_empty(),
            "{what}:\n{}",
            self.failures.join("\n")
        );
        assert_eq!(self.clear, self.tried);
    }
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| (*s).to_owned()).collect()
}

/// Classes of bad real numbers: negative, zero, NaN, infinite, huge.
const BAD_REALS: [&str; 6] = ["-1", "0", "nan", "inf", "-inf", "1e300"];

#[test]
fn bad_numbers_on_the_command_line_are_refused_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let d = |name: &str| dir.path().join(name).display().to_string();
    let (out, models, episodes) = (d("out"), d("models"), d("episodes"));
    let trajectory = d("trajectory.json");
    let mut tally = Tally::default();
    // (the command before the flag, the flag, its bad values)
    let cases: Vec<(Vec<&str>, &str, Vec<&str>)> = vec![
        (
            vec!["teleop", "--sim", "--deadman", "none"],
            "--seconds",
            BAD_REALS.to_vec(),
        ),
        // The case: on a real rig the approach ran before the panic. The rig file is
        // never read: the number is refused first.
        (
            vec!["teleop", "--config", "/nonexistent/rig.toml"],
            "--seconds",
            BAD_REALS.to_vec(),
        ),
        (
            vec!["record", "mocap", "--sim", "--out", &out],
            "--seconds",
            BAD_REALS.to_vec(),
        ),
        (
            vec!["record", "teleop", "--sim", "--out", &out],
            "--seconds",
            BAD_REALS.to_vec(),
        ),
        (vec!["capture", "--sim"], "--seconds", BAD_REALS.to_vec()),
        (
            vec!["simulate", "demos", "--task", "bottle", "--out", &out],
            "--seconds",
            BAD_REALS.to_vec(),
        ),
        (
            vec!["replay", &trajectory, "--sim"],
            "--speed",
            vec!["-1", "0", "nan", "inf", "1e300", "100"],
        ),
        (
            vec!["teleop", "--sim", "--deadman", "none"],
            "--scale",
            BAD_REALS.to_vec(),
        ),
        (
            vec!["teleop", "--sim", "--deadman", "none"],
            "--offset",
            vec!["0,0,nan", "0,inf,0", "5,0,0", "0,0,-1e300"],
        ),
        (
            vec!["teleop", "--sim"],
            "--deadman-timeout-ms",
            vec!["-1", "0", "100000", "18446744073709551616"],
        ),
        (
            vec!["record", "mocap", "--sim", "--out", &out],
            "--fps",
            vec!["-1", "0", "nan", "inf", "1e9"],
        ),
        (
            vec!["record", "mocap", "--sim", "--out", &out],
            "--width",
            vec!["-1", "0", "200000", "nan"],
        ),
        (
            vec!["record", "teleop", "--sim", "--out", &out],
            "--height",
            vec!["0", "200000"],
        ),
        (
            vec!["capture", "--sim"],
            "--cameras",
            vec!["0", "100000", "-3"],
        ),
        (
            vec!["capture", "--sim", "--view", "spawn"],
            "--view-images-every",
            vec!["0", "-1"],
        ),
        (
            vec![
                "train",
                "regressor",
                "--episodes",
                &episodes,
                "--models",
                &models,
            ],
            "--width",
            vec!["0", "200000", "-1"],
        ),
        (
            vec![
                "train",
                "regressor",
                "--episodes",
                &episodes,
                "--models",
                &models,
            ],
            "--learning-rate",
            BAD_REALS.to_vec(),
        ),
        (
            vec![
                "train",
                "regressor",
                "--episodes",
                &episodes,
                "--models",
                &models,
            ],
            "--epochs",
            vec!["0", "1000000000"],
        ),
        (
            vec![
                "train",
                "manifold-oh",
                "--task",
                "bottle",
                "--episodes",
                &episodes,
                "--models",
                &models,
            ],
            "--window",
            vec!["0", "100000000"],
        ),
        (
            vec!["simulate", "demos", "--task", "bottle", "--out", &out],
            "--count",
            vec!["0", "-1", "100000000"],
        ),
        (
            vec!["simulate", "demos", "--task", "bottle", "--out", &out],
            "--width",
            vec!["200000", "0"],
        ),
        (
            vec![
                "eval",
                "--task",
                "bottle",
                "--method",
                "direct",
                "--episodes",
                &episodes,
                "--out",
                &out,
            ],
            "--noise",
            vec!["-1", "nan", "inf", "1e300"],
        ),
        (
            vec!["retarget", "--method", "learned", &episodes, "--out", &out],
            "--latent-rate",
            BAD_REALS.to_vec(),
        ),
        (
            vec!["board", "render", "board.toml", "--out", &out],
            "--margin-mm",
            vec!["-1", "nan", "1e300"],
        ),
        (
            vec!["board", "render", "board.toml", "--out", &out],
            "--dpi",
            vec!["0", "100000"],
        ),
        (
            vec!["detect", "--dictionary", "DICT_4X4_50", "image.png"],
            "--decimation",
            vec!["0", "nan", "inf"],
        ),
        (
            vec![
                "calibrate",
                "cameras",
                "--board",
                "board.toml",
                "--images",
                &out,
                "--out",
                &out,
            ],
            "--board-pose",
            vec!["0,0,0,nan,0,0", "0,0,1e300,0,0,0", "1,2,3"],
        ),
        (vec!["emulate", "trigger"], "--outputs", vec!["0", "1000"]),
    ];
    for (command, flag, values) in &cases {
        for value in values {
            // Both spellings of a value that starts like a flag: `--flag -1` and `--flag=-1`.
            let spellings: &[bool] = if value.starts_with('-') {
                &[false, true]
            } else {
                &[false]
            };
            for &joined in spellings {
                let mut args = strings(command);
                if joined {
                    args.push(format!("{flag}={value}"));
                } else {
                    args.extend([(*flag).to_owned(), (*value).to_owned()]);
                }
                tally.refused(&args, &[flag, "invalid value"]);
            }
        }
    }
    tally.check("command-line numbers");
}

/// A rig file of two cameras replaying folders (free-running, grouped by timestamp) at `fps`,
/// with `extra` top-level lines and `camera` lines in every camera.
fn rig_file(dir: &Path, fps: &str, extra: &str, camera: &str) -> PathBuf {
    let cameras = calibration::synthetic::ring_rig(2, 1.8, 64, 48, 50.0, 3);
    calibration::aniposelib::save(
        &dir.join("calibration.toml"),
        &cameras,
        &calibration::aniposelib::Metadata {
            adjusted: true,
            error: 0.1,
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let object = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/objects/marker_cube.toml");
    let mut text = format!(
        "calibration = \"calibration.toml\"\nobjects = [{:?}]\nfps = {fps}\nreplay = \"realtime\"\n{extra}\n",
        object.display().to_string()
    );
    for c in &cameras {
        let folder = dir.join("images").join(&c.name);
        std::fs::create_dir_all(&folder).unwrap_or_else(|e| panic!("{e}"));
        // The loader lists the images; it does not read them.
        std::fs::write(folder.join("000.png"), b"").unwrap_or_else(|e| panic!("{e}"));
        text.push_str(&format!(
            "\n[[cameras]]\nname = \"{0}\"\nsource = \"folder:images/{0}\"\n{camera}\n",
            c.name
        ));
    }
    let path = dir.join("rig.toml");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    path
}

#[test]
fn bad_rig_file_values_are_refused_naming_the_file_and_the_key() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let good = rig_file(
        dir.path(),
        "30.0",
        "sync_tolerance_ms = 10.0\nfull_detection_every = 300",
        "width = 64\nexposure = 50",
    );
    if let Err(e) = rigfile::load(&good, Some(1.0)) {
        panic!("the good rig file: {e:#}");
    }
    // (the key the message names, fps, top-level lines, camera lines)
    let mut cases: Vec<(&str, String, String, String)> = Vec::new();
    for v in ["-3", "0", "nan", "inf", "-inf", "1e300", "40"] {
        let line = format!("sync_tolerance_ms = {v}");
        cases.push(("sync_tolerance_ms", "30.0".into(), line, String::new()));
    }
    for v in ["-1", "0", "nan", "inf", "1e300", "1000"] {
        cases.push(("fps", v.into(), String::new(), String::new()));
    }
    for v in ["0", "301", "4294967295"] {
        let line = format!("full_detection_every = {v}");
        cases.push(("full_detection_every", "30.0".into(), line, String::new()));
    }
    for (key, v) in [
        ("width", "0"),
        ("width", "200000"),
        ("height", "1"),
        ("height", "4294967295"),
        ("exposure", "nan"),
        ("exposure", "inf"),
        ("exposure", "-1e9"),
        ("exposure", "1e300"),
    ] {
        cases.push((key, "30.0".into(), String::new(), format!("{key} = {v}")));
    }
    let trigger = "[trigger]\nport = \"\"".to_owned();
    cases.push(("[trigger] port", "30.0".into(), trigger, String::new()));
    let mut tried = 0;
    for (key, fps, extra, camera) in &cases {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = rig_file(dir.path(), fps, extra, camera);
        tried += 1;
        match rigfile::load(&path, Some(1.0)) {
            Ok(_) => panic!("accepted {key}: {fps} / {extra} / {camera}"),
            Err(e) => {
                let message = format!("{e:#}");
                assert!(
                    message.contains("rig.toml") && message.contains(key),
                    "{key}: {message}"
                );
            }
        }
    }
    // A capture's seconds that reach the loader from elsewhere than the command line.
    for seconds in [f64::NAN, -1.0, f64::INFINITY, 1e300] {
        tried += 1;
        let message = rigfile::load(&good, Some(seconds))
            .err()
            .map(|e| format!("{e:#}"))
            .unwrap_or_default();
        assert!(
            message.contains("rig.toml") && message.contains("seconds"),
            "{message}"
        );
    }
    println!("rig file: {tried} bad values tried, all refused naming the file and the key");

    // As a user runs it: exit non-zero, the file, key and range in the message, no panic.
    let path = rig_file(dir.path(), "30.0", "sync_tolerance_ms = -3", "");
    match run(&strings(&[
        "capture",
        "--config",
        &path.display().to_string(),
    ])) {
        Outcome::Exited { success, stderr } => {
            assert!(!success && !stderr.contains("panicked"), "{stderr}");
            assert!(
                stderr.contains(
                    "rig.toml: sync_tolerance_ms = -3: must be more than 0 and at most 33.3 (one frame at 30 fps)"
                ),
                "{stderr}"
            );
        }
        Outcome::Hung => panic!("rig capture hung on a bad rig file"),
    }
}

/// `rig capture --config` with a `[trigger] port` that does not exist: it used to hang forever
/// (the trigger thread failed without closing the cameras' queues).
#[test]
fn a_missing_trigger_port_fails_the_capture_within_2_s() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = rig_file(dir.path(), "30.0", "", "");
    let mut text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{e}"));
    text.push_str("\n[trigger]\nport = \"/nonexistent/tty\"\n");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    let started = Instant::now();
    let args = strings(&[
        "capture",
        "--config",
        &path.display().to_string(),
        "--seconds",
        "5",
    ]);
    match run(&args) {
        Outcome::Exited { success, stderr } => {
            let took = started.elapsed();
            assert!(!success && !stderr.contains("panicked"), "{stderr}");
            assert!(
                stderr.contains("trigger box on /nonexistent/tty: cannot open it"),
                "{stderr}"
            );
            println!("missing trigger port: rig capture exited after {took:?}");
            assert!(took < Duration::from_secs(2), "{took:?}");
        }
        Outcome::Hung => panic!("rig capture hangs on a missing trigger port"),
    }
}

/// A registration pair as a JSON line: the device at `device` (position, rotation vector), the
/// marker where X and Y put it.
fn pair_line(position: [f64; 3], rotation: [f64; 3]) -> String {
    use nalgebra::{Isometry3, Vector3};
    let x = Isometry3::new(Vector3::new(0.0, 0.03, -0.04), Vector3::new(0.1, -0.2, 0.3));
    let y = Isometry3::new(Vector3::new(-0.45, -0.1, 0.02), Vector3::new(0.0, 0.0, 0.2));
    let b = Isometry3::new(Vector3::from(position), Vector3::from(rotation));
    let a = y * b * x.inverse();
    let pose = |p: &Isometry3<f64>| {
        let (t, q) = (p.translation.vector, p.rotation);
        serde_json::json!({"position": [t.x, t.y, t.z], "quaternion": [q.i, q.j, q.k, q.w]})
    };
    serde_json::json!({"marker": pose(&a), "device": pose(&b)}).to_string()
}

#[test]
fn degenerate_registration_pairs_are_refused_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let register = |lines: &[String]| -> String {
        let pairs = dir.path().join("pairs.jsonl");
        std::fs::write(&pairs, lines.join("\n") + "\n").unwrap_or_else(|e| panic!("{e}"));
        let out = dir.path().join("robot.toml").display().to_string();
        let args = strings(&[
            "calibrate",
            "register",
            "--device",
            "robot",
            "--pairs",
            &pairs.display().to_string(),
            "--out",
            &out,
        ]);
        match run(&args) {
            Outcome::Exited { success, stderr } => {
                assert!(!success && !stderr.contains("panicked"), "{stderr}");
                stderr
            }
            Outcome::Hung => panic!("rig calibrate register hung on {lines:?}"),
        }
    };
    let good: Vec<String> = (0..10)
        .map(|k| {
            let k = f64::from(k);
            pair_line(
                [0.3 + 0.02 * k, 0.1 * (0.7 * k).sin(), 0.3],
                [0.3 * k.sin(), 0.4 * k.cos(), 0.5 * k],
            )
        })
        .collect();
    // A zero quaternion (it used to hang the solver), named by its line.
    let mut zero = good.clone();
    let mut value: serde_json::Value =
        serde_json::from_str(&good[2]).unwrap_or_else(|e| panic!("{e}"));
    value["device"]["quaternion"] = serde_json::json!([0.0, 0.0, 0.0, 0.0]);
    zero[2] = value.to_string();
    let e = register(&zero);
    assert!(
        e.contains("line 3") && e.contains("device pose") && e.contains("norm 0"),
        "{e}"
    );
    // A quaternion off unit.
    value["device"]["quaternion"] = serde_json::json!([0.0, 0.0, 0.0, 1.1]);
    let mut long = good.clone();
    long[4] = value.to_string();
    let e = register(&long);
    assert!(e.contains("line 5") && e.contains("unit quaternion"), "{e}");
    // Ten identical pairs (they gave a wrong pose with a 0.00 mm residual).
    let e = register(&vec![good[1].clone(); 10]);
    assert!(e.contains("do not rotate"), "{e}");
    // Every rotation about one axis.
    let one_axis: Vec<String> = (0..10)
        .map(|k| {
            pair_line(
                [0.3 + 0.05 * f64::from(k), 0.1, 0.2],
                [0.0, 0.0, 0.3 * f64::from(k)],
            )
        })
        .collect();
    let e = register(&one_axis);
    assert!(e.contains("one axis"), "{e}");
    // JSON has no NaN: a number too big for f64, or one beyond reach, named by its line.
    for position in ["[0.1, 1e999, 0.2]", "[0.1, 1e308, 0.2]"] {
        let mut bad = good.clone();
        let mut value: serde_json::Value =
            serde_json::from_str(&good[6]).unwrap_or_else(|e| panic!("{e}"));
        value["marker"]["position"] = serde_json::json!("POSITION");
        bad[6] = value.to_string().replace("\"POSITION\"", position);
        let e = register(&bad);
        assert!(e.contains("line 7"), "{position}: {e}");
    }
}
