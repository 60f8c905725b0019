#![cfg(feature = "train")]
//! Training, exporting and evaluating the classifiers on real footage:
//! py-feat's WolfgangLanger_Pexels.mp4 cut into six closed-eye and six
//! open-eye stretches, one of each per actor (a1..a6) so the actor-disjoint
//! splits have closed and open eyes on every side, plus single_face.mp4 as
//! an open-eyed second face (bo). The test split's frames
//! are never trained on (other stretches of the video; only one person in
//! this footage closes their eyes, so "never seen" here means other frames,
//! not another person).
//!
//! A small blink network (width 8, a few epochs) is trained through the real
//! binary; its accuracy on the test split must be far above chance; the
//! stored evaluation is recomputed from the stored per-frame predictions
//! with plain SQL and independent code; burn and ONNX Runtime agree on the
//! same real crops; a killed run resumes to the same result; bad models are
//! refused with clear errors.

use crate::common;

use common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const TRAIN_FLAGS: &[&str] = &[
    "--width",
    "8",
    "--epochs",
    "5",
    "--lr",
    "1e-3",
    "--lr-halve-every",
    "0",
    "--patience",
    "0",
    "--seed",
    "5",
];

fn catalog() -> &'static Env {
    static CAT: OnceLock<Env> = OnceLock::new();
    CAT.get_or_init(|| {
        let env = Env::new();
        let w = real("WolfgangLanger_Pexels.mp4");
        let s = real("single_face.mp4");
        let (w, s) = (w.to_str().unwrap(), s.to_str().unwrap());
        // Closed 1.0-5.8 s and open 6.5-17.9 s, in 0.8 s and 1.9 s stretches.
        for i in 0..6 {
            let actor = format!("a{}", i + 1);
            env.ok(&["actor", "add", &actor]);
            let t = |start: f64, len: f64, k: usize| format!("{:.1}", start + len * k as f64);
            env.import_segment(w, &actor, "closed", &t(1.0, 0.8, i), &t(1.0, 0.8, i + 1));
            env.import_segment(w, &actor, "open", &t(6.5, 1.9, i), &t(6.5, 1.9, i + 1));
        }
        env.import_take(s, "bo", "open");
        let out = env.json(&["decode", "--workers", "2", "--no-iris"]);
        assert_eq!(out["errors"].as_array().unwrap().len(), 0, "{out}");
        env
    })
}

/// The blink model trained once for the tests that read it.
fn trained() -> &'static (PathBuf, Value) {
    static M: OnceLock<(PathBuf, Value)> = OnceLock::new();
    M.get_or_init(|| {
        let env = catalog();
        let model = env.path("blink.onnx");
        let mut args = vec!["train", "blink", "--out", model.to_str().unwrap(), "--json"];
        args.extend_from_slice(TRAIN_FLAGS);
        let summary: Value = serde_json::from_str(&env.ok(&args)).unwrap();
        (model, summary)
    })
}

fn output<'a>(metrics: &'a Value, name: &str) -> &'a Value {
    metrics["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["output"] == name)
        .unwrap()
}

#[test]
fn real_footage_blink_model_is_accurate_on_frames_it_never_saw() {
    let env = catalog();
    let (model, summary) = trained();
    assert_eq!(summary["kind"], "blink");
    assert_eq!(summary["epochs_run"], 5);
    assert!(summary["parity_max_abs_diff"].as_f64().unwrap() <= 1e-4);
    let h = summary["history"].as_array().unwrap();
    assert!(
        h.last().unwrap()["train_loss"].as_f64().unwrap() < h[0]["train_loss"].as_f64().unwrap(),
        "training loss did not fall: {h:?}"
    );
    let eval = env.json(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--split",
        "test",
    ]);
    let m = &eval["metrics"];
    assert!(m["frames"].as_u64().unwrap() >= 40, "{}", m["frames"]);
    for o in ["blink_left", "blink_right"] {
        let om = output(m, o);
        // Both states are in the test split, so chance is about 0.5.
        assert!(
            om["tp"].as_u64().unwrap() + om["fn"].as_u64().unwrap() > 10,
            "{om}"
        );
        assert!(
            om["tn"].as_u64().unwrap() + om["fp"].as_u64().unwrap() > 10,
            "{om}"
        );
        let acc = om["accuracy"].as_f64().unwrap();
        assert!(acc >= 0.85, "{o} accuracy {acc} on unseen frames: {om}");
        assert!(om["roc_auc"].as_f64().unwrap() >= 0.9, "{om}");
    }
    // The table form prints the same run's numbers.
    let text = env.ok(&["eval", "--model", model.to_str().unwrap(), "--no-store"]);
    assert!(
        text.contains("blink_left") && text.contains("label \\ predicted"),
        "{text}"
    );
}

/// MAE, accuracy, precision, recall, F1, AUC (by counting pairs), the
/// confusion matrix and the per-actor MAE, straight from the stored rows.
#[test]
fn real_footage_eval_numbers_recompute_from_stored_predictions() {
    let env = catalog();
    let (model, _) = trained();
    let eval = env.json(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--split",
        "test",
    ]);
    let run = eval["run_id"].as_i64().unwrap();
    let conn = rusqlite::Connection::open(env.db()).unwrap();
    let (stored, split, sha): (String, String, String) = conn
        .query_row(
            "SELECT metrics, split, model_sha256 FROM eval_runs WHERE id = ?1",
            [run],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
        )
        .unwrap();
    let stored: Value = serde_json::from_str(&stored).unwrap();
    assert_eq!(stored, eval["metrics"]);
    assert_eq!(split, "test");
    assert_eq!(sha, eval["sha256"].as_str().unwrap());
    let threshold = stored["threshold"].as_f64().unwrap();
    type Row = (i64, i64, String, String, String, Option<f64>, f64);
    let mut st = conn
        .prepare(
            "SELECT clip_id, frame, actor, label, output, target, prediction
             FROM eval_predictions WHERE run_id = ?1",
        )
        .unwrap();
    let rows: Vec<Row> = st
        .query_map([run], |r| {
            Ok((
                r.get(0)?,
                r.get(1)?,
                r.get(2)?,
                r.get(3)?,
                r.get(4)?,
                r.get(5)?,
                r.get(6)?,
            ))
        })
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(rows.len() as u64, 2 * stored["frames"].as_u64().unwrap());
    let close = |a: f64, b: &Value, what: &str| {
        let b = b.as_f64().unwrap_or_else(|| panic!("{what} missing"));
        assert!((a - b).abs() < 1e-9, "{what}: recomputed {a}, stored {b}");
    };
    for o in ["blink_left", "blink_right"] {
        let r: Vec<&Row> = rows.iter().filter(|r| r.4 == o && r.5.is_some()).collect();
        let mae = r.iter().map(|r| (r.6 - r.5.unwrap()).abs()).sum::<f64>() / r.len() as f64;
        let om = output(&stored, o);
        close(mae, &om["mae"], "mae");
        let bin: Vec<(bool, f64)> = r
            .iter()
            .filter(|r| r.5 == Some(0.0) || r.5 == Some(1.0))
            .map(|r| (r.5 == Some(1.0), r.6))
            .collect();
        let count = |t: bool, p: bool| {
            bin.iter()
                .filter(|(truth, y)| *truth == t && (*y >= threshold) == p)
                .count() as f64
        };
        let (tp, fp, tn, fn_) = (
            count(true, true),
            count(false, true),
            count(false, false),
            count(true, false),
        );
        close(
            (tp + tn) / (tp + tn + fp + fn_),
            &om["accuracy"],
            "accuracy",
        );
        let (p, rc) = (tp / (tp + fp), tp / (tp + fn_));
        close(p, &om["precision"], "precision");
        close(rc, &om["recall"], "recall");
        close(2.0 * p * rc / (p + rc), &om["f1"], "f1");
        let (mut wins, mut pairs) = (0.0, 0.0);
        for (t1, y1) in &bin {
            for (t0, y0) in &bin {
                if *t1 && !*t0 {
                    pairs += 1.0;
                    wins += if y1 > y0 {
                        1.0
                    } else if y1 == y0 {
                        0.5
                    } else {
                        0.0
                    };
                }
            }
        }
        close(wins / pairs, &om["roc_auc"], "roc_auc");
        // Per actor, MAE of this output.
        for a in stored["per_actor"].as_array().unwrap() {
            let name = a["actor"].as_str().unwrap();
            let ar: Vec<&&Row> = r.iter().filter(|r| r.2 == name).collect();
            let mae = ar.iter().map(|r| (r.6 - r.5.unwrap()).abs()).sum::<f64>() / ar.len() as f64;
            let aom = a["outputs"]
                .as_array()
                .unwrap()
                .iter()
                .find(|x| x["output"] == o)
                .unwrap();
            close(mae, &aom["mae"], "per-actor mae");
        }
    }
    // Confusion: label x predicted state from both outputs of each frame.
    let mut frames: std::collections::BTreeMap<(i64, i64), (String, [f64; 2])> = Default::default();
    for r in &rows {
        let e = frames.entry((r.0, r.1)).or_insert((r.3.clone(), [0.0; 2]));
        e.1[usize::from(r.4 == "blink_right")] = r.6;
    }
    let labels: Vec<&str> = stored["confusion"]["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let states: Vec<&str> = stored["confusion"]["states"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(states, ["open", "closed", "wink:left", "wink:right"]);
    for (i, l) in labels.iter().enumerate() {
        for (j, s) in states.iter().enumerate() {
            let n = frames
                .values()
                .filter(|(label, p)| {
                    let (a, b) = (p[0] >= threshold, p[1] >= threshold);
                    let st = match (a, b) {
                        (false, false) => "open",
                        (true, true) => "closed",
                        (true, false) => "wink:left",
                        (false, true) => "wink:right",
                    };
                    label == l && st == *s
                })
                .count() as u64;
            assert_eq!(
                stored["confusion"]["counts"][i][j].as_u64().unwrap(),
                n,
                "{l} x {s}"
            );
        }
    }
    // The library listing the TUI reads sees the run.
    let cat = facereel::catalog::Catalog::open(&env.db()).unwrap();
    let runs = cat.list_eval_runs(Some(&sha), 10).unwrap();
    assert!(runs.iter().any(|r| r.id == run && r.kind == "blink"));
}

#[test]
fn real_footage_burn_and_onnx_runtime_agree_on_the_same_crops() {
    use facereel::dataset::kind::ModelKind;
    use facereel::dataset::memory::{from_catalog, Selection};
    use facereel::models::infer::Classifier;
    let env = catalog();
    let (model, _) = trained();
    let ckpt = PathBuf::from(format!("{}.ckpt", model.display()));
    // A fresh network loaded from the checkpoint: export never touched it.
    let (config, net) = facereel::train::fit::load_best(&ckpt).unwrap();
    assert_eq!(config.width, 8);
    let cat = facereel::catalog::Catalog::open(&env.db()).unwrap();
    let set = from_catalog(
        &cat,
        ModelKind::Blink,
        &facereel::dataset::Options::default(),
        &Selection {
            splits: vec![1, 2],
            clip: None,
        },
        &mut |_, _| {},
    )
    .unwrap();
    let samples: Vec<_> = set.samples.iter().collect();
    assert!(samples.len() >= 40);
    let burn = facereel::train::fit::predict_frames(&net, ModelKind::Blink, &samples, 16);
    let mut ort = Classifier::load(model, None, 2).unwrap();
    let pixels: Vec<u8> = samples
        .iter()
        .flat_map(|s| s.pixels.iter().copied())
        .collect();
    let onnx = ort.predict(&pixels, samples.len()).unwrap();
    let mut worst = 0f32;
    for (b, o) in burn.iter().zip(&onnx) {
        for (x, y) in b.pred.iter().zip(o) {
            worst = worst.max((x - y).abs());
        }
    }
    assert!(worst <= 1e-4, "burn and ort differ by {worst}");
    // And the outputs are not all the same (a dead network would agree too).
    let spread = onnx.iter().map(|p| p[0]).fold(f32::MIN, f32::max)
        - onnx.iter().map(|p| p[0]).fold(f32::MAX, f32::min);
    assert!(spread > 0.3, "outputs barely vary: {spread}");
}

#[test]
#[cfg_attr(
    not(feature = "fault-hooks"),
    ignore = "needs the fault hooks: cargo test --features fault-hooks"
)]
fn real_footage_killed_training_resumes_to_the_same_result() {
    let env = catalog();
    let (_, summary) = trained();
    let per_epoch = (summary["train_items"].as_u64().unwrap() as f64 / 16.0).ceil() as u64;
    let model = env.path("resumed.onnx");
    let mut args = vec!["train", "blink", "--out", model.to_str().unwrap(), "--json"];
    args.extend_from_slice(TRAIN_FLAGS);
    // Abort (no cleanup, as kill -9) half-way through the second epoch.
    let o = env
        .cmd(&args)
        .env(
            "FACEREEL_TRAIN_ABORT_AFTER_BATCHES",
            (per_epoch + per_epoch / 2).to_string(),
        )
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(!model.exists(), "a killed run must not leave a model");
    let state: Value = serde_json::from_slice(
        &std::fs::read(Path::new(&format!("{}.ckpt", model.display())).join("state.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(state["epochs_done"], 1);
    // Without --resume the checkpoint is refused, not overwritten.
    let o = env.run(&args);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    args.push("--resume");
    let resumed: Value = serde_json::from_str(&env.ok(&args)).unwrap();
    assert_eq!(resumed["resumed_from"], 1);
    let a = summary["history"].as_array().unwrap();
    let b = resumed["history"].as_array().unwrap();
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        for k in ["train_loss", "val_loss"] {
            let (x, y) = (x[k].as_f64().unwrap(), y[k].as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-4 * x.abs().max(1e-3),
                "{k}: {x} uninterrupted, {y} resumed"
            );
        }
    }
}

#[test]
fn bad_models_are_refused_with_expected_and_found() {
    let env = catalog();
    let (model, _) = trained();
    // Not ONNX at all.
    let text = env.path("notes.onnx");
    std::fs::write(&text, "not a model\n").unwrap();
    // A truncated real model.
    let bytes = std::fs::read(model).unwrap();
    let cut = env.path("cut.onnx");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    for bad in [&text, &cut] {
        for args in [
            vec!["models", "show", bad.to_str().unwrap()],
            vec!["eval", "--model", bad.to_str().unwrap()],
        ] {
            let o = env.run(&args);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
            assert!(err.contains("not a loadable ONNX model"), "{args:?}: {err}");
        }
    }
    // The blink model asked to be a special one, and a face-shaped model
    // labelled as a blink one: both name what was expected and found.
    let o = env.run(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--kind",
        "special",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("is a blink model"), "{err}");
    let wrong = env.path("wrong.onnx");
    facereel_wrong_shape_model(&wrong);
    let o = env.run(&["models", "show", wrong.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("expected inputs [Float32[-1, 2, 16, 40]]") && err.contains("128, 128"),
        "{err}"
    );
    // The listing shows every file, the bad ones refused, and exits 2.
    let dir = env.path("models");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(model, dir.join("blink.onnx")).unwrap();
    std::fs::copy(&wrong, dir.join("wrong.onnx")).unwrap();
    let o = env.run(&["models", "list", "--dir", dir.to_str().unwrap(), "--json"]);
    assert_eq!(o.status.code(), Some(2));
    let list: Value = serde_json::from_slice(&o.stdout).unwrap();
    let ok: Vec<bool> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["ok"].as_bool().unwrap())
        .collect();
    assert!(ok.contains(&true) && ok.contains(&false), "{list}");
    let good = list
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["ok"] == true)
        .unwrap();
    assert_eq!(good["kind"], "blink");
    assert_eq!(
        good["metadata"]["facereel.outputs"],
        serde_json::json!(["blink_left", "blink_right"])
    );
    assert_eq!(
        good["metadata"]["facereel.input"]["shape"],
        serde_json::json!([-1, 2, 16, 40])
    );
}

/// A puff/sneer-shaped network (3x128x128 input) whose metadata says blink.
fn facereel_wrong_shape_model(path: &Path) {
    use burn::module::Module;
    use facereel::dataset::kind::ModelKind;
    use facereel::train::net::{NetShape, ResNet18};
    use facereel::train::onnx::{export, Exportable};
    let net = ResNet18::new(
        NetShape {
            channels: 3,
            outputs: 2,
            width: 2,
        },
        &burn::tensor::Device::flex(),
    )
    .valid();
    let bytes = export(
        Exportable::Special(&net),
        ModelKind::Special,
        &[("facereel.kind".into(), "blink".into())],
    )
    .unwrap();
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn real_footage_trains_and_evaluates_from_an_export_folder() {
    use sha2::{Digest, Sha256};
    let env = catalog();
    let ds = env.path("ds-blink");
    env.ok(&["export", "--out", ds.to_str().unwrap(), "--kind", "blink"]);
    let model = env.path("from-export.onnx");
    // Without an int8 copy, one left beside the model by an earlier run goes.
    let stale = env.path("from-export.int8.onnx");
    std::fs::write(&stale, b"an int8 model of an earlier run").unwrap();
    let summary: Value = serde_json::from_str(&env.ok(&[
        "train",
        "blink",
        "--from-export",
        ds.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
        "--width",
        "4",
        "--epochs",
        "1",
        "--no-int8",
        "--json",
    ]))
    .unwrap();
    assert!(summary["int8"].is_null(), "{}", summary["int8"]);
    assert_eq!(summary["stale_int8_removed"], stale.to_str().unwrap());
    assert!(!stale.exists());
    let manifest = std::fs::read(ds.join("dataset.json")).unwrap();
    let want: String = Sha256::digest(&manifest)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(summary["dataset"]["dataset_hash"], want.as_str());
    assert_eq!(summary["dataset"]["source"], "export");
    let show = env.json(&["models", "show", model.to_str().unwrap()]);
    assert_eq!(show["metadata"]["facereel.dataset_hash"], want.as_str());
    let labels = facereel::labels::LabelSet::default_set().unwrap().hash();
    assert_eq!(show["metadata"]["facereel.label_set_hash"], labels.as_str());
    let eval = env.json(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--from-export",
        ds.to_str().unwrap(),
        "--no-store",
    ]);
    assert!(eval["run_id"].is_null());
    assert!(eval["metrics"]["frames"].as_u64().unwrap() > 0);
    assert_eq!(eval["dataset"]["dataset_hash"], want.as_str());
    // The manifest-only count (which picks train's closing hint) agrees with the frames
    // an evaluation of each split reads from the PNGs.
    let per_split = facereel::dataset::memory::export_frames_per_split(
        &ds,
        facereel::dataset::kind::ModelKind::Blink,
    )
    .unwrap();
    for (i, split) in ["train", "validation", "test"].iter().enumerate() {
        let e = env.json(&[
            "eval",
            "--model",
            model.to_str().unwrap(),
            "--from-export",
            ds.to_str().unwrap(),
            "--split",
            split,
            "--no-store",
        ]);
        assert_eq!(
            e["metrics"]["frames"].as_u64().unwrap() as usize,
            per_split[i],
            "{split}"
        );
        assert!(per_split[i] > 0, "{split} is empty in the test catalog");
    }
}

/// No puff or sneer footage exists here: the closed and open stretches are
/// relabelled sneer and puff only to drive the face-crop path (3x128x128 in,
/// puff and sneer out) end to end; nothing is claimed about accuracy.
#[test]
fn real_footage_special_model_path_runs_end_to_end_on_relabelled_clips() {
    let src = catalog();
    let env = Env {
        dir: tempfile::tempdir().unwrap(),
    };
    std::fs::copy(src.db(), env.db()).unwrap();
    let clips = env.json(&["clips"]);
    for c in clips.as_array().unwrap() {
        let id = c["id"].to_string();
        let label = if c["label"] == "closed" {
            "sneer"
        } else {
            "puff"
        };
        env.ok(&["label", &id, label]);
    }
    let model = env.path("special.onnx");
    // An int8 copy from an earlier model is replaced or removed, never kept.
    let stale = env.path("special.int8.onnx");
    std::fs::write(&stale, b"an int8 model of an earlier run").unwrap();
    let summary: Value = serde_json::from_str(&env.ok(&[
        "train",
        "special",
        "--out",
        model.to_str().unwrap(),
        "--width",
        "4",
        "--epochs",
        "1",
        "--json",
    ]))
    .unwrap();
    assert_eq!(summary["kind"], "special");
    assert!(summary["parity_max_abs_diff"].as_f64().unwrap() <= 1e-4);
    let q = &summary["int8"];
    if q["model"].is_null() {
        assert!(!stale.exists(), "{q}");
        assert!(
            q["refused"].as_str().unwrap().contains("earlier run"),
            "{q}"
        );
    } else {
        let show = env.json(&["models", "show", stale.to_str().unwrap()]);
        assert_eq!(show["metadata"]["facereel.precision"], "int8", "{q}");
    }
    let show = env.json(&["models", "show", model.to_str().unwrap()]);
    assert_eq!(show["kind"], "special");
    assert_eq!(
        show["metadata"]["facereel.outputs"],
        serde_json::json!(["puff", "sneer"])
    );
    assert_eq!(
        show["metadata"]["facereel.input"]["shape"],
        serde_json::json!([-1, 3, 128, 128])
    );
    let eval = env.json(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--split",
        "test",
    ]);
    let m = &eval["metrics"];
    assert_eq!(
        m["confusion"]["states"],
        serde_json::json!(["neither", "puff", "sneer", "puff+sneer"])
    );
    for o in m["outputs"].as_array().unwrap() {
        let mae = o["mae"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&mae), "{o}");
    }
}

#[test]
fn real_footage_trained_blink_model_runs_in_retarget() {
    let env = catalog();
    let (model, _) = trained();
    let blink = |clip: &str| -> Vec<f64> {
        env.ok(&[
            "retarget",
            clip,
            "--ema",
            "1",
            "--blink-model",
            model.to_str().unwrap(),
        ])
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|r| r["face"] == true)
        .map(|r| {
            assert_eq!(r["blink_source"], "fused", "{r}");
            (r["weights"]["eyeBlinkLeft"].as_f64().unwrap()
                + r["weights"]["eyeBlinkRight"].as_f64().unwrap())
                / 2.0
        })
        .collect()
    };
    // Clip 1 is a1's closed stretch, clip 2 its open one.
    let (closed, open) = (median(blink("1")), median(blink("2")));
    assert!(closed > 0.7, "closed eyes read {closed}");
    assert!(open < 0.3, "open eyes read {open}");
    let o = env.run(&[
        "retarget",
        "1",
        "--blink-model",
        env.path("missing.onnx").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.onnx"));
}

/// `train` writes an int8 copy beside the model (`blink.int8.onnx`),
/// calibrated on training frames and compared with the float model on the
/// validation ones; on frames of the test split neither saw, it keeps the
/// float model's accuracy, and retargeting with it keeps the blink weights.
#[test]
fn real_footage_the_int8_copy_keeps_the_float_models_decisions() {
    let env = catalog();
    let (model, summary) = trained();
    let q = &summary["int8"];
    let path = q["model"]
        .as_str()
        .unwrap_or_else(|| panic!("no int8 copy: {q}"));
    assert_eq!(Path::new(path), model.with_extension("int8.onnx"));
    assert_eq!(q["parity_split"], "validation", "{q}");
    assert!(q["calibration_frames"].as_u64().unwrap() >= 100, "{q}");
    assert!(q["parity_frames"].as_u64().unwrap() >= 40, "{q}");
    assert!(q["agreement"].as_f64().unwrap() >= 0.98, "{q}");
    assert!(q["mean_abs_diff"].as_f64().unwrap() <= 0.02, "{q}");
    let show = env.json(&["models", "show", path]);
    assert_eq!(show["kind"], "blink");
    assert_eq!(show["metadata"]["facereel.precision"], "int8");
    assert_eq!(
        show["metadata"]["facereel.int8"]["float_sha256"],
        summary["sha256"]
    );
    let accuracy = |m: &str| -> Vec<f64> {
        let e = env.json(&["eval", "--model", m, "--split", "test", "--no-store"]);
        ["blink_left", "blink_right"]
            .iter()
            .map(|o| output(&e["metrics"], o)["accuracy"].as_f64().unwrap())
            .collect()
    };
    let (f, i) = (accuracy(model.to_str().unwrap()), accuracy(path));
    for (a, b) in f.iter().zip(&i) {
        assert!((a - b).abs() <= 0.05, "float {f:?}, int8 {i:?}");
        assert!(*b >= 0.85, "int8 {i:?}");
    }
    let blink = |m: &str| -> Vec<f64> {
        rows_of(&env.ok(&["retarget", "1", "--ema", "1", "--blink-model", m]))
            .iter()
            .filter(|r| r["face"] == true)
            .map(|r| r["weights"]["eyeBlinkLeft"].as_f64().unwrap())
            .collect()
    };
    let (f, i) = (blink(model.to_str().unwrap()), blink(path));
    assert_eq!(f.len(), i.len());
    let mean = f.iter().zip(&i).map(|(a, b)| (a - b).abs()).sum::<f64>() / f.len() as f64;
    assert!(
        mean <= 0.03,
        "int8 blink weights {mean} from the float model's on average"
    );
}

/// The classifiers take the crops of several frames per call (`--batch`,
/// default 16); the weights are those of one frame at a time, on a
/// catalogued clip and on a video file of 72 frames (neither a multiple of
/// the batch, so the last call is short). On the video file they are also
/// those of two face-stage workers: with a model, the default leaves a core
/// to the classifiers' thread, so on two cores it runs one. And they are the
/// weights of the same file catalogued, whose crops the export's crop pass
/// cuts from whole pictures, where the video's workers cut them from the part
/// of the frame their reads need.
#[test]
fn real_footage_classifier_batches_give_the_frame_by_frame_weights() {
    let env = catalog();
    let (model, _) = trained();
    let video = real("single_face.mp4");
    let rows = |target: &str, batch: &str, extra: &[&str]| -> Vec<Value> {
        let mut args = vec!["retarget", target, "--ema", "1", "--no-iris"];
        args.extend(["--blink-model", model.to_str().unwrap(), "--batch", batch]);
        args.extend_from_slice(extra);
        rows_of(&env.ok(&args))
    };
    // Clip 1 is a1's closed stretch: 24 frames, so --batch 16 cuts it 16 + 8.
    let video = video.to_str().unwrap();
    for target in ["1", video] {
        let one = rows(target, "1", &[]);
        assert!(
            one.iter().filter(|r| r["face"] == true).count() >= 20,
            "{target}"
        );
        let mut runs = vec![("--batch 5", rows(target, "5", &[]))];
        runs.push(("--batch 16", rows(target, "16", &[])));
        if target == video {
            runs.push(("--workers 2", rows(target, "16", &["--workers", "2"])));
        }
        for (what, many) in runs {
            assert_eq!(many.len(), one.len(), "{target} {what}");
            for (a, b) in one.iter().zip(&many) {
                assert_eq!(a["frame"], b["frame"]);
                assert_eq!(a["blink_source"], b["blink_source"]);
                let (wa, wb) = (
                    a["weights"].as_object().unwrap(),
                    b["weights"].as_object().unwrap(),
                );
                assert_eq!(wa.len(), wb.len());
                for (k, v) in wa {
                    let d = (v.as_f64().unwrap() - wb[k].as_f64().unwrap()).abs();
                    assert!(d < 1e-5, "{target} {what} frame {} {k}: {d}", a["frame"]);
                }
            }
        }
    }
    let clips: Vec<Value> = serde_json::from_str(&env.ok(&["clips", "--json"])).unwrap();
    let whole_file = clips
        .iter()
        .find(|c| {
            c["path"]
                .as_str()
                .is_some_and(|f| f.ends_with("single_face.mp4"))
        })
        .unwrap()["id"]
        .to_string();
    let without_source = |mut rows: Vec<Value>| {
        for r in &mut rows {
            r.as_object_mut().unwrap().remove("source");
        }
        rows
    };
    let catalogued = without_source(rows(&whole_file, "16", &[]));
    let direct = without_source(rows(video, "16", &[]));
    assert_eq!(catalogued.len(), direct.len());
    assert!(catalogued.iter().any(|r| r["blink_source"] != "geometric"));
    for (i, (c, v)) in catalogued.iter().zip(&direct).enumerate() {
        assert_eq!(c, v, "frame {i}: the catalogued clip and the video file");
    }
    let o = env.run(&[
        "retarget",
        "1",
        "--blink-model",
        model.to_str().unwrap(),
        "--batch",
        "0",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--batch"));
}

/// A trimmed clip retargets as its trim: the rows are the trim's frames, excluded ranges
/// inside it kept (they leave data sets, not the performance), and the classifiers'
/// outputs land on those frames, not on the clip's first ones.
#[test]
fn real_footage_a_trimmed_clip_retargets_the_frames_of_its_trim() {
    let env = Env::new();
    let (model, _) = trained();
    let w = real("WolfgangLanger_Pexels.mp4");
    env.import_segment(w.to_str().unwrap(), "ana", "closed", "1.0", "3.0");
    env.ok(&["decode", "--workers", "2", "--no-iris"]);
    env.ok(&["trim", "1", "--in", "12", "--out", "47"]);
    env.ok(&["exclude", "1", "20", "25", "--reason", "blink"]);
    let m = model.to_str().unwrap();
    let rows = rows_of(&env.ok(&["retarget", "1", "--blink-model", m, "--batch", "5"]));
    let frames: Vec<u64> = rows.iter().map(|r| r["frame"].as_u64().unwrap()).collect();
    assert_eq!(frames, (12..=47).collect::<Vec<u64>>());
    let time = rows[0]["time"].as_f64().unwrap();
    assert!((time - 12.0 / 30.0).abs() < 1e-6, "{time}");
    // Every frame with a face has the model's reading: the outputs follow the frames.
    let faces: Vec<&Value> = rows.iter().filter(|r| r["face"] == true).collect();
    assert!(faces.len() >= 30, "{} faces", faces.len());
    for r in &faces {
        assert_ne!(r["blink_source"], "geometric", "frame {}", r["frame"]);
    }
    // Written to a file (with the progress bar): the same 36 rows.
    let out = env.path("trimmed.jsonl");
    env.ok(&["retarget", "1", "--out", out.to_str().unwrap()]);
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 36);
    // A trim past the clip's last frame leaves nothing to retarget.
    env.ok(&["trim", "1", "--in", "500", "--out", "600"]);
    let o = env.run(&["retarget", "1"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("trim") && err.contains("facereel trim 1"),
        "{err}"
    );
}

#[test]
fn real_footage_training_killed_with_sigkill_resumes() {
    let env = catalog();
    let (_, summary) = trained();
    let model = env.path("sigkill.onnx");
    let state = PathBuf::from(format!("{}.ckpt", model.display())).join("state.json");
    let mut args = vec!["train", "blink", "--out", model.to_str().unwrap(), "--json"];
    args.extend_from_slice(TRAIN_FLAGS);
    let mut child = env
        .cmd(&args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait for the first epoch's checkpoint, then kill -9 during the next.
    let t = std::time::Instant::now();
    while !state.exists() {
        assert!(t.elapsed().as_secs() < 120, "no checkpoint appeared");
        assert!(
            child.try_wait().unwrap().is_none(),
            "training ended before the kill"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
    child.wait().unwrap();
    let done: Value = serde_json::from_slice(&std::fs::read(&state).unwrap()).unwrap();
    let done = done["epochs_done"].as_u64().unwrap();
    assert!(done < 5, "the kill came after the last epoch");
    args.push("--resume");
    let resumed: Value = serde_json::from_str(&env.ok(&args)).unwrap();
    assert_eq!(resumed["resumed_from"].as_u64(), Some(done));
    let a = summary["history"].as_array().unwrap();
    let b = resumed["history"].as_array().unwrap();
    for (x, y) in a.iter().zip(b) {
        let (x, y) = (
            x["val_loss"].as_f64().unwrap(),
            y["val_loss"].as_f64().unwrap(),
        );
        assert!(
            (x - y).abs() <= 1e-4 * x.abs().max(1e-3),
            "{x} uninterrupted, {y} resumed"
        );
    }
}

#[test]
fn real_footage_trained_blink_model_runs_on_a_video_file() {
    let env = catalog();
    let (model, _) = trained();
    let w = real("WolfgangLanger_Pexels.mp4");
    // Retarget the whole uncatalogued video: eyes closed 1.0-5.8 s, open 6.5-17.9 s.
    let rows: Vec<Value> = env
        .ok(&[
            "retarget",
            w.to_str().unwrap(),
            "--ema",
            "1",
            "--no-iris",
            "--blink-model",
            model.to_str().unwrap(),
        ])
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let blink = |from: f64, to: f64| {
        median(
            rows.iter()
                .filter(|r| r["face"] == true)
                .filter(|r| (from..to).contains(&r["time"].as_f64().unwrap()))
                .map(|r| {
                    assert_eq!(r["blink_source"], "fused");
                    r["weights"]["eyeBlinkLeft"].as_f64().unwrap()
                })
                .collect(),
        )
    };
    assert!(
        blink(1.5, 5.5) > 0.7,
        "closed eyes read {}",
        blink(1.5, 5.5)
    );
    assert!(
        blink(7.0, 17.5) < 0.3,
        "open eyes read {}",
        blink(7.0, 17.5)
    );
}

#[test]
fn real_footage_tui_models_view_shows_the_stored_evaluation() {
    use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
    use facereel::tui::{update::Msg, view, Driver};
    let env = catalog();
    let (model, _) = trained();
    let eval = env.json(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--split",
        "test",
    ]);
    let mut d = Driver::open(
        &env.db(),
        ratatui_image::picker::Picker::halfblocks(),
        false,
    )
    .unwrap();
    let key = |d: &mut Driver, c: char| {
        d.dispatch(Msg::Key(KeyEvent::new(
            KeyCode::Char(c),
            KeyModifiers::NONE,
        )))
    };
    key(&mut d, '4');
    let want = std::fs::canonicalize(model).unwrap();
    let n = d.app.data.models.len();
    for _ in 0..n {
        let m = &d.app.data.models[d.app.model_selected];
        if std::fs::canonicalize(&m.path).ok().as_ref() == Some(&want) {
            break;
        }
        key(&mut d, 'j');
    }
    let m = &d.app.data.models[d.app.model_selected];
    assert_eq!(m.kind, "blink", "{m:?}");
    assert_eq!(m.sha256.as_deref(), eval["sha256"].as_str());
    assert!(!d.app.model_runs().is_empty());
    let mut t = ratatui::Terminal::new(ratatui::backend::TestBackend::new(160, 48)).unwrap();
    t.draw(|f| view::draw(f, &mut d.app)).unwrap();
    let buf = t.backend().buffer();
    let text: String = (0..48)
        .map(|y| (0..160).map(|x| buf[(x, y)].symbol()).collect::<String>() + "\n")
        .collect();
    // The numbers on screen are the stored run's.
    let run = eval["run_id"].as_i64().unwrap();
    assert!(text.contains(&format!("run {run} ")), "{text}");
    for o in eval["metrics"]["outputs"].as_array().unwrap() {
        let acc = format!("{:.3}", o["accuracy"].as_f64().unwrap());
        let name = o["output"].as_str().unwrap();
        let line = text.lines().find(|l| l.contains(name)).unwrap();
        assert!(line.contains(&acc), "{name}: {acc} not in {line:?}");
    }
    assert!(
        text.contains("confusion") && text.contains("per actor"),
        "{text}"
    );
    for state in ["open", "closed", "wink:left"] {
        assert!(text.contains(state), "no {state} column:\n{text}");
    }
}

/// Evaluating a split the rules leave empty is refused, and the message
/// suggests the other splits, never the one that was empty.
#[test]
fn real_footage_an_empty_split_is_refused_with_the_other_splits_suggested() {
    let env = catalog();
    let (model, _) = trained();
    // One session: split by session, every clip lands in one split.
    let mut refused = 0;
    for split in ["train", "validation", "test"] {
        let o = env.run(&[
            "eval",
            "--model",
            model.to_str().unwrap(),
            "--split",
            split,
            "--split-by",
            "session",
            "--no-store",
        ]);
        if o.status.success() {
            continue;
        }
        refused += 1;
        let e = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(
            e.contains(&format!("split {split} holds no blink samples")),
            "{e}"
        );
        assert!(!e.contains(&format!("--split {split}")), "{e}");
        for other in ["train", "validation", "test"]
            .iter()
            .filter(|s| **s != split)
        {
            assert!(e.contains(&format!("--split {other}")), "{e}");
        }
    }
    assert_eq!(
        refused, 2,
        "one session fills one split and leaves two empty"
    );
}
