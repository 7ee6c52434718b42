//! Calibration reports: the residual histogram and per-camera RMS as a PNG, a text summary, and
//! where one camera's board corners fell (its coverage map).

use std::fmt::Write as _;
use std::path::Path;

use plotters::prelude::*;

use crate::CalibrationError;
use crate::intrinsics::{COVERAGE_GRID, Coverage, REACH_FOR_K3};
use crate::multicam::Calibration;

fn plot_error(path: &Path) -> impl Fn(String) -> CalibrationError + '_ {
    move |detail| CalibrationError::Calibration {
        what: format!("plot {}", path.display()),
        detail,
    }
}

/// Writes a PNG with two panels: the histogram of residual lengths over all cameras, and the
/// reprojection RMS of each camera.
pub fn write_plot(calibration: &Calibration, path: &Path) -> Result<(), CalibrationError> {
    let fail = plot_error(path);
    let root = BitMapBackend::new(path, (1400, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    let (left, right) = root.split_horizontally(700);
    let residuals = &calibration.residuals;
    let mut sorted = residuals.clone();
    sorted.sort_by(f64::total_cmp);
    let top = sorted
        .get(sorted.len().saturating_sub(1) * 995 / 1000)
        .copied()
        .unwrap_or(1.0)
        .max(1e-3)
        * 1.05;
    let bins = 60usize;
    let width = top / bins as f64;
    let mut counts = vec![0u32; bins];
    for r in residuals {
        let b = ((r / width) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let peak = counts.iter().copied().max().unwrap_or(1).max(1);
    let mut chart = ChartBuilder::on(&left)
        .caption(
            format!(
                "Reprojection residuals ({} points, RMS {:.3} px)",
                residuals.len(),
                calibration.rms
            ),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..top, 0u32..peak + peak / 10 + 1)
        .map_err(|e| fail(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("residual length, px")
        .y_desc("points")
        .draw()
        .map_err(|e| fail(e.to_string()))?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, &c)| {
            let x0 = i as f64 * width;
            Rectangle::new([(x0, 0), (x0 + width, c)], BLUE.mix(0.6).filled())
        }))
        .map_err(|e| fail(e.to_string()))?;
    let stats = &calibration.stats;
    let worst = stats.iter().map(|s| s.rms).fold(0.0, f64::max).max(1e-3) * 1.15;
    let mut bars = ChartBuilder::on(&right)
        .caption("RMS per camera", ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d((0..stats.len()).into_segmented(), 0.0..worst)
        .map_err(|e| fail(e.to_string()))?;
    bars.configure_mesh()
        .x_desc("camera")
        .y_desc("RMS, px")
        .x_label_formatter(&|v| match v {
            SegmentValue::CenterOf(i) | SegmentValue::Exact(i) => {
                stats.get(*i).map(|s| s.name.clone()).unwrap_or_default()
            }
            SegmentValue::Last => String::new(),
        })
        .draw()
        .map_err(|e| fail(e.to_string()))?;
    bars.draw_series(stats.iter().enumerate().map(|(i, s)| {
        Rectangle::new(
            [
                (SegmentValue::Exact(i), 0.0),
                (SegmentValue::Exact(i + 1), s.rms),
            ],
            GREEN.mix(0.7).filled(),
        )
    }))
    .map_err(|e| fail(e.to_string()))?;
    root.present().map_err(|e| fail(e.to_string()))?;
    Ok(())
}

/// A plain-text summary: the spanning tree, per-camera figures, totals.
pub fn summary(calibration: &Calibration) -> String {
    let mut out = String::new();
    let name = |i: usize| calibration.cameras.get(i).map_or("?", |c| c.name.as_str());
    let _ = writeln!(out, "spanning tree (parent → child, shared corners):");
    for (p, c, w) in &calibration.tree {
        let _ = writeln!(out, "  {} → {}  {w}", name(*p), name(*c));
    }
    let _ = writeln!(
        out,
        "camera     views  points  outliers  RMS px   σ centre mm  σ angle °  reach %   centre (world, m)"
    );
    for (s, cam) in calibration.stats.iter().zip(&calibration.cameras) {
        let c = cam.centre();
        let _ = writeln!(
            out,
            "{:<10} {:>5}  {:>6}  {:>8}  {:>6.3}   {:>11.3}  {:>9.4}  {:>7.0}   [{:+.3}, {:+.3}, {:+.3}]",
            s.name,
            s.views,
            s.observations,
            s.outliers,
            s.rms,
            // The root's σ are zero (it fixes the gauge): no minus sign.
            (s.sigma_centre * 1e3).abs(),
            s.sigma_angle.to_degrees().abs(),
            s.reach * 100.0,
            c.x,
            c.y,
            c.z
        );
    }
    let _ = writeln!(
        out,
        "reprojection RMS {:.4} px over {} points (start {:.3} px), {} solver steps",
        calibration.rms,
        calibration.residuals.len(),
        calibration.initial_rms,
        calibration.iterations
    );
    for w in calibration.warnings() {
        let _ = writeln!(out, "warning: {w}");
    }
    out
}

/// Writes the coverage map of `camera` (a `width × height` image): every corner of the views
/// used as a dot, the cells of the coverage grid with corners shaded, and the circle at
/// [`REACH_FOR_K3`] of the half-diagonal beyond which k3 is the data's to fix.
pub fn write_coverage(
    camera: &str,
    (width, height): (u32, u32),
    coverage: &Coverage,
    path: &Path,
) -> Result<(), CalibrationError> {
    let fail = plot_error(path);
    let (w, h) = (f64::from(width), f64::from(height));
    let scale = 900.0 / w.max(h);
    let size = ((w * scale) as u32 + 80, (h * scale) as u32 + 110);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{camera}: {} corners; {} of {} cells, reach {:.0} % of the half-diagonal",
                coverage.corners.len(),
                coverage.cells,
                coverage.of_cells,
                coverage.reach * 100.0
            ),
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(45)
        // Image rows grow downwards.
        .build_cartesian_2d(0.0..w, h..0.0)
        .map_err(|e| fail(e.to_string()))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("u, px")
        .y_desc("v, px")
        .draw()
        .map_err(|e| fail(e.to_string()))?;
    let (columns, rows) = COVERAGE_GRID;
    let (cw, ch) = (w / columns as f64, h / rows as f64);
    chart
        .draw_series(
            (0..rows)
                .flat_map(|r| (0..columns).map(move |c| (c, r)))
                .map(|(c, r)| {
                    let style = if coverage.covered.get(r * columns + c) == Some(&true) {
                        GREEN.mix(0.25).filled()
                    } else {
                        RED.mix(0.08).filled()
                    };
                    let (x, y) = (c as f64 * cw, r as f64 * ch);
                    Rectangle::new([(x, y), (x + cw, y + ch)], style)
                }),
        )
        .map_err(|e| fail(e.to_string()))?;
    let radius = REACH_FOR_K3 * (w / 2.0).hypot(h / 2.0);
    let circle: Vec<(f64, f64)> = (0..=180)
        .map(|i| {
            let a = f64::from(i) / 180.0 * std::f64::consts::TAU;
            (
                (w / 2.0 + radius * a.cos()).clamp(0.0, w),
                (h / 2.0 + radius * a.sin()).clamp(0.0, h),
            )
        })
        .collect();
    chart
        .draw_series(LineSeries::new(circle, BLACK.mix(0.5)))
        .map_err(|e| fail(e.to_string()))?;
    chart
        .draw_series(
            coverage
                .corners
                .iter()
                .map(|p| Circle::new((p[0], p[1]), 2, BLUE.filled())),
        )
        .map_err(|e| fail(e.to_string()))?;
    root.present().map_err(|e| fail(e.to_string()))?;
    Ok(())
}
