//! `facereel eval-retarget` and `facereel l2w-ablation`: the
//! landmarks-to-weights network's landmark-similarity evaluation on a
//! catalog's footage, and the paper's ablation (Table 2).

use anyhow::{bail, Result};
use clap::Args;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[cfg(feature = "train")]
use super::progress::epoch_events;
use super::progress::Progress;
use super::table::Table;
use crate::catalog::{Catalog, NewEvalRun, StoredPrediction};
use crate::character::Character;
use crate::face::TemplatePoint;
use crate::l2w::compare::{self, Comparison, Neutral};
use crate::l2w::eval::{self, Summary};
use crate::models::l2w::Landmarks2Weights;

#[derive(Args, Debug)]
pub struct EvalRetargetArgs {
    /// Clip ids to score (or --all).
    #[arg(required_unless_present = "all", conflicts_with = "all")]
    pub clips: Vec<i64>,
    /// Every decoded clip.
    #[arg(long)]
    pub all: bool,
    /// The l2w model (written by `facereel train l2w`).
    #[arg(long)]
    pub l2w_model: PathBuf,
    /// The character the model drives (default: models/character-default.json).
    #[arg(long)]
    pub character: Option<PathBuf>,
    /// What the weights are relative to: each actor's neutral (the one
    /// stored with `facereel actor neutral`, else estimated from their
    /// frames), one learnt along each clip (online), or none.
    #[arg(long, value_enum, default_value_t = Neutral::Actor)]
    pub neutral: Neutral,
    /// Do not store the run in the catalog.
    #[arg(long)]
    pub no_store: bool,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct AblationArgs {
    /// The synthetic data set (`facereel synth --out DIR`).
    #[arg(long)]
    pub data: PathBuf,
    /// Folder for the three models (l2w-none.onnx, l2w-conv.onnx, l2w-full.onnx).
    #[arg(long, default_value = "models/ablation")]
    pub out_dir: PathBuf,
    #[arg(long, default_value_t = 30)]
    pub epochs: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value = "0.8,0.1,0.1")]
    pub ratios: String,
    /// Real footage: clip ids of the catalog to score the models on (default: every decoded clip).
    pub clips: Vec<i64>,
    /// Train again even where a model of the folder is already there.
    #[arg(long)]
    pub retrain: bool,
    /// What the networks' inputs are relative to on the real footage (as
    /// `eval-retarget --neutral`).
    #[arg(long, value_enum, default_value_t = Neutral::Actor)]
    pub neutral: Neutral,
    #[arg(long)]
    pub json: bool,
}

fn load_character(p: &Option<PathBuf>) -> Result<Character> {
    match p {
        Some(p) => Character::load(p),
        None => Character::default_character(),
    }
}

/// The l2w model at `path`, refused when it was trained for another character.
fn load_for(path: &Path, character: &Character) -> Result<Landmarks2Weights> {
    let net = Landmarks2Weights::load(path)?;
    if let Some(h) = net.character_hash() {
        if h != character.hash() {
            bail!(
                "{} was trained for another character (hash {}), not {} ({}): pass the character it was trained for with --character",
                path.display(),
                &h[..h.len().min(12)],
                character.name,
                &character.hash()[..12]
            );
        }
    }
    Ok(net)
}

#[derive(Serialize)]
struct EvalReport {
    run_id: Option<i64>,
    model: String,
    sha256: String,
    scope: String,
    summary: Summary,
    comparison: Comparison,
}

/// The neutrals stored for the actors of `faces` (`facereel actor neutral`).
pub fn stored_neutrals(
    cat: &Catalog,
    faces: &[eval::Face],
) -> Result<BTreeMap<String, Vec<TemplatePoint>>> {
    let mut out = BTreeMap::new();
    let actors: std::collections::BTreeSet<&str> = faces.iter().map(|f| f.actor.as_str()).collect();
    for actor in actors {
        if let Some(n) = cat.actor_neutral(actor)? {
            out.insert(
                actor.to_string(),
                n.points.iter().map(|p| TemplatePoint(*p)).collect(),
            );
        }
    }
    Ok(out)
}

/// Network, fit and zero weights on `faces`, with a progress bar.
fn compare_model(
    path: &Path,
    character: &Character,
    faces: &[eval::Face],
    neutral: Neutral,
    stored: &BTreeMap<String, Vec<TemplatePoint>>,
) -> Result<Vec<compare::FrameComparison>> {
    let mut net = load_for(path, character)?;
    let bar = Progress::new(faces.len() as u64, "faces");
    bar.set_message("network, fit and zero weights".into());
    let mut last = 0;
    let out = compare::compare(
        Some(&mut net),
        character,
        faces,
        neutral,
        stored,
        &mut |n| {
            bar.inc(n - last);
            last = n;
        },
    );
    bar.finish();
    out
}

/// The comparison as a table: one row overall, then per clip and label.
pub fn comparison_table(c: &Comparison) -> String {
    let f3 = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    let pct = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{:.0}%", 100.0 * x));
    let mut t = Table::new(&[
        "scope",
        "frames",
        "sim net",
        "fit",
        "zero",
        "net share",
        "expr net",
        "fit",
        "zero",
        "net share",
        "neutral w net (max)",
        "fit (max)",
        "jitter net",
        "fit",
    ]);
    let rows = std::iter::once(("", &c.overall))
        .chain(c.per_clip.iter().map(|f| ("clip ", f)))
        .chain(c.per_label.iter().map(|f| ("label ", f)));
    for (kind, f) in rows {
        t.row(vec![
            format!("{kind}{}", f.key),
            f.frames.to_string(),
            f3(f.similarity_net),
            f3(Some(f.similarity_fit)),
            f3(Some(f.similarity_zero)),
            pct(f.share_similarity),
            f3(f.expression_net),
            f3(Some(f.expression_fit)),
            f3(Some(f.expression_zero)),
            pct(f.share_expression),
            format!("{} ({})", f3(f.neutral_mean_net), f3(f.neutral_max_net)),
            format!("{} ({})", f3(f.neutral_mean_fit), f3(f.neutral_max_fit)),
            f3(f.jitter_net),
            f3(f.jitter_fit),
        ]);
    }
    t.render()
}

pub fn eval_retarget(db: &Path, a: EvalRetargetArgs) -> Result<i32> {
    // The model first: a wrong file is refused before any footage is read.
    Landmarks2Weights::load(&a.l2w_model)?;
    let neutral = a.neutral;
    let cat = if a.no_store {
        Catalog::open_read(db)?
    } else {
        Catalog::open(db)?
    };
    let character = load_character(&a.character)?;
    let clips = if a.all { Vec::new() } else { a.clips.clone() };
    let faces = eval::catalog_faces(&cat, &clips)?;
    if faces.is_empty() {
        bail!("no usable face records in {}: decode clips with the face stage first (`facereel decode`)", if clips.is_empty() { "the catalog".to_string() } else { format!("clips {clips:?}") });
    }
    let stored = stored_neutrals(&cat, &faces)?;
    let frames = compare_model(&a.l2w_model, &character, &faces, neutral, &stored)?;
    let scores: Vec<eval::FrameScore> = frames
        .iter()
        .map(|f| eval::FrameScore {
            clip: f.clip,
            frame: f.frame,
            actor: f.actor.clone(),
            label: f.label.clone(),
            similarity: f.net.map_or(f64::NAN, |s| s.similarity),
        })
        .collect();
    if let Some(s) = scores.iter().find(|s| !s.similarity.is_finite()) {
        bail!(
            "{}: clip {} frame {} scored {} (the model gives numbers that are not finite): \
             check the model with `facereel models show`",
            a.l2w_model.display(),
            s.clip,
            s.frame,
            s.similarity
        );
    }
    let summary = eval::summarise(&scores);
    let comparison = compare::summarise(neutral, &frames);
    let sha = crate::hash::sha256_file(&a.l2w_model)?.0;
    let scope = if a.all {
        "all".to_string()
    } else {
        clips
            .iter()
            .map(|c| format!("clip:{c}"))
            .collect::<Vec<_>>()
            .join(",")
    };
    let run_id = if a.no_store {
        None
    } else {
        let run = NewEvalRun {
            model_sha256: sha.clone(),
            model_path: a.l2w_model.display().to_string(),
            kind: "l2w".into(),
            dataset: character.hash(),
            dataset_source: format!("catalog {} (character {})", db.display(), character.name),
            split: scope.clone(),
            threshold: 0.0,
            frames: summary.frames,
            metrics: serde_json::json!({
                "metric": "landmark similarity (paper 4.3.3): mean squared distance per point between the actor's and the posed character's landmarks, both aligned to the 128x128 template; template pixels squared, lower is better",
                "mean": summary.mean,
                "per_clip": summary.per_clip,
                "per_label": summary.per_label,
                "comparison": comparison,
            }),
        };
        let preds: Vec<StoredPrediction> = scores
            .iter()
            .map(|s| StoredPrediction {
                clip: s.clip,
                frame: s.frame,
                actor: s.actor.clone(),
                label: s.label.clone(),
                output: "landmark_similarity".into(),
                target: None,
                prediction: s.similarity,
            })
            .collect();
        Some(cat.insert_eval_run(&run, &preds)?)
    };
    if a.json {
        let r = EvalReport {
            run_id,
            model: a.l2w_model.display().to_string(),
            sha256: sha,
            scope,
            summary,
            comparison,
        };
        super::table::print_json(&r)?;
        return Ok(0);
    }
    print!("{}", comparison_table(&comparison));
    println!(
        "landmark similarity over {} frames: network {:.3}, per-frame fit {:.3}, zero weights {:.3} \
         (template px^2, lower is better); the network recovers {} of the fit's gain, {} on \
         expression alone (neutral: {}){}",
        summary.frames,
        summary.mean,
        comparison.overall.similarity_fit,
        comparison.overall.similarity_zero,
        comparison
            .overall
            .share_similarity
            .map_or("-".into(), |x| format!("{:.0}%", 100.0 * x)),
        comparison
            .overall
            .share_expression
            .map_or("-".into(), |x| format!("{:.0}%", 100.0 * x)),
        a.neutral.name(),
        run_id.map_or(String::new(), |id| format!(
            "; stored as evaluation run {id}"
        ))
    );
    Ok(0)
}

#[cfg(not(feature = "train"))]
pub fn ablation(_db: &Path, _a: AblationArgs) -> Result<i32> {
    bail!("this facereel was built without training (cargo feature `train`): build it with `cargo build --release`")
}

#[cfg(feature = "train")]
#[derive(Serialize)]
struct AblationRow {
    variant: String,
    model: String,
    parameters: Option<usize>,
    test_weight_mse: Option<f64>,
    real_frames: u64,
    /// The paper's landmark similarity on the real faces (px²).
    real_landmark_similarity: Option<f64>,
    /// The same on deltas from each one's neutral (px²).
    real_expression_similarity: Option<f64>,
    /// The share of the per-frame fit's gain over zero weights, on both.
    share_similarity: Option<f64>,
    share_expression: Option<f64>,
    /// Mean weight on the actors' neutral frames, and the largest per target.
    neutral_mean: Option<f64>,
    neutral_max: Option<f64>,
    /// Mean absolute frame-to-frame change of a weight.
    jitter: Option<f64>,
}

#[cfg(feature = "train")]
impl AblationRow {
    fn from_figures(
        variant: String,
        model: String,
        parameters: Option<usize>,
        mse: Option<f64>,
        f: Option<&compare::Figures>,
    ) -> AblationRow {
        AblationRow {
            variant,
            model,
            parameters,
            test_weight_mse: mse,
            real_frames: f.map_or(0, |f| f.frames),
            real_landmark_similarity: f.and_then(|f| f.similarity_net),
            real_expression_similarity: f.and_then(|f| f.expression_net),
            share_similarity: f.and_then(|f| f.share_similarity),
            share_expression: f.and_then(|f| f.share_expression),
            neutral_mean: f.and_then(|f| f.neutral_mean_net),
            neutral_max: f.and_then(|f| f.neutral_max_net),
            jitter: f.and_then(|f| f.jitter_net),
        }
    }
}

/// The reference row: no network, every frame given each target's mean
/// weight over the training split (what a network that ignores its input
/// learns at best).
#[cfg(feature = "train")]
fn mean_row(
    set: &crate::l2w::data::SynthSet,
    train: &std::ops::Range<usize>,
    test: &[usize],
    character: &Character,
    faces: &[eval::Face],
) -> Result<AblationRow> {
    use crate::character::similarity::{character_landmarks, landmark_similarity};
    use crate::face::align::Template;
    let t = set.targets.len();
    let mut mean = vec![0f64; t];
    for i in train.clone() {
        for (m, w) in mean.iter_mut().zip(set.sample_weights(i)) {
            *m += f64::from(*w);
        }
    }
    let mean: Vec<f32> = mean
        .iter()
        .map(|m| (m / train.len().max(1) as f64) as f32)
        .collect();
    let pred: Vec<f32> = test.iter().flat_map(|_| mean.iter().copied()).collect();
    let mse = crate::train::l2w::weight_errors(set, test, &pred).mse;
    let real = if faces.is_empty() {
        None
    } else {
        // The set's targets are the character's, in its order (checked by hash).
        let posed = character_landmarks(character, &mean)?;
        let template = Template::default_template()?;
        let mut sum = 0.0;
        for f in faces {
            sum += landmark_similarity(&f.record.landmarks, &posed, &template)?;
        }
        Some(sum / faces.len() as f64)
    };
    Ok(AblationRow {
        real_frames: if real.is_some() {
            faces.len() as u64
        } else {
            0
        },
        real_landmark_similarity: real,
        ..AblationRow::from_figures(
            "per-target mean (no network)".into(),
            String::new(),
            None,
            Some(mse),
            None,
        )
    })
}

#[cfg(feature = "train")]
pub fn ablation(db: &Path, a: AblationArgs) -> Result<i32> {
    use crate::l2w::data::SynthSet;
    use crate::l2w::grouping::Grouping;
    use crate::l2w::Variant;
    use crate::train::fit::default_checkpoint_dir;
    use crate::train::l2w::{train_l2w, weight_errors, L2wConfig, Prepared};
    use anyhow::Context;

    let set = SynthSet::load(&a.data)?;
    let grouping = Grouping::default_grouping()?;
    let ratios = crate::dataset::parse_ratios(&a.ratios)?;
    let p = Prepared::new(&set, &grouping, ratios)?;
    let character = Character::default_character()?;
    if character.hash() != set.character_hash {
        bail!("{} was made from another character than the default one; the ablation scores the default character", a.data.display());
    }
    let neutral = a.neutral;
    let (faces, stored) = if db.exists() {
        let cat = Catalog::open_read(db)?;
        let faces = eval::catalog_faces(&cat, &a.clips)?;
        let stored = stored_neutrals(&cat, &faces)?;
        (faces, stored)
    } else {
        (Vec::new(), BTreeMap::new())
    };
    if faces.is_empty() {
        eprintln!("note: no usable face records in {}: the table has no real-footage column (decode py-feat clips first)", db.display());
    }
    std::fs::create_dir_all(&a.out_dir)
        .with_context(|| format!("cannot create {}", a.out_dir.display()))?;
    let test: Vec<usize> = p.splits[2].clone().collect();
    if test.is_empty() {
        bail!("the test split is empty: give --ratios with a test share");
    }
    let mut rows = Vec::new();
    let mut fit: Option<compare::Figures> = None;
    for v in Variant::ALL {
        let out = a.out_dir.join(format!("l2w-{v}.onnx"));
        let config = L2wConfig {
            epochs: a.epochs,
            seed: a.seed,
            ratios,
            ..L2wConfig::new(v)
        };
        let parameters = if a.retrain || !out.exists() {
            let ckpt = default_checkpoint_dir(&out);
            if ckpt.exists() {
                std::fs::remove_dir_all(&ckpt)
                    .with_context(|| format!("cannot remove {}", ckpt.display()))?;
            }
            eprintln!("training {} into {}", v.title(), out.display());
            Some(
                train_l2w(
                    &p,
                    &config,
                    &out,
                    &ckpt,
                    false,
                    &mut epoch_events("samples", config.epochs, super::train_cmd::l2w_epoch_line),
                )?
                .parameters,
            )
        } else {
            eprintln!("using {} (pass --retrain to train it again)", out.display());
            Some(p.parameter_count(&config))
        };
        // Held-out synthetic error through ort: what a user of the model gets.
        let mut net = Landmarks2Weights::load(&out)?;
        let order = eval::character_order(&net, &character)?;
        let faces_syn: Vec<crate::l2w::Aligned> = test
            .iter()
            .map(|&i| {
                let s = set.sample_landmarks(i);
                std::array::from_fn(|k| [s[2 * k], s[2 * k + 1]])
            })
            .collect();
        let mut pred = Vec::with_capacity(test.len() * order.len());
        for chunk in faces_syn.chunks(256) {
            for w in net.predict_batch(chunk)? {
                pred.extend(order.iter().map(|&i| w[i]));
            }
        }
        let mse = weight_errors(&set, &test, &pred).mse;
        let real = if faces.is_empty() {
            None
        } else {
            let frames = compare_model(&out, &character, &faces, neutral, &stored)?;
            Some(compare::summarise(neutral, &frames).overall)
        };
        if fit.is_none() {
            fit = real.clone();
        }
        rows.push(AblationRow::from_figures(
            v.title().into(),
            out.display().to_string(),
            parameters,
            Some(mse),
            real.as_ref(),
        ));
    }
    rows.push(mean_row(&set, &p.splits[0], &test, &character, &faces)?);
    if let Some(f) = fit {
        // The per-frame fit and zero weights on the same faces: the floor
        // and the ceiling the shares are measured between.
        rows.push(AblationRow {
            real_landmark_similarity: Some(f.similarity_fit),
            real_expression_similarity: Some(f.expression_fit),
            share_similarity: Some(1.0),
            share_expression: Some(1.0),
            neutral_mean: f.neutral_mean_fit,
            neutral_max: f.neutral_max_fit,
            jitter: f.jitter_fit,
            ..AblationRow::from_figures(
                "per-frame fit (no network)".into(),
                String::new(),
                None,
                None,
                Some(&f),
            )
        });
        rows.push(AblationRow {
            real_landmark_similarity: Some(f.similarity_zero),
            real_expression_similarity: Some(f.expression_zero),
            share_similarity: Some(0.0),
            share_expression: Some(0.0),
            neutral_mean: Some(0.0),
            neutral_max: Some(0.0),
            jitter: Some(0.0),
            ..AblationRow::from_figures("zero weights".into(), String::new(), None, None, Some(&f))
        });
    }
    if a.json {
        super::table::print_json(&rows)?;
        return Ok(0);
    }
    let mut t = Table::new(&[
        "variant",
        "parameters",
        "synthetic test weight MSE",
        "real frames",
        "landmark similarity (px^2)",
        "expression similarity (px^2)",
        "share of the fit's gain (sim/expr)",
        "neutral w mean (max)",
        "jitter",
    ]);
    let f = |v: Option<f64>, d: usize| v.map_or("-".into(), |v| format!("{v:.d$}"));
    for r in &rows {
        t.row(vec![
            r.variant.clone(),
            r.parameters.map_or("-".into(), |n| n.to_string()),
            f(r.test_weight_mse, 5),
            r.real_frames.to_string(),
            f(r.real_landmark_similarity, 3),
            f(r.real_expression_similarity, 3),
            match (r.share_similarity, r.share_expression) {
                (Some(a), Some(b)) => format!("{:.0}% / {:.0}%", 100.0 * a, 100.0 * b),
                _ => "-".into(),
            },
            match (r.neutral_mean, r.neutral_max) {
                (Some(m), Some(x)) => format!("{m:.3} ({x:.3})"),
                _ => "-".into(),
            },
            f(r.jitter, 4),
        ]);
    }
    print!("{}", t.render());
    println!(
        "synthetic: {} held-out samples of {}; real: the catalog's usable face records, the networks' inputs relative to the neutral ({}); lower is better but for the share",
        test.len(),
        a.data.display(),
        neutral.name()
    );
    Ok(0)
}
