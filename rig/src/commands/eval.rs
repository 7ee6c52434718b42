//! `rig eval`: the paper-style table of retargeting methods on the physics world's tasks.

use std::io::Write;

use anyhow::Context;

use crate::cli::{EvalArgs, EvalCommandArgs};
use crate::cli_values::MethodArg;
use experiments::eval::{self, EvalConfig, Method};
use experiments::table::{self, TableRow};

/// `rig eval` from the command line: with `--json` the table's rows as JSON on `out`, the
/// human text on stderr.
pub fn command(args: &EvalCommandArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if !args.output.json {
        return eval(&args.eval, out);
    }
    let rows = evaluate(&args.eval, &mut std::io::stderr().lock())?;
    let summary = serde_json::json!({
        "out": args.eval.out,
        "files": ["table.md", "table.csv", "table.png", "episodes.json"],
        "rows": rows.iter().map(row_json).collect::<Vec<_>>(),
    });
    writeln!(out, "{}", serde_json::to_string_pretty(&summary)?)?;
    Ok(())
}

/// One row of the table for scripts (NaN, where a cell has no value, is null).
fn row_json(row: &TableRow) -> serde_json::Value {
    let interval = |i: experiments::intervals::Interval| serde_json::json!([i.lo, i.hi]);
    serde_json::json!({
        "task": row.task,
        "method": row.method,
        "noise_m": row.noise,
        "episodes": row.episodes,
        "succeeded": row.succeeded,
        "success_rate": row.success_rate,
        "paper_success_rate": row.paper_success_rate,
        "subtasks": row.subtasks,
        "com_error_m": row.com_error,
        "com_error_all_m": row.com_error_all,
        "orientation_error_rad": row.orientation_error,
        "tcdm_success": row.tcdm_success,
        "tcdm_frobenius": row.tcdm_frobenius,
        "intervals_95": {
            "success_rate": interval(row.intervals.success_rate),
            "paper_success_rate": interval(row.intervals.paper_success_rate),
            "subtasks": interval(row.intervals.subtasks),
            "com_error_m": interval(row.intervals.com_error),
            "orientation_error_rad": interval(row.intervals.orientation_error),
        },
    })
}

/// `rig eval`: the table, the per-episode results and the plots into `--out`, the progress and
/// the table on `out`.
pub fn eval(args: &EvalArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    evaluate(args, out).map(|_| ())
}

/// As [`eval`], returning the table's rows.
fn evaluate(args: &EvalArgs, out: &mut dyn Write) -> anyhow::Result<Vec<TableRow>> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    anyhow::ensure!(
        args.noise.is_finite() && args.noise >= 0.0,
        "--noise {} must be a standard deviation in metres (0 or more)",
        args.noise
    );
    let tasks = args.task.clone();
    let methods = args
        .method
        .iter()
        .map(|m| method(m, args.models.as_deref(), &args.latent))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut rows: Vec<TableRow> = Vec::new();
    let mut per_episode = Vec::new();
    // Each method's results per task, for its total row (whose intervals resample per task).
    let mut by_method: std::collections::BTreeMap<&str, Vec<Vec<eval::EpisodeResult>>> =
        Default::default();
    for &task in &tasks {
        let mut demos = eval::demos_with(
            &args.episodes,
            task,
            dataset::export::damaged(args.accept_damaged),
        )?;
        if let Some(limit) = args.limit {
            demos.truncate(limit);
        }
        anyhow::ensure!(
            !demos.is_empty(),
            "no {} mocap episode in {} (record some with `rig simulate demos --task {}`)",
            task.name(),
            args.episodes
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            task.name()
        );
        for method in &methods {
            writeln!(
                out,
                "{}: {} on {} demos, input noise σ = {} m",
                task.name(),
                method.name(),
                demos.len(),
                args.noise
            )?;
            let config = EvalConfig {
                task,
                method: method.clone(),
                noise: args.noise,
                seed: args.seed,
                settle: 1.0,
            };
            let results = eval::evaluate(&demos, &config, out)?;
            let plot = args
                .out
                .join(format!("{}-{}.png", task.name(), method.name()));
            eval::plot(
                &results,
                &format!(
                    "{}: {} (dashed: the demo's object, solid: the physics world's)",
                    task.name(),
                    method.name()
                ),
                &plot,
            )?;
            for r in &results {
                per_episode.push(serde_json::json!({
                    "task": task.name(),
                    "method": method.name(),
                    "noise": args.noise,
                    "episode": r.episode,
                    "success": r.success,
                    "paper_success": r.paper_success,
                    "replay_speed": r.speed,
                    "world_rate": r.world_rate,
                    "palm_error_m": r.palm_error,
                    "place_error_m": r.place_error,
                    "subtasks": r.outcome.as_ref().map_or(0, |o| o.subtasks()),
                    "com_error_m": r.com_error,
                    "orientation_error_rad": r.orientation_error,
                    "tcdm_success": r.tcdm_success,
                    "failure": r.failure.clone().or_else(|| r.outcome.as_ref().and_then(|o| o.failure.clone())),
                }));
            }
            rows.push(table::summarize(
                task.name(),
                method.name(),
                args.noise,
                &results,
                args.seed,
            ));
            by_method.entry(method.name()).or_default().push(results);
        }
    }
    if tasks.len() > 1 {
        for method in &methods {
            let per_task = by_method.get(method.name()).map_or(&[][..], Vec::as_slice);
            let strata: Vec<&[eval::EpisodeResult]> = per_task.iter().map(Vec::as_slice).collect();
            if let Some(t) = table::total(method.name(), args.noise, &strata, args.seed) {
                rows.push(t);
            }
        }
    }
    write_table(args, &rows, &per_episode, out)?;
    Ok(rows)
}

/// The table (plot, Markdown, CSV) and the per-episode results into `--out`; the table on `out`.
fn write_table(
    args: &EvalArgs,
    rows: &[TableRow],
    per_episode: &[serde_json::Value],
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    experiments::table_plot::plot_table(
        rows,
        &format!(
            "input noise σ = {} m: ours with 95 % intervals, the paper's numbers as crosses",
            args.noise
        ),
        &args.out.join("table.png"),
    )?;
    let markdown = table::markdown(rows);
    writeln!(out, "\n{markdown}")?;
    let write = |name: &str, text: String| {
        let path = args.out.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    };
    write("table.md", markdown)?;
    write("table.csv", table::csv(rows))?;
    write("episodes.json", serde_json::to_string_pretty(per_episode)?)?;
    writeln!(
        out,
        "wrote {}/table.md, table.csv, table.png, episodes.json and a plot per task and method",
        args.out.display()
    )?;
    Ok(())
}

/// The method `--method` names: the scripted grasp, the learned method (its models under
/// `models`, its latent optimised as `latent` says), or a retargeter.
pub fn method(
    method: &MethodArg,
    models: Option<&std::path::Path>,
    latent: &crate::cli::LatentOptions,
) -> anyhow::Result<Method> {
    match method {
        MethodArg::Oracle => Ok(Method::Oracle),
        MethodArg::Learned => {
            let models = models
                .context("--method learned needs --models DIR (the models `rig train` wrote)")?;
            let mut learned = experiments::learned::Learned::new(models, latent.config());
            learned.decoded_wrist = latent.decoded_wrist;
            learned.wrist_smoothing_s = latent.wrist_smoothing;
            Ok(Method::Learned(std::sync::Arc::new(learned)))
        }
        MethodArg::Retarget(retargeter) => Ok(Method::Retarget(
            retargeter.config(),
            retarget::fit::HandFit::default(),
        )),
    }
}
