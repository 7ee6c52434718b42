//! The `rig` binary as a user runs it: output formats, exit codes and messages.

use std::process::{Command, Output};

fn rig(args: &[&str]) -> Output {
    match Command::new(env!("CARGO_BIN_EXE_rig")).args(args).output() {
        Ok(output) => output,
        Err(e) => panic!("cannot run rig: {e}"),
    }
}

fn stdout_json(output: &Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "rig failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    match serde_json::from_slice(&output.stdout) {
        Ok(v) => v,
        Err(e) => panic!(
            "not JSON ({e}): {}",
            String::from_utf8_lossy(&output.stdout)
        ),
    }
}

fn array(v: &serde_json::Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default()
}

fn assert_close(actual: &[f64], expected: &[f64], tolerance: f64) {
    assert_eq!(actual.len(), expected.len(), "{actual:?} vs {expected:?}");
    for (a, e) in actual.iter().zip(expected) {
        assert!((a - e).abs() < tolerance, "{actual:?} vs {expected:?}");
    }
}

fn failure(args: &[&str]) -> String {
    let output = rig(args);
    assert!(!output.status.success(), "rig {args:?} should fail");
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// The arguments of `rig kinematics fk --robot ROBOT --joints JOINTS EXTRA...`.
fn fk_args<'a>(robot: &'a str, joints: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["kinematics", "fk", "--robot", robot, "--joints", joints];
    args.extend_from_slice(extra);
    args
}

/// `rig kinematics fk ...`, expected to succeed: its JSON output.
fn fk_json(robot: &str, joints: &str, extra: &[&str]) -> serde_json::Value {
    stdout_json(&rig(&fk_args(robot, joints, extra)))
}

/// `rig kinematics fk ...`, expected to fail: its stderr.
fn fk_failure(robot: &str, joints: &str, extra: &[&str]) -> String {
    failure(&fk_args(robot, joints, extra))
}

#[test]
fn xarm6_fk_prints_the_flange_pose() {
    let v = fk_json("xarm6", "0,0,0,0,0,0", &[]);
    assert_close(&array(&v, "position"), &[0.207, 0.0, 0.112], 1e-4);
    let rpy = array(&v, "rpy");
    assert_close(
        &[rpy[0].abs(), rpy[1], rpy[2]],
        &[std::f64::consts::PI, 0.0, 0.0],
        1e-6,
    );
    let q = array(&v, "quaternion");
    assert_eq!(q.len(), 4);
    // (π, 0, 0) is a half turn about x: w = 0, x = ±1.
    assert_close(&[q[0], q[1].abs(), q[2], q[3]], &[0.0, 1.0, 0.0, 0.0], 1e-6);

    let j1 = format!("{},0,0,0,0,0", std::f64::consts::FRAC_PI_3);
    let v = fk_json("xarm6", &j1, &[]);
    assert_close(&array(&v, "position"), &[0.1035, 0.17927, 0.112], 1e-4);
}

#[test]
fn negative_joint_values_are_accepted() {
    let v = fk_json("xarm6", "-0.5,-0.2,-0.3,0,0.4,-1", &[]);
    assert_eq!(array(&v, "position").len(), 3);
}

#[test]
fn allegro_fk_prints_the_fingertips() {
    let home: Vec<String> = [
        0.0, -10.0, 45.0, 45.0, 0.0, -10.0, 45.0, 45.0, 5.0, -5.0, 50.0, 45.0, 60.0, 25.0, 15.0,
        45.0,
    ]
    .iter()
    .map(|d: &f64| d.to_radians().to_string())
    .collect();
    let v = fk_json("allegro-right", &home.join(","), &[]);
    let tips = &v["fingertips"];
    assert_close(&array(tips, "index"), &[0.03894, 0.05271, 0.10373], 1e-4);
    assert_close(&array(tips, "middle"), &[0.03894, 0.0, 0.10637], 1e-4);
    assert_close(&array(tips, "ring"), &[0.04896, -0.04772, 0.09581], 1e-4);
    assert_close(&array(tips, "thumb"), &[0.10605, 0.06236, -0.03142], 1e-4);

    // The all-zero pose is outside the thumb's limit: refused, unless asked for.
    let zeros = vec!["0"; 16].join(",");
    let err = fk_failure("allegro-right", &zeros, &[]);
    assert!(
        err.contains("joint_12.0") && err.contains("[0.263, 1.396]"),
        "{err}"
    );
    let v = fk_json("allegro-right", &zeros, &["--ignore-limits"]);
    assert_close(
        &array(&v["fingertips"], "thumb"),
        &[-0.01320, 0.16770, -0.08607],
        1e-4,
    );

    let v = fk_json("allegro-left", &home.join(","), &[]);
    assert_close(
        &array(&v["fingertips"], "index"),
        &[0.03894, -0.05271, 0.10373],
        1e-4,
    );
}

#[test]
fn bad_input_is_refused_with_a_message_that_names_it() {
    let cases = [
        (
            "xarm6",
            "0,0,0,0,0",
            "takes 6 joint values (joint1 .. joint6), got 5",
        ),
        (
            "xarm6",
            "0,2.5,0,0,0,0",
            "joint2 = 2.5 is outside its limits [-2.059488, 2.094395]",
        ),
        ("xarm6", "0,0,NaN,0,0,0", "joint joint3 is NaN"),
        ("xarm6", "0,0,inf,0,0,0", "joint joint3 is inf"),
        (
            "xarm6",
            "0,0,abc,0,0,0",
            "value 3 (\"abc\") is not a number",
        ),
        (
            "ur5",
            "0,0,0,0,0,0",
            "[possible values: xarm6, allegro-right, allegro-left]",
        ),
    ];
    for (robot, joints, message) in cases {
        let err = fk_failure(robot, joints, &[]);
        assert!(err.contains(message), "{robot} {joints}: {err}");
    }
    let err = fk_failure("xarm6", "0,0,0,0,0,0", &["--urdf", "/nonexistent/arm.urdf"]);
    assert!(
        err.contains("cannot read the URDF /nonexistent/arm.urdf"),
        "{err}"
    );
}

#[test]
fn every_command_has_help() {
    for args in [
        vec!["--help"],
        vec!["demo", "--help"],
        vec!["kinematics", "--help"],
        vec!["kinematics", "fk", "--help"],
        vec!["emulate", "--help"],
        vec!["teleop", "--help"],
        vec!["replay", "--help"],
        vec!["emulate", "xarm", "--help"],
        vec!["simulate", "demos", "--help"],
        vec!["eval", "--help"],
    ] {
        let output = rig(&args);
        assert!(output.status.success(), "{args:?}");
        let text = String::from_utf8_lossy(&output.stdout);
        assert!(text.contains("Usage:"), "{args:?}: {text}");
    }
}

/// Models without the bottle's Ψ are refused before the demo's first step, with the folder and
/// how to train it.
#[test]
fn the_demo_refuses_models_without_the_bottles_psi_before_it_starts() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let output = rig(&["demo", "--models", &dir.path().display().to_string()]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        String::from_utf8_lossy(&output.stdout).is_empty(),
        "the demo started: {}",
        String::from_utf8_lossy(&output.stdout)
    );
    assert!(
        stderr.contains("rig demo --models")
            && stderr.contains("rig train manifold-ohr --task bottle"),
        "{stderr}"
    );
}

#[test]
fn demo_runs_to_the_end() {
    let output = rig(&["demo"]);
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(text.contains("[0.2070, 0.0000, 0.1120]"), "{text}");
    assert!(text.contains("O|H|R stacked 30 x 115"), "{text}");
    assert!(text.contains("| bottle | fingertip-midjoint |"), "{text}");
    // The learned method on the shipped Ψ, beside the baselines.
    assert!(text.contains("| bottle | learned |"), "{text}");
    assert!(text.trim_end().ends_with("demo finished"), "{text}");
}

#[test]
fn a_replay_is_recorded_as_an_episode() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let trajectory = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../assets/trajectories/demo_grasp_r.json");
    let dir = root.path().join("replays");
    let output = rig(&[
        "replay",
        &trajectory.to_string_lossy(),
        "--sim",
        "--record",
        &dir.to_string_lossy(),
        "--name",
        "grasp",
    ]);
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        text.contains("recorded the replay as episode grasp"),
        "{text}"
    );
    let episode = episode::Episode::load(&dir.join("grasp")).unwrap_or_else(|e| panic!("{e}"));
    let meta = &episode.meta;
    assert_eq!(meta.kind, episode::EpisodeKind::Replay);
    assert_eq!(meta.status, episode::EpisodeStatus::Complete);
    assert_eq!(meta.outcome, Some(episode::Outcome::Success));
    // 91 frames at 30 Hz streamed at 250 Hz.
    assert!(meta.duration_s > 2.9, "{meta:?}");
    assert!(
        episode.actions.len() as f64 > 200.0 * meta.duration_s,
        "{}",
        episode.actions.len()
    );
    assert!(episode.arm_states.len() as f64 > 80.0 * meta.duration_s);
    assert!(!episode.hand_states.is_empty());
    assert!(
        episode.events.iter().any(|e| e.text.contains("approached")),
        "{:?}",
        episode.events
    );
    // The arm followed the commands: each measured flange against the last command before it.
    let arm = retarget::robots::XArm6::builtin().unwrap_or_else(|e| panic!("{e}"));
    let mut errors = Vec::new();
    for state in &episode.arm_states {
        let k = episode.actions.partition_point(|a| a.t <= state.t);
        let Some(action) = k.checked_sub(1).map(|k| &episode.actions[k]) else {
            continue;
        };
        let flange = arm
            .flange_pose(&retarget::robots::XArm6Joints(state.joints))
            .unwrap_or_else(|e| panic!("{e}"));
        errors.push((flange.translation() - action.wrist.isometry().translation.vector).norm());
    }
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    println!(
        "replay episode: measured flange vs the last command before it, median {:.3} mm",
        median * 1e3
    );
    assert!(median < 0.005, "{median}");
    // A replay has no frames to export as a dataset, and says so.
    let refused = rig(&[
        "export",
        "trajectories",
        &dir.join("grasp").to_string_lossy(),
        "--out",
        &root.path().join("arrays").to_string_lossy(),
    ]);
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("is a replay"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
}

#[test]
fn ctrl_c_e_stops_teleop_and_the_command_ends_cleanly() {
    use std::io::{BufRead, BufReader};
    let started = std::time::Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["teleop", "--sim", "--seconds", "60", "--deadman", "none"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run rig: {e}"));
    let mut lines = BufReader::new(child.stdout.take().unwrap_or_else(|| panic!("no stdout")))
        .lines()
        .map_while(Result::ok);
    // The first line comes once the signal is watched and teleop is about to run.
    let first = lines.next().unwrap_or_default();
    assert!(first.starts_with("rig teleop --sim"), "{first}");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap_or_else(|e| panic!("cannot signal the teleop: {e}"));
    let rest: Vec<String> = lines.collect();
    let status = child.wait().unwrap_or_else(|e| panic!("{e}"));
    let text = rest.join("\n");
    assert!(status.success(), "{status:?}: {text}");
    assert!(text.contains("stopped by the e-stop"), "{text}");
    assert!(
        started.elapsed() < std::time::Duration::from_secs(30),
        "the e-stop did not end the 60 s run"
    );
}

#[test]
fn eval_and_simulate_name_what_they_refuse() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let out = dir.path().join("eval");
    let episodes = dir.path().to_string_lossy().to_string();
    let out = out.to_string_lossy().to_string();
    let cases: [(Vec<&str>, &str); 6] = [
        (
            vec![
                "eval",
                "--task",
                "plate",
                "--method",
                "fingertip",
                "--episodes",
                &episodes,
                "--out",
                &out,
            ],
            "no task \"plate\": the tasks are bottle, bowl and book",
        ),
        (
            vec![
                "eval",
                "--task",
                "bottle",
                "--method",
                "magic",
                "--episodes",
                &episodes,
                "--out",
                &out,
            ],
            "magic",
        ),
        (
            vec![
                "eval",
                "--task",
                "bottle",
                "--method",
                "fingertip",
                "--episodes",
                &episodes,
                "--out",
                &out,
            ],
            "neither an episode nor a directory of episodes",
        ),
        (
            vec![
                "eval",
                "--task",
                "bottle",
                "--method",
                "learned",
                "--episodes",
                &out,
                "--out",
                &out,
            ],
            "--method learned needs --models",
        ),
        (
            vec![
                "eval",
                "--task",
                "bowl",
                "--method",
                "fingertip",
                "--seeds",
                "3",
                "--episodes",
                &episodes,
                "--out",
                &out,
            ],
            "--seeds 3 evaluates the learned method on Ψs of 3 training seeds: add learned to --method",
        ),
        (
            vec![
                "train",
                "manifold-ohr",
                "--task",
                "bowl",
                "--models",
                &episodes,
                "--seeds",
                "0",
            ],
            "the number of seeds must be a whole number from 1 to 100",
        ),
    ];
    for (args, message) in cases {
        let output = rig(&args);
        assert!(!output.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&output.stderr);
        assert!(err.contains(message), "{args:?}: {err}");
    }
    // Each refused before anything was written.
    assert!(!dir.path().join("eval").exists());
}
