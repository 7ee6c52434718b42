//! `rig demo`: the main job on the simulated rig, one step after another, each printing its
//! figures: the robot models' forward kinematics (xArm6, both Allegro hands), the human hand
//! model in its named postures, a demonstration's O / H / R records stacked into the learned
//! retargeter's time × channel matrices; the xArm6 driver and safety layer, the Allegro PD driver
//! and the glove stream, each against its device's emulator; teleoperation and replay on the
//! simulated rig; camera calibration and tracking with synthetic cameras; the live capture with
//! the trigger box emulator, recording a human demo and a robot teleop demo and exporting them as
//! a LeRobot dataset and as training arrays; and the physics world with a scripted task demo,
//! retargeted, replayed and evaluated.

use std::io::Write;

use anyhow::Context as _;

use crate::cli::DemoArgs;
use crate::cli_values::{MethodArg, RetargeterArg};

pub fn run(args: &DemoArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    // Models of the user's are checked before the first step, not after minutes of the others.
    if let Some(models) = &args.models {
        experiments::learned::Learned::new(models, Default::default())
            .model(sim::objects::ObjectKind::Bottle)
            .context(
                "rig demo --models: the physics world's learned replay needs the bottle's Ψ",
            )?;
    }
    writeln!(out, "rig demo: the simulated rig")?;
    writeln!(
        out,
        "Runs today: robot models and kinematics, the human hand model, the O / H / R records, the\nxArm6 driver and safety layer, the Allegro hand's PD driver and the glove stream, each against\nthe emulator of its device; teleoperation and replay; camera calibration and tracking with\nsynthetic cameras; the live capture pipeline with the trigger box emulator, recording episodes\nof a human demo and of a robot teleop demo and exporting them as a LeRobot dataset and as\ntraining arrays; the physics world with a scripted task demo, retargeted, replayed and\nevaluated.\n"
    )?;
    simrig::tour::arm_kinematics(out)?;
    simrig::tour::hand_kinematics(out)?;
    simrig::tour::human_hand(out)?;
    simrig::tour::demonstration(out)?;
    writeln!(out, "{}", simrig::tour::arm_on_the_emulator()?)?;
    writeln!(out, "{}", simrig::tour::hand_on_the_emulator()?)?;
    writeln!(out, "{}", simrig::tour::glove_stream()?)?;
    teleoperation(out)?;
    simrig::vision_tour::vision(out)?;
    record_and_export(args, out)?;
    physics_world(args, out)?;
    writeln!(out, "demo finished")?;
    Ok(())
}

/// Three seconds of teleoperation on the simulated rig: the glove emulator's scripted hand drives
/// the arm and the hand.
fn teleoperation(out: &mut dyn Write) -> anyhow::Result<()> {
    let rig = simrig::rig::SimRig::start()?;
    writeln!(
        out,
        "Teleoperation on the simulated rig (glove → fingertip IK + wrist clutch → safety → xArm6 + Allegro), 3 s:"
    )?;
    let summary = rig.teleop(
        &teleop::TeleopConfig::default(),
        std::time::Duration::from_secs(3),
        &teleop::Controls::default(),
        None,
    )?;
    write!(out, "{summary}")?;

    // Then a replay of a 3 s robot trajectory R, checked first over its whole length.
    use drivers::arm::Arm;
    let trajectory = teleop::replay::demo_trajectory(3.0)?;
    let config = teleop::replay::ReplayConfig::default();
    let seed = rig.runtime.block_on(rig.arm.joints())?;
    let plan = teleop::replay::preflight(&trajectory, &seed, &config)?;
    let report = teleop::replay::execute(
        rig.runtime.handle(),
        &plan,
        &config,
        &rig.arm,
        &rig.hand,
        None,
        &teleop::session::EStop::default(),
    )?;
    writeln!(
        out,
        "Replay of a {}-frame R trajectory after its pre-flight: arm joint tracking RMS {:.5} rad (max {:.5}), hand joint RMS {:.4} rad\n",
        report.frames, report.arm_rms, report.arm_max, report.hand_rms
    )?;
    Ok(())
}

/// A human demo recorded on the simulated rig, crash-safe, then exported.
fn record_and_export(args: &DemoArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let root = match &args.keep {
        Some(dir) => dir.clone(),
        None => tempfile_dir("rig-demo-episodes")?,
    };
    let result = (|| -> anyhow::Result<()> {
        let config = simrig::pipeline::SimCaptureConfig {
            cameras: 8,
            seconds: 4.0,
            object: "bottle".into(),
            ..Default::default()
        };
        let episodes = root.join("episodes");
        let settings = capture::pipeline::RecordSettings {
            root: episodes.clone(),
            name: crate::commands::record::default_name("demo-bottle"),
            min_free_bytes: 100_000_000,
            outcome: Some(episode::Outcome::Success),
            video_codec: Default::default(),
            log_images: None,
        };
        writeln!(
            out,
            "Recording a human demo on the simulated rig (trigger → cameras → detection → frame-sets →\ntracking and the glove's hand → the episode log and videos; the scripted demonstrator picks\nup the bottle{}):",
            if args.keep.is_some() {
                ""
            } else {
                "; written to a temporary directory, `--keep DIR` keeps it"
            }
        )?;
        let report = simrig::pipeline::run_sim(&config, Some(&settings), &mut |_| {
            capture::pipeline::Control::Continue
        })?;
        capture::pipeline::print(&config.title(), &report, out)?;
        let dir = episodes.join(&settings.name);
        let episode = episode::Episode::load(&dir)?;
        let size: u64 = std::fs::read_dir(&dir)?
            .filter_map(|e| e.ok()?.metadata().ok())
            .map(|m| m.len())
            .sum();
        writeln!(
            out,
            "  {}: log.mcap ({} frame-sets, {} glove samples, {} object poses) and {} videos, {:.1} MB",
            dir.display(),
            episode.frame_sets.len(),
            episode.glove.len(),
            episode.objects.len(),
            episode.meta.cameras.len(),
            size as f64 / 1e6
        )?;
        let loaded = std::slice::from_ref(&episode);
        let dataset = root.join("dataset");
        let mut log = Vec::new();
        let info = dataset::export::lerobot(
            loaded,
            &["cam00".into(), "cam04".into()],
            &dataset,
            &mut log,
        )?;
        writeln!(
            out,
            "  LeRobot v3 dataset {}: {} frames at {:?} Hz, videos of cam00 and cam04",
            dataset.display(),
            info.total_frames,
            info.fps
        )?;
        let arrays = root.join("trajectories");
        dataset::export::trajectories(loaded, &arrays)?;
        writeln!(
            out,
            "  training arrays {}: O (9) and H (81) per frame\n",
            arrays
                .join(format!("{}.parquet", episode.meta.name))
                .display()
        )?;

        // A robot teleop demo of the same task, recorded and exported the same way.
        writeln!(
            out,
            "Recording a robot teleop demo on the simulated rig (the demonstrator's glove drives the xArm6\nand the Allegro through the teleop loop; the cameras track the bottle the robot's hand carries):"
        )?;
        let name = crate::commands::record::default_name("demo-teleop");
        let mut teleop =
            crate::cli::RecordTeleopArgs::simulated(episodes.clone(), Some(name.clone()), 6.0);
        teleop.episode.min_free_mb = 100;
        teleop.episode.outcome = Some(crate::cli::OutcomeArg::Success);
        let mut quiet = Vec::new();
        crate::commands::record::teleop(&teleop, &mut quiet)?;
        // The recorder's summary without its per-second progress lines.
        for line in String::from_utf8_lossy(&quiet).lines() {
            if line.starts_with("  ") {
                writeln!(out, "{line}")?;
            }
        }
        let episode = episode::Episode::load(&episodes.join(&name))?;
        dataset::export::trajectories(std::slice::from_ref(&episode), &arrays)?;
        writeln!(
            out,
            "  training arrays {}: O (9), H (81), R (25) and the measured state (22) per frame\n",
            arrays.join(format!("{name}.parquet")).display()
        )?;
        Ok(())
    })();
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
    result
}

/// A scripted task demo recorded on the simulated rig, retargeted by the two baselines and by the
/// learned method (the bottle's Ψ shipped in `assets/models`, or `--models`), and replayed in the
/// physics world through the emulators: the evaluation table for one held-out episode.
fn physics_world(args: &DemoArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let root = match &args.keep {
        Some(dir) => dir.join("physics"),
        None => tempfile_dir("rig-demo-physics")?,
    };
    let result = (|| -> anyhow::Result<()> {
        writeln!(
            out,
            "\nThe physics world (rapier3d): the bottle task demonstrated by the scripted human (4 cameras,\nthe glove; seed 0, held out from the learned method's training demos), then retargeted by the\nFingertip and Fingertip + Midjoint baselines and by the learned method (F on Ψ), and replayed\nthrough the xArm and Allegro emulators, whose fingers are the world's bodies:"
        )?;
        let models = match &args.models {
            Some(dir) => dir.clone(),
            None => write_shipped_models(&root.join("models"))?,
        };
        writeln!(out, "  the learned method's models: {}", models.display())?;
        let demos = root.join("demos");
        crate::commands::simulate::demos(
            &crate::cli::SimulateDemosArgs {
                task: sim::objects::ObjectKind::Bottle,
                kind: crate::cli::DemoKind::Mocap,
                count: 1,
                first_seed: 0,
                out: demos.clone(),
                cameras: 4,
                width: 640,
                height: 480,
                fps: 30.0,
                seconds: 10.0,
                no_rehearsal: false,
                jobs: None,
            },
            out,
        )?;
        crate::commands::eval::eval(
            &crate::cli::EvalArgs {
                task: vec![sim::objects::ObjectKind::Bottle],
                method: vec![
                    MethodArg::Retarget(RetargeterArg::Fingertip),
                    MethodArg::Retarget(RetargeterArg::FingertipMidjoint),
                    MethodArg::Learned,
                ],
                episodes: vec![demos],
                noise: 0.0,
                models: Some(models),
                limit: None,
                seed: 0,
                out: root.join("eval"),
                latent: Default::default(),
                accept_damaged: false,
                realtime: false,
                jobs: None,
                seeds: 1,
            },
            out,
        )
    })();
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
    result
}

/// The bottle's Ψ that ships in `assets/models` (`scripts/train-shipped-models.sh` reproduces
/// it), built into the binary so that `rig demo` runs from any folder.
const SHIPPED_PSI: [(&str, &[u8]); 2] = [
    (
        "card.json",
        include_bytes!("../../../assets/models/bottle/manifold-ohr/card.json"),
    ),
    (
        "model.safetensors",
        include_bytes!("../../../assets/models/bottle/manifold-ohr/model.safetensors"),
    ),
];

/// Writes the shipped Ψ into a models directory at `models`, laid out as `rig train` writes it.
fn write_shipped_models(models: &std::path::Path) -> anyhow::Result<std::path::PathBuf> {
    let dir = experiments::learned::manifold_ohr_dir(models, sim::objects::ObjectKind::Bottle);
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("creating the shipped models' folder {}", dir.display()))?;
    for (name, bytes) in SHIPPED_PSI {
        let path = dir.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(models.to_path_buf())
}

fn tempfile_dir(prefix: &str) -> anyhow::Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("{prefix}-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}
