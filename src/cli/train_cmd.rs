//! `facereel train blink|special`: read the labelled crops (catalog or
//! export), train with a progress bar, export to ONNX, report.

use anyhow::Result;
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// blink (16x40 eye crops -> blink_left, blink_right), special (128x128
    /// face crops -> puff, sneer) or l2w (aligned landmarks of a `facereel
    /// synth` set -> the character's weights; needs --data).
    pub kind: String,
    /// l2w: the synthetic data set (`facereel synth --out DIR`).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// l2w: full (per-region convolutions, group MLPs, per-target heads),
    /// conv (per-region convolutions, one MLP) or none (one MLP).
    #[arg(long, default_value = "full", value_parser = ["full", "conv", "none"])]
    pub variant: String,
    /// l2w: the grouping table (default: the built-in models/l2w-grouping.json).
    #[arg(long)]
    pub grouping: Option<PathBuf>,
    /// The ONNX model to write (default models/<kind>.onnx).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Train from an exported data set (`facereel export`) instead of the catalog.
    #[arg(long)]
    pub from_export: Option<PathBuf>,
    /// Checkpoint folder (default: the model path with .ckpt appended).
    #[arg(long)]
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue the checkpoint of a run that was stopped.
    #[arg(long)]
    pub resume: bool,
    /// Start over: remove an existing checkpoint folder first.
    #[arg(long, conflicts_with = "resume")]
    pub restart: bool,
    /// Channels of the first ResNet stage (64 = ResNet-18; smaller trains faster).
    #[arg(long, default_value_t = 64)]
    pub width: usize,
    #[arg(long, default_value_t = 30)]
    pub epochs: usize,
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Learning rate (default 5e-5 as §4.2 for the classifiers, 1e-3 for l2w).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Halve the learning rate every N epochs (0: never; default 3 as §4.2
    /// for the classifiers, 6 for l2w).
    #[arg(long)]
    pub lr_halve_every: Option<usize>,
    #[arg(long, default_value_t = 0.5)]
    pub beta1: f32,
    #[arg(long, default_value_t = 0.999)]
    pub beta2: f32,
    #[arg(long, default_value_t = 1e-10)]
    pub eps: f32,
    #[arg(long, default_value_t = 1e-7)]
    pub weight_decay: f32,
    /// Seed of the initial weights, the order and the augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Stop after N epochs without a better validation loss (0: never).
    #[arg(long, default_value_t = 5)]
    pub patience: usize,
    /// Train without brightness, contrast and shift augmentation.
    #[arg(long)]
    pub no_augment: bool,
    /// Split as `facereel export` does (catalog only): by actor or session.
    #[arg(long, default_value = "actor")]
    pub split_by: String,
    /// Train, validation and test shares (for l2w: of the synthetic samples, by index).
    #[arg(long, default_value = "0.7,0.15,0.15")]
    pub ratios: String,
    /// Seed of the split assignment (export's --seed).
    #[arg(long, default_value_t = 0)]
    pub split_seed: u64,
    #[arg(long)]
    pub json: bool,
}

impl TrainArgs {
    pub fn out_path(&self) -> PathBuf {
        self.out
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("models/{}.onnx", self.kind)))
    }
}

#[cfg(not(feature = "train"))]
pub fn run(_db: &Path, _a: TrainArgs) -> Result<i32> {
    anyhow::bail!(
        "this facereel was built without training (cargo feature `train`): build it with `cargo build --release` (the feature is on by default)"
    )
}

#[cfg(feature = "train")]
pub fn run(db: &Path, a: TrainArgs) -> Result<i32> {
    use super::progress::epoch_events;
    use super::progress::Progress;
    use super::table::Table;
    use crate::catalog::Catalog;
    use crate::dataset::kind::ModelKind;
    use crate::dataset::memory::{self, Selection};
    use crate::dataset::{self, Options, SplitBy};
    use crate::train::fit::{default_checkpoint_dir, TrainConfig};
    use crate::train::run::train_model;
    use anyhow::Context;

    let kind = ModelKind::parse(&a.kind)?;
    let out = a.out_path();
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
        width: a.width,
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
        augment: !a.no_augment,
    };
    let sel = Selection {
        splits: vec![0, 1],
        clip: None,
    };
    // The test split's size only picks which split the closing hint suggests.
    let (set, test_frames) = match &a.from_export {
        Some(dir) => (
            memory::from_export(dir, kind, &sel)?,
            memory::export_frames_per_split(dir, kind)?[2],
        ),
        None => {
            let cat = Catalog::open_read(db)?;
            let options = Options {
                kind: kind.export_kind(),
                split_by: SplitBy::parse(&a.split_by)?,
                ratios: dataset::parse_ratios(&a.ratios)?,
                seed: a.split_seed,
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
    println!(
        "{}",
        eval_hint(&summary.model, a.from_export.as_deref(), test_frames, val_n)
    );
    Ok(0)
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
