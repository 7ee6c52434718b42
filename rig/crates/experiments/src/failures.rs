//! The failure analysis of an evaluation: how each replay ended, by kind ([`Ending`]), and the
//! mean of each [`Diagnosis`] counter per task and method (`diagnosis.md`, `diagnosis.csv`).

use serde::Serialize;

use crate::diagnosis::Diagnosis;
use crate::eval::{EpisodeResult, cell};

/// How a replay ended, by kind (the first that applies).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// Both subtasks and put down within the place tolerance.
    Success,
    /// Both subtasks, put down elsewhere (the paper's success, not ours).
    PlacedElsewhere,
    /// The pre-flight refused R (reach, speed) or the replay stopped: the robot did not do it.
    NotExecuted,
    /// Pushed or knocked off the table.
    LeftTable,
    /// Never lifted.
    NotPicked,
    /// Lifted, then not put down at rest (dropped, toppled, still held).
    NotPutDown,
}

impl Ending {
    pub const ALL: [Ending; 6] = [
        Ending::Success,
        Ending::PlacedElsewhere,
        Ending::NotExecuted,
        Ending::LeftTable,
        Ending::NotPicked,
        Ending::NotPutDown,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Ending::Success => "success",
            Ending::PlacedElsewhere => "placed elsewhere",
            Ending::NotExecuted => "not executed",
            Ending::LeftTable => "left the table",
            Ending::NotPicked => "not picked",
            Ending::NotPutDown => "not put down",
        }
    }

    /// The kind of `r`'s ending.
    pub fn of(r: &EpisodeResult) -> Self {
        let Some(outcome) = &r.outcome else {
            return Ending::NotExecuted;
        };
        if r.success {
            return Ending::Success;
        }
        if r.paper_success {
            return Ending::PlacedElsewhere;
        }
        let failure = r.failure.as_deref().or(outcome.failure.as_deref());
        if failure.is_some_and(|f| f.starts_with("pre-flight") || f.starts_with("replay")) {
            Ending::NotExecuted
        } else if failure.is_some_and(|f| f.contains("left the table")) {
            Ending::LeftTable
        } else if outcome.subtasks() == 0 {
            Ending::NotPicked
        } else {
            Ending::NotPutDown
        }
    }
}

/// One row of `diagnosis.md`: a task and method's replays, their endings by kind and the mean of
/// each counter over the executed ones.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiagnosisRow {
    pub task: String,
    pub method: String,
    pub episodes: usize,
    /// Per [`Ending::ALL`], how many replays ended so.
    pub endings: Vec<(Ending, usize)>,
    /// The mean of each counter over the replays that have one (NaNs left out).
    pub mean: Diagnosis,
}

/// The mean of `values` leaving NaNs out; NaN of none.
fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values
        .filter(|v| !v.is_nan())
        .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

/// The row of a task and method's results.
pub fn row(task: &str, method: &str, results: &[EpisodeResult]) -> DiagnosisRow {
    let endings = Ending::ALL
        .iter()
        .map(|&e| (e, results.iter().filter(|r| Ending::of(r) == e).count()))
        .collect();
    let d: Vec<&Diagnosis> = results
        .iter()
        .filter_map(|r| r.diagnosis.as_ref())
        .collect();
    let m = |f: fn(&Diagnosis) -> f64| mean(d.iter().map(|x| f(x)));
    let mut joints = [0usize; 16];
    for j in d.iter().filter_map(|x| x.most_saturated_joint) {
        joints[j] += 1;
    }
    DiagnosisRow {
        task: task.into(),
        method: method.into(),
        episodes: results.len(),
        endings,
        mean: Diagnosis {
            samples: d.iter().map(|x| x.samples).sum(),
            contact_share: m(|x| x.contact_share),
            held_share: m(|x| x.held_share),
            tips_touching: m(|x| x.tips_touching),
            max_tip_depth_m: m(|x| x.max_tip_depth_m),
            tip_penetration_share: m(|x| x.tip_penetration_share),
            peak_force_n: m(|x| x.peak_force_n),
            grip_force_n: m(|x| x.grip_force_n),
            saturation_share: m(|x| x.saturation_share),
            most_saturated_joint: crate::diagnosis::most_often(&joints),
            slip_m: m(|x| x.slip_m),
            slip_share: m(|x| x.slip_share),
        },
    }
}

/// The columns of the table.
const HEADER: [&str; 14] = [
    "task",
    "method",
    "episodes",
    "endings",
    "touching",
    "held",
    "tips touching",
    "deepest tip (mm)",
    "tips > 2 mm in",
    "peak force (N)",
    "grip force (N)",
    "torque saturated",
    "most saturated joint",
    "slip (mm)",
];

fn cells(row: &DiagnosisRow) -> Vec<String> {
    let d = &row.mean;
    let endings: Vec<String> = row
        .endings
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(e, n)| format!("{} {n}", e.name()))
        .collect();
    vec![
        row.task.clone(),
        row.method.clone(),
        row.episodes.to_string(),
        endings.join(", "),
        cell(d.contact_share, 2),
        cell(d.held_share, 2),
        cell(d.tips_touching, 1),
        cell(d.max_tip_depth_m * 1e3, 1),
        cell(d.tip_penetration_share, 2),
        cell(d.peak_force_n, 1),
        cell(d.grip_force_n, 1),
        cell(d.saturation_share, 2),
        d.most_saturated_joint.map_or("–".into(), |j| {
            retarget::robots::AllegroHand::JOINT_NAMES[j].to_string()
        }),
        cell(d.slip_m * 1e3, 0),
    ]
}

/// The rows as a Markdown table, the shares of the samples a counter is defined on.
pub fn markdown(rows: &[DiagnosisRow]) -> String {
    crate::table::markdown_table(&HEADER, rows.iter().map(cells))
}

/// The rows as CSV: an ending's count per column, then each counter.
pub fn csv(rows: &[DiagnosisRow]) -> String {
    let mut out = String::from("task,method,episodes");
    for e in Ending::ALL {
        out.push_str(&format!(",{}", e.name().replace(' ', "_")));
    }
    out.push_str(",contact_share,held_share,tips_touching,max_tip_depth_m,tip_penetration_share,peak_force_n,grip_force_n,saturation_share,most_saturated_joint,slip_m,slip_share\n");
    for row in rows {
        let d = &row.mean;
        let n = crate::table::csv_number;
        out.push_str(&format!("{},{},{}", row.task, row.method, row.episodes));
        for (_, count) in &row.endings {
            out.push_str(&format!(",{count}"));
        }
        out.push_str(&format!(
            ",{},{},{},{},{},{},{},{},{},{},{}\n",
            n(d.contact_share),
            n(d.held_share),
            n(d.tips_touching),
            n(d.max_tip_depth_m),
            n(d.tip_penetration_share),
            n(d.peak_force_n),
            n(d.grip_force_n),
            n(d.saturation_share),
            d.most_saturated_joint.map_or(String::new(), |j| {
                retarget::robots::AllegroHand::JOINT_NAMES[j].to_string()
            }),
            n(d.slip_m),
            n(d.slip_share),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(picked: bool, placed: bool, failure: Option<&str>) -> sim::tasks::TaskOutcome {
        sim::tasks::TaskOutcome {
            picked,
            placed,
            success: picked && placed,
            failure: failure.map(Into::into),
            max_tilt: 0.0,
            max_clearance: 0.0,
        }
    }

    #[test]
    fn endings_are_sorted_by_kind_and_the_row_counts_and_averages_them() {
        let result = crate::table::tests::result;
        let success = EpisodeResult {
            outcome: Some(outcome(true, true, None)),
            ..result(true, 0.02)
        };
        let elsewhere = EpisodeResult {
            outcome: Some(outcome(true, true, None)),
            paper_success: true,
            failure: Some("put down 9.0 cm from where the demo put it".into()),
            ..result(false, 0.09)
        };
        let refused = EpisodeResult {
            failure: Some("pre-flight: at 1×: joint1 too fast".into()),
            ..result(false, f64::NAN)
        };
        let stopped = EpisodeResult {
            outcome: Some(outcome(false, false, None)),
            failure: Some("replay: the arm reported error 22".into()),
            ..result(false, 0.3)
        };
        let knocked = EpisodeResult {
            outcome: Some(outcome(
                false,
                false,
                Some("the bottle left the table at 3.10 s"),
            )),
            ..result(false, 0.7)
        };
        let untouched = EpisodeResult {
            outcome: Some(outcome(false, false, Some("never picked"))),
            ..result(false, 0.05)
        };
        let dropped = EpisodeResult {
            outcome: Some(outcome(true, false, Some("not put down at rest"))),
            ..result(false, 0.2)
        };
        let cases = [
            (&success, Ending::Success),
            (&elsewhere, Ending::PlacedElsewhere),
            (&refused, Ending::NotExecuted),
            (&stopped, Ending::NotExecuted),
            (&knocked, Ending::LeftTable),
            (&untouched, Ending::NotPicked),
            (&dropped, Ending::NotPutDown),
        ];
        for (r, ending) in cases {
            assert_eq!(Ending::of(r), ending, "{:?}", r.failure);
        }
        // The row: endings counted, the counters averaged over the replays that have them.
        let counted = |contact_share, saturation_share, joint| Diagnosis {
            samples: 10,
            contact_share,
            held_share: f64::NAN,
            tips_touching: 2.0,
            max_tip_depth_m: 0.004,
            tip_penetration_share: 0.5,
            peak_force_n: 10.0,
            grip_force_n: f64::NAN,
            saturation_share,
            most_saturated_joint: joint,
            slip_m: 0.0,
            slip_share: f64::NAN,
        };
        let results = vec![
            EpisodeResult {
                diagnosis: Some(counted(0.2, 0.1, Some(13))),
                ..knocked.clone()
            },
            EpisodeResult {
                diagnosis: Some(counted(0.6, f64::NAN, Some(13))),
                ..knocked.clone()
            },
            EpisodeResult {
                diagnosis: Some(counted(0.4, 0.3, Some(2))),
                ..dropped.clone()
            },
            refused.clone(),
        ];
        let row = row("bottle", "fingertip", &results);
        assert_eq!(row.episodes, 4);
        let count = |e: Ending| row.endings.iter().find(|(x, _)| *x == e).map(|(_, n)| *n);
        assert_eq!(count(Ending::LeftTable), Some(2));
        assert_eq!(count(Ending::NotPutDown), Some(1));
        assert_eq!(count(Ending::NotExecuted), Some(1));
        assert_eq!(count(Ending::Success), Some(0));
        assert!((row.mean.contact_share - 0.4).abs() < 1e-12);
        // A NaN share is left out of the mean, not taken for 0.
        assert!((row.mean.saturation_share - 0.2).abs() < 1e-12);
        assert!(row.mean.grip_force_n.is_nan());
        assert_eq!(row.mean.samples, 30);
        assert_eq!(row.mean.most_saturated_joint, Some(13));
        let md = markdown(std::slice::from_ref(&row));
        assert!(
            md.contains(
                "| bottle | fingertip | 4 | not executed 1, left the table 2, not put down 1 |"
            ),
            "{md}"
        );
        assert!(md.contains("joint_13.0"), "{md}");
        let csv = csv(std::slice::from_ref(&row));
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(
            lines[0].split(',').count(),
            lines[1].split(',').count(),
            "{csv}"
        );
        assert!(
            lines[1].starts_with("bottle,fingertip,4,0,0,1,2,0,1,0.400000,"),
            "{csv}"
        );
    }
}
