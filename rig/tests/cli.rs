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

#[test]
fn xarm6_fk_prints_the_flange_pose() {
    let v = stdout_json(&rig(&[
        "kinematics",
        "fk",
        "--robot",
        "xarm6",
        "--joints",
        "0,0,0,0,0,0",
    ]));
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
    let v = stdout_json(&rig(&[
        "kinematics",
        "fk",
        "--robot",
        "xarm6",
        "--joints",
        &j1,
    ]));
    assert_close(&array(&v, "position"), &[0.1035, 0.17927, 0.112], 1e-4);
}

#[test]
fn negative_joint_values_are_accepted() {
    let v = stdout_json(&rig(&[
        "kinematics",
        "fk",
        "--robot",
        "xarm6",
        "--joints",
        "-0.5,-0.2,-0.3,0,0.4,-1",
    ]));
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
    let v = stdout_json(&rig(&[
        "kinematics",
        "fk",
        "--robot",
        "allegro-right",
        "--joints",
        &home.join(","),
    ]));
    let tips = &v["fingertips"];
    assert_close(&array(tips, "index"), &[0.03894, 0.05271, 0.10373], 1e-4);
    assert_close(&array(tips, "middle"), &[0.03894, 0.0, 0.10637], 1e-4);
    assert_close(&array(tips, "ring"), &[0.04896, -0.04772, 0.09581], 1e-4);
    assert_close(&array(tips, "thumb"), &[0.10605, 0.06236, -0.03142], 1e-4);

    // The all-zero pose is outside the thumb's limit: refused, unless asked for.
    let zeros = vec!["0"; 16].join(",");
    let err = failure(&[
        "kinematics",
        "fk",
        "--robot",
        "allegro-right",
        "--joints",
        &zeros,
    ]);
    assert!(
        err.contains("joint_12.0") && err.contains("[0.263, 1.396]"),
        "{err}"
    );
    let v = stdout_json(&rig(&[
        "kinematics",
        "fk",
        "--robot",
        "allegro-right",
        "--joints",
        &zeros,
        "--ignore-limits",
    ]));
    assert_close(
        &array(&v["fingertips"], "thumb"),
        &[-0.01320, 0.16770, -0.08607],
        1e-4,
    );

    let v = stdout_json(&rig(&[
        "kinematics",
        "fk",
        "--robot",
        "allegro-left",
        "--joints",
        &home.join(","),
    ]));
    assert_close(
        &array(&v["fingertips"], "index"),
        &[0.03894, -0.05271, 0.10373],
        1e-4,
    );
}

#[test]
fn bad_input_is_refused_with_a_message_that_names_it() {
    let err = failure(&[
        "kinematics",
        "fk",
        "--robot",
        "xarm6",
        "--joints",
        "0,0,0,0,0",
    ]);
    assert!(
        err.contains("takes 6 joint values (joint1 .. joint6), got 5"),
        "{err}"
    );

    let err = failure(&[
        "kinematics",
        "fk",
        "--robot",
        "xarm6",
        "--joints",
        "0,2.5,0,0,0,0",
    ]);
    assert!(
        err.contains("joint2 = 2.5 is outside its limits [-2.059488, 2.094395]"),
        "{err}"
    );

    let err = failure(&[
        "kinematics",
        "fk",
        "--robot",
        "xarm6",
        "--joints",
        "0,0,NaN,0,0,0",
    ]);
    assert!(err.contains("joint joint3 is NaN"), "{err}");

    let err = failure(&[
        "kinematics",
        "fk",
        "--robot",
        "xarm6",
        "--joints",
        "0,0,abc,0,0,0",
    ]);
    assert!(err.contains("value 3 (\"abc\") is not a number"), "{err}");

    let err = failure(&[
        "kinematics",
        "fk",
        "--robot",
        "ur5",
        "--joints",
        "0,0,0,0,0,0",
    ]);
    assert!(err.contains("ur5") && err.contains("xarm6"), "{err}");

    let err = failure(&[
        "kinematics",
        "fk",
        "--robot",
        "xarm6",
        "--joints",
        "0,0,0,0,0,0",
        "--urdf",
        "/nonexistent/arm.urdf",
    ]);
    assert!(err.contains("/nonexistent/arm.urdf"), "{err}");
}

#[test]
fn every_command_has_help() {
    for args in [
        vec!["--help"],
        vec!["demo", "--help"],
        vec!["kinematics", "--help"],
        vec!["kinematics", "fk", "--help"],
    ] {
        let output = rig(&args);
        assert!(output.status.success(), "{args:?}");
        let text = String::from_utf8_lossy(&output.stdout);
        assert!(text.contains("Usage:"), "{args:?}: {text}");
    }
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
    assert!(text.trim_end().ends_with("demo finished"), "{text}");
}
