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
