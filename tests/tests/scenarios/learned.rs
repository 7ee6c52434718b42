//! The learned retargeter end to end on the simulated rig's episodes, with networks small enough
//! for a test: robot demos recorded by the scripted robot demonstrator, Ω and ψ trained on their
//! (H, R_IK) pairs and (O, H) windows, E's triplets written and read back, Ψ trained on them, and
//! F retargeting a demo into a trajectory `rig replay` reads. And a saved manifold's
//! `model.safetensors` read by Hugging Face's `safetensors` with numpy, which runs the network
//! and gets our output.

use dataset::export::EpisodeFrames;
use experiments::eval::{self, Method};
use experiments::learned::{self as rl, HumanInit, Learned, Triplet};
use retarget::learned::model::PairEpisode;
use retarget::learned::{
    LatentConfig, Layout, ManifoldConfig, ManifoldModel, RegressorConfig, RegressorModel,
    TrainConfig,
};
use retarget::repr::RobotActionFrame;
use retarget::robots::{AllegroHand, HandSide};
use rig::cli::{DemoKind, SimulateDemosArgs};
use sim::objects::ObjectKind;

type Error = Box<dyn std::error::Error>;

fn tiny_training(epochs: usize) -> TrainConfig {
    TrainConfig {
        epochs,
        batch: 16,
        learning_rate: 2e-3,
        weight_decay: 0.0,
        input_noise: 0.0,
        seed: 3,
    }
}

fn tiny_manifold(layout: Layout) -> ManifoldConfig {
    ManifoldConfig {
        width: 16,
        kernel: 5,
        levels: 2,
        window: 40,
        dropout: 0.0,
        ..ManifoldConfig::new(layout)
    }
}

#[test]
fn robot_demos_train_the_learned_retargeter_which_then_retargets_a_demo() -> Result<(), Error> {
    let dir = tempfile::tempdir()?;
    let episodes = dir.path().join("teleop");
    let mut log = Vec::new();
    rig::commands::simulate::demos(
        &SimulateDemosArgs {
            task: ObjectKind::Bottle,
            kind: DemoKind::Teleop,
            count: 3,
            out: episodes.clone(),
            first_seed: 0,
            cameras: 0,
            width: 640,
            height: 480,
            fps: 30.0,
            seconds: 6.0,
            no_rehearsal: true,
            jobs: None,
        },
        &mut log,
    )?;
    let log = String::from_utf8(log)?;
    assert!(log.contains("3 robot demos"), "{log}");
    let demos = eval::demos_of_kind(
        std::slice::from_ref(&episodes),
        ObjectKind::Bottle,
        episode::EpisodeKind::Teleop,
        true,
    )?;
    assert_eq!(demos.len(), 3);
    let first: &EpisodeFrames = &demos[0];
    let robot = first.robot.as_ref().ok_or("a teleop episode has R")?;
    assert_eq!(robot.action.len(), first.len());
    assert!(
        first.hand_valid.iter().all(|v| *v),
        "the glove's H in every frame"
    );

    // Ω on (H, R_IK) of the demos' glove hands.
    let models = dir.path().join("models");
    let hand = AllegroHand::builtin(HandSide::Right)?;
    let pairs: Vec<PairEpisode> = demos
        .iter()
        .map(|f| rl::regressor_pairs(f, ObjectKind::Bottle, &hand))
        .collect::<experiments::Result<_>>()?;
    let omega = RegressorModel::fit(
        &pairs,
        &RegressorConfig {
            width: 16,
            heads: 2,
            layers: 1,
            feed_forward: 32,
            dropout: 0.0,
        },
        &tiny_training(2),
        &rl::regressor_dir(&models),
        &mut |_| {},
    )?;
    assert_eq!(omega.history.len(), 2);

    // ψ on (O, H).
    let oh: Vec<_> = demos
        .iter()
        .map(|f| Ok((f.name.clone(), rl::object_human(f)?)))
        .collect::<anyhow::Result<_>>()?;
    let psi = ManifoldModel::fit(
        Some("bottle"),
        &oh,
        &tiny_manifold(Layout::object_human()),
        &tiny_training(3),
        10,
        &rl::manifold_oh_dir(&models, ObjectKind::Bottle),
        &mut |_| {},
    )?;

    // E: a triplet per demo, written where Ψ's training reads them.
    let latent = LatentConfig {
        iterations: 5,
        ..LatentConfig::default()
    };
    let triplets_dir = rl::triplets_dir(&models, ObjectKind::Bottle);
    for f in &demos {
        let t = rl::synthesize(
            f,
            ObjectKind::Bottle,
            HumanInit::Regressor,
            Some(&omega),
            &psi,
            &latent,
            &mut |_, _| {},
        )?;
        assert_eq!(t.human.frames(), f.len());
        assert!(
            t.report.final_loss <= t.report.initial_loss,
            "{:?}",
            t.report
        );
        assert!(
            t.contacts_init.held_frames > 0,
            "the robot lifted the bottle in {}",
            f.name
        );
        t.write(&triplets_dir)?;
    }
    let triplets = Triplet::read_all(&triplets_dir)?;
    assert_eq!(triplets.len(), 3);
    // The zero-pose start of the ablation needs no Ω.
    let zero = rl::synthesize(
        first,
        ObjectKind::Bottle,
        HumanInit::ZeroPose,
        None,
        &psi,
        &latent,
        &mut |_, _| {},
    )?;
    assert_ne!(zero.human_init, triplets[0].human_init);

    // Ψ on the triplets, then F through the learned method as `rig eval` and `rig retarget`
    // call it.
    let ohr: Vec<_> = triplets
        .iter()
        .map(|t| Ok((t.name.clone(), t.object_human_robot()?)))
        .collect::<anyhow::Result<_>>()?;
    ManifoldModel::fit(
        Some("bottle"),
        &ohr,
        &tiny_manifold(Layout::object_human_robot()),
        &tiny_training(3),
        10,
        &rl::manifold_ohr_dir(&models, ObjectKind::Bottle),
        &mut |_| {},
    )?;
    let method = Method::Learned(std::sync::Arc::new(Learned::new(&models, latent.clone())));
    let r = eval::retarget_demo(first, ObjectKind::Bottle, &method, 0.0, 0)?;
    assert_eq!(r.len(), first.len());
    let file = dir.path().join("r.json");
    teleop::replay::TrajectoryFile::from_trajectory(&r)?.save(&file)?;
    let back = teleop::replay::TrajectoryFile::load(&file)?;
    assert_eq!(back.len(), r.len());
    let in_limits = back
        .frames()
        .iter()
        .all(|a: &RobotActionFrame| a.wrist.translation().norm() < 2.0);
    assert!(in_limits, "R's wrist stays within reach of the arm's base");

    // Ψ of another training seed where `rig train manifold-ohr --seeds` puts it: the learned
    // method on it (`rig eval --seeds`) is its own row, and a directory whose card gives another
    // seed than its name is refused, as is a seed never trained.
    ManifoldModel::fit(
        Some("bottle"),
        &ohr,
        &tiny_manifold(Layout::object_human_robot()),
        &TrainConfig {
            seed: 1,
            ..tiny_training(3)
        },
        10,
        &rl::manifold_ohr_seed_dir(&models, ObjectKind::Bottle, 1),
        &mut |_| {},
    )?;
    assert!(models.join("bottle/manifold-ohr-seed-1/card.json").exists());
    let seeded = |seed| {
        Method::Learned(std::sync::Arc::new(
            Learned::new(&models, latent.clone()).with_psi_seed(seed),
        ))
    };
    assert_eq!(seeded(1).name(), "learned-seed-1");
    let r1 = eval::retarget_demo(first, ObjectKind::Bottle, &seeded(1), 0.0, 0)?;
    assert_eq!(r1.len(), first.len());
    assert_ne!(
        r1.frames()[0].hand.0,
        r.frames()[0].hand.0,
        "another seed's Ψ decodes another hand"
    );
    let Err(wrong) = eval::retarget_demo(first, ObjectKind::Bottle, &seeded(0), 0.0, 0) else {
        return Err("manifold-ohr holds Ψ of seed 3, taken for seed 0".into());
    };
    let message = format!("{wrong:#}");
    assert!(
        message.contains("manifold-ohr holds a Ψ of training seed 3, not 0"),
        "{message}"
    );
    let Err(untrained) = eval::retarget_demo(first, ObjectKind::Bottle, &seeded(2), 0.0, 0) else {
        return Err("no Ψ of seed 2 was trained".into());
    };
    let message = format!("{untrained:#}");
    assert!(
        message.contains("Ψ of training seed 2") && message.contains("--seeds 3"),
        "{message}"
    );

    // Without Ψ for a task the method says which model is missing and how to train it.
    let Err(missing) = eval::retarget_demo(first, ObjectKind::Bowl, &method, 0.0, 0) else {
        return Err("no bowl Ψ was trained".into());
    };
    let message = format!("{missing:#}");
    assert!(
        message.contains("rig train manifold-ohr --task bowl"),
        "{message}"
    );
    Ok(())
}

/// The models that ship in `assets/models` (`scripts/train-shipped-models.sh`): each loads with
/// the network its card describes (a wrong shape in the file would fail the load), Ω turns a robot
/// hand into a human one, and F (Ψ's latent optimised on a short held-out bottle demo) gives a
/// trajectory as long as the demo with finite joints within the Allegro's limits.
#[test]
fn the_shipped_models_load_and_retarget_a_short_held_out_demo() -> Result<(), Error> {
    use retarget::learned::regressor::{HUMAN_FINGER_CHANNELS, ROBOT_FEATURES};
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models");

    let omega = RegressorModel::load(&rl::regressor_dir(&models))?;
    assert_eq!(
        (omega.config.width, omega.config.layers, omega.config.heads),
        (64, 2, 4)
    );
    assert_eq!(omega.input.channels(), ROBOT_FEATURES);
    assert_eq!(omega.output.channels(), HUMAN_FINGER_CHANNELS);
    let human = omega.predict(&[omega_input(&omega)])?;
    assert!(human[0].iter().all(|v| v.is_finite()), "{:?}", human[0]);

    for (dir, layout) in [
        (
            rl::manifold_oh_dir(&models, ObjectKind::Bottle),
            Layout::object_human(),
        ),
        (
            rl::manifold_ohr_dir(&models, ObjectKind::Bottle),
            Layout::object_human_robot(),
        ),
    ] {
        let m = ManifoldModel::load(&dir)?;
        let what = dir.display();
        assert_eq!(m.config.layout, layout, "{what}");
        assert_eq!(m.config.width, 64, "{what}");
        assert_eq!(m.normaliser.channels(), layout.channels(), "{what}");
        assert_eq!(m.info.task.as_deref(), Some("bottle"), "{what}");
        assert!(
            m.info.train_episodes.iter().all(|e| !held_out(e)),
            "{what} trained on a held-out demo: {:?}",
            m.info.train_episodes
        );
        let zeros = vec![0.0; layout.channels() * m.config.window];
        let out = m.reconstruct(&zeros)?;
        assert_eq!(out.len(), zeros.len(), "{what}");
        assert!(out.iter().all(|v| v.is_finite()), "{what}");
    }

    let dir = tempfile::tempdir()?;
    let demos = dir.path().join("demos");
    rig::commands::simulate::demos(
        &SimulateDemosArgs {
            task: ObjectKind::Bottle,
            kind: DemoKind::Mocap,
            count: 1,
            out: demos.clone(),
            first_seed: 0,
            // As `rig demo` films it (with 2 cameras the bottle was never tracked).
            cameras: 4,
            width: 640,
            height: 480,
            fps: 30.0,
            seconds: 4.0,
            no_rehearsal: true,
            jobs: None,
        },
        &mut Vec::new(),
    )?;
    let demo = eval::demos_of_kind(
        &[demos],
        ObjectKind::Bottle,
        episode::EpisodeKind::Mocap,
        true,
    )?
    .into_iter()
    .next()
    .ok_or("one mocap demo")?;
    assert!(held_out(&demo.name), "{}", demo.name);
    let latent = LatentConfig {
        iterations: 10,
        ..LatentConfig::default()
    };
    let method = Method::Learned(std::sync::Arc::new(Learned::new(&models, latent)));
    let r = eval::retarget_demo(&demo, ObjectKind::Bottle, &method, 0.0, 0)?;
    assert_eq!(r.len(), demo.len());
    let hand = AllegroHand::builtin(HandSide::Right)?;
    for (t, frame) in r.frames().iter().enumerate() {
        hand.check_limits(&frame.hand)
            .map_err(|e| format!("frame {t} of {}: {e}", demo.name))?;
    }
    Ok(())
}

/// Ω's input for a robot hand at its card's mean (a plausible hand in the wrist frame).
fn omega_input(omega: &RegressorModel) -> [f32; retarget::learned::regressor::ROBOT_FEATURES] {
    let mut x = [0.0; retarget::learned::regressor::ROBOT_FEATURES];
    for (x, m) in x.iter_mut().zip(&omega.input.mean) {
        *x = *m;
    }
    x
}

/// Whether an episode is one of the held-out demos (seeds 0 … 99) that `rig eval` and `rig demo`
/// replay, not one the shipped models trained on (seeds 100 and up).
fn held_out(episode: &str) -> bool {
    episode
        .rsplit('-')
        .next()
        .and_then(|seed| seed.parse::<u32>().ok())
        .is_some_and(|seed| seed < 100)
}

/// `--decoded-wrist`: Ψ's correction of the wrist is kept where it is slow (a hand held 5 cm
/// and 0.1 rad off the human's) and its frame-to-frame jitter (±1 cm, ±0.05 rad on alternate
/// frames) is averaged away; without jitter the correction comes through unchanged.
#[test]
fn the_decoded_wrist_keeps_its_slow_correction_and_loses_its_jitter() {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    let init: Vec<Isometry3<f64>> = (0..300)
        .map(|t| {
            let s = t as f64 / 30.0;
            Isometry3::from_parts(
                Translation3::new(0.3 + 0.02 * s, -0.1 + 0.01 * s, 0.2),
                UnitQuaternion::from_euler_angles(0.1 * s, -0.05 * s, 0.2),
            )
        })
        .collect();
    let offset = |jitter: f64| -> Vec<Isometry3<f64>> {
        init.iter()
            .enumerate()
            .map(|(t, w)| {
                let sign = if t % 2 == 0 { 1.0 } else { -1.0 };
                let turn =
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.1 + sign * jitter * 5.0);
                Isometry3::from_parts(
                    (w.translation.vector + Vector3::new(0.05 + sign * jitter, 0.0, 0.0)).into(),
                    turn * w.rotation,
                )
            })
            .collect()
    };
    let correction = |a: &Isometry3<f64>, w: &Isometry3<f64>| {
        (
            a.translation.vector - w.translation.vector,
            (a.rotation * w.rotation.inverse()).scaled_axis(),
        )
    };
    // No jitter: the constant correction everywhere, the ends included.
    let steady = rl::smoothed_wrists(&init, &offset(0.0), 15.0);
    for (a, w) in steady.iter().zip(&init) {
        let (shift, turn) = correction(a, w);
        assert!(
            (shift - Vector3::new(0.05, 0.0, 0.0)).norm() < 1e-9,
            "{shift}"
        );
        assert!((turn - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-9, "{turn}");
    }
    // Jitter: gone away from the ends, where the window is whole.
    let noisy = offset(0.01);
    let smoothed = rl::smoothed_wrists(&init, &noisy, 15.0);
    for t in 45..255 {
        let (shift, turn) = correction(&smoothed[t], &init[t]);
        assert!(
            (shift - Vector3::new(0.05, 0.0, 0.0)).norm() < 1e-4,
            "frame {t}: {shift}"
        );
        assert!(
            (turn - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-3,
            "frame {t}: {turn}"
        );
        let (raw, _) = correction(&noisy[t], &init[t]);
        assert!((raw - Vector3::new(0.05, 0.0, 0.0)).norm() > 9e-3);
    }
    // σ 0: the decoded wrist as it is.
    assert_eq!(rl::smoothed_wrists(&init, &noisy, 0.0), noisy);
}

/// Runs `tests/python/check_safetensors_model.py` (PyPI's `safetensors` with numpy, in a
/// virtualenv under the target folder, made once) on a model directory, with `probe` and our
/// output for it written beside as raw f32; returns its JSON report.
fn numpy_check(
    dir: &std::path::Path,
    model: &std::path::Path,
    probe: &[f32],
    ours: &[f32],
    shape: &[usize],
) -> Result<serde_json::Value, Error> {
    let raw = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let (probe_file, ours_file) = (dir.join("probe.f32"), dir.join("ours.f32"));
    std::fs::write(&probe_file, raw(probe))?;
    std::fs::write(&ours_file, raw(ours))?;
    let python = rig_tests::python_venv("safetensors", "safetensors[numpy]");
    let output = std::process::Command::new(python)
        .arg(rig_tests::workspace_root().join("tests/python/check_safetensors_model.py"))
        .arg(model)
        .arg(probe_file)
        .arg(ours_file)
        .args(shape.iter().map(|v| v.to_string()))
        .output()?;
    let stdout = String::from_utf8(output.stdout)?;
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(&stdout)?;
    let difference = report["max_abs_difference"]
        .as_f64()
        .ok_or("no difference")?;
    let scale = report["output_max_abs"].as_f64().ok_or("no output")?;
    eprintln!(
        "{}: numpy and burn differ by {difference:e} at most (outputs up to {scale})",
        model.display()
    );
    assert!(scale > 0.01, "a trivial output: {stdout}");
    assert!(
        difference < 1e-5,
        "numpy and burn differ by {difference}: {stdout}"
    );
    Ok(report)
}

/// Python writes `psi`'s weights back (`safetensors.numpy.save_file`, as PyTorch would, with a
/// BatchNorm `num_batches_tracked` counter beside each norm): that file alone loads and gives
/// the same output to the bit; with a tensor ψ does not have, it is refused, naming the file
/// and the tensor.
fn written_by_python_loads(
    dir: &std::path::Path,
    psi_dir: &std::path::Path,
    psi: &ManifoldModel,
    probe: &[f32],
) -> Result<(), Error> {
    const REWRITE: &str = "import sys, numpy as np\n\
        from safetensors.numpy import load_file, save_file\n\
        t = load_file(sys.argv[1])\n\
        for k in [k for k in t if k.endswith('.running_var')]:\n\
        \x20   t[k[: -len('running_var')] + 'num_batches_tracked'] = np.array(7, dtype=np.int64)\n\
        if sys.argv[3] == 'extra':\n\
        \x20   t['bogus.weight'] = np.zeros(3, dtype=np.float32)\n\
        save_file(t, sys.argv[2])\n";
    let python = rig_tests::python_venv("safetensors", "safetensors[numpy]");
    let expected: Vec<u32> = psi
        .reconstruct(probe)?
        .iter()
        .map(|v| v.to_bits())
        .collect();
    for extra in [false, true] {
        let copy = dir.join(if extra { "psi-extra" } else { "psi-python" });
        std::fs::create_dir_all(&copy)?;
        std::fs::copy(psi_dir.join("card.json"), copy.join("card.json"))?;
        let written = copy.join("model.safetensors");
        let status = std::process::Command::new(&python)
            .args(["-c", REWRITE])
            .arg(psi_dir.join("model.safetensors"))
            .arg(&written)
            .arg(if extra { "extra" } else { "plain" })
            .status()?;
        assert!(status.success(), "the rewrite failed: {status}");
        match (ManifoldModel::load(&copy), extra) {
            (Ok(loaded), false) => {
                let got: Vec<u32> = loaded
                    .reconstruct(probe)?
                    .iter()
                    .map(|v| v.to_bits())
                    .collect();
                assert_eq!(got, expected, "weights written by Python");
            }
            (Err(e), false) => return Err(format!("weights written by Python: {e}").into()),
            (Ok(_), true) => return Err("a file with a tensor ψ lacks loaded".into()),
            (Err(e), true) => {
                let e = e.to_string();
                assert!(e.contains(&written.display().to_string()), "{e}");
                assert!(e.contains("bogus.weight"), "{e}");
                assert!(!e.contains("num_batches_tracked"), "{e}");
            }
        }
    }
    Ok(())
}

/// ψ's and Ω's weights as a researcher reads them: `safetensors.numpy.load_file` lists every
/// tensor as f32 with PyTorch's names and shapes, and a numpy forward pass from those tensors
/// (and the card's normalisation) alone gives our output: ψ's reconstruction of two fixed
/// windows, Ω's finger points for a few robot hands.
#[test]
fn numpy_reads_saved_models_and_computes_what_we_compute() -> Result<(), Error> {
    use retarget::learned::regressor::{HUMAN_FINGER_CHANNELS, ROBOT_FEATURES};
    use retarget::repr::ChannelMatrix;
    let dir = tempfile::tempdir()?;
    let psi_dir = dir.path().join("psi");
    let episodes = (0..4)
        .map(|e| {
            let data = (0..48 * 90)
                .map(|i| ((i % 90) as f32 * 0.31 + (i / 90) as f32 * 0.05 + e as f32).sin())
                .collect();
            Ok((format!("demo{e}"), ChannelMatrix::new(48, 90, data)?))
        })
        .collect::<Result<Vec<_>, Error>>()?;
    let config = tiny_manifold(Layout::object_human());
    let psi = ManifoldModel::fit(
        None,
        &episodes,
        &config,
        &tiny_training(2),
        8,
        &psi_dir,
        &mut |_| {},
    )?;
    let (n, c, w) = (2, 90, config.window);
    let probe: Vec<f32> = (0..n * c * w)
        .map(|i| (i as f32 * 0.017).cos() * 1.2)
        .collect();
    let report = numpy_check(
        dir.path(),
        &psi_dir,
        &probe,
        &psi.reconstruct(&probe)?,
        &[n, c, w],
    )?;
    assert_eq!(report["metadata"]["kind"], "manifold", "{report}");
    let tensors = report["tensors"].as_object().ok_or("no tensors")?;
    // Two encoder levels (conv + norm: 6 tensors each), one decoder level (6), the output (2).
    assert_eq!(tensors.len(), 20, "{report}");
    for (name, expected) in [
        ("encoder.0.conv.weight", "float32[16, 90, 5]"),
        ("encoder.1.norm.running_var", "float32[16]"),
        ("decoder.0.conv.weight", "float32[16, 16, 5]"),
        ("output.weight", "float32[16, 90, 5]"),
    ] {
        assert_eq!(tensors[name], expected, "{name}: {report}");
    }
    written_by_python_loads(dir.path(), &psi_dir, &psi, &probe)?;

    let omega_dir = dir.path().join("omega");
    let pairs: Vec<PairEpisode> = (0..4)
        .map(|e| PairEpisode {
            name: format!("demo{e}"),
            robot: (0..12)
                .map(|t| std::array::from_fn(|k| ((e * 12 + t + 3 * k) as f32 * 0.3).sin() * 0.05))
                .collect(),
            human: (0..12)
                .map(|t| {
                    std::array::from_fn(|k| ((e * 12 + t) as f32 * 0.2 + k as f32).cos() * 0.1)
                })
                .collect(),
        })
        .collect();
    let config = RegressorConfig {
        width: 16,
        heads: 4,
        layers: 2,
        feed_forward: 32,
        dropout: 0.0,
    };
    let omega = RegressorModel::fit(&pairs, &config, &tiny_training(2), &omega_dir, &mut |_| {})?;
    let robot = &pairs[1].robot[..5];
    let probe: Vec<f32> = robot.iter().flatten().copied().collect();
    let ours: Vec<f32> = omega.predict(robot)?.iter().flatten().copied().collect();
    assert_eq!(ours.len(), 5 * HUMAN_FINGER_CHANNELS);
    assert_eq!(probe.len(), 5 * ROBOT_FEATURES);
    let report = numpy_check(dir.path(), &omega_dir, &probe, &ours, &[5])?;
    assert_eq!(report["metadata"]["kind"], "regressor", "{report}");
    for (name, expected) in [
        ("wrist.weight", "float32[16, 9]"),
        ("encoder.layers.1.mha.query.weight", "float32[16, 16]"),
        (
            "encoder.layers.0.pwff.linear_inner.weight",
            "float32[32, 16]",
        ),
        ("head.weight", "float32[72, 80]"),
    ] {
        assert_eq!(report["tensors"][name], expected, "{name}: {report}");
    }
    Ok(())
}
