//! Face-stage benchmark: `cargo bench --bench face`.
//!
//! Prints, in one run:
//! - ms per frame of each step (decode, RGB beside the scaler's conversion, detect, landmarks, align + crops
//!   with the face crop beside its one-sample-at-a-time definition,
//!   iris for both eyes, pose), one thread, on real footage at 720p (py-feat's
//!   WolfgangLanger_Pexels.mp4 scaled to 1280x720 by the ffmpeg CLI);
//! - end to end, `facereel decode` (decode + face stage on two workers) frames/s, best
//!   of three rounds through all the rows,
//!   on the same clip, without the iris model (the goal's pipeline: decode +
//!   detect + landmarks + alignment, goal >= 100 fps on 2 cores) and with it,
//!   and the same on a copy resampled to 30 fps before encoding (no repeated
//!   pictures on the 30 fps grid);
//! - the Rust landmark predictor against dlib's C++ predictor (PyPI dlib-bin,
//!   scripts/dlib_reference.py) on the same boxes, ms per face, as a ratio (goal <= 1.0).

mod common;

use facereel::face::align::{
    eye_crop, face_crop, face_crop_one_sample_at_a_time, Similarity, Template,
};
use facereel::face::detect::{Detector, DetectorConfig};
use facereel::face::iris::{IrisModel, IrisPrecision};
use facereel::face::landmarks::{rgb_to_gray_like_dlib, DlibRect, ShapePredictor};
use facereel::face::pose::head_pose;
use facereel::media::{Fps30Decoder, RgbConverter, Window};
use std::path::Path;
use std::process::Command;
use std::time::Instant;

const BIN: &str = env!("CARGO_BIN_EXE_facereel");

/// Rounds of the end-to-end runs (see where they are timed).
const ROUNDS: usize = 3;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let src = root.join(".cache/data/py-feat/WolfgangLanger_Pexels.mp4");
    assert!(src.exists(), "run scripts/setup.sh first");
    let dir = root.join(".cache/bench");
    std::fs::create_dir_all(&dir).unwrap();
    // The source is 24 fps: on the 30 fps grid every fourth frame repeats a picture,
    // whose record the decode pass copies instead of analysing again. The second clip
    // is resampled to 30 fps before encoding, so every frame is a picture of its own:
    // the figure for footage shot at 30 fps.
    let make = |name: &str, vf: &str| {
        let clip = dir.join(name);
        if !clip.exists() {
            let ok = Command::new("ffmpeg")
                .args([
                    "-v",
                    "error",
                    "-y",
                    "-nostdin",
                    "-i",
                    src.to_str().unwrap(),
                    "-vf",
                    vf,
                ])
                .args([
                    "-c:v",
                    "libx264",
                    "-preset",
                    "veryfast",
                    "-an",
                    clip.to_str().unwrap(),
                ])
                .status()
                .unwrap()
                .success();
            assert!(ok);
        }
        clip
    };
    let clip = make("wolfgang_720p.mp4", "scale=1280:720");
    let clip30 = make("wolfgang_720p30.mp4", "fps=30,scale=1280:720");

    let predictor = ShapePredictor::load(&ShapePredictor::default_path()).unwrap();
    let mut detector =
        Detector::load(&Detector::default_path(), DetectorConfig::default()).unwrap();
    let mut iris = IrisModel::load(&IrisModel::default_path()).unwrap();
    let mut iris_batch = IrisModel::load(&IrisModel::path_for(IrisPrecision::Float)).unwrap();
    let mut iris_int8 = IrisModel::load(&IrisModel::path_for(IrisPrecision::Int8)).unwrap();
    assert!(
        iris_batch.batched(),
        "run scripts/setup.sh: the batch iris model is missing"
    );
    let (mut t_batch, mut t_int8) = (0.0, 0.0);
    let template = Template::default_template().unwrap();
    let tpts = template.points();
    let mapping = facereel::face::pipeline::BoxMapping::default_mapping().unwrap();

    let mut dec = Fps30Decoder::open(&clip, Window::whole()).unwrap();
    let mut rgb = RgbConverter::new();
    // The reference: the scaler's conversion of the same frames (the same pixels).
    let mut scaler = RgbConverter::scaler_only();
    let (mut t_rgb, mut t_scaler) = (0.0, 0.0);
    // And the face crop one sample at a time beside its vector kernel (the same bytes).
    let (mut t_crop, mut t_crop_ref) = (0.0, 0.0);
    let (mut t_dec, mut t_det, mut t_lm, mut t_align, mut t_iris, mut t_pose) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut frames, mut faces) = (0u32, 0u32);
    let mut boxes: Vec<DlibRect> = Vec::new();
    let mut first_frame: Option<image::RgbImage> = None;
    loop {
        let t = Instant::now();
        let Some(f) = dec.next_frame().unwrap() else {
            break;
        };
        t_dec += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let img = rgb.convert(f.frame, f.rotation).unwrap().into_image();
        t_rgb += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let reference = scaler.convert(f.frame, f.rotation).unwrap();
        t_scaler += t.elapsed().as_secs_f64();
        assert!(
            reference.data == *img.as_raw(),
            "frame {frames}: the RGB conversion differs from the scaler's"
        );
        scaler.recycle(reference.data);
        frames += 1;
        let t = Instant::now();
        let dets = detector.detect(&img).unwrap();
        t_det += t.elapsed().as_secs_f64();
        let Some(d) = dets.first() else {
            rgb.recycle(img.into_raw());
            continue;
        };
        faces += 1;
        let t = Instant::now();
        let rect = mapping.apply(d);
        let lm = predictor.predict_rgb(&img, rect);
        t_lm += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let s = Similarity::fit(&lm, &tpts).unwrap();
        let _crops = (
            face_crop(&img, &s),
            eye_crop(&img, &s, &template, true),
            eye_crop(&img, &s, &template, false),
        );
        t_align += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let one_by_one = face_crop_one_sample_at_a_time(&img, &s);
        t_crop_ref += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let crop = face_crop(&img, &s);
        t_crop += t.elapsed().as_secs_f64();
        assert!(
            crop == one_by_one,
            "frame {frames}: the face crop differs from its definition"
        );
        let t = Instant::now();
        iris.predict(&img, (lm[36], lm[39]), false).unwrap();
        iris.predict(&img, (lm[42], lm[45]), true).unwrap();
        t_iris += t.elapsed().as_secs_f64();
        let t = Instant::now();
        iris_batch
            .predict_pair(&img, (lm[36], lm[39]), (lm[42], lm[45]))
            .unwrap();
        t_batch += t.elapsed().as_secs_f64();
        let t = Instant::now();
        iris_int8
            .predict_pair(&img, (lm[36], lm[39]), (lm[42], lm[45]))
            .unwrap();
        t_int8 += t.elapsed().as_secs_f64();
        let t = Instant::now();
        head_pose(&lm, img.width(), img.height());
        t_pose += t.elapsed().as_secs_f64();
        if boxes.len() < 4 && frames % 100 == 1 {
            boxes.push(rect);
        }
        if first_frame.is_none() {
            first_frame = Some(img.clone());
        }
        // As the decode pass does: the next conversion reuses the buffer.
        rgb.recycle(img.into_raw());
    }
    let ms = |t: f64, n: u32| 1000.0 * t / n.max(1) as f64;
    println!("face stage, {frames} frames of real footage at 1280x720 ({faces} with a face), one thread, ms per frame:");
    println!("  decode           {:7.2}", ms(t_dec, frames));
    println!(
        "  RGB              {:7.2}  (the scaler, the same pixels: {:.2}; scaler / this: {:.2})",
        ms(t_rgb, frames),
        ms(t_scaler, frames),
        t_scaler / t_rgb
    );
    println!("  detect           {:7.2}", ms(t_det, frames));
    println!(
        "  landmarks        {:7.2}  (grey read from the RGB frame)",
        ms(t_lm, faces)
    );
    println!("  align + crops    {:7.2}", ms(t_align, faces));
    println!(
        "    face crop      {:7.2}  (one sample at a time, the same bytes: {:.2}; that / this: {:.2})",
        ms(t_crop, faces),
        ms(t_crop_ref, faces),
        t_crop_ref / t_crop
    );
    println!("  iris (2 eyes)    {:7.2}", ms(t_iris, faces));
    println!(
        "    one batch      {:7.2}  ({:.2}x the two inferences)",
        ms(t_batch, faces),
        t_batch / t_iris
    );
    println!(
        "    int8, batch    {:7.2}  ({:.2}x the two float inferences)",
        ms(t_int8, faces),
        t_int8 / t_iris
    );
    println!("  pose             {:7.2}", ms(t_pose, faces));
    let total = ms(t_dec + t_rgb + t_det, frames) + ms(t_lm + t_align + t_iris + t_pose, faces);
    println!(
        "  total            {total:7.2}  -> {:.0} frames/s on one thread",
        1000.0 / total
    );

    // End to end through the binary, two workers.
    let tmp = tempfile::tempdir().unwrap();
    let db = tmp.path().join("bench.db");
    let run = |args: &[&str]| {
        let o = Command::new(BIN)
            .args(args)
            .env("FACEREEL_DB", &db)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    };
    common::catalog_of(&db, &[&clip, &clip30]);
    // The stage without iris (decode + detect + landmarks + alignment; crops are
    // rebuilt on demand, not in this pass: their cost is in the table above),
    // then the whole stage with the iris model; clip 2 is the 30 fps one. Tracking
    // (the default) beside detection on every frame in the same run.
    let every = ["--detect", "every-frame"];
    let track = ["--detect", "track"];
    let int8 = ["--detect", "track", "--iris", "int8"];
    let mut rates: Vec<f64> = Vec::new();
    let rows = [
        (
            "without iris, every frame detected",
            "1",
            false,
            &every[..],
            100.0,
        ),
        ("without iris, tracked", "1", false, &track[..], 100.0),
        (
            "whole stage, every frame detected",
            "1",
            true,
            &every[..],
            150.0,
        ),
        ("whole stage, tracked", "1", true, &track[..], 150.0),
        (
            "whole stage, 30 fps source, every frame detected",
            "2",
            true,
            &every[..],
            150.0,
        ),
        (
            "whole stage, 30 fps source, tracked",
            "2",
            true,
            &track[..],
            150.0,
        ),
        (
            "whole stage, 30 fps source, tracked, int8 iris",
            "2",
            true,
            &int8[..],
            150.0,
        ),
    ];
    // Three rounds through all the rows, each row keeping its best: the machine's speed
    // drifts by 10-15% within minutes, and alternating spreads that drift over every row.
    let mut best = vec![(f64::INFINITY, f64::NAN); rows.len()];
    for _ in 0..ROUNDS {
        for ((_, clip_id, iris, detect, _), best) in rows.iter().zip(best.iter_mut()) {
            let mut args = vec!["decode", clip_id, "--force"];
            if !iris {
                args.push("--no-iris");
            }
            args.extend_from_slice(detect);
            let t = Instant::now();
            let out = run(&args);
            let secs = t.elapsed().as_secs_f64();
            // The frame count of this clip, from the decode's own report.
            let n: f64 = out
                .split_whitespace()
                .zip(out.split_whitespace().skip(1))
                .find(|(_, w)| *w == "frames")
                .and_then(|(n, _)| n.parse().ok())
                .unwrap_or(f64::NAN);
            if secs < best.0 {
                *best = (secs, n);
            }
        }
    }
    for ((what, _, _, detect, goal), (secs, n)) in rows.into_iter().zip(best) {
        let fps = n / secs;
        let against = if detect == int8 {
            format!(
                ", {:.2}x the float iris, {:.2}x detection on every frame with it",
                fps / rates.last().copied().unwrap_or(f64::NAN),
                fps / rates[rates.len().saturating_sub(2)]
            )
        } else if detect == track {
            format!(
                ", {:.2}x detection on every frame",
                fps / rates.last().copied().unwrap_or(f64::NAN)
            )
        } else {
            String::new()
        };
        rates.push(fps);
        println!(
            "facereel decode + face stage {what}, 2 workers: {n} frames in {secs:.2} s = {fps:.0} frames/s \
             (goal >= {goal}: {:.2}x{against}; best of {ROUNDS}, alternating; includes loading the models)",
            fps / goal
        );
    }

    // Predictor against dlib's C++ on the same picture and boxes.
    let img = first_frame.unwrap();
    let png = tmp.path().join("frame.png");
    img.save(&png).unwrap();
    let gray = rgb_to_gray_like_dlib(&img);
    let py = root.join(".cache/venv-ref/bin/python");
    let mut args: Vec<String> = vec![
        root.join("scripts/dlib_reference.py").display().to_string(),
        "--time".into(),
        "300".into(),
        png.display().to_string(),
    ];
    for b in &boxes {
        args.extend(
            [b.left, b.top, b.right, b.bottom]
                .iter()
                .map(|v| v.to_string()),
        );
    }
    let out = Command::new(&py)
        .args(&args)
        .output()
        .expect("reference venv (scripts/setup.sh)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    println!("\nlandmark predictor, ms per face (best of 5 x 300 calls), same picture and boxes:");
    println!(
        "  {:<24} {:>8} {:>8} {:>7}",
        "box", "facereel", "dlib", "ratio"
    );
    for (b, face) in boxes.iter().zip(v["faces"].as_array().unwrap()) {
        let mut best = f64::MAX;
        for _ in 0..5 {
            let t = Instant::now();
            for _ in 0..300 {
                std::hint::black_box(predictor.predict(&gray, *b));
            }
            best = best.min(t.elapsed().as_secs_f64() * 1000.0 / 300.0);
        }
        let theirs = face["ms_per_face"].as_f64().unwrap();
        let name = format!("[{}, {}, {}, {}]", b.left, b.top, b.right, b.bottom);
        println!(
            "  {name:<24} {best:>8.3} {theirs:>8.3} {:>7.2}",
            best / theirs
        );
    }
}
