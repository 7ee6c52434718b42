//! The command line's habits: every option described, examples in the main commands' help,
//! shell completions and a man page, the log level from `RUST_LOG` / `RIG_LOG`, `NO_COLOR`, and
//! a clear error (not a panic) where `--console` has no terminal.

use clap::{CommandFactory, Parser};
use rig::cli::Cli;

/// Every argument of every (sub)command, as `rig sub sub --long` (or `<NAME>` for a positional),
/// and whether it has a description; clap's own help and version are left out.
fn arguments(command: &clap::Command, path: &str, found: &mut Vec<(String, bool)>) {
    for arg in command.get_arguments() {
        let id = arg.get_id().as_str();
        if id == "help" || id == "version" {
            continue;
        }
        let name = arg
            .get_long()
            .map(|l| format!("--{l}"))
            .unwrap_or_else(|| format!("<{}>", id.to_uppercase()));
        let described = arg.get_help().is_some() || arg.get_long_help().is_some();
        found.push((format!("{path} {name}"), described));
    }
    for sub in command.get_subcommands() {
        if sub.get_name() == "help" {
            continue;
        }
        arguments(sub, &format!("{path} {}", sub.get_name()), found);
    }
}

#[test]
fn every_option_and_argument_is_described() {
    let mut found = Vec::new();
    arguments(&Cli::command(), "rig", &mut found);
    let missing: Vec<&str> = found
        .iter()
        .filter(|(_, described)| !described)
        .map(|(name, _)| name.as_str())
        .collect();
    eprintln!(
        "{} of {} options and arguments described",
        found.len() - missing.len(),
        found.len()
    );
    assert!(
        found.len() > 150,
        "the walk found only {} arguments",
        found.len()
    );
    assert!(
        missing.is_empty(),
        "{} of {} arguments have no description:\n{}",
        missing.len(),
        found.len(),
        missing.join("\n")
    );
}

/// Every command in the tree, with its path (`rig record mocap`).
fn commands(command: &clap::Command, path: &str, found: &mut Vec<(String, clap::Command)>) {
    found.push((path.to_owned(), command.clone()));
    for sub in command.get_subcommands() {
        if sub.get_name() != "help" {
            commands(sub, &format!("{path} {}", sub.get_name()), found);
        }
    }
}

/// The example command lines (`rig …`) after a command's options, up to a pipe or redirection.
fn examples(command: &clap::Command) -> Vec<Vec<String>> {
    let text = command
        .get_after_help()
        .map(|t| t.to_string())
        .unwrap_or_default();
    text.lines()
        .map(str::trim)
        .filter(|line| line.starts_with("rig "))
        .map(|line| {
            line.split_whitespace()
                .take_while(|word| !matches!(*word, "|" | ">" | "&&"))
                .map(str::to_owned)
                .collect()
        })
        .collect()
}

#[test]
fn the_main_commands_show_examples_that_parse() {
    let mut all = Vec::new();
    commands(&Cli::command(), "rig", &mut all);
    let mut with_examples = Vec::new();
    for (path, command) in &all {
        let lines = examples(command);
        for line in &lines {
            if let Err(e) = Cli::try_parse_from(line) {
                panic!(
                    "{path}: the example `{}` does not parse: {e}",
                    line.join(" ")
                );
            }
            // Each example runs the command it is shown under (or one below it).
            assert!(
                line.join(" ").starts_with(path.as_str()) || path == "rig",
                "{path}: the example `{}` is another command's",
                line.join(" ")
            );
        }
        if !lines.is_empty() {
            with_examples.push(path.as_str());
        }
    }
    for main in [
        "rig",
        "rig demo",
        "rig record mocap",
        "rig record teleop",
        "rig capture",
        "rig calibrate intrinsics",
        "rig calibrate cameras",
        "rig calibrate register",
        "rig eval",
        "rig replay",
        "rig export",
        "rig simulate demos",
        "rig train regressor",
        "rig train manifold-oh",
        "rig train manifold-ohr",
        "rig completions",
        "rig man",
    ] {
        assert!(
            with_examples.contains(&main),
            "`{main} --help` shows no examples"
        );
    }
}

/// What `rig ARGS` prints, run with `env` added and stdin and stdout not a terminal.
fn rig(args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_rig"));
    command
        .args(args)
        .env_remove("RUST_LOG")
        .env_remove("RIG_LOG")
        .env_remove("NO_COLOR")
        .stdin(std::process::Stdio::null());
    for (key, value) in env {
        command.env(key, value);
    }
    match command.output() {
        Ok(output) => output,
        Err(e) => panic!("cannot run rig: {e}"),
    }
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn the_bash_completion_loads_and_the_others_generate() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    for shell in ["bash", "zsh", "fish", "elvish", "powershell"] {
        let output = rig(&["completions", shell], &[]);
        assert!(output.status.success(), "{shell}: {}", text(&output.stderr));
        let script = text(&output.stdout);
        assert!(
            script.contains("record") && script.contains("console"),
            "{shell}: the script lacks the commands and options"
        );
        std::fs::write(dir.path().join(shell), &output.stdout)
            .unwrap_or_else(|e| panic!("write: {e}"));
    }
    let script = dir.path().join("bash");
    let loaded = std::process::Command::new("bash")
        .arg("-c")
        .arg(format!("source {}; complete -p rig", script.display()))
        .output()
        .unwrap_or_else(|e| panic!("cannot run bash: {e}"));
    assert!(loaded.status.success(), "{}", text(&loaded.stderr));
    let registered = text(&loaded.stdout);
    assert!(
        registered.contains("complete") && registered.trim_end().ends_with(" rig"),
        "bash registered no completion for rig: {registered}"
    );
    // bash's completion of `rig record m<TAB>` through the loaded function.
    let completed = std::process::Command::new("bash")
        .arg("-c")
        .arg(format!(
            "source {}; COMP_WORDS=(rig record m); COMP_CWORD=2; COMP_LINE='rig record m'; \
             COMP_POINT=${{#COMP_LINE}}; _rig rig m record; printf '%s\\n' \"${{COMPREPLY[@]}}\"",
            script.display()
        ))
        .output()
        .unwrap_or_else(|e| panic!("cannot run bash: {e}"));
    assert_eq!(
        text(&completed.stdout).trim(),
        "mocap",
        "{}",
        text(&completed.stderr)
    );
}

#[test]
fn the_man_pages_generate_and_render() {
    let output = rig(&["man"], &[]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let page = text(&output.stdout);
    assert!(
        page.starts_with(".ie \\n(.g .ds Aq") || page.contains(".TH rig"),
        "{page}"
    );
    assert!(page.contains(".TH rig 1"), "no roff title: {page}");
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let pages = dir.path().join("man1");
    let written = rig(&["man", "--out", &pages.to_string_lossy()], &[]);
    assert!(written.status.success(), "{}", text(&written.stderr));
    for name in [
        "rig.1",
        "rig-record-mocap.1",
        "rig-export-lerobot.1",
        "rig-calibrate-cameras.1",
    ] {
        assert!(pages.join(name).is_file(), "{name} was not written");
    }
    let record = std::fs::read_to_string(pages.join("rig-record-mocap.1"))
        .unwrap_or_else(|e| panic!("read: {e}"));
    assert!(record.contains("console"), "the page lacks --console");
    // Rendered as a user reads it, where man is installed.
    let Ok(rendered) = std::process::Command::new("man")
        .args(["-l", "-P", "cat"])
        .arg(pages.join("rig-record-mocap.1"))
        .env("MANWIDTH", "100")
        .output()
    else {
        eprintln!("man is not installed: the roff header was checked only");
        return;
    };
    let shown = text(&rendered.stdout);
    assert!(rendered.status.success(), "{}", text(&rendered.stderr));
    assert!(
        shown.contains("NAME") && shown.contains("rig-record-mocap") && shown.contains("--console"),
        "{shown}"
    );
}

#[test]
fn rust_log_is_honoured_and_rig_log_wins() {
    // A filter that does not parse is named in a warning: the variable was read.
    let bad = rig(
        &["completions", "bash"],
        &[("RUST_LOG", "capture=notalevel")],
    );
    assert!(bad.status.success());
    let warned = text(&bad.stderr);
    assert!(
        warned.contains("RUST_LOG=\"capture=notalevel\""),
        "{warned}"
    );
    // RIG_LOG wins: RUST_LOG's bad value is not even looked at.
    let both = rig(
        &["completions", "bash"],
        &[("RUST_LOG", "capture=notalevel"), ("RIG_LOG", "warn")],
    );
    assert_eq!(text(&both.stderr), "", "RIG_LOG did not win over RUST_LOG");
    let rig_bad = rig(
        &["completions", "bash"],
        &[("RUST_LOG", "warn"), ("RIG_LOG", "capture=notalevel")],
    );
    assert!(
        text(&rig_bad.stderr).contains("RIG_LOG="),
        "{}",
        text(&rig_bad.stderr)
    );
}

/// `rig ARGS` with stderr on a pseudo-terminal (as in an interactive shell): what it printed there.
fn stderr_on_a_terminal(args: &[&str], env: &[(&str, &str)]) -> String {
    use std::io::Read;
    let pty = nix::pty::openpty(None, None).unwrap_or_else(|e| panic!("openpty: {e}"));
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_rig"));
    command
        .args(args)
        .env_remove("RUST_LOG")
        .env_remove("RIG_LOG")
        .env_remove("NO_COLOR")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::from(std::fs::File::from(pty.slave)));
    for (key, value) in env {
        command.env(key, value);
    }
    let status = command
        .status()
        .unwrap_or_else(|e| panic!("cannot run rig: {e}"));
    assert!(status.success());
    // The command holds the parent's copy of the slave: without it the master reads to EIO.
    drop(command);
    let mut master = std::fs::File::from(pty.master);
    let mut bytes = Vec::new();
    let mut chunk = [0u8; 4096];
    while let Ok(n) = master.read(&mut chunk) {
        if n == 0 {
            break;
        }
        bytes.extend_from_slice(&chunk[..n]);
    }
    text(&bytes)
}

#[test]
fn no_color_takes_the_colour_out_of_the_log_lines() {
    let bad = ("RUST_LOG", "capture=notalevel");
    let coloured = stderr_on_a_terminal(&["completions", "bash"], &[bad]);
    assert!(coloured.contains("RUST_LOG="), "{coloured:?}");
    assert!(
        coloured.contains("\u{1b}["),
        "no colour on a terminal: {coloured:?}"
    );
    let plain = stderr_on_a_terminal(&["completions", "bash"], &[bad, ("NO_COLOR", "1")]);
    assert!(plain.contains("RUST_LOG="), "{plain:?}");
    assert!(
        !plain.contains('\u{1b}'),
        "NO_COLOR=1 and still colour: {plain:?}"
    );
    // An empty NO_COLOR does not count (no-color.org).
    let empty = stderr_on_a_terminal(&["completions", "bash"], &[bad, ("NO_COLOR", "")]);
    assert!(empty.contains("\u{1b}["), "{empty:?}");
}

#[test]
fn console_without_a_terminal_is_refused_before_any_episode() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let out = dir.path().join("episodes");
    let output = rig(
        &[
            "record",
            "mocap",
            "--sim",
            "--console",
            "--cameras",
            "1",
            "--seconds",
            "1",
            "--out",
            &out.to_string_lossy(),
            "--name",
            "no-tty",
        ],
        &[],
    );
    let stderr = text(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--console needs a terminal") && stderr.contains("stdin and stdout"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!out.join("no-tty").exists(), "an episode was created");
}

/// An evaluated episode with a smooth target and measured path, for the plot.
fn plotted_episode(name: &str, phase: f64) -> experiments::eval::EpisodeResult {
    let path = |k: usize, lag: f64| {
        let t = k as f64 / 30.0 - lag;
        [
            0.4 + 0.1 * (t + phase).sin(),
            -0.05 * (t * 0.7).cos(),
            0.76 + 0.12 * (t / 4.0).min(1.0),
        ]
    };
    experiments::eval::EpisodeResult {
        episode: name.to_owned(),
        frames: 240,
        failure: None,
        outcome: None,
        success: phase < 1.0,
        paper_success: phase < 1.0,
        com_error: 0.01,
        orientation_error: 0.1,
        tcdm_success: 1.0,
        tcdm_frobenius: 0.1,
        target: (0..240).map(|k| path(k, 0.0)).collect(),
        measured: (0..240).map(|k| path(k, 0.2)).collect(),
        fps: 30.0,
        speed: 1.0,
        world_rate: 1.0,
        palm_error: 0.01,
        place_error: 0.01,
        lost_messages: 0,
        diagnosis: None,
    }
}

/// The eval plot, with its relabelled y axes ("position x, m": plotters' TrueType renderer cut
/// the hook of the "j" in "object"), renders to a PNG. Whether a label is clipped was checked by
/// eye (`RIG_KEEP_PLOT=FILE` keeps the image); this test does not look at the pixels.
#[test]
fn the_eval_plot_renders() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let path = dir.path().join("bottle-fingertip.png");
    let results = [
        plotted_episode("bottle-mocap-0", 0.0),
        plotted_episode("bottle-mocap-1", 2.0),
    ];
    experiments::eval::plot(&results, "bottle: fingertip", &path)
        .unwrap_or_else(|e| panic!("plot: {e}"));
    if let Ok(keep) = std::env::var("RIG_KEEP_PLOT") {
        let _ = std::fs::copy(&path, keep);
    }
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("read the plot: {e}"));
    assert_eq!(&bytes[1..4], b"PNG");
}

#[test]
fn record_json_prints_a_summary_on_stdout_and_the_rest_on_stderr() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let out = dir.path().join("episodes");
    let output = rig(
        &[
            "record",
            "mocap",
            "--sim",
            "--cameras",
            "2",
            "--seconds",
            "1",
            "--out",
            &out.to_string_lossy(),
            "--name",
            "scripted",
            "--json",
        ],
        &[],
    );
    assert!(output.status.success(), "{}", text(&output.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&output.stdout)
        .unwrap_or_else(|e| panic!("stdout is not JSON ({e}): {}", text(&output.stdout)));
    assert_eq!(summary["name"], "scripted");
    assert_eq!(summary["frame_sets"], 30, "{summary}");
    assert_eq!(summary["stopped_early"], serde_json::Value::Null);
    assert_eq!(summary["meta"]["status"], "complete", "{summary}");
    assert_eq!(
        summary["episode"].as_str().map(std::path::PathBuf::from),
        Some(out.join("scripted"))
    );
    let human = text(&output.stderr);
    assert!(
        human.contains("recording scripted into") && human.contains("frame-set 30 / 30"),
        "{human}"
    );
    // The export and a capture say what they did in JSON too.
    let exported = dir.path().join("trajectories");
    let export = rig(
        &[
            "export",
            "trajectories",
            &out.to_string_lossy(),
            "--out",
            &exported.to_string_lossy(),
            "--json",
        ],
        &[],
    );
    assert!(export.status.success(), "{}", text(&export.stderr));
    let index: serde_json::Value = serde_json::from_slice(&export.stdout)
        .unwrap_or_else(|e| panic!("export: stdout is not JSON ({e}): {}", text(&export.stdout)));
    assert_eq!(index["index"]["episodes"][0]["frames"], 30, "{index}");
    let capture = rig(
        &[
            "capture",
            "--sim",
            "--cameras",
            "2",
            "--seconds",
            "1",
            "--json",
        ],
        &[],
    );
    assert!(capture.status.success(), "{}", text(&capture.stderr));
    let captured: serde_json::Value = serde_json::from_slice(&capture.stdout).unwrap_or_else(|e| {
        panic!(
            "capture: stdout is not JSON ({e}): {}",
            text(&capture.stdout)
        )
    });
    assert_eq!(captured["frame_sets"], 30, "{captured}");
    assert_eq!(captured["objects"][0]["name"], "bottle", "{captured}");
    // --console and --json do not go together.
    let both = rig(
        &[
            "record",
            "mocap",
            "--sim",
            "--console",
            "--json",
            "--out",
            &out.to_string_lossy(),
        ],
        &[],
    );
    assert_eq!(both.status.code(), Some(2));
    assert!(
        text(&both.stderr).contains("cannot be used with"),
        "{}",
        text(&both.stderr)
    );
}
