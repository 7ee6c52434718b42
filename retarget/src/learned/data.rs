//! Training data of the learned models: channel layouts, per-channel normalisation, windows and
//! the train / validation split.

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::LearnedError;
use crate::repr::{ChannelMatrix, FrameRecord, HumanHandFrame, ObjectFrame, RobotActionFrame};

/// One of the motion streams a manifold is built over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stream {
    /// O: the object's pose (9).
    Object,
    /// H: the human wrist and finger points (81).
    Human,
    /// R: the robot wrist and Allegro joints (25).
    Robot,
}

impl Stream {
    pub fn channels(self) -> usize {
        match self {
            Stream::Object => ObjectFrame::CHANNELS,
            Stream::Human => HumanHandFrame::CHANNELS,
            Stream::Robot => RobotActionFrame::CHANNELS,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Stream::Object => "O",
            Stream::Human => "H",
            Stream::Robot => "R",
        }
    }
}

/// Which streams a manifold's frames hold, in order: ψ is (O, H), Ψ is (O, H, R).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Layout {
    pub streams: Vec<Stream>,
}

impl Layout {
    /// ψ's frames: O then H (90 channels).
    pub fn object_human() -> Self {
        Self {
            streams: vec![Stream::Object, Stream::Human],
        }
    }

    /// Ψ's frames: O, H, then R (115 channels).
    pub fn object_human_robot() -> Self {
        Self {
            streams: vec![Stream::Object, Stream::Human, Stream::Robot],
        }
    }

    pub fn channels(&self) -> usize {
        self.streams.iter().map(|s| s.channels()).sum()
    }

    /// The channel range of a stream in a frame, if the layout has it.
    pub fn range(&self, stream: Stream) -> Option<std::ops::Range<usize>> {
        let mut start = 0;
        for s in &self.streams {
            if *s == stream {
                return Some(start..start + s.channels());
            }
            start += s.channels();
        }
        None
    }

    pub fn name(&self) -> String {
        let names: Vec<&str> = self.streams.iter().map(|s| s.name()).collect();
        format!("({})", names.join(", "))
    }

    /// The smallest standard deviation of each channel of a frame for the manifolds'
    /// normalisation: the scale below which a change does not matter to the task, so that a
    /// channel that hardly moves in the training demos is not blown up when a new motion moves it.
    /// An upright bowl's axes' z components (two of its 6D rotation entries) spread by only
    /// 0.017–0.022 over the human demos; the robot demos tilt them by up to 0.99 and 0.47, 58 and
    /// 22 of those deviations, so they dominated the latent optimisation's O loss (a squared 3400
    /// and 460 against 4–7 for the position channels) and E traded the hand away for them.
    pub fn std_floors(&self) -> Vec<f32> {
        let mut floors = Vec::with_capacity(self.channels());
        for stream in &self.streams {
            // Every stream starts with a pose: position (m), then the 6D rotation.
            floors.extend([POSITION_FLOOR; 3]);
            floors.extend([ROTATION_FLOOR; 6]);
            let rest = stream.channels() - 9;
            floors.extend(std::iter::repeat_n(
                match stream {
                    Stream::Object => 0.0,
                    Stream::Human => FINGER_POINT_FLOOR,
                    Stream::Robot => JOINT_FLOOR,
                },
                rest,
            ));
        }
        floors
    }
}

/// The manifolds' normalisation floors ([`Layout::std_floors`]): 1 cm of a position, 0.05 of a
/// 6D rotation entry (about 3°), 5 mm of a finger point, 0.05 rad of an Allegro joint.
pub const POSITION_FLOOR: f32 = 0.01;
pub const ROTATION_FLOOR: f32 = 0.05;
pub const FINGER_POINT_FLOOR: f32 = 0.005;
pub const JOINT_FLOOR: f32 = 0.05;

/// The smallest standard deviation a channel is divided by: a channel that (nearly) never moves
/// in the training set (a joint at its limit, a rotation entry of an upright object) keeps its
/// scale instead of being blown up.
pub const MIN_STD: f32 = 1e-3;

/// Per-channel mean and standard deviation of a training set; stored with the model, so that a
/// model is always fed data scaled the way it was trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Normaliser {
    /// Mean and standard deviation (floored at [`MIN_STD`]) of every channel over all frames of
    /// all sequences.
    pub fn fit<'a>(
        sequences: impl IntoIterator<Item = &'a ChannelMatrix>,
    ) -> Result<Self, LearnedError> {
        Self::fit_floored(sequences, &[])
    }

    /// As [`Normaliser::fit`], channel `c`'s standard deviation floored at `floors[c]` where
    /// that is larger than [`MIN_STD`] (`floors` may be empty, or must have a floor for every
    /// channel).
    pub fn fit_floored<'a>(
        sequences: impl IntoIterator<Item = &'a ChannelMatrix>,
        floors: &[f32],
    ) -> Result<Self, LearnedError> {
        let mut sum: Vec<f64> = Vec::new();
        let mut sum_sq: Vec<f64> = Vec::new();
        let mut count = 0usize;
        for m in sequences {
            if sum.is_empty() {
                sum = vec![0.0; m.channels()];
                sum_sq = vec![0.0; m.channels()];
            } else if m.channels() != sum.len() {
                return Err(LearnedError::Data(format!(
                    "sequences of {} and {} channels cannot share a normalisation",
                    sum.len(),
                    m.channels()
                )));
            }
            for t in 0..m.frames() {
                for (c, v) in m.row(t).iter().enumerate() {
                    sum[c] += *v as f64;
                    sum_sq[c] += (*v as f64) * (*v as f64);
                }
            }
            count += m.frames();
        }
        if count == 0 {
            return Err(LearnedError::Data(
                "no frames to fit a normalisation to".into(),
            ));
        }
        if !floors.is_empty() && floors.len() != sum.len() {
            return Err(LearnedError::Data(format!(
                "{} normalisation floors for {} channels",
                floors.len(),
                sum.len()
            )));
        }
        let n = count as f64;
        let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
        let std = sum
            .iter()
            .zip(&sum_sq)
            .enumerate()
            .map(|(c, (s, q))| {
                let var = (q / n - (s / n) * (s / n)).max(0.0);
                let floor = floors.get(c).copied().unwrap_or(0.0).max(MIN_STD);
                (var.sqrt() as f32).max(floor)
            })
            .collect();
        Ok(Self { mean, std })
    }

    pub fn channels(&self) -> usize {
        self.mean.len()
    }

    /// `(x − mean) / std`, channel by channel, over row-major frames.
    pub fn normalise(&self, frames: &[f32]) -> Vec<f32> {
        let c = self.channels();
        frames
            .iter()
            .enumerate()
            .map(|(i, v)| (v - self.mean[i % c]) / self.std[i % c])
            .collect()
    }

    /// The inverse of [`normalise`](Self::normalise).
    pub fn denormalise(&self, frames: &[f32]) -> Vec<f32> {
        let c = self.channels();
        frames
            .iter()
            .enumerate()
            .map(|(i, v)| v * self.std[i % c] + self.mean[i % c])
            .collect()
    }
}

/// Where the windows of a sequence of `frames` frames start: every `stride` frames, and a last
/// one ending on the last frame, so that every frame is covered. A sequence shorter than a window
/// has one window (padded, see [`window`]).
pub fn window_starts(frames: usize, window: usize, stride: usize) -> Vec<usize> {
    if frames <= window {
        return vec![0];
    }
    let last = frames - window;
    let mut starts: Vec<usize> = (0..=last).step_by(stride.max(1)).collect();
    if starts.last() != Some(&last) {
        starts.push(last);
    }
    starts
}

/// `len` frames of a sequence from `start`, row-major; past the end the last frame is repeated
/// (LAMA pads a short segment the same way).
pub fn window(m: &ChannelMatrix, start: usize, len: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(len * m.channels());
    for t in start..start + len {
        out.extend_from_slice(m.row(t.min(m.frames().saturating_sub(1))));
    }
    out
}

/// Splits `n` items into training and validation sets, 9 : 1, shuffled by `seed`; with two or
/// more items the validation set is never empty.
pub fn split(n: usize, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut StdRng::seed_from_u64(seed));
    let val = if n >= 2 { n.div_ceil(10) } else { 0 };
    let validation = idx.split_off(n - val);
    (idx, validation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_every_frame_and_end_on_the_last() {
        assert_eq!(window_starts(300, 120, 60), vec![0, 60, 120, 180]);
        assert_eq!(window_starts(310, 120, 60), vec![0, 60, 120, 180, 190]);
        assert_eq!(window_starts(50, 120, 60), vec![0]);
    }

    #[test]
    fn a_short_sequence_is_padded_with_its_last_frame() -> Result<(), LearnedError> {
        let m = ChannelMatrix::new(2, 2, vec![1.0, 2.0, 3.0, 4.0])?;
        assert_eq!(
            window(&m, 0, 4),
            vec![1.0, 2.0, 3.0, 4.0, 3.0, 4.0, 3.0, 4.0]
        );
        Ok(())
    }

    #[test]
    fn the_manifolds_floors_follow_each_streams_quantities() -> Result<(), LearnedError> {
        let layout = Layout::object_human_robot();
        let floors = layout.std_floors();
        assert_eq!(floors.len(), layout.channels());
        assert_eq!(floors[..3], [POSITION_FLOOR; 3]);
        assert_eq!(floors[3..9], [ROTATION_FLOOR; 6]);
        assert_eq!(floors[9..12], [POSITION_FLOOR; 3]);
        assert!(floors[18..90].iter().all(|&f| f == FINGER_POINT_FLOOR));
        assert!(floors[99..].iter().all(|&f| f == JOINT_FLOOR));

        // An upright object's rotation entry that barely moves keeps the floor's scale: a tilt of
        // 0.5 in it is 10 normalised units, not 500.
        let m = ChannelMatrix::new(3, 2, vec![0.0, 0.001, 0.1, -0.001, 0.2, 0.0])?;
        let n = Normaliser::fit_floored([&m], &[POSITION_FLOOR, ROTATION_FLOOR])?;
        assert_eq!(n.std[1], ROTATION_FLOOR);
        assert!(
            (n.std[0] - 0.0816).abs() < 1e-3,
            "a moving channel keeps its own std"
        );
        assert!((n.normalise(&[0.1, 0.5])[1] - 10.0).abs() < 1e-3);
        assert!(Normaliser::fit_floored([&m], &[0.01]).is_err());
        Ok(())
    }

    #[test]
    fn normalisation_round_trips_and_floors_constant_channels() -> Result<(), LearnedError> {
        let m = ChannelMatrix::new(3, 2, vec![1.0, 5.0, 2.0, 5.0, 3.0, 5.0])?;
        let n = Normaliser::fit([&m])?;
        assert!((n.mean[0] - 2.0).abs() < 1e-6 && (n.mean[1] - 5.0).abs() < 1e-6);
        assert_eq!(n.std[1], MIN_STD);
        let z = n.normalise(m.as_slice());
        assert!(z[1].abs() < 1e-6, "a constant channel normalises to 0");
        let back = n.denormalise(&z);
        for (a, b) in back.iter().zip(m.as_slice()) {
            assert!((a - b).abs() < 1e-5);
        }
        Ok(())
    }

    #[test]
    fn the_split_is_nine_to_one_disjoint_and_seeded() {
        let (train, val) = split(20, 7);
        assert_eq!((train.len(), val.len()), (18, 2));
        assert!(val.iter().all(|v| !train.contains(v)));
        assert_eq!(split(20, 7), (train, val));
        assert_eq!(split(3, 0).1.len(), 1);
        assert_eq!(split(1, 0).1.len(), 0);
    }
}
