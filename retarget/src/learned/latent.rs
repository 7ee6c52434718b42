//! Latent optimisation through a frozen manifold (the paper's E and F): encode an initial motion,
//! then move the latent so that the decoded motion's object stream matches the given object
//! trajectory, over sliding windows that are optimised together and held to agree where they
//! overlap.

use burn::optim::{AdamConfig, Optimizer};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::LearnedError;
use super::data::{Stream, window, window_starts};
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
    let c = layout.channels();
    if initial.channels() != c || normaliser.channels() != c {
        return Err(LearnedError::Data(format!(
            "the manifold over {} has {c} channels; the motion has {} and the normalisation {}",
            layout.name(),
            initial.channels(),
            normaliser.channels()
        )));
    }
    let n = initial.frames();
    if n == 0 {
        return Err(LearnedError::Data("an empty motion has no latent".into()));
    }
    let w = config.window;
    let stride = latent.stride.unwrap_or(w / 2).clamp(1, w);
    let starts = window_starts(n, w, stride);
    let k = starts.len();
    let normed = ChannelMatrix::new(n, c, normaliser.normalise(initial.as_slice()))?;
    let mut channels_first = vec![0.0f32; k * c * w];
    for (i, &s) in starts.iter().enumerate() {
        let rows = window(&normed, s, w);
        for t in 0..w {
            for ch in 0..c {
                channels_first[(i * c + ch) * w + t] = rows[t * c + ch];
            }
        }
    }
    let x0 = Tensor::<3>::from_data(TensorData::new(channels_first.clone(), [k, c, w]), device);
    let ranges: Vec<_> = matched.iter().filter_map(|s| layout.range(*s)).collect();
    if ranges.is_empty() {
        return Err(LearnedError::Config(format!(
            "none of the streams to match is in the manifold over {}",
            layout.name()
        )));
    }
    // Per window: the matched streams' mean squared error.
    let window_losses = |y: Tensor<3>| -> Tensor<1> {
        let mut total: Option<Tensor<1>> = None;
        for r in &ranges {
            let err = (y.clone().slice(s![.., r.clone(), ..])
                - x0.clone().slice(s![.., r.clone(), ..]))
            .powi_scalar(2)
            .mean_dim(2)
            .mean_dim(1)
            .reshape([k]);
            total = Some(match total {
                Some(t) => t + err,
                None => err,
            });
        }
        total.unwrap_or_else(|| Tensor::zeros([k], device))
    };
    // Pairs of neighbouring windows and how far apart they start.
    let overlaps: Vec<(usize, usize)> = (0..k.saturating_sub(1))
        .filter_map(|i| {
            let d = starts[i + 1] - starts[i];
            (d < w).then_some((i, d))
        })
        .collect();

    let z0 = manifold.encode(x0.clone());
    let initial_losses = to_vec(window_losses(manifold.decode(z0.clone())))?;
    let adam = AdamConfig::new().build();
    let mut state = None;
    let mut z = z0.clone().autodiff().require_grad();
    for iteration in 0..latent.iterations {
        let y = manifold.decode(z.clone());
        let mut loss = window_losses(y.clone()).mean();
        if latent.consistency > 0.0 && !overlaps.is_empty() {
            let mut consistency: Option<Tensor<1>> = None;
            for &(i, d) in &overlaps {
                let a = y.clone().slice(s![i..i + 1, .., d..w]);
                let b = y.clone().slice(s![i + 1..i + 2, .., 0..w - d]);
                let e = (a - b).powi_scalar(2).mean();
                consistency = Some(match consistency {
                    Some(t) => t + e,
                    None => e,
                });
            }
            if let Some(cons) = consistency {
                loss = loss + cons.mul_scalar(latent.consistency / overlaps.len() as f32);
            }
        }
        if latent.prior > 0.0 {
            let p = (z.clone() - z0.clone().autodiff()).powi_scalar(2).mean();
            loss = loss + p.mul_scalar(latent.prior);
        }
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
        let Some(mut g) = z.grad(&grads) else {
            return Err(LearnedError::Data(
                "no gradient reached the latent (is the manifold frozen on the plain device?)"
                    .into(),
            ));
        };
        if latent.clip > 0.0 {
            let norm = scalar(&g.clone().powi_scalar(2).sum().sqrt());
            if norm > latent.clip as f64 {
                g = g.mul_scalar(latent.clip as f64 / norm);
            }
        }
        let (next, s) = adam.step(latent.learning_rate, z.inner(), g, state);
        state = s;
        z = next.autodiff().require_grad();
    }
    let y = manifold.decode(z.inner());
    let final_losses = to_vec(window_losses(y.clone()))?;
    let decoded = to_vec(y.reshape([k * c * w]))?;

    // Stitch: every frame is the taper-weighted mean of the windows that cover it (a raised
    // cosine over each window, so neighbours cross-fade); a rejected window contributes the
    // initial motion instead of its decoding.
    let taper: Vec<f32> = (0..w)
        .map(|t| 0.5 - 0.5 * (2.0 * std::f32::consts::PI * (t as f32 + 0.5) / w as f32).cos())
        .collect();
    let mut sum = vec![0.0f32; n * c];
    let mut weight = vec![0.0f32; n];
    let mut rejected = 0;
    for (i, &s) in starts.iter().enumerate() {
        let reject = final_losses[i] >= initial_losses[i];
        rejected += reject as usize;
        let source = if reject { &channels_first } else { &decoded };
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
    let mean = |v: &[f32]| v.iter().map(|x| *x as f64).sum::<f64>() / v.len().max(1) as f64;
    let report = LatentReport {
        windows: k,
        rejected,
        initial_loss: mean(&initial_losses),
        final_loss: mean(
            &final_losses
                .iter()
                .zip(&initial_losses)
                .map(|(f, i)| f.min(*i))
                .collect::<Vec<_>>(),
        ),
        iterations: latent.iterations,
    };
    Ok((
        ChannelMatrix::new(n, c, normaliser.denormalise(&sum))?,
        report,
    ))
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, LearnedError> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| LearnedError::Data(format!("reading a tensor back: {e:?}")))
}
