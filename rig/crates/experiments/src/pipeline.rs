//! The learned pipeline's runs as `rig train`, `rig synthesize` and `rig retarget` make them: the
//! training data of Ω, ψ and Ψ gathered from a models directory and the recorded demos, their
//! training runs, E over a task's teleop demos with its contact table, and F (or any method) on
//! one demo into a robot trajectory file. Progress goes to the callbacks the caller passes; what
//! the runs did comes back as reports, for the caller to print.

use std::path::{Path, PathBuf};
use std::time::Instant;

use episode::{Damaged, Episode, EpisodeKind};
use retarget::learned::model::PairEpisode;
use retarget::learned::{
    EpochLoss, LatentConfig, Layout, ManifoldConfig, ManifoldModel, Progress, RegressorConfig,
    RegressorModel, TrainConfig,
};
use retarget::repr::ChannelMatrix;
use retarget::robots::{AllegroHand, HandSide};
use sim::objects::ObjectKind;

use crate::error::{Error, Result};
use crate::eval;
use crate::learned::{self as rl, Contacts, HumanInit, Triplet};
use crate::method::{self, Method};
use dataset::export::EpisodeFrames;
use teleop::replay::TrajectoryFile;

/// What every training takes: where the models go and how the model's defaults are overridden.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    /// The models directory (MODELS/regressor, MODELS/TASK/manifold-oh, …).
    pub models: PathBuf,
    /// Epochs instead of the model's default.
    pub epochs: Option<usize>,
    /// Examples per batch instead of the model's default.
    pub batch: Option<usize>,
    /// Adam's learning rate instead of the model's default.
    pub learning_rate: Option<f64>,
    /// The seed of the split, the initialisation and the shuffles.
    pub seed: u64,
    /// Delete the model's checkpoint first instead of resuming from it.
    pub fresh: bool,
}

impl TrainOptions {
    /// The training configuration from these options and a model's defaults.
    pub fn config(&self, defaults: TrainConfig) -> TrainConfig {
        TrainConfig {
            epochs: self.epochs.unwrap_or(defaults.epochs),
            batch: self.batch.unwrap_or(defaults.batch),
            learning_rate: self.learning_rate.unwrap_or(defaults.learning_rate),
            seed: self.seed,
            ..defaults
        }
    }
}

/// What became of a model directory's checkpoint before a training run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Checkpoint {
    /// There was none: the run starts afresh.
    Absent,
    /// `fresh` deleted the checkpoint in this directory: the run starts over.
    Deleted(PathBuf),
    /// The run resumes from the checkpoint in this directory.
    Resuming(PathBuf),
}

/// Deletes the checkpoint of the model directory `dir` when `fresh`; says whether a run resumes.
pub fn prepare_checkpoint(dir: &Path, fresh: bool) -> Result<Checkpoint> {
    let checkpoint = retarget::learned::model::checkpoint_dir(dir);
    if !checkpoint.exists() {
        return Ok(Checkpoint::Absent);
    }
    if fresh {
        std::fs::remove_dir_all(&checkpoint).map_err(|source| Error::DeleteCheckpoint {
            path: checkpoint.clone(),
            source,
        })?;
        Ok(Checkpoint::Deleted(checkpoint))
    } else {
        Ok(Checkpoint::Resuming(checkpoint))
    }
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingReport {
    /// The losses per epoch (of the resumed run's earlier epochs too).
    pub history: Vec<EpochLoss>,
    /// Wall time of the run, s.
    pub seconds: f64,
    pub train_examples: usize,
    pub validation_examples: usize,
    /// The learned models' backend (`cpu` or `cuda`).
    pub backend: &'static str,
}

impl TrainingReport {
    fn of(history: &[EpochLoss], info: &retarget::learned::model::ModelInfo) -> Self {
        Self {
            history: history.to_vec(),
            seconds: info.seconds,
            train_examples: info.train_examples,
            validation_examples: info.validation_examples,
            backend: retarget::learned::backend_name(),
        }
    }
}

/// Ω's training: its mocap demos, the training options and the network's shape.
#[derive(Debug, Clone, PartialEq)]
pub struct RegressorOptions {
    /// Directories of mocap episodes (of every task: Ω is shared).
    pub episodes: Vec<PathBuf>,
    pub train: TrainOptions,
    /// The width of the attention layers.
    pub width: usize,
    pub layers: usize,
    pub heads: usize,
}

/// Ω's training data: its directory and the pairs (R_IK, H) of each mocap demo.
#[derive(Debug, Clone)]
pub struct RegressorData {
    /// Where Ω goes (MODELS/regressor).
    pub dir: PathBuf,
    pub episodes: Vec<PairEpisode>,
}

impl RegressorData {
    /// The frames of all the demos.
    pub fn frames(&self) -> usize {
        self.episodes.iter().map(|e| e.robot.len()).sum()
    }
}

/// Ω's training pairs from the mocap demos of every task; at least two demos (one to validate on).
pub fn regressor_data(options: &RegressorOptions) -> Result<RegressorData> {
    let hand = AllegroHand::builtin(HandSide::Right)?;
    let mut episodes = Vec::new();
    for task in ObjectKind::ALL {
        for frames in eval::demos(&options.episodes, task)? {
            episodes.push(rl::regressor_pairs(&frames, task, &hand)?);
        }
    }
    if episodes.len() < 2 {
        return Err(Error::TooFewRegressorDemos {
            found: episodes.len(),
            dirs: options.episodes.clone(),
        });
    }
    Ok(RegressorData {
        dir: rl::regressor_dir(&options.train.models),
        episodes,
    })
}

/// Trains Ω on `data` into its directory, reporting each step and epoch to `progress`.
pub fn train_regressor(
    options: &RegressorOptions,
    data: &RegressorData,
    progress: &mut dyn FnMut(Progress),
) -> Result<TrainingReport> {
    let config = RegressorConfig {
        width: options.width,
        layers: options.layers,
        heads: options.heads,
        feed_forward: 4 * options.width,
        ..RegressorConfig::default()
    };
    let train = options.train.config(TrainConfig {
        epochs: 30,
        batch: 256,
        learning_rate: 3e-4,
        weight_decay: 0.0,
        input_noise: 0.0,
        seed: 0,
    });
    let model = RegressorModel::fit(&data.episodes, &config, &train, &data.dir, progress)?;
    Ok(TrainingReport::of(&model.history, &model.info))
}

/// ψ's or Ψ's training: the task, ψ's mocap demos, the training options and the network's shape.
#[derive(Debug, Clone, PartialEq)]
pub struct ManifoldOptions {
    pub task: ObjectKind,
    /// ψ: directories of the task's mocap episodes. Ψ: not used (it trains on the triplets).
    pub episodes: Vec<PathBuf>,
    pub train: TrainOptions,
    /// Channels of every convolution.
    pub width: usize,
    /// Frames of the temporal kernel.
    pub kernel: usize,
    /// Pooling levels.
    pub levels: usize,
    /// Frames per window.
    pub window: usize,
    /// Frames between training windows.
    pub offset: usize,
}

/// A manifold's training data: its task, layout and directory, and a matrix per sequence.
#[derive(Debug, Clone)]
pub struct ManifoldData {
    pub task: ObjectKind,
    /// ψ's (O, H) or Ψ's (O, H, R).
    pub layout: Layout,
    /// Where the manifold goes (MODELS/TASK/manifold-oh or manifold-ohr).
    pub dir: PathBuf,
    /// Each sequence's name and rows.
    pub episodes: Vec<(String, ChannelMatrix)>,
}

impl ManifoldData {
    /// The frames of all the sequences.
    pub fn frames(&self) -> usize {
        self.episodes.iter().map(|(_, m)| m.frames()).sum()
    }
}

/// ψ's data: [O | H] of the task's mocap demos; at least two (one to validate on).
pub fn manifold_oh_data(options: &ManifoldOptions) -> Result<ManifoldData> {
    let task = options.task;
    if options.episodes.is_empty() {
        return Err(Error::NoManifoldEpisodes);
    }
    let episodes = eval::demos(&options.episodes, task)?
        .iter()
        .map(|f| Ok((f.name.clone(), rl::object_human(f)?)))
        .collect::<Result<Vec<_>>>()?;
    if episodes.len() < 2 {
        return Err(Error::TooFewManifoldDemos {
            task: task.name(),
            found: episodes.len(),
            dirs: options.episodes.clone(),
        });
    }
    Ok(ManifoldData {
        task,
        layout: Layout::object_human(),
        dir: rl::manifold_oh_dir(&options.train.models, task),
        episodes,
    })
}

/// Ψ's data: [O | H | R] of E's triplets of the task; at least two (one to validate on).
pub fn manifold_ohr_data(options: &ManifoldOptions) -> Result<ManifoldData> {
    let task = options.task;
    let triplets_dir = rl::triplets_dir(&options.train.models, task);
    let triplets = Triplet::read_all(&triplets_dir).map_err(|source| Error::NoTriplets {
        task: task.name(),
        models: options.train.models.clone(),
        source: Box::new(source),
    })?;
    let episodes = triplets
        .iter()
        .map(|t| Ok((t.name.clone(), t.object_human_robot()?)))
        .collect::<Result<Vec<_>>>()?;
    if episodes.len() < 2 {
        return Err(Error::TooFewTriplets {
            found: episodes.len(),
            dir: triplets_dir,
        });
    }
    Ok(ManifoldData {
        task,
        layout: Layout::object_human_robot(),
        dir: rl::manifold_ohr_dir(&options.train.models, task),
        episodes,
    })
}

/// Trains ψ or Ψ on `data` into its directory, reporting each step and epoch to `progress`. The
/// training defaults are LAMA's weight decay and input noise, with a higher learning rate and
/// fewer epochs than its 1e-4 × 250, for a CPU.
pub fn train_manifold(
    options: &ManifoldOptions,
    data: &ManifoldData,
    progress: &mut dyn FnMut(Progress),
) -> Result<TrainingReport> {
    let config = ManifoldConfig {
        width: options.width,
        kernel: options.kernel,
        levels: options.levels,
        window: options.window,
        ..ManifoldConfig::new(data.layout.clone())
    };
    let train = options.train.config(TrainConfig {
        epochs: 40,
        batch: 32,
        learning_rate: 5e-4,
        weight_decay: 1e-5,
        input_noise: 0.01,
        seed: 0,
    });
    let model = ManifoldModel::fit(
        Some(data.task.name()),
        &data.episodes,
        &config,
        &train,
        options.offset,
        &data.dir,
        progress,
    )?;
    Ok(TrainingReport::of(&model.history, &model.info))
}

/// E's run over a task's teleop demos: where they are, the models, H_init and the latent's
/// optimisation.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthesisOptions {
    pub task: ObjectKind,
    /// Directories of the task's teleop episodes (O, R).
    pub episodes: Vec<PathBuf>,
    /// The models directory: Ω from MODELS/regressor, ψ from MODELS/TASK/manifold-oh.
    pub models: PathBuf,
    pub init: HumanInit,
    /// Where the triplets go (default: MODELS/TASK/triplets, where Ψ's training reads them).
    pub out: Option<PathBuf>,
    pub latent: LatentConfig,
}

/// E ready to run: the task's teleop demos (the failed ones too), Ω where H_init needs it, ψ,
/// and where the triplets go.
#[derive(Debug)]
pub struct Synthesis {
    pub task: ObjectKind,
    pub init: HumanInit,
    pub demos: Vec<EpisodeFrames>,
    pub omega: Option<RegressorModel>,
    pub psi: ManifoldModel,
    /// Where the triplets and their contact table go.
    pub dir: PathBuf,
    pub latent: LatentConfig,
}

impl Synthesis {
    /// Loads the task's teleop demos (at least one), Ω (for H_init = Ω(R)) and ψ.
    pub fn load(options: &SynthesisOptions) -> Result<Self> {
        let task = options.task;
        // Failed teleop demos too: their O is still what the robot's R made of the object, which
        // is what a triplet pairs.
        let demos = eval::demos_of_kind(&options.episodes, task, EpisodeKind::Teleop, true)?;
        if demos.is_empty() {
            return Err(Error::NoTeleopDemos {
                task: task.name(),
                dirs: options.episodes.clone(),
            });
        }
        let omega = match options.init {
            HumanInit::Regressor => Some(
                RegressorModel::load(&rl::regressor_dir(&options.models))
                    .map_err(|source| Error::Regressor(Box::new(source)))?,
            ),
            HumanInit::ZeroPose => None,
        };
        let psi =
            ManifoldModel::load(&rl::manifold_oh_dir(&options.models, task)).map_err(|source| {
                Error::ManifoldOh {
                    task: task.name(),
                    source: Box::new(source),
                }
            })?;
        let dir = options
            .out
            .clone()
            .unwrap_or_else(|| rl::triplets_dir(&options.models, task));
        Ok(Self {
            task,
            init: options.init,
            demos,
            omega,
            psi,
            dir,
            latent: options.latent.clone(),
        })
    }

    /// The demos marked as failures of the task.
    pub fn failed(&self) -> usize {
        self.demos
            .iter()
            .filter(|d| d.outcome == Some(episode::Outcome::Failure))
            .count()
    }

    /// The latent iterations of the whole run (per window, every demo).
    pub fn iterations(&self) -> usize {
        self.demos.len() * self.latent.iterations
    }

    /// E on every demo in turn, each triplet written to the directory as it is made:
    /// `on_iteration` gets the demo's name and the loss of each latent iteration, `on_triplet`
    /// each triplet with its file and the seconds it took (an error of it stops the run).
    pub fn run(
        &self,
        on_iteration: &mut dyn FnMut(&str, f64),
        on_triplet: &mut dyn FnMut(&Triplet, &Path, f64) -> std::io::Result<()>,
    ) -> Result<Vec<Triplet>> {
        let mut triplets = Vec::with_capacity(self.demos.len());
        for frames in &self.demos {
            let started = Instant::now();
            let t = rl::synthesize(
                frames,
                self.task,
                self.init,
                self.omega.as_ref(),
                &self.psi,
                &self.latent,
                &mut |_, loss| on_iteration(&frames.name, loss),
            )?;
            let path = t.write(&self.dir)?;
            on_triplet(&t, &path, started.elapsed().as_secs_f64()).map_err(Error::Progress)?;
            triplets.push(t);
        }
        Ok(triplets)
    }
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    sum / n.max(1) as f64
}

/// The paper's Table 1 for one task: contact distance and penetration of the fingertips and
/// mid-joints, H_init against the refined H, mean over the triplets (mm).
pub fn contact_table(task: ObjectKind, triplets: &[Triplet]) -> String {
    let row = |name: &str, pick: &dyn Fn(&Triplet) -> Contacts| {
        let m = |f: fn(&Contacts) -> f64| mean(triplets.iter().map(|t| f(&pick(t)) * 1e3));
        format!(
            "| {} | {name} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
            task.name(),
            m(|c| c.tip_distance),
            m(|c| c.tip_penetration),
            m(|c| c.midjoint_distance),
            m(|c| c.midjoint_penetration)
        )
    };
    let mut s = String::from(
        "| task | hand | tip contact distance (mm) | tip penetration (mm) | mid-joint contact distance (mm) | mid-joint penetration (mm) |\n|---|---|---|---|---|---|\n",
    );
    s += &row("H_init", &|t| t.contacts_init);
    s += &row("refined H", &|t| t.contacts);
    if triplets.iter().all(|t| t.contacts_glove.is_some()) {
        s += &row("the operator's glove H", &|t| {
            t.contacts_glove.unwrap_or_default()
        });
    }
    s
}

/// Writes a contact table as `contacts.md` in `dir` and gives its path.
pub fn write_contact_table(dir: &Path, table: &str) -> Result<PathBuf> {
    let path = dir.join("contacts.md");
    std::fs::write(&path, table).map_err(|source| Error::Write {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

/// A human demo to retarget: its frames and its task (the first object it tracks).
#[derive(Debug, Clone)]
pub struct Demo {
    pub frames: EpisodeFrames,
    pub task: ObjectKind,
}

impl Demo {
    /// The episode in `dir` (one whose log is cut or damaged as `damaged` says) as a demo.
    pub fn load(dir: &Path, damaged: Damaged) -> Result<Self> {
        let episode = Episode::load_with(dir, damaged).map_err(|source| Error::LoadEpisode {
            path: dir.to_path_buf(),
            source: Box::new(source),
        })?;
        let frames = EpisodeFrames::from_episode(&episode)?;
        let task = episode
            .meta
            .objects
            .first()
            .and_then(|o| ObjectKind::from_name(o))
            .ok_or_else(|| Error::NoTaskObject {
                path: dir.to_path_buf(),
            })?;
        Ok(Self { frames, task })
    }

    /// Retargets the demo with `method` and saves R to `out` as `rig replay` reads it.
    pub fn retarget_to_file(&self, method: &Method, out: &Path) -> Result<RetargetReport> {
        let started = Instant::now();
        let r = method::retarget_demo(&self.frames, self.task, method, 0.0, 0)?;
        let seconds = started.elapsed().as_secs_f64();
        TrajectoryFile::from_trajectory(&r)?.save(out)?;
        Ok(RetargetReport {
            frames: r.len(),
            duration_s: r.duration(),
            seconds,
        })
    }
}

/// What retargeting a demo made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetargetReport {
    /// The frames of R.
    pub frames: usize,
    /// R's (the demo's) duration, s.
    pub duration_s: f64,
    /// Wall time of the retargeting (not of the saving), s.
    pub seconds: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_options_override_the_models_defaults_and_set_the_seed() {
        let options = TrainOptions {
            models: PathBuf::from("models"),
            epochs: Some(3),
            batch: None,
            learning_rate: Some(1e-3),
            seed: 7,
            fresh: false,
        };
        let defaults = TrainConfig {
            epochs: 40,
            batch: 32,
            learning_rate: 5e-4,
            weight_decay: 1e-5,
            input_noise: 0.01,
            seed: 0,
        };
        let c = options.config(defaults);
        assert_eq!(
            (c.epochs, c.batch, c.learning_rate, c.seed),
            (3, 32, 1e-3, 7)
        );
        assert_eq!((c.weight_decay, c.input_noise), (1e-5, 0.01));
    }

    #[test]
    fn a_checkpoint_is_deleted_when_fresh_and_resumed_otherwise() -> Result<()> {
        let dir = tempfile::tempdir().map_err(Error::Progress)?;
        assert_eq!(prepare_checkpoint(dir.path(), true)?, Checkpoint::Absent);
        let checkpoint = retarget::learned::model::checkpoint_dir(dir.path());
        std::fs::create_dir_all(&checkpoint).map_err(Error::Progress)?;
        assert_eq!(
            prepare_checkpoint(dir.path(), false)?,
            Checkpoint::Resuming(checkpoint.clone())
        );
        assert_eq!(
            prepare_checkpoint(dir.path(), true)?,
            Checkpoint::Deleted(checkpoint.clone())
        );
        assert!(!checkpoint.exists());
        Ok(())
    }

    #[test]
    fn too_few_demos_read_as_the_commands_said() {
        let e = Error::TooFewManifoldDemos {
            task: "bottle",
            found: 1,
            dirs: vec![PathBuf::from("a"), PathBuf::from("b")],
        };
        assert_eq!(
            e.to_string(),
            "ψ needs at least 2 bottle mocap demos (one to validate on), found 1 in a, b"
        );
    }
}
