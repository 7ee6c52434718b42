//! The learned retargeter of the paper (§III) with burn: Ω (robot hand → human hand), the motion
//! manifolds ψ over (O, H) and Ψ over (O, H, R), and the latent optimisation behind E (triplet
//! synthesis) and F (retargeting).
//!
//! Models run on burn's pure-Rust `flex` CPU backend; with the `cuda` feature, on the first
//! NVIDIA GPU. Every model directory holds `card.json` (the configuration, the normalisation
//! and the training history) and the weights twice: `model.safetensors` (PyTorch's names and
//! layout, for numpy and PyTorch; read first) and `model.bpk` (burnpack).

pub mod data;
pub mod latent;
pub mod manifold;
pub mod model;
pub mod regressor;
pub mod train;

use std::path::{Path, PathBuf};

use burn::prelude::Device;

pub use data::{Layout, Normaliser, Stream};
pub use latent::{LatentConfig, LatentReport};
pub use manifold::{Manifold, ManifoldConfig};
pub use model::{ManifoldModel, RegressorModel};
pub use regressor::{Regressor, RegressorConfig};
pub use train::{Checkpoint, EpochLoss, Progress, Samples, TrainConfig};

/// Errors of the learned models; each names the file, the configuration value or the data at
/// fault.
#[derive(Debug, thiserror::Error)]
pub enum LearnedError {
    #[error("invalid model configuration: {0}")]
    Config(String),
    #[error("training data: {0}")]
    Data(String),
    #[error("{}: {detail}", path.display())]
    File { path: PathBuf, detail: String },
    #[error(
        "training diverged at epoch {epoch}, step {step}: the loss is {value} (lower the \
         learning rate)"
    )]
    Diverged {
        epoch: usize,
        step: usize,
        value: f64,
    },
    #[error(transparent)]
    Kinematics(#[from] crate::Error),
}

impl LearnedError {
    pub(crate) fn io(path: &Path, e: std::io::Error) -> Self {
        Self::File {
            path: path.to_path_buf(),
            detail: e.to_string(),
        }
    }

    pub(crate) fn json(path: &Path, e: serde_json::Error) -> Self {
        Self::File {
            path: path.to_path_buf(),
            detail: format!("not a valid file of this kind: {e}"),
        }
    }

    pub(crate) fn record(path: &Path, e: impl std::fmt::Debug) -> Self {
        Self::File {
            path: path.to_path_buf(),
            detail: format!("cannot read or write the weights: {e:?}"),
        }
    }
}

/// The device models run on: the first CUDA GPU with the `cuda` feature, else burn's `flex`
/// CPU backend.
pub fn device() -> Device {
    #[cfg(feature = "cuda")]
    {
        Device::cuda(0)
    }
    #[cfg(not(feature = "cuda"))]
    {
        Device::flex()
    }
}

/// The name of the backend [`device`] picks, for reports.
pub fn backend_name() -> &'static str {
    if cfg!(feature = "cuda") {
        "cuda"
    } else {
        "flex (CPU)"
    }
}
