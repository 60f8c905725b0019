//! 68 face landmarks with dlib's `shape_predictor`: a reader for its `.dat` files and the
//! cascade of regression trees (Kazemi and Sullivan, 2014) that places the points, computed
//! the way dlib's C++ computes it (dlib/image_processing/shape_predictor.h), so that the
//! points agree with dlib's to the pixel.
//!
//! The model is Debian's `libdlib-data` file, [`ShapePredictor::default_path`]
//! (`bash scripts/setup.sh` installs it). What prediction does, per cascade:
//! 1. the similarity transform (least squares, rotation and scale only) from the mean
//!    shape to the current shape, rounded to `f32` as dlib does;
//! 2. each feature pixel: its offset from its anchor landmark, turned by that transform and
//!    added to the anchor's current position (in `f32`), mapped from the box-normalised
//!    frame into the image (in `f64`), rounded to the nearest pixel (`floor(v + 0.5)`); its
//!    grey value, or 0 outside the image;
//! 3. each tree: from the root, go to child `2i+1` when `pixel[idx1] - pixel[idx2] > thresh`,
//!    else `2i+2`, until past the splits; add that leaf's shape increment to the current
//!    shape, trees in file order.
//!
//! dlib returns integer points (`dlib::point`, rounded the same way); [`ShapePredictor::predict`]
//! returns those, and [`ShapePredictor::predict_unrounded`] the positions before rounding.

mod dlib_format;
mod flat;

use anyhow::{bail, Context, Result};
use dlib_format::Reader;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::Point;

/// dlib's `rectangle`: inclusive pixel coordinates, as dlib's HOG detector returns them
/// (a 100-pixel-wide box has `right == left + 99`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DlibRect {
    /// First column inside the box.
    pub left: i64,
    /// First row inside the box.
    pub top: i64,
    /// Last column inside the box.
    pub right: i64,
    /// Last row inside the box.
    pub bottom: i64,
}

impl DlibRect {
    /// The square of side `side` (at least 1) centred on (`cx`, `cy`), its
    /// corner and side rounded to whole pixels.
    pub fn square(cx: f32, cy: f32, side: f32) -> DlibRect {
        let side = side.max(1.0);
        let left = (cx - side / 2.0).round() as i64;
        let top = (cy - side / 2.0).round() as i64;
        let s = side.round() as i64;
        // Inclusive: right = left + width - 1.
        DlibRect {
            left,
            top,
            right: left + s - 1,
            bottom: top + s - 1,
        }
    }
}

/// A trained dlib shape predictor (e.g. the 68-point iBUG face model), ready to run.
#[derive(Debug)]
#[cfg_attr(test, derive(PartialEq))]
pub struct ShapePredictor {
    /// The mean shape in the box-normalised frame ([0,1]^2 is the box), x and y interleaved.
    initial_shape: Vec<f32>,
    cascades: Vec<Cascade>,
    /// Every tree's leaves, cascade after cascade, each a whole shape increment
    /// (`2 * num_parts` floats): 65 MB for the 68-point model, in one block.
    leaves: Vec<f32>,
    /// The largest feature and tree counts of any cascade: the per-call buffer sizes.
    max_features: usize,
    max_trees: usize,
}

/// One level of the cascade, flattened so a prediction walks contiguous arrays.
#[derive(Debug)]
#[cfg_attr(test, derive(PartialEq))]
struct Cascade {
    /// Per feature pixel: the landmark it hangs from and its offset in the mean shape's frame.
    anchors: Vec<u32>,
    deltas: Vec<[f32; 2]>,
    /// Every tree's splits, tree after tree.
    splits: Vec<Split>,
    trees: Vec<Tree>,
}

#[derive(Clone, Copy, Debug)]
#[cfg_attr(test, derive(PartialEq))]
struct Split {
    idx1: u32,
    idx2: u32,
    thresh: f32,
}

#[derive(Clone, Copy, Debug)]
#[cfg_attr(test, derive(PartialEq))]
struct Tree {
    /// Where its splits start in `Cascade::splits`, and how many.
    first_split: u32,
    num_splits: u32,
    /// Its first leaf, counted in leaves, in `ShapePredictor::leaves`.
    first_leaf: u32,
}

impl ShapePredictor {
    /// Where Debian's `libdlib-data` puts the 68-point model.
    pub fn default_path() -> PathBuf {
        PathBuf::from("/usr/share/dlib/shape_predictor_68_face_landmarks.dat")
    }

    /// Reads a dlib `shape_predictor` file.
    pub fn load(path: &Path) -> Result<ShapePredictor> {
        if !path.is_file() {
            bail!(
                "landmark model {} is missing: `bash scripts/setup.sh` installs Debian's \
                 libdlib-data, which provides it",
                path.display()
            );
        }
        let file = std::fs::File::open(path)
            .with_context(|| format!("reading landmark model {}", path.display()))?;
        // Mapped rather than read: reading would zero and fill a 100 MB buffer for a
        // single pass over it, about a third of the load time. SAFETY: the map is
        // read-only and dropped before this returns. The file is a packaged model that
        // updates replace (a new file renamed over the old), which leaves this map on
        // the old file; only truncating it in place while it loads could fault.
        let map = unsafe { memmap2::MmapOptions::new().populate().map(&file) };
        let read;
        let bytes: &[u8] = match &map {
            Ok(m) => m,
            Err(_) => {
                read = std::fs::read(path)
                    .with_context(|| format!("reading landmark model {}", path.display()))?;
                &read
            }
        };
        Self::from_bytes(bytes).with_context(|| {
            format!(
                "landmark model {} is not a valid dlib shape predictor",
                path.display()
            )
        })
    }

    /// As [`load`](Self::load), through a flat copy of the parsed model in `dir` (see
    /// `landmarks::flat`): read when it was made from this very file, else made from it.
    /// The copy only saves time: when it cannot be written (a read-only folder, a full
    /// disk) the model is parsed from `path` each time, and nothing else changes.
    pub fn load_cached(path: &Path, dir: &Path) -> Result<ShapePredictor> {
        if !path.is_file() {
            return Self::load(path);
        }
        let Ok(key) = flat::SourceKey::of(path) else {
            return Self::load(path);
        };
        let copy = flat::copy_path(dir, path);
        if let Some(p) = read_flat(&copy, key) {
            return Ok(p);
        }
        let p = Self::load(path)?;
        write_flat(&copy, &flat::to_bytes(&p, key));
        Ok(p)
    }

    /// Checks everything [`run`](Self::run) indexes by, as the parser does on the way:
    /// counts, indices and finite values.
    fn check(&self) -> Result<()> {
        let dim = self.initial_shape.len();
        if dim == 0 || !dim.is_multiple_of(2) {
            bail!("the mean shape has {dim} values, expected a positive even count");
        }
        check_finite(&self.initial_shape, "the mean shape")?;
        if !self.leaves.len().is_multiple_of(dim) {
            bail!(
                "{} leaf values, not whole shapes of {dim}",
                self.leaves.len()
            );
        }
        check_finite(&self.leaves, "a leaf")?;
        let leaves = (self.leaves.len() / dim) as u64;
        for (c, cascade) in self.cascades.iter().enumerate() {
            let features = cascade.anchors.len();
            if cascade.deltas.len() != features {
                bail!(
                    "cascade {c}: {} offsets for {features} anchors",
                    cascade.deltas.len()
                );
            }
            if features > self.max_features || cascade.trees.len() > self.max_trees {
                bail!("cascade {c}: more features or trees than the buffers hold");
            }
            if cascade.anchors.iter().any(|&a| a as usize >= dim / 2) {
                bail!("cascade {c}: an anchor past the shape's {} points", dim / 2);
            }
            for d in &cascade.deltas {
                check_finite(d, "a feature offset")?;
            }
            for s in &cascade.splits {
                if s.idx1 as usize >= features || s.idx2 as usize >= features {
                    bail!("cascade {c}: a split reads a feature past its {features}");
                }
                if !s.thresh.is_finite() {
                    bail!("cascade {c}: split threshold {}", s.thresh);
                }
            }
            for (t, tree) in cascade.trees.iter().enumerate() {
                let end = u64::from(tree.first_split) + u64::from(tree.num_splits);
                let last_leaf = u64::from(tree.first_leaf) + u64::from(tree.num_splits);
                if end > cascade.splits.len() as u64 || last_leaf >= leaves {
                    bail!("cascade {c}, tree {t}: its splits or leaves run past the model's");
                }
            }
        }
        Ok(())
    }

    /// Parses a serialized dlib `shape_predictor`, checking every count and index against
    /// the rest, so that a damaged file is an error here and never a fault in `predict`.
    pub fn from_bytes(bytes: &[u8]) -> Result<ShapePredictor> {
        let mut r = Reader::new(bytes);
        let version = r.signed(4)?;
        if version != 1 {
            bail!("unexpected shape_predictor version {version} (dlib writes 1)");
        }

        let initial_shape = r.column().context("reading the mean shape")?;
        if initial_shape.is_empty() || initial_shape.len() % 2 != 0 {
            bail!(
                "the mean shape has {} values, expected a positive even count",
                initial_shape.len()
            );
        }
        check_finite(&initial_shape, "the mean shape")?;
        let dim = initial_shape.len();
        let num_parts = dim / 2;

        // forests: vector<vector<regression_tree>>; a tree is its splits then its leaves.
        // Minimum encoded sizes keep corrupt lengths from allocating: 2 bytes per length or
        // unsigned, 8 per split (two unsigned and a float), 4 per empty column.
        let num_cascades = r.len(2).context("reading the cascade count")?;
        let mut cascades = Vec::with_capacity(first_reserve(num_cascades));
        let mut leaves = leaf_buffer(bytes.len());
        let mut leaf_count = 0usize;
        for c in 0..num_cascades {
            let num_trees = r
                .len(4)
                .with_context(|| format!("cascade {c}: reading the tree count"))?;
            let mut splits = Vec::new();
            let mut trees = Vec::with_capacity(first_reserve(num_trees));
            for t in 0..num_trees {
                let at = r.pos();
                let n = r
                    .len(8)
                    .with_context(|| format!("cascade {c}, tree {t}: reading the split count"))?;
                let first_split = splits.len();
                for _ in 0..n {
                    let idx1 = r.unsigned(8)?;
                    let idx2 = r.unsigned(8)?;
                    let thresh = r.float()?;
                    // Indices are checked against the feature count once that is known.
                    let (Ok(idx1), Ok(idx2)) = (u32::try_from(idx1), u32::try_from(idx2)) else {
                        bail!("cascade {c}, tree {t}: split index out of range");
                    };
                    if !thresh.is_finite() {
                        bail!("cascade {c}, tree {t}: split threshold {thresh}");
                    }
                    splits.push(Split { idx1, idx2, thresh });
                }
                let num_leaves = r
                    .len(4)
                    .with_context(|| format!("cascade {c}, tree {t}: reading the leaf count"))?;
                // The walk ends on a leaf index in 0..=num_splits whatever the tree's shape,
                // so splits + 1 leaves is exactly what makes every walk land on a leaf.
                if num_leaves != n + 1 {
                    bail!("cascade {c}, tree {t} (byte {at}): {n} splits but {num_leaves} leaves");
                }
                for l in 0..num_leaves {
                    let got = r
                        .column_into(&mut leaves)
                        .with_context(|| format!("cascade {c}, tree {t}, leaf {l}"))?;
                    if got != dim {
                        bail!("cascade {c}, tree {t}, leaf {l}: {got} values, the shape has {dim}");
                    }
                }
                trees.push(Tree {
                    first_split: to_u32(first_split)?,
                    num_splits: to_u32(n)?,
                    first_leaf: to_u32(leaf_count)?,
                });
                leaf_count += num_leaves;
            }
            cascades.push(Cascade {
                anchors: Vec::new(),
                deltas: Vec::new(),
                splits,
                trees,
            });
        }

        check_finite(&leaves, "a leaf")?;

        // anchor_idx: vector<vector<unsigned long>>, one list per cascade.
        let n = r.len(2).context("reading the anchor lists")?;
        if n != num_cascades {
            bail!("{n} anchor lists for {num_cascades} cascades");
        }
        for (c, cascade) in cascades.iter_mut().enumerate() {
            let count = r
                .len(2)
                .with_context(|| format!("cascade {c}: reading the anchor count"))?;
            let mut anchors = Vec::with_capacity(first_reserve(count));
            for _ in 0..count {
                let a = r.unsigned(8)?;
                if a >= num_parts as u64 {
                    bail!("cascade {c}: anchor landmark {a}, the shape has {num_parts}");
                }
                anchors.push(a as u32);
            }
            cascade.anchors = anchors;
        }

        // deltas: vector<vector<dlib::vector<float,2>>>, one list per cascade.
        let n = r.len(2).context("reading the offset lists")?;
        if n != num_cascades {
            bail!("{n} offset lists for {num_cascades} cascades");
        }
        for (c, cascade) in cascades.iter_mut().enumerate() {
            let count = r
                .len(8)
                .with_context(|| format!("cascade {c}: reading the offset count"))?;
            if count != cascade.anchors.len() {
                bail!(
                    "cascade {c}: {count} offsets for {} anchors",
                    cascade.anchors.len()
                );
            }
            let mut deltas = Vec::with_capacity(first_reserve(count));
            for _ in 0..count {
                let d = [r.float()?, r.float()?];
                check_finite(&d, "a feature offset")?;
                deltas.push(d);
            }
            if let Some(s) = cascade
                .splits
                .iter()
                .find(|s| s.idx1 as usize >= count || s.idx2 as usize >= count)
            {
                bail!(
                    "cascade {c}: a split reads features {} and {}, there are {count}",
                    s.idx1,
                    s.idx2
                );
            }
            cascade.deltas = deltas;
        }

        // What the reads above checked, once more as a whole: the rules the flat copy is
        // held to are the parser's.
        Self::assemble(initial_shape, cascades, leaves)
    }

    /// The predictor of these parts, its buffer sizes taken from them, once [`check`]
    /// (Self::check) finds them sound.
    fn assemble(
        initial_shape: Vec<f32>,
        cascades: Vec<Cascade>,
        leaves: Vec<f32>,
    ) -> Result<ShapePredictor> {
        let max_features = cascades.iter().map(|c| c.anchors.len()).max().unwrap_or(0);
        let max_trees = cascades.iter().map(|c| c.trees.len()).max().unwrap_or(0);
        let p = ShapePredictor {
            initial_shape,
            cascades,
            leaves,
            max_features,
            max_trees,
        };
        p.check()?;
        Ok(p)
    }

    /// How many landmarks a prediction gives (68 for the iBUG face model).
    pub fn num_parts(&self) -> usize {
        self.initial_shape.len() / 2
    }

    /// The landmarks of the face in `rect`, in image pixels, rounded to whole pixels as
    /// dlib's `full_object_detection` holds them.
    ///
    /// `rect` is dlib's rectangle (left, top, right, bottom), inclusive pixel coords, as
    /// dlib's HOG detector returns. `gray` is what the trees read: for a colour picture pass
    /// [`rgb_to_gray_like_dlib`], the grey dlib itself uses when handed an RGB image, or the
    /// points will differ from dlib's.
    pub fn predict(&self, gray: &image::GrayImage, rect: DlibRect) -> Vec<Point> {
        round_like_dlib(&self.run(gray, rect), rect)
    }

    /// As [`predict`](Self::predict) on [`rgb_to_gray_like_dlib`] of `img`, with the same
    /// points: the trees read about 6,000 pixels of a frame, so turning only those to grey
    /// is far cheaper than turning the whole picture (about a millisecond at 720p).
    pub fn predict_rgb(&self, img: &image::RgbImage, rect: DlibRect) -> Vec<Point> {
        round_like_dlib(&self.run(img, rect), rect)
    }

    /// As [`predict`](Self::predict), without the final rounding to whole pixels.
    pub fn predict_unrounded(&self, gray: &image::GrayImage, rect: DlibRect) -> Vec<Point> {
        self.unrounded(gray, rect)
    }

    /// As [`predict_rgb`](Self::predict_rgb), without the final rounding: the
    /// sub-pixel points the face stage keeps. On a small face whole pixels are
    /// coarse (an eye 30 px wide has a lid gap of about 8 px, so rounding moves
    /// its openness by up to about 10%).
    pub fn predict_rgb_unrounded(&self, img: &image::RgbImage, rect: DlibRect) -> Vec<Point> {
        self.unrounded(img, rect)
    }

    /// As [`predict_rgb_unrounded`](Self::predict_rgb_unrounded) on a picture whose
    /// pixels are known only inside `window`: `None` when the trees read a pixel of the
    /// picture outside it, else the same points as on the whole picture.
    pub fn predict_rgb_unrounded_within(
        &self,
        img: &image::RgbImage,
        rect: DlibRect,
        window: facereel_media::PixelRect,
    ) -> Option<Vec<Point>> {
        let within = Within {
            img,
            window,
            outside: std::cell::Cell::new(false),
        };
        let points = self.unrounded(&within, rect);
        (!within.outside.get()).then_some(points)
    }

    fn unrounded<G: GreyPixels>(&self, gray: &G, rect: DlibRect) -> Vec<Point> {
        let shape = self.run(gray, rect);
        let to_img = Unnormalize::new(rect);
        shape
            .chunks_exact(2)
            .map(|p| {
                let (x, y) = to_img.apply(p[0], p[1]);
                [x as f32, y as f32]
            })
            .collect()
    }

    /// The cascade, giving the final shape in the box-normalised frame.
    fn run<G: GreyPixels>(&self, gray: &G, rect: DlibRect) -> Vec<f32> {
        let to_img = Unnormalize::new(rect);
        let mut shape = self.initial_shape.clone();
        let mut pixels = vec![0f32; self.max_features];
        let mut leaf_of_tree = vec![0u32; self.max_trees];
        let dim = shape.len();
        for cascade in &self.cascades {
            let m = similarity_m(&self.initial_shape, &shape);
            let pixels = &mut pixels[..cascade.anchors.len()];
            extract_pixels(gray, &to_img, &m, cascade, &shape, pixels);
            // All the walks first, then all the sums: the walks need only the pixels, and
            // knowing every leaf ahead lets the sums ask memory for leaves early (each is
            // half a kilobyte somewhere in 65 MB, so fetching them is most of the time).
            let leaf_of_tree = &mut leaf_of_tree[..cascade.trees.len()];
            for (slot, tree) in leaf_of_tree.iter_mut().zip(&cascade.trees) {
                let first = tree.first_split as usize;
                let splits = &cascade.splits[first..first + tree.num_splits as usize];
                // Left child 2i+1 when the difference exceeds the threshold, else 2i+2;
                // computed without a branch, which would be mispredicted half the time.
                let mut i = 0;
                while i < splits.len() {
                    let s = splits[i];
                    let left = pixels[s.idx1 as usize] - pixels[s.idx2 as usize] > s.thresh;
                    i = 2 * i + 2 - usize::from(left);
                }
                *slot = tree.first_leaf + (i - splits.len()) as u32;
            }
            // Trees are added in file order, as dlib adds them, so every sum is the same.
            for (j, &leaf) in leaf_of_tree.iter().enumerate() {
                if let Some(&ahead) = leaf_of_tree.get(j + PREFETCH_LEAVES) {
                    prefetch(&self.leaves[ahead as usize * dim..(ahead as usize + 1) * dim]);
                }
                let leaf = leaf as usize;
                let delta = &self.leaves[leaf * dim..(leaf + 1) * dim];
                for (v, d) in shape.iter_mut().zip(delta) {
                    *v += *d;
                }
            }
        }
        shape
    }
}

/// The final shape in image pixels, rounded as dlib's `full_object_detection` holds it.
fn round_like_dlib(shape: &[f32], rect: DlibRect) -> Vec<Point> {
    let to_img = Unnormalize::new(rect);
    shape
        .chunks_exact(2)
        .map(|p| {
            let (x, y) = to_img.apply(p[0], p[1]);
            // dlib::point from a double vector: floor(v + 0.5).
            [(x + 0.5).floor() as f32, (y + 0.5).floor() as f32]
        })
        .collect()
}

/// What the trees read: a grey value per pixel. A grey picture is read as is; an RGB
/// picture is turned to grey pixel by pixel, as [`rgb_to_gray_like_dlib`] turns it.
trait GreyPixels {
    fn dims(&self) -> (usize, usize);
    /// The grey value at `(x, y)`, which lies inside the picture.
    fn grey(&self, x: usize, y: usize) -> u8;
}

impl GreyPixels for image::GrayImage {
    fn dims(&self) -> (usize, usize) {
        (self.width() as usize, self.height() as usize)
    }
    #[inline]
    fn grey(&self, x: usize, y: usize) -> u8 {
        self.as_raw()[y * self.width() as usize + x]
    }
}

impl GreyPixels for image::RgbImage {
    fn dims(&self) -> (usize, usize) {
        (self.width() as usize, self.height() as usize)
    }
    #[inline]
    fn grey(&self, x: usize, y: usize) -> u8 {
        let i = 3 * (y * self.width() as usize + x);
        let p = &self.as_raw()[i..i + 3];
        grey_like_dlib(p[0], p[1], p[2])
    }
}

/// An RGB picture whose pixels are known inside `window` only; a read outside is noted.
struct Within<'a> {
    img: &'a image::RgbImage,
    window: facereel_media::PixelRect,
    outside: std::cell::Cell<bool>,
}

impl GreyPixels for Within<'_> {
    fn dims(&self) -> (usize, usize) {
        self.img.dims()
    }
    #[inline]
    fn grey(&self, x: usize, y: usize) -> u8 {
        let w = &self.window;
        let (x0, y0, x1, y1) = (w.x0 as usize, w.y0 as usize, w.x1 as usize, w.y1 as usize);
        if x < x0 || y < y0 || x >= x1 || y >= y1 {
            self.outside.set(true);
        }
        self.img.grey(x, y)
    }
}

/// dlib's grey of one RGB pixel: the integer mean, rounded down.
#[inline]
fn grey_like_dlib(r: u8, g: u8, b: u8) -> u8 {
    ((u32::from(r) + u32::from(g) + u32::from(b)) / 3) as u8
}

/// The vector the leaves are read into, reserved once for as many floats as a file of
/// `file_len` bytes could hold (each takes at least 4 bytes; the part never written is
/// never touched, so it costs address space only).
///
/// On Linux the block is marked for transparent huge pages: a prediction reads 7500 leaves
/// scattered over 65 MB, and with 4 KiB pages nearly every one is a TLB miss; with 2 MiB
/// pages the prediction takes about a third less time. The mark is only advice, so a
/// kernel that refuses it changes nothing else.
fn leaf_buffer(file_len: usize) -> Vec<f32> {
    let mut leaves: Vec<f32> = Vec::with_capacity(file_len / 4);
    #[cfg(target_os = "linux")]
    {
        extern "C" {
            fn madvise(addr: *mut std::ffi::c_void, len: usize, advice: i32) -> i32;
        }
        const MADV_HUGEPAGE: i32 = 14;
        const PAGE: usize = 4096;
        let bytes = leaves.capacity() * std::mem::size_of::<f32>();
        let start = leaves.as_mut_ptr() as usize;
        let first = start.next_multiple_of(PAGE);
        let end = (start + bytes) / PAGE * PAGE;
        // Small models are not worth a huge page.
        if end > first && end - first >= 4 << 20 {
            // SAFETY: the range lies inside this vector's own allocation, and MADV_HUGEPAGE
            // changes how its pages are backed, never their contents. The result is
            // ignored on purpose: advice that is refused leaves plain pages.
            unsafe {
                madvise(first as *mut std::ffi::c_void, end - first, MADV_HUGEPAGE);
            }
        }
    }
    leaves
}

/// How many leaves ahead of the sum to ask memory for.
const PREFETCH_LEAVES: usize = 8;

/// Hints that `data` will be read soon, one cache line at a time.
#[inline]
fn prefetch(data: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    for line in data.chunks(16) {
        // SAFETY: a prefetch only hints the cache and never faults or reads into the
        // program; the pointer comes from a live slice anyway.
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                line.as_ptr().cast(),
            );
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = data;
}

/// The map from the box-normalised frame to image pixels, dlib's `unnormalizing_tform`:
/// (0,0) to the top-left corner, (1,1) to the bottom-right, i.e. x * (right - left) + left.
/// dlib fits it to three corners by least squares; the fit is exact, so this is its value.
struct Unnormalize {
    sx: f64,
    sy: f64,
    bx: f64,
    by: f64,
}

impl Unnormalize {
    fn new(r: DlibRect) -> Self {
        Unnormalize {
            sx: (r.right - r.left) as f64,
            sy: (r.bottom - r.top) as f64,
            bx: r.left as f64,
            by: r.top as f64,
        }
    }

    /// Applied in `f64` to an `f32` point, as dlib's `point_transform_affine` is.
    #[inline]
    fn apply(&self, x: f32, y: f32) -> (f64, f64) {
        (
            self.sx * f64::from(x) + self.bx,
            self.sy * f64::from(y) + self.by,
        )
    }
}

/// The 2x2 part of dlib's `find_similarity_transform(from, to)` (Umeyama's least squares
/// rotation and scale), rounded to `f32` as `extract_feature_pixel_values` uses it:
/// `[m00, m01, m10, m11]`.
///
/// The means, variance and covariance are summed in `f64` in dlib's order. dlib then takes
/// an SVD of the covariance; in two dimensions the optimum has a closed form, cR = [[a, -b],
/// [b, a]] / var(from) with a = cov00 + cov11 and b = cov10 - cov01 (the rotation that
/// maximises trace(R^T cov), scaled by that maximum), equal to dlib's to a few units in the
/// last place of an `f64`, far below the `f32` rounding that follows.
fn similarity_m(from: &[f32], to: &[f32]) -> [f32; 4] {
    const IDENTITY: [f32; 4] = [1.0, 0.0, 0.0, 1.0];
    let n = from.len() / 2;
    // dlib uses the identity when there is a single landmark.
    if n < 2 {
        return IDENTITY;
    }
    let count = n as f64;
    let (mut mfx, mut mfy, mut mtx, mut mty) = (0f64, 0f64, 0f64, 0f64);
    for (f, t) in from.chunks_exact(2).zip(to.chunks_exact(2)) {
        mfx += f64::from(f[0]);
        mfy += f64::from(f[1]);
        mtx += f64::from(t[0]);
        mty += f64::from(t[1]);
    }
    mfx /= count;
    mfy /= count;
    mtx /= count;
    mty /= count;
    let mut sigma_from = 0f64;
    let (mut c00, mut c01, mut c10, mut c11) = (0f64, 0f64, 0f64, 0f64);
    for (f, t) in from.chunks_exact(2).zip(to.chunks_exact(2)) {
        let (fx, fy) = (f64::from(f[0]) - mfx, f64::from(f[1]) - mfy);
        let (tx, ty) = (f64::from(t[0]) - mtx, f64::from(t[1]) - mty);
        sigma_from += fx * fx + fy * fy;
        c00 += tx * fx;
        c01 += tx * fy;
        c10 += ty * fx;
        c11 += ty * fy;
    }
    sigma_from /= count;
    // A mean shape that is a single point has no scale to fit; dlib then keeps c = 1 and a
    // rotation from the SVD of a zero matrix, the identity.
    if sigma_from == 0.0 {
        return IDENTITY;
    }
    let a = (c00 / count + c11 / count) / sigma_from;
    let b = (c10 / count - c01 / count) / sigma_from;
    [a as f32, -b as f32, b as f32, a as f32]
}

/// The grey value under each feature pixel of one cascade, dlib's
/// `extract_feature_pixel_values`.
fn extract_pixels<G: GreyPixels>(
    gray: &G,
    to_img: &Unnormalize,
    m: &[f32; 4],
    cascade: &Cascade,
    shape: &[f32],
    out: &mut [f32],
) {
    let (width, height) = gray.dims();
    let (wf, hf) = (width as f64, height as f64);
    for ((o, &a), &[dx, dy]) in out.iter_mut().zip(&cascade.anchors).zip(&cascade.deltas) {
        let k = 2 * a as usize;
        // tform * delta + anchor, in f32 as dlib's matrix<float> expression evaluates it.
        let px = (m[0] * dx + m[1] * dy) + shape[k];
        let py = (m[2] * dx + m[3] * dy) + shape[k + 1];
        let (ix, iy) = to_img.apply(px, py);
        // dlib rounds to the pixel floor(v + 0.5) and reads it when it lies in
        // [0, width - 1] x [0, height - 1]: that is exactly 0 <= v + 0.5 < width, and then
        // the truncating cast is the floor. (Written so that NaN lands outside too.)
        let (x, y) = (ix + 0.5, iy + 0.5);
        *o = if x >= 0.0 && y >= 0.0 && x < wf && y < hf {
            f32::from(gray.grey(x as usize, y as usize))
        } else {
            0.0
        };
    }
}

/// An RGB picture turned to grey the way dlib does when a predictor or detector is given an
/// RGB image (`assign_pixel` from `rgb_pixel` to `unsigned char`): the integer mean
/// `(r + g + b) / 3`, rounded down. Feed this to [`ShapePredictor::predict`] for points that
/// match dlib's on colour pictures; a perceptual grey (BT.601 weights) moves them.
pub fn rgb_to_gray_like_dlib(img: &image::RgbImage) -> image::GrayImage {
    let data = img
        .as_raw()
        .chunks_exact(3)
        .map(|p| grey_like_dlib(p[0], p[1], p[2]))
        .collect();
    // The buffer has exactly width * height bytes, so this cannot fail.
    image::GrayImage::from_raw(img.width(), img.height(), data).unwrap_or_default()
}

/// A first reservation for a list read from the file: its length has been checked against
/// the bytes left, but a damaged length could still ask for far more than the real lists
/// ever hold, so reserve modestly and let the vector grow if the data is really there.
fn first_reserve(len: usize) -> usize {
    len.min(1 << 16)
}

fn to_u32(v: usize) -> Result<u32> {
    u32::try_from(v).context("the model is too large")
}

/// The flat copy at `copy`, if there is a sound one made from the source with `key`.
fn read_flat(copy: &Path, key: flat::SourceKey) -> Option<ShapePredictor> {
    let file = std::fs::File::open(copy).ok()?;
    // SAFETY: as in `load`: the map is read-only and dropped before this returns, and the
    // copy is only ever replaced by renaming a new file over it, which leaves this map on
    // the old one.
    let map = unsafe { memmap2::MmapOptions::new().populate().map(&file) }.ok()?;
    flat::from_bytes(&map, key).ok()
}

/// Write a flat copy whole beside `copy` and rename it into place, so that a reader never
/// sees part of one; the part of a writer that was killed is removed first (it is 67 MB).
/// Failing only means that the next load parses the model again.
fn write_flat(copy: &Path, bytes: &[u8]) {
    // The part's name is per process, so threads of one take turns.
    static WRITING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let Ok(_turn) = WRITING.lock() else {
        return;
    };
    facereel_core::atomic::remove_dead_temps(copy);
    let _ = facereel_core::atomic::write(copy, bytes);
}

fn check_finite(values: &[f32], what: &str) -> Result<()> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => bail!("{what} holds {v}"),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests;
