//! Latent optimisation through a frozen manifold (the paper's E and F): encode an initial motion,
//! then move the latent so that the decoded motion's object stream matches the given object
//! trajectory, over sliding windows that are optimised together and held to agree where they
//! overlap.

use std::ops::Range;

use burn::optim::{AdamConfig, Optimizer};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::LearnedError;
use super::data::{Layout, Normaliser, Stream, window, window_starts};
use super::manifold::Manifold;
use super::model::ManifoldModel;
use super::train::scalar;
use crate::repr::ChannelMatrix;

/// How the latent is optimised. The defaults start from LAMA's (Adam, lr 0.005, gradient norm
/// clipped at 0.5) with fewer iterations: on two CPU cores, 500 per window is minutes per demo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentConfig {
    pub iterations: usize,
    pub learning_rate: f64,
    /// Frames between window starts; `None`: half a window.
    pub stride: Option<usize>,
    /// Weight of the overlap-consistency term (mean squared difference of two windows' outputs
    /// on their shared frames, normalised units).
    pub consistency: f32,
    /// Weight of ‖l − l_init‖² (mean over the latent): keeps the motion near the initial one
    /// where the object does not say otherwise.
    pub prior: f32,
    pub clip: f32,
}

impl Default for LatentConfig {
    fn default() -> Self {
        Self {
            iterations: 150,
            learning_rate: 5e-3,
            stride: None,
            consistency: 1.0,
            prior: 1e-3,
            clip: 0.5,
        }
    }
}

/// What an optimisation did.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LatentReport {
    pub windows: usize,
    /// Windows whose object loss did not improve: their frames keep the initial motion
    /// (MocapEvery's rule).
    pub rejected: usize,
    /// The matched streams' loss (normalised units, mean over windows) of the initial latent's
    /// decoding and of the optimised one.
    pub initial_loss: f64,
    pub final_loss: f64,
    pub iterations: usize,
}

/// Optimises the latent of `initial` (all of the manifold's streams, in physical units, one row
/// per frame) so that the decoded `matched` streams follow `initial`'s, and returns the decoded
/// motion (the same frames and channels) with a report; `progress` hears each iteration's loss.
pub fn optimise(
    model: &ManifoldModel,
    initial: &ChannelMatrix,
    matched: &[Stream],
    latent: &LatentConfig,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<(ChannelMatrix, LatentReport), LearnedError> {
    // Frozen: `valid()` when trained or loaded, on the plain device.
    let manifold = &model.net;
    let (config, normaliser) = (&model.config, &model.normaliser);
    let device = &super::device();
    let layout = &config.layout;
    check_motion(layout, initial, normaliser)?;
    let (n, c) = (initial.frames(), layout.channels());
    let w = config.window;
    let stride = latent.stride.unwrap_or(w / 2).clamp(1, w);
    let normed = ChannelMatrix::new(n, c, normaliser.normalise(initial.as_slice()))?;
    let windows = Windows::new(&normed, w, stride);
    let objective = Objective::new(&windows, layout, matched, latent, device)?;

    let z0 = manifold.encode(objective.x0.clone());
    let initial_losses = to_vec(objective.window_losses(manifold.decode(z0.clone())))?;
    let z = objective.descend(manifold, z0, progress)?;
    let y = manifold.decode(z);
    let final_losses = to_vec(objective.window_losses(y.clone()))?;
    let decoded = to_vec(y.reshape([windows.count() * c * w]))?;

    let rejected: Vec<bool> = final_losses
        .iter()
        .zip(&initial_losses)
        .map(|(f, i)| f >= i)
        .collect();
    let stitched = windows.stitch(&decoded, &rejected);
    let report = LatentReport::new(&initial_losses, &final_losses, &rejected, latent.iterations);
    Ok((
        ChannelMatrix::new(n, c, normaliser.denormalise(&stitched))?,
        report,
    ))
}

impl ManifoldModel {
    /// The latent optimisation of E and F: see [`latent::optimise`](optimise).
    pub fn optimise(
        &self,
        initial: &ChannelMatrix,
        matched: &[Stream],
        config: &LatentConfig,
        progress: &mut dyn FnMut(usize, f64),
    ) -> Result<(ChannelMatrix, LatentReport), LearnedError> {
        optimise(self, initial, matched, config, progress)
    }
}

/// Refuses a motion whose channels are not the manifold's (or not its normalisation's), and an
/// empty one.
fn check_motion(
    layout: &Layout,
    initial: &ChannelMatrix,
    normaliser: &Normaliser,
) -> Result<(), LearnedError> {
    let c = layout.channels();
    if initial.channels() != c || normaliser.channels() != c {
        return Err(LearnedError::Data(format!(
            "the manifold over {} has {c} channels; the motion has {} and the normalisation {}",
            layout.name(),
            initial.channels(),
            normaliser.channels()
        )));
    }
    if initial.frames() == 0 {
        return Err(LearnedError::Data("an empty motion has no latent".into()));
    }
    Ok(())
}

/// The sliding windows over a normalised motion that are optimised together.
struct Windows {
    frames: usize,
    channels: usize,
    len: usize,
    starts: Vec<usize>,
    /// The initial motion of each window, channels first: `[window, channel, frame]`.
    channels_first: Vec<f32>,
}

impl Windows {
    /// Windows of `len` frames every `stride` frames of `normed`, the last one ending at its end.
    fn new(normed: &ChannelMatrix, len: usize, stride: usize) -> Self {
        let (frames, c) = (normed.frames(), normed.channels());
        let starts = window_starts(frames, len, stride);
        let mut channels_first = vec![0.0f32; starts.len() * c * len];
        for (i, &s) in starts.iter().enumerate() {
            let rows = window(normed, s, len);
            for t in 0..len {
                for ch in 0..c {
                    channels_first[(i * c + ch) * len + t] = rows[t * c + ch];
                }
            }
        }
        Self {
            frames,
            channels: c,
            len,
            starts,
            channels_first,
        }
    }

    /// Number of windows.
    fn count(&self) -> usize {
        self.starts.len()
    }

    /// Pairs of neighbouring windows that overlap: the first's index and how far apart they
    /// start.
    fn overlaps(&self) -> Vec<(usize, usize)> {
        (0..self.count().saturating_sub(1))
            .filter_map(|i| {
                let d = self.starts[i + 1] - self.starts[i];
                (d < self.len).then_some((i, d))
            })
            .collect()
    }

    /// Every frame as the taper-weighted mean of the windows that cover it (a raised cosine over
    /// each window, so neighbours cross-fade); a rejected window contributes the initial motion
    /// instead of its `decoded` one (laid out like `channels_first`).
    fn stitch(&self, decoded: &[f32], rejected: &[bool]) -> Vec<f32> {
        let (n, c, w) = (self.frames, self.channels, self.len);
        let taper: Vec<f32> = (0..w)
            .map(|t| 0.5 - 0.5 * (2.0 * std::f32::consts::PI * (t as f32 + 0.5) / w as f32).cos())
            .collect();
        let mut sum = vec![0.0f32; n * c];
        let mut weight = vec![0.0f32; n];
        for (i, &s) in self.starts.iter().enumerate() {
            let source = if rejected[i] {
                self.channels_first.as_slice()
            } else {
                decoded
            };
            for t in 0..w {
                let frame = s + t;
                if frame >= n {
                    break;
                }
                weight[frame] += taper[t];
                for ch in 0..c {
                    sum[frame * c + ch] += taper[t] * source[(i * c + ch) * w + t];
                }
            }
        }
        for (frame, wsum) in weight.iter().enumerate() {
            for ch in 0..c {
                sum[frame * c + ch] /= wsum.max(f32::EPSILON);
            }
        }
        sum
    }
}

/// The loss the latent descends: the matched streams' error per window, the windows'
/// disagreement where they overlap, and the pull back to the initial latent.
struct Objective<'a> {
    /// The initial windows, `[window, channel, frame]`.
    x0: Tensor<3>,
    /// Channels of the matched streams.
    ranges: Vec<Range<usize>>,
    overlaps: Vec<(usize, usize)>,
    windows: usize,
    len: usize,
    latent: &'a LatentConfig,
    device: &'a Device,
}

impl<'a> Objective<'a> {
    /// The objective over `windows`, refusing `matched` streams none of which is in `layout`.
    fn new(
        windows: &Windows,
        layout: &Layout,
        matched: &[Stream],
        latent: &'a LatentConfig,
        device: &'a Device,
    ) -> Result<Self, LearnedError> {
        let (k, c, w) = (windows.count(), windows.channels, windows.len);
        let x0 = Tensor::<3>::from_data(
            TensorData::new(windows.channels_first.clone(), [k, c, w]),
            device,
        );
        let ranges: Vec<_> = matched.iter().filter_map(|s| layout.range(*s)).collect();
        if ranges.is_empty() {
            return Err(LearnedError::Config(format!(
                "none of the streams to match is in the manifold over {}",
                layout.name()
            )));
        }
        Ok(Self {
            x0,
            ranges,
            overlaps: windows.overlaps(),
            windows: k,
            len: w,
            latent,
            device,
        })
    }

    /// Per window: the matched streams' mean squared error.
    fn window_losses(&self, y: Tensor<3>) -> Tensor<1> {
        let k = self.windows;
        self.ranges
            .iter()
            .map(|r| {
                (y.clone().slice(s![.., r.clone(), ..])
                    - self.x0.clone().slice(s![.., r.clone(), ..]))
                .powi_scalar(2)
                .mean_dim(2)
                .mean_dim(1)
                .reshape([k])
            })
            .reduce(|total, err| total + err)
            .unwrap_or_else(|| Tensor::zeros([k], self.device))
    }

    /// The summed mean squared difference of neighbouring windows' outputs on their shared
    /// frames; `None` when no windows overlap.
    fn overlap_disagreement(&self, y: &Tensor<3>) -> Option<Tensor<1>> {
        let w = self.len;
        self.overlaps
            .iter()
            .map(|&(i, d)| {
                let a = y.clone().slice(s![i..i + 1, .., d..w]);
                let b = y.clone().slice(s![i + 1..i + 2, .., 0..w - d]);
                (a - b).powi_scalar(2).mean()
            })
            .reduce(|total, e| total + e)
    }

    /// The whole loss of the decoding `y` of latent `z`, which started at `z0`.
    fn loss(&self, y: Tensor<3>, z: &Tensor<3>, z0: &Tensor<3>) -> Tensor<1> {
        let latent = self.latent;
        let mut loss = self.window_losses(y.clone()).mean();
        if latent.consistency > 0.0
            && let Some(cons) = self.overlap_disagreement(&y)
        {
            loss = loss + cons.mul_scalar(latent.consistency / self.overlaps.len() as f32);
        }
        if latent.prior > 0.0 {
            let p = (z.clone() - z0.clone().autodiff()).powi_scalar(2).mean();
            loss = loss + p.mul_scalar(latent.prior);
        }
        loss
    }

    /// Adam on the latent from `z0` through the frozen `manifold` for the configured
    /// iterations; returns the final latent on the plain device.
    fn descend(
        &self,
        manifold: &Manifold,
        z0: Tensor<3>,
        progress: &mut dyn FnMut(usize, f64),
    ) -> Result<Tensor<3>, LearnedError> {
        let latent = self.latent;
        let adam = AdamConfig::new().build();
        let mut state = None;
        let mut z = z0.clone().autodiff().require_grad();
        for iteration in 0..latent.iterations {
            let loss = self.loss(manifold.decode(z.clone()), &z, &z0);
            let value = scalar(&loss);
            if !value.is_finite() {
                return Err(LearnedError::Diverged {
                    epoch: 0,
                    step: iteration,
                    value,
                });
            }
            progress(iteration, value);
            let grads = loss.backward();
            let Some(g) = z.grad(&grads) else {
                return Err(LearnedError::Data(
                    "no gradient reached the latent (is the manifold frozen on the plain device?)"
                        .into(),
                ));
            };
            let g = clip_gradient(g, latent.clip);
            let (next, s) = adam.step(latent.learning_rate, z.inner(), g, state);
            state = s;
            z = next.autodiff().require_grad();
        }
        Ok(z.inner())
    }
}

/// The gradient scaled down to norm `clip` where it is longer (`clip` ≤ 0: as it is).
fn clip_gradient(g: Tensor<3>, clip: f32) -> Tensor<3> {
    if clip > 0.0 {
        let norm = scalar(&g.clone().powi_scalar(2).sum().sqrt());
        if norm > clip as f64 {
            return g.mul_scalar(clip as f64 / norm);
        }
    }
    g
}

impl LatentReport {
    /// The report of an optimisation from each window's initial and final loss and whether it
    /// was rejected.
    fn new(
        initial_losses: &[f32],
        final_losses: &[f32],
        rejected: &[bool],
        iterations: usize,
    ) -> Self {
        let mean = |v: &[f32]| v.iter().map(|x| *x as f64).sum::<f64>() / v.len().max(1) as f64;
        let kept: Vec<f32> = final_losses
            .iter()
            .zip(initial_losses)
            .map(|(f, i)| f.min(*i))
            .collect();
        Self {
            windows: rejected.len(),
            rejected: rejected.iter().filter(|r| **r).count(),
            initial_loss: mean(initial_losses),
            final_loss: mean(&kept),
            iterations,
        }
    }
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, LearnedError> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| LearnedError::Data(format!("reading a tensor back: {e:?}")))
}
