//! The loop pacer shared by the rig's fixed-rate loops (servo streaming, capture, teleop, replay):
//! a fixed rate from an injected clock, named sections, overrun counts and end-of-run timing
//! statistics (achieved rate, period and jitter percentiles) in fixed memory.

use std::time::{Duration, Instant};

/// Where a loop gets its time from.
pub trait Clock {
    fn now(&self) -> Instant;
    /// Returns at `deadline` (or at once if it has passed).
    fn sleep_until(&mut self, deadline: Instant);
}

/// The machine's monotonic clock. Sleeps with the OS until shortly before the deadline, then
/// spins, so that periods of a few milliseconds keep sub-millisecond jitter.
#[derive(Debug, Clone, Copy)]
pub struct SystemClock {
    /// How long before the deadline to stop sleeping and spin.
    pub spin: Duration,
}

impl Default for SystemClock {
    fn default() -> Self {
        Self {
            spin: Duration::from_micros(300),
        }
    }
}

impl Clock for SystemClock {
    fn now(&self) -> Instant {
        Instant::now()
    }

    fn sleep_until(&mut self, deadline: Instant) {
        let now = Instant::now();
        if deadline > now + self.spin {
            std::thread::sleep(deadline - now - self.spin);
        }
        while Instant::now() < deadline {
            std::hint::spin_loop();
        }
    }
}

/// A clock that only moves when told to, or when the loop sleeps: for deterministic tests.
#[derive(Debug, Clone, Copy)]
pub struct ManualClock {
    now: Instant,
}

impl ManualClock {
    pub fn new() -> Self {
        Self {
            now: Instant::now(),
        }
    }

    /// Work that takes time: moves the clock on.
    pub fn advance(&mut self, by: Duration) {
        self.now += by;
    }
}

impl Default for ManualClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Instant {
        self.now
    }

    fn sleep_until(&mut self, deadline: Instant) {
        if deadline > self.now {
            self.now = deadline;
        }
    }
}

/// A histogram of durations at 1 µs resolution up to 100 ms (longer ones in the last bucket).
#[derive(Debug, Clone)]
pub(crate) struct Histogram {
    counts: Vec<u32>,
    total: u64,
    max: Duration,
}

const HISTOGRAM_BUCKETS: usize = 100_000;

impl Histogram {
    pub(crate) fn new() -> Self {
        Self {
            counts: vec![0; HISTOGRAM_BUCKETS + 1],
            total: 0,
            max: Duration::ZERO,
        }
    }

    pub(crate) fn record(&mut self, d: Duration) {
        let bucket = (d.as_micros() as usize).min(HISTOGRAM_BUCKETS);
        self.counts[bucket] = self.counts[bucket].saturating_add(1);
        self.total += 1;
        self.max = self.max.max(d);
    }

    /// The `q` quantile (0–1), to the microsecond.
    pub(crate) fn quantile(&self, q: f64) -> Duration {
        if self.total == 0 {
            return Duration::ZERO;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (us, c) in self.counts.iter().enumerate() {
            seen += *c as u64;
            if seen >= rank {
                return Duration::from_micros(us as u64);
            }
        }
        self.max
    }
}

/// Timing of one named section of the loop body.
#[derive(Debug, Clone, PartialEq)]
pub struct SectionStats {
    pub name: &'static str,
    pub count: u64,
    pub mean: Duration,
    pub p99: Duration,
    pub max: Duration,
}

/// End-of-run statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopStats {
    pub rate_hz: f64,
    pub iterations: u64,
    /// Iterations that started a full period or more late (the missed cycles are skipped).
    pub overruns: u64,
    pub achieved_hz: f64,
    pub period_p50: Duration,
    pub period_p99: Duration,
    pub period_max: Duration,
    /// |actual period − nominal period|.
    pub jitter_p50: Duration,
    pub jitter_p99: Duration,
    pub jitter_max: Duration,
    pub sections: Vec<SectionStats>,
}

impl std::fmt::Display for LoopStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let us = |d: Duration| d.as_secs_f64() * 1e6;
        write!(
            f,
            "{} iterations at {:.1} Hz (nominal {:.1} Hz), {} overruns; period p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs; jitter p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
            self.iterations,
            self.achieved_hz,
            self.rate_hz,
            self.overruns,
            us(self.period_p50),
            us(self.period_p99),
            us(self.period_max),
            us(self.jitter_p50),
            us(self.jitter_p99),
            us(self.jitter_max)
        )?;
        for s in &self.sections {
            write!(
                f,
                "; {} mean {:.0} µs, p99 {:.0} µs, max {:.0} µs",
                s.name,
                us(s.mean),
                us(s.p99),
                us(s.max)
            )?;
        }
        Ok(())
    }
}

/// Period and jitter bookkeeping shared by [`LoopPacer`] and [`EventRate`].
#[derive(Debug, Clone)]
struct PeriodLog {
    nominal: Duration,
    first: Option<Instant>,
    last: Option<Instant>,
    count: u64,
    periods: Histogram,
    jitter: Histogram,
}

impl PeriodLog {
    fn new(nominal: Duration) -> Self {
        Self {
            nominal,
            first: None,
            last: None,
            count: 0,
            periods: Histogram::new(),
            jitter: Histogram::new(),
        }
    }

    /// An iteration or event at `now`; returns the period since the previous one.
    fn record(&mut self, now: Instant) -> Option<Duration> {
        let period = self.last.map(|last| now.saturating_duration_since(last));
        if let Some(period) = period {
            self.periods.record(period);
            self.jitter.record(period.abs_diff(self.nominal));
        }
        self.first.get_or_insert(now);
        self.last = Some(now);
        self.count += 1;
        period
    }

    fn stats(&self, overruns: u64, sections: Vec<SectionStats>) -> LoopStats {
        let elapsed = match (self.first, self.last) {
            (Some(a), Some(b)) if b > a => (b - a).as_secs_f64(),
            _ => 0.0,
        };
        let nominal = self.nominal.as_secs_f64();
        LoopStats {
            rate_hz: if nominal > 0.0 { 1.0 / nominal } else { 0.0 },
            iterations: self.count,
            overruns,
            achieved_hz: if elapsed > 0.0 {
                (self.count - 1) as f64 / elapsed
            } else {
                0.0
            },
            period_p50: self.periods.quantile(0.5),
            period_p99: self.periods.quantile(0.99),
            period_max: self.periods.max,
            jitter_p50: self.jitter.quantile(0.5),
            jitter_p99: self.jitter.quantile(0.99),
            jitter_max: self.jitter.max,
            sections,
        }
    }
}

fn section_stats(name: &'static str, histogram: &Histogram, total: Duration) -> SectionStats {
    SectionStats {
        name,
        count: histogram.total,
        mean: if histogram.total > 0 {
            total / histogram.total as u32
        } else {
            Duration::ZERO
        },
        p99: histogram.quantile(0.99),
        max: histogram.max,
    }
}

#[derive(Debug, Clone)]
struct Section {
    name: &'static str,
    total: Duration,
    histogram: Histogram,
}

/// A fixed-rate loop: call [`wait`](Self::wait) at the top of every iteration.
#[derive(Debug)]
pub struct LoopPacer<C: Clock> {
    clock: C,
    period: Duration,
    rate_hz: f64,
    next: Option<Instant>,
    overruns: u64,
    log: PeriodLog,
    sections: Vec<Section>,
}

/// A loop rate that is not a positive, finite number of hertz.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("a loop rate must be a positive number of hertz, got {0}")]
pub struct InvalidRate(pub f64);

impl<C: Clock> LoopPacer<C> {
    pub fn new(rate_hz: f64, clock: C) -> Result<Self, InvalidRate> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(InvalidRate(rate_hz));
        }
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        Ok(Self {
            clock,
            period,
            rate_hz,
            next: None,
            overruns: 0,
            log: PeriodLog::new(period),
            sections: Vec::new(),
        })
    }

    pub fn period(&self) -> Duration {
        self.period
    }

    pub fn clock(&mut self) -> &mut C {
        &mut self.clock
    }

    /// Waits for the next tick and returns its time. The first call returns at once.
    pub fn wait(&mut self) -> Instant {
        let now = match self.next {
            None => self.clock.now(),
            Some(deadline) => {
                self.clock.sleep_until(deadline);
                self.clock.now()
            }
        };
        self.log.record(now);
        let mut next = self.next.unwrap_or(now) + self.period;
        if now >= next {
            // A whole period late: count it and start afresh instead of bursting to catch up.
            self.overruns += 1;
            next = now + self.period;
        }
        self.next = Some(next);
        now
    }

    /// Runs and times a named part of the loop body.
    pub fn section<T>(&mut self, name: &'static str, f: impl FnOnce(&mut C) -> T) -> T {
        let start = self.clock.now();
        let out = f(&mut self.clock);
        let took = self.clock.now() - start;
        let section = match self.sections.iter().position(|s| s.name == name) {
            Some(i) => &mut self.sections[i],
            None => {
                self.sections.push(Section {
                    name,
                    total: Duration::ZERO,
                    histogram: Histogram::new(),
                });
                let last = self.sections.len() - 1;
                &mut self.sections[last]
            }
        };
        section.total += took;
        section.histogram.record(took);
        out
    }

    pub fn stats(&self) -> LoopStats {
        let sections = self
            .sections
            .iter()
            .map(|s| section_stats(s.name, &s.histogram, s.total))
            .collect();
        let mut stats = self.log.stats(self.overruns, sections);
        // The configured rate, exactly (not the reciprocal of the rounded period).
        stats.rate_hz = self.rate_hz;
        stats
    }
}

/// Timing of an event-driven loop (one driven by the arrival of data rather than by a clock):
/// the same statistics as [`LoopPacer`], recorded by calling [`tick`](Self::tick) on each event.
#[derive(Debug, Clone)]
pub struct EventRate {
    log: PeriodLog,
    late: u64,
    work: Histogram,
    work_total: Duration,
}

impl EventRate {
    pub fn new(nominal: Duration) -> Self {
        Self {
            log: PeriodLog::new(nominal),
            late: 0,
            work: Histogram::new(),
            work_total: Duration::ZERO,
        }
    }

    /// An event at `now`.
    pub fn tick(&mut self, now: Instant) {
        if self
            .log
            .record(now)
            .is_some_and(|period| period >= 2 * self.log.nominal)
        {
            self.late += 1;
        }
    }

    /// Time spent handling one event.
    pub fn work(&mut self, took: Duration) {
        self.work.record(took);
        self.work_total += took;
    }

    pub fn stats(&self) -> LoopStats {
        let sections = if self.work.total > 0 {
            vec![section_stats("work", &self.work, self.work_total)]
        } else {
            Vec::new()
        };
        self.log.stats(self.late, sections)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_loop_that_keeps_up_runs_at_its_rate() -> Result<(), InvalidRate> {
        let mut pacer = LoopPacer::new(250.0, ManualClock::new())?;
        for _ in 0..1000 {
            pacer.wait();
            pacer.section("work", |clock| clock.advance(Duration::from_micros(500)));
        }
        let stats = pacer.stats();
        assert_eq!(stats.iterations, 1000);
        assert_eq!(stats.overruns, 0);
        assert!((stats.achieved_hz - 250.0).abs() < 1e-6, "{stats}");
        assert_eq!(stats.period_p99, Duration::from_millis(4));
        assert_eq!(stats.jitter_max, Duration::ZERO);
        assert_eq!(stats.sections[0].name, "work");
        assert_eq!(stats.sections[0].mean, Duration::from_micros(500));
        Ok(())
    }

    #[test]
    fn overruns_are_counted_and_do_not_burst() -> Result<(), InvalidRate> {
        let mut pacer = LoopPacer::new(100.0, ManualClock::new())?;
        let mut ticks = Vec::new();
        for i in 0..10 {
            ticks.push(pacer.wait());
            // Iteration 4 takes 25 ms: two and a half periods.
            let work = if i == 4 { 25 } else { 1 };
            pacer.clock().advance(Duration::from_millis(work));
        }
        let stats = pacer.stats();
        assert_eq!(stats.overruns, 1);
        // After the overrun the loop restarts one period after the late tick, not at once.
        assert_eq!(ticks[6] - ticks[5], Duration::from_millis(10));
        assert_eq!(stats.period_max, Duration::from_millis(25));
        assert_eq!(stats.jitter_max, Duration::from_millis(15));
        Ok(())
    }

    #[test]
    fn invalid_rates_are_refused() {
        assert!(LoopPacer::new(0.0, ManualClock::new()).is_err());
        assert!(LoopPacer::new(f64::NAN, ManualClock::new()).is_err());
    }
}
