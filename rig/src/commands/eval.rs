//! `rig eval`: the paper-style table of retargeting methods on the physics world's tasks.

use std::io::Write;

use anyhow::Context;

use crate::cli::{EvalArgs, EvalCommandArgs};
use crate::cli_values::MethodArg;
use dataset::export::EpisodeFrames;
use experiments::eval::{self, EvalConfig, Method};
use experiments::report::{self, RowSummary, TimingEntry};
use experiments::seed_spread::SeedSpreadRow;
use experiments::table::TableRow;
use indicatif::{ProgressBar, ProgressStyle};
use sim::objects::ObjectKind;

/// `rig eval` from the command line: with `--json` the table's rows as JSON on `out`, the
/// human text on stderr.
pub fn command(args: &EvalCommandArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if !args.output.json {
        return eval(&args.eval, out);
    }
    let evaluation = evaluate(&args.eval, &mut std::io::stderr().lock())?;
    let mut files = vec![
        "table.md",
        "table.csv",
        "table.png",
        "diagnosis.md",
        "diagnosis.csv",
        "episodes.json",
        "timing.json",
    ];
    if !evaluation.spread.is_empty() {
        files.extend(["seeds.md", "seeds.csv"]);
    }
    let summary = serde_json::json!({
        "out": args.eval.out,
        "files": files,
        "rows": evaluation.rows.iter().map(RowSummary::from).collect::<Vec<_>>(),
        "seed_spread": evaluation.spread,
        "diagnosis": evaluation.diagnoses,
    });
    writeln!(out, "{}", serde_json::to_string_pretty(&summary)?)?;
    Ok(())
}

/// `rig eval`: the table, the per-episode results and the plots into `--out`, the progress and
/// the table on `out`.
pub fn eval(args: &EvalArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    evaluate(args, out).map(|_| ())
}

/// As [`eval`], returning the table's rows and the seeds' spread: the methods and demos loaded
/// (and the learned method's models), every episode run (in parallel), the results tabulated
/// and written.
fn evaluate(args: &EvalArgs, out: &mut dyn Write) -> anyhow::Result<Evaluation> {
    anyhow::ensure!(
        args.noise.is_finite() && args.noise >= 0.0,
        "--noise {} must be a standard deviation in metres (0 or more)",
        args.noise
    );
    let methods = methods(args)?;
    let demos_by_task = load_demos(args)?;
    // Every Ψ the learned rows need, loaded (and its seed checked) before any replay runs.
    for method in &methods {
        if let Method::Learned(learned) = method {
            for (task, _) in &demos_by_task {
                learned.model(*task)?;
            }
        }
    }
    // Nothing is written until every input is known good.
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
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
    let names: Vec<String> = methods.iter().map(Method::name).collect();
    let report::Tabulated {
        rows,
        entries,
        diagnoses,
    } = report::tabulate(&groups, &results, &names, args.seed, &args.out)?;
    let markdown = report::write_table(&args.out, &rows, &entries, args.noise)?;
    writeln!(out, "\n{markdown}")?;
    let diagnosis_markdown = report::write_diagnosis(&args.out, &diagnoses)?;
    writeln!(
        out,
        "How the replays ended, and what the physics engine saw while the robot moved (means over\nthe executed replays of each one's share of its 5-ms samples; docs/simulation.md, \"Why\nmethods fail\"):\n\n{diagnosis_markdown}"
    )?;
    let (spread, spread_markdown) = report::write_seed_spread(&args.out, &rows)?;
    if !spread.is_empty() {
        writeln!(
            out,
            "The learned method between its {} Ψ seeds (mean ± sd [min, max] of the seeds' rows):\n\n{spread_markdown}",
            args.seeds
        )?;
    }
    writeln!(
        out,
        "wrote {}/table.md, table.csv, table.png, diagnosis.md, diagnosis.csv, episodes.json, timing.json{} and a plot per task and method",
        args.out.display(),
        if spread.is_empty() {
            ""
        } else {
            ", seeds.md, seeds.csv"
        }
    )?;
    Ok(Evaluation {
        rows,
        spread,
        diagnoses,
    })
}

/// What an evaluation tabulated: the table's rows, with `--seeds` the learned method's spread
/// between the seeds, and the failure analysis.
struct Evaluation {
    rows: Vec<TableRow>,
    spread: Vec<SeedSpreadRow>,
    diagnoses: Vec<experiments::failures::DiagnosisRow>,
}

/// The methods `--method` names, the learned one once per Ψ seed with `--seeds K` (K > 1).
fn methods(args: &EvalArgs) -> anyhow::Result<Vec<Method>> {
    anyhow::ensure!(
        args.seeds == 1 || args.method.iter().any(|m| matches!(m, MethodArg::Learned)),
        "--seeds {} evaluates the learned method on Ψs of {} training seeds: add learned to --method",
        args.seeds,
        args.seeds
    );
    let mut methods = Vec::new();
    for m in &args.method {
        match m {
            MethodArg::Learned if args.seeds > 1 => {
                for seed in 0..args.seeds {
                    let l = learned(args.models.as_deref(), &args.latent)?.with_psi_seed(seed);
                    methods.push(Method::Learned(std::sync::Arc::new(l)));
                }
            }
            _ => methods.push(method(m, args.models.as_deref(), &args.latent)?),
        }
    }
    Ok(methods)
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
    let mut timing = vec![None; jobs.len()];
    let mut all = eval::run_jobs(&jobs, workers, &mut |d| {
        let config = jobs[d.index].config;
        let name = format!("{} {}", config.task.name(), config.method.name());
        let line = eval::episode_line(d.index + 1, jobs.len(), &name, d.result, d.wall);
        bar.suspend(|| writeln!(out, "{line}").and_then(|()| out.flush()))
            .map_err(experiments::Error::Progress)?;
        bar.inc(1);
        timing[d.index] = Some(TimingEntry::of(config, d.result, d.wall));
        Ok(())
    })?
    .into_iter();
    bar.finish_and_clear();
    let timing: Vec<TimingEntry> = timing.into_iter().flatten().collect();
    if let Some(pace) = report::Pace::of(&timing) {
        writeln!(out, "{pace}")?;
    }
    report::write_json(&args.out, "timing.json", &timing)?;
    Ok(groups
        .iter()
        .map(|(_, demos)| all.by_ref().take(demos.len()).collect())
        .collect())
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
        MethodArg::Learned => Ok(Method::Learned(std::sync::Arc::new(learned(
            models, latent,
        )?))),
        MethodArg::Retarget(retargeter) => Ok(Method::Retarget(
            retargeter.config(),
            retarget::fit::HandFit::default(),
        )),
        MethodArg::Variant(retargeter, variant) => Ok(Method::Retarget(
            variant.apply(retargeter.config()),
            retarget::fit::HandFit::default(),
        )),
    }
}

/// The learned method on the Ψs under `models`, its latent optimised as `latent` says.
fn learned(
    models: Option<&std::path::Path>,
    latent: &crate::cli::LatentOptions,
) -> anyhow::Result<experiments::learned::Learned> {
    let models =
        models.context("--method learned needs --models DIR (the models `rig train` wrote)")?;
    let mut learned = experiments::learned::Learned::new(models, latent.config());
    learned.decoded_wrist = latent.decoded_wrist;
    learned.wrist_smoothing_s = latent.wrist_smoothing;
    Ok(learned)
}
