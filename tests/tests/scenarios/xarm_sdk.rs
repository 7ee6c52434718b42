//! The official UFACTORY Python SDK (`xarm-python-sdk` from PyPI) drives `rig emulate xarm`.
//!
//! The test makes a virtualenv under the target folder (once), installs the SDK, starts the
//! emulator binary on a loopback address of its own (127.x.y.z, so that the SDK's fixed report
//! port 30002 collides with nothing), and runs `tests/python/xarm_sdk_drives_emulator.py`, which
//! checks every call's return code and the joints and poses against the rig's kinematics. The
//! command port is the real 502 where this process may bind it, and a free port otherwise (the
//! script then points the SDK's port constant there). It needs python3 with venv and PyPI.

use std::io::{BufRead, BufReader};
use std::net::{Ipv4Addr, TcpListener};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use rig_tests::{profile_dir, python_venv, workspace_root};

const SDK: &str = "xarm-python-sdk==1.18.4";

/// A loopback address of this test's own, with port 30002 free on it.
fn own_loopback() -> Ipv4Addr {
    let seed = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0)
        ^ std::process::id();
    for k in 0..64u32 {
        let v = seed.wrapping_add(k.wrapping_mul(2_654_435_761));
        let ip = Ipv4Addr::new(
            127,
            20 + (v % 200) as u8,
            (v >> 8) as u8,
            1 + ((v >> 16) % 250) as u8,
        );
        if TcpListener::bind((ip, 30002)).is_ok() {
            return ip;
        }
    }
    panic!("no free loopback address for the SDK's report port 30002");
}

#[test]
fn the_official_python_sdk_drives_the_emulator() {
    let rig = profile_dir().join("rig");
    assert!(
        rig.exists(),
        "{} is missing: build the workspace (cargo test --workspace builds it)",
        rig.display()
    );
    let python = python_venv("xarm-sdk", SDK);
    let host = own_loopback();
    let privileged = TcpListener::bind((host, 502)).is_ok();
    let command_port = if privileged { "502" } else { "0" };

    let mut emulator = Command::new(&rig)
        .args([
            "emulate",
            "xarm",
            "--host",
            &host.to_string(),
            "--command-port",
            command_port,
        ])
        .args(["--normal-port", "0", "--realtime-port", "0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", rig.display()));
    let mut line = String::new();
    if let Some(stdout) = emulator.stdout.take() {
        let _ = BufReader::new(stdout).read_line(&mut line);
    }
    assert!(
        line.starts_with("xarm emulator listening"),
        "emulator said {line:?}"
    );
    let port = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("command="))
        .and_then(|a| a.rsplit(':').next())
        .unwrap_or_else(|| panic!("no command port in {line:?}"))
        .to_string();

    let script = workspace_root().join("tests/python/xarm_sdk_drives_emulator.py");
    let mut cmd = Command::new(&python);
    cmd.arg(&script).arg(host.to_string()).arg(&rig);
    if !privileged {
        cmd.arg(&port);
    }
    let output = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", script.display()));

    // SIGTERM ends the emulator cleanly.
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(emulator.id().to_string())
        .status();
    let deadline = Instant::now() + Duration::from_secs(10);
    let exit = loop {
        if let Ok(Some(status)) = emulator.try_wait() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = emulator.kill();
            panic!("the emulator did not stop on SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };

    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{stdout}");
    assert!(
        output.status.success(),
        "the SDK script failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains(" passed, 0 failed"), "{stdout}");
    assert!(exit.success(), "the emulator exited with {exit}");
}
