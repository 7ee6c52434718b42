//! `rig record mocap` as an operator runs it on the simulated rig: a recorder killed with
//! SIGKILL mid-episode loses at most the last second, and the next start recovers the episode.

use std::io::{BufRead, BufReader};
use std::process::{Command, Output, Stdio};

use episode::{Episode, EpisodeStatus, video_path};

fn rig(args: &[&str]) -> Output {
    match Command::new(env!("CARGO_BIN_EXE_rig")).args(args).output() {
        Ok(output) => output,
        Err(e) => panic!("cannot run rig: {e}"),
    }
}

const SCENE: [&str; 6] = ["--sim", "--cameras", "4", "--fps", "30", "--progress"];

#[test]
fn a_recorder_killed_mid_episode_loses_at_most_the_last_second() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let out = root.path().to_string_lossy().into_owned();
    let mut child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args([
            "record",
            "mocap",
            "--out",
            &out,
            "--name",
            "killed",
            "--seconds",
            "60",
        ])
        .args(SCENE)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run rig: {e}"));
    let stdout = child.stdout.take().unwrap_or_else(|| panic!("no stdout"));
    // The recorder says each frame-set once it is in the log; kill it after the 75th.
    let mut announced = 0u64;
    for line in BufReader::new(stdout).lines() {
        let line = line.unwrap_or_else(|e| panic!("{e}"));
        if let Some(rest) = line.strip_prefix("frame-set ") {
            announced = rest
                .split_whitespace()
                .next()
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("a progress line without a count: {line}"));
            if announced >= 75 {
                break;
            }
        }
    }
    child
        .kill()
        .unwrap_or_else(|e| panic!("cannot kill the recorder: {e}")); // SIGKILL
    let _ = child.wait();
    assert!(announced >= 75, "the recorder ended before the kill");
    let dir = root.path().join("killed");
    let before = episode::EpisodeMeta::load(&dir).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(before.status, EpisodeStatus::Recording);

    // The next start recovers it before recording anew.
    let next = rig(&[
        "record",
        "mocap",
        "--out",
        &out,
        "--name",
        "next",
        "--seconds",
        "0.3",
        "--sim",
        "--cameras",
        "4",
    ]);
    let stdout = String::from_utf8_lossy(&next.stdout);
    assert!(
        next.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&next.stderr)
    );
    assert!(
        stdout.contains("recovered") && stdout.contains("killed"),
        "{stdout}"
    );

    let episode = Episode::load(&dir).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(episode.meta.status, EpisodeStatus::Recovered);
    let kept = episode.frame_sets.len() as u64;
    // At most one second (30 frame-sets) of what the recorder had announced is gone.
    assert!(
        kept + 30 >= announced && kept > 0,
        "kept {kept} of {announced} announced frame-sets"
    );
    // The log is complete again, in order, and every kept frame-set has its objects and hand.
    assert!(
        episode
            .frame_sets
            .windows(2)
            .all(|w| w[1].index == w[0].index + 1)
    );
    assert_eq!(episode.objects.len() as u64, kept);
    assert!(episode.hands.len() as u64 >= kept.saturating_sub(1));
    // Every video frame the kept log refers to decodes from the re-muxed video.
    for (c, camera) in episode.meta.cameras.iter().enumerate() {
        let frames = episode::read_video(&video_path(&dir, camera))
            .unwrap_or_else(|e| panic!("{e}"))
            .len() as u64;
        let referenced = episode
            .frame_sets
            .iter()
            .filter_map(|s| s.frames[c].as_ref())
            .map(|f| f.video_frame)
            .max()
            .unwrap_or(0);
        assert!(
            frames > referenced,
            "{camera}: {frames} frames, the log refers to {referenced}"
        );
        let present = episode
            .frame_sets
            .iter()
            .filter(|s| s.frames[c].is_some())
            .count() as u64;
        assert!(
            present + 30 >= kept,
            "{camera}: {present} of {kept} frame-sets"
        );
    }
    // Recovered once: a third start finds nothing to recover.
    let third = rig(&[
        "record",
        "mocap",
        "--out",
        &out,
        "--name",
        "third",
        "--seconds",
        "0.1",
        "--sim",
        "--cameras",
        "2",
    ]);
    assert!(!String::from_utf8_lossy(&third.stdout).contains("recovered"));
}

#[test]
fn an_unwritable_episode_directory_is_named() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let file = root.path().join("a-file");
    std::fs::write(&file, "not a directory").unwrap_or_else(|e| panic!("{e}"));
    let out = file.join("episodes");
    let output = rig(&[
        "record",
        "mocap",
        "--sim",
        "--out",
        &out.to_string_lossy(),
        "--seconds",
        "0.1",
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains(&*out.to_string_lossy()), "{stderr}");
}

#[test]
fn a_disk_without_room_refuses_to_start() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let output = rig(&[
        "record",
        "mocap",
        "--sim",
        "--out",
        &root.path().to_string_lossy(),
        "--seconds",
        "0.1",
        "--min-free-mb",
        "18446744073709",
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("MB free"), "{stderr}");
}
