//! What an evaluation writes: per group (task and method) its plot, its row of the table and
//! an entry per episode; then a total row per method over the tasks; then the table as Markdown,
//! CSV and a plot, and the episodes as JSON. Every file but `timing.json` (the wall-clock side
//! of each episode) is a function of the demos and the seeds.

use std::path::Path;
use std::time::Duration;

use dataset::export::EpisodeFrames;
use serde::Serialize;

use crate::diagnosis::Diagnosis;
use crate::eval::{EpisodeResult, EvalConfig};
use crate::failures::{self, DiagnosisRow, Ending};
use crate::intervals::Interval;
use crate::table::{self, TableRow};
use crate::{Error, Result};

/// An episode's entry of `episodes.json` (the fields in the file's order).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeEntry {
    pub com_error_m: f64,
    /// What the engine saw while the robot moved (null where it did not).
    pub diagnosis: Option<Diagnosis>,
    /// How it ended, by kind.
    pub ending: Ending,
    pub episode: String,
    /// The replay's failure, or the task's.
    pub failure: Option<String>,
    pub method: String,
    pub noise: f64,
    pub orientation_error_rad: f64,
    pub palm_error_m: f64,
    pub paper_success: bool,
    pub place_error_m: f64,
    pub replay_speed: f64,
    pub subtasks: u32,
    pub success: bool,
    pub task: &'static str,
    pub tcdm_success: f64,
}

impl EpisodeEntry {
    pub fn of(config: &EvalConfig, r: &EpisodeResult) -> Self {
        Self {
            com_error_m: r.com_error,
            diagnosis: r.diagnosis.clone(),
            ending: Ending::of(r),
            episode: r.episode.clone(),
            failure: r
                .failure
                .clone()
                .or_else(|| r.outcome.as_ref().and_then(|o| o.failure.clone())),
            method: config.method.name(),
            noise: config.noise,
            orientation_error_rad: r.orientation_error,
            palm_error_m: r.palm_error,
            paper_success: r.paper_success,
            place_error_m: r.place_error,
            replay_speed: r.speed,
            subtasks: r.outcome.as_ref().map_or(0, |o| o.subtasks()),
            success: r.success,
            task: config.task.name(),
            tcdm_success: r.tcdm_success,
        }
    }
}

/// An episode's entry of `timing.json`: what no seed reproduces.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TimingEntry {
    pub episode: String,
    pub method: String,
    pub task: &'static str,
    pub wall_s: f64,
    pub world_rate: f64,
}

impl TimingEntry {
    pub fn of(config: &EvalConfig, r: &EpisodeResult, wall: Duration) -> Self {
        Self {
            episode: r.episode.clone(),
            method: config.method.name(),
            task: config.task.name(),
            wall_s: wall.as_secs_f64(),
            world_rate: r.world_rate,
        }
    }
}

/// How fast a run's replays went: the world's pace while the robot moved (simulated seconds per
/// wall second) and the wall time per replay, over the replays that moved the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pace {
    pub replays: usize,
    pub median_rate: f64,
    pub min_rate: f64,
    pub max_rate: f64,
    pub median_wall_s: f64,
}

impl Pace {
    /// `None` when no replay moved the robot (every one refused before it, or none run).
    pub fn of(timing: &[TimingEntry]) -> Option<Self> {
        let moved: Vec<&TimingEntry> = timing
            .iter()
            .filter(|t| t.world_rate.is_finite() && t.world_rate > 0.0)
            .collect();
        if moved.is_empty() {
            return None;
        }
        let mut rates: Vec<f64> = moved.iter().map(|t| t.world_rate).collect();
        let mut walls: Vec<f64> = moved.iter().map(|t| t.wall_s).collect();
        Some(Self {
            replays: moved.len(),
            min_rate: rates.iter().copied().fold(f64::INFINITY, f64::min),
            max_rate: rates.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            median_rate: crate::diagnosis::median(&mut rates),
            median_wall_s: crate::diagnosis::median(&mut walls),
        })
    }
}

impl std::fmt::Display for Pace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "pace: the world at a median {:.2}× real time [{:.2}, {:.2}] while the robot moved, {:.2} s of wall time per replay (median of {})",
            self.median_rate, self.min_rate, self.max_rate, self.median_wall_s, self.replays
        )
    }
}

/// A 95 % interval for scripts: `[lo, hi]`.
fn pair(i: Interval) -> [f64; 2] {
    [i.lo, i.hi]
}

/// The 95 % intervals of [`RowSummary`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RowIntervalsSummary {
    pub com_error_m: [f64; 2],
    pub orientation_error_rad: [f64; 2],
    pub paper_success_rate: [f64; 2],
    pub subtasks: [f64; 2],
    pub success_rate: [f64; 2],
}

/// One row of the table for scripts (`rig eval --json`; NaN, where a cell has no value, is
/// null).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RowSummary {
    pub com_error_all_m: f64,
    pub com_error_m: f64,
    pub episodes: usize,
    pub intervals_95: RowIntervalsSummary,
    pub method: String,
    pub noise_m: f64,
    pub orientation_error_rad: f64,
    pub paper_success_rate: f64,
    pub subtasks: f64,
    pub succeeded: usize,
    pub success_rate: f64,
    pub task: String,
    pub tcdm_frobenius: f64,
    pub tcdm_success: f64,
}

impl From<&TableRow> for RowSummary {
    fn from(row: &TableRow) -> Self {
        let i = &row.intervals;
        Self {
            com_error_all_m: row.com_error_all,
            com_error_m: row.com_error,
            episodes: row.episodes,
            intervals_95: RowIntervalsSummary {
                com_error_m: pair(i.com_error),
                orientation_error_rad: pair(i.orientation_error),
                paper_success_rate: pair(i.paper_success_rate),
                subtasks: pair(i.subtasks),
                success_rate: pair(i.success_rate),
            },
            method: row.method.clone(),
            noise_m: row.noise,
            orientation_error_rad: row.orientation_error,
            paper_success_rate: row.paper_success_rate,
            subtasks: row.subtasks,
            succeeded: row.succeeded,
            success_rate: row.success_rate,
            task: row.task.clone(),
            tcdm_frobenius: row.tcdm_frobenius,
            tcdm_success: row.tcdm_success,
        }
    }
}

/// Each group's plot into `dir`, its row of the table and its episodes' entries; with more than
/// one task, a total row per method (`methods`, in order) after them. `seed` seeds the
/// intervals' bootstrap.
pub fn tabulate(
    groups: &[(EvalConfig, &[EpisodeFrames])],
    results: &[Vec<EpisodeResult>],
    methods: &[String],
    seed: u64,
    dir: &Path,
) -> Result<Tabulated> {
    let mut rows = Vec::new();
    let mut entries = Vec::new();
    let mut diagnoses = Vec::new();
    for ((config, _), results) in groups.iter().zip(results) {
        let (task, method) = (config.task.name(), config.method.name());
        let method = method.as_str();
        crate::eval::plot(
            results,
            &format!("{task}: {method} (dashed: the demo's object, solid: the physics world's)"),
            &dir.join(format!("{task}-{method}.png")),
        )?;
        entries.extend(results.iter().map(|r| EpisodeEntry::of(config, r)));
        rows.push(table::summarize(task, method, config.noise, results, seed));
        diagnoses.push(failures::row(task, method, results));
    }
    let tasks: std::collections::BTreeSet<&str> =
        groups.iter().map(|(c, _)| c.task.name()).collect();
    if tasks.len() > 1 {
        let noise = groups.first().map_or(0.0, |(c, _)| c.noise);
        for method in methods {
            let strata: Vec<&[EpisodeResult]> = groups
                .iter()
                .zip(results)
                .filter(|((config, _), _)| config.method.name() == *method)
                .map(|(_, r)| r.as_slice())
                .collect();
            rows.extend(table::total(method, noise, &strata, seed));
        }
    }
    Ok(Tabulated {
        rows,
        entries,
        diagnoses,
    })
}

/// What [`tabulate`] gives: the table's rows, the episodes' entries and a row of counters per
/// task and method.
#[derive(Debug, Clone)]
pub struct Tabulated {
    pub rows: Vec<TableRow>,
    pub entries: Vec<EpisodeEntry>,
    pub diagnoses: Vec<DiagnosisRow>,
}

/// The failure analysis (`diagnosis.md`, `diagnosis.csv`) into `dir`; the Markdown comes back.
pub fn write_diagnosis(dir: &Path, rows: &[DiagnosisRow]) -> Result<String> {
    let markdown = failures::markdown(rows);
    write(dir, "diagnosis.md", &markdown)?;
    write(dir, "diagnosis.csv", &failures::csv(rows))?;
    Ok(markdown)
}

/// Writes `name` into `dir`; the error names the file.
fn write(dir: &Path, name: &str, text: &str) -> Result<()> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|source| Error::Write { path, source })
}

/// Writes a serialisable value as pretty JSON.
pub fn write_json(dir: &Path, name: &str, value: &impl Serialize) -> Result<()> {
    let path = dir.join(name);
    let text =
        serde_json::to_string_pretty(value).map_err(|source| Error::EncodeJson { path, source })?;
    write(dir, name, &text)
}

/// The table (`table.png`, `table.md`, `table.csv`) and the episodes (`episodes.json`) into
/// `dir`; the Markdown table comes back for the caller to show.
pub fn write_table(
    dir: &Path,
    rows: &[TableRow],
    entries: &[EpisodeEntry],
    noise: f64,
) -> Result<String> {
    crate::table_plot::plot_table(
        rows,
        &format!(
            "input noise σ = {noise} m: ours with 95 % intervals, the paper's numbers as crosses"
        ),
        &dir.join("table.png"),
    )?;
    let markdown = table::markdown(rows);
    write(dir, "table.md", &markdown)?;
    write(dir, "table.csv", &table::csv(rows))?;
    write_json(dir, "episodes.json", &entries)?;
    Ok(markdown)
}

/// The learned method's spread between Ψ seeds (`seeds.md`, `seeds.csv`) into `dir`, where the
/// rows hold two seeds or more of a task; the rows and the Markdown come back (none and empty
/// otherwise, and no file is written).
pub fn write_seed_spread(
    dir: &Path,
    rows: &[TableRow],
) -> Result<(Vec<crate::seed_spread::SeedSpreadRow>, String)> {
    let spread = crate::seed_spread::spread(rows);
    if spread.is_empty() {
        return Ok((spread, String::new()));
    }
    let markdown = crate::seed_spread::markdown(&spread);
    write(dir, "seeds.md", &markdown)?;
    write(dir, "seeds.csv", &crate::seed_spread::csv(&spread))?;
    Ok((spread, markdown))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(world_rate: f64, wall_s: f64) -> TimingEntry {
        TimingEntry {
            episode: "bottle-mocap-0000".into(),
            method: "fingertip".into(),
            task: "bottle",
            wall_s,
            world_rate,
        }
    }

    #[test]
    fn the_pace_is_over_the_replays_that_moved_the_robot() {
        let timing = [
            entry(6.0, 2.0),
            entry(f64::NAN, 0.1),
            entry(2.0, 5.0),
            entry(4.0, 3.0),
        ];
        let Some(pace) = Pace::of(&timing) else {
            panic!("three replays moved the robot");
        };
        assert_eq!(pace.replays, 3);
        assert_eq!(
            (pace.median_rate, pace.min_rate, pace.max_rate),
            (4.0, 2.0, 6.0)
        );
        assert_eq!(pace.median_wall_s, 3.0);
        assert!(
            pace.to_string()
                .contains("median 4.00× real time [2.00, 6.00]")
        );
        assert_eq!(Pace::of(&[entry(f64::NAN, 0.1)]), None);
        assert_eq!(Pace::of(&[]), None);
    }
}
