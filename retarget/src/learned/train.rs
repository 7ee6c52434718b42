//! The training loop shared by Ω, ψ and Ψ: seeded shuffles and input noise, Adam, a validation
//! loss per epoch, and checkpoints after every epoch that a later run resumes from.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::LearnedError;

/// burn's random generator is one per process: two trainings at once would draw from each
/// other's stream, and a seed would no longer reproduce a run. Trainings in one process (tests,
/// a tool training several models) take turns.
static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds the process's training turn (see [`TRAINING`]) while a model is seeded, initialised
/// and trained.
pub(crate) fn training_turn() -> std::sync::MutexGuard<'static, ()> {
    TRAINING
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// burn draws a parameter's initial value when it is first used, not when the module is built:
/// touching every parameter makes the draw happen now, inside the training turn, from the seed
/// just set.
pub(crate) fn materialise<M: Module>(module: M) -> M {
    struct Touch;
    impl burn::module::ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    module.visit(&mut Touch);
    module
}

/// How a model is trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    /// Adam's weight decay (LAMA: 1e-5).
    pub weight_decay: f32,
    /// σ of the Gaussian noise added to the (normalised) inputs, not the targets (LAMA: 0.01).
    pub input_noise: f32,
    pub seed: u64,
}

impl TrainConfig {
    pub fn check(&self) -> Result<(), LearnedError> {
        if self.epochs == 0 || self.batch == 0 {
            return Err(LearnedError::Config(format!(
                "training needs at least one epoch and a batch of one (epochs {}, batch {})",
                self.epochs, self.batch
            )));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(LearnedError::Config(format!(
                "the learning rate must be a positive number, got {}",
                self.learning_rate
            )));
        }
        Ok(())
    }
}

/// Training or validation examples: every input has the same shape, every target too.
#[derive(Debug, Clone, Default)]
pub struct Samples {
    /// One example's input shape (without the batch dimension).
    pub input_shape: Vec<usize>,
    pub target_shape: Vec<usize>,
    pub inputs: Vec<Vec<f32>>,
    pub targets: Vec<Vec<f32>>,
}

impl Samples {
    pub fn new(input_shape: Vec<usize>, target_shape: Vec<usize>) -> Self {
        Self {
            input_shape,
            target_shape,
            ..Self::default()
        }
    }

    pub fn push(&mut self, input: Vec<f32>, target: Vec<f32>) {
        debug_assert_eq!(input.len(), self.input_shape.iter().product::<usize>());
        debug_assert_eq!(target.len(), self.target_shape.iter().product::<usize>());
        self.inputs.push(input);
        self.targets.push(target);
    }

    pub fn len(&self) -> usize {
        self.inputs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.inputs.is_empty()
    }

    /// The examples at `idx` as a batch `[idx.len(), shape…]`, inputs with noise of σ `noise`.
    fn batch<const D: usize>(
        &self,
        idx: &[usize],
        noise: Option<(&Normal<f32>, &mut StdRng)>,
        device: &Device,
    ) -> (Tensor<D>, Tensor<D>) {
        let mut x = Vec::with_capacity(idx.len() * self.inputs[0].len());
        let mut y = Vec::with_capacity(idx.len() * self.targets[0].len());
        for &i in idx {
            x.extend_from_slice(&self.inputs[i]);
            y.extend_from_slice(&self.targets[i]);
        }
        if let Some((normal, rng)) = noise {
            for v in &mut x {
                *v += normal.sample(rng);
            }
        }
        let shape = |item: &[usize]| -> [usize; D] {
            let mut s = [0usize; D];
            s[0] = idx.len();
            s[1..].copy_from_slice(item);
            s
        };
        (
            Tensor::from_data(TensorData::new(x, shape(&self.input_shape)), device),
            Tensor::from_data(TensorData::new(y, shape(&self.target_shape)), device),
        )
    }
}

/// Training and validation examples.
#[derive(Debug, Clone, Default)]
pub struct Split {
    pub train: Samples,
    pub validation: Samples,
}

/// Mean losses of one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochLoss {
    pub epoch: usize,
    pub train: f64,
    /// `None` without validation examples.
    pub validation: Option<f64>,
}

/// What the training loop reports as it goes.
#[derive(Debug, Clone, Copy)]
pub enum Progress {
    /// Starting (or resuming at) `epoch` of `epochs`, `steps` batches each.
    Start {
        epoch: usize,
        epochs: usize,
        steps: usize,
    },
    Step {
        epoch: usize,
        step: usize,
        loss: f64,
    },
    Epoch(EpochLoss),
}

/// Where a run keeps its checkpoint: the model, the optimiser's state and the losses so far.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    pub dir: PathBuf,
}

#[derive(Debug, Serialize, Deserialize)]
struct CheckpointState {
    epochs_done: usize,
    history: Vec<EpochLoss>,
    /// The run's training seed: a run with another seed does not resume it (the model's card
    /// would give the new seed for weights the old one began). Absent from checkpoints written
    /// before it was kept.
    #[serde(default)]
    seed: Option<u64>,
}

impl Checkpoint {
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.join("checkpoint"),
        }
    }

    fn model(&self) -> PathBuf {
        self.dir.join("model.bpk")
    }

    fn optimiser(&self) -> PathBuf {
        self.dir.join("optimiser.bpk")
    }

    fn state(&self) -> PathBuf {
        self.dir.join("state.json")
    }

    pub fn exists(&self) -> bool {
        self.state().is_file()
    }

    fn save<M: Module>(
        &self,
        model: &M,
        optimiser: &ModuleOptimizer,
        state: &CheckpointState,
    ) -> Result<(), LearnedError> {
        std::fs::create_dir_all(&self.dir).map_err(|e| LearnedError::io(&self.dir, e))?;
        // Written beside and renamed, so that a crash mid-save leaves the previous checkpoint.
        let tmp = |p: PathBuf| p.with_extension("tmp");
        model
            .clone()
            .save_file(tmp(self.model()))
            .map_err(|e| LearnedError::record(&self.model(), e))?;
        optimiser
            .save(tmp(self.optimiser()))
            .map_err(|e| LearnedError::record(&self.optimiser(), e))?;
        let json =
            serde_json::to_vec_pretty(state).map_err(|e| LearnedError::json(&self.state(), e))?;
        std::fs::write(tmp(self.state()), json).map_err(|e| LearnedError::io(&self.state(), e))?;
        for p in [self.model(), self.optimiser(), self.state()] {
            std::fs::rename(tmp(p.clone()), &p).map_err(|e| LearnedError::io(&p, e))?;
        }
        Ok(())
    }

    fn load<M: Module>(
        &self,
        model: M,
        optimiser: ModuleOptimizer,
    ) -> Result<(M, ModuleOptimizer, CheckpointState), LearnedError> {
        let text = std::fs::read(self.state()).map_err(|e| LearnedError::io(&self.state(), e))?;
        let state: CheckpointState =
            serde_json::from_slice(&text).map_err(|e| LearnedError::json(&self.state(), e))?;
        let model = model
            .try_load_file(self.model())
            .map_err(|e| LearnedError::record(&self.model(), e))?;
        let optimiser = optimiser
            .load(self.optimiser())
            .map_err(|e| LearnedError::record(&self.optimiser(), e))?;
        Ok((model, optimiser, state))
    }
}

/// Trains `model` (on an autodiff device) on `data.train`, validating on `data.validation` after every
/// epoch; `loss` gives a batch's mean loss. With `checkpoint`, the state is saved after every
/// epoch, and a run whose checkpoint exists resumes from it (with the same data and
/// configuration, it ends where an uninterrupted run would). Returns the trained model and the
/// losses of every epoch.
pub fn fit<M, const D: usize>(
    model: M,
    data: &Split,
    config: &TrainConfig,
    device: &Device,
    checkpoint: Option<&Checkpoint>,
    loss: impl Fn(&M, Tensor<D>, Tensor<D>) -> Tensor<1>,
    progress: &mut dyn FnMut(Progress),
) -> Result<(M, Vec<EpochLoss>), LearnedError>
where
    M: Module,
{
    config.check()?;
    let _turn = training_turn();
    let (train, validation) = (&data.train, &data.validation);
    if train.is_empty() {
        return Err(LearnedError::Data("no training examples".into()));
    }
    let mut adam = AdamConfig::new();
    if config.weight_decay > 0.0 {
        adam = adam.with_weight_decay(Some(burn::optim::decay::WeightDecayConfig::new(
            config.weight_decay,
        )));
    }
    let mut optimiser = adam.init();
    let mut model = model;
    let mut history = Vec::new();
    let mut first = 0;
    if let Some(ck) = checkpoint.filter(|c| c.exists()) {
        let (m, o, state) = ck.load(model, optimiser)?;
        if let Some(seed) = state.seed
            && seed != config.seed
        {
            return Err(LearnedError::File {
                path: ck.dir.clone(),
                detail: format!(
                    "a checkpoint of a run with training seed {seed}, not {}: resume it with that seed, or start over with --fresh",
                    config.seed
                ),
            });
        }
        model = m;
        optimiser = o;
        first = state.epochs_done;
        history = state.history;
    }
    let plain = device.clone().inner();
    let steps = train.len().div_ceil(config.batch);
    progress(Progress::Start {
        epoch: first,
        epochs: config.epochs,
        steps,
    });
    let normal = Normal::new(0.0f32, config.input_noise.max(0.0))
        .map_err(|e| LearnedError::Config(format!("input noise: {e}")))?;
    for epoch in first..config.epochs {
        // Every epoch's order and noise come from the seed and the epoch alone: a resumed run
        // sees what the uninterrupted one would have.
        let mut rng = StdRng::seed_from_u64(config.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9));
        device.seed(config.seed.wrapping_add(epoch as u64));
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut rng);
        let mut sum = 0.0;
        for (step, idx) in order.chunks(config.batch).enumerate() {
            let noise = (config.input_noise > 0.0).then_some((&normal, &mut rng));
            let (x, y) = train.batch::<D>(idx, noise, device);
            let l = loss(&model, x, y);
            let value = scalar(&l);
            if !value.is_finite() {
                return Err(LearnedError::Diverged { epoch, step, value });
            }
            let grads = GradientsParams::from_grads(l.backward(), &model);
            model = optimiser.step(config.learning_rate, model, grads);
            sum += value * idx.len() as f64;
            progress(Progress::Step {
                epoch,
                step,
                loss: value,
            });
        }
        let validation_loss = (!validation.is_empty()).then(|| {
            let frozen = model.valid();
            let mut total = 0.0;
            for idx in (0..validation.len())
                .collect::<Vec<_>>()
                .chunks(config.batch)
            {
                let (x, y) = validation.batch::<D>(idx, None, &plain);
                total += scalar(&loss(&frozen, x, y)) * idx.len() as f64;
            }
            total / validation.len() as f64
        });
        let record = EpochLoss {
            epoch,
            train: sum / train.len() as f64,
            validation: validation_loss,
        };
        history.push(record);
        progress(Progress::Epoch(record));
        if let Some(ck) = checkpoint {
            ck.save(
                &model,
                &optimiser,
                &CheckpointState {
                    epochs_done: epoch + 1,
                    history: history.clone(),
                    seed: Some(config.seed),
                },
            )?;
        }
    }
    Ok((model, history))
}

/// A one-element tensor's value.
pub fn scalar(t: &Tensor<1>) -> f64 {
    t.clone().into_scalar::<f32>() as f64
}
