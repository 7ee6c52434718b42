//! `rig bench teleop`: the teleop loop on the simulated rig alone, then while the capture
//! records the simulated cameras ([`simrig::bench`]), the medians side by side. `rig bench
//! retarget`: the hand retargeters on a smooth and a noisy human hand sequence
//! ([`retarget::smoothness`]). `rig bench video`: the recording codecs ([`simrig::video_bench`]).
//! `rig bench capture`: the capture replaying recorded videos ([`simrig::capture_bench`]).
//! `rig bench calibration`: the rig calibration against a rendering's truth
//! ([`simrig::calibration_bench`]).

use std::io::Write;

use anyhow::Context;
use std::time::Duration;

use simrig::bench::{BenchTable, LoopFigures};

use clap::ValueEnum;
use retarget::hand::{HandShape, HumanHand};
use retarget::robots::{AllegroHand, HandSide};
use retarget::smoothness::{self, SEQUENCE_RATE_HZ};

use crate::cli::{
    BenchCalibrationArgs, BenchCaptureArgs, BenchRetargetArgs, BenchTeleopArgs, BenchVideoArgs,
    MappingArg,
};
use crate::cli_values::RetargeterArg;

pub fn teleop(args: &BenchTeleopArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let duration = crate::commands::teleop::run_duration(args.seconds)?;
    let root = match &args.keep {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("rig-bench-teleop-{}", std::process::id())),
    };
    std::fs::create_dir_all(&root)?;
    writeln!(
        out,
        "rig bench teleop: {} s of teleop on the simulated rig, {} runs alone and {} while {} cameras ({}×{} at {} Hz) record; {} cores",
        args.seconds,
        args.runs,
        args.runs,
        args.cameras.cameras,
        args.cameras.width,
        args.cameras.height,
        args.cameras.fps,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    )?;
    let result = runs(args, duration, &root, out);
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
    let table = result?;
    writeln!(out, "{table}")?;
    Ok(())
}

/// The idle runs, then the loaded ones, each on a fresh simulated rig.
fn runs(
    args: &BenchTeleopArgs,
    duration: Duration,
    root: &std::path::Path,
    out: &mut dyn Write,
) -> anyhow::Result<BenchTable> {
    let mut table = BenchTable {
        idle: Vec::new(),
        loaded: Vec::new(),
    };
    for run in 1..=args.runs {
        let resolved = args.teleop.resolve(true, None, MappingArg::Relative)?;
        let figures = simrig::bench::idle(&resolved.config, &resolved.controls, duration)?;
        progress(out, "idle", run, &figures)?;
        table.idle.push(figures);
    }
    for run in 1..=args.runs {
        let plan = args.cameras.plan(args.seconds, "bottle")?;
        let frames = (plan.t_world_base(), plan.t_world_pelvis());
        let resolved = args
            .teleop
            .resolve(true, Some(frames), MappingArg::Absolute)?;
        let figures = simrig::bench::loaded(
            plan,
            &resolved.config,
            &resolved.controls,
            &root.join(format!("run{run}")),
        )?;
        progress(out, "loaded", run, &figures)?;
        table.loaded.push(figures);
    }
    Ok(table)
}

/// One run's line.
fn progress(out: &mut dyn Write, what: &str, run: u32, f: &LoopFigures) -> anyhow::Result<()> {
    writeln!(
        out,
        "  {what} run {run}: {} overruns, glove → servo p99 {:.2} ms, PD jitter p99 {:.2} ms, capture drops {}",
        f.arm_loop.overruns,
        f.teleop.arm_latency.p99_ms,
        f.pd_loop.jitter_p99.as_secs_f64() * 1e3,
        f.capture_drops
    )?;
    out.flush()?;
    Ok(())
}

pub fn retarget(args: &BenchRetargetArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let human = HumanHand::new(HandSide::Right, HandShape::default());
    let allegro = AllegroHand::builtin(HandSide::Right)?;
    let sequences = [
        ("smooth", smoothness::human_sequence(&human)),
        ("noisy", smoothness::noisy_human_sequence(&human)),
    ];
    writeln!(
        out,
        "{:<8} {:<20} {:>11} {:>9} {:>12} {:>13} {:>9} {:>9}",
        "sequence",
        "method",
        "|Δ²q| rad",
        "> v_max",
        "v max rad/s",
        "tip mean mm",
        "max mm",
        "µs/frame"
    )?;
    for (label, frames) in &sequences {
        for method in RetargeterArg::value_variants() {
            let config = method.config().with_frame_rate_hz(SEQUENCE_RATE_HZ);
            let mut r = config.build(allegro.clone())?;
            let m = smoothness::measure(r.as_mut(), frames, SEQUENCE_RATE_HZ, &allegro)?;
            writeln!(
                out,
                "{label:<8} {:<20} {:>11.3e} {:>9} {:>12.2} {:>13.2} {:>9.2} {:>9.1}",
                m.method,
                m.jitter_rad,
                m.steps_over_limit,
                m.max_joint_velocity,
                m.fingertip_error_mean_m * 1e3,
                m.fingertip_error_max_m * 1e3,
                m.us_per_frame
            )?;
        }
    }
    if let Some(dir) = &args.write_sequences {
        std::fs::create_dir_all(dir)?;
        for ((_, frames), name) in sequences
            .iter()
            .zip(["sequence.json", "sequence-noisy.json"])
        {
            let path = dir.join(name);
            let file = std::fs::File::create(&path)
                .with_context(|| format!("cannot create {}", path.display()))?;
            smoothness::write_sequence_json(file, frames, HandSide::Right, SEQUENCE_RATE_HZ)
                .with_context(|| format!("writing {}", path.display()))?;
            writeln!(out, "wrote {}", path.display())?;
        }
    }
    Ok(())
}

pub fn video(args: &BenchVideoArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    anyhow::ensure!(args.frames > 0, "--frames must be at least 1");
    anyhow::ensure!(
        args.width >= 16
            && args.height >= 16
            && args.width.is_multiple_of(2)
            && args.height.is_multiple_of(2),
        "--width {} and --height {} must be even and at least 16 px",
        args.width,
        args.height
    );
    anyhow::ensure!(
        args.fps.is_finite() && args.fps > 0.0,
        "--fps {} must be a positive rate",
        args.fps
    );
    let config = simrig::video_bench::VideoBenchConfig {
        frames: args.frames,
        width: args.width,
        height: args.height,
        fps: args.fps,
        codecs: if args.codec.is_empty() {
            episode::VideoCodec::ALL.to_vec()
        } else {
            args.codec.clone()
        },
    };
    let dir = std::env::temp_dir().join(format!("rig-bench-video-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let rows = simrig::video_bench::run(&config, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let rows = rows?;
    write!(out, "{}", simrig::video_bench::markdown(&config, &rows))?;
    Ok(())
}

pub fn capture(args: &BenchCaptureArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=100_000).contains(&args.frame_sets),
        "--frame-sets {} must be from 1 to 100000",
        args.frame_sets
    );
    anyhow::ensure!(
        (1..=100).contains(&args.runs),
        "--runs {} must be from 1 to 100",
        args.runs
    );
    anyhow::ensure!(
        !args.full_every.is_empty() && args.full_every.iter().all(|&n| (1..=300).contains(&n)),
        "--full-every {:?}: each from 1 (every frame searched whole) to 300",
        args.full_every
    );
    let config = simrig::capture_bench::CaptureBenchConfig {
        cameras: args.cameras,
        width: args.width,
        height: args.height,
        frame_sets: args.frame_sets,
        runs: args.runs,
        full_every: args.full_every.clone(),
        ..simrig::capture_bench::CaptureBenchConfig::default()
    };
    let dir = std::env::temp_dir().join(format!("rig-bench-capture-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    eprintln!(
        "filming {} cameras' videos ({} frame-sets) into {}",
        config.cameras,
        config.frame_sets,
        dir.display()
    );
    let rows = simrig::capture_bench::run(&config, &dir, &mut |full_every, k, run| {
        eprintln!(
            "  whole frame every {full_every}, run {}: {:.2} ms per camera frame, {:.1} frame-sets/s",
            k + 1,
            run.cpu_ms_per_frame,
            run.frame_sets_per_s
        );
    });
    let _ = std::fs::remove_dir_all(&dir);
    let rows = rows?;
    write!(out, "{}", simrig::capture_bench::markdown(&config, &rows))?;
    Ok(())
}

pub fn calibration(args: &BenchCalibrationArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=20).contains(&args.runs),
        "--runs {} must be from 1 to 20",
        args.runs
    );
    let defaults = simrig::calibration_bench::CalibrationBenchConfig::default();
    let config = simrig::calibration_bench::CalibrationBenchConfig {
        cameras: args.cameras,
        width: args.width,
        height: args.height,
        poses: args.poses,
        area: args.area.unwrap_or(defaults.area),
        max_height: args.max_height,
        runs: args.runs,
        intrinsics_views: args.intrinsics_views,
        seed: args.seed,
    };
    let dir = match &args.keep {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("rig-bench-calibration-{}", std::process::id())),
    };
    eprintln!(
        "rendering {} cameras' views of {} board poses into {}",
        config.cameras,
        config.poses,
        dir.display()
    );
    let bench = simrig::calibration_bench::run(&config, &dir, &mut |line| eprintln!("  {line}"));
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    write!(
        out,
        "{}",
        simrig::calibration_bench::markdown(&config, &bench?)
    )?;
    Ok(())
}
