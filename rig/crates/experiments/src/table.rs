//! The paper-style table of an evaluation: a row per task and method (and a total per method),
//! each cell with its 95 % bootstrap interval ([`crate::intervals`]) and the paper's number
//! beside it ([`crate::paper`]); as Markdown for people and as CSV for scripts.

use crate::eval::{EpisodeResult, cell};
use crate::intervals::{self, Interval};
use crate::paper::{self, PaperRow};

/// One row of the paper-style table.
#[derive(Debug, Clone, PartialEq)]
pub struct TableRow {
    pub task: String,
    pub method: String,
    pub noise: f64,
    pub episodes: usize,
    pub succeeded: usize,
    /// Over succeeded episodes (NaN when none succeeded).
    pub com_error: f64,
    pub orientation_error: f64,
    /// Over all episodes.
    pub com_error_all: f64,
    pub subtasks: f64,
    pub success_rate: f64,
    /// The share of episodes with both subtasks done, wherever the object was put down (the
    /// paper's success).
    pub paper_success_rate: f64,
    pub tcdm_success: f64,
    pub tcdm_frobenius: f64,
    /// The 95 % intervals of the cells above that the paper reports.
    pub intervals: RowIntervals,
    /// The paper's numbers for this task, method and noise, where it has them.
    pub paper: Option<PaperRow>,
}

/// The 95 % bootstrap intervals of a row's cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowIntervals {
    pub com_error: Interval,
    pub orientation_error: Interval,
    pub subtasks: Interval,
    pub success_rate: Interval,
    pub paper_success_rate: Interval,
}

/// The cells of a row that are statistics of its episodes.
struct Cells {
    succeeded: usize,
    com_error: f64,
    orientation_error: f64,
    com_error_all: f64,
    subtasks: f64,
    success_rate: f64,
    paper_success_rate: f64,
    tcdm_success: f64,
    tcdm_frobenius: f64,
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

fn cells(results: &[&EpisodeResult]) -> Cells {
    let succeeded = || results.iter().filter(|r| r.success);
    let share =
        |f: fn(&EpisodeResult) -> bool| mean(results.iter().map(|r| f64::from(u8::from(f(r)))));
    Cells {
        succeeded: succeeded().count(),
        com_error: mean(succeeded().map(|r| r.com_error)),
        orientation_error: mean(succeeded().map(|r| r.orientation_error)),
        com_error_all: mean(
            results
                .iter()
                .map(|r| r.com_error)
                .filter(|v| v.is_finite()),
        ),
        subtasks: mean(
            results
                .iter()
                .map(|r| r.outcome.as_ref().map_or(0.0, |o| f64::from(o.subtasks()))),
        ),
        success_rate: share(|r| r.success),
        paper_success_rate: share(|r| r.paper_success),
        tcdm_success: mean(results.iter().map(|r| r.tcdm_success)),
        tcdm_frobenius: mean(
            results
                .iter()
                .map(|r| r.tcdm_frobenius)
                .filter(|v| v.is_finite()),
        ),
    }
}

/// The intervals of the reported cells over resamples of `strata` (one per task).
fn row_intervals(strata: &[&[EpisodeResult]], seed: u64) -> RowIntervals {
    let mut values: [Vec<f64>; 5] = Default::default();
    intervals::resample_strata(strata, intervals::RESAMPLES, seed, |drawn| {
        let c = cells(drawn);
        let row = [
            c.com_error,
            c.orientation_error,
            c.subtasks,
            c.success_rate,
            c.paper_success_rate,
        ];
        for (column, value) in values.iter_mut().zip(row) {
            column.push(value);
        }
    });
    let [com, orientation, subtasks, success, paper_success] =
        values.map(|v| intervals::percentile_interval(v, intervals::RESAMPLES));
    RowIntervals {
        com_error: com,
        orientation_error: orientation,
        subtasks,
        success_rate: success,
        paper_success_rate: paper_success,
    }
}

fn row_of(
    task: &str,
    method: &str,
    noise: f64,
    strata: &[&[EpisodeResult]],
    seed: u64,
) -> TableRow {
    let all: Vec<&EpisodeResult> = strata.iter().flat_map(|s| s.iter()).collect();
    let c = cells(&all);
    TableRow {
        task: task.into(),
        method: method.into(),
        noise,
        episodes: all.len(),
        succeeded: c.succeeded,
        com_error: c.com_error,
        orientation_error: c.orientation_error,
        com_error_all: c.com_error_all,
        subtasks: c.subtasks,
        success_rate: c.success_rate,
        paper_success_rate: c.paper_success_rate,
        tcdm_success: c.tcdm_success,
        tcdm_frobenius: c.tcdm_frobenius,
        intervals: row_intervals(strata, seed),
        paper: paper::reported(task, method, noise),
    }
}

/// The table row of one task's `results`, its intervals drawn from `seed`.
pub fn summarize(
    task: &str,
    method: &str,
    noise: f64,
    results: &[EpisodeResult],
    seed: u64,
) -> TableRow {
    row_of(task, method, noise, &[results], seed)
}

/// The total row of one method over several tasks' results: every episode weighs the same (the
/// errors over successes: every success), and the intervals resample each task on its own.
pub fn total(
    method: &str,
    noise: f64,
    per_task: &[&[EpisodeResult]],
    seed: u64,
) -> Option<TableRow> {
    (!per_task.is_empty()).then(|| row_of("total", method, noise, per_task, seed))
}

/// A value with its interval, `0.20 [0.05, 0.40]`.
fn with_interval(v: f64, interval: Interval, digits: usize) -> String {
    if interval.is_defined() {
        format!(
            "{} [{}, {}]",
            cell(v, digits),
            cell(interval.lo, digits),
            cell(interval.hi, digits)
        )
    } else {
        cell(v, digits)
    }
}

/// The paper's value of a row, `–` where it has none.
fn reported(r: &TableRow, f: fn(&PaperRow) -> f64, digits: usize) -> String {
    r.paper.as_ref().map_or("–".into(), |p| cell(f(p), digits))
}

/// The Markdown table's columns.
pub const MARKDOWN_HEADER: [&str; 17] = [
    "task",
    "method",
    "noise (m)",
    "episodes",
    "succeeded",
    "COM error (m) [95 % CI]",
    "orientation error (rad) [95 % CI]",
    "COM error, all (m)",
    "subtasks (of 2) [95 % CI]",
    "success rate [95 % CI]",
    "pick and place (paper's success) [95 % CI]",
    "TCDM 1 cm frames",
    "TCDM ‖·‖F/N",
    "paper: COM (m)",
    "paper: orientation (rad)",
    "paper: subtasks",
    "paper: success",
];

fn markdown_cells(r: &TableRow) -> Vec<String> {
    let i = &r.intervals;
    vec![
        r.task.clone(),
        r.method.clone(),
        cell(r.noise, 3),
        r.episodes.to_string(),
        r.succeeded.to_string(),
        with_interval(r.com_error, i.com_error, 4),
        with_interval(r.orientation_error, i.orientation_error, 3),
        cell(r.com_error_all, 4),
        with_interval(r.subtasks, i.subtasks, 2),
        with_interval(r.success_rate, i.success_rate, 2),
        with_interval(r.paper_success_rate, i.paper_success_rate, 2),
        cell(r.tcdm_success, 3),
        cell(r.tcdm_frobenius, 5),
        reported(r, |p| p.com_error, 3),
        reported(r, |p| p.orientation_error, 2),
        reported(r, |p| p.subtasks, 2),
        reported(r, |p| p.success_rate, 2),
    ]
}

/// A Markdown table of `header` and a line of cells per row.
pub(crate) fn markdown_table(header: &[&str], rows: impl Iterator<Item = Vec<String>>) -> String {
    let mut out = format!("| {} |\n|", header.join(" | "));
    out.push_str(&"---|".repeat(header.len()));
    out.push('\n');
    for cells in rows {
        out.push_str(&format!("| {} |\n", cells.join(" | ")));
    }
    out
}

/// The table as Markdown.
pub fn markdown(rows: &[TableRow]) -> String {
    markdown_table(&MARKDOWN_HEADER, rows.iter().map(markdown_cells))
}

/// A CSV cell: six decimals, empty where there is no value.
pub(crate) fn csv_number(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.6}")
    } else {
        String::new()
    }
}

/// The CSV table's columns: every value in a column of its own (no units in the names: the
/// errors are in m and rad), an empty cell where there is none.
pub const CSV_HEADER: [&str; 27] = [
    "task",
    "method",
    "noise_m",
    "episodes",
    "succeeded",
    "com_error",
    "com_error_lo",
    "com_error_hi",
    "orientation_error",
    "orientation_error_lo",
    "orientation_error_hi",
    "com_error_all",
    "subtasks",
    "subtasks_lo",
    "subtasks_hi",
    "success_rate",
    "success_rate_lo",
    "success_rate_hi",
    "paper_success_rate",
    "paper_success_rate_lo",
    "paper_success_rate_hi",
    "tcdm_success",
    "tcdm_frobenius",
    "reported_com_error",
    "reported_orientation_error",
    "reported_subtasks",
    "reported_success_rate",
];

fn csv_cells(r: &TableRow) -> Vec<String> {
    let with = |v: f64, i: Interval| [csv_number(v), csv_number(i.lo), csv_number(i.hi)];
    let i = &r.intervals;
    let paper =
        |f: fn(&PaperRow) -> f64| r.paper.as_ref().map_or(String::new(), |p| csv_number(f(p)));
    let mut cells = vec![
        r.task.clone(),
        r.method.clone(),
        csv_number(r.noise),
        r.episodes.to_string(),
        r.succeeded.to_string(),
    ];
    cells.extend(with(r.com_error, i.com_error));
    cells.extend(with(r.orientation_error, i.orientation_error));
    cells.push(csv_number(r.com_error_all));
    cells.extend(with(r.subtasks, i.subtasks));
    cells.extend(with(r.success_rate, i.success_rate));
    cells.extend(with(r.paper_success_rate, i.paper_success_rate));
    cells.push(csv_number(r.tcdm_success));
    cells.push(csv_number(r.tcdm_frobenius));
    cells.push(paper(|p| p.com_error));
    cells.push(paper(|p| p.orientation_error));
    cells.push(paper(|p| p.subtasks));
    cells.push(paper(|p| p.success_rate));
    cells
}

/// The table as CSV.
pub fn csv(rows: &[TableRow]) -> String {
    let mut out = CSV_HEADER.join(",");
    out.push('\n');
    for r in rows {
        out.push_str(&csv_cells(r).join(","));
        out.push('\n');
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// An episode's result with `success` and COM error `com`, the rest fixed.
    pub(crate) fn result(success: bool, com: f64) -> EpisodeResult {
        EpisodeResult {
            episode: "e".into(),
            frames: 10,
            failure: None,
            outcome: None,
            success,
            paper_success: success,
            com_error: com,
            orientation_error: 0.1,
            tcdm_success: 0.5,
            tcdm_frobenius: 0.01,
            target: Vec::new(),
            measured: Vec::new(),
            fps: 30.0,
            speed: 1.0,
            world_rate: 1.0,
            palm_error: 0.0,
            place_error: 0.0,
            lost_messages: 0,
            diagnosis: None,
        }
    }

    #[test]
    fn the_table_averages_errors_over_successes_and_totals_weigh_by_episodes() {
        let bottle = [result(true, 0.02), result(false, 0.3)];
        let a = summarize("bottle", "fingertip", 0.0, &bottle, 1);
        assert_eq!((a.episodes, a.succeeded), (2, 1));
        assert!((a.com_error - 0.02).abs() < 1e-12);
        assert!((a.com_error_all - 0.16).abs() < 1e-12);
        assert!((a.success_rate - 0.5).abs() < 1e-12);
        assert!((a.paper_success_rate - 0.5).abs() < 1e-12);
        // Picked and put down balanced, but 8 cm from the demo's place: the paper's success,
        // not ours.
        let far = EpisodeResult {
            paper_success: true,
            place_error: 0.08,
            ..result(false, 0.05)
        };
        let f = summarize("bottle", "learned", 0.0, &[far], 1);
        assert_eq!((f.success_rate, f.paper_success_rate), (0.0, 1.0));
        let bowl = [result(false, 0.4)];
        let b = summarize("bowl", "fingertip", 0.0, &bowl, 1);
        assert!(b.com_error.is_nan());
        assert!(!b.intervals.com_error.is_defined());
        let t = total("fingertip", 0.0, &[&bottle, &bowl], 1).unwrap_or_else(|| panic!("no total"));
        assert_eq!((t.episodes, t.succeeded), (3, 1));
        assert!((t.com_error - 0.02).abs() < 1e-12);
        assert!((t.success_rate - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(t.paper.map(|p| p.success_rate), Some(0.39));
        let md = markdown(&[a, b, t]);
        assert!(
            md.contains("| bowl | fingertip | 0.000 | 1 | 0 | – |"),
            "{md}"
        );
        assert_eq!(csv(&[]).lines().count(), 1);
        assert!(total("fingertip", 0.0, &[], 1).is_none());
    }

    #[test]
    fn each_cell_carries_its_interval_and_the_papers_number() {
        // 3 successes in 10 bottles: the success rate's interval brackets 0.3 and lies in
        // [0, 1]; the paper's Fingertip bottle row (0.2 success) stands beside it.
        let results: Vec<EpisodeResult> = (0..10)
            .map(|k| result(k < 3, 0.01 * f64::from(k + 1)))
            .collect();
        let row = summarize("bottle", "fingertip", 0.0, &results, 42);
        let success = row.intervals.success_rate;
        assert!(success.lo < 0.3 && 0.3 < success.hi, "{success:?}");
        assert!(success.lo >= 0.0 && success.hi <= 1.0, "{success:?}");
        assert!(
            row.intervals.com_error.contains(0.02),
            "{:?}",
            row.intervals.com_error
        );
        let md = markdown(std::slice::from_ref(&row));
        assert!(
            md.contains(&format!("0.30 [{:.2}, {:.2}]", success.lo, success.hi)),
            "{md}"
        );
        let csv = csv(&[row]);
        let line: Vec<&str> = csv.lines().nth(1).unwrap_or_default().split(',').collect();
        assert_eq!(line.len(), CSV_HEADER.len());
        assert_eq!(line[15], "0.300000");
        assert_eq!(line[26], "0.200000");
        // The same results and seed give the same table, byte for byte.
        let again = summarize("bottle", "fingertip", 0.0, &results, 42);
        assert_eq!(super::csv(&[again]), csv);
    }
}
