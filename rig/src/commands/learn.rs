//! `rig train`, `rig synthesize` and `rig retarget`: the learned retargeter's commands.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use retarget::learned::Progress;

use crate::cli::{
    HandScaleArg, HumanInitArg, RetargetArgs, SynthesizeArgs, TrainManifoldArgs,
    TrainManifoldOhrArgs, TrainOptions, TrainRegressorArgs,
};
use experiments::learned::HumanInit;
use experiments::method::Method;
use experiments::pipeline::{
    self, Checkpoint, Demo, ManifoldData, ManifoldOptions, RegressorOptions, Synthesis,
    SynthesisOptions, TrainingReport,
};
use retarget::fit::HandFit;

fn bar_style() -> ProgressStyle {
    ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} steps, {elapsed} elapsed, ETA {eta}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
}

/// The domain's training options from the command line's.
fn train_options(options: &TrainOptions) -> pipeline::TrainOptions {
    pipeline::TrainOptions {
        models: options.models.clone(),
        epochs: options.epochs,
        batch: options.batch,
        learning_rate: options.learning_rate,
        seed: options.seed,
        fresh: options.fresh,
    }
}

/// Clears a model directory's checkpoint for `--fresh`; says whether a run resumes.
fn prepare(dir: &Path, fresh: bool, out: &mut dyn Write) -> anyhow::Result<()> {
    match pipeline::prepare_checkpoint(dir, fresh)? {
        Checkpoint::Absent => {}
        Checkpoint::Deleted(checkpoint) => writeln!(
            out,
            "  --fresh: deleted the checkpoint in {}",
            checkpoint.display()
        )?,
        Checkpoint::Resuming(checkpoint) => writeln!(
            out,
            "  resuming from the checkpoint in {} (--fresh starts over)",
            checkpoint.display()
        )?,
    }
    Ok(())
}

/// A progress bar over the training steps, and a line per epoch on `out`.
fn training_progress<'a>(out: &'a mut dyn Write, what: &'a str) -> impl FnMut(Progress) + 'a {
    let bar = ProgressBar::new(0).with_style(bar_style());
    move |p| match p {
        Progress::Start {
            epoch,
            epochs,
            steps,
        } => {
            bar.set_length(((epochs - epoch.min(epochs)) * steps) as u64);
            bar.set_message(format!("{what}: epoch {}/{epochs}", epoch + 1));
        }
        Progress::Step { epoch, loss, .. } => {
            bar.inc(1);
            bar.set_message(format!("{what}: epoch {} loss {loss:.4}", epoch + 1));
        }
        Progress::Epoch(e) => {
            let line = format!(
                "  epoch {:>3}: train loss {:.5}{}",
                e.epoch + 1,
                e.train,
                e.validation
                    .map(|v| format!(", validation loss {v:.5}"))
                    .unwrap_or_default()
            );
            bar.suspend(|| {
                let _ = writeln!(out, "{line}");
            });
        }
    }
}

fn report_training(
    dir: &Path,
    what: &str,
    report: &TrainingReport,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let plot = dir.join("loss.png");
    experiments::loss_plot::plot_losses(
        &report.history,
        &format!("{what}: loss per epoch"),
        &plot,
    )?;
    let last = report.history.last();
    writeln!(
        out,
        "{what}: {} epochs on {} training and {} validation examples in {:.0} s ({}); final train loss {}, validation loss {}; wrote {} and {}",
        report.history.len(),
        report.train_examples,
        report.validation_examples,
        report.seconds,
        report.backend,
        last.map_or("-".into(), |e| format!("{:.5}", e.train)),
        last.and_then(|e| e.validation)
            .map_or("-".into(), |v| format!("{v:.5}")),
        dir.display(),
        plot.display()
    )?;
    Ok(())
}

pub fn train_regressor(args: &TrainRegressorArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let options = RegressorOptions {
        episodes: args.episodes.clone(),
        train: train_options(&args.train),
        width: args.width,
        layers: args.layers,
        heads: args.heads,
    };
    let data = pipeline::regressor_data(&options)?;
    writeln!(
        out,
        "Ω on {} mocap demos ({} frames; R_IK by the Fingertip IK) into {}",
        data.episodes.len(),
        data.frames(),
        data.dir.display()
    )?;
    prepare(&data.dir, args.train.fresh, out)?;
    let report = pipeline::train_regressor(&options, &data, &mut training_progress(out, "Ω"))?;
    report_training(&data.dir, "Ω", &report, out)
}

fn manifold_options(args: &TrainManifoldArgs) -> ManifoldOptions {
    ManifoldOptions {
        task: args.task,
        episodes: args.episodes.clone(),
        train: train_options(&args.train),
        width: args.width,
        kernel: args.kernel,
        levels: args.levels,
        window: args.window,
        offset: args.offset,
    }
}

fn train_manifold(
    options: &ManifoldOptions,
    what: &str,
    data: &ManifoldData,
    out: &mut dyn Write,
) -> anyhow::Result<TrainingReport> {
    writeln!(
        out,
        "{what} over {} of the {} task on {} sequences ({} frames) into {}",
        data.layout.name(),
        data.task.name(),
        data.episodes.len(),
        data.frames(),
        data.dir.display()
    )?;
    prepare(&data.dir, options.train.fresh, out)?;
    let report = pipeline::train_manifold(options, data, &mut training_progress(out, what))?;
    report_training(&data.dir, what, &report, out)?;
    Ok(report)
}

pub fn train_manifold_oh(args: &TrainManifoldArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let options = manifold_options(args);
    let data = pipeline::manifold_oh_data(&options)?;
    train_manifold(&options, "ψ", &data, out).map(|_| ())
}

/// `rig train manifold-ohr`: Ψ of `--seed`, or with `--seeds K` one Ψ per training seed
/// 0 … K−1, each into its directory (`experiments::learned::manifold_ohr_seed_dir`), and a line
/// per seed at the end.
pub fn train_manifold_ohr(args: &TrainManifoldOhrArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let options = manifold_options(&args.manifold);
    let mut data = pipeline::manifold_ohr_data(&options)?;
    let Some(seeds) = args.seeds else {
        return train_manifold(&options, "Ψ", &data, out).map(|_| ());
    };
    let mut summary = Vec::new();
    for seed in 0..seeds {
        let options = ManifoldOptions {
            train: pipeline::TrainOptions {
                seed,
                ..options.train.clone()
            },
            ..options.clone()
        };
        // The same triplets each time; only where the model goes changes.
        data.dir =
            experiments::learned::manifold_ohr_seed_dir(&options.train.models, options.task, seed);
        let what = format!("Ψ seed {seed} ({} of {seeds})", seed + 1);
        let report = train_manifold(&options, &what, &data, out)?;
        summary.push((seed, data.dir.clone(), report));
    }
    writeln!(out, "{seeds} Ψs of the {} task:", options.task.name())?;
    for (seed, dir, report) in summary {
        let last = report.history.last();
        writeln!(
            out,
            "  seed {seed}: final train loss {}, validation loss {}, {:.0} s, in {}",
            last.map_or("-".into(), |e| format!("{:.5}", e.train)),
            last.and_then(|e| e.validation)
                .map_or("-".into(), |v| format!("{v:.5}")),
            report.seconds,
            dir.display()
        )?;
    }
    Ok(())
}

pub fn synthesize(args: &SynthesizeArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let task = args.task;
    let init = match args.init {
        HumanInitArg::Regressor => HumanInit::Regressor,
        HumanInitArg::ZeroPose => HumanInit::ZeroPose,
    };
    let synthesis = Synthesis::load(&SynthesisOptions {
        task,
        episodes: args.episodes.clone(),
        models: args.models.clone(),
        init,
        out: args.out.clone(),
        latent: args.latent.config(),
    })?;
    writeln!(
        out,
        "E on {} {} teleop demos ({} of them failed the task): H_init {}, {} latent iterations per window, into {}",
        synthesis.demos.len(),
        task.name(),
        synthesis.failed(),
        match init {
            HumanInit::Regressor => "= Ω(R)",
            HumanInit::ZeroPose => "= a flat hand on R's wrist",
        },
        synthesis.latent.iterations,
        synthesis.dir.display()
    )?;
    let bar = ProgressBar::new(synthesis.iterations() as u64).with_style(bar_style());
    let started = Instant::now();
    let triplets = synthesis.run(
        &mut |name, loss| {
            bar.inc(1);
            bar.set_message(format!("{name}: loss {loss:.4}"));
        },
        &mut |t, path, seconds| {
            let line = format!(
                "  {}: {} frames, {} windows ({} rejected), O loss {:.4} → {:.4}; tips {:.1} mm off / {:.1} mm in (H_init {:.1} / {:.1}); {seconds:.1} s → {}",
                t.name,
                t.object.frames(),
                t.report.windows,
                t.report.rejected,
                t.report.initial_loss,
                t.report.final_loss,
                t.contacts.tip_distance * 1e3,
                t.contacts.tip_penetration * 1e3,
                t.contacts_init.tip_distance * 1e3,
                t.contacts_init.tip_penetration * 1e3,
                path.display()
            );
            bar.suspend(|| writeln!(out, "{line}"))
        },
    )?;
    bar.finish_and_clear();
    let table = pipeline::contact_table(task, &triplets);
    writeln!(out, "\n{table}")?;
    let table_path = pipeline::write_contact_table(&synthesis.dir, &table)?;
    writeln!(
        out,
        "{} triplets in {:.0} s; the contact table is in {}",
        triplets.len(),
        started.elapsed().as_secs_f64(),
        table_path.display()
    )?;
    Ok(())
}

pub fn retarget(args: &RetargetArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let demo = Demo::load(&args.episode, dataset::export::damaged(args.accept_damaged))?;
    let method = crate::commands::eval::method(&args.method, args.models.as_deref(), &args.latent)?;
    let method = match method {
        Method::Retarget(config, _) => {
            let fit = match args.fit.hand_scale {
                None => HandFit::default(),
                Some(HandScaleArg::Scale(fit)) => fit,
                Some(HandScaleArg::Flat) => {
                    let fit = experiments::kinematic::flat_hand_fit(&demo.frames)?;
                    writeln!(
                        out,
                        "the demonstrator's hand: {:.3} × the nominal hand (from its first flat-hand frame)",
                        fit.hand_scale
                    )?;
                    fit
                }
            };
            Method::Retarget(config.with_strict(args.fit.strict), fit)
        }
        other => {
            anyhow::ensure!(
                args.fit.hand_scale.is_none() && !args.fit.strict,
                "--hand-scale and --strict are for the kinematic retargeters (fingertip, fingertip-midjoint, dexpilot, direct), not --method {}",
                other.name()
            );
            other
        }
    };
    let r = demo.retarget_to_file(&method, &args.out)?;
    writeln!(
        out,
        "{}: {} frames ({:.1} s of demo) retargeted with {} in {:.2} s; wrote {}",
        demo.frames.name,
        r.frames,
        r.duration_s,
        method.name(),
        r.seconds,
        args.out.display()
    )?;
    Ok(())
}
