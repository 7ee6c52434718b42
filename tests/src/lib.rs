//! Shared helpers of the cross-crate scenario tests.

use std::path::PathBuf;

pub mod proxy;

/// The workspace root (this crate lives in `tests/`).
pub fn workspace_root() -> PathBuf {
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    here.parent().map(PathBuf::from).unwrap_or(here)
}

/// A file or folder under `assets/`.
pub fn asset(relative: &str) -> PathBuf {
    workspace_root().join("assets").join(relative)
}

/// target/<profile>/ of the running test binary (test binaries live in target/<profile>/deps/).
pub fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_else(|e| panic!("{e}"));
    exe.parent()
        .and_then(std::path::Path::parent)
        .map(std::path::Path::to_path_buf)
        .unwrap_or_else(|| panic!("unexpected test binary location {}", exe.display()))
}

/// Waits (up to `within`) until the hand emulator has switched its servo off, failing the test
/// with `what` otherwise. A driver's last frame (servo off) is on the CAN bus when its stop
/// returns; the emulator takes it on its own thread, so a test must wait for it, not look once.
pub fn wait_until_servo_off(
    emulator: &drivers::allegro::emulator::AllegroEmulator,
    within: std::time::Duration,
    what: &str,
) {
    let deadline = std::time::Instant::now() + within;
    while emulator.servo_on() {
        assert!(std::time::Instant::now() < deadline, "{what}");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

/// Runs a command and fails the test with its output if it fails.
pub fn run(cmd: &mut std::process::Command, what: &str) {
    let output = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    assert!(
        output.status.success(),
        "{what} failed: {}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
}

/// The Python of a virtualenv under the target folder with `requirement` installed from PyPI,
/// made once (needs python3 with venv, which `scripts/setup.sh` installs).
pub fn python_venv(name: &str, requirement: &str) -> PathBuf {
    // Tests of one binary run on threads: one makes the virtualenv while the others wait.
    static MAKING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _making = MAKING
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let venv = profile_dir().join("python").join(name);
    let python = venv.join("bin").join("python");
    let marker = venv.join(".installed");
    let installed = std::fs::read_to_string(&marker).is_ok_and(|r| r == requirement);
    if !installed {
        run(
            std::process::Command::new("python3")
                .args(["-m", "venv", "--clear"])
                .arg(&venv),
            "python3 -m venv",
        );
        run(
            std::process::Command::new(&python).args([
                "-m",
                "pip",
                "install",
                "--quiet",
                requirement,
            ]),
            &format!("pip install {requirement}"),
        );
        std::fs::write(&marker, requirement).unwrap_or_else(|e| panic!("{e}"));
    }
    python
}

/// Validates a LeRobot dataset with `tests/python/check_lerobot_dataset.py` (pyarrow) and returns
/// the summary it prints (JSON); fails the test with the checker's message otherwise.
pub fn check_lerobot_dataset(dataset: &std::path::Path) -> String {
    check_with_pyarrow("tests/python/check_lerobot_dataset.py", dataset)
}

/// Runs the Python checker `script` (relative to the workspace) on `dataset` in the pyarrow venv
/// and returns what it prints; fails the test with the checker's message if it fails.
pub fn check_with_pyarrow(script: &str, dataset: &std::path::Path) -> String {
    let python = python_venv("pyarrow", "pyarrow");
    let output = std::process::Command::new(python)
        .arg(workspace_root().join(script))
        .arg(dataset)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python: {e}"));
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

/// The robot of a rig file played by emulators: the xArm6 emulator over TCP (ports chosen at run
/// time) and the glove emulator streaming to a free UDP port; the hand is `can = "emulated"`.
pub struct EmulatedRobot {
    pub runtime: tokio::runtime::Runtime,
    pub arm: drivers::xarm::emulator::XArmEmulator,
    pub glove: std::net::SocketAddr,
    _streamer: drivers::glove::emulator::GloveEmulator,
}

impl std::fmt::Debug for EmulatedRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatedRobot")
            .field("arm", &self.arm.addresses())
            .field("glove", &self.glove)
            .finish_non_exhaustive()
    }
}

impl EmulatedRobot {
    pub fn start() -> Self {
        use drivers::glove::emulator::{GloveEmulator, GloveEmulatorConfig, HandModelSource};
        let runtime = tokio::runtime::Runtime::new().unwrap_or_else(|e| panic!("{e}"));
        let arm = runtime
            .block_on(drivers::xarm::emulator::XArmEmulator::start(
                drivers::xarm::emulator::EmulatorConfig::default(),
            ))
            .unwrap_or_else(|e| panic!("{e}"));
        let glove = std::net::UdpSocket::bind("127.0.0.1:0")
            .and_then(|s| s.local_addr())
            .unwrap_or_else(|e| panic!("{e}"));
        let streamer = runtime
            .block_on(GloveEmulator::start(
                GloveEmulatorConfig::to(glove),
                Box::new(HandModelSource::default()),
            ))
            .unwrap_or_else(|e| panic!("{e}"));
        Self {
            runtime,
            arm,
            glove,
            _streamer: streamer,
        }
    }

    /// The rig file's `[arm]`, `[hand]` and `[glove]` sections for these emulators (the glove
    /// from the streamer's own address only).
    pub fn sections(&self, can: &str) -> String {
        let a = self.arm.addresses();
        format!(
            "[arm]\nhost = \"{}\"\ncommand_port = {}\nreal_time_port = {}\ntcp_offset = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n\n[hand]\ncan = \"{can}\"\nside = \"right\"\n\n[glove]\nlisten = \"{}\"\nsource = \"{}\"\nunits = \"metres\"\n",
            a.command.ip(),
            a.command.port(),
            a.real_time.port(),
            self.glove,
            self._streamer.local_address()
        )
    }
}
