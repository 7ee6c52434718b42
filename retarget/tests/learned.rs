//! The learned models on small synthetic motions: shapes, convergence, checkpoints that resume,
//! weights that round-trip, and a latent optimisation that recovers a stream from the object's.

#![cfg(feature = "learned")]

use retarget::learned::data::{Layout, Stream};
use retarget::learned::model::PairEpisode;
use retarget::learned::regressor::{HUMAN_FINGER_CHANNELS, ROBOT_FEATURES};
use retarget::learned::{
    LatentConfig, ManifoldConfig, ManifoldModel, Progress, RegressorConfig, RegressorModel,
    TrainConfig,
};
use retarget::repr::ChannelMatrix;

type Error = Box<dyn std::error::Error>;

fn small_manifold() -> ManifoldConfig {
    ManifoldConfig {
        width: 32,
        kernel: 5,
        levels: 2,
        window: 32,
        dropout: 0.0,
        ..ManifoldConfig::new(Layout::object_human())
    }
}

fn quick(epochs: usize) -> TrainConfig {
    TrainConfig {
        epochs,
        batch: 8,
        learning_rate: 3e-3,
        weight_decay: 0.0,
        input_noise: 0.0,
        seed: 1,
    }
}

/// A motion whose H is a fixed function of O: the object slides along a smooth path, and every H
/// channel is a mix of the object's position channels. (O, H) lie on a 3-D manifold.
fn coupled_motion(seed: usize, frames: usize) -> Result<ChannelMatrix, Error> {
    let mut data = Vec::with_capacity(frames * 90);
    let phase = seed as f32 * 0.7;
    for t in 0..frames {
        let s = t as f32 / 30.0;
        let p = [
            0.3 * (1.1 * s + phase).sin(),
            0.2 * (0.7 * s + 2.0 * phase).cos(),
            0.1 + 0.05 * (1.9 * s + phase).sin(),
        ];
        // O: position, then a fixed 6D rotation (identity).
        data.extend_from_slice(&p);
        data.extend_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        for c in 0..81 {
            let w = c as f32 * 0.37;
            data.push(w.sin() * p[0] + w.cos() * p[1] + (0.5 * w).sin() * p[2]);
        }
    }
    Ok(ChannelMatrix::new(frames, 90, data)?)
}

fn episodes(n: usize) -> Result<Vec<(String, ChannelMatrix)>, Error> {
    (0..n)
        .map(|i| Ok((format!("demo{i:02}"), coupled_motion(i, 96)?)))
        .collect()
}

#[test]
fn a_manifold_halves_the_window_per_level_and_decodes_to_its_input_shape() -> Result<(), Error> {
    use burn::prelude::*;
    let config = small_manifold();
    let device = retarget::learned::device();
    let net = config.init(&device, 0)?;
    let x = Tensor::<3>::zeros([2, 90, 32], &device);
    let z = net.encode(x.clone());
    assert_eq!(z.dims(), [2, 32, 8]);
    assert_eq!(net.decode(z).dims(), [2, 90, 32]);
    let bad = ManifoldConfig {
        window: 30,
        ..small_manifold()
    };
    let Err(err) = bad.init(&device, 0) else {
        return Err("30 frames do not halve twice".into());
    };
    assert!(err.to_string().contains("multiple of 4"), "{err}");
    Ok(())
}

#[test]
fn manifold_training_converges_and_its_weights_round_trip() -> Result<(), Error> {
    let dir = tempfile::tempdir()?;
    let data = episodes(10)?;
    let model = ManifoldModel::fit(
        Some("bottle"),
        &data,
        &small_manifold(),
        &quick(12),
        8,
        dir.path(),
        &mut |_| {},
    )?;
    let first = model
        .history
        .first()
        .and_then(|e| e.validation)
        .ok_or("no validation loss")?;
    let last = model
        .history
        .last()
        .and_then(|e| e.validation)
        .ok_or("no validation loss")?;
    assert!(
        last < 0.25 * first,
        "validation loss fell from {first:.4} to only {last:.4}"
    );
    assert_eq!(model.info.validation_episodes.len(), 1);
    let loaded = ManifoldModel::load(dir.path())?;
    let probe = coupled_motion(42, 64)?;
    let a = model.reconstruction_loss(&probe, 8)?;
    let b = loaded.reconstruction_loss(&probe, 8)?;
    assert!((a - b).abs() < 1e-6, "saved {a}, loaded {b}");
    Ok(())
}

#[test]
fn an_interrupted_training_resumes_where_it_stopped() -> Result<(), Error> {
    let data = episodes(6)?;
    let straight = tempfile::tempdir()?;
    let full = ManifoldModel::fit(
        None,
        &data,
        &small_manifold(),
        &quick(4),
        8,
        straight.path(),
        &mut |_| {},
    )?;
    let resumed = tempfile::tempdir()?;
    ManifoldModel::fit(
        None,
        &data,
        &small_manifold(),
        &quick(2),
        8,
        resumed.path(),
        &mut |_| {},
    )?;
    let mut started_at = None;
    let second = ManifoldModel::fit(
        None,
        &data,
        &small_manifold(),
        &quick(4),
        8,
        resumed.path(),
        &mut |p| {
            if let Progress::Start { epoch, .. } = p {
                started_at = Some(epoch);
            }
        },
    )?;
    assert_eq!(
        started_at,
        Some(2),
        "the second run starts after the checkpoint"
    );
    assert_eq!(second.history.len(), 4);
    for (a, b) in full.history.iter().zip(&second.history) {
        assert!(
            (a.train - b.train).abs() < 1e-5 * a.train.max(1.0),
            "epoch {}: {} straight, {} resumed",
            a.epoch,
            a.train,
            b.train
        );
    }
    // A run with another training seed does not take that checkpoint for its own: the card
    // would name the new seed for weights the old one began.
    let Err(other) = ManifoldModel::fit(
        None,
        &data,
        &small_manifold(),
        &TrainConfig {
            seed: quick(6).seed + 1,
            ..quick(6)
        },
        8,
        resumed.path(),
        &mut |_| {},
    ) else {
        return Err("a checkpoint of another seed was resumed".into());
    };
    let message = other.to_string();
    assert!(
        message.contains(&format!(
            "a checkpoint of a run with training seed {}, not {}",
            quick(6).seed,
            quick(6).seed + 1
        )),
        "{message}"
    );
    Ok(())
}

#[test]
fn latent_optimisation_recovers_the_human_stream_from_the_object() -> Result<(), Error> {
    let dir = tempfile::tempdir()?;
    let model = ManifoldModel::fit(
        None,
        &episodes(12)?,
        &small_manifold(),
        &quick(25),
        4,
        dir.path(),
        &mut |_| {},
    )?;
    // A held-out motion with its H replaced by a wrong guess (the H of another motion): the
    // optimisation sees the true O only.
    let truth = coupled_motion(77, 80)?;
    let guess_h = coupled_motion(3, 80)?;
    let mut initial = truth.as_slice().to_vec();
    for t in 0..80 {
        initial[t * 90 + 9..t * 90 + 90].copy_from_slice(&guess_h.row(t)[9..]);
    }
    let initial = ChannelMatrix::new(80, 90, initial)?;
    let h_error = |m: &ChannelMatrix| -> f64 {
        (0..80)
            .map(|t| {
                m.row(t)[9..]
                    .iter()
                    .zip(&truth.row(t)[9..])
                    .map(|(a, b)| ((a - b) as f64).powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            .sqrt()
    };
    let config = LatentConfig {
        iterations: 150,
        learning_rate: 0.02,
        prior: 0.0,
        ..LatentConfig::default()
    };
    let (refined, report) = model.optimise(&initial, &[Stream::Object], &config, &mut |_, _| {})?;
    assert_eq!(
        report.windows, 4,
        "80 frames: windows of 32 at 0, 16, 32 and 48"
    );
    assert!(report.final_loss < report.initial_loss, "{report:?}");
    let (before, after) = (h_error(&initial), h_error(&refined));
    assert!(
        after < 0.5 * before,
        "H error {before:.4} before, {after:.4} after ({report:?})"
    );
    Ok(())
}

#[test]
fn the_regressor_learns_a_hand_mapping() -> Result<(), Error> {
    let dir = tempfile::tempdir()?;
    // The human points are a fixed linear function of the robot fingertips.
    let episodes: Vec<PairEpisode> = (0..10)
        .map(|e| {
            let mut robot = Vec::new();
            let mut human = Vec::new();
            for t in 0..40 {
                let s = (e * 40 + t) as f32 * 0.05;
                let mut r = [0.0f32; ROBOT_FEATURES];
                for (k, v) in r.iter_mut().enumerate() {
                    *v = (s * (1.0 + 0.1 * k as f32) + k as f32).sin() * 0.05;
                }
                let mut h = [0.0f32; HUMAN_FINGER_CHANNELS];
                for (k, v) in h.iter_mut().enumerate() {
                    *v = r[9 + k % 12] * 0.8 + 0.01 * (k as f32).cos();
                }
                robot.push(r);
                human.push(h);
            }
            PairEpisode {
                name: format!("demo{e}"),
                robot,
                human,
            }
        })
        .collect();
    let config = RegressorConfig {
        width: 32,
        heads: 4,
        layers: 2,
        feed_forward: 64,
        dropout: 0.0,
    };
    let model = RegressorModel::fit(&episodes, &config, &quick(15), dir.path(), &mut |_| {})?;
    let first = model.history[0].validation.ok_or("validation")?;
    let last = model
        .history
        .last()
        .and_then(|e| e.validation)
        .ok_or("no validation loss")?;
    assert!(last < 0.3 * first, "validation loss {first:.4} → {last:.4}");
    let loaded = RegressorModel::load(dir.path())?;
    let probe = &episodes[0].robot[..5];
    assert_eq!(model.predict(probe)?, loaded.predict(probe)?);
    Ok(())
}

/// A briefly trained small manifold saved under `dir` (so that its batch norms' running
/// statistics are not the initial ones).
fn saved_manifold(dir: &std::path::Path) -> Result<ManifoldModel, Error> {
    Ok(ManifoldModel::fit(
        Some("bottle"),
        &episodes(4)?,
        &small_manifold(),
        &quick(2),
        8,
        dir,
        &mut |_| {},
    )?)
}

/// Two fixed normalised windows of the small manifold's shape.
fn probe_windows() -> Vec<f32> {
    (0..2 * 90 * 32)
        .map(|i| (i as f32 * 0.013).sin() * 1.5)
        .collect()
}

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn saved_weights_load_bit_identically_from_safetensors_alone_and_from_burnpack_alone()
-> Result<(), Error> {
    use retarget::learned::model::{BURNPACK_FILE, SAFETENSORS_FILE};
    let dir = tempfile::tempdir()?;
    let model = saved_manifold(dir.path())?;
    let probe = probe_windows();
    let expected = bits(&model.reconstruct(&probe)?);
    assert!(dir.path().join(SAFETENSORS_FILE).is_file());
    assert!(dir.path().join(BURNPACK_FILE).is_file());
    assert_eq!(
        bits(&ManifoldModel::load(dir.path())?.reconstruct(&probe)?),
        expected,
        "both files"
    );
    // Only the burnpack (a directory from before safetensors).
    let bpk_only = tempfile::tempdir()?;
    for file in ["card.json", BURNPACK_FILE] {
        std::fs::copy(dir.path().join(file), bpk_only.path().join(file))?;
    }
    assert_eq!(
        bits(&ManifoldModel::load(bpk_only.path())?.reconstruct(&probe)?),
        expected,
        "burnpack only"
    );
    // Only the safetensors (weights from elsewhere).
    std::fs::remove_file(dir.path().join(BURNPACK_FILE))?;
    let loaded = ManifoldModel::load(dir.path())?;
    assert_eq!(
        bits(&loaded.reconstruct(&probe)?),
        expected,
        "safetensors only"
    );
    // And the safetensors are preferred: a stale burnpack beside them is not read.
    let other = tempfile::tempdir()?;
    let other_model = ManifoldModel::fit(
        None,
        &episodes(4)?,
        &small_manifold(),
        &TrainConfig {
            seed: 9,
            ..quick(1)
        },
        8,
        other.path(),
        &mut |_| {},
    )?;
    assert_ne!(bits(&other_model.reconstruct(&probe)?), expected);
    std::fs::copy(
        other.path().join(BURNPACK_FILE),
        dir.path().join(BURNPACK_FILE),
    )?;
    assert_eq!(
        bits(&ManifoldModel::load(dir.path())?.reconstruct(&probe)?),
        expected,
        "safetensors beside another burnpack"
    );
    Ok(())
}

#[test]
fn a_regressor_round_trips_through_safetensors_alone() -> Result<(), Error> {
    use retarget::learned::model::BURNPACK_FILE;
    let dir = tempfile::tempdir()?;
    let episodes: Vec<PairEpisode> = (0..4)
        .map(|e| PairEpisode {
            name: format!("demo{e}"),
            robot: (0..8)
                .map(|t| std::array::from_fn(|k| ((e * 8 + t + k) as f32 * 0.3).sin() * 0.05))
                .collect(),
            human: (0..8)
                .map(|t| std::array::from_fn(|k| ((e * 8 + t) as f32 * 0.2 + k as f32).cos()))
                .collect(),
        })
        .collect();
    let config = RegressorConfig {
        width: 16,
        heads: 2,
        layers: 2,
        feed_forward: 32,
        dropout: 0.0,
    };
    let model = RegressorModel::fit(&episodes, &config, &quick(1), dir.path(), &mut |_| {})?;
    std::fs::remove_file(dir.path().join(BURNPACK_FILE))?;
    let loaded = RegressorModel::load(dir.path())?;
    let probe = &episodes[1].robot;
    let (a, b) = (model.predict(probe)?, loaded.predict(probe)?);
    assert_eq!(
        a.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>(),
        b.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    Ok(())
}

#[test]
fn a_damaged_safetensors_file_is_an_error_that_names_it() -> Result<(), Error> {
    use retarget::learned::model::SAFETENSORS_FILE;
    let dir = tempfile::tempdir()?;
    saved_manifold(dir.path())?;
    let path = dir.path().join(SAFETENSORS_FILE);
    let good = std::fs::read(&path)?;
    let header = u64::from_le_bytes(good[..8].try_into()?) as usize;
    let damaged: [(&str, Vec<u8>); 5] = [
        ("cut in the data", good[..good.len() - 100].to_vec()),
        ("cut in the header", good[..8 + header / 2].to_vec()),
        ("empty", Vec::new()),
        ("a header length past the end", {
            let mut b = good.clone();
            b[..8].copy_from_slice(&(good.len() as u64 * 2).to_le_bytes());
            b
        }),
        ("a header that is not JSON", {
            let mut b = good.clone();
            b[8..8 + 16].fill(b'#');
            b
        }),
    ];
    for (what, bytes) in damaged {
        std::fs::write(&path, &bytes)?;
        let err = match ManifoldModel::load(dir.path()) {
            Ok(_) => return Err(format!("a file {what} loaded").into()),
            Err(e) => e.to_string(),
        };
        assert!(
            err.contains(&path.display().to_string()),
            "{what}: the error does not name the file: {err}"
        );
        eprintln!("{what}: {err}");
    }
    // Another network's weights (a wider manifold): refused, naming the file.
    let other = tempfile::tempdir()?;
    ManifoldModel::fit(
        None,
        &episodes(4)?,
        &ManifoldConfig {
            width: 16,
            ..small_manifold()
        },
        &quick(1),
        8,
        other.path(),
        &mut |_| {},
    )?;
    std::fs::copy(other.path().join(SAFETENSORS_FILE), &path)?;
    let Err(err) = ManifoldModel::load(dir.path()) else {
        return Err("a narrower manifold's weights loaded".into());
    };
    let err = err.to_string();
    eprintln!("another network's weights: {err}");
    assert!(err.contains(&path.display().to_string()), "{err}");
    assert!(err.contains("encoder.0.conv.weight"), "{err}");
    Ok(())
}
