//! Ω: the per-frame regressor from the robot hand to the human hand (the paper's transformer:
//! 6 layers of 8-head self-attention, 256 wide).
//!
//! Its tokens are the robot hand's parts: the wrist pose and the four fingertips (FK, in the
//! robot wrist frame), each embedded to the model width with a learned token embedding; its
//! output is the 24 human finger points in the human wrist frame (H's channels 9..81). H's wrist
//! pose is not regressed: it is a change of frame through the registrations, known exactly to the
//! caller.

use burn::module::Module;
use burn::nn::transformer::{
    TransformerEncoder, TransformerEncoderConfig, TransformerEncoderInput,
};
use burn::nn::{Embedding, EmbeddingConfig, Linear, LinearConfig};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::LearnedError;
use crate::repr::{FrameRecord, HumanHandFrame, RobotActionFrame};
use crate::robots::{AllegroHand, Finger};

/// The robot hand's features: its wrist pose (9: position, 6D rotation) and the 4 fingertips in
/// the wrist frame (12).
pub const ROBOT_FEATURES: usize = 21;
/// What Ω predicts: H's 24 finger points in the wrist frame.
pub const HUMAN_FINGER_CHANNELS: usize = HumanHandFrame::CHANNELS - 9;
const TOKENS: usize = 5;

/// The robot hand of one R frame as Ω's input: the wrist pose, then the fingertips (FK of the
/// Allegro joints) in the robot wrist frame, in metres.
pub fn robot_hand_features(
    hand: &AllegroHand,
    action: &RobotActionFrame,
) -> crate::Result<[f32; ROBOT_FEATURES]> {
    let mut channels = [0.0f32; RobotActionFrame::CHANNELS];
    action.write_channels(&mut channels)?;
    let mut out = [0.0f32; ROBOT_FEATURES];
    out[..9].copy_from_slice(&channels[..9]);
    let tips = hand.fingertips(&action.hand)?;
    let wrist_from_palm = hand.wrist_to_palm();
    for (k, finger) in Finger::ALL.iter().enumerate() {
        let p = wrist_from_palm.isometry() * tips.get(*finger);
        out[9 + 3 * k] = p.x as f32;
        out[10 + 3 * k] = p.y as f32;
        out[11 + 3 * k] = p.z as f32;
    }
    Ok(out)
}

/// The shape of Ω; the defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegressorConfig {
    pub width: usize,
    pub heads: usize,
    pub layers: usize,
    pub feed_forward: usize,
    pub dropout: f64,
}

impl Default for RegressorConfig {
    fn default() -> Self {
        Self {
            width: 256,
            heads: 8,
            layers: 6,
            feed_forward: 1024,
            dropout: 0.1,
        }
    }
}

impl RegressorConfig {
    pub fn check(&self) -> Result<(), LearnedError> {
        if self.width == 0
            || self.heads == 0
            || self.layers == 0
            || !self.width.is_multiple_of(self.heads)
        {
            return Err(LearnedError::Config(format!(
                "a regressor of width {} cannot have {} heads and {} layers (the width must be \
                 a positive multiple of the heads)",
                self.width, self.heads, self.layers
            )));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(LearnedError::Config(format!(
                "dropout {} is not in [0, 1)",
                self.dropout
            )));
        }
        Ok(())
    }

    /// A new network with weights drawn from `seed`.
    pub fn init(&self, device: &Device, seed: u64) -> Result<Regressor, LearnedError> {
        self.check()?;
        let _turn = super::train::training_turn();
        device.seed(seed);
        Ok(super::train::materialise(Regressor {
            wrist: LinearConfig::new(9, self.width).init(device),
            tip: LinearConfig::new(3, self.width).init(device),
            token: EmbeddingConfig::new(TOKENS, self.width).init(device),
            encoder: TransformerEncoderConfig::new(
                self.width,
                self.feed_forward,
                self.heads,
                self.layers,
            )
            .with_dropout(self.dropout)
            .with_norm_first(true)
            .init(device),
            head: LinearConfig::new(TOKENS * self.width, HUMAN_FINGER_CHANNELS).init(device),
        }))
    }
}

/// Ω. Input `[batch, 21]` and output `[batch, 72]`, both normalised.
#[derive(Module, Debug)]
pub struct Regressor {
    wrist: Linear,
    tip: Linear,
    token: Embedding,
    encoder: TransformerEncoder,
    head: Linear,
}

impl Regressor {
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let [batch, _] = x.dims();
        let device = x.device();
        let wrist = self
            .wrist
            .forward(x.clone().slice(s![.., 0..9]))
            .unsqueeze_dim::<3>(1);
        let tips = self
            .tip
            .forward(x.slice(s![.., 9..ROBOT_FEATURES]).reshape([batch, 4, 3]));
        let ids = Tensor::<1, Int>::arange(0..TOKENS as i64, &device).unsqueeze_dim::<2>(0);
        let tokens = Tensor::cat(vec![wrist, tips], 1) + self.token.forward(ids);
        let encoded = self.encoder.forward(TransformerEncoderInput::new(tokens));
        let width = encoded.dims()[2];
        self.head.forward(encoded.reshape([batch, TOKENS * width]))
    }
}

/// H's finger channels of a human hand frame.
pub fn human_finger_channels(
    frame: &HumanHandFrame,
) -> crate::Result<[f32; HUMAN_FINGER_CHANNELS]> {
    let mut all = [0.0f32; HumanHandFrame::CHANNELS];
    frame.write_channels(&mut all)?;
    let mut out = [0.0f32; HUMAN_FINGER_CHANNELS];
    out.copy_from_slice(&all[9..]);
    Ok(out)
}
