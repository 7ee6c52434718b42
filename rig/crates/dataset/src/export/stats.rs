//! `meta/stats.json` as LeRobot 0.7 writes it (`lerobot/datasets/compute_stats.py`): per
//! feature and channel `min`, `max`, `mean`, `std`, `count` and the quantiles `q01`, `q10`,
//! `q50`, `q90`, `q99`.
//!
//! LeRobot computes each episode's statistics, then aggregates them: the mean weighted by the
//! episodes' frames, the variance by the parallel algorithm, min and max over the episodes, and
//! for the quantiles a conservative envelope (the smallest episode's value for q01 … q50, the
//! largest for q90 and q99; exact quantiles cannot be recovered from per-episode summaries).
//! An episode's quantiles come from a 5000-bin histogram between its min and max, interpolated
//! within the bin where the cumulative count reaches `q × count`. So do ours.
//!
//! Camera features are summarised per colour channel (R, G, B, in [0, 1]) over frames sampled
//! as LeRobot samples them (`sample_indices`, `auto_downsample_height_width`), and written as
//! `[[[v]], [[v]], [[v]]]` (shape 3 × 1 × 1).

use serde::Serialize;

/// The quantiles LeRobot writes (`DEFAULT_QUANTILES`).
pub const QUANTILES: [f64; 5] = [0.01, 0.10, 0.50, 0.90, 0.99];

/// LeRobot's histogram bins (`RunningQuantileStats(num_quantile_bins=5000)`).
const BINS: usize = 5000;

/// Per-channel statistics of a feature (`meta/stats.json`), of one episode or aggregated.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FeatureStats {
    /// The frames (for camera features: the frames sampled), as a one-element list.
    pub count: [usize; 1],
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub min: Vec<f64>,
    pub q01: Vec<f64>,
    pub q10: Vec<f64>,
    pub q50: Vec<f64>,
    pub q90: Vec<f64>,
    pub q99: Vec<f64>,
    pub std: Vec<f64>,
}

/// One channel's statistics.
struct Channel {
    min: f64,
    max: f64,
    mean: f64,
    std: f64,
    quantiles: [f64; 5],
}

/// The quantile `q` of a histogram (`counts` over `BINS` bins from `lo` to `hi`) of `total`
/// values, as LeRobot's `_compute_single_quantile`.
fn histogram_quantile(counts: &[u64], lo: f64, hi: f64, total: usize, q: f64) -> f64 {
    let width = (hi - lo) / BINS as f64;
    let edge = |i: usize| lo + width * i as f64;
    let target = q * total as f64;
    let mut before = 0u64;
    for (idx, &c) in counts.iter().enumerate() {
        let cumulative = before + c;
        if cumulative as f64 >= target {
            if idx == 0 {
                return edge(0);
            }
            if c == 0 {
                return edge(idx);
            }
            let fraction = (target - before as f64) / c as f64;
            return edge(idx) + fraction * width;
        }
        before = cumulative;
    }
    edge(BINS)
}

/// The statistics of one channel's `values` (at least one, all finite).
fn channel(values: &[f64]) -> Channel {
    let n = values.len() as f64;
    let (mut min, mut max, mut sum, mut sq) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0.0);
    for &v in values {
        min = min.min(v);
        max = max.max(v);
        sum += v;
        sq += v * v;
    }
    let mean = sum / n;
    let std = (sq / n - mean * mean).max(0.0).sqrt();
    if values.len() < 2 {
        // LeRobot's `_compute_basic_stats`: the quantiles are the mean.
        return Channel {
            min,
            max,
            mean,
            std,
            quantiles: [mean; 5],
        };
    }
    let (lo, hi) = (min - 1e-10, max + 1e-10);
    let mut counts = vec![0u64; BINS];
    let scale = BINS as f64 / (hi - lo);
    for &v in values {
        let bin = (((v - lo) * scale) as usize).min(BINS - 1);
        counts[bin] += 1;
    }
    let quantiles = QUANTILES.map(|q| histogram_quantile(&counts, lo, hi, values.len(), q));
    Channel {
        min,
        max,
        mean,
        std,
        quantiles,
    }
}

impl FeatureStats {
    /// The statistics of `rows` (one row per frame, as wide as the first, finite values).
    pub fn of(rows: &[Vec<f32>]) -> Self {
        let width = rows.first().map(Vec::len).unwrap_or(0);
        let columns: Vec<Vec<f64>> = (0..width)
            .map(|i| {
                rows.iter()
                    .map(|r| f64::from(r.get(i).copied().unwrap_or(f32::NAN)))
                    .collect()
            })
            .collect();
        Self::of_columns(&columns, rows.len())
    }

    /// The statistics of one value per frame.
    pub fn of_scalars(values: &[f64]) -> Self {
        Self::of_columns(std::slice::from_ref(&values.to_vec()), values.len())
    }

    /// The statistics of `columns` (one per channel, each non-empty and finite) of `count`
    /// frames.
    pub fn of_columns(columns: &[Vec<f64>], count: usize) -> Self {
        let mut s = Self::empty(count);
        for column in columns.iter().filter(|c| !c.is_empty()) {
            let c = channel(column);
            s.min.push(c.min);
            s.max.push(c.max);
            s.mean.push(c.mean);
            s.std.push(c.std);
            s.q01.push(c.quantiles[0]);
            s.q10.push(c.quantiles[1]);
            s.q50.push(c.quantiles[2]);
            s.q90.push(c.quantiles[3]);
            s.q99.push(c.quantiles[4]);
        }
        s
    }

    fn empty(count: usize) -> Self {
        Self {
            count: [count],
            max: Vec::new(),
            mean: Vec::new(),
            min: Vec::new(),
            q01: Vec::new(),
            q10: Vec::new(),
            q50: Vec::new(),
            q90: Vec::new(),
            q99: Vec::new(),
            std: Vec::new(),
        }
    }

    /// The first non-finite value, as (channel, value), if any.
    pub fn non_finite(&self) -> Option<(usize, f64)> {
        [&self.min, &self.max, &self.mean, &self.std]
            .into_iter()
            .flat_map(|v| v.iter().enumerate())
            .find(|(_, v)| !v.is_finite())
            .map(|(i, &v)| (i, v))
    }

    /// The episodes' statistics aggregated as LeRobot's `aggregate_feature_stats` (all as wide
    /// as the first).
    pub fn aggregate(episodes: &[FeatureStats]) -> Self {
        let total: usize = episodes.iter().map(|s| s.count[0]).sum();
        let width = episodes.first().map(|s| s.mean.len()).unwrap_or(0);
        let mut out = Self::empty(total);
        if total == 0 {
            return out;
        }
        let fold = |pick: fn(&FeatureStats) -> &Vec<f64>, f: fn(f64, f64) -> f64, init: f64| {
            (0..width)
                .map(|i| {
                    episodes.iter().fold(init, |acc, s| {
                        f(acc, pick(s).get(i).copied().unwrap_or(init))
                    })
                })
                .collect::<Vec<f64>>()
        };
        out.min = fold(|s| &s.min, f64::min, f64::INFINITY);
        out.max = fold(|s| &s.max, f64::max, f64::NEG_INFINITY);
        out.q01 = fold(|s| &s.q01, f64::min, f64::INFINITY);
        out.q10 = fold(|s| &s.q10, f64::min, f64::INFINITY);
        out.q50 = fold(|s| &s.q50, f64::min, f64::INFINITY);
        out.q90 = fold(|s| &s.q90, f64::max, f64::NEG_INFINITY);
        out.q99 = fold(|s| &s.q99, f64::max, f64::NEG_INFINITY);
        for i in 0..width {
            let weighted = |s: &FeatureStats, v: f64| v * s.count[0] as f64;
            let mean = episodes.iter().map(|s| weighted(s, s.mean[i])).sum::<f64>() / total as f64;
            let variance = episodes
                .iter()
                .map(|s| weighted(s, s.std[i].powi(2) + (s.mean[i] - mean).powi(2)))
                .sum::<f64>()
                / total as f64;
            out.mean.push(mean);
            out.std.push(variance.max(0.0).sqrt());
        }
        out
    }
}

/// A camera feature's statistics as LeRobot writes them: each channel's value as `[[v]]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageStats {
    pub count: [usize; 1],
    pub max: Vec<[[f64; 1]; 1]>,
    pub mean: Vec<[[f64; 1]; 1]>,
    pub min: Vec<[[f64; 1]; 1]>,
    pub q01: Vec<[[f64; 1]; 1]>,
    pub q10: Vec<[[f64; 1]; 1]>,
    pub q50: Vec<[[f64; 1]; 1]>,
    pub q90: Vec<[[f64; 1]; 1]>,
    pub q99: Vec<[[f64; 1]; 1]>,
    pub std: Vec<[[f64; 1]; 1]>,
}

impl From<&FeatureStats> for ImageStats {
    fn from(s: &FeatureStats) -> Self {
        let nest = |v: &Vec<f64>| v.iter().map(|&x| [[x]]).collect();
        Self {
            count: s.count,
            max: nest(&s.max),
            mean: nest(&s.mean),
            min: nest(&s.min),
            q01: nest(&s.q01),
            q10: nest(&s.q10),
            q50: nest(&s.q50),
            q90: nest(&s.q90),
            q99: nest(&s.q99),
            std: nest(&s.std),
        }
    }
}

/// One entry of `meta/stats.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum StatsEntry {
    Vector(FeatureStats),
    Image(ImageStats),
}

/// LeRobot's `estimate_num_samples`: how many frames of an episode of `n` its image statistics
/// sample.
fn samples(n: usize) -> usize {
    let low = n.min(100);
    let power = (n as f64).powf(0.75) as usize;
    low.max(power.min(10_000))
}

/// LeRobot's `sample_indices`: the frames of an episode of `n` whose images are summarised.
pub fn sample_indices(n: usize) -> Vec<usize> {
    let k = samples(n);
    if n == 0 || k == 0 {
        return Vec::new();
    }
    if k == 1 {
        return vec![0];
    }
    (0..k)
        .map(|i| ((i as f64) * (n - 1) as f64 / (k - 1) as f64).round() as usize)
        .collect()
}

/// LeRobot's `auto_downsample_height_width`: the pixel stride of a `width` × `height` image.
pub fn downsample_stride(width: u32, height: u32) -> usize {
    if width.max(height) < 300 {
        return 1;
    }
    let long = if width > height { width } else { height };
    ((long / 150) as usize).max(1)
}

/// Per-channel pixel values (R, G, B in [0, 1]) of the sampled frames of one camera in one
/// episode.
#[derive(Debug, Default)]
pub struct ImageSamples {
    pub channels: [Vec<f64>; 3],
    pub frames: usize,
}

impl ImageSamples {
    /// Adds a BGR frame of `width` × `height`, downsampled by `stride`.
    pub fn add_bgr(&mut self, bgr: &[u8], width: usize, height: usize, stride: usize) {
        for y in (0..height).step_by(stride) {
            for x in (0..width).step_by(stride) {
                let p = 3 * (y * width + x);
                if let Some(px) = bgr.get(p..p + 3) {
                    self.channels[0].push(f64::from(px[2]) / 255.0);
                    self.channels[1].push(f64::from(px[1]) / 255.0);
                    self.channels[2].push(f64::from(px[0]) / 255.0);
                }
            }
        }
        self.frames += 1;
    }

    /// The statistics of the samples.
    pub fn stats(&self) -> FeatureStats {
        FeatureStats::of_columns(&self.channels, self.frames)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_follow_the_histogram_of_the_values() {
        let values: Vec<f64> = (0..1000).map(f64::from).collect();
        let s = FeatureStats::of_scalars(&values);
        assert_eq!(s.count, [1000]);
        // Within a bin (999 / 5000) of the exact order statistic.
        for (q, v) in QUANTILES
            .iter()
            .zip([&s.q01, &s.q10, &s.q50, &s.q90, &s.q99])
        {
            let exact = (q * 1000.0).ceil() - 1.0;
            assert!((v[0] - exact).abs() <= 1.0, "q{q}: {} vs {exact}", v[0]);
        }
        assert!((s.mean[0] - 499.5).abs() < 1e-9);
        assert!((s.std[0] - (999_999.0f64 / 12.0).sqrt()).abs() < 1e-6);
    }

    #[test]
    fn one_frame_has_its_mean_as_quantiles() {
        let s = FeatureStats::of(&[vec![2.0, -1.0]]);
        assert_eq!(s.q01, vec![2.0, -1.0]);
        assert_eq!(s.q99, vec![2.0, -1.0]);
        assert_eq!(s.std, vec![0.0, 0.0]);
    }

    #[test]
    fn episodes_aggregate_as_lerobot_does() {
        let a = FeatureStats::of_scalars(&[0.0, 1.0, 2.0, 3.0]);
        let b = FeatureStats::of_scalars(&[10.0, 11.0]);
        let all = FeatureStats::aggregate(&[a.clone(), b.clone()]);
        let direct = FeatureStats::of_scalars(&[0.0, 1.0, 2.0, 3.0, 10.0, 11.0]);
        assert_eq!(all.count, [6]);
        assert!((all.mean[0] - direct.mean[0]).abs() < 1e-12);
        assert!((all.std[0] - direct.std[0]).abs() < 1e-12);
        assert_eq!((all.min[0], all.max[0]), (0.0, 11.0));
        assert_eq!(all.q01[0], a.q01[0].min(b.q01[0]));
        assert_eq!(all.q50[0], a.q50[0].min(b.q50[0]));
        assert_eq!(all.q99[0], a.q99[0].max(b.q99[0]));
    }

    #[test]
    fn frames_are_sampled_as_lerobot_samples_them() {
        assert_eq!(sample_indices(3), vec![0, 1, 2]);
        assert_eq!(sample_indices(1000).len(), 177);
        assert_eq!(sample_indices(500).len(), 105);
        assert_eq!(sample_indices(500)[104], 499);
        assert_eq!(downsample_stride(640, 480), 4);
        assert_eq!(downsample_stride(200, 100), 1);
    }

    #[test]
    fn image_stats_nest_each_channel() {
        let mut samples = ImageSamples::default();
        samples.add_bgr(&[0, 128, 255, 0, 128, 255], 2, 1, 1);
        let s = samples.stats();
        assert_eq!(s.mean, vec![1.0, 128.0 / 255.0, 0.0]);
        let json = serde_json::to_value(StatsEntry::Image(ImageStats::from(&s)))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(json["mean"][0], serde_json::json!([[1.0]]));
        assert_eq!(json["count"], serde_json::json!([1]));
    }
}
