//! How much the learned method moves between trainings of Ψ (`rig eval --seeds K`): per task
//! (and the total) and cell, the mean of the seeds' rows, their standard deviation and their
//! range. A row's bootstrap interval ([`crate::intervals`]) says how far its number would move on
//! other demos with the same Ψ; this spread says how far it moves when Ψ is trained again on the
//! same triplets with another seed (its initial weights, its split, its batches' order).

use serde::Serialize;

use crate::eval::cell;
use crate::learned::learned_seed;
use crate::table::{TableRow, csv_number, markdown_table};

/// One cell's spread over the seeds' rows: over the seeds where the cell is defined (the
/// errors over successes are not where a seed had no success).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// The seeds where the cell is defined.
    pub seeds: usize,
    pub mean: f64,
    /// The sample standard deviation (n − 1); NaN with fewer than two seeds.
    pub sd: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    /// The spread of the finite `values`.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let values: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
        let n = values.len();
        if n == 0 {
            return Self {
                seeds: 0,
                mean: f64::NAN,
                sd: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
            };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let sd = if n < 2 {
            f64::NAN
        } else {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        };
        Self {
            seeds: n,
            mean,
            sd,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }

    /// `0.30 ± 0.10 [0.20, 0.40]` (mean ± sd [min, max]), `–` where no seed has the cell.
    fn markdown(&self, digits: usize) -> String {
        if self.seeds == 0 {
            return "–".into();
        }
        format!(
            "{} ± {} [{}, {}]{}",
            cell(self.mean, digits),
            cell(self.sd, digits),
            cell(self.min, digits),
            cell(self.max, digits),
            if self.seeds > 1 {
                String::new()
            } else {
                " (1 seed)".into()
            }
        )
    }
}

/// The learned method's spread between the Ψ seeds on one task (or the total) and noise.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedSpreadRow {
    pub task: String,
    pub noise_m: f64,
    /// The training seeds of Ψ whose rows these are.
    pub psi_seeds: Vec<u64>,
    /// Episodes per seed (the task's demos).
    pub episodes: usize,
    pub success_rate: Spread,
    pub paper_success_rate: Spread,
    pub subtasks: Spread,
    /// Over each seed's successes.
    pub com_error_m: Spread,
    pub orientation_error_rad: Spread,
    pub com_error_all_m: Spread,
}

/// The spread of every task's `learned-seed-K` rows (in the rows' order of tasks), where a task
/// has rows of two seeds or more; nothing otherwise.
pub fn spread(rows: &[TableRow]) -> Vec<SeedSpreadRow> {
    let mut tasks: Vec<&str> = Vec::new();
    for r in rows {
        if learned_seed(&r.method).is_some() && !tasks.contains(&r.task.as_str()) {
            tasks.push(&r.task);
        }
    }
    tasks
        .into_iter()
        .filter_map(|task| {
            let of_task: Vec<(u64, &TableRow)> = rows
                .iter()
                .filter(|r| r.task == task)
                .filter_map(|r| learned_seed(&r.method).map(|s| (s, r)))
                .collect();
            (of_task.len() >= 2).then(|| {
                let over = |f: fn(&TableRow) -> f64| Spread::of(of_task.iter().map(|(_, r)| f(r)));
                SeedSpreadRow {
                    task: task.into(),
                    noise_m: of_task[0].1.noise,
                    psi_seeds: of_task.iter().map(|(s, _)| *s).collect(),
                    episodes: of_task[0].1.episodes,
                    success_rate: over(|r| r.success_rate),
                    paper_success_rate: over(|r| r.paper_success_rate),
                    subtasks: over(|r| r.subtasks),
                    com_error_m: over(|r| r.com_error),
                    orientation_error_rad: over(|r| r.orientation_error),
                    com_error_all_m: over(|r| r.com_error_all),
                }
            })
        })
        .collect()
}

impl SeedSpreadRow {
    /// The cells in the tables' order, with their names and digits.
    fn cells(&self) -> [(&'static str, &Spread, usize); 6] {
        [
            ("success_rate", &self.success_rate, 2),
            ("paper_success_rate", &self.paper_success_rate, 2),
            ("subtasks", &self.subtasks, 2),
            ("com_error", &self.com_error_m, 4),
            ("orientation_error", &self.orientation_error_rad, 3),
            ("com_error_all", &self.com_error_all_m, 4),
        ]
    }

    fn seeds_list(&self) -> String {
        self.psi_seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// The Markdown table's columns.
pub const MARKDOWN_HEADER: [&str; 10] = [
    "task",
    "noise (m)",
    "Ψ seeds",
    "episodes per seed",
    "success rate",
    "pick and place (paper's success)",
    "subtasks (of 2)",
    "COM error (m)",
    "orientation error (rad)",
    "COM error, all (m)",
];

/// The spread as Markdown: each cell `mean ± sd [min, max]` over the seeds.
pub fn markdown(rows: &[SeedSpreadRow]) -> String {
    markdown_table(
        &MARKDOWN_HEADER,
        rows.iter().map(|r| {
            let mut cells = vec![
                r.task.clone(),
                cell(r.noise_m, 3),
                r.seeds_list(),
                r.episodes.to_string(),
            ];
            cells.extend(r.cells().iter().map(|(_, s, digits)| s.markdown(*digits)));
            cells
        }),
    )
}

/// The spread as CSV: per cell its mean, sd, min, max and the seeds where it is defined (the
/// errors in m and rad), an empty cell where there is no value.
pub fn csv(rows: &[SeedSpreadRow]) -> String {
    let mut header = vec![
        "task".to_string(),
        "noise_m".into(),
        "psi_seeds".into(),
        "episodes".into(),
    ];
    if let Some(first) = rows.first() {
        for (name, _, _) in first.cells() {
            for stat in ["mean", "sd", "min", "max", "seeds"] {
                header.push(format!("{name}_{stat}"));
            }
        }
    }
    let mut out = header.join(",");
    out.push('\n');
    for r in rows {
        let mut cells = vec![
            r.task.clone(),
            csv_number(r.noise_m),
            r.seeds_list(),
            r.episodes.to_string(),
        ];
        for (_, s, _) in r.cells() {
            cells.extend([
                csv_number(s.mean),
                csv_number(s.sd),
                csv_number(s.min),
                csv_number(s.max),
                s.seeds.to_string(),
            ]);
        }
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learned::learned_name;
    use crate::table::{summarize, tests::result};

    #[test]
    fn a_seeds_name_reads_back_its_seed() {
        assert_eq!(learned_name(None), "learned");
        assert_eq!(learned_seed(&learned_name(Some(7))), Some(7));
        assert_eq!(learned_seed("learned"), None);
        assert_eq!(learned_seed("fingertip"), None);
        assert_eq!(learned_seed("learned-seed-"), None);
    }

    #[test]
    fn the_spread_is_the_mean_sd_and_range_of_the_seeds_rows() {
        // Known values: 0.2, 0.4, 0.9 have mean 0.5 and sample sd √0.13.
        let s = Spread::of([0.2, 0.4, 0.9, f64::NAN]);
        assert_eq!(s.seeds, 3);
        assert!((s.mean - 0.5).abs() < 1e-12);
        assert!((s.sd - 0.13f64.sqrt()).abs() < 1e-12, "{s:?}");
        assert_eq!((s.min, s.max), (0.2, 0.9));
        let one = Spread::of([0.3]);
        assert!(one.sd.is_nan() && one.mean == 0.3);
        assert_eq!(Spread::of([f64::NAN]).seeds, 0);

        // Three seeds of the bowl: 1, 2 and 4 successes of 5, with COM errors over successes of
        // 0.01, 0.02 and 0.04 m; a baseline's row and a single seed's book row are left out.
        let bowl =
            |k: usize| -> Vec<_> { (0..5).map(|i| result(i < k, 0.01 * (k as f64))).collect() };
        let rows = vec![
            summarize("bowl", "fingertip", 0.0, &bowl(0), 1),
            summarize("bowl", "learned-seed-0", 0.0, &bowl(1), 1),
            summarize("bowl", "learned-seed-1", 0.0, &bowl(2), 1),
            summarize("bowl", "learned-seed-2", 0.0, &bowl(4), 1),
            summarize("book", "learned-seed-0", 0.0, &bowl(0), 1),
        ];
        let spread = spread(&rows);
        assert_eq!(spread.len(), 1, "{spread:?}");
        let b = &spread[0];
        assert_eq!((b.task.as_str(), b.episodes), ("bowl", 5));
        assert_eq!(b.psi_seeds, vec![0, 1, 2]);
        let rates = Spread::of([0.2, 0.4, 0.8]);
        assert_eq!(b.success_rate, rates);
        assert!((b.com_error_m.mean - 0.07 / 3.0).abs() < 1e-12);
        let md = markdown(&spread);
        assert!(
            md.contains(&format!(
                "| bowl | 0.000 | 0 1 2 | 5 | 0.47 ± {:.2} [0.20, 0.80] |",
                rates.sd
            )),
            "{md}"
        );
        let csv = csv(&spread);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 2);
        let header = lines[0].split(',').count();
        assert_eq!(header, 4 + 6 * 5);
        assert_eq!(lines[1].split(',').count(), header);
        assert!(
            lines[1].starts_with("bowl,0.000000,0 1 2,5,0.466667,"),
            "{csv}"
        );
        // No seeded rows, no spread.
        assert!(super::spread(&rows[..1]).is_empty());
    }
}
