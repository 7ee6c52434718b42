//! Nothing recorded is destroyed (issue 22): Ctrl-C / SIGTERM finish every recording command
//! cleanly with no frame-set lost, a recorder killed with SIGKILL leaves a log the stock Python
//! MCAP reader reads, a damaged log is refused unless accepted, a damaged sibling episode does not
//! block recording, and a full disk (a real tmpfs, as root) keeps what was written while recovery
//! replaces nothing with less.

use std::io::{BufRead, BufReader, Lines};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Output, Stdio};
use std::time::{Duration, Instant};

use episode::{Damaged, Episode, EpisodeMeta, EpisodeStatus, video_path};
use nix::sys::signal::Signal;

fn rig(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run rig: {e}"))
}

/// Starts `rig ARGS`, its stdout piped, its stderr into `stderr`.
fn spawn(args: &[&str], stderr: &Path) -> (Child, Lines<BufReader<ChildStdout>>) {
    let log = std::fs::File::create(stderr).unwrap_or_else(|e| panic!("{e}"));
    let mut child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run rig: {e}"));
    let stdout = child.stdout.take().unwrap_or_else(|| panic!("no stdout"));
    (child, BufReader::new(stdout).lines())
}

/// Reads progress lines until frame-set `n` is announced (it is in the log then); returns the
/// count announced and the lines read.
fn until_frame_set(lines: &mut Lines<BufReader<ChildStdout>>, n: u64) -> (u64, Vec<String>) {
    let mut seen = Vec::new();
    for line in lines.by_ref() {
        let line = line.unwrap_or_else(|e| panic!("{e}"));
        seen.push(line.clone());
        if let Some(rest) = line.strip_prefix("frame-set ") {
            let k: u64 = rest
                .split_whitespace()
                .next()
                .and_then(|k| k.parse().ok())
                .unwrap_or_else(|| panic!("a progress line without a count: {line}"));
            if k >= n {
                return (k, seen);
            }
        }
    }
    panic!(
        "the command ended before frame-set {n}: {}",
        seen.join("\n")
    );
}

fn signal(child: &Child, signal: Signal) {
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(child.id() as i32), signal)
        .unwrap_or_else(|e| panic!("cannot signal rig: {e}"));
}

/// The rest of the output and the exit status, failing the test if it takes over `within`.
fn finish(
    mut child: Child,
    lines: Lines<BufReader<ChildStdout>>,
    within: Duration,
) -> (std::process::ExitStatus, String) {
    let started = Instant::now();
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let status = child.wait().unwrap_or_else(|e| panic!("{e}"));
    assert!(
        started.elapsed() < within,
        "the command took {:?} to end after the signal",
        started.elapsed()
    );
    (status, rest.join("\n"))
}

/// The count in the capture summary's "  frame-sets N (M partial)" line.
fn summary_frame_sets(text: &str) -> u64 {
    text.lines()
        .find_map(|l| l.trim_start().strip_prefix("frame-sets "))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no frame-set count in the summary: {text}"))
}

const MOCAP: [&str; 7] = [
    "--sim",
    "--cameras",
    "2",
    "--fps",
    "30",
    "--progress",
    "--min-free-mb=0",
];

fn record_mocap<'a>(out: &'a str, name: &'a str, seconds: &'a str) -> Vec<&'a str> {
    let mut args = vec![
        "record",
        "mocap",
        "--out",
        out,
        "--name",
        name,
        "--seconds",
        seconds,
    ];
    args.extend(MOCAP);
    args
}

fn frames_that_decode(path: &Path) -> u64 {
    let mut n = 0;
    let _ = episode::for_each_frame(path, |_| {
        n += 1;
        Ok(())
    });
    n
}

#[test]
fn ctrl_c_finishes_a_mocap_recording_and_loses_no_frame_set() {
    for (name, sig) in [("sigint", Signal::SIGINT), ("sigterm", Signal::SIGTERM)] {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let out = root.path().to_string_lossy().into_owned();
        let (child, mut lines) = spawn(
            &record_mocap(&out, name, "120"),
            &root.path().join("stderr"),
        );
        let (announced, _) = until_frame_set(&mut lines, 20);
        signal(&child, sig);
        let (status, text) = finish(child, lines, Duration::from_secs(60));
        let stderr = std::fs::read_to_string(root.path().join("stderr")).unwrap_or_default();
        assert!(status.success(), "{sig}: {status:?}: {text}\n{stderr}");
        assert!(text.contains("stopped by a signal"), "{sig}: {text}");
        let in_summary = summary_frame_sets(&text);
        let episode = Episode::load(&root.path().join(name))
            .unwrap_or_else(|e| panic!("{sig}: the episode after the signal: {e}"));
        assert_eq!(episode.meta.status, EpisodeStatus::Complete);
        assert!(
            episode.meta.notes.iter().any(|n| n.contains("stopped")),
            "{:?}",
            episode.meta.notes
        );
        let in_log = episode.frame_sets.len() as u64;
        println!(
            "{sig}: frame-set {announced} announced before the signal; summary {in_summary}, log {in_log}: {} lost",
            in_summary.abs_diff(in_log)
        );
        assert_eq!(in_log, in_summary, "{sig}: frame-sets lost");
        assert_eq!(episode.meta.frame_sets, in_log);
        assert!(in_log >= announced);
    }
}

#[test]
fn ctrl_c_ends_a_capture_with_its_summary() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let (child, mut lines) = spawn(
        &["capture", "--sim", "--cameras", "2", "--seconds", "600"],
        &root.path().join("stderr"),
    );
    let first = lines.next().and_then(Result::ok).unwrap_or_default();
    assert!(first.starts_with("capturing: "), "{first}");
    signal(&child, Signal::SIGINT);
    let (status, text) = finish(child, lines, Duration::from_secs(60));
    assert!(status.success(), "{status:?}: {text}");
    assert!(text.contains("stopped by a signal after"), "{text}");
    assert!(text.contains("capture: "), "{text}");
}

#[test]
fn ctrl_c_finishes_a_teleop_recording() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let out = root.path().to_string_lossy().into_owned();
    let (child, mut lines) = spawn(
        &[
            "record",
            "teleop",
            "--sim",
            "--out",
            &out,
            "--name",
            "teleop",
            "--cameras",
            "1",
            "--width",
            "320",
            "--height",
            "240",
            "--fps",
            "10",
            "--seconds",
            "60",
            "--progress",
        ],
        &root.path().join("stderr"),
    );
    let (announced, _) = until_frame_set(&mut lines, 5);
    signal(&child, Signal::SIGINT);
    let (status, text) = finish(child, lines, Duration::from_secs(60));
    let stderr = std::fs::read_to_string(root.path().join("stderr")).unwrap_or_default();
    assert!(status.success(), "{status:?}: {text}\n{stderr}");
    let episode =
        Episode::load(&root.path().join("teleop")).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(episode.meta.status, EpisodeStatus::Complete);
    let in_log = episode.frame_sets.len() as u64;
    assert_eq!(in_log, summary_frame_sets(&text), "{text}");
    assert!(in_log >= announced);
}

#[test]
fn ctrl_c_stops_a_recorded_replay_and_keeps_its_episode() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let trajectory =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/trajectories/demo_grasp_r.json");
    let dir = root.path().join("replays");
    let (child, lines) = spawn(
        &[
            "replay",
            &trajectory.to_string_lossy(),
            "--sim",
            "--record",
            &dir.to_string_lossy(),
            "--name",
            "interrupted",
        ],
        &root.path().join("stderr"),
    );
    // The signal is watched before the replay streams; its records reach the log's file within
    // a flush (200 ms) of arriving.
    let log = dir.join("interrupted").join(episode::LOG);
    let deadline = Instant::now() + Duration::from_secs(60);
    let initial = loop {
        if let Ok(m) = std::fs::metadata(&log) {
            break m.len();
        }
        assert!(Instant::now() < deadline, "the replay did not start");
        std::thread::sleep(Duration::from_millis(10));
    };
    while std::fs::metadata(&log).map_or(0, |m| m.len()) <= initial {
        assert!(Instant::now() < deadline, "the replay recorded nothing");
        std::thread::sleep(Duration::from_millis(10));
    }
    signal(&child, Signal::SIGINT);
    let (_status, text) = finish(child, lines, Duration::from_secs(30));
    assert!(text.contains("recorded the replay as episode"), "{text}");
    let episode = Episode::load(&dir.join("interrupted")).unwrap_or_else(|e| panic!("{e}\n{text}"));
    // Interrupted by the e-stop before its end, or done before the signal took: either way the
    // episode is finished and whole.
    assert_ne!(episode.meta.status, EpisodeStatus::Recording);
    if episode.meta.status == EpisodeStatus::Stopped {
        assert!(
            episode.meta.notes.iter().any(|n| n.contains("stopped")),
            "{:?}",
            episode.meta.notes
        );
    }
}

/// The stock Python `mcap` reader, in a virtualenv of its own next to the test binaries.
fn python_with_mcap() -> PathBuf {
    // Tests run on threads: one makes the virtualenv while the others wait.
    static MAKING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _making = MAKING
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let exe = std::env::current_exe().unwrap_or_else(|e| panic!("{e}"));
    let profile = exe
        .parent()
        .and_then(Path::parent)
        .unwrap_or_else(|| panic!("unexpected test binary location {}", exe.display()));
    let venv = profile.join("python").join("mcap");
    let python = venv.join("bin").join("python");
    let marker = venv.join(".installed");
    let requirement = "mcap";
    if std::fs::read_to_string(&marker).is_ok_and(|r| r == requirement) {
        return python;
    }
    for (program, args) in [
        (
            PathBuf::from("python3"),
            vec!["-m".into(), "venv".into(), "--clear".into(), venv.clone()],
        ),
        (
            python.clone(),
            vec![
                "-m".into(),
                "pip".into(),
                "install".into(),
                "--quiet".into(),
                requirement.into(),
            ],
        ),
    ] {
        let output = Command::new(&program)
            .args(&args)
            .output()
            .unwrap_or_else(|e| panic!("{}: {e}", program.display()));
        assert!(
            output.status.success(),
            "{} {args:?}: {}",
            program.display(),
            String::from_utf8_lossy(&output.stderr)
        );
    }
    std::fs::write(&marker, requirement).unwrap_or_else(|e| panic!("{e}"));
    python
}

/// Frame-sets the stock reader reads from a log, failing the test if it raises.
fn stock_reader_frame_sets(log: &Path) -> u64 {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/read_mcap_log.py");
    let output = Command::new(python_with_mcap())
        .arg(script)
        .arg(log)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python: {e}"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "the stock MCAP reader on {}: {stdout}{}",
        log.display(),
        String::from_utf8_lossy(&output.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    summary["frame_sets"]
        .as_u64()
        .unwrap_or_else(|| panic!("{summary}"))
}

#[test]
fn a_killed_recorders_log_reads_in_the_stock_mcap_reader() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let out = root.path().to_string_lossy().into_owned();
    let (mut child, mut lines) = spawn(
        &record_mocap(&out, "killed", "120"),
        &root.path().join("stderr"),
    );
    let (announced, _) = until_frame_set(&mut lines, 75);
    child.kill().unwrap_or_else(|e| panic!("{e}")); // SIGKILL
    let _ = child.wait();
    let dir = root.path().join("killed");
    assert_eq!(
        EpisodeMeta::load(&dir)
            .unwrap_or_else(|e| panic!("{e}"))
            .status,
        EpisodeStatus::Recording
    );
    let log = dir.join(episode::LOG);
    let stock = stock_reader_frame_sets(&log);
    let ours = Episode::load_with(&dir, Damaged::Accept)
        .unwrap_or_else(|e| panic!("{e}"))
        .frame_sets
        .len() as u64;
    println!(
        "kill -9 after frame-set {announced}: the stock reader reads {stock} frame-sets ({} lost, at 30 Hz)",
        announced.saturating_sub(stock)
    );
    assert_eq!(stock, ours);
    // At most one second (30 frame-sets at 30 Hz) of what was announced is lost.
    assert!(
        stock + 30 >= announced && stock > 0,
        "{stock} of {announced}"
    );
    // And a finished log reads as well (with its summary).
    let whole = rig(&record_mocap(&out, "whole", "0.5"));
    assert!(
        whole.status.success(),
        "{}",
        String::from_utf8_lossy(&whole.stderr)
    );
    let whole_dir = root.path().join("whole");
    let frame_sets = Episode::load(&whole_dir)
        .unwrap_or_else(|e| panic!("{e}"))
        .frame_sets
        .len() as u64;
    assert_eq!(
        stock_reader_frame_sets(&whole_dir.join(episode::LOG)),
        frame_sets
    );
}

#[test]
fn a_damaged_log_is_refused_unless_accepted() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let out = root.path().to_string_lossy().into_owned();
    let recorded = rig(&record_mocap(&out, "damaged", "3"));
    assert!(
        recorded.status.success(),
        "{}",
        String::from_utf8_lossy(&recorded.stderr)
    );
    let dir = root.path().join("damaged");
    let whole = Episode::load(&dir).unwrap_or_else(|e| panic!("{e}"));
    let total = whole.frame_sets.len();
    let log = dir.join(episode::LOG);
    let length = std::fs::metadata(&log).map_or(0, |m| m.len());
    std::fs::OpenOptions::new()
        .write(true)
        .open(&log)
        .and_then(|f| f.set_len(length / 2))
        .unwrap_or_else(|e| panic!("cut: {e}"));
    let episode = dir.to_string_lossy().into_owned();
    let arrays = root.path().join("arrays").to_string_lossy().into_owned();
    let trajectory = root.path().join("r.json").to_string_lossy().into_owned();
    let evaluation = root.path().join("eval").to_string_lossy().into_owned();
    let refused: [Vec<&str>; 3] = [
        vec!["export", "trajectories", &episode, "--out", &arrays],
        vec![
            "retarget",
            "--method",
            "fingertip",
            &episode,
            "--out",
            &trajectory,
        ],
        vec![
            "eval",
            "--task",
            "bottle",
            "--method",
            "fingertip",
            "--episodes",
            &episode,
            "--out",
            &evaluation,
        ],
    ];
    for args in &refused {
        let output = rig(args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{args:?} read a damaged log");
        assert!(
            stderr.contains(&*log.to_string_lossy()),
            "{args:?}: {stderr}"
        );
        assert!(
            stderr.contains(&format!("of its {total} frame-sets read")),
            "{args:?}: {stderr}"
        );
        assert!(stderr.contains("--accept-damaged"), "{args:?}: {stderr}");
    }
    for args in &refused[..2] {
        let mut accepting = args.clone();
        accepting.push("--accept-damaged");
        let output = rig(&accepting);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{accepting:?}: {stderr}");
        assert!(stderr.contains("lost"), "{accepting:?}: {stderr}");
        println!(
            "{}: {}",
            args[0],
            stderr
                .lines()
                .find(|l| l.contains("lost"))
                .unwrap_or_default()
        );
    }
}

#[test]
fn a_damaged_sibling_episode_does_not_block_recording() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let broken = root.path().join("broken");
    std::fs::create_dir(&broken).unwrap_or_else(|e| panic!("{e}"));
    let meta = broken.join(episode::META);
    std::fs::write(&meta, "{\"name\": \"broken\", \"kind\"").unwrap_or_else(|e| panic!("{e}"));
    let out = root.path().to_string_lossy().into_owned();
    let output = rig(&record_mocap(&out, "next", "0.2"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        stdout.contains("warning") && stdout.contains(&*meta.to_string_lossy()),
        "{stdout}"
    );
    assert_eq!(
        std::fs::read_to_string(&meta).unwrap_or_default(),
        "{\"name\": \"broken\", \"kind\""
    );
    Episode::load(&root.path().join("next")).unwrap_or_else(|e| panic!("{e}"));
}

/// A small tmpfs, unmounted when dropped (also when the test fails).
struct SmallDisk {
    path: PathBuf,
}

impl SmallDisk {
    /// `None` (with a message) where the machine does not allow one (not root, no tmpfs).
    fn mount(path: &Path, size: &str) -> Option<Self> {
        std::fs::create_dir_all(path).unwrap_or_else(|e| panic!("{e}"));
        let output = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(path)
            .output();
        match output {
            Ok(o) if o.status.success() => Some(Self {
                path: path.to_owned(),
            }),
            Ok(o) => {
                println!(
                    "skipped: cannot mount a tmpfs here ({})",
                    String::from_utf8_lossy(&o.stderr).trim()
                );
                None
            }
            Err(e) => {
                println!("skipped: cannot run mount ({e})");
                None
            }
        }
    }

    fn resize(&self, size: &str) {
        let output = Command::new("mount")
            .args(["-o", &format!("remount,size={size}")])
            .arg(&self.path)
            .output()
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
    }

    /// Fills what is left of it.
    fn fill(&self) -> PathBuf {
        use std::io::Write;
        let filler = self.path.join("filler");
        let mut file = std::fs::File::create(&filler).unwrap_or_else(|e| panic!("{e}"));
        let block = vec![0u8; 4096];
        while file.write_all(&block).is_ok() {}
        let _ = file.flush();
        filler
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.path).output();
    }
}

#[test]
fn a_full_disk_keeps_what_was_recorded_and_recovery_replaces_nothing_with_less() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let Some(disk) = SmallDisk::mount(&root.path().join("disk"), "3m") else {
        return;
    };
    let out = disk.path.to_string_lossy().into_owned();
    // Recording until the disk is full: the recorder stops by itself, says why, and keeps what
    // was written.
    let started = Instant::now();
    let output = rig(&record_mocap(&out, "full", "60"));
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!(
        "recording onto a full disk ended after {:.1} s: {}",
        started.elapsed().as_secs_f64(),
        stderr.lines().last().unwrap_or_default()
    );
    assert!(!output.status.success(), "{stderr}");
    assert!(stderr.contains("No space left"), "{stderr}");
    let dir = disk.path.join("full");
    let meta = EpisodeMeta::load(&dir).unwrap_or_else(|e| panic!("{e}"));
    assert_ne!(meta.status, EpisodeStatus::Complete);
    let kept = Episode::load_with(&dir, Damaged::Accept)
        .unwrap_or_else(|e| panic!("{e}"))
        .frame_sets
        .len();
    assert!(kept > 0, "nothing kept");
    // What was kept is a log the stock reader reads, as far as the last flush before the disk
    // filled.
    assert_eq!(
        stock_reader_frame_sets(&dir.join(episode::LOG)) as usize,
        kept
    );
    let video = video_path(&dir, "cam00");
    let frames = frames_that_decode(&video);
    let video_bytes = std::fs::read(&video).unwrap_or_default();
    let log_bytes = std::fs::read(dir.join(episode::LOG)).unwrap_or_default();
    println!(
        "kept on the full disk: {kept} frame-sets, cam00 {frames} frames ({:?})",
        meta.status
    );

    // Recovery on the still full disk must not replace anything with less.
    let filler = disk.fill();
    let output = rig(&record_mocap(&out, "next", "0.2"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    println!(
        "recovery on the full disk said: {}",
        text.lines()
            .filter(|l| l.contains("warning") || l.contains("not recovered"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    let after = EpisodeMeta::load(&dir).unwrap_or_else(|e| panic!("{e}"));
    if meta.status == EpisodeStatus::Recording {
        assert!(text.contains("not recovered"), "{text}");
        assert_eq!(after.status, EpisodeStatus::Recording, "{text}");
    }
    assert_eq!(std::fs::read(&video).unwrap_or_default(), video_bytes);
    assert_eq!(
        std::fs::read(dir.join(episode::LOG)).unwrap_or_default(),
        log_bytes
    );
    assert!(!dir.join("cam00.recovered.avi").exists());
    assert!(!dir.join("log.mcap.recovered").exists());

    // With room again, it is recovered, keeping every frame-set and frame.
    std::fs::remove_file(&filler).unwrap_or_else(|e| panic!("{e}"));
    let _ = std::fs::remove_dir_all(disk.path.join("next"));
    disk.resize("64m");
    let output = rig(&record_mocap(&out, "third", "0.2"));
    assert!(
        output.status.success(),
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    let episode = Episode::load(&dir).unwrap_or_else(|e| panic!("{e}"));
    if meta.status == EpisodeStatus::Recording {
        assert_eq!(episode.meta.status, EpisodeStatus::Recovered);
    }
    assert_eq!(episode.frame_sets.len(), kept);
    assert!(frames_that_decode(&video) >= frames);
}
