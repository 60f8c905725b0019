//! Iris and eyelid contour with MediaPipe's iris landmark model
//! (`iris_landmark.tflite` from the `mediapipe` 0.10.21 wheel, Apache-2.0,
//! converted to ONNX by `scripts/setup.d/20-models.sh`; see `models/README.md`).
//!
//! The model takes a 64x64 RGB eye crop in [0, 1] and returns 71 eyelid and
//! brow contour points and 5 iris points (centre, then 4 points on the iris
//! edge), each x, y, z with x, y in crop pixels. As in MediaPipe's
//! `IrisLandmarkLeftAndRightCpu` graph, the crop is a square of 2.3 times the
//! eye-corner distance centred between the corners and turned so that the
//! corner line is horizontal; its border replicates the image edge.
//!
//! The model was trained on one eye only: the eye on the image's left in an
//! unmirrored picture (the person's right eye, dlib points 36-41, MediaPipe's
//! landmarks 33/133). The other eye (dlib 42-47) is mirrored first, which is
//! what `mirror = true` does; results are always mapped back to the
//! unmirrored image.

use anyhow::{bail, Context, Result};
use image::RgbImage;
use ort::session::Session;
use ort::value::TensorRef;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use super::Point;
use facereel_core::ort_env::{self, ModelSpec, TensorSpec};

/// File name of the converted model in the models folder.
pub(crate) const IRIS_MODEL: &str = "iris_landmark.onnx";
/// The same model taking a batch of crops (both eyes in one inference), made by setup.
pub const IRIS_BATCH_MODEL: &str = "iris_landmark_batch.onnx";
/// The batch model quantised to int8 by setup, on calibration crops of the sample footage.
pub(crate) const IRIS_INT8_MODEL: &str = "iris_landmark_int8.onnx";
/// Side of the model's input crop, in pixels.
pub(crate) const CROP: usize = 64;
/// Crop side over eye-corner distance (MediaPipe's `scale_x`/`scale_y`).
pub(crate) const CROP_SCALE: f32 = 2.3;
/// Number of eyelid and brow contour points.
pub(crate) const CONTOUR_POINTS: usize = 71;
/// The first points of the contour trace the eyelids: a corner (0), the
/// lower lid (1-7), the other corner (8), the upper lid (9-15), each lid
/// from the first corner's side (MediaPipe's mapping of these points onto
/// its face mesh: 33, 7, 163, 144, 145, 153, 154, 155, 133, 246, 161, 160,
/// 159, 158, 157, 173 for the eye read unmirrored).
pub(crate) const LID_POINTS: usize = 16;

/// tflite2onnx moves the channels first; a channels-last conversion of the
/// same model is accepted too.
const SPEC_NCHW: ModelSpec = ModelSpec {
    what: "MediaPipe iris landmark (64x64 eye crop)",
    inputs: &[TensorSpec {
        shape: &[1, 3, 64, 64],
    }],
    outputs: &[
        TensorSpec { shape: &[1, 213] },
        TensorSpec { shape: &[1, 15] },
    ],
};
const SPEC_NHWC: ModelSpec = ModelSpec {
    what: "MediaPipe iris landmark (64x64 eye crop)",
    inputs: &[TensorSpec {
        shape: &[1, 64, 64, 3],
    }],
    outputs: SPEC_NCHW.outputs,
};

/// One eye, in image pixels of the unmirrored image.
#[derive(Clone, Debug, PartialEq)]
pub struct IrisResult {
    /// Iris centre, then four points on the iris edge.
    pub iris: [Point; 5],
    /// The 71 eyelid and brow contour points, in the model's order.
    pub contour: Vec<Point>,
}

impl IrisResult {
    /// The eyelid part of the contour (see `LID_POINTS`).
    pub fn lids(&self) -> &[Point] {
        &self.contour[..LID_POINTS.min(self.contour.len())]
    }

    /// Mean distance from the iris centre to its four edge points: the iris radius in pixels.
    pub fn iris_radius(&self) -> f32 {
        let c = self.iris[0];
        self.iris[1..]
            .iter()
            .map(|p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt())
            .sum::<f32>()
            / 4.0
    }
}

/// The square of the image that became the model's input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EyeCrop {
    /// Centre in image pixels.
    pub center: Point,
    /// Side in image pixels.
    pub side: f32,
    /// Angle of the crop's x axis, radians, clockwise on screen (y down).
    pub angle: f32,
    /// The crop was mirrored before the model saw it.
    pub mirror: bool,
}

impl EyeCrop {
    /// The crop for an eye with corner points `a` and `b` (either order).
    pub(crate) fn from_corners(a: Point, b: Point, mirror: bool) -> Result<EyeCrop> {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let dist = (dx * dx + dy * dy).sqrt();
        if !dist.is_finite() || dist < 1.0 {
            bail!(
                "eye corners ({:.1}, {:.1}) and ({:.1}, {:.1}) are {dist:.2} px apart: too close for an eye crop",
                a[0],
                a[1],
                b[0],
                b[1]
            );
        }
        // The corner line's angle modulo 180 degrees, so that the order of the
        // corners never turns the crop upside down.
        let (dx, dy) = if dx < 0.0 { (-dx, -dy) } else { (dx, dy) };
        Ok(EyeCrop {
            center: [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0],
            side: CROP_SCALE * dist,
            angle: dy.atan2(dx),
            mirror,
        })
    }

    /// Half the side of the smallest upright square that holds the turned crop.
    fn half_extent(&self) -> f32 {
        let (s, c) = self.angle.sin_cos();
        self.side / 2.0 * (c.abs() + s.abs())
    }

    /// Image point of a crop point given in crop pixels (edge coordinates:
    /// 0..64 spans the crop) as the model sees it (mirrored if `mirror`).
    pub fn to_image(&self, x: f32, y: f32) -> Point {
        let mut a = x / CROP as f32 - 0.5;
        let b = y / CROP as f32 - 0.5;
        if self.mirror {
            a = -a;
        }
        let (s, c) = self.angle.sin_cos();
        [
            self.center[0] + self.side * (a * c - b * s),
            self.center[1] + self.side * (a * s + b * c),
        ]
    }
}

/// A loaded iris model. Not `Sync`: one per thread.
pub struct IrisModel {
    session: Session,
    channels_first: bool,
    batched: bool,
    input: Vec<f32>,
}

/// Which iris model the face stage runs.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IrisPrecision {
    /// The float model (its batch variant when setup made it).
    #[default]
    Float,
    /// The int8 model setup quantises from it (`scripts/iris_variants.py`).
    Int8,
}

impl IrisModel {
    /// The converted float model, one crop per inference.
    pub fn default_path() -> PathBuf {
        super::models::dir().join(IRIS_MODEL)
    }

    /// The model file of a precision: for float, the batch variant where
    /// setup made it (the same weights), else the converted model.
    pub fn path_for(p: IrisPrecision) -> PathBuf {
        let dir = super::models::dir();
        match p {
            IrisPrecision::Float => {
                let batch = dir.join(IRIS_BATCH_MODEL);
                if batch.is_file() {
                    batch
                } else {
                    dir.join(IRIS_MODEL)
                }
            }
            IrisPrecision::Int8 => dir.join(IRIS_INT8_MODEL),
        }
    }

    /// Load the converted model; any other file is refused with an error
    /// naming expected and found shapes.
    pub fn load(path: &Path) -> Result<IrisModel> {
        let session = ort_env::load_session(path, "iris landmark")?;
        let channels_first = match ort_env::check_shapes(&session, path, &SPEC_NCHW) {
            Ok(()) => true,
            Err(e) => {
                if ort_env::check_shapes(&session, path, &SPEC_NHWC).is_err() {
                    return Err(e);
                }
                false
            }
        };
        // A dynamic first dimension takes both eyes at once.
        let batched = matches!(
            session.inputs().first().map(|i| i.dtype()),
            Some(ort::value::ValueType::Tensor { shape, .. }) if shape.first().is_some_and(|d| *d < 0)
        );
        Ok(IrisModel {
            session,
            channels_first,
            batched,
            input: vec![0.0; 3 * CROP * CROP],
        })
    }

    /// Iris and contour of one eye. `corners` are the eye's two corner points
    /// in image pixels (dlib 36/39 or 42/45, either order); `mirror` flips the
    /// crop horizontally before the model sees it: pass `true` for the eye on
    /// the image's right (the person's left eye, dlib 42-47) in an unmirrored
    /// picture. Results are in image pixels either way.
    pub fn predict(
        &mut self,
        img: &RgbImage,
        corners: (Point, Point),
        mirror: bool,
    ) -> Result<IrisResult> {
        Ok(self.predict_with_crop(img, corners, mirror)?.0)
    }

    /// As [`IrisModel::predict`], also returning the crop that was used.
    pub(crate) fn predict_with_crop(
        &mut self,
        img: &RgbImage,
        corners: (Point, Point),
        mirror: bool,
    ) -> Result<(IrisResult, EyeCrop)> {
        let crops = [self.crop(img, corners, mirror)?];
        let mut out = self.run(img, &crops)?;
        Ok((out.remove(0), crops[0]))
    }

    /// Both eyes of a face: the person's right eye (dlib 36/39, the image's
    /// left) as is and their left eye (dlib 42/45) mirrored, in one inference
    /// when the model takes a batch ([`IrisModel::batched`]), else in two.
    pub fn predict_pair(
        &mut self,
        img: &RgbImage,
        right: (Point, Point),
        left: (Point, Point),
    ) -> Result<(IrisResult, IrisResult)> {
        let crops = [self.crop(img, right, false)?, self.crop(img, left, true)?];
        let mut out = if self.batched {
            self.run(img, &crops)?
        } else {
            let mut a = self.run(img, &crops[..1])?;
            a.extend(self.run(img, &crops[1..])?);
            a
        };
        let l = out.pop();
        let r = out.pop();
        match (r, l) {
            (Some(r), Some(l)) => Ok((r, l)),
            _ => bail!("iris landmark model returned fewer than two eyes"),
        }
    }

    /// Whether the model takes several crops in one inference.
    pub fn batched(&self) -> bool {
        self.batched
    }

    fn crop(&self, img: &RgbImage, corners: (Point, Point), mirror: bool) -> Result<EyeCrop> {
        if img.width() == 0 || img.height() == 0 {
            bail!("cannot find an iris in an empty image");
        }
        EyeCrop::from_corners(corners.0, corners.1, mirror)
    }

    /// One inference over `crops` (more than one only for a batched model).
    fn run(&mut self, img: &RgbImage, crops: &[EyeCrop]) -> Result<Vec<IrisResult>> {
        let one = 3 * CROP * CROP;
        let n = crops.len();
        self.input.resize(n * one, 0.0);
        for (crop, buf) in crops.iter().zip(self.input.chunks_exact_mut(one)) {
            fill_crop(img, crop, self.channels_first, buf);
        }
        let shape: [usize; 4] = if self.channels_first {
            [n, 3, CROP, CROP]
        } else {
            [n, CROP, CROP, 3]
        };
        let outputs = self
            .session
            .run(ort::inputs![TensorRef::from_array_view((
                shape,
                &self.input[..]
            ))?])
            .context("iris landmark inference failed")?;
        if outputs.len() != 2 {
            bail!(
                "iris landmark model returned {} outputs, expected 2",
                outputs.len()
            );
        }
        let (_, contour_raw) = outputs[0]
            .try_extract_tensor::<f32>()
            .context("iris model contour output")?;
        let (_, iris_raw) = outputs[1]
            .try_extract_tensor::<f32>()
            .context("iris model iris output")?;
        if contour_raw.len() != n * CONTOUR_POINTS * 3 || iris_raw.len() != n * 15 {
            bail!(
                "iris landmark model returned {} contour and {} iris values, expected {} and {}",
                contour_raw.len(),
                iris_raw.len(),
                n * CONTOUR_POINTS * 3,
                n * 15
            );
        }
        if contour_raw
            .iter()
            .chain(iris_raw.iter())
            .any(|v| !v.is_finite())
        {
            bail!("iris landmark model returned non-finite coordinates");
        }
        Ok(crops
            .iter()
            .zip(contour_raw.chunks_exact(CONTOUR_POINTS * 3))
            .zip(iris_raw.chunks_exact(15))
            .map(|((crop, contour), iris_out)| {
                let contour: Vec<Point> = contour
                    .chunks_exact(3)
                    .map(|p| crop.to_image(p[0], p[1]))
                    .collect();
                let mut iris = [[0.0f32; 2]; 5];
                for (o, p) in iris.iter_mut().zip(iris_out.chunks_exact(3)) {
                    *o = crop.to_image(p[0], p[1]);
                }
                IrisResult { iris, contour }
            })
            .collect())
    }
}

fn fill_crop(img: &RgbImage, crop: &EyeCrop, channels_first: bool, out: &mut [f32]) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    let step = crop.side / CROP as f32;
    let n = step.ceil().clamp(1.0, 8.0) as usize;
    let (s, c) = crop.angle.sin_cos();
    let plane = CROP * CROP;
    // Sub-sample position in crop edge coordinates, centred on the crop: a along x
    // (mirrored if asked), b along y. The rotation's products depend on the column or
    // the row alone, so they are computed once per column and once per row; each
    // sample then adds them exactly as the whole expression would.
    let centred = |k: usize, i: usize| {
        let x = k as f32 + (i as f32 + 0.5) / n as f32;
        x / CROP as f32 - 0.5
    };
    let mut cols = Vec::with_capacity(CROP * n);
    for u in 0..CROP {
        for i in 0..n {
            let a = if crop.mirror {
                -centred(u, i)
            } else {
                centred(u, i)
            };
            cols.push((a * c, a * s));
        }
    }
    let mut rows = Vec::with_capacity(CROP * n);
    for v in 0..CROP {
        for j in 0..n {
            let b = centred(v, j);
            rows.push((b * s, b * c));
        }
    }
    let k = 1.0 / (255.0 * (n * n) as f32);
    let store = |out: &mut [f32], v: usize, u: usize, acc: [f32; 3]| {
        for (ch, a) in acc.iter().enumerate() {
            let idx = if channels_first {
                ch * plane + v * CROP + u
            } else {
                (v * CROP + u) * 3 + ch
            };
            out[idx] = a * k;
        }
    };
    // A crop inside the picture, on a CPU with AVX2: eight output pixels at a time. Every
    // sample and its right and lower neighbours lie inside the picture there, so the
    // clamps are left out; the arithmetic of each sample and the order of the sums stay
    // those of `bilinear_clamped` below (the result is the same to the bit).
    #[cfg(target_arch = "x86_64")]
    if footprint_inside(crop, w, h)
        && std::arch::is_x86_feature_detected!("avx2")
        && raw.len() < i32::MAX as usize
    {
        let mut block = [[0.0f32; 8]; 3];
        for v in 0..CROP {
            let row = &rows[v * n..(v + 1) * n];
            for u in (0..CROP).step_by(8) {
                // SAFETY: AVX2 is present (checked above); every byte offset the kernel
                // reads is inside `raw`, as `footprint_inside` guarantees, and fits in an
                // i32 (checked above).
                unsafe {
                    avx2::eight_pixels(raw, w, crop, &cols[u * n..(u + 8) * n], n, row, &mut block)
                };
                let [r, g, b] = &block;
                for (l, ((&r, &g), &b)) in r.iter().zip(g).zip(b).enumerate() {
                    store(out, v, u + l, [r, g, b]);
                }
            }
        }
        return;
    }
    for v in 0..CROP {
        let row = &rows[v * n..(v + 1) * n];
        for u in 0..CROP {
            let col = &cols[u * n..(u + 1) * n];
            let mut acc = [0.0f32; 3];
            for &(bs, bc) in row {
                for &(ac, as_) in col {
                    let px = crop.center[0] + crop.side * (ac - bs);
                    let py = crop.center[1] + crop.side * (as_ + bc);
                    let p = bilinear_clamped(raw, w, h, px, py);
                    acc[0] += p[0];
                    acc[1] += p[1];
                    acc[2] += p[2];
                }
            }
            store(out, v, u, acc);
        }
    }
}

/// The crop's samples eight output pixels at a time, one per AVX2 lane. Each lane does
/// the scalar code's operations in its order (no fused multiply-adds), so the values
/// are the same to the bit; the four neighbours of eight samples come in four gathers.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::EyeCrop;
    use std::arch::x86_64::*;

    /// Sums over the samples of the output pixels whose sample columns are `cols`
    /// (eight pixels, `n` samples each, pixel-major) on the output row whose sample
    /// rows are `row`, into `acc[channel][lane]`.
    ///
    /// # Safety
    /// AVX2 must be present, and every sample of the crop must have its four bilinear
    /// neighbours inside the `w`-wide picture `raw` with a row below to spare (the
    /// gathers read four bytes from each neighbour's first byte).
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn eight_pixels(
        raw: &[u8],
        w: usize,
        crop: &EyeCrop,
        cols: &[(f32, f32)],
        n: usize,
        row: &[(f32, f32)],
        acc: &mut [[f32; 8]; 3],
    ) {
        let base = raw.as_ptr() as *const i32;
        let cx = _mm256_set1_ps(crop.center[0]);
        let cy = _mm256_set1_ps(crop.center[1]);
        let side = _mm256_set1_ps(crop.side);
        let one = _mm256_set1_ps(1.0);
        let byte = _mm256_set1_epi32(0xFF);
        let stride = _mm256_set1_epi32((3 * w) as i32);
        let wv = _mm256_set1_epi32(w as i32);
        let three = _mm256_set1_epi32(3);
        let mut sums = [_mm256_setzero_ps(); 3];
        for &(bs, bc) in row {
            let bs = _mm256_set1_ps(bs);
            let bc = _mm256_set1_ps(bc);
            for i in 0..n {
                let at = |l: usize| cols[l * n + i];
                let ac = _mm256_setr_ps(
                    at(0).0,
                    at(1).0,
                    at(2).0,
                    at(3).0,
                    at(4).0,
                    at(5).0,
                    at(6).0,
                    at(7).0,
                );
                let as_ = _mm256_setr_ps(
                    at(0).1,
                    at(1).1,
                    at(2).1,
                    at(3).1,
                    at(4).1,
                    at(5).1,
                    at(6).1,
                    at(7).1,
                );
                let px = _mm256_add_ps(cx, _mm256_mul_ps(side, _mm256_sub_ps(ac, bs)));
                let py = _mm256_add_ps(cy, _mm256_mul_ps(side, _mm256_add_ps(as_, bc)));
                let x0 = _mm256_cvttps_epi32(px);
                let y0 = _mm256_cvttps_epi32(py);
                let fx = _mm256_sub_ps(px, _mm256_cvtepi32_ps(x0));
                let fy = _mm256_sub_ps(py, _mm256_cvtepi32_ps(y0));
                let gx = _mm256_sub_ps(one, fx);
                let gy = _mm256_sub_ps(one, fy);
                let tl =
                    _mm256_mullo_epi32(_mm256_add_epi32(_mm256_mullo_epi32(y0, wv), x0), three);
                let tr = _mm256_add_epi32(tl, three);
                let bl = _mm256_add_epi32(tl, stride);
                let br = _mm256_add_epi32(bl, three);
                let g = [
                    _mm256_i32gather_epi32::<1>(base, tl),
                    _mm256_i32gather_epi32::<1>(base, tr),
                    _mm256_i32gather_epi32::<1>(base, bl),
                    _mm256_i32gather_epi32::<1>(base, br),
                ];
                for (ch, sum) in sums.iter_mut().enumerate() {
                    let shift = _mm_cvtsi32_si128(8 * ch as i32);
                    let v = |x: __m256i| {
                        _mm256_cvtepi32_ps(_mm256_and_si256(_mm256_srl_epi32(x, shift), byte))
                    };
                    let t = _mm256_add_ps(_mm256_mul_ps(v(g[0]), gx), _mm256_mul_ps(v(g[1]), fx));
                    let b = _mm256_add_ps(_mm256_mul_ps(v(g[2]), gx), _mm256_mul_ps(v(g[3]), fx));
                    *sum = _mm256_add_ps(
                        *sum,
                        _mm256_add_ps(_mm256_mul_ps(t, gy), _mm256_mul_ps(b, fy)),
                    );
                }
            }
        }
        for (out, sum) in acc.iter_mut().zip(sums) {
            _mm256_storeu_ps(out.as_mut_ptr(), sum);
        }
    }
}

/// The pixels the iris model's crops of a pair of eyes read in a `w` x `h` picture
/// (`predict_pair`'s corners); `None` when there is no crop to make.
pub(crate) fn pair_reads(
    right: (Point, Point),
    left: (Point, Point),
    w: u32,
    h: u32,
) -> Option<facereel_media::PixelRect> {
    let mut out: Option<facereel_media::PixelRect> = None;
    for (corners, mirror) in [(right, false), (left, true)] {
        let crop = EyeCrop::from_corners(corners.0, corners.1, mirror).ok()?;
        let r = crop_reads(&crop, w, h)?;
        out = Some(match out {
            None => r,
            Some(o) => o.union(&r),
        });
    }
    out
}

/// The pixels `fill_crop` reads for `crop`: its rotated square grown by the bilinear
/// neighbour and a pixel for rounding, clamped as the samples are.
fn crop_reads(crop: &EyeCrop, w: u32, h: u32) -> Option<facereel_media::PixelRect> {
    let e = crop.half_extent() + 2.0;
    let [cx, cy] = crop.center;
    if !(e.is_finite() && cx.is_finite() && cy.is_finite()) || w == 0 || h == 0 {
        return None;
    }
    let span = |lo: f32, hi: f32, size: u32| {
        let last = (size - 1) as f32;
        (
            lo.floor().clamp(0.0, last) as u32,
            hi.ceil().clamp(0.0, last) as u32 + 1,
        )
    };
    let (x0, x1) = span(cx - e, cx + e, w);
    let (y0, y1) = span(cy - e, cy + e, h);
    Some(facereel_media::PixelRect { x0, y0, x1, y1 })
}

/// Whether every sample of `crop` has its four bilinear neighbours inside a `w` x `h`
/// picture with a pixel to spare: the crop's rotated square, grown by a pixel for
/// rounding, lies within `1..w-2` x `1..h-2`.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
fn footprint_inside(crop: &EyeCrop, w: usize, h: usize) -> bool {
    let e = crop.half_extent() + 1.0;
    let [cx, cy] = crop.center;
    let fits =
        cx - e >= 1.0 && cy - e >= 1.0 && cx + e <= w as f32 - 2.0 && cy + e <= h as f32 - 2.0;
    fits && crop.side.is_finite() && w >= 2 && h >= 2
}

fn bilinear_clamped(raw: &[u8], w: usize, h: usize, x: f32, y: f32) -> [f32; 3] {
    let x = if x.is_finite() {
        x.clamp(0.0, (w - 1) as f32)
    } else {
        0.0
    };
    let y = if y.is_finite() {
        y.clamp(0.0, (h - 1) as f32)
    } else {
        0.0
    };
    // Both are finite and not negative here, where truncation is the floor (and
    // needs no call into the maths library, which `floor` is without SSE4.1).
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let (r0, r1) = (y0 * w, y1 * w);
    let mut o = [0.0f32; 3];
    for (ch, v) in o.iter_mut().enumerate() {
        let px = |i: usize| raw[i * 3 + ch] as f32;
        let top = px(r0 + x0) * (1.0 - fx) + px(r0 + x1) * fx;
        let bot = px(r1 + x0) * (1.0 - fx) + px(r1 + x1) * fx;
        *v = top * (1.0 - fy) + bot * fy;
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn near(a: Point, b: Point) -> bool {
        (a[0] - b[0]).abs() < 1e-3 && (a[1] - b[1]).abs() < 1e-3
    }

    #[test]
    fn crop_geometry_follows_the_corner_line() {
        let c = EyeCrop::from_corners([90.0, 50.0], [110.0, 50.0], false).unwrap();
        assert!(near(c.center, [100.0, 50.0]));
        assert!((c.side - 46.0).abs() < 1e-4);
        assert!(near(c.to_image(32.0, 32.0), [100.0, 50.0]));
        assert!(near(c.to_image(0.0, 0.0), [77.0, 27.0]));
        // Swapped corners give the same crop.
        let d = EyeCrop::from_corners([110.0, 50.0], [90.0, 50.0], false).unwrap();
        assert_eq!(c, d);
        // Mirroring flips x about the centre.
        let m = EyeCrop::from_corners([90.0, 50.0], [110.0, 50.0], true).unwrap();
        assert!(near(m.to_image(0.0, 0.0), [123.0, 27.0]));
        // A corner line turned by 90 degrees turns the crop's x axis with it.
        let r = EyeCrop::from_corners([100.0, 40.0], [100.0, 60.0], false).unwrap();
        assert!(near(r.to_image(64.0, 32.0), [100.0, 73.0]));
    }

    #[test]
    fn corners_too_close_are_an_error() {
        assert!(EyeCrop::from_corners([5.0, 5.0], [5.2, 5.0], false).is_err());
        assert!(EyeCrop::from_corners([f32::NAN, 5.0], [9.0, 5.0], false).is_err());
    }

    /// The crop as its definition reads, one sample at a time.
    fn fill_crop_by_definition(img: &RgbImage, crop: &EyeCrop) -> Vec<f32> {
        let (w, h) = (img.width() as f32, img.height() as f32);
        let n = (crop.side / CROP as f32).ceil().clamp(1.0, 8.0) as usize;
        let (s, c) = crop.angle.sin_cos();
        let mut out = vec![0.0f32; 3 * CROP * CROP];
        for v in 0..CROP {
            for u in 0..CROP {
                let mut acc = [0.0f32; 3];
                for j in 0..n {
                    for i in 0..n {
                        let x = u as f32 + (i as f32 + 0.5) / n as f32;
                        let y = v as f32 + (j as f32 + 0.5) / n as f32;
                        let mut a = x / CROP as f32 - 0.5;
                        let b = y / CROP as f32 - 0.5;
                        if crop.mirror {
                            a = -a;
                        }
                        let px = (crop.center[0] + crop.side * (a * c - b * s)).clamp(0.0, w - 1.0);
                        let py = (crop.center[1] + crop.side * (a * s + b * c)).clamp(0.0, h - 1.0);
                        let (x0, y0) = (px.floor(), py.floor());
                        let (x1, y1) = ((x0 + 1.0).min(w - 1.0), (y0 + 1.0).min(h - 1.0));
                        let (fx, fy) = (px - x0, py - y0);
                        for (ch, acc) in acc.iter_mut().enumerate() {
                            let at = |x: f32, y: f32| img.get_pixel(x as u32, y as u32)[ch] as f32;
                            let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
                            let bot = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
                            *acc += top * (1.0 - fy) + bot * fy;
                        }
                    }
                }
                let k = 1.0 / (255.0 * (n * n) as f32);
                for (ch, a) in acc.iter().enumerate() {
                    out[ch * CROP * CROP + v * CROP + u] = a * k;
                }
            }
        }
        out
    }

    #[test]
    fn fill_crop_equals_its_definition() {
        let img = RgbImage::from_fn(300, 200, |x, y| {
            image::Rgb([
                (x % 256) as u8,
                ((x * y) % 251) as u8,
                ((y * 3) % 256) as u8,
            ])
        });
        // One sample per pixel, several, mirrored, turned, and past the image's edge.
        for (a, b, mirror) in [
            ([100.0, 100.0], [120.0, 104.0], false),
            ([40.0, 60.0], [230.0, 20.0], true),
            ([-10.0, 190.0], [60.0, 210.0], false),
        ] {
            let crop = EyeCrop::from_corners(a, b, mirror).unwrap();
            let mut buf = vec![0.0f32; 3 * CROP * CROP];
            fill_crop(&img, &crop, true, &mut buf);
            assert!(buf == fill_crop_by_definition(&img, &crop), "{crop:?}");
        }
    }

    #[test]
    fn fill_crop_equals_its_definition_for_random_crops() {
        // Crops inside the picture take the path without clamps, crops across its edge
        // the clamped one; both must give the definition's values to the bit. A small
        // linear congruential generator keeps the cases the same from run to run.
        let img = RgbImage::from_fn(160, 120, |x, y| {
            image::Rgb([
                ((x * 7 + y) % 256) as u8,
                ((x * y) % 253) as u8,
                ((x + y * 5) % 256) as u8,
            ])
        });
        let mut rng = crate::test_rng::Lcg::new(0x2545_f491);
        let mut next = |lo: f32, hi: f32| rng.uniform(lo as f64, hi as f64) as f32;
        let mut inside = 0;
        for k in 0..60 {
            let a = [next(-20.0, 180.0), next(-20.0, 140.0)];
            let len = next(2.0, 90.0);
            let t = next(-3.2, 3.2);
            let b = [a[0] + len * t.cos(), a[1] + len * t.sin()];
            let crop = EyeCrop::from_corners(a, b, k % 3 == 0).unwrap();
            inside += usize::from(footprint_inside(&crop, 160, 120));
            let mut buf = vec![0.0f32; 3 * CROP * CROP];
            fill_crop(&img, &crop, true, &mut buf);
            assert!(buf == fill_crop_by_definition(&img, &crop), "{crop:?}");
        }
        assert!((5..=55).contains(&inside), "{inside} of 60 crops inside");
    }

    #[test]
    fn fill_crop_mirrors_and_replicates_the_border() {
        // Left half black, right half white.
        let mut img = RgbImage::new(40, 20);
        for (x, _, p) in img.enumerate_pixels_mut() {
            if x >= 20 {
                *p = image::Rgb([255, 255, 255]);
            }
        }
        let mut buf = vec![0.0f32; 3 * 64 * 64];
        let crop = EyeCrop::from_corners([15.0, 9.5], [24.0, 9.5], false).unwrap();
        fill_crop(&img, &crop, true, &mut buf);
        assert!(buf[32 * 64 + 2] < 0.01 && buf[32 * 64 + 61] > 0.99);
        // Rows above the image repeat the top row.
        assert_eq!(buf[61], buf[32 * 64 + 61]);
        let crop = EyeCrop {
            mirror: true,
            ..crop
        };
        fill_crop(&img, &crop, true, &mut buf);
        assert!(buf[32 * 64 + 2] > 0.99 && buf[32 * 64 + 61] < 0.01);
    }
}
