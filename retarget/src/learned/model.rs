//! Trained models as a lab keeps them: a directory with the configuration, the normalisation, the
//! training history and the weights, trained, saved and loaded as one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::prelude::*;
use burn::store::{BurnToPyTorchAdapter, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::data::{Normaliser, split, window, window_starts};
use super::manifold::{Manifold, ManifoldConfig, stream_loss};
use super::regressor::{HUMAN_FINGER_CHANNELS, ROBOT_FEATURES, Regressor, RegressorConfig};
use super::train::{Checkpoint, EpochLoss, Progress, Samples, Split, TrainConfig, fit, scalar};
use super::{LearnedError, backend_name, device};
use crate::repr::ChannelMatrix;

/// Where a model came from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// The task of a per-task model (ψ, Ψ); `None` for Ω, which is shared.
    pub task: Option<String>,
    pub train_episodes: Vec<String>,
    pub validation_episodes: Vec<String>,
    pub train_examples: usize,
    pub validation_examples: usize,
    pub backend: String,
    /// Wall time of the training run that finished the model, s (a resumed run counts from
    /// where it resumed).
    pub seconds: f64,
}

impl ModelInfo {
    fn new(
        task: Option<&str>,
        names: &[String],
        (train, validation): (&[usize], &[usize]),
        data: &Split,
        started: Instant,
    ) -> Self {
        let pick = |idx: &[usize]| idx.iter().map(|&i| names[i].clone()).collect();
        Self {
            task: task.map(str::to_string),
            train_episodes: pick(train),
            validation_episodes: pick(validation),
            train_examples: data.train.len(),
            validation_examples: data.validation.len(),
            backend: backend_name().into(),
            seconds: started.elapsed().as_secs_f64(),
        }
    }
}

#[derive(Debug, Serialize, Deserialize)]
struct Card<C> {
    kind: String,
    config: C,
    normalisers: Vec<Normaliser>,
    train: TrainConfig,
    history: Vec<EpochLoss>,
    info: ModelInfo,
}

const CARD: &str = "card.json";
/// burn's own weights file (burnpack).
pub const BURNPACK_FILE: &str = "model.bpk";
/// The same weights as safetensors, in PyTorch's layout (see [`save_safetensors`]).
pub const SAFETENSORS_FILE: &str = "model.safetensors";

fn write_card<C: Serialize>(dir: &Path, card: &Card<C>) -> Result<(), LearnedError> {
    std::fs::create_dir_all(dir).map_err(|e| LearnedError::io(dir, e))?;
    let path = dir.join(CARD);
    let json = serde_json::to_vec_pretty(card).map_err(|e| LearnedError::json(&path, e))?;
    std::fs::write(&path, json).map_err(|e| LearnedError::io(&path, e))
}

fn read_card<C: DeserializeOwned>(dir: &Path, kind: &str) -> Result<Card<C>, LearnedError> {
    let path = dir.join(CARD);
    let text = std::fs::read(&path).map_err(|e| LearnedError::io(&path, e))?;
    let card: Card<C> = serde_json::from_slice(&text).map_err(|e| LearnedError::json(&path, e))?;
    if card.kind != kind {
        return Err(LearnedError::File {
            path,
            detail: format!("holds a {} model, not a {kind}", card.kind),
        });
    }
    Ok(card)
}

fn save_model<C: Serialize, M: Module>(
    dir: &Path,
    card: &Card<C>,
    net: &M,
) -> Result<(), LearnedError> {
    write_card(dir, card)?;
    let path = dir.join(BURNPACK_FILE);
    net.clone()
        .save_file(&path)
        .map_err(|e| LearnedError::record(&path, e))?;
    let safetensors = dir.join(SAFETENSORS_FILE);
    save_safetensors(&safetensors, &card.kind, net)?;
    // burn-store writes it through a private temporary file (mode 0600 on Unix): give it the
    // burnpack's permissions, so that a model directory shared in a lab reads as one.
    let permissions = std::fs::metadata(&path)
        .map_err(|e| LearnedError::io(&path, e))?
        .permissions();
    std::fs::set_permissions(&safetensors, permissions)
        .map_err(|e| LearnedError::io(&safetensors, e))
}

/// Writes `net`'s weights to `path` as safetensors, every tensor f32 and named by its module
/// path (`encoder.0.conv.weight`), in PyTorch's layout: a linear layer's weight is
/// `[out, in]` (burn keeps `[in, out]`) and a norm's `gamma` / `beta` are `weight` / `bias`,
/// so that the file is a PyTorch `state_dict` of the same modules. The metadata says which
/// model it is (`kind`: `manifold` or `regressor`).
pub fn save_safetensors<M: Module>(path: &Path, kind: &str, net: &M) -> Result<(), LearnedError> {
    let mut store = SafetensorsStore::from_file(path)
        .with_to_adapter(BurnToPyTorchAdapter)
        .metadata("kind", kind)
        .metadata("layout", "pytorch")
        .overwrite(true);
    net.save_into(&mut store)
        .map_err(|e| LearnedError::record(path, e))
}

/// `net` with the weights of the safetensors file `path` (as [`save_safetensors`] writes
/// them). Every tensor of the network must be there with its shape, and nothing else but
/// PyTorch's BatchNorm `num_batches_tracked` counters.
pub fn load_safetensors<M: Module>(path: &Path, mut net: M) -> Result<M, LearnedError> {
    if !path.is_file() {
        return Err(LearnedError::File {
            path: path.to_path_buf(),
            detail: "no such weights file".into(),
        });
    }
    let mut store = SafetensorsStore::from_file(path).with_from_adapter(PyTorchToBurnAdapter);
    let applied = net.load_from(&mut store).map_err(|e| LearnedError::File {
        path: path.to_path_buf(),
        detail: format!("not a safetensors file of this network's weights: {e}"),
    })?;
    // PyTorch's BatchNorm keeps a batch counter burn has no use for: a state_dict saved from
    // PyTorch has one per norm.
    let unused: Vec<&str> = applied
        .unused
        .iter()
        .map(String::as_str)
        .filter(|name| !name.ends_with(".num_batches_tracked"))
        .collect();
    if !unused.is_empty() {
        return Err(LearnedError::File {
            path: path.to_path_buf(),
            detail: format!(
                "holds tensors this network does not have: {}",
                unused.join(", ")
            ),
        });
    }
    Ok(net)
}

/// `net` with the directory's weights, frozen for inference: `model.safetensors` where it is
/// there (the portable file, which a user may have replaced with weights trained elsewhere),
/// else `model.bpk` (a directory saved before safetensors were written).
fn load_weights<M: Module>(dir: &Path, net: M) -> Result<M, LearnedError> {
    let safetensors = dir.join(SAFETENSORS_FILE);
    if safetensors.is_file() {
        return Ok(load_safetensors(&safetensors, net)?.valid());
    }
    let path = dir.join(BURNPACK_FILE);
    Ok(net
        .try_load_file(&path)
        .map_err(|e| LearnedError::record(&path, e))?
        .valid())
}

/// One episode's (robot hand, human fingers) pairs for Ω.
#[derive(Debug, Clone)]
pub struct PairEpisode {
    pub name: String,
    pub robot: Vec<[f32; ROBOT_FEATURES]>,
    pub human: Vec<[f32; HUMAN_FINGER_CHANNELS]>,
}

/// Ω, trained, with its normalisations.
#[derive(Debug)]
pub struct RegressorModel {
    pub config: RegressorConfig,
    pub input: Normaliser,
    pub output: Normaliser,
    pub train: TrainConfig,
    pub history: Vec<EpochLoss>,
    pub info: ModelInfo,
    net: Regressor,
}

fn matrix<const N: usize>(rows: &[[f32; N]]) -> Result<ChannelMatrix, LearnedError> {
    Ok(ChannelMatrix::new(
        rows.len(),
        N,
        rows.iter().flatten().copied().collect(),
    )?)
}

impl RegressorModel {
    /// Trains Ω on the pairs of `episodes` (split 9 : 1 by episode with the training seed),
    /// checkpointing under `dir` (a run whose checkpoint exists resumes from it).
    pub fn fit(
        episodes: &[PairEpisode],
        config: &RegressorConfig,
        train: &TrainConfig,
        dir: &Path,
        progress: &mut dyn FnMut(Progress),
    ) -> Result<Self, LearnedError> {
        config.check()?;
        let started = Instant::now();
        let (train_idx, val_idx) = split(episodes.len(), train.seed);
        let robot: Vec<ChannelMatrix> = train_idx
            .iter()
            .map(|&i| matrix(&episodes[i].robot))
            .collect::<Result<_, _>>()?;
        let human: Vec<ChannelMatrix> = train_idx
            .iter()
            .map(|&i| matrix(&episodes[i].human))
            .collect::<Result<_, _>>()?;
        let input = Normaliser::fit(&robot)?;
        let output = Normaliser::fit(&human)?;
        let samples = |idx: &[usize]| {
            let mut s = Samples::new(vec![ROBOT_FEATURES], vec![HUMAN_FINGER_CHANNELS]);
            for &i in idx {
                for (r, h) in episodes[i].robot.iter().zip(&episodes[i].human) {
                    s.push(input.normalise(r), output.normalise(h));
                }
            }
            s
        };
        let data = Split {
            train: samples(&train_idx),
            validation: samples(&val_idx),
        };
        let dev = device().autodiff();
        let net = config.init(&dev, train.seed)?;
        let checkpoint = Checkpoint::new(dir);
        let (net, history) = fit(
            net,
            &data,
            train,
            &dev,
            Some(&checkpoint),
            |m: &Regressor, x: Tensor<2>, y: Tensor<2>| (m.forward(x) - y).powi_scalar(2).mean(),
            progress,
        )?;
        let names: Vec<String> = episodes.iter().map(|e| e.name.clone()).collect();
        let model = Self {
            config: config.clone(),
            input,
            output,
            train: train.clone(),
            history,
            info: ModelInfo::new(None, &names, (&train_idx, &val_idx), &data, started),
            net: net.valid(),
        };
        model.save(dir)?;
        Ok(model)
    }

    /// Writes the model directory: `card.json`, `model.bpk` and `model.safetensors`.
    pub fn save(&self, dir: &Path) -> Result<(), LearnedError> {
        save_model(
            dir,
            &Card {
                kind: "regressor".into(),
                config: self.config.clone(),
                normalisers: vec![self.input.clone(), self.output.clone()],
                train: self.train.clone(),
                history: self.history.clone(),
                info: self.info.clone(),
            },
            &self.net,
        )
    }

    /// Reads a model directory [`save`](Self::save) wrote (the weights from
    /// `model.safetensors`, else `model.bpk`).
    pub fn load(dir: &Path) -> Result<Self, LearnedError> {
        let card: Card<RegressorConfig> = read_card(dir, "regressor")?;
        let [input, output]: [Normaliser; 2] =
            card.normalisers
                .try_into()
                .map_err(|_| LearnedError::File {
                    path: dir.join(CARD),
                    detail: "a regressor has an input and an output normalisation".into(),
                })?;
        let net = load_weights(dir, card.config.init(&device(), 0)?)?;
        Ok(Self {
            config: card.config,
            input,
            output,
            train: card.train,
            history: card.history,
            info: card.info,
            net,
        })
    }

    /// The human finger points (H's channels 9..81) of each robot hand.
    pub fn predict(
        &self,
        robot: &[[f32; ROBOT_FEATURES]],
    ) -> Result<Vec<[f32; HUMAN_FINGER_CHANNELS]>, LearnedError> {
        let mut out = Vec::with_capacity(robot.len());
        for chunk in robot.chunks(512) {
            let x: Vec<f32> = chunk.iter().flat_map(|r| self.input.normalise(r)).collect();
            let x = Tensor::<2>::from_data(
                TensorData::new(x, [chunk.len(), ROBOT_FEATURES]),
                &device(),
            );
            let y = self
                .net
                .forward(x)
                .into_data()
                .try_into_vec::<f32>()
                .map_err(|e| LearnedError::Data(format!("reading Ω's output: {e:?}")))?;
            for row in self
                .output
                .denormalise(&y)
                .chunks_exact(HUMAN_FINGER_CHANNELS)
            {
                let mut a = [0.0f32; HUMAN_FINGER_CHANNELS];
                a.copy_from_slice(row);
                out.push(a);
            }
        }
        Ok(out)
    }
}

/// ψ or Ψ, trained, with its normalisation.
#[derive(Debug)]
pub struct ManifoldModel {
    pub config: ManifoldConfig,
    pub normaliser: Normaliser,
    pub train: TrainConfig,
    pub history: Vec<EpochLoss>,
    pub info: ModelInfo,
    pub(crate) net: Manifold,
}

/// Windows of normalised motion, channels first (`[channels, window]` per example), every
/// `offset` frames of each sequence.
fn manifold_samples(
    sequences: &[&ChannelMatrix],
    normaliser: &Normaliser,
    window_len: usize,
    offset: usize,
) -> Result<Samples, LearnedError> {
    let c = normaliser.channels();
    let mut samples = Samples::new(vec![c, window_len], vec![c, window_len]);
    for m in sequences {
        let normed = ChannelMatrix::new(m.frames(), c, normaliser.normalise(m.as_slice()))?;
        for start in window_starts(m.frames(), window_len, offset) {
            let rows = window(&normed, start, window_len);
            let mut x = vec![0.0f32; c * window_len];
            for t in 0..window_len {
                for ch in 0..c {
                    x[ch * window_len + t] = rows[t * c + ch];
                }
            }
            samples.push(x.clone(), x);
        }
    }
    Ok(samples)
}

impl ManifoldModel {
    /// Trains a manifold on `episodes` (name, motion with the layout's channels), split 9 : 1 by
    /// episode with the training seed; training windows start every `offset` frames (LAMA: 10).
    pub fn fit(
        task: Option<&str>,
        episodes: &[(String, ChannelMatrix)],
        config: &ManifoldConfig,
        train: &TrainConfig,
        offset: usize,
        dir: &Path,
        progress: &mut dyn FnMut(Progress),
    ) -> Result<Self, LearnedError> {
        config.check()?;
        let c = config.layout.channels();
        if let Some((name, m)) = episodes.iter().find(|(_, m)| m.channels() != c) {
            return Err(LearnedError::Data(format!(
                "episode {name} has {} channels; a manifold over {} takes {c}",
                m.channels(),
                config.layout.name()
            )));
        }
        let started = Instant::now();
        let (train_idx, val_idx) = split(episodes.len(), train.seed);
        let pick = |idx: &[usize]| idx.iter().map(|&i| &episodes[i].1).collect::<Vec<_>>();
        let normaliser = Normaliser::fit_floored(pick(&train_idx), &config.layout.std_floors())?;
        let data = Split {
            train: manifold_samples(&pick(&train_idx), &normaliser, config.window, offset)?,
            validation: manifold_samples(&pick(&val_idx), &normaliser, config.window, offset)?,
        };
        let dev = device().autodiff();
        let net = config.init(&dev, train.seed)?;
        let layout = config.layout.clone();
        let (net, history) = fit(
            net,
            &data,
            train,
            &dev,
            Some(&Checkpoint::new(dir)),
            |m: &Manifold, x: Tensor<3>, y: Tensor<3>| stream_loss(&layout, m.forward(x), y),
            progress,
        )?;
        let names: Vec<String> = episodes.iter().map(|e| e.0.clone()).collect();
        let model = Self {
            config: config.clone(),
            normaliser,
            train: train.clone(),
            history,
            info: ModelInfo::new(task, &names, (&train_idx, &val_idx), &data, started),
            net: net.valid(),
        };
        model.save(dir)?;
        Ok(model)
    }

    /// Writes the model directory: `card.json`, `model.bpk` and `model.safetensors`.
    pub fn save(&self, dir: &Path) -> Result<(), LearnedError> {
        save_model(
            dir,
            &Card {
                kind: "manifold".into(),
                config: self.config.clone(),
                normalisers: vec![self.normaliser.clone()],
                train: self.train.clone(),
                history: self.history.clone(),
                info: self.info.clone(),
            },
            &self.net,
        )
    }

    /// Reads a model directory [`save`](Self::save) wrote (the weights from
    /// `model.safetensors`, else `model.bpk`).
    pub fn load(dir: &Path) -> Result<Self, LearnedError> {
        let card: Card<ManifoldConfig> = read_card(dir, "manifold")?;
        let normaliser = card
            .normalisers
            .into_iter()
            .next()
            .ok_or_else(|| LearnedError::File {
                path: dir.join(CARD),
                detail: "a manifold has a normalisation".into(),
            })?;
        let net = load_weights(dir, card.config.init(&device(), 0)?)?;
        Ok(Self {
            config: card.config,
            normaliser,
            train: card.train,
            history: card.history,
            info: card.info,
            net,
        })
    }

    /// The network's reconstruction of windows that are already normalised, channels first:
    /// `windows` is `[n, channels, window]` row-major, and so is the result.
    pub fn reconstruct(&self, windows: &[f32]) -> Result<Vec<f32>, LearnedError> {
        let (c, w) = (self.config.layout.channels(), self.config.window);
        if windows.is_empty() || !windows.len().is_multiple_of(c * w) {
            return Err(LearnedError::Data(format!(
                "{} values are not whole windows of {c} channels × {w} frames",
                windows.len()
            )));
        }
        let x = Tensor::<3>::from_data(
            TensorData::new(windows.to_vec(), [windows.len() / (c * w), c, w]),
            &device(),
        );
        self.net
            .forward(x)
            .into_data()
            .try_into_vec::<f32>()
            .map_err(|e| LearnedError::Data(format!("reading the manifold's output: {e:?}")))
    }

    /// The mean reconstruction loss (normalised units, summed over streams) of whole windows of
    /// `motion`, every `offset` frames.
    pub fn reconstruction_loss(
        &self,
        motion: &ChannelMatrix,
        offset: usize,
    ) -> Result<f64, LearnedError> {
        let s = manifold_samples(&[motion], &self.normaliser, self.config.window, offset)?;
        let c = self.config.layout.channels();
        let w = self.config.window;
        let x: Vec<f32> = s.inputs.concat();
        let x = Tensor::<3>::from_data(TensorData::new(x, [s.len(), c, w]), &device());
        Ok(scalar(&stream_loss(
            &self.config.layout,
            self.net.forward(x.clone()),
            x,
        )))
    }
}

/// A model directory's checkpoint folder.
pub fn checkpoint_dir(dir: &Path) -> PathBuf {
    Checkpoint::new(dir).dir
}
