//! Unit tests on small models written here in dlib's format, plus damaged copies of them
//! and of the start of the real model file.

use super::dlib_format::writer;
use super::*;
use image::{GrayImage, Luma, RgbImage};

/// A model held as plain data, written out in dlib's `shape_predictor` layout.
#[derive(Clone)]
struct Model {
    initial: Vec<f32>,
    cascades: Vec<CascadeData>,
}

/// A tree: its splits (idx1, idx2, thresh) and its leaves.
type TreeData = (Vec<(u64, u64, f32)>, Vec<Vec<f32>>);

#[derive(Clone)]
struct CascadeData {
    trees: Vec<TreeData>,
    anchors: Vec<u64>,
    deltas: Vec<[f32; 2]>,
}

impl Model {
    fn bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        writer::signed(&mut out, 1);
        writer::column(&mut out, &self.initial);
        writer::unsigned(&mut out, self.cascades.len() as u64);
        for c in &self.cascades {
            writer::unsigned(&mut out, c.trees.len() as u64);
            for (splits, leaves) in &c.trees {
                writer::unsigned(&mut out, splits.len() as u64);
                for &(a, b, t) in splits {
                    writer::unsigned(&mut out, a);
                    writer::unsigned(&mut out, b);
                    writer::float(&mut out, t);
                }
                writer::unsigned(&mut out, leaves.len() as u64);
                for l in leaves {
                    writer::column(&mut out, l);
                }
            }
        }
        writer::unsigned(&mut out, self.cascades.len() as u64);
        for c in &self.cascades {
            writer::unsigned(&mut out, c.anchors.len() as u64);
            for &a in &c.anchors {
                writer::unsigned(&mut out, a);
            }
        }
        writer::unsigned(&mut out, self.cascades.len() as u64);
        for c in &self.cascades {
            writer::unsigned(&mut out, c.deltas.len() as u64);
            for d in &c.deltas {
                writer::float(&mut out, d[0]);
                writer::float(&mut out, d[1]);
            }
        }
        out
    }
}

/// Three landmarks: a triangle inside the box.
const TRIANGLE: [f32; 6] = [0.25, 0.25, 0.75, 0.25, 0.5, 0.75];

fn zero_leaf() -> Vec<f32> {
    vec![0.0; TRIANGLE.len()]
}

/// A leaf that moves every landmark by (dx, dy) in the box frame.
fn shift_leaf(dx: f32, dy: f32) -> Vec<f32> {
    TRIANGLE.chunks(2).flat_map(|_| [dx, dy]).collect()
}

/// One cascade, one tree with one split on features 0 and 1, each feature sitting
/// exactly on a landmark (0 and 1); left leaf shifts right, right leaf shifts left.
fn one_split_model(thresh: f32) -> Model {
    Model {
        initial: TRIANGLE.to_vec(),
        cascades: vec![CascadeData {
            trees: vec![(
                vec![(0, 1, thresh)],
                vec![shift_leaf(0.1, 0.0), shift_leaf(-0.1, 0.0)],
            )],
            anchors: vec![0, 1],
            deltas: vec![[0.0, 0.0], [0.0, 0.0]],
        }],
    }
}

/// A varied model for the damage tests: two cascades of three depth-2 trees.
fn fuzz_model() -> Model {
    let mut cascades = Vec::new();
    for c in 0..2u64 {
        let mut trees = Vec::new();
        for t in 0..3u64 {
            let splits = (0..3u64)
                .map(|s| ((s + t) % 4, (s + c + 1) % 4, 3.5 - s as f32))
                .collect();
            let leaves = (0..4)
                .map(|l| shift_leaf(0.01 * l as f32, -0.02 * t as f32))
                .collect();
            trees.push((splits, leaves));
        }
        cascades.push(CascadeData {
            trees,
            anchors: vec![0, 1, 2, 1],
            deltas: vec![[0.05, -0.1], [0.0, 0.2], [-0.3, 0.0], [0.125, 0.5]],
        });
    }
    Model {
        initial: TRIANGLE.to_vec(),
        cascades,
    }
}

fn test_image() -> GrayImage {
    GrayImage::from_fn(64, 48, |x, y| Luma([((x * 7 + y * 13) % 256) as u8]))
}

const RECT: DlibRect = DlibRect {
    left: 10,
    top: 20,
    right: 110,
    bottom: 120,
};

#[test]
fn no_trees_gives_the_mean_shape_mapped_to_the_box() {
    let model = Model {
        initial: TRIANGLE.to_vec(),
        cascades: vec![CascadeData {
            trees: vec![(vec![], vec![zero_leaf()])],
            anchors: vec![],
            deltas: vec![],
        }],
    };
    let p = ShapePredictor::from_bytes(&model.bytes()).unwrap();
    assert_eq!(p.num_parts(), 3);
    let expect: Vec<Point> = TRIANGLE
        .chunks(2)
        .map(|q| [10.0 + 100.0 * q[0], 20.0 + 100.0 * q[1]])
        .collect();
    assert_eq!(p.predict(&test_image(), RECT), expect);
    assert_eq!(p.predict_unrounded(&test_image(), RECT), expect);
}

#[test]
fn final_points_round_half_up_like_dlib_point() {
    // dlib::point takes floor(v + 0.5): 22.5 -> 23 and 82.5 -> 83 (round-half-even would
    // give 22 and 82), and -87.5 -> -87 (rounding half away from zero would give -88).
    let model = Model {
        initial: vec![0.125, 0.625, 0.5, 0.5],
        cascades: vec![CascadeData {
            trees: vec![],
            anchors: vec![],
            deltas: vec![],
        }],
    };
    let p = ShapePredictor::from_bytes(&model.bytes()).unwrap();
    let got = p.predict(&test_image(), RECT);
    assert_eq!(got, vec![[23.0, 83.0], [60.0, 70.0]]);
    let left = DlibRect {
        left: -100,
        top: 20,
        right: 0,
        bottom: 120,
    };
    assert_eq!(p.predict(&test_image(), left)[0], [-87.0, 83.0]);
    assert_eq!(p.predict_unrounded(&test_image(), left)[0], [-87.5, 82.5]);
}

#[test]
fn split_goes_left_when_the_difference_exceeds_the_threshold() {
    // Landmark 0 sits at pixel (35, 45), landmark 1 at (85, 45) with RECT.
    let mut img = GrayImage::new(128, 128);
    img.put_pixel(35, 45, Luma([200]));
    img.put_pixel(85, 45, Luma([10]));
    let p = ShapePredictor::from_bytes(&one_split_model(50.0).bytes()).unwrap();
    // 200 - 10 = 190 > 50: left child, leaf 0, a shift of +0.1 * 100 px.
    assert_eq!(p.predict(&img, RECT)[0], [45.0, 45.0]);
    // Equal to the threshold is not greater: right child, leaf 1.
    let p = ShapePredictor::from_bytes(&one_split_model(190.0).bytes()).unwrap();
    assert_eq!(p.predict(&img, RECT)[0], [25.0, 45.0]);
    // Swapped brightness: 10 - 200 < 50, right.
    img.put_pixel(35, 45, Luma([10]));
    img.put_pixel(85, 45, Luma([200]));
    let p = ShapePredictor::from_bytes(&one_split_model(50.0).bytes()).unwrap();
    assert_eq!(p.predict(&img, RECT)[1], [75.0, 45.0]);
}

#[test]
fn pixels_outside_the_image_read_as_zero() {
    // Shift the box so landmark 0 falls left of the image and landmark 1 inside on a
    // bright pixel: 0 - 100 > -5 is false, so the right leaf.
    let rect = DlibRect {
        left: -40,
        top: 20,
        right: 60,
        bottom: 120,
    };
    let mut img = GrayImage::new(64, 64);
    img.put_pixel(35, 45, Luma([100]));
    let p = ShapePredictor::from_bytes(&one_split_model(-5.0).bytes()).unwrap();
    assert_eq!(p.predict(&img, rect)[1], [25.0, 45.0]);
    // Both landmarks inside, on equal pixels: 100 - 100 = 0 > -5, left.
    let mut img = GrayImage::new(64, 64);
    img.put_pixel(10, 45, Luma([100]));
    img.put_pixel(60, 45, Luma([100]));
    let rect = DlibRect {
        left: -15,
        top: 20,
        right: 85,
        bottom: 120,
    };
    assert_eq!(p.predict(&img, rect)[1], [70.0, 45.0]);
}

#[test]
fn later_cascades_turn_feature_offsets_with_the_shape() {
    // Cascade 0 turns the triangle by 90 degrees about its centroid; cascade 1 reads one
    // feature at offset (0.1, 0) from landmark 0 in the mean shape's frame, which after the
    // turn points along +y. A bright pixel there (and not at +x) sends its split left.
    let (cx, cy) = (0.5f32, 0.41666666);
    let turned: Vec<f32> = TRIANGLE
        .chunks(2)
        .flat_map(|q| {
            let (x, y) = (q[0] - cx, q[1] - cy);
            [cx - y, cy + x]
        })
        .collect();
    let delta: Vec<f32> = turned.iter().zip(&TRIANGLE).map(|(t, i)| t - i).collect();
    let model = Model {
        initial: TRIANGLE.to_vec(),
        cascades: vec![
            CascadeData {
                trees: vec![(vec![], vec![delta])],
                anchors: vec![],
                deltas: vec![],
            },
            CascadeData {
                // feature 1 is landmark 2 itself, a dark reference
                trees: vec![(
                    vec![(0, 1, 50.0)],
                    vec![shift_leaf(0.0, 0.2), shift_leaf(0.0, -0.2)],
                )],
                anchors: vec![0, 2],
                deltas: vec![[0.1, 0.0], [0.0, 0.0]],
            },
        ],
    };
    let p = ShapePredictor::from_bytes(&model.bytes()).unwrap();
    // Where landmark 0 is after the turn, in pixels.
    let lx = 10.0 + 100.0 * turned[0];
    let ly = 20.0 + 100.0 * turned[1];
    let mut img = GrayImage::new(128, 128);
    img.put_pixel(lx.round() as u32, (ly + 10.0).round() as u32, Luma([255]));
    let got = p.predict(&img, RECT);
    assert_eq!(got[0], [lx.round(), (ly + 20.0).round()]);
    // Bright at +x instead (where an unturned offset would look): right leaf.
    let mut img = GrayImage::new(128, 128);
    img.put_pixel((lx + 10.0).round() as u32, ly.round() as u32, Luma([255]));
    assert_eq!(p.predict(&img, RECT)[0], [lx.round(), (ly - 20.0).round()]);
}

#[test]
fn similarity_of_a_shape_to_itself_is_exactly_the_identity() {
    let p = ShapePredictor::from_bytes(&fuzz_model().bytes()).unwrap();
    assert_eq!(
        similarity_m(&p.initial_shape, &p.initial_shape),
        [1.0, 0.0, 0.0, 1.0]
    );
}

#[test]
fn similarity_recovers_rotation_and_scale() {
    let from: Vec<f32> = vec![0.1, 0.2, 0.9, 0.3, 0.4, 0.8, 0.6, 0.55];
    let (s, th) = (1.7f64, 0.4f64);
    let to: Vec<f32> = from
        .chunks(2)
        .flat_map(|q| {
            let (x, y) = (f64::from(q[0]), f64::from(q[1]));
            [
                (s * (th.cos() * x - th.sin() * y) + 3.0) as f32,
                (s * (th.sin() * x + th.cos() * y) - 1.0) as f32,
            ]
        })
        .collect();
    let m = similarity_m(&from, &to);
    let want = [s * th.cos(), -s * th.sin(), s * th.sin(), s * th.cos()];
    for (g, w) in m.iter().zip(want) {
        assert!((f64::from(*g) - w).abs() < 1e-5, "{m:?} vs {want:?}");
    }
    // For a mirrored target no similarity fits exactly; the result must still be the least
    // squares optimum: turning or scaling it a little only makes the fit worse.
    let mirrored: Vec<f32> = to.chunks(2).flat_map(|q| [-q[0], q[1]]).collect();
    for target in [&to, &mirrored] {
        let m = similarity_m(&from, target);
        let (a, b) = (f64::from(m[0]), f64::from(m[2]));
        let best = fit_residual(&from, target, a, b);
        for (ds, dt) in [(1.01, 0.0), (0.99, 0.0), (1.0, 0.01), (1.0, -0.01)] {
            let (c, s) = (f64::cos(dt), f64::sin(dt));
            let (a2, b2) = (ds * (a * c - b * s), ds * (a * s + b * c));
            assert!(
                best < fit_residual(&from, target, a2, b2),
                "not optimal: {m:?}"
            );
        }
    }
}

/// Sum of squared distances after mapping `from` by [[a, -b], [b, a]] about the centroids.
fn fit_residual(from: &[f32], to: &[f32], a: f64, b: f64) -> f64 {
    let n = (from.len() / 2) as f64;
    let mean = |v: &[f32], k: usize| {
        v.iter()
            .skip(k)
            .step_by(2)
            .map(|&x| f64::from(x))
            .sum::<f64>()
            / n
    };
    let (fx, fy, tx, ty) = (mean(from, 0), mean(from, 1), mean(to, 0), mean(to, 1));
    from.chunks(2)
        .zip(to.chunks(2))
        .map(|(f, t)| {
            let (x, y) = (f64::from(f[0]) - fx, f64::from(f[1]) - fy);
            let (ex, ey) = (
                a * x - b * y - (f64::from(t[0]) - tx),
                b * x + a * y - (f64::from(t[1]) - ty),
            );
            ex * ex + ey * ey
        })
        .sum()
}

#[test]
fn every_truncation_is_an_error() {
    let bytes = fuzz_model().bytes();
    assert!(ShapePredictor::from_bytes(&bytes).is_ok());
    for n in 0..bytes.len() {
        assert!(
            ShapePredictor::from_bytes(&bytes[..n]).is_err(),
            "prefix of {n} bytes parsed"
        );
    }
}

/// A box that reaches past the test image's left and bottom edges.
const PAST_THE_EDGE: DlibRect = DlibRect {
    left: -5,
    top: 3,
    right: 40,
    bottom: 50,
};

/// A small fixed-seed generator for the damage tests (xorshift64).
fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    }
}

#[test]
fn damaged_bytes_never_panic() {
    let bytes = fuzz_model().bytes();
    let img = test_image();
    let rect = PAST_THE_EDGE;
    let try_bytes = |b: &[u8]| {
        if let Ok(p) = ShapePredictor::from_bytes(b) {
            let pts = p.predict(&img, rect);
            assert_eq!(pts.len(), p.num_parts());
        }
    };
    for i in 0..bytes.len() {
        for mask in [0x01u8, 0x08, 0x10, 0x80, 0xFF] {
            let mut b = bytes.clone();
            b[i] ^= mask;
            try_bytes(&b);
        }
    }
    // Several damaged bytes at once, at pseudo-random places.
    let mut next = xorshift(0x9E37_79B9_7F4A_7C15);
    for _ in 0..2000 {
        let mut b = bytes.clone();
        for _ in 0..1 + next() % 4 {
            let i = (next() % b.len() as u64) as usize;
            b[i] = next() as u8;
        }
        try_bytes(&b);
    }
}

#[test]
fn inconsistent_models_are_refused() {
    let base = fuzz_model();
    let check = |m: Model, what: &str| {
        assert!(
            ShapePredictor::from_bytes(&m.bytes()).is_err(),
            "accepted {what}"
        );
    };
    let mut m = base.clone();
    m.cascades[1].anchors[2] = 3;
    check(m, "an anchor past the last landmark");
    let mut m = base.clone();
    m.cascades[0].trees[1].0[2].1 = 4;
    check(m, "a split on a feature that does not exist");
    let mut m = base.clone();
    m.cascades[0].trees[2].1.pop();
    check(m, "a tree with too few leaves");
    let mut m = base.clone();
    m.cascades[1].trees[0].1[1].push(0.0);
    check(m, "a leaf of the wrong size");
    let mut m = base.clone();
    m.cascades[0].deltas.pop();
    check(m, "fewer offsets than anchors");
    let mut m = base.clone();
    m.initial.push(0.5);
    check(m, "an odd-sized mean shape");
    let mut m = base.clone();
    m.cascades[0].trees[0].1[0][0] = f32::NAN;
    check(m, "a NaN leaf");
    let mut m = base.clone();
    m.cascades[1].deltas[0][1] = f32::INFINITY;
    check(m, "an infinite offset");
    let mut b = base.bytes();
    b[1] = 2; // version 2
    assert!(ShapePredictor::from_bytes(&b).is_err());
}

#[test]
fn truncations_of_the_real_model_are_errors() {
    use std::io::Read;
    let path = ShapePredictor::default_path();
    let Ok(file) = std::fs::File::open(&path) else {
        eprintln!(
            "{} not present: skipped (setup installs libdlib-data)",
            path.display()
        );
        return;
    };
    let mut head = Vec::new();
    file.take(1 << 20).read_to_end(&mut head).unwrap();
    assert_eq!(head.len(), 1 << 20, "the model file is shorter than 1 MB");
    let mut lengths: Vec<usize> = (0..=600).collect();
    lengths.extend((1..=40).map(|k| k * head.len() / 40 - k % 3));
    for n in lengths {
        assert!(
            ShapePredictor::from_bytes(&head[..n]).is_err(),
            "prefix of {n} bytes parsed"
        );
    }
}

#[test]
fn a_missing_file_names_itself_and_the_setup_step() {
    let path = Path::new("/nonexistent/shape_predictor_68_face_landmarks.dat");
    let err = format!("{:#}", ShapePredictor::load(path).unwrap_err());
    assert!(
        err.contains("/nonexistent/shape_predictor_68_face_landmarks.dat"),
        "{err}"
    );
    assert!(
        err.contains("bash scripts/setup.sh") && err.contains("libdlib-data"),
        "{err}"
    );
}

#[test]
fn grey_is_the_integer_mean_of_rgb() {
    let mut img = RgbImage::new(3, 1);
    img.put_pixel(0, 0, image::Rgb([255, 255, 254]));
    img.put_pixel(1, 0, image::Rgb([1, 1, 0]));
    img.put_pixel(2, 0, image::Rgb([10, 20, 33]));
    let g = rgb_to_gray_like_dlib(&img);
    assert_eq!(g.as_raw(), &vec![254u8, 0, 21]);
}

#[test]
fn rgb_prediction_equals_prediction_on_dlibs_grey() {
    // Channels that differ, so that any other grey (BT.601, one channel) reads other
    // values, and boxes that reach past every edge of the picture.
    let rgb = RgbImage::from_fn(64, 48, |x, y| {
        image::Rgb([
            ((x * 7 + y * 13) % 256) as u8,
            ((x * 31 + y * 3) % 256) as u8,
            ((x * y + 5) % 256) as u8,
        ])
    });
    let gray = rgb_to_gray_like_dlib(&rgb);
    let p = ShapePredictor::from_bytes(&fuzz_model().bytes()).unwrap();
    for rect in [
        RECT,
        DlibRect {
            left: -5,
            top: 3,
            right: 40,
            bottom: 50,
        },
        DlibRect {
            left: 30,
            top: -20,
            right: 90,
            bottom: 70,
        },
    ] {
        assert_eq!(p.predict_rgb(&rgb, rect), p.predict(&gray, rect));
    }
}

#[test]
fn predictor_can_be_shared_across_threads() {
    fn shareable<T: Send + Sync>() {}
    shareable::<ShapePredictor>();
}

/// The fuzz model as a `.dat` file in `dir`, and its parsed form.
fn model_file(dir: &Path, model: &Model) -> (PathBuf, ShapePredictor) {
    let path = dir.join("shape_predictor_test.dat");
    std::fs::write(&path, model.bytes()).unwrap();
    (path, ShapePredictor::from_bytes(&model.bytes()).unwrap())
}

#[test]
fn a_flat_copy_is_made_once_and_loads_as_the_parsed_model() {
    let dir = tempfile::tempdir().unwrap();
    let (path, parsed) = model_file(dir.path(), &fuzz_model());
    let copy = flat::copy_path(dir.path(), &path);
    assert!(!copy.exists());
    assert_eq!(
        ShapePredictor::load_cached(&path, dir.path()).unwrap(),
        parsed
    );
    let made = std::fs::read(&copy).unwrap();
    let key = flat::SourceKey::of(&path).unwrap();
    assert_eq!(made, flat::to_bytes(&parsed, key));
    // The second load reads the copy: what it holds is what the parser gave.
    assert_eq!(read_flat(&copy, key), Some(parsed));
    assert_eq!(
        ShapePredictor::load_cached(&path, dir.path()).unwrap(),
        read_flat(&copy, key).unwrap()
    );
    // No temporary file is left beside it.
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

#[test]
fn a_flat_copy_of_another_file_or_a_damaged_one_is_made_again() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = model_file(dir.path(), &fuzz_model());
    ShapePredictor::load_cached(&path, dir.path()).unwrap();
    let copy = flat::copy_path(dir.path(), &path);
    // The model file replaced by another: the copy of the old one is not used.
    let mut other = fuzz_model();
    other.cascades[1].trees[2].1[3] = shift_leaf(0.5, 0.25);
    std::thread::sleep(std::time::Duration::from_millis(20));
    let (_, parsed_other) = model_file(dir.path(), &other);
    let key = flat::SourceKey::of(&path).unwrap();
    assert!(read_flat(&copy, key).is_none(), "a stale copy was taken");
    assert_eq!(
        ShapePredictor::load_cached(&path, dir.path()).unwrap(),
        parsed_other
    );
    assert_eq!(
        std::fs::read(&copy).unwrap(),
        flat::to_bytes(&parsed_other, key)
    );
    // A damaged copy (one bit, or cut short) is refused, and replaced by a sound one.
    let sound = std::fs::read(&copy).unwrap();
    for damage in [0usize, 1, 2] {
        let mut bad = sound.clone();
        match damage {
            0 => bad[sound.len() / 2] ^= 0x10,
            1 => bad.truncate(sound.len() - 3),
            _ => bad[9] ^= 0x01,
        }
        std::fs::write(&copy, &bad).unwrap();
        assert!(read_flat(&copy, key).is_none(), "damage {damage} was read");
        assert_eq!(
            ShapePredictor::load_cached(&path, dir.path()).unwrap(),
            parsed_other
        );
        assert_eq!(std::fs::read(&copy).unwrap(), sound, "damage {damage}");
    }
    // A folder the copy cannot be written to changes nothing but the time taken.
    let not_a_dir = dir.path().join("file");
    std::fs::write(&not_a_dir, b"x").unwrap();
    assert_eq!(
        ShapePredictor::load_cached(&path, &not_a_dir).unwrap(),
        parsed_other
    );
    // A missing model file is the parser's error, naming it.
    let missing = dir.path().join("missing.dat");
    let err = format!(
        "{:#}",
        ShapePredictor::load_cached(&missing, dir.path()).unwrap_err()
    );
    assert!(
        err.contains("missing.dat") && err.contains("setup.sh"),
        "{err}"
    );
}

/// Damage behind a checksum that matches it (as a writer with a bug would leave): every
/// count, index and value is checked again, so a copy either loads as a model that predicts
/// without fault or is refused. Fails if `check` leaves out an index `run` relies on.
#[test]
fn property_damaged_flat_copies_with_matching_checksums_never_fault() {
    let parsed = ShapePredictor::from_bytes(&fuzz_model().bytes()).unwrap();
    let key = flat::SourceKey {
        len: 1,
        secs: 2,
        nanos: 3,
    };
    let sound = flat::to_bytes(&parsed, key);
    let img = test_image();
    let rect = PAST_THE_EDGE;
    let mut next = xorshift(0x2545_F491_4F6C_DD1D);
    let (mut loaded, mut refused) = (0, 0);
    for case in 0..4000 {
        let mut b = sound.clone();
        match case % 4 {
            // A few bytes set to random values.
            0 | 1 => {
                for _ in 0..1 + next() % 4 {
                    let i = flat::HEADER + (next() as usize) % (b.len() - flat::HEADER);
                    b[i] = next() as u8;
                }
            }
            // A 4-byte word set to a small or huge count or index.
            2 => {
                let i = flat::HEADER + (next() as usize) % (b.len() - flat::HEADER - 4);
                let v =
                    [0u32, 1, 2, 3, 4, 5, 7, 8, 255, u32::MAX, 0x7FC0_0000][next() as usize % 11];
                b[i..i + 4].copy_from_slice(&v.to_le_bytes());
            }
            // Cut short.
            _ => b.truncate(flat::HEADER + (next() as usize) % (b.len() - flat::HEADER)),
        }
        flat::reseal(&mut b);
        match flat::from_bytes(&b, key) {
            Ok(p) => {
                loaded += 1;
                assert_eq!(p.predict(&img, rect).len(), p.num_parts());
            }
            Err(_) => refused += 1,
        }
    }
    // Both outcomes are reached: the damage is not all caught by one check.
    assert!(
        loaded > 100 && refused > 100,
        "{loaded} loaded, {refused} refused"
    );
    // Unsealed damage is the checksum's to catch; the wrong source key is refused too.
    let mut b = sound.clone();
    b[flat::HEADER + 5] ^= 0x40;
    assert!(flat::from_bytes(&b, key).is_err());
    let other = flat::SourceKey { len: 9, ..key };
    assert!(flat::from_bytes(&sound, other).is_err());
    assert_eq!(flat::from_bytes(&sound, key).unwrap(), parsed);
}

#[test]
fn threads_making_the_flat_copy_at_once_leave_one_sound_copy() {
    let dir = tempfile::tempdir().unwrap();
    let (path, parsed) = model_file(dir.path(), &fuzz_model());
    std::thread::scope(|s| {
        for _ in 0..8 {
            s.spawn(|| {
                assert_eq!(
                    ShapePredictor::load_cached(&path, dir.path()).unwrap(),
                    parsed
                );
            });
        }
    });
    let key = flat::SourceKey::of(&path).unwrap();
    let copy = flat::copy_path(dir.path(), &path);
    assert_eq!(std::fs::read(&copy).unwrap(), flat::to_bytes(&parsed, key));
    // The model file, the copy, and no part left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    // The part a killed writer left is removed when the copy is next made.
    let dead = dir.path().join(format!(
        ".shape_predictor_test.dat.flat.tmp-{}",
        u32::MAX - 1
    ));
    std::fs::write(&dead, b"half a copy").unwrap();
    std::fs::write(&copy, b"damaged").unwrap();
    assert_eq!(
        ShapePredictor::load_cached(&path, dir.path()).unwrap(),
        parsed
    );
    assert!(!dead.exists());
    assert_eq!(std::fs::read(&copy).unwrap(), flat::to_bytes(&parsed, key));
}
