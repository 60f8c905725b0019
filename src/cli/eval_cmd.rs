//! `facereel eval --model M`: a classifier through ONNX Runtime on a split
//! (or one clip) of the labelled crops; metrics printed and stored.

use anyhow::{bail, Context, Result};
use clap::Args;
use serde::Serialize;
use std::path::{Path, PathBuf};

use super::progress::Progress;
use super::table::Table;
use crate::catalog::Catalog;
use crate::dataset::kind::ModelKind;
use crate::dataset::memory::{self, Provenance, Selection};
use crate::dataset::split::Split;
use crate::dataset::{self, SplitBy};
use crate::eval::split::{trained_split, SplitOverrides};
use crate::eval::{self, metrics::Metrics};
use crate::models::infer::{self, Classifier};

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// The ONNX model (written by `facereel train`).
    #[arg(long)]
    pub model: PathBuf,
    /// blink or special, for a model whose metadata does not say.
    #[arg(long, value_enum)]
    pub kind: Option<ModelKind>,
    /// train, validation or test.
    #[arg(long, value_enum, default_value_t = Split::Test, conflicts_with = "clip")]
    pub split: Split,
    /// Evaluate on every frame of this clip instead of a split.
    #[arg(long)]
    pub clip: Option<i64>,
    /// Read crops from an exported data set instead of the catalog.
    #[arg(long)]
    pub from_export: Option<PathBuf>,
    /// An output counts as on at or above this value.
    #[arg(long, default_value_t = 0.5)]
    pub threshold: f64,
    /// Split rules (catalog only); default: those the model was trained with.
    #[arg(long, value_enum)]
    pub split_by: Option<SplitBy>,
    #[arg(long)]
    pub ratios: Option<String>,
    #[arg(long)]
    pub split_seed: Option<u64>,
    /// Frames per inference batch.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// ONNX Runtime threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Do not store the run in the catalog.
    #[arg(long)]
    pub no_store: bool,
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Report<'a> {
    run_id: Option<i64>,
    model: String,
    sha256: String,
    kind: ModelKind,
    split: String,
    dataset: &'a Provenance,
    metrics: &'a Metrics,
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.3}"))
}

pub fn run(db: &Path, a: EvalArgs) -> Result<i32> {
    if !(0.0..=1.0).contains(&a.threshold) {
        bail!("--threshold must be in [0, 1], got {}", a.threshold);
    }
    let threads = a.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let mut model = Classifier::load(&a.model, a.kind, threads)?;
    let kind = model.kind;
    let meta = infer::metadata(&infer::open_session(&a.model, 1)?)?;
    let sha = crate::hash::sha256_file(&a.model)?.0;
    let (sel, split_name) = match a.clip {
        Some(c) => (
            Selection {
                splits: vec![],
                clip: Some(c),
            },
            format!("clip:{c}"),
        ),
        None => (
            Selection {
                splits: vec![a.split.index()],
                clip: None,
            },
            a.split.name().to_string(),
        ),
    };
    let cat = if a.no_store && a.from_export.is_some() {
        None
    } else {
        let open = if a.no_store {
            Catalog::open_read
        } else {
            Catalog::open
        };
        Some(open(db).with_context(|| {
            if a.from_export.is_some() {
                "eval stores its run in the catalog: give --db, or pass --no-store".to_string()
            } else {
                "eval reads the crops from the catalog".to_string()
            }
        })?)
    };
    let set = match (&a.from_export, &cat) {
        (Some(dir), _) => memory::from_export(dir, kind, &sel)?,
        (None, Some(cat)) => {
            let overrides = SplitOverrides {
                split_by: a.split_by,
                ratios: a.ratios.as_deref().map(dataset::parse_ratios).transpose()?,
                seed: a.split_seed,
            };
            let options = trained_split(&meta, kind, &overrides)?;
            eprintln!(
                "reading the {kind} crops of split {split_name} from {}",
                db.display()
            );
            memory::from_catalog(cat, kind, &options, &sel, &mut |_, _| {})?
        }
        (None, None) => unreachable!("a catalog is opened unless reading an export"),
    };
    let samples: Vec<_> = set.samples.iter().collect();
    let bar = Progress::new(samples.len() as u64, "frames");
    bar.set_message(format!("eval {kind}"));
    let mut last = 0;
    let preds = eval::predict(&mut model, samples, a.batch, &mut |n| {
        bar.inc(n - last);
        last = n;
    });
    bar.finish();
    let preds = preds?;
    let m = eval::compute(kind, &preds, a.threshold);
    let run_id = match (&cat, a.no_store) {
        (Some(cat), false) => Some(eval::store(
            cat,
            &a.model,
            &sha,
            &set,
            &split_name,
            &m,
            &preds,
        )?),
        _ => None,
    };
    if a.json {
        let r = Report {
            run_id,
            model: a.model.display().to_string(),
            sha256: sha,
            kind,
            split: split_name,
            dataset: &set.provenance,
            metrics: &m,
        };
        super::table::print_json(&r)?;
        return Ok(0);
    }
    println!(
        "{} ({kind} model, sha256 {}) on {} {} of {} {}: {} frames, threshold {}",
        a.model.display(),
        &sha[..12],
        if a.clip.is_some() { "" } else { "split" },
        split_name,
        set.provenance.source,
        set.provenance.path,
        m.frames,
        m.threshold
    );
    println!();
    let mut t = Table::new(&[
        "output",
        "frames",
        "MAE",
        "binary",
        "accuracy",
        "precision",
        "recall",
        "F1",
        "ROC AUC",
    ]);
    for o in &m.outputs {
        t.row(vec![
            o.output.clone(),
            o.frames.to_string(),
            fmt(o.mae),
            o.binary_frames.to_string(),
            fmt(o.accuracy),
            fmt(o.precision),
            fmt(o.recall),
            fmt(o.f1),
            fmt(o.roc_auc),
        ]);
    }
    print!("{}", t.render());
    println!();
    let mut head = vec!["label \\ predicted".to_string()];
    head.extend(m.confusion.states.iter().cloned());
    let mut t = Table::new(&head);
    for (l, row) in m.confusion.labels.iter().zip(&m.confusion.counts) {
        let mut cells = vec![l.clone()];
        cells.extend(row.iter().map(|c| c.to_string()));
        t.row(cells);
    }
    print!("{}", t.render());
    println!();
    let outs = kind.outputs();
    let mut head = vec!["actor".to_string(), "frames".to_string()];
    for o in outs {
        head.push(format!("{o} MAE"));
        head.push(format!("{o} acc"));
    }
    let mut t = Table::new(&head);
    for a in &m.per_actor {
        let mut cells = vec![a.actor.clone(), a.frames.to_string()];
        for o in &a.outputs {
            cells.push(fmt(o.mae));
            cells.push(fmt(o.accuracy));
        }
        t.row(cells);
    }
    print!("{}", t.render());
    if let Some(id) = run_id {
        println!();
        println!("stored as evaluation run {id} in {}", db.display());
    }
    Ok(0)
}
