//! `rig eval`: the paper-style table of retargeting methods on the physics world's tasks.

use std::io::Write;

use anyhow::Context;

use crate::cli::{EvalArgs, EvalCommandArgs};
use crate::cli_values::MethodArg;
use dataset::export::EpisodeFrames;
use experiments::eval::{self, EvalConfig, Method};
use experiments::table::{self, TableRow};
use indicatif::{ProgressBar, ProgressStyle};
use sim::objects::ObjectKind;

/// `rig eval` from the command line: with `--json` the table's rows as JSON on `out`, the
/// human text on stderr.
pub fn command(args: &EvalCommandArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if !args.output.json {
        return eval(&args.eval, out);
    }
    let rows = evaluate(&args.eval, &mut std::io::stderr().lock())?;
    let summary = serde_json::json!({
        "out": args.eval.out,
        "files": ["table.md", "table.csv", "table.png", "episodes.json", "timing.json"],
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

/// As [`eval`], returning the table's rows: the demos loaded, every episode run (in parallel),
/// the results tabulated and written.
fn evaluate(args: &EvalArgs, out: &mut dyn Write) -> anyhow::Result<Vec<TableRow>> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    anyhow::ensure!(
        args.noise.is_finite() && args.noise >= 0.0,
        "--noise {} must be a standard deviation in metres (0 or more)",
        args.noise
    );
    let methods = args
        .method
        .iter()
        .map(|m| method(m, args.models.as_deref(), &args.latent))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let demos_by_task = load_demos(args)?;
    // One configuration per task and method (task-major), each over its task's demos.
    let groups: Vec<(EvalConfig, &[EpisodeFrames])> = demos_by_task
        .iter()
        .flat_map(|(task, demos)| {
            methods.iter().map(move |method| {
                let config = EvalConfig {
                    task: *task,
                    method: method.clone(),
                    noise: args.noise,
                    seed: args.seed,
                    settle: 1.0,
                    realtime: args.realtime,
                };
                (config, demos.as_slice())
            })
        })
        .collect();
    let counts = demos_by_task
        .iter()
        .map(|(task, demos)| format!("{} {}", demos.len(), task.name()))
        .collect::<Vec<_>>()
        .join(" + ");
    writeln!(
        out,
        "{counts} demos × {} methods, input noise σ = {} m",
        methods.len(),
        args.noise
    )?;
    let results = run(args, &groups, out)?;
    let (mut rows, per_episode) = tabulate(args, &groups, &results)?;
    if demos_by_task.len() > 1 {
        for method in &methods {
            let strata: Vec<&[eval::EpisodeResult]> = groups
                .iter()
                .zip(&results)
                .filter(|((config, _), _)| config.method.name() == method.name())
                .map(|(_, r)| r.as_slice())
                .collect();
            if let Some(t) = table::total(method.name(), args.noise, &strata, args.seed) {
                rows.push(t);
            }
        }
    }
    write_table(args, &rows, &per_episode, out)?;
    Ok(rows)
}

/// Every task's demos (at most `--limit` each): a task without any is an error before anything
/// runs.
fn load_demos(args: &EvalArgs) -> anyhow::Result<Vec<(ObjectKind, Vec<EpisodeFrames>)>> {
    let mut demos_by_task = Vec::new();
    for &task in &args.task {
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
        demos_by_task.push((task, demos));
    }
    Ok(demos_by_task)
}

/// Runs every episode of every group, `--jobs` at once, with a progress bar over the whole run
/// and a line per episode as it ends; writes `timing.json` (the wall-clock side of each
/// episode, which no seed reproduces). The results per group, in the demos' order.
fn run(
    args: &EvalArgs,
    groups: &[(EvalConfig, &[EpisodeFrames])],
    out: &mut dyn Write,
) -> anyhow::Result<Vec<Vec<eval::EpisodeResult>>> {
    let jobs: Vec<eval::Job<'_>> = groups
        .iter()
        .flat_map(|(config, demos)| demos.iter().map(move |demo| eval::Job { demo, config }))
        .collect();
    let workers = workers(args);
    writeln!(
        out,
        "{} episodes, {workers} at once, on {}",
        jobs.len(),
        if args.realtime {
            "the machine's clock"
        } else {
            "the simulated clock"
        }
    )?;
    let bar = ProgressBar::new(jobs.len() as u64).with_style(
        ProgressStyle::with_template(
            "{msg} [{bar:30}] {pos}/{len} episodes, {elapsed} elapsed, ETA {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message("eval");
    let mut timing = vec![serde_json::Value::Null; jobs.len()];
    let mut all = eval::run_jobs(&jobs, workers, &mut |d| {
        let config = jobs[d.index].config;
        let name = format!("{} {}", config.task.name(), config.method.name());
        let line = eval::episode_line(d.index + 1, jobs.len(), &name, d.result, d.wall);
        bar.suspend(|| writeln!(out, "{line}").and_then(|()| out.flush()))
            .map_err(experiments::Error::Progress)?;
        bar.inc(1);
        timing[d.index] = serde_json::json!({
            "task": config.task.name(),
            "method": config.method.name(),
            "episode": d.result.episode,
            "wall_s": d.wall.as_secs_f64(),
            "world_rate": d.result.world_rate,
        });
        Ok(())
    })?
    .into_iter();
    bar.finish_and_clear();
    let path = args.out.join("timing.json");
    std::fs::write(&path, serde_json::to_string_pretty(&timing)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(groups
        .iter()
        .map(|(_, demos)| all.by_ref().take(demos.len()).collect())
        .collect())
}

/// Each group's plot, its row of the table, and every episode's entry of `episodes.json`.
fn tabulate(
    args: &EvalArgs,
    groups: &[(EvalConfig, &[EpisodeFrames])],
    results: &[Vec<eval::EpisodeResult>],
) -> anyhow::Result<(Vec<TableRow>, Vec<serde_json::Value>)> {
    let mut rows = Vec::new();
    let mut per_episode = Vec::new();
    for ((config, _), results) in groups.iter().zip(results) {
        let (task, method) = (config.task, &config.method);
        let plot = args
            .out
            .join(format!("{}-{}.png", task.name(), method.name()));
        eval::plot(
            results,
            &format!(
                "{}: {} (dashed: the demo's object, solid: the physics world's)",
                task.name(),
                method.name()
            ),
            &plot,
        )?;
        for r in results {
            per_episode.push(serde_json::json!({
                "task": task.name(),
                "method": method.name(),
                "noise": args.noise,
                "episode": r.episode,
                "success": r.success,
                "paper_success": r.paper_success,
                "replay_speed": r.speed,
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
            results,
            args.seed,
        ));
    }
    Ok((rows, per_episode))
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
        "wrote {}/table.md, table.csv, table.png, episodes.json, timing.json and a plot per task and method",
        args.out.display()
    )?;
    Ok(())
}

/// How many episodes run at once: `--jobs`, else the machine's cores (one on the machine's
/// clock, where replays running side by side would each see a loaded machine).
fn workers(args: &EvalArgs) -> usize {
    match args.jobs {
        Some(n) => n,
        None if args.realtime => 1,
        None => std::thread::available_parallelism().map_or(1, usize::from),
    }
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
