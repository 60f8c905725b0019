//! `facereel models list|show`: trained models in a folder and in the
//! catalog's evaluations, with their kind, metadata and last evaluations.

use anyhow::Result;
use clap::Subcommand;
use serde::Serialize;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use super::table::Table;
use super::EXIT_PARTIAL;
use crate::catalog::{Catalog, EvalRun};
use crate::models::infer::TRAINED_ON_KEY;
use crate::models::registry::{self, ModelInfo};

#[derive(Subcommand, Debug)]
pub enum ModelsCmd {
    /// Every .onnx file in the folder and every model the catalog has evaluated.
    List {
        #[arg(long, default_value = "models")]
        dir: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// One model: checks, inputs and outputs, metadata, evaluations.
    Show {
        model: PathBuf,
        /// Evaluations to list.
        #[arg(long, default_value_t = 5)]
        last: u32,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Serialize)]
struct Listed {
    #[serde(flatten)]
    info: ModelInfo,
    last_eval: Option<EvalRun>,
}

/// The catalog, if there is one: models can be listed without it.
fn catalog(db: &Path) -> Option<Catalog> {
    db.exists().then(|| Catalog::open_read(db).ok()).flatten()
}

fn eval_line(r: &EvalRun) -> String {
    if r.kind == "l2w" {
        return format!(
            "{} {} ({} frames): landmark similarity {}",
            r.at,
            r.split,
            r.frames,
            r.metrics["mean"]
                .as_f64()
                .map_or("-".to_string(), |v| format!("{v:.3}"))
        );
    }
    if r.kind == "blink-eval" {
        let f1: Vec<String> = r.metrics["scores"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter(|o| o["output"].as_str().is_some_and(|n| n.ends_with("_both")))
                    .map(|o| {
                        format!(
                            "{} F1 {}",
                            o["output"].as_str().unwrap_or("?"),
                            o["f1"]
                                .as_f64()
                                .map_or("-".to_string(), |v| format!("{v:.3}"))
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        return format!(
            "{} {} ({} frames): blinks {}",
            r.at,
            r.split,
            r.frames,
            f1.join(", ")
        );
    }
    let acc: Vec<String> = r.metrics["outputs"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|o| {
                    format!(
                        "{} {}",
                        o["output"].as_str().unwrap_or("?"),
                        o["accuracy"]
                            .as_f64()
                            .map_or("-".to_string(), |v| format!("{v:.3}"))
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    format!(
        "{} {} ({} frames): accuracy {}",
        r.at,
        r.split,
        r.frames,
        acc.join(", ")
    )
}

/// The actors and labels of a model's training split, from its metadata, in words.
pub fn trained_on(info: &ModelInfo) -> String {
    let Some(v) = info.metadata.get(TRAINED_ON_KEY) else {
        return "unknown (the model's metadata does not say)".to_string();
    };
    let list = |key: &str| -> String {
        match v[key].as_object() {
            Some(m) if !m.is_empty() => m
                .iter()
                .map(|(k, n)| format!("{k} ({n} frames)"))
                .collect::<Vec<_>>()
                .join(", "),
            _ => "unknown".to_string(),
        }
    };
    let n = v["actors"].as_object().map_or(0, |m| m.len());
    format!(
        "{n} actor(s): {}; labels: {}",
        list("actors"),
        list("labels")
    )
}

pub fn run(db: &Path, cmd: ModelsCmd) -> Result<i32> {
    let cat = catalog(db);
    match cmd {
        ModelsCmd::List { dir, json } => {
            let mut paths: BTreeSet<PathBuf> = registry::model_files(&dir)?.into_iter().collect();
            if let Some(cat) = &cat {
                for r in cat.list_eval_runs(None, 1000)? {
                    let p = PathBuf::from(&r.model_path);
                    let known = paths
                        .iter()
                        .any(|q| std::fs::canonicalize(q).ok().as_deref() == Some(p.as_path()));
                    if p.is_file() && !known {
                        paths.insert(p);
                    }
                }
            }
            let mut rows = Vec::new();
            for p in paths {
                let info = registry::inspect(&p)?;
                let last_eval = match &cat {
                    Some(c) => c.list_eval_runs(Some(&info.sha256), 1)?.into_iter().next(),
                    None => None,
                };
                rows.push(Listed { info, last_eval });
            }
            let bad = rows.iter().filter(|r| !r.info.ok).count();
            if json {
                super::table::print_json(&rows)?;
            } else if rows.is_empty() {
                println!(
                    "no models in {} (train one: facereel train blink)",
                    dir.display()
                );
            } else {
                let mut t = Table::new(&[
                    "model",
                    "kind",
                    "sha256",
                    "size",
                    "status",
                    "last evaluation",
                ]);
                for r in &rows {
                    t.row(vec![
                        r.info.path.display().to_string(),
                        r.info.kind.map_or("?".into(), |k| k.to_string()),
                        r.info.sha256[..12].to_string(),
                        format!("{:.1} MB", r.info.size as f64 / 1e6),
                        if r.info.ok {
                            "ok".into()
                        } else if r.info.broken {
                            "broken".into()
                        } else {
                            "refused".into()
                        },
                        r.last_eval.as_ref().map_or("-".into(), eval_line),
                    ]);
                }
                print!("{}", t.render());
                for r in rows.iter().filter(|r| !r.info.ok) {
                    eprintln!(
                        "error: {}: {}",
                        r.info.path.display(),
                        r.info.error.as_deref().unwrap_or("unusable")
                    );
                }
            }
            Ok(if bad > 0 { EXIT_PARTIAL } else { 0 })
        }
        ModelsCmd::Show { model, last, json } => {
            let info = registry::check(&model)?;
            let evals = match &cat {
                Some(c) => c.list_eval_runs(Some(&info.sha256), last)?,
                None => Vec::new(),
            };
            if json {
                #[derive(Serialize)]
                struct Shown<'a> {
                    #[serde(flatten)]
                    info: &'a ModelInfo,
                    /// In words; the metadata holds the counts.
                    trained_on: String,
                    evaluations: &'a [EvalRun],
                }
                println!(
                    "{}",
                    serde_json::to_string_pretty(&Shown {
                        info: &info,
                        trained_on: trained_on(&info),
                        evaluations: &evals
                    })?
                );
                return Ok(0);
            }
            println!("model    {}", info.path.display());
            println!(
                "kind     {}",
                info.kind.map_or("?".into(), |k| k.to_string())
            );
            println!("sha256   {}", info.sha256);
            println!("size     {} bytes", info.size);
            println!("trained on {}", trained_on(&info));
            println!("inputs   {}", info.inputs.join(", "));
            println!("outputs  {}", info.outputs.join(", "));
            for (k, v) in &info.metadata {
                if k == TRAINED_ON_KEY {
                    continue;
                }
                if k == "facereel.training" {
                    let best = &v["best"];
                    println!(
                        "{k}: best epoch {} of {}, validation loss {}, accuracy {}",
                        best["epoch"],
                        v["history"].as_array().map_or(0, |h| h.len()),
                        best["val_loss"],
                        best["val_accuracy"]
                    );
                    println!("  config {}", v["config"]);
                    continue;
                }
                let text = match v {
                    serde_json::Value::String(s) => s.clone(),
                    other => other.to_string(),
                };
                println!("{k}: {text}");
            }
            if evals.is_empty() {
                println!(
                    "no evaluations in {} (facereel eval --model {})",
                    db.display(),
                    model.display()
                );
            } else {
                println!("evaluations:");
                for r in &evals {
                    println!("  run {}: {}", r.id, eval_line(r));
                }
            }
            Ok(0)
        }
    }
}
