#![cfg(feature = "train")]
//! The landmarks-to-weights network end to end through the real binary: a
//! small synthetic set of the default character, a Full-Grouping network
//! trained on it for a few epochs, its ONNX export, the model-kind checks,
//! and, on real footage (py-feat's WolfgangLanger_Pexels.mp4), smiles
//! against a neutral stretch, the landmark-similarity evaluation and the
//! ablation table recomputed from its models.

use crate::common;

use common::{floats, real, Env};
use facereel::l2w::Aligned;
use facereel::models::l2w::Landmarks2Weights;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

struct Trained {
    env: Env,
    data: PathBuf,
    model: PathBuf,
    summary: Value,
}

/// 6000 samples, 4800 train / 600 validation / 600 test, 6 epochs.
fn trained() -> &'static Trained {
    static T: OnceLock<Trained> = OnceLock::new();
    T.get_or_init(|| {
        let env = Env::new();
        let data = env.path("syn");
        env.ok(&[
            "synth",
            "--out",
            data.to_str().unwrap(),
            "--samples",
            "6000",
            "--seed",
            "5",
            "--pose",
            "default",
        ]);
        let model = env.path("l2w.onnx");
        let summary = env.json(&[
            "train",
            "l2w",
            "--data",
            data.to_str().unwrap(),
            "--out",
            model.to_str().unwrap(),
            "--epochs",
            "6",
            "--ratios",
            "0.8,0.1,0.1",
        ]);
        Trained {
            env,
            data,
            model,
            summary,
        }
    })
}

#[test]
fn weights_to_landmarks_to_network_to_weights_round_trip_on_held_out_samples() {
    let t = trained();
    let s = &t.summary;
    assert_eq!(
        s["splits"],
        serde_json::json!([[0, 4800], [4800, 5400], [5400, 6000]])
    );
    // Through ort, on the test split it never trained on.
    let lm = floats(&t.data.join("landmarks.f32"));
    let w = floats(&t.data.join("weights.f32"));
    let mut net = Landmarks2Weights::load(&t.model).unwrap();
    assert_eq!(net.targets().len(), 66);
    let faces: Vec<Aligned> = (5400..6000)
        .map(|i| std::array::from_fn(|k| [lm[i * 136 + 2 * k], lm[i * 136 + 2 * k + 1]]))
        .collect();
    let pred = net.predict_batch(&faces).unwrap();
    // Squared errors over all targets and over the active ones, for the
    // network and for a baseline that gives every target its train-split mean.
    let (mut se, mut se0, mut n, mut sa, mut sa0, mut na) = (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
    let mut mean = vec![0f64; 66];
    for i in 0..4800 {
        for k in 0..66 {
            mean[k] += w[i * 66 + k] as f64 / 4800.0;
        }
    }
    for (j, p) in pred.iter().enumerate() {
        let i = 5400 + j;
        for k in 0..66 {
            let truth = w[i * 66 + k] as f64;
            let (e, e0) = ((p[k] as f64 - truth).powi(2), (mean[k] - truth).powi(2));
            se += e;
            se0 += e0;
            n += 1.0;
            if truth > 0.0 {
                sa += e;
                sa0 += e0;
                na += 1.0;
            }
        }
    }
    let (mse, mse0) = (se / n, se0 / n);
    let (loss, loss0) = (mse + 0.1 * sa / na, mse0 + 0.1 * sa0 / na);
    eprintln!("held-out weight MSE {mse:.5}, active MSE {:.4}, paper loss {loss:.5}; per-target mean baseline {mse0:.5}, {:.4}, {loss0:.5}", sa / na, sa0 / na);
    // The stated bound, after 6 epochs on 4800 samples: the weight MSE under
    // 0.02, and §4.2's loss (what the network is trained on) below the baseline's.
    assert!(mse < 0.02, "{mse}");
    assert!(loss < loss0, "{loss} vs baseline {loss0}");
    let reported = s["test"]["mse"].as_f64().unwrap();
    assert!((reported - mse).abs() < 1e-5, "{reported} vs {mse}");
    // jawOpen is the strongest landmark cue: held-out samples with the jaw
    // open get clearly more jawOpen than those without.
    let jaw = net.targets().iter().position(|n| n == "jawOpen").unwrap();
    let (mut on, mut off) = (Vec::new(), Vec::new());
    for (j, p) in pred.iter().enumerate() {
        let truth = w[(5400 + j) * 66 + jaw];
        if truth > 0.5 {
            on.push(p[jaw]);
        } else if truth == 0.0 {
            off.push(p[jaw]);
        }
    }
    let avg = |v: &[f32]| v.iter().sum::<f32>() / v.len().max(1) as f32;
    assert!(
        !on.is_empty() && avg(&on) > avg(&off) + 0.3,
        "{} vs {}",
        avg(&on),
        avg(&off)
    );
}

#[test]
fn the_onnx_export_agrees_with_burn_and_carries_its_metadata() {
    let t = trained();
    let s = &t.summary;
    assert!(s["parity_max_abs_diff"].as_f64().unwrap() <= 1e-4, "{s}");
    assert_eq!(s["parity_samples"], 64);
    let net = Landmarks2Weights::load(&t.model).unwrap();
    let m = net.metadata();
    assert_eq!(m["facereel.kind"], "l2w");
    assert_eq!(m["facereel.variant"], "full");
    let character = facereel::character::Character::default_character().unwrap();
    assert_eq!(net.character_hash(), Some(character.hash().as_str()));
    let names: Vec<String> = character.names().iter().map(|n| n.to_string()).collect();
    assert_eq!(net.targets(), &names[..]);
    assert!(m.contains_key("facereel.dataset_hash") && m.contains_key("facereel.metrics"));
    // A few hundred KB at most.
    let size = std::fs::metadata(&t.model).unwrap().len();
    assert!(size < 500_000, "{size} bytes");
    // `models list` shows it with its kind.
    let dir = t.env.path("models");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(&t.model, dir.join("l2w-default.onnx")).unwrap();
    let list = t
        .env
        .json(&["models", "list", "--dir", dir.to_str().unwrap()]);
    assert_eq!(list[0]["kind"], "l2w", "{list}");
    assert_eq!(list[0]["ok"], true, "{list}");
}

/// A blink-shaped classifier, with or without its kind in the metadata.
fn blink_model(path: &Path, labelled: &str) {
    use burn::module::Module;
    use facereel::dataset::kind::ModelKind;
    use facereel::train::net::{BlinkPair, NetShape, ResNet18};
    use facereel::train::onnx::{export, Exportable};
    let eye = ResNet18::new(
        NetShape {
            channels: 1,
            outputs: 1,
            width: 2,
        },
        &burn::tensor::Device::flex(),
    );
    let pair = BlinkPair { eye }.valid();
    let props: Vec<(String, String)> = if labelled.is_empty() {
        vec![]
    } else {
        vec![("facereel.kind".into(), labelled.into())]
    };
    std::fs::write(
        path,
        export(Exportable::Blink(&pair), ModelKind::Blink, &props).unwrap(),
    )
    .unwrap();
}

#[test]
fn model_kinds_refuse_each_other() {
    use facereel::dataset::kind::ModelKind;
    use facereel::models::infer::Classifier;
    let t = trained();
    // A classifier given as an l2w model: by its metadata, and by its shapes alone.
    for label in ["blink", ""] {
        let p = t.env.path(&format!("blink-{label}.onnx"));
        blink_model(&p, label);
        let e = format!("{:#}", Landmarks2Weights::load(&p).err().unwrap());
        if label.is_empty() {
            assert!(e.contains("expected inputs [Float32[-1, 68, 2]]"), "{e}");
        } else {
            assert!(e.contains("is a blink model"), "{e}");
        }
        let o = t
            .env
            .run(&["eval-retarget", "--all", "--l2w-model", p.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(1));
        assert!(String::from_utf8_lossy(&o.stderr).contains("l2w"));
    }
    // The l2w model given as a classifier.
    let e = format!(
        "{:#}",
        Classifier::load(&t.model, Some(ModelKind::Blink), 1)
            .err()
            .unwrap()
    );
    assert!(e.contains("l2w"), "{e}");
    // Without its metadata, the shapes alone refuse it.
    let bytes = std::fs::read(&t.model).unwrap();
    let bare = t.env.path("bare.onnx");
    // The metadata entries are appended after the graph: cut them off.
    let at = bytes
        .windows(15)
        .position(|w| w == b"\x0a\x0dfacereel.kind")
        .unwrap();
    // Back up over the entry's field tag and length (two bytes for this size).
    std::fs::write(&bare, &bytes[..at - 2]).unwrap();
    let e = format!(
        "{:#}",
        Classifier::load(&bare, Some(ModelKind::Blink), 1)
            .err()
            .unwrap()
    );
    assert!(
        e.contains("expected inputs [Float32[-1, 2, 16, 40]]"),
        "{e}"
    );
    let e = format!("{:#}", Landmarks2Weights::load(&bare).err().unwrap());
    assert!(e.contains("names no targets"), "{e}");
}

#[test]
fn training_resumes_and_refuses_to_overwrite_a_checkpoint() {
    let t = trained();
    let out = t.env.path("r.onnx");
    let args = |epochs: &str| {
        vec![
            "train".to_string(),
            "l2w".into(),
            "--data".into(),
            t.data.to_str().unwrap().into(),
            "--out".into(),
            out.to_str().unwrap().into(),
            "--epochs".into(),
            epochs.into(),
            "--variant".into(),
            "none".into(),
            "--json".into(),
        ]
    };
    let a1: Vec<String> = args("1");
    let first: Value =
        serde_json::from_str(&t.env.ok(&a1.iter().map(String::as_str).collect::<Vec<_>>()))
            .unwrap();
    assert_eq!(first["epochs_run"], 1);
    // Again without --resume: refused, the checkpoint is kept.
    let o = t
        .env
        .run(&a1.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    let mut a2 = args("2");
    a2.push("--resume".into());
    let second: Value =
        serde_json::from_str(&t.env.ok(&a2.iter().map(String::as_str).collect::<Vec<_>>()))
            .unwrap();
    assert_eq!(second["resumed_from"], 1);
    assert_eq!(second["epochs_run"], 2);
    assert_eq!(second["history"][0], first["history"][0]);
    // A bad data folder is an error that says what to give.
    let o = t.env.run(&[
        "train",
        "l2w",
        "--data",
        "/nonexistent",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("facereel synth"));
}

#[test]
fn real_footage_smiles_get_more_smile_weight_than_a_neutral_stretch_and_are_scored() {
    let t = trained();
    let env = Env::new();
    let w = real("WolfgangLanger_Pexels.mp4");
    // 0.0-1.5 s: mouth closed and still; 12.0-14.0 s: a broad open smile.
    env.import_segment(w.to_str().unwrap(), "ana", "open", "0.0", "1.5");
    env.import_segment(w.to_str().unwrap(), "ana", "open", "12.0", "14.0");
    env.ok(&["decode", "--workers", "2", "--no-iris"]);
    let cat = facereel::catalog::Catalog::open(&env.db()).unwrap();
    let faces = facereel::l2w::eval::catalog_faces(&cat, &[]).unwrap();
    assert!(faces.len() > 60, "{} faces", faces.len());
    let mut net = Landmarks2Weights::load(&t.model).unwrap();
    let idx = |n: &str| net.targets().iter().position(|t| t == n).unwrap();
    let (l, r) = (idx("mouthSmileLeft"), idx("mouthSmileRight"));
    let mut smile = [0f64; 2];
    for f in &faces {
        let a = facereel::l2w::aligned_landmarks(&f.record).unwrap();
        let p = net.predict_batch(&[a]).unwrap();
        let k = usize::from(f.clip == 2);
        smile[k] += (p[0][l] + p[0][r]) as f64 / 2.0;
    }
    let n_smile = faces.iter().filter(|f| f.clip == 2).count() as f64;
    let n_neutral = faces.len() as f64 - n_smile;
    let (neutral, smiling) = (smile[0] / n_neutral, smile[1] / n_smile);
    eprintln!("mean mouthSmile: neutral {neutral:.3}, smile {smiling:.3}");
    assert!(
        smiling > neutral + 0.05,
        "smile {smiling} vs neutral {neutral}"
    );

    // retarget --l2w-model: the network gives the other ARKit targets per
    // frame; the eyes stay with their own module, visemes are not ARKit names.
    let rows = |clip: &str| -> Vec<serde_json::Value> {
        env.ok(&[
            "retarget",
            clip,
            "--ema",
            "1",
            "--l2w-model",
            t.model.to_str().unwrap(),
        ])
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .filter(|r: &serde_json::Value| r["face"] == true)
        .collect()
    };
    let smile_of = |rows: &[serde_json::Value]| {
        rows.iter()
            .map(|r| {
                let w = &r["weights"];
                assert!(w.get("jawOpen").is_some(), "{r}");
                assert!(
                    w.get("viseme_aa").is_none() && w.get("sil").is_none(),
                    "{r}"
                );
                assert_eq!(r["blink_source"], "geometric");
                (w["mouthSmileLeft"].as_f64().unwrap() + w["mouthSmileRight"].as_f64().unwrap())
                    / 2.0
            })
            .sum::<f64>()
            / rows.len() as f64
    };
    let (rt_neutral, rt_smile) = (smile_of(&rows("1")), smile_of(&rows("2")));
    assert!(
        rt_smile > rt_neutral + 0.05,
        "retarget: smile {rt_smile} vs neutral {rt_neutral}"
    );

    // The TUI player's weights take the same model: its bars show the mouth.
    let models = facereel::tui::TrackModels {
        l2w: Some(t.model.clone()),
        ..Default::default()
    };
    let mut d = facereel::tui::Driver::open_with(
        &env.db(),
        ratatui_image::picker::Picker::halfblocks(),
        false,
        Vec::new(),
        models,
    )
    .unwrap();
    use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
    for k in [KeyCode::Char('2'), KeyCode::Char('j'), KeyCode::Enter] {
        d.dispatch(facereel::tui::update::Msg::Key(KeyEvent::new(
            k,
            KeyModifiers::NONE,
        )));
    }
    let track = d.app.player.as_ref().unwrap().track.clone().unwrap();
    assert_eq!(track.clip, 2);
    let tui_smile = track
        .frames
        .iter()
        .filter(|f| f.face)
        .map(|f| f.weights["mouthSmileLeft"] as f64)
        .sum::<f64>()
        / track.frames.iter().filter(|f| f.face).count() as f64;
    let rt2 = rows("2");
    let cli_smile = rt2
        .iter()
        .map(|r| r["weights"]["mouthSmileLeft"].as_f64().unwrap())
        .sum::<f64>()
        / rt2.len() as f64;
    // The player smooths (EMA 0.5) where this retarget run did not; means stay close.
    assert!(
        (tui_smile - cli_smile).abs() < 0.05,
        "{tui_smile} vs {cli_smile}"
    );
    let mut term = ratatui::Terminal::new(ratatui::backend::TestBackend::new(160, 48)).unwrap();
    term.draw(|f| facereel::tui::view::draw(f, &mut d.app))
        .unwrap();
    let buf = term.backend().buffer();
    let text: String = (0..48)
        .map(|y| (0..160).map(|x| buf[(x, y)].symbol()).collect::<String>() + "\n")
        .collect();
    assert!(
        text.contains("mouthSmileLeft") && text.contains("jawOpen"),
        "{text}"
    );

    // eval-retarget: per clip and per label, stored as an l2w evaluation run.
    let r = env.json(&[
        "eval-retarget",
        "--all",
        "--l2w-model",
        t.model.to_str().unwrap(),
    ]);
    assert_eq!(
        r["summary"]["frames"].as_u64().unwrap() as usize,
        faces.len()
    );
    assert_eq!(r["summary"]["per_clip"].as_array().unwrap().len(), 2);
    assert_eq!(r["summary"]["per_label"][0]["key"], "open");
    let mean = r["summary"]["mean"].as_f64().unwrap();
    assert!(mean.is_finite() && mean > 0.0, "{mean}");
    let runs = cat.list_eval_runs(None, 10).unwrap();
    assert_eq!(runs[0].kind, "l2w");
    assert_eq!(runs[0].frames as usize, faces.len());
    let stored = cat.eval_predictions(runs[0].id).unwrap();
    let avg = stored.iter().map(|p| p.prediction).sum::<f64>() / stored.len() as f64;
    assert!((avg - mean).abs() < 1e-9, "{avg} vs {mean}");
    // The network's weights pose the character nearer the actor than the
    // neutral character does. The raw similarity is mostly the actor's face
    // shape against the character's (about 25 px² here on the neutral pose),
    // and the network's smile moves it by under 1%, to either side with the
    // rounding of the machine's GEMM kernels; the expression alone (each
    // one's deltas from their neutral) is what the weights change.
    let character = facereel::character::Character::default_character().unwrap();
    let tpl = facereel::face::align::Template::default_template().unwrap();
    let neutral_pts =
        facereel::character::similarity::character_landmarks(&character, &[0.0; 66]).unwrap();
    let smile_faces: Vec<_> = faces.iter().filter(|f| f.clip == 2).collect();
    let base = smile_faces
        .iter()
        .map(|f| {
            facereel::character::similarity::landmark_similarity(
                &f.record.landmarks,
                &neutral_pts,
                &tpl,
            )
            .unwrap()
        })
        .sum::<f64>()
        / smile_faces.len() as f64;
    // The smile clip's entry in one of eval-retarget's per-clip lists.
    let smile_clip = |section: &str| -> &Value {
        r[section]["per_clip"]
            .as_array()
            .unwrap()
            .iter()
            .find(|g| g["key"] == "2")
            .unwrap()
    };
    let smile_label = smile_clip("summary")["mean"].as_f64().unwrap();
    let compared = smile_clip("comparison");
    let score = |k: &str| compared[k].as_f64().unwrap();
    eprintln!(
        "smile frames: network {smile_label:.3}, neutral character {base:.3}; \
         expression alone: network {:.3}, neutral character {:.3}",
        score("expression_net"),
        score("expression_zero")
    );
    assert!((score("similarity_net") - smile_label).abs() < 1e-9);
    assert!((score("similarity_zero") - base).abs() < 1e-9);
    assert!(
        score("expression_net") < score("expression_zero"),
        "{compared}"
    );

    // `models list` and the TUI's Models view show the run by its metric
    // (the model copied to a folder of its own: other tests write refused
    // models beside the shared one; runs are found by the file's SHA-256).
    let dir = env.path("models");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(&t.model, dir.join("l2w.onnx")).unwrap();
    let list = env.ok(&["models", "list", "--dir", dir.to_str().unwrap()]);
    let line = list.lines().find(|l| l.contains("l2w.onnx")).unwrap();
    assert!(
        line.contains(" l2w ") && line.contains(&format!("landmark similarity {mean:.3}")),
        "{list}"
    );
    let mut d = facereel::tui::Driver::open_in(
        &env.db(),
        ratatui_image::picker::Picker::halfblocks(),
        false,
        vec![dir.clone()],
    )
    .unwrap();
    d.dispatch(facereel::tui::update::Msg::Key(KeyEvent::new(
        KeyCode::Char('4'),
        KeyModifiers::NONE,
    )));
    let want = std::fs::canonicalize(dir.join("l2w.onnx")).unwrap();
    for _ in 0..d.app.data.models.len() {
        let m = &d.app.data.models[d.app.model_selected];
        if std::fs::canonicalize(&m.path).ok().as_ref() == Some(&want) {
            break;
        }
        d.dispatch(facereel::tui::update::Msg::Key(KeyEvent::new(
            KeyCode::Char('j'),
            KeyModifiers::NONE,
        )));
    }
    assert_eq!(d.app.data.models[d.app.model_selected].kind, "l2w");
    term.draw(|f| facereel::tui::view::draw(f, &mut d.app))
        .unwrap();
    let buf = term.backend().buffer();
    let text: String = (0..48)
        .map(|y| (0..160).map(|x| buf[(x, y)].symbol()).collect::<String>() + "\n")
        .collect();
    assert!(
        text.contains(&format!("landmark similarity {mean:.3}")) && text.contains("per label"),
        "{text}"
    );
}

#[test]
fn real_footage_ablation_trains_the_three_variants_and_its_table_recomputes() {
    use facereel::character::similarity::{character_landmarks, landmark_similarity};
    use facereel::character::Character;
    use facereel::face::align::Template;
    let t = trained();
    let env = Env::new();
    let w = real("WolfgangLanger_Pexels.mp4");
    env.import_segment(w.to_str().unwrap(), "ana", "open", "0.0", "1.5");
    env.ok(&["decode", "--workers", "2", "--no-iris"]);
    let cat = facereel::catalog::Catalog::open(&env.db()).unwrap();
    let faces = facereel::l2w::eval::catalog_faces(&cat, &[]).unwrap();
    assert!(faces.len() > 30, "{} faces", faces.len());

    let out = env.path("ablation");
    let args = [
        "l2w-ablation",
        "--data",
        t.data.to_str().unwrap(),
        "--out-dir",
        out.to_str().unwrap(),
        "--epochs",
        "2",
        "--ratios",
        "0.8,0.1,0.1",
        // The landmarks as they are, so the similarity recomputes below
        // without a neutral.
        "--neutral",
        "off",
    ];
    let rows = env.json(&args);
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 6, "{rows:?}");

    // The table's numbers, recomputed here from the data set's files and
    // the written models (test split: the last 600 of 6000 samples).
    let lm = floats(&t.data.join("landmarks.f32"));
    let wt = floats(&t.data.join("weights.f32"));
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(t.data.join("manifest.json")).unwrap())
            .unwrap();
    let names: Vec<String> = manifest["character"]["targets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    let n = names.len();
    let test: Vec<usize> = (5400..6000).collect();
    let aligned = |i: usize| -> Aligned {
        std::array::from_fn(|k| [lm[i * 136 + 2 * k], lm[i * 136 + 2 * k + 1]])
    };
    let character = Character::default_character().unwrap();
    let template = Template::default_template().unwrap();
    // Mean similarity of the faces to the character posed with each one's weights.
    let real_mean = |weights: &[Vec<f32>]| {
        faces
            .iter()
            .zip(weights)
            .map(|(f, w)| {
                let posed = character_landmarks(&character, w).unwrap();
                landmark_similarity(&f.record.landmarks, &posed, &template).unwrap()
            })
            .sum::<f64>()
            / faces.len() as f64
    };
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-4 * b.abs().max(1e-9);
    for (row, v) in rows.iter().zip(["none", "conv", "full"]) {
        let path = out.join(format!("l2w-{v}.onnx"));
        let mut net = Landmarks2Weights::load(&path).unwrap();
        assert_eq!(net.metadata()["facereel.variant"], v);
        assert!(row["parameters"].as_u64().unwrap() > 1000, "{row}");
        let order: Vec<usize> = names
            .iter()
            .map(|t| net.targets().iter().position(|x| x == t).unwrap())
            .collect();
        let mut se = 0f64;
        for &i in &test {
            let p = net.predict_batch(&[aligned(i)]).unwrap().remove(0);
            for (k, &o) in order.iter().enumerate() {
                se += (f64::from(p[o]) - f64::from(wt[i * n + k])).powi(2);
            }
        }
        let mse = se / (test.len() * n) as f64;
        let got = row["test_weight_mse"].as_f64().unwrap();
        assert!(close(got, mse), "{v}: table {got}, recomputed {mse}");
        assert_eq!(row["real_frames"], faces.len());
        let per_face: Vec<Vec<f32>> = faces
            .iter()
            .map(|f| {
                let a = facereel::l2w::aligned_landmarks(&f.record).unwrap();
                let p = net.predict_batch(&[a]).unwrap().remove(0);
                order.iter().map(|&o| p[o]).collect()
            })
            .collect();
        let real = real_mean(&per_face);
        let got = row["real_landmark_similarity"].as_f64().unwrap();
        assert!(close(got, real), "{v}: table {got}, recomputed {real}");
        for k in [
            "real_expression_similarity",
            "share_similarity",
            "share_expression",
            "neutral_mean",
            "neutral_max",
            "jitter",
        ] {
            assert!(
                row[k].as_f64().is_some_and(f64::is_finite),
                "{v} {k}: {row}"
            );
        }
    }
    // The floor and the ceiling: the per-frame fit, and zero weights (the
    // character's neutral face, recomputed here).
    let (fit, zero) = (&rows[4], &rows[5]);
    assert_eq!(fit["share_expression"], 1.0);
    let zero_real = real_mean(&vec![vec![0.0; n]; faces.len()]);
    assert!(close(
        zero["real_landmark_similarity"].as_f64().unwrap(),
        zero_real
    ));
    assert!(
        fit["real_landmark_similarity"].as_f64().unwrap() < zero_real,
        "{fit} vs {zero_real}"
    );
    // The reference row: each target's mean over the training split.
    let mean: Vec<f32> = (0..n)
        .map(|k| ((0..4800).map(|i| f64::from(wt[i * n + k])).sum::<f64>() / 4800.0) as f32)
        .collect();
    let se: f64 = test
        .iter()
        .flat_map(|&i| (0..n).map(move |k| (i, k)))
        .map(|(i, k)| (f64::from(mean[k]) - f64::from(wt[i * n + k])).powi(2))
        .sum();
    let reference = &rows[3];
    let mse = se / (test.len() * n) as f64;
    assert!(close(reference["test_weight_mse"].as_f64().unwrap(), mse));
    let real = real_mean(&vec![mean.clone(); faces.len()]);
    assert!(close(
        reference["real_landmark_similarity"].as_f64().unwrap(),
        real
    ));

    // Run again: the models are reused, not retrained, and the table is the same.
    let stamp = |v: &str| {
        std::fs::metadata(out.join(format!("l2w-{v}.onnx")))
            .unwrap()
            .modified()
            .unwrap()
    };
    let before: Vec<_> = ["none", "conv", "full"].map(stamp).to_vec();
    let again = env.json(&args);
    assert_eq!(&again, &Value::Array(rows.clone()));
    assert_eq!(["none", "conv", "full"].map(stamp).to_vec(), before);
}

/// A catalog with single_face.mp4 decoded as clip 1, an `open` take of
/// actor bo: a man at rest for about half a second, then a broad smile to
/// the end (looked at frame by frame).
fn single_face_catalog() -> (Env, PathBuf) {
    let env = Env::new();
    let s = real("single_face.mp4");
    env.import_take(s.to_str().unwrap(), "bo", "open");
    env.ok(&["decode", "--workers", "2"]);
    (env, s)
}

/// Mean of the non-eye weights of frames `from..to` of jsonl retarget rows.
fn mean_weight(rows: &[Value], from: u64, to: u64, only: Option<&str>) -> f64 {
    let mut v = Vec::new();
    for r in rows {
        let f = r["frame"].as_u64().unwrap();
        if !(from..to).contains(&f) || r["face"] != true {
            continue;
        }
        for (k, w) in r["weights"].as_object().unwrap() {
            if k.starts_with("eye") || only.is_some_and(|o| !k.starts_with(o)) {
                continue;
            }
            v.push(w.as_f64().unwrap());
        }
    }
    assert!(!v.is_empty(), "no weights in frames {from}..{to}");
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn real_footage_the_neutral_correction_and_the_fit_read_a_resting_face_as_rest() {
    // single_face.mp4: a man at rest for about half a second, then a broad
    // smile to the end (looked at frame by frame).
    let t = trained();
    let (env, s) = single_face_catalog();
    let rows = |extra: &[&str]| -> Vec<Value> {
        let mut args = vec!["retarget", "1", "--ema", "1"];
        args.extend_from_slice(extra);
        env.ok(&args)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let model = t.model.to_str().unwrap();
    let off = rows(&["--l2w-model", model, "--neutral", "off"]);
    let actor = rows(&["--l2w-model", model]);
    let (rest_off, rest_actor) = (
        mean_weight(&off, 0, 15, None),
        mean_weight(&actor, 0, 15, None),
    );
    eprintln!("network at rest: neutral off {rest_off:.3}, actor {rest_actor:.3}");
    assert!(rest_actor < rest_off, "{rest_actor} vs {rest_off}");
    // The fit needs no model; measured from the actor's neutral, the smile
    // is what moves.
    let fit = rows(&["--solver", "fit"]);
    let (smile_rest, smile) = (
        mean_weight(&fit, 0, 15, Some("mouthSmile")),
        mean_weight(&fit, 40, 72, Some("mouthSmile")),
    );
    eprintln!("fit mouthSmile: rest {smile_rest:.3}, smile {smile:.3}");
    assert!(smile > smile_rest + 0.3, "{smile} vs {smile_rest}");
    assert!(fit
        .iter()
        .filter(|r| r["face"] == true)
        .all(|r| r["weights"]["jawOpen"].as_f64().is_some()));
    // A video file has no actor: its neutral is learnt over its first faces.
    let video: Vec<Value> = env
        .ok(&[
            "retarget",
            s.to_str().unwrap(),
            "--ema",
            "1",
            "--solver",
            "fit",
            "--neutral",
            "online",
        ])
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let raw: Vec<Value> = env
        .ok(&[
            "retarget",
            s.to_str().unwrap(),
            "--ema",
            "1",
            "--solver",
            "fit",
            "--neutral",
            "off",
        ])
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let (online, none) = (
        mean_weight(&video, 10, 16, None),
        mean_weight(&raw, 10, 16, None),
    );
    eprintln!("fit at rest on the video: online {online:.3}, off {none:.3}");
    assert!(online < 0.5 * none, "{online} vs {none}");
    let bad = env.run(&["retarget", "1", "--solver", "network"]);
    assert!(
        bad.status.success(),
        "no model and the network solver: the eyes alone"
    );

    // eval-retarget: the network beside the fit and zero weights.
    let r = env.json(&["eval-retarget", "--all", "--l2w-model", model, "--no-store"]);
    let o = &r["comparison"]["overall"];
    let f = |k: &str| o[k].as_f64().unwrap_or_else(|| panic!("{k}: {o}"));
    assert!(f("similarity_fit") < f("similarity_zero"), "{o}");
    assert!(f("expression_fit") < f("expression_zero"), "{o}");
    assert!(o["share_expression"].as_f64().is_some(), "{o}");
    assert!(o["neutral_frames"].as_u64().unwrap() >= 7, "{o}");
    for k in [
        "neutral_mean_net",
        "neutral_mean_fit",
        "jitter_net",
        "jitter_fit",
    ] {
        let v = f(k);
        assert!((0.0..=1.0).contains(&v), "{k} {v}");
    }
    assert_eq!(r["comparison"]["neutral"], "actor");
    // Learnt along each clip, and none: the network's inputs change, the
    // scale of the figures (each actor's estimated neutral) does not.
    let on = env.json(&[
        "eval-retarget",
        "--all",
        "--l2w-model",
        model,
        "--no-store",
        "--neutral",
        "online",
    ]);
    let off = env.json(&[
        "eval-retarget",
        "--all",
        "--l2w-model",
        model,
        "--no-store",
        "--neutral",
        "off",
    ]);
    assert_eq!(on["comparison"]["neutral"], "online");
    let g = |r: &Value, k: &str| r["comparison"]["overall"][k].as_f64().unwrap();
    assert_eq!(g(&on, "expression_zero"), f("expression_zero"));
    assert_eq!(g(&off, "expression_zero"), f("expression_zero"));
    assert!(g(&on, "expression_fit") < f("expression_zero"), "{on}");
    eprintln!(
        "network on neutral frames: actor {:.3}, online {:.3}, off {:.3}",
        f("neutral_mean_net"),
        g(&on, "neutral_mean_net"),
        g(&off, "neutral_mean_net")
    );
    assert!(
        f("neutral_mean_net") < g(&off, "neutral_mean_net"),
        "{o} vs {off}"
    );
    let table = env.ok(&["eval-retarget", "--all", "--l2w-model", model, "--no-store"]);
    assert!(
        table.contains("per-frame fit") && table.contains("net share"),
        "{table}"
    );
}

#[test]
fn real_footage_a_neutral_set_by_hand_is_stored_shown_and_what_the_weights_measure_from() {
    // single_face.mp4 (72 frames): a man at rest for about half a second,
    // then a broad smile to the end. No network: the fit needs no model.
    let (env, _) = single_face_catalog();
    let shown = env.json(&["actor", "neutral", "bo"]);
    assert_eq!(shown["stored"], false, "{shown}");
    assert_eq!(shown["faces"], 72, "{shown}");
    assert_eq!(shown["points"].as_array().unwrap().len(), 68);
    let smile = |frames: std::ops::Range<u64>| -> f64 {
        let rows: Vec<Value> = env
            .ok(&["retarget", "1", "--ema", "1", "--solver", "fit"])
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        mean_weight(&rows, frames.start, frames.end, Some("mouthSmile"))
    };
    let (rest_est, smile_est) = (smile(0..15), smile(40..72));

    // A frame at rest, set by hand: the smile is still read as a smile.
    env.ok(&["actor", "neutral", "bo", "--clip", "1", "--frame", "5"]);
    let shown = env.json(&["actor", "neutral", "bo"]);
    assert_eq!(
        (&shown["stored"], &shown["method"], &shown["frame"]),
        (&Value::Bool(true), &Value::from("frame"), &Value::from(5)),
        "{shown}"
    );
    assert!(shown["from_estimate"].as_f64().unwrap() < 2.0, "{shown}");
    let (rest_5, smile_5) = (smile(0..15), smile(40..72));
    eprintln!(
        "fit mouthSmile: estimate rest {rest_est:.3} smile {smile_est:.3}; frame 5 rest {rest_5:.3} smile {smile_5:.3}"
    );
    assert!(smile_5 > rest_5 + 0.3, "{smile_5} vs {rest_5}");

    // A smiling frame as the neutral: the smile is the rest now, so the
    // weights are measured from the stored neutral, not the estimate.
    env.ok(&["actor", "neutral", "bo", "--clip", "1", "--frame", "60"]);
    let smile_60 = smile(40..72);
    eprintln!("fit mouthSmile with frame 60 as the neutral: smile {smile_60:.3}");
    assert!(smile_60 < 0.5 * smile_5, "{smile_60} vs {smile_5}");

    // The TUI player measures from the same stored neutral, says so, and
    // draws it: green marks where the face would be at rest.
    let models = facereel::tui::TrackModels {
        solver: facereel::l2w::solver::Solver::Fit,
        ..Default::default()
    };
    let mut d = facereel::tui::Driver::open_with(
        &env.db(),
        ratatui_image::picker::Picker::halfblocks(),
        false,
        Vec::new(),
        models,
    )
    .unwrap();
    use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
    for k in [KeyCode::Char('2'), KeyCode::Enter] {
        d.dispatch(facereel::tui::update::Msg::Key(KeyEvent::new(
            k,
            KeyModifiers::NONE,
        )));
    }
    let track = d.app.player.as_ref().unwrap().track.clone().unwrap();
    let said = track.neutral.clone().unwrap();
    assert!(
        said.contains("bo, stored") && said.contains("fit"),
        "{said}"
    );
    let tui_smile = track.frames[40..72]
        .iter()
        .map(|f| f.weights["mouthSmileLeft"] as f64)
        .sum::<f64>()
        / 32.0;
    assert!(tui_smile < 0.5 * smile_5, "{tui_smile} vs {smile_5}");
    let cat = facereel::catalog::Catalog::open_read(&env.db()).unwrap();
    let faces = facereel::tui::worker::clip_faces(&cat, 1).unwrap();
    let mut p = facereel::tui::worker::Pictures::open(&cat, 1, faces).unwrap();
    let green = |img: &image::RgbImage| img.pixels().filter(|q| q.0 == [60, 230, 60]).count();
    let before = green(&p.render(20, (320, 180)).unwrap());
    // Nothing to draw without a solver the neutral is for.
    let none = facereel::tui::TrackModels::default();
    assert_eq!(
        facereel::tui::worker::rest_of(&cat, 1, &none, None).unwrap(),
        None
    );
    let fit = facereel::tui::TrackModels {
        solver: facereel::l2w::solver::Solver::Fit,
        ..Default::default()
    };
    p.set_rest(facereel::tui::worker::rest_of(&cat, 1, &fit, None).unwrap());
    let after = green(&p.render(20, (320, 180)).unwrap());
    assert!(after >= 40 && before == 0, "{before} -> {after}");
    drop(cat);

    // Bad asks are refused with what to do, and change nothing.
    for (args, says) in [
        (vec!["--clip", "1", "--frame", "9999"], "no usable face"),
        (vec!["--clip", "7"], "clip 7"),
        (vec!["--frame", "3"], "--clip"),
        (vec!["--estimate", "--clear"], "cannot be used with"),
    ] {
        let mut a = vec!["actor", "neutral", "bo"];
        a.extend(args.iter());
        let o = env.run(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(says), "{a:?}: {err}");
    }
    let o = env.run(&["actor", "neutral", "ana", "--clip", "1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("is of actor \"bo\""), "{err}");
    let o = env.run(&["actor", "neutral", "nobody"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("actor add nobody"));
    assert_eq!(env.json(&["actor", "neutral", "bo"])["frame"], 60);

    // A take at rest, a fixed estimate, and back to the estimate.
    env.ok(&["actor", "neutral", "bo", "--clip", "1"]);
    assert_eq!(env.json(&["actor", "neutral", "bo"])["method"], "take");
    env.ok(&["actor", "neutral", "bo", "--estimate"]);
    let fixed = env.json(&["actor", "neutral", "bo"]);
    assert_eq!(fixed["method"], "estimate");
    assert!(fixed["from_estimate"].as_f64().unwrap() < 1e-6, "{fixed}");
    env.ok(&["actor", "neutral", "bo", "--clear"]);
    assert_eq!(env.json(&["actor", "neutral", "bo"])["stored"], false);
    assert!((smile(40..72) - smile_est).abs() < 1e-6);
    let trail = env.ok(&["audit"]);
    assert_eq!(trail.matches("actor.neutral:bo").count(), 5, "{trail}");
}
