//! Retarget benchmark: `cargo bench --bench retarget`.
//!
//! End-to-end `facereel retarget VIDEO` at 720p (decode at 30 fps, the face
//! stage with iris on one worker per core, calibration, gaze,
//! Reasonable-Array, EMA, JSON lines to a file), frames/s, best of 3, beside
//! real time (30 frames/s, the goal) and the `ffmpeg` CLI decoding the same
//! file at 30 fps in the same run; then the same with both classifiers
//! (`--blink-model`, `--special-model`), full-width ResNet-18s trained for a
//! few epochs on the sample catalog (speed does not depend on how well they
//! are trained), when the crate is built with the `train` feature, with the
//! classifiers' crops 16 frames per call (the default) and one frame per
//! call (`--batch 1`); then with the int8 copies `train` made of them, on the
//! clip and on a copy resampled to 30 fps (no repeated pictures), that copy
//! also with detection on every frame and with two face-stage workers (the
//! default with a model is one per core less the classifiers'). The clip is
//! real footage (py-feat's WolfgangLanger_Pexels.mp4, 23.976 fps) scaled to
//! 1280x720 with the source's keyframes, made once into .cache/bench (the TUI
//! benchmark makes the same; the face benchmark the 30 fps copy).

use std::path::Path;
use std::process::Command;
use std::time::Instant;

mod common;

use common::{catalog_of, run, sample_catalog, BIN};

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let bench = root.join(".cache/bench");
    std::fs::create_dir_all(&bench).unwrap();
    let src = root.join(".cache/data/py-feat/WolfgangLanger_Pexels.mp4");
    assert!(src.exists(), "run scripts/setup.sh first (real footage)");
    // Made once from the real footage by the ffmpeg CLI with `args` (filters and encoder).
    let make = |name: &str, args: &[&str]| {
        let made = bench.join(name);
        if !made.exists() {
            let ok = Command::new("ffmpeg")
                .args(["-v", "error", "-y", "-nostdin", "-i"])
                .arg(&src)
                .args(args)
                .args(["-c:v", "libx264", "-preset", "veryfast", "-an"])
                .arg(&made)
                .status()
                .expect("ffmpeg CLI (scripts/setup.sh installs it)")
                .success();
            assert!(ok, "ffmpeg could not make {name}");
        }
        made
    };
    let clip = make(
        "wolfgang_720p_gop.mp4",
        &[
            "-vf",
            "scale=1280:720",
            "-force_key_frames",
            "source",
            "-pix_fmt",
            "yuv420p",
        ],
    );
    // The same footage resampled to 30 fps before encoding (as the face bench makes it):
    // every frame a picture of its own, where on the 24 fps clip one in five repeats the
    // picture before it and takes its record and outputs.
    let clip30 = make("wolfgang_720p30.mp4", &["-vf", "fps=30,scale=1280:720"]);
    let out = bench.join("retarget.jsonl");
    let retarget_on = |video: &Path, extra: &[&str], runs: usize| -> (f64, usize) {
        let mut best = f64::INFINITY;
        let mut frames = 0;
        for _ in 0..runs {
            let t = Instant::now();
            let o = Command::new(BIN)
                .arg("retarget")
                .arg(video)
                .arg("--out")
                .arg(&out)
                .args(extra)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            best = best.min(t.elapsed().as_secs_f64());
            frames = std::fs::read_to_string(&out).unwrap().lines().count();
        }
        (best, frames)
    };
    let retarget = |extra: &[&str], runs: usize| retarget_on(&clip, extra, runs);
    let (best, frames) = retarget(&[], 3);
    let mut ff = f64::INFINITY;
    for _ in 0..3 {
        let t = Instant::now();
        let ok = Command::new("ffmpeg")
            .args(["-v", "error", "-nostdin", "-i"])
            .arg(&clip)
            .args(["-an", "-vf", "fps=30", "-f", "null", "-"])
            .status()
            .unwrap()
            .success();
        assert!(ok);
        ff = ff.min(t.elapsed().as_secs_f64());
    }
    let fps = frames as f64 / best;
    println!("retarget a 720p video end to end (real footage, {frames} frames at 30 fps):");
    println!(
        "{:<44} {:>8.1} frames/s",
        "facereel retarget VIDEO (iris, geometric blink)", fps
    );
    println!("{:<44} {:>8.1} frames/s", "real time (goal)", 30.0);
    println!(
        "{:<44} {:>8.1} frames/s",
        "ffmpeg -vf fps=30 -f null (decode only)",
        frames as f64 / ff
    );
    println!("retarget / real time: {:.2}", fps / 30.0);

    let Some((blink, special)) = models(&bench) else {
        println!("(built without the `train` feature: no classifiers to add)");
        return;
    };
    let (b, s) = (blink.to_str().unwrap(), special.to_str().unwrap());
    let both = ["--blink-model", b, "--special-model", s];
    // Frames/s, best of 2, of a run that must give `rows` rows.
    let rate = |video: &Path, extra: &[&str], rows: usize| -> f64 {
        let (best, n) = retarget_on(video, extra, 2);
        assert_eq!(n, rows);
        rows as f64 / best
    };
    let fps2 = rate(&clip, &both, frames);
    let mut one_by_one = both.to_vec();
    one_by_one.extend(["--batch", "1"]);
    let fps1 = rate(&clip, &one_by_one, frames);
    println!(
        "{:<44} {:>8.1} frames/s",
        "  + blink and puff/sneer models (ResNet-18)", fps2
    );
    println!(
        "{:<44} {:>8.1} frames/s",
        "    the same, one frame per call (--batch 1)", fps1
    );
    println!(
        "retarget with both classifiers / real time: {:.2}",
        fps2 / 30.0
    );
    println!(
        "16 frames per classifier call / one frame per call: {:.2}",
        fps2 / fps1
    );
    // The int8 copies `train` writes beside the models, where it kept them.
    let int8 = |m: &Path| Some(m.with_extension("int8.onnx")).filter(|q| q.exists());
    let (qb, qs) = (int8(&blink), int8(&special));
    if qb.is_none() && qs.is_none() {
        println!("(train kept no int8 copy of either model: no int8 run)");
        return;
    }
    let (qb, qs) = (
        qb.unwrap_or_else(|| blink.clone()),
        qs.unwrap_or_else(|| special.clone()),
    );
    let quantised = [
        "--blink-model",
        qb.to_str().unwrap(),
        "--special-model",
        qs.to_str().unwrap(),
    ];
    let fps8 = rate(&clip, &quantised, frames);
    let which = |q: &Path, f: &Path| if q == f { "float" } else { "int8" };
    println!(
        "{:<44} {:>8.1} frames/s",
        format!(
            "  + {} blink, {} puff/sneer model",
            which(&qb, &blink),
            which(&qs, &special)
        ),
        fps8
    );
    println!("int8 copies / float models: {:.2}", fps8 / fps2);
    println!(
        "retarget with both classifiers, int8 / real time: {:.2}; / the 90 frames/s goal: {:.2}",
        fps8 / 30.0,
        fps8 / 90.0
    );
    let (best30, frames30) = retarget_on(&clip30, &quantised, 2);
    let fps30 = frames30 as f64 / best30;
    println!(
        "{:<44} {:>8.1} frames/s",
        "    the same, 30 fps source (nothing repeats)", fps30
    );
    println!(
        "30 fps source, int8 / the 90 frames/s goal: {:.2}; / the 24 fps source: {:.2}",
        fps30 / 90.0,
        fps30 / fps8
    );
    // The 30 fps copy with other settings than the default, each beside it: a row and the
    // default's rate over its own.
    let beside_default = |flags: &[&str], row: &str, ratio: &str| {
        let mut args = quantised.to_vec();
        args.extend_from_slice(flags);
        let fps = rate(&clip30, &args, frames30);
        println!("{row:<44} {fps:>8.1} frames/s");
        println!("30 fps source, int8, {ratio}: {:.2}", fps30 / fps);
    };
    // Tracking is the default.
    beside_default(
        &["--detect", "every-frame"],
        "    the same, every frame detected",
        "tracked (the default) / every frame detected",
    );
    // With a model the default leaves a core to the classifiers' thread (one face-stage
    // worker on two cores).
    beside_default(
        &["--workers", "2"],
        "    the same, two face-stage workers",
        "the default workers / two workers",
    );

    // The same video as a catalogued clip: its face records are stored, so
    // what is timed is one decode for the crops, and the models.
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("facereel.db");
    catalog_of(&db, &[&clip]);
    run(&db, &["decode"]);
    let catalogued = |models: &[&str]| -> f64 {
        let mut best = f64::INFINITY;
        for _ in 0..2 {
            let t = Instant::now();
            let mut args = vec!["retarget", "1", "--out", out.to_str().unwrap()];
            args.extend_from_slice(models);
            run(&db, &args);
            best = best.min(t.elapsed().as_secs_f64());
        }
        let rows = std::fs::read_to_string(&out).unwrap().lines().count();
        assert_eq!(rows, frames);
        frames as f64 / best
    };
    let (cf, cq) = (catalogued(&both), catalogued(&quantised));
    println!("retarget CLIP, the same video catalogued (face records stored):");
    println!("{:<44} {:>8.1} frames/s", "  both float models", cf);
    println!("{:<44} {:>8.1} frames/s", "  the int8 copies", cq);
    println!("int8 copies / float models: {:.2}", cq / cf);
}

/// Full-width blink and puff/sneer models trained on the sample footage
/// (clips relabelled puff and sneer for the face model), with the int8
/// copies `train` writes beside them, made once.
fn models(bench: &Path) -> Option<(std::path::PathBuf, std::path::PathBuf)> {
    let (blink, special) = (
        bench.join("bench-blink.onnx"),
        bench.join("bench-special.onnx"),
    );
    // Models from before the int8 copies are made again, to have them.
    let copies = [&blink, &special]
        .iter()
        .all(|m| m.with_extension("int8.onnx").exists());
    if blink.exists() && special.exists() && copies {
        return Some((blink, special));
    }
    if !cfg!(feature = "train") {
        return None;
    }
    let dir = tempfile::tempdir().unwrap();
    eprintln!("training full-width classifiers ...");
    let db = sample_catalog(dir.path(), Some(&["--no-iris"]));
    let once = ["--epochs", "1", "--patience", "0", "--restart"];
    // Three epochs at a higher rate: one leaves the eye model's outputs so
    // near 0.5 that its int8 copy flips decisions and is not kept.
    let mut args = vec!["train", "blink", "--out", blink.to_str().unwrap()];
    args.extend_from_slice(&[
        "--epochs",
        "3",
        "--lr",
        "1e-3",
        "--patience",
        "0",
        "--restart",
    ]);
    run(&db, &args);
    run(&db, &["label", "2", "puff"]);
    run(&db, &["label", "3", "sneer"]);
    let mut args = vec!["train", "special", "--out", special.to_str().unwrap()];
    args.extend_from_slice(&once);
    run(&db, &args);
    Some((blink, special))
}
