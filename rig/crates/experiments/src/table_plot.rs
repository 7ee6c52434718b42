//! The table as a picture: per task, a bar per method for the paper's success rate, the
//! subtasks and the COM error, each with its 95 % interval as a whisker and the paper's number as
//! a black cross.

use std::path::Path;

use plotters::prelude::*;

use crate::error::{Error, Result};
use crate::intervals::Interval;
use crate::paper::PaperRow;
use crate::table::TableRow;

/// One panel: its title, the value of a row, its interval, the paper's, the axis' top.
struct Panel {
    title: &'static str,
    value: fn(&TableRow) -> (f64, Interval),
    reported: fn(&PaperRow) -> f64,
    top: Option<f64>,
}

const PANELS: [Panel; 3] = [
    Panel {
        title: "pick and place (the paper's success)",
        value: |r| (r.paper_success_rate, r.intervals.paper_success_rate),
        reported: |p| p.success_rate,
        top: Some(1.0),
    },
    Panel {
        title: "subtasks done (of 2)",
        value: |r| (r.subtasks, r.intervals.subtasks),
        reported: |p| p.subtasks,
        top: Some(2.0),
    },
    Panel {
        title: "COM error over successes, m",
        value: |r| (r.com_error, r.intervals.com_error),
        reported: |p| p.com_error,
        top: None,
    },
];

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Draws `rows` (one noise level) to the PNG at `path`.
pub fn plot_table(rows: &[TableRow], title: &str, path: &Path) -> Result<()> {
    let fail = |message: String| Error::Draw {
        path: path.to_path_buf(),
        message,
    };
    let mut tasks: Vec<&str> = Vec::new();
    let mut methods: Vec<&str> = Vec::new();
    for r in rows {
        if !tasks.contains(&r.task.as_str()) {
            tasks.push(&r.task);
        }
        if !methods.contains(&r.method.as_str()) {
            methods.push(&r.method);
        }
    }
    let root = BitMapBackend::new(path, (1500, 1200)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    let root = root
        .titled(title, ("sans-serif", 26))
        .map_err(|e| fail(e.to_string()))?;
    for (panel, area) in PANELS.iter().zip(root.split_evenly((3, 1))) {
        draw_panel(panel, rows, &tasks, &methods, &area).map_err(fail)?;
    }
    root.present().map_err(|e| fail(e.to_string()))?;
    Ok(())
}

fn draw_panel(
    panel: &Panel,
    rows: &[TableRow],
    tasks: &[&str],
    methods: &[&str],
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
) -> std::result::Result<(), String> {
    let highest = rows
        .iter()
        .flat_map(|r| {
            let (v, i) = (panel.value)(r);
            [v, i.hi, r.paper.as_ref().map_or(f64::NAN, panel.reported)]
        })
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let top = panel.top.unwrap_or((highest * 1.15).max(0.01));
    let mut chart = ChartBuilder::on(area)
        .margin(15)
        .caption(panel.title, ("sans-serif", 20))
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(-0.5..(tasks.len() as f64 - 0.5), 0.0..top)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(tasks.len().max(1))
        .x_label_formatter(&|x| {
            let k = x.round();
            if (x - k).abs() < 1e-6 && k >= 0.0 {
                tasks
                    .get(k as usize)
                    .map_or(String::new(), |t| t.to_string())
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(|e| e.to_string())?;
    let width = 0.8 / methods.len().max(1) as f64;
    for (m, method) in methods.iter().enumerate() {
        let colour = COLOURS[m % COLOURS.len()];
        let mut bars = Vec::new();
        let mut whiskers = Vec::new();
        let mut crosses = Vec::new();
        for (t, task) in tasks.iter().enumerate() {
            let Some(row) = rows.iter().find(|r| r.task == *task && r.method == *method) else {
                continue;
            };
            let x = t as f64 - 0.4 + width * (m as f64 + 0.5);
            let (value, interval) = (panel.value)(row);
            if value.is_finite() {
                bars.push(Rectangle::new(
                    [(x - width * 0.4, 0.0), (x + width * 0.4, value.min(top))],
                    colour.filled(),
                ));
            }
            if interval.is_defined() {
                whiskers.push(PathElement::new(
                    [(x, interval.lo), (x, interval.hi.min(top))],
                    BLACK.stroke_width(2),
                ));
            }
            if let Some(reported) = row.paper.as_ref().map(panel.reported) {
                crosses.push(Cross::new((x, reported), 7, BLACK.stroke_width(3)));
            }
        }
        chart
            .draw_series(bars)
            .map_err(|e| e.to_string())?
            .label(method.to_string())
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], colour.filled()));
        chart.draw_series(whiskers).map_err(|e| e.to_string())?;
        chart.draw_series(crosses).map_err(|e| e.to_string())?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::EpisodeResult;
    use crate::table::summarize;

    #[test]
    fn the_table_plot_draws_a_png() {
        let results: Vec<EpisodeResult> = (0..6)
            .map(|k| crate::table::tests::result(k % 2 == 0, 0.03))
            .collect();
        let rows = vec![
            summarize("bottle", "fingertip", 0.0, &results, 1),
            summarize("bottle", "learned", 0.0, &results[..3], 1),
        ];
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("table.png");
        plot_table(&rows, "test", &path).unwrap_or_else(|e| panic!("{e}"));
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert!(bytes.starts_with(b"\x89PNG"), "not a PNG");
    }
}
