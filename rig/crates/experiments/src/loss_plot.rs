//! The loss curves of a training run (`loss.png` beside the model): train and validation loss
//! per epoch on a log axis.

use std::path::Path;

use plotters::prelude::*;
use retarget::learned::EpochLoss;

use crate::{Error, Result};

/// A log axis's tick as three significant digits: its ticks are decimal fractions, which binary
/// floats print as 0.30000000000000004.
fn tick_label(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let decimals = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    let text = format!("{v:.decimals$}");
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        text
    }
}

/// The loss curves of a training run.
pub fn plot_losses(history: &[EpochLoss], title: &str, path: &Path) -> Result<()> {
    let fail = |message: String| Error::Draw {
        path: path.to_path_buf(),
        message,
    };
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    let values: Vec<f64> = history
        .iter()
        .flat_map(|e| std::iter::once(e.train).chain(e.validation))
        .filter(|v| *v > 0.0 && v.is_finite())
        .collect();
    let lo = values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .max(1e-9);
    let hi = values.iter().copied().fold(0.0, f64::max).max(lo * 10.0);
    let end = history.len().max(2) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(1.0..end, (lo * 0.8..hi * 1.2).log_scale())
        .map_err(|e| fail(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("epoch")
        .y_desc("loss (normalised units)")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| tick_label(*v))
        .draw()
        .map_err(|e| fail(e.to_string()))?;
    let train: Vec<(f64, f64)> = history
        .iter()
        .map(|e| (e.epoch as f64 + 1.0, e.train))
        .collect();
    chart
        .draw_series(LineSeries::new(train, BLUE.stroke_width(2)))
        .map_err(|e| fail(e.to_string()))?
        .label("train")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE));
    let validation: Vec<(f64, f64)> = history
        .iter()
        .filter_map(|e| e.validation.map(|v| (e.epoch as f64 + 1.0, v)))
        .collect();
    if !validation.is_empty() {
        chart
            .draw_series(LineSeries::new(validation, RED.stroke_width(2)))
            .map_err(|e| fail(e.to_string()))?
            .label("validation")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| fail(e.to_string()))?;
    root.present().map_err(|e| fail(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::tick_label;

    #[test]
    fn log_axis_ticks_read_as_three_significant_digits() {
        assert_eq!(tick_label(0.30000000000000004), "0.3");
        assert_eq!(tick_label(0.6000000000000001), "0.6");
        assert_eq!(tick_label(0.00134), "0.00134");
        assert_eq!(tick_label(2.0), "2");
        assert_eq!(tick_label(150.0), "150");
        assert_eq!(tick_label(0.0), "0");
    }
}
