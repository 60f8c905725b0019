//! Training and evaluation benchmark: `cargo bench --bench train`.
//!
//! Builds the sample catalog of real footage (as scripts/demo.sh does),
//! decodes it with the face stage, reads its eye and face crops, then prints
//! in one run: training crops/s of the full ResNet-18 (width 64, batch 16,
//! Adam, augmentation on) on burn's flex CPU backend for each model kind, and
//! inference crops/s of the exported ONNX model through ONNX Runtime, in the
//! form `facereel train` writes and as trained. The same network trains and
//! evaluates in PyTorch on the CPU in the same run, as the reference, in rounds that alternate with burn's (benches/torch_resnet.py, in the venv scripts/torch-venv.sh
//! makes once: about 5 GB from PyPI; `FACEREEL_BENCH_NO_TORCH=1` skips it).

use facereel::catalog::Catalog;
use facereel::dataset::kind::ModelKind;
use facereel::dataset::memory::{from_catalog, Selection};
use facereel::dataset::Options;
use facereel::models::infer::{Classifier, KIND_KEY};
use facereel::train::fit::{throughput, TrainConfig};
use facereel::train::net::{BlinkPair, NetShape, ResNet18};
use facereel::train::onnx::{export_as, Exportable, Form};
use std::collections::HashMap;
use std::time::Instant;

mod common;

use common::{median, run, sample_catalog};
const EPOCH: f64 = 17_000.0;

/// Timed rounds per side. The rounds alternate (burn, PyTorch, burn, ...)
/// and each side keeps its best: the machines' speed drifts by 20-30%
/// within minutes, and a ratio of two measurements taken minutes apart
/// would carry that drift.
const ROUNDS: usize = 3;

/// What benches/torch_resnet.py prints under `key` per model kind, run
/// with `args`, or why there is nothing.
fn torch_figures(args: &[String], key: &str) -> Result<HashMap<String, f64>, String> {
    let out = common::torch_script("torch_resnet.py", args)?;
    let mut rates = HashMap::new();
    for line in out.lines() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
        if let (Some(k), Some(r)) = (v["kind"].as_str(), v[key].as_f64()) {
            rates.insert(k.to_string(), r);
        }
    }
    Ok(rates)
}

/// PyTorch's training crops/s per model kind over one timed round.
fn torch_rates(steps: usize, threads: usize) -> Result<HashMap<String, f64>, String> {
    let args = [steps.to_string(), threads.to_string(), "1".to_string()];
    torch_figures(&args, "crops_per_s")
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let db = sample_catalog(dir.path(), Some(&["--no-iris"]));
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let steps: usize = std::env::var("FACEREEL_BENCH_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    println!("facereel train/eval benchmark ({cores} cores; full ResNet-18, width 64, batch 16)");
    println!();
    let mut sets = Vec::new();
    for kind in [ModelKind::Blink, ModelKind::Special] {
        if kind == ModelKind::Special {
            // No puff or sneer footage exists here: for speed alone, the
            // clips are relabelled so their face crops have targets.
            run(&db, &["label", "1", "sneer"]);
            run(&db, &["label", "2", "puff"]);
            run(&db, &["label", "3", "puff"]);
        }
        let cat = Catalog::open(&db).unwrap();
        let set = from_catalog(
            &cat,
            kind,
            &Options::default(),
            &Selection::default(),
            &mut |_, _| {},
        )
        .unwrap();
        sets.push((kind, set));
    }
    // The crops of each kind, as `throughput` takes them.
    let samples: Vec<Vec<_>> = sets
        .iter()
        .map(|(_, s)| s.samples.iter().collect())
        .collect();
    // Rounds alternate between burn (both kinds) and PyTorch (both kinds,
    // on the same shapes, with the machine to itself).
    let mut best = [0f64; 2];
    let mut torch: Result<HashMap<String, f64>, String> = Ok(HashMap::new());
    // Each round's ratio of the two sides, run back to back: a second
    // estimate beside the ratio of the bests, less exposed to a fast
    // spell that only one side's best caught.
    let mut paired: [Vec<f64>; 2] = Default::default();
    for _ in 0..ROUNDS {
        let mut ours = [0f64; 2];
        for (i, (kind, _)) in sets.iter().enumerate() {
            ours[i] = throughput(&TrainConfig::paper(*kind), &samples[i], steps).unwrap();
            best[i] = best[i].max(ours[i]);
        }
        if let Ok(so_far) = &mut torch {
            match torch_rates(steps, cores) {
                Ok(round) => {
                    for (i, (kind, _)) in sets.iter().enumerate() {
                        if let Some(r) = round.get(kind.name()) {
                            paired[i].push(ours[i] / r);
                        }
                    }
                    for (k, r) in round {
                        let b = so_far.entry(k).or_insert(0.0);
                        *b = b.max(r);
                    }
                }
                Err(why) => torch = Err(why),
            }
        }
    }
    // Batch 16 keeps every kernel small; a larger batch shows what that costs.
    let mut burn_rates = Vec::new();
    let mut round_ratios = Vec::new();
    for (i, (kind, _)) in sets.iter().enumerate() {
        if !paired[i].is_empty() {
            let each: Vec<String> = paired[i].iter().map(|r| format!("{r:.2}x")).collect();
            round_ratios.push(format!(
                "{}: {} (median {:.2}x)",
                kind.name(),
                each.join(", "),
                median(paired[i].clone())
            ));
        }
        let big = TrainConfig {
            batch: 64,
            ..TrainConfig::paper(*kind)
        };
        let rate64 = (0..ROUNDS)
            .map(|_| throughput(&big, &samples[i], steps.div_ceil(4)).unwrap())
            .fold(0.0, f64::max);
        burn_rates.push((*kind, best[i], rate64));
    }
    println!(
        "{:<34} {:>10} {:>10} {:>8} {:>20}",
        "", "burn", "PyTorch", "ratio", "17,000-crop epoch"
    );
    for (kind, rate, rate64) in burn_rates {
        let what = match kind {
            ModelKind::Blink => "train blink (1x16x40 eye crops)",
            ModelKind::Special => "train special (3x128x128 faces)",
        };
        let (reference, ratio) = match torch.as_ref().ok().and_then(|t| t.get(kind.name())) {
            Some(t) => (format!("{t:.1}"), format!("{:.2}x", rate / t)),
            None => ("-".to_string(), "-".to_string()),
        };
        println!(
            "{what:<34} {rate:>10.1} {reference:>10} {ratio:>8} {:>16.1} min   (crops/s, batch 16, best of {ROUNDS} x {steps} batches)",
            EPOCH / rate / 60.0
        );
        println!(
            "{:<34} {rate64:>10.1} {:>10} {:>8} {:>16.1} min   (batch 64, not the paper's)",
            format!("  {} at batch 64", kind.name()),
            "",
            "",
            EPOCH / rate64 / 60.0
        );
    }
    match &torch {
        Ok(t) if !t.is_empty() => println!(
            "(PyTorch 2.15 on the CPU, {cores} threads, the same network, Adam and batch: benches/torch_resnet.py)"
        ),
        Ok(_) => println!("(PyTorch printed no figures)"),
        Err(why) => println!("(PyTorch: {why})"),
    }
    if !round_ratios.is_empty() {
        println!(
            "(ratio of each round, the two sides back to back: {})",
            round_ratios.join("; ")
        );
    }
    println!();
    eval_through_ort(&db, dir.path(), cores);
}

/// Seconds per timed evaluation round.
const EVAL_SECONDS: f64 = 2.0;

/// Crops/s of `model` over `frames` frames of `pixels`, over one round.
fn ort_rate(model: &mut Classifier, pixels: &[u8], frames: usize) -> f64 {
    model.predict(pixels, frames).unwrap();
    let mut n = 0usize;
    let t = Instant::now();
    while t.elapsed().as_secs_f64() < EVAL_SECONDS {
        model.predict(pixels, frames).unwrap();
        n += frames;
    }
    let crops = if model.kind == ModelKind::Blink { 2 } else { 1 };
    (crops * n) as f64 / t.elapsed().as_secs_f64()
}

/// PyTorch's evaluation crops/s per model kind over one round.
fn torch_eval_rates(threads: usize) -> Result<HashMap<String, f64>, String> {
    let args = ["eval".to_string(), threads.to_string(), "1".to_string()];
    torch_figures(&args, "eval_crops_per_s")
}

/// Evaluation crops/s of the exported model through ONNX Runtime, in the
/// form `facereel train` writes and as trained, beside PyTorch's inference
/// on the same batches, in alternating rounds.
fn eval_through_ort(db: &std::path::Path, dir: &std::path::Path, cores: usize) {
    use burn::module::Module;
    // (kind, model files of both forms, 64 frames of real crops)
    let mut cases = Vec::new();
    for kind in [ModelKind::Blink, ModelKind::Special] {
        let device = burn::tensor::Device::flex();
        let (channels, outputs) = match kind {
            ModelKind::Blink => (1, 1),
            ModelKind::Special => (3, 2),
        };
        let shape = NetShape {
            channels,
            outputs,
            width: 64,
        };
        let net = ResNet18::new(shape, &device).valid();
        let props = [(KIND_KEY.to_string(), kind.name().to_string())];
        let paths = [Form::Inference, Form::AsTrained].map(|form| {
            let bytes = match kind {
                ModelKind::Blink => {
                    let pair = BlinkPair { eye: net.clone() };
                    export_as(Exportable::Blink(&pair), kind, &props, form)
                }
                ModelKind::Special => export_as(Exportable::Special(&net), kind, &props, form),
            }
            .unwrap();
            let path = dir.join(format!("{kind}-{form:?}.onnx"));
            std::fs::write(&path, &bytes).unwrap();
            path
        });
        let labels: [&str; 3] = match kind {
            ModelKind::Blink => ["closed", "open", "open"],
            ModelKind::Special => ["sneer", "puff", "puff"],
        };
        for (clip, label) in ["1", "2", "3"].iter().zip(labels) {
            run(db, &["label", clip, label]);
        }
        let cat = Catalog::open(db).unwrap();
        let set = from_catalog(
            &cat,
            kind,
            &Options::default(),
            &Selection::default(),
            &mut |_, _| {},
        )
        .unwrap();
        let frames = 64.min(set.samples.len());
        let pixels: Vec<u8> = set.samples[..frames]
            .iter()
            .flat_map(|s| s.pixels.iter().copied())
            .collect();
        cases.push((kind, paths, pixels, frames));
    }
    println!(
        "{:<38} {:>8} {:>12} {:>9} {:>12} {:>12}",
        "", "ort", "as trained", "PyTorch", "ort/trained", "ort/PyTorch"
    );
    let mut torch_note = None;
    for threads in [1, cores] {
        // best crops/s per case: [ort, ort as trained, PyTorch]
        let mut best = vec![[0f64; 3]; cases.len()];
        let mut torch: Result<(), String> = Ok(());
        for _ in 0..ROUNDS {
            for (i, (kind, paths, pixels, frames)) in cases.iter().enumerate() {
                for (form, path) in paths.iter().enumerate() {
                    let mut model = Classifier::load(path, Some(*kind), threads).unwrap();
                    best[i][form] = best[i][form].max(ort_rate(&mut model, pixels, *frames));
                }
            }
            if torch.is_ok() {
                match torch_eval_rates(threads) {
                    Ok(rates) => {
                        for (i, (kind, ..)) in cases.iter().enumerate() {
                            let r = rates.get(kind.name()).copied().unwrap_or(0.0);
                            best[i][2] = best[i][2].max(r);
                        }
                    }
                    Err(why) => torch = Err(why),
                }
            }
        }
        for (i, (kind, ..)) in cases.iter().enumerate() {
            let unit = match kind {
                ModelKind::Blink => "eye crops/s",
                ModelKind::Special => "face crops/s",
            };
            let what = format!(
                "eval {kind}, {threads} thread{} ({unit})",
                if threads == 1 { "" } else { "s" }
            );
            let [ort, trained, py] = best[i];
            let (py, vs_py) = if py > 0.0 {
                (format!("{py:.0}"), format!("{:.2}x", ort / py))
            } else {
                ("-".to_string(), "-".to_string())
            };
            println!(
                "{what:<38} {ort:>8.0} {trained:>12.0} {py:>9} {:>12} {vs_py:>12}",
                format!("{:.2}x", ort / trained)
            );
        }
        if let Err(why) = torch {
            torch_note = Some(why);
        }
    }
    println!(
        "(batch 64 frames: 128 eye crops or 64 faces; best of {ROUNDS} rounds of {EVAL_SECONDS} s, alternating; ort: the form `facereel train` writes; as trained: one Conv per convolution; PyTorch: the same network in eval mode, benches/torch_resnet.py)"
    );
    if let Some(why) = torch_note {
        println!("(PyTorch: {why})");
    }
}
