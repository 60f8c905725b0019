//! Face detection (BlazeFace) and iris (MediaPipe iris landmark) on real
//! photos and real video, through ONNX Runtime.
//!
//! Data (fetched and checked by `scripts/setup.sh`, step `setup.d/20-models.sh`):
//! - scikit-image's `astronaut.png` (512x512, one face);
//! - insightface's `t1.jpg` (1280x886, six people round a table) and py-feat's
//!   `multi_face.jpg` (1000x667, five people);
//! - py-feat's `face_noface.mov` and `noface_face.mov` (960x540): a man
//!   talking to the camera, a black frame, and the animated title of a cartoon.
//!
//! Every position asserted below was read by eye from the pictures (zoomed,
//! with a pixel grid), never copied from the code's output; tolerances are
//! a few pixels on faces about 90 px wide.

use crate::common::real_in;
use facereel::face::detect::{Detection, Detector, DetectorConfig};
use facereel::face::iris::IrisModel;
use facereel::face::Point;
use facereel::media::{Fps30Decoder, RgbConverter, Window};
use image::RgbImage;
use std::path::{Path, PathBuf};

fn model(path: PathBuf) -> PathBuf {
    assert!(
        path.is_file(),
        "{} is missing: run `bash scripts/setup.sh`",
        path.display()
    );
    path
}

fn photo(pkg: &str, name: &str) -> RgbImage {
    image::open(real_in(pkg, name))
        .expect("test photo decodes")
        .to_rgb8()
}

fn front() -> Detector {
    Detector::load(&model(Detector::default_path()), DetectorConfig::default())
        .expect("front model loads")
}

fn far() -> Detector {
    Detector::load(&model(Detector::back_path()), DetectorConfig::far()).expect("back model loads")
}

fn dist(a: Point, b: Point) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn inside(d: &Detection, p: Point) -> bool {
    p[0] >= d.bbox.x0 && p[0] <= d.bbox.x1 && p[1] >= d.bbox.y0 && p[1] <= d.bbox.y1
}

// Astronaut (Eileen Collins), read by eye: iris centres at (203, 101) (her
// right eye, on the image's left) and (246.5, 102); nose tip (225, 125); mouth
// centre (222, 146); cheeks at x 182 and 264, hairline y 80, chin y 180.
const AST_RIGHT_EYE: Point = [203.0, 101.0];
const AST_LEFT_EYE: Point = [246.5, 102.0];
const AST_NOSE: Point = [225.0, 125.0];
const AST_MOUTH: Point = [222.0, 146.0];
const AST_FACE_CENTRE: Point = [223.0, 130.0];

fn check_astronaut(d: &Detection) {
    let [re, le, nose, mouth, rear, lear] = d.keypoints;
    assert!(dist(d.bbox.center(), AST_FACE_CENTRE) < 12.0, "{d:?}");
    assert!((70.0..130.0).contains(&d.bbox.width()), "{d:?}");
    assert!((70.0..130.0).contains(&d.bbox.height()), "{d:?}");
    assert!(dist(re, AST_RIGHT_EYE) < 8.0, "right eye {re:?}");
    assert!(dist(le, AST_LEFT_EYE) < 8.0, "left eye {le:?}");
    assert!(dist(nose, AST_NOSE) < 8.0, "nose {nose:?}");
    assert!(dist(mouth, AST_MOUTH) < 8.0, "mouth {mouth:?}");
    // Geometry: the person's right eye and ear are on the image's left; eyes
    // above the nose above the mouth.
    assert!(re[0] < le[0] && rear[0] < lear[0]);
    assert!(re[1].max(le[1]) < nose[1] && nose[1] < mouth[1]);
    for p in [re, le, nose, mouth] {
        assert!(inside(d, p), "{p:?} outside {d:?}");
    }
}

#[test]
fn astronaut_one_face_with_keypoints_in_place() {
    let img = photo("scikit-image", "astronaut.png");
    let dets = front().detect(&img).unwrap();
    assert_eq!(dets.len(), 1, "{dets:?}");
    assert!(dets[0].score > 0.75);
    check_astronaut(&dets[0]);
    // The far-face set-up sees the same single face.
    let dets = far().detect(&img).unwrap();
    assert_eq!(dets.len(), 1, "{dets:?}");
    check_astronaut(&dets[0]);
}

/// Each truth centre is matched by exactly one detection (centre within
/// `tol` px), and no detection is left over.
fn match_faces(dets: &[Detection], truth: &[Point], tol: f32) {
    assert_eq!(dets.len(), truth.len(), "{dets:?}");
    for t in truth {
        let hits: Vec<_> = dets
            .iter()
            .filter(|d| dist(d.bbox.center(), *t) < tol)
            .collect();
        assert_eq!(hits.len(), 1, "face at {t:?}: {hits:?} of {dets:?}");
        let d = hits[0];
        // Keypoints sit on the face, eyes above the mouth.
        assert!(inside(d, d.keypoints[0]) && inside(d, d.keypoints[1]));
        assert!(d.keypoints[0][1].max(d.keypoints[1][1]) < d.keypoints[3][1]);
    }
    for w in dets.windows(2) {
        assert!(w[0].score >= w[1].score, "not sorted by score");
    }
}

#[test]
fn t1_six_faces_with_the_back_model_and_tiles() {
    // Face centres read by eye, left to right: the woman with cards (left),
    // the dark-haired woman standing, the man in grey, the laughing man in red,
    // the man standing (top right), the blonde woman (right).
    let truth = [
        [110.0, 335.0],
        [322.0, 215.0],
        [518.0, 350.0],
        [798.0, 415.0],
        [958.0, 135.0],
        [1180.0, 340.0],
    ];
    let dets = far().detect(&photo("insightface", "t1.jpg")).unwrap();
    match_faces(&dets, &truth, 30.0);
}

#[test]
fn multi_face_five_faces_with_the_back_model() {
    // py-feat's group photo; face centres read by eye: the man with sunglasses,
    // the woman front left, the curly-haired boy, the woman centre, the woman right.
    let truth = [
        [262.0, 125.0],
        [360.0, 305.0],
        [478.0, 272.0],
        [585.0, 375.0],
        [738.0, 360.0],
    ];
    let dets = far().detect(&photo("py-feat", "multi_face.jpg")).unwrap();
    match_faces(&dets, &truth, 30.0);
}

/// Per 30 fps frame of `video`: the detections of the front model.
fn detect_video(video: &Path) -> Vec<Vec<Detection>> {
    let mut det = front();
    let mut dec = Fps30Decoder::open(video, Window::whole()).unwrap();
    let mut conv = RgbConverter::new();
    let mut out = Vec::new();
    while let Some(f) = dec.next_frame().unwrap() {
        let rgb = conv.convert(f.frame, f.rotation).unwrap();
        let img = RgbImage::from_raw(rgb.width, rgb.height, rgb.data).expect("RGB frame size");
        out.push(det.detect(&img).unwrap());
    }
    out
}

/// Frames with the man hold one face where his face is (centre read by eye
/// from frames 0, 71, 118 and 189: about (450, 270), well inside x 300..600,
/// y 100..400); the cartoon and black frames hold none.
fn check_video(name: &str, frames: usize, man: std::ops::RangeInclusive<usize>) {
    let dets = detect_video(&real_in("py-feat", name));
    assert_eq!(dets.len(), frames, "{name}: 30 fps frame count");
    let mut with_face = 0;
    for (i, d) in dets.iter().enumerate() {
        if man.contains(&i) {
            if let Some(best) = d.first() {
                let c = best.bbox.center();
                assert!(
                    (300.0..600.0).contains(&c[0]) && (100.0..400.0).contains(&c[1]),
                    "{name} frame {i}: face at {c:?}"
                );
                with_face += 1;
            }
            assert!(d.len() <= 1, "{name} frame {i}: {d:?}");
        } else {
            assert!(d.is_empty(), "{name} frame {i} (no person): {d:?}");
        }
    }
    let n = man.count();
    assert!(
        with_face as f32 >= 0.95 * n as f32,
        "{name}: a face in {with_face} of {n} frames of the man"
    );
}

#[test]
fn video_face_then_cartoon() {
    // 0..=71 the man, 72 black, 73..=191 the cartoon's title (looked at as PNGs).
    check_video("face_noface.mov", 192, 0..=71);
}

#[test]
fn video_cartoon_then_face() {
    // 0..=117 the cartoon's title, 118..=189 the man, 190 black.
    check_video("noface_face.mov", 191, 118..=189);
}

// Astronaut's eye corners read by eye (zoomed 8x with a 5 px grid): her right
// eye (image left) from (191, 101) to (212, 101), her left eye from (236, 103)
// to (256, 103). Visible iris radius about 4 px.
const AST_RIGHT_CORNERS: (Point, Point) = ([191.0, 101.0], [212.0, 101.0]);
const AST_LEFT_CORNERS: (Point, Point) = ([236.0, 103.0], [256.0, 103.0]);

#[test]
fn iris_centres_on_the_astronaut() {
    let img = photo("scikit-image", "astronaut.png");
    let mut m = IrisModel::load(&model(IrisModel::default_path())).unwrap();
    // The model is trained on the eye on the image's left: the other one is mirrored.
    for (corners, mirror, truth) in [
        (AST_RIGHT_CORNERS, false, AST_RIGHT_EYE),
        (AST_LEFT_CORNERS, true, AST_LEFT_EYE),
    ] {
        let r = m.predict(&img, corners, mirror).unwrap();
        let c = r.iris[0];
        assert!(dist(c, truth) < 2.5, "iris centre {c:?}, truth {truth:?}");
        // Between the corners, near the corner line.
        assert!(
            c[0] > corners.0[0] + 3.0 && c[0] < corners.1[0] - 3.0,
            "{c:?}"
        );
        assert!((c[1] - corners.0[1]).abs() < 4.0, "{c:?}");
        let radius = r.iris_radius();
        assert!((2.5..7.0).contains(&radius), "iris radius {radius}");
        // Edge points surround the centre: one to each side, one above, one below.
        let xs: Vec<f32> = r.iris[1..].iter().map(|p| p[0] - c[0]).collect();
        let ys: Vec<f32> = r.iris[1..].iter().map(|p| p[1] - c[1]).collect();
        assert!(xs.iter().any(|&d| d > 2.0) && xs.iter().any(|&d| d < -2.0));
        assert!(ys.iter().any(|&d| d > 2.0) && ys.iter().any(|&d| d < -2.0));
        assert_eq!(r.contour.len(), 71);
        // The contour (eyelids and brow) lies around the eye, within the crop.
        let cx = (corners.0[0] + corners.1[0]) / 2.0;
        let half = 2.3 * (corners.1[0] - corners.0[0]) / 2.0 + 1.0;
        for p in &r.contour {
            assert!(
                (p[0] - cx).abs() < half && (p[1] - c[1]).abs() < half,
                "{p:?}"
            );
        }

        // Mirroring the crop changes what the model sees, not where the iris is.
        let flipped = m.predict(&img, corners, !mirror).unwrap();
        assert!(
            dist(flipped.iris[0], c) < 1.5,
            "mirrored {:?} vs {c:?}",
            flipped.iris[0]
        );
        // The order of the corners does not matter.
        let swapped = m.predict(&img, (corners.1, corners.0), mirror).unwrap();
        assert!(dist(swapped.iris[0], c) < 0.01);
    }
}

#[test]
fn iris_follows_the_detector_eyes() {
    // Eye corners from BlazeFace's eye keypoints instead of the hand-read ones:
    // the eye is about 0.45 inter-eye distances wide in adults.
    let img = photo("scikit-image", "astronaut.png");
    let d = front().detect(&img).unwrap().remove(0);
    let mut m = IrisModel::load(&model(IrisModel::default_path())).unwrap();
    let [re, le, ..] = d.keypoints;
    let half = 0.225 * dist(re, le);
    for (eye, mirror, truth) in [(re, false, AST_RIGHT_EYE), (le, true, AST_LEFT_EYE)] {
        let corners = ([eye[0] - half, eye[1]], [eye[0] + half, eye[1]]);
        let r = m.predict(&img, corners, mirror).unwrap();
        assert!(dist(r.iris[0], truth) < 3.0, "{:?} vs {truth:?}", r.iris[0]);
    }
}

fn err_text<T>(r: anyhow::Result<T>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn malformed_models_are_refused_with_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = DetectorConfig::default();

    // Random bytes (a fixed LCG, so the file is the same on every run).
    let junk = dir.path().join("junk.onnx");
    let mut x: u32 = 12345;
    let bytes: Vec<u8> = (0..4096)
        .map(|_| {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            (x >> 16) as u8
        })
        .collect();
    std::fs::write(&junk, bytes).unwrap();
    let e = err_text(Detector::load(&junk, cfg));
    assert!(
        e.contains("junk.onnx") && e.contains("not a loadable ONNX model"),
        "{e}"
    );
    let e = err_text(IrisModel::load(&junk));
    assert!(e.contains("junk.onnx"), "{e}");

    // A truncated copy of the real detector.
    let full = std::fs::read(model(Detector::default_path())).unwrap();
    let cut = dir.path().join("truncated.onnx");
    std::fs::write(&cut, &full[..full.len() / 2]).unwrap();
    let e = err_text(Detector::load(&cut, cfg));
    assert!(e.contains("truncated.onnx"), "{e}");

    // Valid ONNX, wrong model: the iris model where the detector belongs and back.
    let e = err_text(Detector::load(&model(IrisModel::default_path()), cfg));
    assert!(e.contains("is not a BlazeFace"), "{e}");
    assert!(
        e.contains("expected inputs [Float32[1, 128, 128, 3]]"),
        "{e}"
    );
    assert!(e.contains("[1, 3, 64, 64]"), "{e}");
    let e = err_text(IrisModel::load(&model(Detector::default_path())));
    assert!(e.contains("is not a MediaPipe iris landmark"), "{e}");
    assert!(e.contains("[1, 128, 128, 3]"), "{e}");

    // Missing file: names the setup step.
    let e = err_text(Detector::load(&dir.path().join("nope.onnx"), cfg));
    assert!(e.contains("nope.onnx") && e.contains("setup"), "{e}");

    // Nonsense settings.
    let bad = DetectorConfig {
        score_threshold: 1.5,
        ..cfg
    };
    assert!(Detector::load(&model(Detector::default_path()), bad).is_err());
    let bad = DetectorConfig { tiles: 0, ..cfg };
    assert!(Detector::load(&model(Detector::default_path()), bad).is_err());
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let mut d = front();
    assert!(d.detect(&RgbImage::new(0, 0)).is_err());
    // A tiny and a very thin image are legal: no face, no panic.
    assert!(d.detect(&RgbImage::new(3, 2)).unwrap().is_empty());
    assert!(d.detect(&RgbImage::new(2000, 1)).unwrap().is_empty());
    let mut m = IrisModel::load(&model(IrisModel::default_path())).unwrap();
    let img = photo("scikit-image", "astronaut.png");
    assert!(m
        .predict(&img, ([10.0, 10.0], [10.0, 10.0]), false)
        .is_err());
    assert!(m
        .predict(&img, ([f32::NAN, 10.0], [20.0, 10.0]), false)
        .is_err());
    // An eye crop reaching past the image border repeats the edge and still works.
    let r = m.predict(&img, ([-5.0, 2.0], [15.0, 2.0]), false).unwrap();
    assert_eq!(r.contour.len(), 71);
}

/// Run by `missing_runtime_library_is_an_error` in a child process that
/// points ORT_DYLIB_PATH at a file that does not exist.
#[test]
#[ignore = "run as a child process by missing_runtime_library_is_an_error"]
fn child_load_without_runtime() {
    // Only meaningful in the child, where the runtime path is broken on purpose.
    if std::env::var_os("FACEREEL_TEST_CHILD").is_none() {
        return;
    }
    let e = err_text(Detector::load(
        &Detector::default_path(),
        DetectorConfig::default(),
    ));
    assert!(e.contains("ORT_DYLIB_PATH"), "{e}");
    assert!(e.contains("/nonexistent/libonnxruntime.so"), "{e}");
}

/// `child_load_without_runtime`'s name as the test harness lists it: its
/// module path inside the test binary.
fn child_test_name() -> String {
    let path = module_path!();
    let inside = path.split_once("::").map_or(path, |(_, rest)| rest);
    format!("{inside}::child_load_without_runtime")
}

#[test]
fn missing_runtime_library_is_an_error() {
    // The runtime is loaded once per process, so the failure is shown in a fresh one.
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", &child_test_name(), "--ignored", "--nocapture"])
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .env("FACEREEL_TEST_CHILD", "1")
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("1 passed"), "{text}");
}

/// A frame, and the corners of its face's right and left eye.
type EyeFrame = (RgbImage, (Point, Point), (Point, Point));

/// Eye corners of the faces of `video` (every `every`-th frame), from the face
/// stage without iris, with their frames.
fn eyes_of(video: &Path, every: usize) -> Vec<EyeFrame> {
    use facereel::face::pipeline::{FaceStage, StageOptions};
    let mut stage = FaceStage::load_with(
        FaceStage::load_predictor().unwrap(),
        StageOptions {
            iris: false,
            ..StageOptions::default()
        },
    )
    .unwrap();
    let mut dec = Fps30Decoder::open(video, Window::whole()).unwrap();
    let mut rgb = RgbConverter::new();
    let mut out = Vec::new();
    let mut n = 0;
    while let Some(f) = dec.next_frame().unwrap() {
        n += 1;
        if n % every != 0 {
            continue;
        }
        let img = rgb.convert(f.frame, f.rotation).unwrap().into_image();
        if let Some(r) = stage.analyze(&img).unwrap() {
            let l = &r.landmarks;
            out.push((img, (l[36], l[39]), (l[42], l[45])));
        }
    }
    out
}

/// Real footage (py-feat's man of face_noface.mov and the crying woman of
/// WolfgangLanger_Pexels.mp4, frames the int8 model was not calibrated on
/// as well as some it was): the batch variant setup makes gives the float
/// model's points with both eyes in one inference, and the int8 model's iris
/// centres stay within a third of a pixel of the float model's on average,
/// and within a pixel and a half on every eye.
#[test]
fn real_footage_iris_batch_and_int8_models_against_the_float_model() {
    use facereel::face::iris::{IrisPrecision, IRIS_BATCH_MODEL};
    let dir = IrisModel::default_path().parent().unwrap().to_path_buf();
    let mut single = IrisModel::load(&model(IrisModel::default_path())).unwrap();
    let mut batch = IrisModel::load(&model(dir.join(IRIS_BATCH_MODEL))).unwrap();
    let mut int8 = IrisModel::load(&model(IrisModel::path_for(IrisPrecision::Int8))).unwrap();
    assert!(!single.batched() && batch.batched() && int8.batched());
    let mut faces = eyes_of(&real_in("py-feat", "face_noface.mov"), 3);
    faces.extend(eyes_of(&real_in("py-feat", "WolfgangLanger_Pexels.mp4"), 7));
    assert!(faces.len() >= 80, "{} faces", faces.len());
    let (mut worst_batch, mut d8) = (0.0f32, vec![]);
    for (img, right, left) in &faces {
        let r = single.predict(img, *right, false).unwrap();
        let l = single.predict(img, *left, true).unwrap();
        let (br, bl) = batch.predict_pair(img, *right, *left).unwrap();
        for (a, b) in [(&r, &br), (&l, &bl)] {
            for (p, q) in a
                .iris
                .iter()
                .chain(&a.contour)
                .zip(b.iris.iter().chain(&b.contour))
            {
                worst_batch = worst_batch.max(dist(*p, *q));
            }
        }
        let (qr, ql) = int8.predict_pair(img, *right, *left).unwrap();
        d8.push(dist(r.iris[0], qr.iris[0]));
        d8.push(dist(l.iris[0], ql.iris[0]));
    }
    // Its PRelus are written as convolutions (scripts/iris_variants.py): measured 6e-5 px.
    eprintln!("batch model: points at most {worst_batch:.2e} px from the float model's");
    assert!(
        worst_batch < 0.01,
        "batch model differs by {worst_batch} px"
    );
    d8.sort_by(|a, b| a.total_cmp(b));
    let mean = d8.iter().sum::<f32>() / d8.len() as f32;
    let p95 = d8[(d8.len() - 1) * 95 / 100];
    let max = d8[d8.len() - 1];
    eprintln!(
        "int8 iris centres over {} eyes: mean {mean:.3} px, p95 {p95:.3}, max {max:.3} from the float model's",
        d8.len()
    );
    // Measured: mean 0.26 px, p95 0.57, max 0.89 (eyes 30-60 px wide).
    assert!(
        mean <= 0.35 && max <= 1.5,
        "int8 iris centres: mean {mean:.3} px, max {max:.3}"
    );
}
