//! Confidence intervals for the evaluation table: the percentile bootstrap over episodes.
//!
//! A table cell is a statistic of a task's episodes (a success rate, a mean error over the
//! episodes that succeeded). Its 95 % interval is read off [`RESAMPLES`] resamples of the
//! episodes, drawn with replacement from a seeded generator, so the same results and seed give
//! the same interval on every machine. A total over tasks resamples each task's episodes on
//! their own (a stratified bootstrap: the tasks are fixed, their episodes are the random part).
//!
//! A statistic that a resample leaves undefined (the mean error over successes of a resample
//! with none) is left out of that cell's distribution; a cell whose resamples are undefined
//! more often than not has no interval.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// The resamples behind every interval.
pub const RESAMPLES: usize = 2000;

/// The interval's coverage.
pub const LEVEL: f64 = 0.95;

/// A two-sided interval; NaN ends when it is undefined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

impl Interval {
    /// The interval with no value (too few defined resamples, no episodes).
    pub const UNDEFINED: Interval = Interval {
        lo: f64::NAN,
        hi: f64::NAN,
    };

    /// Whether both ends are numbers.
    pub fn is_defined(&self) -> bool {
        self.lo.is_finite() && self.hi.is_finite()
    }

    /// Whether `value` lies within (a NaN never does).
    pub fn contains(&self, value: f64) -> bool {
        self.lo <= value && value <= self.hi
    }
}

/// The `q`-quantile (0 ≤ q ≤ 1) of sorted, finite `values`, interpolated linearly between
/// order statistics (Hyndman and Fan's type 7, numpy's default); NaN for none.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let h = (n - 1) as f64 * q.clamp(0.0, 1.0);
            let below = h.floor() as usize;
            let above = (below + 1).min(n - 1);
            sorted[below] + (h - below as f64) * (sorted[above] - sorted[below])
        }
    }
}

/// The percentile interval at [`LEVEL`] of the statistic values of the resamples; undefined
/// when fewer than half of them are numbers.
pub fn percentile_interval(mut values: Vec<f64>, resamples: usize) -> Interval {
    values.retain(|v| v.is_finite());
    if values.is_empty() || values.len() * 2 < resamples {
        return Interval::UNDEFINED;
    }
    values.sort_by(f64::total_cmp);
    let tail = (1.0 - LEVEL) / 2.0;
    Interval {
        lo: quantile(&values, tail),
        hi: quantile(&values, 1.0 - tail),
    }
}

/// Draws resamples of `strata` (each stratum resampled with replacement to its own size, the
/// strata concatenated in order) and gives each to `visit`, `resamples` times, from `seed`.
pub fn resample_strata<'a, T>(
    strata: &[&'a [T]],
    resamples: usize,
    seed: u64,
    mut visit: impl FnMut(&[&'a T]),
) {
    let mut rng = StdRng::seed_from_u64(seed);
    let size: usize = strata.iter().map(|s| s.len()).sum();
    let mut drawn: Vec<&'a T> = Vec::with_capacity(size);
    for _ in 0..resamples {
        drawn.clear();
        for stratum in strata {
            for _ in 0..stratum.len() {
                drawn.push(&stratum[rng.random_range(0..stratum.len())]);
            }
        }
        visit(&drawn);
    }
}

/// The bootstrap interval of one statistic of `strata`'s items.
pub fn bootstrap<T>(strata: &[&[T]], seed: u64, statistic: impl Fn(&[&T]) -> f64) -> Interval {
    let mut values = Vec::with_capacity(RESAMPLES);
    resample_strata(strata, RESAMPLES, seed, |drawn| {
        values.push(statistic(drawn))
    });
    percentile_interval(values, RESAMPLES)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Bernoulli, Distribution, Normal};

    fn mean(xs: &[&f64]) -> f64 {
        xs.iter().copied().sum::<f64>() / xs.len() as f64
    }

    #[test]
    fn quantiles_interpolate_as_numpy_does() {
        let xs = [1.0, 2.0, 3.0, 4.0];
        // numpy.quantile([1, 2, 3, 4], [0, 0.25, 0.5, 0.975, 1]).
        assert_eq!(quantile(&xs, 0.0), 1.0);
        assert_eq!(quantile(&xs, 0.25), 1.75);
        assert_eq!(quantile(&xs, 0.5), 2.5);
        assert!((quantile(&xs, 0.975) - 3.925).abs() < 1e-12);
        assert_eq!(quantile(&xs, 1.0), 4.0);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn a_mean_of_normal_samples_gets_the_textbook_width_and_coverage() {
        // Known distribution: N(2, 0.5²), n = 100. The 95 % interval of the mean is about
        // ±1.96·σ/√n = ±0.098 wide and covers the true mean in about 95 % of the samples.
        let normal = Normal::new(2.0, 0.5).unwrap_or_else(|e| panic!("{e}"));
        let mut rng = StdRng::seed_from_u64(7);
        let (trials, mut covered, mut half_widths) = (200, 0, Vec::new());
        for trial in 0..trials {
            let sample: Vec<f64> = (0..100).map(|_| normal.sample(&mut rng)).collect();
            let interval = bootstrap(&[&sample], trial, mean);
            covered += usize::from(interval.contains(2.0));
            half_widths.push((interval.hi - interval.lo) / 2.0);
        }
        let coverage = covered as f64 / trials as f64;
        let half_width = half_widths.iter().sum::<f64>() / trials as f64;
        assert!((0.90..=0.98).contains(&coverage), "coverage {coverage}");
        assert!(
            (half_width - 0.098).abs() < 0.01,
            "mean half width {half_width}"
        );
    }

    #[test]
    fn a_success_rate_gets_the_binomial_interval() {
        // Bernoulli(0.3), n = 100: the normal approximation gives ±0.090.
        let bernoulli = Bernoulli::new(0.3).unwrap_or_else(|e| panic!("{e}"));
        let mut rng = StdRng::seed_from_u64(11);
        let (trials, mut covered) = (200, 0);
        for trial in 0..trials {
            let sample: Vec<f64> = (0..100)
                .map(|_| f64::from(u8::from(bernoulli.sample(&mut rng))))
                .collect();
            let interval = bootstrap(&[&sample], 1000 + trial, mean);
            covered += usize::from(interval.contains(0.3));
            let half = (interval.hi - interval.lo) / 2.0;
            assert!((0.06..0.12).contains(&half), "half width {half}");
        }
        let coverage = covered as f64 / trials as f64;
        assert!((0.90..=0.98).contains(&coverage), "coverage {coverage}");
    }

    #[test]
    fn the_same_seed_gives_the_same_interval_and_another_seed_another() {
        let sample: Vec<f64> = (0..30).map(|k| f64::from(k % 7)).collect();
        let a = bootstrap(&[&sample], 3, mean);
        assert_eq!(a, bootstrap(&[&sample], 3, mean));
        assert_ne!(a, bootstrap(&[&sample], 4, mean));
    }

    #[test]
    fn strata_keep_their_sizes() {
        // Two strata whose items are their own index: every resample holds 3 of the first and
        // 5 of the second, in that order.
        let (a, b) = ([0usize; 3], [1usize; 5]);
        resample_strata(&[&a, &b], 50, 1, |drawn| {
            assert_eq!(drawn.len(), 8);
            assert!(drawn[..3].iter().all(|x| **x == 0));
            assert!(drawn[3..].iter().all(|x| **x == 1));
        });
    }

    #[test]
    fn a_statistic_mostly_undefined_has_no_interval() {
        // Defined only when the resample's first item is one of the last 10 of 40 (a quarter
        // of the resamples): no interval; defined in three quarters: one.
        let sample: Vec<f64> = (0..40).map(f64::from).collect();
        let defined_from =
            |first: f64| move |xs: &[&f64]| if *xs[0] >= first { mean(xs) } else { f64::NAN };
        assert!(!bootstrap(&[&sample], 5, defined_from(30.0)).is_defined());
        assert!(bootstrap(&[&sample], 5, defined_from(10.0)).is_defined());
        assert!(!Interval::UNDEFINED.contains(f64::NAN));
    }
}
