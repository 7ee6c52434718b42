//! A real rig's robot from its rig file: `rig teleop --config` and `rig replay --config` reach the
//! xArm6 over TCP at the file's address (here the emulator, on ports chosen at run time), the
//! hand (`can = "emulated"`: the Allegro emulator on an in-process bus, since this machine has no
//! CAN) and the glove stream on the file's address (the glove emulator sends there).

use std::path::Path;

use rig::cli::{ReplayArgs, TeleopArgs, TeleopOptions};
use rig_tests::{EmulatedRobot, asset};

fn write_rig_file(path: &Path, robot: &EmulatedRobot, can: &str) {
    let file = format!(
        "calibration = \"calibration.toml\"\nobjects = []\nfps = 30.0\ncameras = []\n\n{}",
        robot.sections(can)
    );
    std::fs::write(path, file).unwrap_or_else(|e| panic!("{e}"));
}

fn teleop_args(config: &Path, deadman: Option<&str>) -> TeleopArgs {
    TeleopArgs {
        sim: false,
        config: Some(config.to_owned()),
        seconds: 2.0,
        teleop: TeleopOptions {
            deadman: deadman.map(|d| rig::cli_values::deadman(d).unwrap_or_else(|e| panic!("{e}"))),
            ..TeleopOptions::default()
        },
    }
}

#[test]
fn teleop_and_replay_reach_the_devices_of_a_rig_file() {
    let robot = EmulatedRobot::start();
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let file = dir.path().join("rig.toml");
    write_rig_file(&file, &robot, "emulated");

    // On real hardware the deadman is a choice the operator makes.
    let refused = rig::commands::teleop::teleop(&teleop_args(&file, None), &mut Vec::new());
    assert!(
        refused.is_err_and(|e| e.to_string().contains("choose the deadman switch")),
        "teleop ran without a deadman choice"
    );

    let mut out = Vec::new();
    rig::commands::teleop::teleop(&teleop_args(&file, Some("none")), &mut out)
        .unwrap_or_else(|e| panic!("{e:#}"));
    let text = String::from_utf8_lossy(&out);
    println!("{text}");
    assert!(text.contains("xArm6 at 127.0.0.1"), "{text}");
    assert!(text.contains("glove watchdog trips 0"), "{text}");
    assert!(text.contains("arm errors 0"), "{text}");
    assert!(text.contains("latency glove datagram arriving"), "{text}");

    let mut out = Vec::new();
    rig::commands::replay::replay(
        &ReplayArgs {
            trajectory: asset("trajectories/demo_grasp_r.json"),
            sim: false,
            config: Some(file.clone()),
            dry_run: false,
            speed: 1.0,
            record: None,
            name: None,
        },
        &mut out,
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    let text = String::from_utf8_lossy(&out);
    println!("{text}");
    assert!(text.contains("replayed 91 frames"), "{text}");

    // A hand on an interface this machine does not have is named with the rig file.
    write_rig_file(&file, &robot, "can7");
    let e = rig::commands::teleop::teleop(&teleop_args(&file, Some("none")), &mut Vec::new())
        .map(|()| String::new())
        .unwrap_or_else(|e| format!("{e:#}"));
    assert!(e.contains("can7") && e.contains("rig.toml"), "{e}");
    // And a file without an [arm].
    std::fs::write(&file, "[hand]\ncan = \"emulated\"\n").unwrap_or_else(|e| panic!("{e}"));
    let e = rig::commands::teleop::teleop(&teleop_args(&file, Some("none")), &mut Vec::new())
        .map(|()| String::new())
        .unwrap_or_else(|e| format!("{e:#}"));
    assert!(e.contains("no [arm] section"), "{e}");
}
