//! `facereel eval-blink VIDEO|CLIP --truth FILE`: the blink weights of the
//! retargeting pipeline (geometric, model, fused; each eye and both) scored
//! against an annotated video, and stored as an eval run.

use anyhow::{bail, Context, Result};
use clap::Args;
use serde::Serialize;
use std::path::{Path, PathBuf};

use super::progress::Progress;
use super::retarget_cmd::{each_frame, resolve, Source};
use super::stage::StageArgs;
use super::table::Table;
use crate::catalog::{Catalog, NewEvalRun, StoredPrediction};
use crate::eval::blink::{corner_error, read_truth, score, BlinkScore, Truth};
use crate::face::record::FaceRecord;
use crate::retarget::classifiers::BATCH;
use crate::retarget::classifiers::{Classifiers, ModelOutputs};
use crate::retarget::eyes::EyeSummary;
use crate::retarget::runtime::{RetargetConfig, Retargeter};
use crate::retarget::ReasonableArray;

#[derive(Args, Debug)]
pub struct EvalBlinkArgs {
    /// A video file (run through the face stage) or a decoded clip's id.
    pub target: String,
    /// The annotation: an Eyeblink8 `.tag` file, or a CSV of blink
    /// intervals, one `start,end` pair of frame numbers (inclusive) per line.
    #[arg(long)]
    pub truth: PathBuf,
    /// Also score this blink model (`facereel train blink`), alone and fused with the geometry.
    #[arg(long)]
    pub blink_model: Option<PathBuf>,
    /// The frame rate the annotation counts frames at. Default: for a video,
    /// its own frame rate (frame numbers as a player or ffmpeg counts them);
    /// for a clip, 30 (the clip's own frames, as `facereel show CLIP:FRAME`).
    #[arg(long)]
    pub truth_fps: Option<f64>,
    /// An eye counts as closed at or above this blink weight.
    #[arg(long, default_value_t = 0.5)]
    pub threshold: f32,
    /// clip (learn the calibration from the video) or off (the priors only).
    #[arg(long, value_enum, default_value_t = BlinkCalibration::Clip)]
    pub calibration: BlinkCalibration,
    /// Face-stage worker threads for a video file (default: one per core).
    #[arg(long)]
    pub workers: Option<usize>,
    #[command(flatten)]
    pub stage: StageArgs,
    /// Do not store the run in the catalog.
    #[arg(long)]
    pub no_store: bool,
    #[arg(long)]
    pub json: bool,
}

/// `--calibration`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BlinkCalibration {
    /// Learn the eyelid calibration from the video.
    Clip,
    /// The priors only.
    Off,
}

#[derive(Serialize)]
struct Report {
    target: String,
    truth: String,
    format: &'static str,
    truth_fps: f64,
    threshold: f32,
    frames: u32,
    face_frames: u32,
    /// The annotated blinks, in the tool's 30 fps frames.
    blinks: Vec<(u32, u32)>,
    scores: Vec<BlinkScore>,
    /// Mean eye-corner error over the outer-corner distance, where the file has corners.
    corner_error: Option<f64>,
    corner_frames: u32,
    eyes: EyeSummary,
    run_id: Option<i64>,
    stored: String,
}

/// Per frame: blink weights (geometric, model, fused) of the right and left eye.
struct Row {
    frame: u32,
    geometric: [f32; 2],
    model: Option<[f32; 2]>,
    fused: [f32; 2],
}

/// Source frames `[a, b]` at `fps` to the 30 fps frames that show them
/// (the grid of `media::fps`: frame n's time rounded to 1/30 s).
fn to_30(fps: f64) -> impl Fn(u32) -> u32 {
    move |f: u32| (f as f64 * 30.0 / fps).round().max(0.0) as u32
}

fn remap(truth: &Truth, fps: f64) -> Truth {
    if (fps - 30.0).abs() < 1e-9 {
        return truth.clone();
    }
    let start = to_30(fps);
    // An interval's end is the frame before the next source frame's first slot.
    let mut t = truth.remapped(&start);
    t.blinks = truth
        .blinks
        .iter()
        .map(|&(a, b)| {
            let s = start(a);
            (s, start(b.saturating_add(1)).saturating_sub(1).max(s))
        })
        .collect();
    t
}

pub fn run(db: &Path, args: EvalBlinkArgs) -> Result<i32> {
    let stage = args.stage.options();
    if args.threshold.is_nan() || args.threshold <= 0.0 || args.threshold > 1.0 {
        bail!("--threshold must be in (0, 1], got {}", args.threshold);
    }
    let truth_file = read_truth(&args.truth)?;
    let src = resolve(db, &args.target)?;
    let fps = match (args.truth_fps, &src) {
        (Some(f), _) if f.is_finite() && f > 0.0 => f,
        (Some(f), _) => bail!("--truth-fps must be a positive frame rate, got {f}"),
        (None, Source::Clip { .. }) => 30.0,
        (None, Source::Video { path, .. }) => {
            let p = crate::media::probe(path)
                .with_context(|| format!("{}: not a video", path.display()))?;
            let f = p.avg_fps.as_f64();
            if f.is_nan() || f <= 0.0 {
                bail!(
                    "{}: the frame rate is unknown; give the annotation's with --truth-fps",
                    path.display()
                );
            }
            f
        }
    };
    let truth = remap(&truth_file, fps);
    let mut models = Classifiers::load(args.blink_model.as_deref(), None)?;
    let cfg = RetargetConfig {
        ema_alpha: 1.0,
        calibrate: args.calibration == BlinkCalibration::Clip,
        ..Default::default()
    };
    let mut rt = Retargeter::new(cfg, ReasonableArray::default_array()?);
    let workers = args.workers;
    let mut factory: super::retarget_cmd::AnalyzerFactory =
        Box::new(move |busy| crate::face::pipeline::FaceStage::per_worker(workers, busy, stage));
    let total = src.frames();
    let progress = (!args.json).then(|| Progress::new(total, "frames"));
    let mut rows: Vec<Row> = Vec::new();
    let (mut frames, mut corner_sum, mut corner_n) = (0u32, 0f64, 0u32);
    // One past the last frame given (a trimmed clip's frames do not start at 0).
    let mut end = 0u32;
    let mut emit = |idx: u32, face: Option<&FaceRecord>, m: ModelOutputs| -> Result<()> {
        frames += 1;
        end = end.max(idx + 1);
        rt.frame_with(face, m, None);
        if let (Some(e), Some(rec)) = (rt.last_eyes(), face) {
            let pair = |r: f32, l: f32| [r, l];
            rows.push(Row {
                frame: idx,
                geometric: pair(e.right.geometric, e.left.geometric),
                model: e.right.model.zip(e.left.model).map(|(r, l)| [r, l]),
                fused: pair(e.right.blink, e.left.blink),
            });
            if let Some(c) = truth.frames.get(&idx).and_then(|t| t.corners) {
                if let Some(err) = corner_error(c, &rec.landmarks) {
                    corner_sum += f64::from(err);
                    corner_n += 1;
                }
            }
        }
        if let Some(p) = &progress {
            p.inc(1);
        }
        Ok(())
    };
    each_frame(db, &src, &mut models, BATCH, &mut factory, &mut emit)?;
    if let Some(p) = &progress {
        p.finish();
    }
    let eyes = rt.eye_summary();
    if let Some(last) = truth.last_frame() {
        if last >= end {
            eprintln!(
                "warning: {} annotates frame {last} (30 fps) but {} ends at frame {}: check --truth-fps (or the clip's trim)",
                args.truth.display(),
                src.name(),
                end.saturating_sub(1)
            );
        }
    }
    // The outputs scored: each source, per eye and both eyes (their mean).
    let mut outputs: Vec<(String, Vec<(u32, f32)>)> = Vec::new();
    let mut add = |name: &str, get: &dyn Fn(&Row) -> Option<[f32; 2]>| {
        if rows.iter().all(|r| get(r).is_none()) {
            return;
        }
        let series = |f: &dyn Fn([f32; 2]) -> f32| -> Vec<(u32, f32)> {
            rows.iter()
                .filter_map(|r| get(r).map(|v| (r.frame, f(v))))
                .collect()
        };
        outputs.push((format!("{name}_right"), series(&|v| v[0])));
        outputs.push((format!("{name}_left"), series(&|v| v[1])));
        outputs.push((format!("{name}_both"), series(&|v| (v[0] + v[1]) / 2.0)));
    };
    add("geometric", &|r| Some(r.geometric));
    add("model", &|r| r.model);
    if args.blink_model.is_some() {
        add("fused", &|r| Some(r.fused));
    }
    let scores: Vec<BlinkScore> = outputs
        .iter()
        .map(|(name, s)| score(name, s, &truth, args.threshold))
        .collect();
    let mut report = Report {
        target: src.name(),
        truth: args.truth.display().to_string(),
        format: truth.format,
        truth_fps: fps,
        threshold: args.threshold,
        frames,
        face_frames: rows.len() as u32,
        blinks: truth.blinks.clone(),
        scores,
        corner_error: (corner_n > 0).then(|| corner_sum / f64::from(corner_n)),
        corner_frames: corner_n,
        eyes,
        run_id: None,
        stored: String::new(),
    };
    report.stored = if args.no_store {
        "not stored (--no-store)".to_string()
    } else if !db.exists() {
        format!(
            "not stored: no catalog at {} (`facereel init` makes one)",
            db.display()
        )
    } else {
        let id = store(db, &args, &src, &report, &outputs, &truth)?;
        report.run_id = Some(id);
        format!("stored as eval run {id} in {}", db.display())
    };
    if args.json {
        super::table::print_json(&report)?;
        return Ok(0);
    }
    println!(
        "{}: {} frames ({} with a face), {} annotated blink(s) from {} ({}, {} fps), closed at >= {}",
        report.target,
        report.frames,
        report.face_frames,
        report.blinks.len(),
        report.truth,
        report.format,
        fps,
        report.threshold
    );
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    let mut t = Table::new(&[
        "output",
        "precision",
        "recall",
        "F1",
        "blinks found",
        "missed",
        "false",
    ]);
    for s in &report.scores {
        t.row(vec![
            s.output.clone(),
            f(s.precision),
            f(s.recall),
            f(s.f1),
            format!("{}/{}", s.found, s.blinks),
            s.missed.to_string(),
            s.false_events.to_string(),
        ]);
    }
    print!("{}", t.render());
    if let Some(e) = report.corner_error {
        println!(
            "eye corners: mean error {:.4} of the outer-corner distance over {} frames",
            e, report.corner_frames
        );
    }
    if let (Some(d), Some(w)) = (report.eyes.disagreement, report.eyes.model_share) {
        println!(
            "model and geometry disagree on {:.1}% of eye readings; model share at the end {w:.2}",
            100.0 * d
        );
    }
    println!("{}", report.stored);
    Ok(0)
}

fn store(
    db: &Path,
    args: &EvalBlinkArgs,
    src: &Source,
    report: &Report,
    outputs: &[(String, Vec<(u32, f32)>)],
    truth: &Truth,
) -> Result<i64> {
    let cat = Catalog::open(db)?;
    let (model_sha256, model_path) = match &args.blink_model {
        Some(p) => (
            crate::hash::sha256_file(p)?.0,
            std::fs::canonicalize(p)
                .unwrap_or_else(|_| p.clone())
                .display()
                .to_string(),
        ),
        None => ("geometric".to_string(), "geometric".to_string()),
    };
    let (clip, actor, split) = match src {
        Source::Clip { id, actor, .. } => (*id, actor.clone(), format!("clip:{id}")),
        Source::Video { path, .. } => (
            0,
            String::new(),
            format!(
                "video:{}",
                std::fs::canonicalize(path)
                    .unwrap_or_else(|_| path.clone())
                    .display()
            ),
        ),
    };
    let mut preds = Vec::new();
    for (name, series) in outputs {
        for &(frame, v) in series {
            preds.push(StoredPrediction {
                clip,
                frame,
                actor: actor.clone(),
                label: String::new(),
                output: name.clone(),
                target: Some(if truth.is_blink(frame) { 1.0 } else { 0.0 }),
                prediction: f64::from(v),
            });
        }
    }
    cat.insert_eval_run(
        &NewEvalRun {
            model_sha256,
            model_path,
            kind: "blink-eval".to_string(),
            dataset: crate::hash::sha256_file(&args.truth)?.0,
            dataset_source: format!("truth {}", args.truth.display()),
            split,
            threshold: f64::from(args.threshold),
            frames: u64::from(report.face_frames),
            metrics: serde_json::json!({
                "scores": report.scores,
                "blinks": report.blinks,
                "truth_fps": report.truth_fps,
                "corner_error": report.corner_error,
                "corner_frames": report.corner_frames,
                "eyes": report.eyes,
            }),
        },
        &preds,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_frames_map_onto_the_30_fps_grid() {
        let t = crate::eval::blink::parse_intervals("24,140\n288,290\n").unwrap();
        // 24 fps: frame n at n/24 s fills slots round(1.25 n) to round(1.25 (n + 1)) - 1.
        let r = remap(&t, 24.0);
        assert_eq!(r.blinks, vec![(30, 175), (360, 363)]);
        let same = remap(&t, 30.0);
        assert_eq!(same.blinks, t.blinks);
        let ntsc = remap(&t, 30000.0 / 1001.0);
        assert_eq!(ntsc.blinks, vec![(24, 140), (288, 290)]);
    }
}
