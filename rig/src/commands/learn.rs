//! `rig train`, `rig synthesize` and `rig retarget`: the learned retargeter's commands.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use plotters::prelude::*;
use retarget::learned::{
    EpochLoss, Layout, ManifoldConfig, ManifoldModel, Progress, RegressorConfig, RegressorModel,
    TrainConfig,
};
use retarget::robots::{AllegroHand, HandSide};
use sim::objects::ObjectKind;

use crate::cli::{
    HumanInitArg, RetargetArgs, SynthesizeArgs, TrainManifoldArgs, TrainOptions, TrainRegressorArgs,
};
use dataset::export::EpisodeFrames;
use episode::{Episode, EpisodeKind};
use experiments::eval;
use experiments::learned::{self as rl, HumanInit, Triplet};
use teleop::replay::TrajectoryFile;

fn bar_style() -> ProgressStyle {
    ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} steps, {elapsed} elapsed, ETA {eta}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
}

/// The training configuration from the options and a model's defaults.
fn train_config(options: &TrainOptions, defaults: TrainConfig) -> TrainConfig {
    TrainConfig {
        epochs: options.epochs.unwrap_or(defaults.epochs),
        batch: options.batch.unwrap_or(defaults.batch),
        learning_rate: options.learning_rate.unwrap_or(defaults.learning_rate),
        seed: options.seed,
        ..defaults
    }
}

/// Deletes a model directory's checkpoint for `--fresh`; says whether a run resumes.
fn prepare(dir: &Path, fresh: bool, out: &mut dyn Write) -> anyhow::Result<()> {
    let checkpoint = retarget::learned::model::checkpoint_dir(dir);
    if checkpoint.exists() {
        if fresh {
            std::fs::remove_dir_all(&checkpoint)
                .with_context(|| format!("cannot delete {}", checkpoint.display()))?;
            writeln!(
                out,
                "  --fresh: deleted the checkpoint in {}",
                checkpoint.display()
            )?;
        } else {
            writeln!(
                out,
                "  resuming from the checkpoint in {} (--fresh starts over)",
                checkpoint.display()
            )?;
        }
    }
    Ok(())
}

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

/// The loss curves of a training run.
pub fn plot_losses(history: &[EpochLoss], title: &str, path: &Path) -> anyhow::Result<()> {
    let fail = |e: String| anyhow::anyhow!("cannot draw {}: {e}", path.display());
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

fn report_training(
    dir: &Path,
    what: &str,
    history: &[EpochLoss],
    seconds: f64,
    examples: (usize, usize),
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let plot = dir.join("loss.png");
    plot_losses(history, &format!("{what}: loss per epoch"), &plot)?;
    let last = history.last();
    writeln!(
        out,
        "{what}: {} epochs on {} training and {} validation examples in {seconds:.0} s ({}); final train loss {}, validation loss {}; wrote {} and {}",
        history.len(),
        examples.0,
        examples.1,
        retarget::learned::backend_name(),
        last.map_or("-".into(), |e| format!("{:.5}", e.train)),
        last.and_then(|e| e.validation)
            .map_or("-".into(), |v| format!("{v:.5}")),
        dir.display(),
        plot.display()
    )?;
    Ok(())
}

pub fn train_regressor(args: &TrainRegressorArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let hand = AllegroHand::builtin(HandSide::Right)?;
    let mut episodes = Vec::new();
    for task in ObjectKind::ALL {
        for frames in eval::demos(&args.episodes, task)? {
            episodes.push(rl::regressor_pairs(&frames, task, &hand)?);
        }
    }
    anyhow::ensure!(
        episodes.len() >= 2,
        "Ω needs at least 2 mocap episodes (one to validate on), found {} in {}",
        episodes.len(),
        display_paths(&args.episodes)
    );
    let dir = rl::regressor_dir(&args.train.models);
    writeln!(
        out,
        "Ω on {} mocap demos ({} frames; R_IK by the Fingertip IK) into {}",
        episodes.len(),
        episodes.iter().map(|e| e.robot.len()).sum::<usize>(),
        dir.display()
    )?;
    prepare(&dir, args.train.fresh, out)?;
    let config = RegressorConfig {
        width: args.width,
        layers: args.layers,
        heads: args.heads,
        feed_forward: 4 * args.width,
        ..RegressorConfig::default()
    };
    let train = train_config(
        &args.train,
        TrainConfig {
            epochs: 30,
            batch: 256,
            learning_rate: 3e-4,
            weight_decay: 0.0,
            input_noise: 0.0,
            seed: 0,
        },
    );
    let model = RegressorModel::fit(
        &episodes,
        &config,
        &train,
        &dir,
        &mut training_progress(out, "Ω"),
    )?;
    report_training(
        &dir,
        "Ω",
        &model.history,
        model.info.seconds,
        (model.info.train_examples, model.info.validation_examples),
        out,
    )
}

fn display_paths(paths: &[std::path::PathBuf]) -> String {
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

fn manifold_config(args: &TrainManifoldArgs, layout: Layout) -> ManifoldConfig {
    ManifoldConfig {
        width: args.width,
        kernel: args.kernel,
        levels: args.levels,
        window: args.window,
        ..ManifoldConfig::new(layout)
    }
}

/// The manifolds' training defaults: LAMA's weight decay and input noise; a higher learning
/// rate and fewer epochs than its 1e-4 × 250, for a CPU.
fn manifold_training(options: &TrainOptions) -> TrainConfig {
    train_config(
        options,
        TrainConfig {
            epochs: 40,
            batch: 32,
            learning_rate: 5e-4,
            weight_decay: 1e-5,
            input_noise: 0.01,
            seed: 0,
        },
    )
}

fn train_manifold(
    args: &TrainManifoldArgs,
    task: ObjectKind,
    what: &str,
    dir: &Path,
    layout: Layout,
    episodes: Vec<(String, retarget::repr::ChannelMatrix)>,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    writeln!(
        out,
        "{what} over {} of the {} task on {} sequences ({} frames) into {}",
        layout.name(),
        task.name(),
        episodes.len(),
        episodes.iter().map(|(_, m)| m.frames()).sum::<usize>(),
        dir.display()
    )?;
    prepare(dir, args.train.fresh, out)?;
    let model = ManifoldModel::fit(
        Some(task.name()),
        &episodes,
        &manifold_config(args, layout),
        &manifold_training(&args.train),
        args.offset,
        dir,
        &mut training_progress(out, what),
    )?;
    report_training(
        dir,
        what,
        &model.history,
        model.info.seconds,
        (model.info.train_examples, model.info.validation_examples),
        out,
    )
}

pub fn train_manifold_oh(args: &TrainManifoldArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let task = crate::commands::capture::task_kind(&args.task)?;
    anyhow::ensure!(
        !args.episodes.is_empty(),
        "ψ trains on the task's mocap demos: --episodes DIR"
    );
    let episodes = eval::demos(&args.episodes, task)?
        .iter()
        .map(|f| Ok((f.name.clone(), rl::object_human(f)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    anyhow::ensure!(
        episodes.len() >= 2,
        "ψ needs at least 2 {} mocap demos (one to validate on), found {} in {}",
        task.name(),
        episodes.len(),
        display_paths(&args.episodes)
    );
    let dir = rl::manifold_oh_dir(&args.train.models, task);
    train_manifold(args, task, "ψ", &dir, Layout::object_human(), episodes, out)
}

pub fn train_manifold_ohr(args: &TrainManifoldArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let task = crate::commands::capture::task_kind(&args.task)?;
    let triplets_dir = rl::triplets_dir(&args.train.models, task);
    let triplets = Triplet::read_all(&triplets_dir).with_context(|| {
        format!(
            "Ψ trains on E's triplets: `rig synthesize --task {} --models {}` writes them",
            task.name(),
            args.train.models.display()
        )
    })?;
    let episodes = triplets
        .iter()
        .map(|t| Ok((t.name.clone(), t.object_human_robot()?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    anyhow::ensure!(
        episodes.len() >= 2,
        "Ψ needs at least 2 triplets (one to validate on), found {} in {}",
        episodes.len(),
        triplets_dir.display()
    );
    let dir = rl::manifold_ohr_dir(&args.train.models, task);
    train_manifold(
        args,
        task,
        "Ψ",
        &dir,
        Layout::object_human_robot(),
        episodes,
        out,
    )
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    sum / n.max(1) as f64
}

pub fn synthesize(args: &SynthesizeArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let task = crate::commands::capture::task_kind(&args.task)?;
    // Failed teleop demos too: their O is still what the robot's R made of the object, which is
    // what a triplet pairs.
    let demos = eval::demos_of_kind(&args.episodes, task, EpisodeKind::Teleop, true)?;
    anyhow::ensure!(
        !demos.is_empty(),
        "no {} teleop episode in {} (record some with `rig simulate demos --kind teleop --task {}`)",
        task.name(),
        display_paths(&args.episodes),
        task.name()
    );
    let init = match args.init {
        HumanInitArg::Regressor => HumanInit::Regressor,
        HumanInitArg::ZeroPose => HumanInit::ZeroPose,
    };
    let omega = match init {
        HumanInit::Regressor => Some(
            RegressorModel::load(&rl::regressor_dir(&args.models))
                .context("Ω (train it with `rig train regressor`)")?,
        ),
        HumanInit::ZeroPose => None,
    };
    let psi = ManifoldModel::load(&rl::manifold_oh_dir(&args.models, task)).with_context(|| {
        format!(
            "the {} task's ψ (train it with `rig train manifold-oh --task {}`)",
            task.name(),
            task.name()
        )
    })?;
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| rl::triplets_dir(&args.models, task));
    let latent = args.latent.config();
    let failed = demos
        .iter()
        .filter(|d| d.outcome == Some(episode::Outcome::Failure))
        .count();
    writeln!(
        out,
        "E on {} {} teleop demos ({failed} of them failed the task): H_init {}, {} latent iterations per window, into {}",
        demos.len(),
        task.name(),
        match init {
            HumanInit::Regressor => "= Ω(R)",
            HumanInit::ZeroPose => "= a flat hand on R's wrist",
        },
        latent.iterations,
        dir.display()
    )?;
    let bar = ProgressBar::new((demos.len() * latent.iterations) as u64).with_style(bar_style());
    let started = Instant::now();
    let mut triplets = Vec::new();
    for frames in &demos {
        let one = Instant::now();
        let t = rl::synthesize(
            frames,
            task,
            init,
            omega.as_ref(),
            &psi,
            &latent,
            &mut |_, loss| {
                bar.inc(1);
                bar.set_message(format!("{}: loss {loss:.4}", frames.name));
            },
        )?;
        let path = t.write(&dir)?;
        let line = format!(
            "  {}: {} frames, {} windows ({} rejected), O loss {:.4} → {:.4}; tips {:.1} mm off / {:.1} mm in (H_init {:.1} / {:.1}); {:.1} s → {}",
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
            one.elapsed().as_secs_f64(),
            path.display()
        );
        bar.suspend(|| writeln!(out, "{line}"))?;
        triplets.push(t);
    }
    bar.finish_and_clear();
    let table = contact_table(task, &triplets);
    writeln!(out, "\n{table}")?;
    std::fs::write(dir.join("contacts.md"), &table)
        .with_context(|| format!("cannot write {}", dir.join("contacts.md").display()))?;
    writeln!(
        out,
        "{} triplets in {:.0} s; the contact table is in {}",
        triplets.len(),
        started.elapsed().as_secs_f64(),
        dir.join("contacts.md").display()
    )?;
    Ok(())
}

/// The paper's Table 1 for one task: contact distance and penetration of the fingertips and
/// mid-joints, H_init against the refined H, mean over the triplets (mm).
pub fn contact_table(task: ObjectKind, triplets: &[Triplet]) -> String {
    let row = |name: &str, pick: &dyn Fn(&Triplet) -> rl::Contacts| {
        let m = |f: fn(&rl::Contacts) -> f64| mean(triplets.iter().map(|t| f(&pick(t)) * 1e3));
        format!(
            "| {} | {name} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
            task.name(),
            m(|c| c.tip_distance),
            m(|c| c.tip_penetration),
            m(|c| c.midjoint_distance),
            m(|c| c.midjoint_penetration)
        )
    };
    let mut s = String::from(
        "| task | hand | tip contact distance (mm) | tip penetration (mm) | mid-joint contact distance (mm) | mid-joint penetration (mm) |\n|---|---|---|---|---|---|\n",
    );
    s += &row("H_init", &|t| t.contacts_init);
    s += &row("refined H", &|t| t.contacts);
    if triplets.iter().all(|t| t.contacts_glove.is_some()) {
        s += &row("the operator's glove H", &|t| {
            t.contacts_glove.unwrap_or_default()
        });
    }
    s
}

pub fn retarget(args: &RetargetArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let episode = Episode::load_with(&args.episode, dataset::export::damaged(args.accept_damaged))
        .with_context(|| format!("cannot load the episode {}", args.episode.display()))?;
    let frames = EpisodeFrames::from_episode(&episode)?;
    let task = episode
        .meta
        .objects
        .first()
        .and_then(|o| ObjectKind::from_name(o))
        .with_context(|| {
            format!(
                "episode {} tracks no task object (bottle, bowl, book)",
                args.episode.display()
            )
        })?;
    let method = crate::commands::eval::method(&args.method, args.models.as_deref(), &args.latent)?;
    let started = Instant::now();
    let r = eval::retarget_demo(&frames, task, &method, 0.0, 0)?;
    let seconds = started.elapsed().as_secs_f64();
    TrajectoryFile::from_trajectory(&r)?.save(&args.out)?;
    writeln!(
        out,
        "{}: {} frames ({:.1} s of demo) retargeted with {} in {seconds:.2} s; wrote {}",
        frames.name,
        r.len(),
        r.duration(),
        method.name(),
        args.out.display()
    )?;
    Ok(())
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
