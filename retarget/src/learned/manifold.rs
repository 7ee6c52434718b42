//! ψ and Ψ: temporal convolutional autoencoders over windows of motion (the LAMA `conv3` family,
//! the same lab's design: Conv1d → ReLU → BatchNorm → MaxPool ×2 per level; the decoder mirrors
//! it with stride-2 transposed convolutions, the last one linear).

use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::pool::{MaxPool1d, MaxPool1dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Dropout, DropoutConfig, PaddingConfig1d};
use burn::prelude::*;
use burn::tensor::activation::relu;
use serde::{Deserialize, Serialize};

use super::LearnedError;
use super::data::{Layout, Stream};

/// The shape of a manifold. The defaults are LAMA's: kernel 25, 256 channels, 3 pooling levels,
/// a 120-frame window (4 s at 30 fps; latent 256 × 15), dropout 0.25.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifoldConfig {
    pub layout: Layout,
    pub width: usize,
    pub kernel: usize,
    pub levels: usize,
    pub window: usize,
    pub dropout: f64,
}

impl ManifoldConfig {
    pub fn new(layout: Layout) -> Self {
        Self {
            layout,
            width: 256,
            kernel: 25,
            levels: 3,
            window: 120,
            dropout: 0.25,
        }
    }

    /// Refuses shapes the network cannot have: an even kernel (no centred padding), a window
    /// that does not halve `levels` times, a zero size.
    pub fn check(&self) -> Result<(), LearnedError> {
        let bad = |what: String| Err(LearnedError::Config(what));
        if self.width == 0 || self.levels == 0 || self.layout.channels() == 0 {
            return bad(format!(
                "a manifold needs a width, levels and channels (width {}, levels {}, channels {})",
                self.width,
                self.levels,
                self.layout.channels()
            ));
        }
        if self.kernel.is_multiple_of(2) {
            return bad(format!(
                "the kernel must be odd to be centred, got {}",
                self.kernel
            ));
        }
        let div = 1usize << self.levels;
        if self.window == 0 || !self.window.is_multiple_of(div) {
            return bad(format!(
                "a window of {} frames does not halve {} times (use a multiple of {div})",
                self.window, self.levels
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad(format!("dropout {} is not in [0, 1)", self.dropout));
        }
        Ok(())
    }

    /// Frames of the latent per window.
    pub fn latent_frames(&self) -> usize {
        self.window >> self.levels
    }

    /// A new network with weights drawn from `seed`.
    pub fn init(&self, device: &Device, seed: u64) -> Result<Manifold, LearnedError> {
        self.check()?;
        let _turn = super::train::training_turn();
        device.seed(seed);
        let c = self.layout.channels();
        let pad = self.kernel / 2;
        let encoder = (0..self.levels)
            .map(|level| EncoderLevel {
                // LAMA has no dropout before its last level.
                dropout: DropoutConfig::new(if level + 1 < self.levels {
                    self.dropout
                } else {
                    0.0
                })
                .init(),
                conv: Conv1dConfig::new(
                    if level == 0 { c } else { self.width },
                    self.width,
                    self.kernel,
                )
                .with_padding(PaddingConfig1d::Explicit(pad, pad))
                .init(device),
                norm: BatchNormConfig::new(self.width).init(device),
                pool: MaxPool1dConfig::new(2).init(),
            })
            .collect();
        let decoder = (0..self.levels - 1)
            .map(|_| DecoderLevel {
                dropout: DropoutConfig::new(self.dropout).init(),
                conv: self.upsampling(self.width, device),
                norm: BatchNormConfig::new(self.width).init(device),
            })
            .collect();
        Ok(super::train::materialise(Manifold {
            encoder,
            decoder,
            output: self.upsampling(c, device),
        }))
    }

    /// A transposed convolution that doubles the frames: (T − 1)·2 − 2·pad + kernel + 1 = 2T.
    fn upsampling(&self, out: usize, device: &Device) -> ConvTranspose1d {
        ConvTranspose1dConfig::new([self.width, out], self.kernel)
            .with_stride(2)
            .with_padding(self.kernel / 2)
            .with_padding_out(1)
            .init(device)
    }
}

#[derive(Module, Debug)]
pub struct EncoderLevel {
    dropout: Dropout,
    conv: Conv1d,
    norm: BatchNorm,
    pool: MaxPool1d,
}

#[derive(Module, Debug)]
pub struct DecoderLevel {
    dropout: Dropout,
    conv: ConvTranspose1d,
    norm: BatchNorm,
}

/// A motion manifold: `encode` maps normalised windows `[batch, channels, window]` to latents
/// `[batch, width, window / 2^levels]`, `decode` maps them back.
#[derive(Module, Debug)]
pub struct Manifold {
    encoder: Vec<EncoderLevel>,
    decoder: Vec<DecoderLevel>,
    output: ConvTranspose1d,
}

impl Manifold {
    pub fn encode(&self, x: Tensor<3>) -> Tensor<3> {
        self.encoder.iter().fold(x, |x, level| {
            let x = level.conv.forward(level.dropout.forward(x));
            level.pool.forward(level.norm.forward(relu(x)))
        })
    }

    pub fn decode(&self, z: Tensor<3>) -> Tensor<3> {
        let x = self.decoder.iter().fold(z, |x, level| {
            let x = level.conv.forward(level.dropout.forward(x));
            level.norm.forward(relu(x))
        });
        self.output.forward(x)
    }

    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.decode(self.encode(x))
    }
}

/// The reconstruction loss: the mean squared error of each stream (normalised units), summed
/// over the streams, so that the 9 channels of O weigh as much as the 81 of H.
pub fn stream_loss(layout: &Layout, prediction: Tensor<3>, target: Tensor<3>) -> Tensor<1> {
    streams_loss(layout, &layout.streams, prediction, target)
}

/// Only the named streams' part of the loss.
pub fn streams_loss(
    layout: &Layout,
    streams: &[Stream],
    prediction: Tensor<3>,
    target: Tensor<3>,
) -> Tensor<1> {
    let mut total: Option<Tensor<1>> = None;
    for stream in streams {
        let Some(r) = layout.range(*stream) else {
            continue;
        };
        let err = (prediction.clone().slice(s![.., r.clone(), ..])
            - target.clone().slice(s![.., r, ..]))
        .powi_scalar(2)
        .mean();
        total = Some(match total {
            Some(t) => t + err,
            None => err,
        });
    }
    total.unwrap_or_else(|| Tensor::zeros([1], &prediction.device()))
}
