//! `facereel train blink|special|l2w`: read the labelled crops (catalog or
//! export) or a synthetic set, train with a progress bar, export to ONNX,
//! report.

use anyhow::Result;
use clap::{Args, Subcommand};

use crate::dataset::SplitBy;
use crate::l2w::Variant;
use std::path::{Path, PathBuf};

/// `facereel train`.
#[derive(Subcommand, Debug)]
pub enum TrainCmd {
    /// The blink classifier: 16x40 eye crops -> blink_left, blink_right.
    Blink(ClassifierArgs),
    /// The puff/sneer classifier: 128x128 face crops -> puff, sneer.
    Special(ClassifierArgs),
    /// The landmarks-to-weights network: aligned landmarks of a `facereel
    /// synth` set -> the character's weights.
    L2w(L2wArgs),
}

/// What every training run takes: the files, the optimiser, the stopping rule.
#[derive(Args, Debug)]
pub struct FitArgs {
    /// The ONNX model to write (default: models/blink.onnx, models/special.onnx,
    /// models/l2w-default.onnx for the full l2w network, models/l2w-VARIANT.onnx
    /// for the others).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Checkpoint folder (default: the model path with .ckpt appended).
    #[arg(long)]
    checkpoint_dir: Option<PathBuf>,
    /// Continue the checkpoint of a run that was stopped.
    #[arg(long)]
    resume: bool,
    /// Start over: remove an existing checkpoint folder first.
    #[arg(long, conflicts_with = "resume")]
    restart: bool,
    #[arg(long, default_value_t = 30)]
    epochs: usize,
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Learning rate (default 5e-5 as §4.2 for the classifiers, 1e-3 for l2w).
    #[arg(long)]
    lr: Option<f64>,
    /// Halve the learning rate every N epochs (0: never; default 3 as §4.2
    /// for the classifiers, 6 for l2w).
    #[arg(long)]
    lr_halve_every: Option<usize>,
    #[arg(long, default_value_t = 0.5)]
    beta1: f32,
    #[arg(long, default_value_t = 0.999)]
    beta2: f32,
    #[arg(long, default_value_t = 1e-10)]
    eps: f32,
    #[arg(long, default_value_t = 1e-7)]
    weight_decay: f32,
    /// Seed of the initial weights, the order and the augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop after N epochs without a better validation loss (0: never).
    #[arg(long, default_value_t = 5)]
    patience: usize,
    /// Train, validation and test shares (for l2w: of the synthetic samples, by index).
    #[arg(long, default_value = "0.7,0.15,0.15")]
    ratios: String,
    #[arg(long)]
    json: bool,
}

/// `facereel train blink|special`.
#[derive(Args, Debug)]
pub struct ClassifierArgs {
    #[command(flatten)]
    fit: FitArgs,
    /// Train from an exported data set (`facereel export`) instead of the catalog.
    #[arg(long)]
    from_export: Option<PathBuf>,
    /// Channels of the first ResNet stage (64 = ResNet-18; smaller trains faster).
    #[arg(long, default_value_t = 64)]
    width: usize,
    /// Train without brightness, contrast and shift augmentation.
    #[arg(long)]
    no_augment: bool,
    /// Split as `facereel export` does (catalog only): by actor or session.
    #[arg(long, value_enum, default_value_t = SplitBy::Actor)]
    split_by: SplitBy,
    /// Seed of the split assignment (export's --seed).
    #[arg(long, default_value_t = 0)]
    split_seed: u64,
    /// Do not make the int8 copy (MODEL.int8.onnx, kept when it agrees with
    /// the float model on the validation frames; docs/training.md).
    #[arg(long)]
    no_int8: bool,
}

/// `facereel train l2w`.
#[derive(Args, Debug)]
pub struct L2wArgs {
    #[command(flatten)]
    fit: FitArgs,
    /// The synthetic data set (`facereel synth --out DIR`).
    #[arg(long)]
    data: PathBuf,
    /// full (per-region convolutions, group MLPs, per-target heads),
    /// conv (per-region convolutions, one MLP) or none (one MLP).
    #[arg(long, value_enum, default_value_t = Variant::Full)]
    variant: Variant,
    /// The grouping table (default: the built-in models/l2w-grouping.json).
    #[arg(long)]
    grouping: Option<PathBuf>,
}

#[cfg(not(feature = "train"))]
pub fn run(_db: &Path, _cmd: TrainCmd) -> Result<i32> {
    anyhow::bail!(
        "this facereel was built without training (cargo feature `train`): build it with `cargo build --release` (the feature is on by default)"
    )
}

/// Train the model the subcommand names.
#[cfg(feature = "train")]
pub fn run(db: &Path, cmd: TrainCmd) -> Result<i32> {
    use crate::dataset::kind::ModelKind;
    match cmd {
        TrainCmd::Blink(a) => classifier(db, ModelKind::Blink, a),
        TrainCmd::Special(a) => classifier(db, ModelKind::Special, a),
        TrainCmd::L2w(a) => l2w(a),
    }
}

#[cfg(feature = "train")]
fn classifier(db: &Path, kind: crate::dataset::kind::ModelKind, c: ClassifierArgs) -> Result<i32> {
    use super::progress::epoch_events;
    use super::progress::Progress;
    use super::table::Table;
    use crate::catalog::Catalog;
    use crate::dataset::memory::{self, Selection};
    use crate::dataset::{self, Options};
    use crate::train::fit::{default_checkpoint_dir, TrainConfig};
    use crate::train::run::train_model;
    use anyhow::Context;

    let a = &c.fit;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("models/{kind}.onnx")));
    let ckpt = a
        .checkpoint_dir
        .clone()
        .unwrap_or_else(|| default_checkpoint_dir(&out));
    if a.restart && ckpt.exists() {
        std::fs::remove_dir_all(&ckpt)
            .with_context(|| format!("cannot remove {}", ckpt.display()))?;
    }
    let config = TrainConfig {
        kind,
        width: c.width,
        epochs: a.epochs,
        batch: a.batch,
        lr: a.lr.unwrap_or(5e-5),
        lr_halve_every: a.lr_halve_every.unwrap_or(3),
        beta1: a.beta1,
        beta2: a.beta2,
        eps: a.eps,
        weight_decay: a.weight_decay,
        seed: a.seed,
        patience: a.patience,
        augment: !c.no_augment,
    };
    let sel = Selection {
        splits: vec![0, 1],
        clip: None,
    };
    // The test split's size only picks which split the closing hint suggests.
    let (set, test_frames) = match &c.from_export {
        Some(dir) => (
            memory::from_export(dir, kind, &sel)?,
            memory::export_frames_per_split(dir, kind)?[2],
        ),
        None => {
            let cat = Catalog::open_read(db)?;
            let options = Options {
                kind: kind.export_kind(),
                split_by: c.split_by,
                ratios: dataset::parse_ratios(&a.ratios)?,
                seed: c.split_seed,
                include_excluded: false,
            };
            let plan = dataset::plan(&cat, &options)?;
            for w in &plan.warnings {
                eprintln!("warning: {w}");
            }
            let frames: u64 = plan.clips.iter().map(|c| c.frames.len() as u64).sum();
            let bar = Progress::new(frames, "frames");
            bar.set_message("crops".to_string());
            let mut last = 0;
            let set = memory::from_catalog(&cat, kind, &options, &sel, &mut |done, _| {
                bar.inc(done - last);
                last = done;
            });
            bar.finish();
            let test_frames = plan
                .clips
                .iter()
                .filter(|c| c.split == 2)
                .flat_map(|c| &c.frames)
                .filter(|f| !f.samples.is_empty())
                .count();
            (set?, test_frames)
        }
    };
    let (train_n, val_n) = (set.count(0), set.count(1));
    eprintln!(
        "training a {kind} model (width {}) on {train_n} train and {val_n} validation frames from {} {}; checkpoints in {}",
        config.width,
        set.provenance.source,
        set.provenance.path,
        ckpt.display()
    );
    if val_n == 0 {
        eprintln!("warning: the validation split is empty: the training loss picks the best epoch and early stopping watches it (add actors, or change --ratios)");
    }
    let line = |r: &crate::train::fit::EpochReport| {
        format!(
            "train loss {:.4}, validation loss {}, accuracy {}, {:.1} crops/s, {:.1} s",
            r.train_loss,
            r.val_loss.map_or("-".into(), |v| format!("{v:.4}")),
            r.val_accuracy.map_or("-".into(), |v| format!("{v:.3}")),
            r.samples_per_s,
            r.seconds
        )
    };
    let summary = train_model(
        &set,
        &config,
        &out,
        &ckpt,
        a.resume,
        !c.no_int8,
        &mut epoch_events("crops", config.epochs, line),
    )?;
    if a.json {
        super::table::print_json(&summary)?;
        return Ok(0);
    }
    let mut t = Table::new(&[
        "epoch",
        "lr",
        "train loss",
        "val loss",
        "val MAE",
        "val acc",
        "crops/s",
    ]);
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    for r in &summary.history {
        t.row(vec![
            format!(
                "{}{}",
                r.epoch,
                if r.epoch == summary.best_epoch {
                    " *"
                } else {
                    ""
                }
            ),
            format!("{:.2e}", r.lr),
            format!("{:.4}", r.train_loss),
            f(r.val_loss),
            f(r.val_mae),
            f(r.val_accuracy),
            format!("{:.1}", r.samples_per_s),
        ]);
    }
    print!("{}", t.render());
    println!(
        "wrote {} ({} model, best epoch {} of {}{}; sha256 {}); burn and ONNX Runtime agree within {:.1e} on {} real crops",
        summary.model.display(),
        summary.kind,
        summary.best_epoch,
        summary.epochs_run,
        if summary.stopped_early { ", stopped early" } else { "" },
        &summary.sha256[..12],
        summary.parity_max_abs_diff,
        summary.parity_frames
    );
    if let Some(q) = &summary.int8 {
        println!("{}", int8_line(q));
    }
    if let Some(p) = &summary.stale_int8_removed {
        println!(
            "removed {}: an int8 copy of the model this run replaced (--no-int8 made no new one)",
            p.display()
        );
    }
    println!(
        "{}",
        eval_hint(&summary.model, c.from_export.as_deref(), test_frames, val_n)
    );
    Ok(0)
}

/// The quantisation study in one line: where the int8 copy went, or why not.
#[cfg(feature = "train")]
fn int8_line(q: &crate::train::run::Int8Summary) -> String {
    let figures = if q.agreement.is_finite() {
        format!(
            "against the float model on {} {} frames: {:.1}% of decisions the same, |difference| {:.4} on average and {:.4} at most; {:.2} ms a frame on one thread against {:.2} ({:.2}x)",
            q.parity_frames,
            q.parity_split,
            100.0 * q.agreement,
            q.mean_abs_diff,
            q.max_abs_diff,
            q.int8_ms_per_frame,
            q.float_ms_per_frame,
            q.int8_ms_per_frame / q.float_ms_per_frame
        )
    } else {
        String::new()
    };
    match (&q.model, &q.refused) {
        (Some(m), _) => format!(
            "wrote {} (int8, calibrated on {} training frames), {figures}",
            m.display(),
            q.calibration_frames
        ),
        (None, why) => {
            let why = why.as_deref().unwrap_or("refused");
            if figures.is_empty() {
                format!("no int8 copy: {why}")
            } else {
                format!("no int8 copy: {why}; {figures}")
            }
        }
    }
}

#[cfg(feature = "train")]
fn l2w(a: L2wArgs) -> Result<i32> {
    use super::progress::epoch_events;
    use crate::l2w::data::SynthSet;
    use crate::l2w::grouping::Grouping;
    use crate::train::fit::default_checkpoint_dir;
    use crate::train::l2w::{train_l2w, L2wConfig, Prepared, DEFAULT_LR, DEFAULT_LR_HALVE_EVERY};
    use anyhow::Context;

    let (data, variant, grouping, a) = (&a.data, a.variant, a.grouping, a.fit);
    let out = a.out.clone().unwrap_or_else(|| match variant {
        Variant::Full => PathBuf::from("models/l2w-default.onnx"),
        v => PathBuf::from(format!("models/l2w-{v}.onnx")),
    });
    let ckpt = a
        .checkpoint_dir
        .clone()
        .unwrap_or_else(|| default_checkpoint_dir(&out));
    if a.restart && ckpt.exists() {
        std::fs::remove_dir_all(&ckpt)
            .with_context(|| format!("cannot remove {}", ckpt.display()))?;
    }
    let set = SynthSet::load(data)?;
    let grouping = match &grouping {
        Some(p) => Grouping::load(p)?,
        None => Grouping::default_grouping()?,
    };
    let config = L2wConfig {
        variant,
        epochs: a.epochs,
        batch: a.batch,
        lr: a.lr.unwrap_or(DEFAULT_LR),
        lr_halve_every: a.lr_halve_every.unwrap_or(DEFAULT_LR_HALVE_EVERY),
        beta1: a.beta1,
        beta2: a.beta2,
        eps: a.eps,
        weight_decay: a.weight_decay,
        seed: a.seed,
        patience: a.patience,
        ratios: crate::dataset::parse_ratios(&a.ratios)?,
        ..L2wConfig::new(variant)
    };
    let p = Prepared::new(&set, &grouping, config.ratios)?;
    eprintln!(
        "training a {} l2w network on {} train and {} validation samples of {} ({} targets); checkpoints in {}",
        variant.title(),
        p.splits[0].len(),
        p.splits[1].len(),
        data.display(),
        set.targets.len(),
        ckpt.display()
    );
    let s = train_l2w(
        &p,
        &config,
        &out,
        &ckpt,
        a.resume,
        &mut epoch_events("samples", config.epochs, l2w_epoch_line),
    )?;
    if a.json {
        super::table::print_json(&s)?;
        return Ok(0);
    }
    println!(
        "wrote {} ({} l2w model, {} parameters, {} KB; best epoch {} of {}{}; sha256 {}); burn and ONNX Runtime agree within {:.1e} on {} held-out samples",
        s.model.display(),
        variant.title(),
        s.parameters,
        s.bytes / 1024,
        s.best_epoch,
        s.epochs_run,
        if s.stopped_early { ", stopped early" } else { "" },
        &s.sha256[..12],
        s.parity_max_abs_diff,
        s.parity_samples
    );
    if let Some(t) = &s.test {
        println!(
            "held-out test split ({} samples): weight MSE {:.5}, MAE {:.4}",
            t.samples, t.mse, t.mae
        );
    }
    println!(
        "score it on real footage: facereel eval-retarget --all --l2w-model {}",
        s.model.display()
    );
    Ok(0)
}

/// One line per finished epoch of an l2w run.
#[cfg(feature = "train")]
pub(super) fn l2w_epoch_line(r: &crate::train::fit::EpochReport) -> String {
    format!(
        "lr {:.2e}, train loss {:.5}, validation loss {}, weight MAE {}, {:.0} samples/s, {:.1} s",
        r.lr,
        r.train_loss,
        r.val_loss.map_or("-".into(), |v| format!("{v:.5}")),
        r.val_mae.map_or("-".into(), |v| format!("{v:.4}")),
        r.samples_per_s,
        r.seconds
    )
}

#[cfg(feature = "train")]
/// The closing line of `facereel train`: an eval command that reads frames, so a catalog
/// whose test split is empty (too few actors) is not sent to an evaluation that fails.
fn eval_hint(model: &Path, from_export: Option<&Path>, test_frames: usize, val_n: usize) -> String {
    let source = from_export.map_or(String::new(), |d| format!(" --from-export {}", d.display()));
    let cmd = format!("facereel eval --model {}{source}", model.display());
    if test_frames > 0 {
        format!("evaluate it: {cmd} --split test")
    } else if val_n > 0 {
        format!(
            "evaluate it: {cmd} --split validation (the test split is empty: add actors for one)"
        )
    } else {
        format!("evaluate it on one clip: {cmd} --clip N (the validation and test splits are empty: add actors for them)")
    }
}

#[cfg(all(test, feature = "train"))]
mod tests {
    use super::eval_hint;
    use std::path::Path;

    #[test]
    fn the_eval_hint_names_a_split_that_holds_frames() {
        let m = Path::new("m.onnx");
        let test = eval_hint(m, None, 40, 10);
        assert!(test.ends_with("--model m.onnx --split test"), "{test}");
        let val = eval_hint(m, None, 0, 10);
        assert!(val.contains("--split validation"), "{val}");
        assert!(!val.contains("--split test"), "{val}");
        let clip = eval_hint(m, None, 0, 0);
        assert!(
            clip.contains("--clip N") && !clip.contains("--split"),
            "{clip}"
        );
        let export = eval_hint(m, Some(Path::new("out/ds")), 5, 0);
        assert!(
            export.contains("--model m.onnx --from-export out/ds --split test"),
            "{export}"
        );
    }
}
