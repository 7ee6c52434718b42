//! `rig detect`, `rig calibrate intrinsics|cameras`, `rig track`, `rig board render`.

use std::io::Write;

use calibration::board::Board;
use calibration::images;
use calibration::markers::{DetectorConfig, detector};
use calibration::tracking::ObjectModel;
use calibration::workflow::{self, RigOptions};

use crate::cli::{BoardRenderArgs, CamerasArgs, DetectArgs, IntrinsicsArgs, TrackArgs};

/// A warning or note of the calibration on the way, on standard error.
fn note(line: String) {
    eprintln!("rig: {line}");
}

fn load_board(path: &std::path::Path) -> anyhow::Result<Board> {
    Ok(workflow::load_board(path, &mut |w| {
        note(format!("warning: {w}"))
    })?)
}

pub fn detect(args: &DetectArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let config = DetectorConfig {
        refinement: args.refinement,
        decimation: args.decimation,
        threads: args.threads,
        ..DetectorConfig::default()
    };
    let mut det = detector(args.dictionary, &config)?;
    let results = workflow::detect_images(det.as_mut(), &args.images)?;
    if args.json {
        serde_json::to_writer(&mut *out, &results)?;
        writeln!(out)?;
    } else {
        for r in &results {
            write!(out, "{r}")?;
        }
    }
    Ok(())
}

/// `rig calibrate intrinsics`: the human text on `out`; the summary for `--json`.
pub fn calibrate_intrinsics(
    args: &IntrinsicsArgs,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    let board = load_board(&args.board)?;
    let name = args.name.clone().unwrap_or_else(|| {
        args.images
            .file_name()
            .map_or("cam0".into(), |n| n.to_string_lossy().into_owned())
    });
    let run = workflow::calibrate_intrinsics(&board, &args.board, &args.images, &name, &args.out)?;
    write!(out, "{run}")?;
    Ok(serde_json::to_value(run.summary())?)
}

/// `rig calibrate cameras`: the human text on `out`; the summary for `--json`.
pub fn calibrate_cameras(
    args: &CamerasArgs,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    let board = load_board(&args.board)?;
    let options = RigOptions {
        intrinsics_views: args
            .intrinsics_views
            .unwrap_or_else(|| RigOptions::default_intrinsics_views(args.fix_intrinsics)),
        world_frame: args.world_frame.clone(),
        t_world_board: args.board_pose,
        fix_intrinsics: args.fix_intrinsics,
    };
    let run = workflow::calibrate_rig(&board, &args.images, &options, &args.out, &mut note)?;
    write!(out, "{run}")?;
    Ok(serde_json::to_value(run.summary())?)
}

/// `rig track`: a JSON line per frame-set as it is tracked.
pub fn track(args: &TrackArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let model = ObjectModel::load(&args.object)?;
    workflow::track_images(&args.calibration, &model, &args.images, &mut |line| {
        serde_json::to_writer(&mut *out, line)?;
        writeln!(out)
    })?;
    Ok(())
}

pub fn board_render(args: &BoardRenderArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.dpi < 50 || args.dpi > 2400 {
        anyhow::bail!(
            "--dpi {}: use a printer resolution between 50 and 2400",
            args.dpi
        );
    }
    let board = load_board(&args.board)?;
    let metres_per_dot = 0.0254 / f64::from(args.dpi);
    let unit = match &board {
        Board::Charuco(b) => b.square_length,
        Board::Grid(g) => g.marker_length,
    };
    let px = (unit / metres_per_dot).round().max(8.0) as u32;
    let (image, _, _) = calibration::render::board_image(&board, px, args.margin_mm / 1000.0)?;
    images::save(&args.out, &image)?;
    let (w, h) = images::size(&image);
    writeln!(
        out,
        "wrote {}: {w} × {h} px, {:.1} × {:.1} mm at {} dpi (print at 100 % scale; a {} measures {:.3} mm on paper, {:.3} mm in the board file{})",
        args.out.display(),
        f64::from(w) * metres_per_dot * 1e3,
        f64::from(h) * metres_per_dot * 1e3,
        args.dpi,
        if matches!(board, Board::Charuco(_)) {
            "square"
        } else {
            "marker"
        },
        f64::from(px) * metres_per_dot * 1e3,
        unit * 1e3,
        if (f64::from(px) * metres_per_dot - unit).abs() > 1e-3 * unit {
            ": measure the print and correct the board file"
        } else {
            ""
        }
    )?;
    Ok(())
}
