//! The training convolution: burn's flex convolution forward, with the
//! gradient of its input computed over the whole batch at once.
//!
//! burn-flex 0.22 takes the input gradient of a convolution through a
//! transposed convolution that runs one GEMM per image. Deep in the eye
//! network an image is 1x2 or 1x3 pixels, so each of those GEMMs is a
//! matrix-vector product; measured, they were 43% of an eye-crop training
//! step. Here the images of a batch are laid side by side in one column
//! matrix: `dcols = W^T dY` is a single well-shaped GEMM (4,608 x 32 x 512 in
//! the last stage), and col2im adds the columns back into the input's shape.
//!
//! The 3x3 stride-1 layers of 4 pixels and more take their forward and input
//! gradient through `super::winograd` instead of im2col, and those of 8
//! pixels and more their weight gradient too.
//!
//! The operation is a burn backend extension with its own backward step, so
//! the rest of the network keeps burn's autodiff. It runs only while
//! training; evaluation and ONNX export use the `Conv2d` module itself.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::Tensor;
use rayon::prelude::*;
use std::borrow::Cow;
use std::sync::{Arc, Mutex};

use super::flex::{dims4, each_chunk, filled, overlap, tensor, with_f32, Fill};
use super::matmul::{matmul, with_scratch};
use super::winograd;
pub use super::winograd::Kept;

/// A square-kernel convolution without bias, as the ResNet uses them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Stride, both axes.
    pub stride: usize,
    /// Zero padding, every side.
    pub padding: usize,
}

impl ConvGeometry {
    #[cfg(test)]
    fn options(self) -> burn::tensor::ops::ConvOptions<2> {
        burn::tensor::ops::ConvOptions::new(
            [self.stride, self.stride],
            [self.padding, self.padding],
            [1, 1],
            1,
        )
    }
}

/// The training convolution, as a backend operation with its own backward pass.
#[backend_extension(Flex, Autodiff)]
pub(crate) trait TrainConv: Backend {
    /// `x` `[n, cin, h, w]` convolved with `weight` `[cout, cin, k, k]`.
    fn conv2d_train(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self>;
}

impl TrainConv for Flex {
    fn conv2d_train(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        forward(&x, &weight, ConvGeometry { stride, padding }, false).0
    }
}

#[derive(Debug)]
struct TrainConvBackward;

impl Backward<Flex, 2> for TrainConvBackward {
    type State = (NodeId, NodeId, ConvGeometry, Option<Arc<Kept>>);

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_weight] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x_state, weight_state, geometry, kept) = ops.state;
        let x = checkpointer.retrieve_node_output::<FlexTensor>(x_state);
        let weight = checkpointer.retrieve_node_output::<FlexTensor>(weight_state);
        let (dx, dw) = gradients(
            &x,
            &weight,
            kept.as_deref(),
            &grad,
            geometry,
            [node_x.is_some(), node_weight.is_some()],
        );
        if let (Some(node), Some(dx)) = (node_x, dx) {
            grads.register::<Flex>(node.id, dx);
        }
        if let (Some(node), Some(dw)) = (node_weight, dw) {
            grads.register::<Flex>(node.id, dw);
        }
    }
}

impl<C: CheckpointStrategy> TrainConv for Autodiff<Flex, C> {
    fn conv2d_train(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        let geometry = ConvGeometry { stride, padding };
        match TrainConvBackward
            .prepare::<C>([x.node(), weight.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let weight_state = prep.checkpoint(&weight);
                let (out, kept) = forward(x.primitive(), weight.primitive(), geometry, true);
                let state = (x_state, weight_state, geometry, kept.map(Arc::new));
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(forward(x.primitive(), weight.primitive(), geometry, false).0)
            }
        }
    }
}

/// The training convolution on burn tensors (flex or flex autodiff device).
pub(crate) fn conv2d_train(x: Tensor<4>, weight: Tensor<4>, geometry: ConvGeometry) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as TrainConv>::conv2d_train(
        x.into_dispatch(),
        weight.into_dispatch(),
        geometry.stride,
        geometry.padding,
    ))
}

/// Output height and width of a convolution.
fn out_hw([h, w]: [usize; 2], k: [usize; 2], g: ConvGeometry) -> [usize; 2] {
    let o = |i: usize, k: usize| (i + 2 * g.padding).saturating_sub(k) / g.stride + 1;
    [o(h, k[0]), o(w, k[1])]
}

/// The output, and, with `keep` (a backward step to come), what the
/// input gradient can reuse of the forward.
fn forward(
    x: &FlexTensor,
    weight: &FlexTensor,
    g: ConvGeometry,
    keep: bool,
) -> (FlexTensor, Option<Kept>) {
    let x_dims = dims4(x);
    let w_dims = dims4(weight);
    let [oh, ow] = out_hw([x_dims[2], x_dims[3]], [w_dims[2], w_dims[3]], g);
    let (y, kept) = with_f32(x, |x| {
        with_f32(weight, |w| conv2d_forward(x, x_dims, w, w_dims, g, keep))
    });
    (tensor(y, [x_dims[0], w_dims[0], oh, ow]), kept)
}

/// The gradients of the input and of the weights from the gradient of the
/// output, each only where `[input, weights]` asks for it.
fn gradients(
    x: &FlexTensor,
    weight: &FlexTensor,
    kept: Option<&Kept>,
    grad: &FlexTensor,
    g: ConvGeometry,
    [want_dx, want_dw]: [bool; 2],
) -> (Option<FlexTensor>, Option<FlexTensor>) {
    let (x_dims, w_dims) = (dims4(x), dims4(weight));
    with_f32(x, |xs| {
        with_f32(weight, |ws| {
            with_f32(grad, |dy| {
                let dx = want_dx.then(|| {
                    let dx = conv2d_input_grad(ws, w_dims, kept, dy, x_dims, g);
                    tensor(dx, x_dims)
                });
                let dw =
                    want_dw.then(|| tensor(conv2d_weight_grad(xs, x_dims, dy, w_dims, g), w_dims));
                (dx, dw)
            })
        })
    })
}

/// Columns (images x output pixels) below which a GEMM is too thin to run
/// well; images are grouped until a group's columns reach it.
const MIN_COLUMNS: usize = 256;

/// Multiply-adds above which one GEMM is worth splitting over threads.
const PARALLEL_GEMM: usize = 192 * 192 * 192;

/// The output positions `lo..hi` (of `out`) whose input position
/// `o * stride + offset - padding` falls inside `0..len`.
fn valid(out: usize, stride: usize, padding: usize, offset: usize, len: usize) -> (usize, usize) {
    let lo = padding.saturating_sub(offset).div_ceil(stride).min(out);
    let hi = match (len + padding).checked_sub(offset + 1) {
        Some(last) => (last / stride + 1).min(out),
        None => 0,
    };
    (lo, hi.max(lo))
}

/// Weight-gradient partial sums between calls: made on worker threads and
/// added up on the caller's, so shared rather than per thread. Each is
/// written in full by its first GEMM, so reuse needs no zeroing.
static PARTIALS: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());

/// `len` elements of reused memory holding stale values (see [`PARTIALS`]).
fn take_partial(len: usize) -> Vec<f32> {
    let reused = PARTIALS.lock().ok().and_then(|mut p| p.pop());
    let mut buf = reused.unwrap_or_default();
    buf.resize(len, 0.0);
    buf
}

/// Add `src` into every `stride`-th element of `line` from the first: the
/// adjoint of [`Fill::strided`], vectorised the same way.
fn strided_add(line: &mut [f32], stride: usize, src: &[f32]) {
    if src.is_empty() {
        return;
    }
    let line = &mut line[..(src.len() - 1) * stride + 1];
    match stride {
        1 => {
            for (d, v) in line.iter_mut().zip(src) {
                *d += v;
            }
        }
        2 => {
            let (pairs, last) = line.as_chunks_mut::<2>();
            for (p, v) in pairs.iter_mut().zip(src) {
                p[0] += v;
            }
            if let (Some(d), Some(v)) = (last.first_mut(), src.last()) {
                *d += v;
            }
        }
        _ => {
            for (i, v) in src.iter().enumerate() {
                line[i * stride] += v;
            }
        }
    }
}

/// How a batch is cut into groups of images, each one GEMM wide.
#[derive(Clone, Copy)]
struct Plan {
    n: usize,
    cin: usize,
    h: usize,
    w: usize,
    cout: usize,
    kh: usize,
    kw: usize,
    oh: usize,
    ow: usize,
    g: ConvGeometry,
    per_group: usize,
}

impl Plan {
    fn new(x_dims: [usize; 4], w_dims: [usize; 4], g: ConvGeometry) -> Plan {
        let [n, cin, h, w] = x_dims;
        let [cout, _, kh, kw] = w_dims;
        let [oh, ow] = out_hw([h, w], [kh, kw], g);
        let p = (oh * ow).max(1);
        Plan {
            n,
            cin,
            h,
            w,
            cout,
            kh,
            kw,
            oh,
            ow,
            g,
            per_group: MIN_COLUMNS.div_ceil(p).clamp(1, n.max(1)),
        }
    }
    fn k(&self) -> usize {
        self.cin * self.kh * self.kw
    }
    fn p(&self) -> usize {
        self.oh * self.ow
    }
    fn image(&self) -> usize {
        self.cin * self.h * self.w
    }
    /// Row length of the column and gathered-gradient matrices of `nb`
    /// images: their `nb * p` columns, and 16 unused ones when that is a
    /// multiple of 1,024. Rows exactly 4 KB apart put a GEMM kernel's
    /// loads down a matrix's column into the same few L1 sets: the stem's
    /// weight-gradient GEMM measured 17% slower, the forward 3-5%.
    fn ld(&self, nb: usize) -> usize {
        let n = nb * self.p();
        if n.is_multiple_of(1024) {
            n + 16
        } else {
            n
        }
    }
    /// 3x3 stride-1 "same" layers of 4 pixels a side and more: forward
    /// and input gradient by [`winograd`], F(4x4) from 8 pixels, F(2x2)
    /// below (measured faster than im2col on every such layer of the
    /// face-crop network, and than F(2x2) from 8 pixels; below 4 pixels
    /// most of a tile's input block would be padding).
    fn winograd(&self) -> Option<winograd::Algorithm> {
        if !winograd::applies([self.kh, self.kw], self.g.stride, self.g.padding) {
            return None;
        }
        match self.h.min(self.w) {
            8.. => Some(winograd::Algorithm::F4),
            4..8 => Some(winograd::Algorithm::F2),
            _ => None,
        }
    }
    fn empty(&self) -> bool {
        self.n == 0 || self.p() == 0 || self.k() == 0 || self.cout == 0
    }
    fn groups(&self) -> usize {
        self.n.div_ceil(self.per_group)
    }
    /// Stride 1 with outputs as wide as inputs (the 3x3 convolutions with
    /// padding 1): a kernel position maps output pixel `i` to input pixel
    /// `i + shift`, so whole rows of an image move in one copy.
    fn flat(&self) -> bool {
        self.g.stride == 1 && self.ow == self.w
    }
    /// Input pixel index minus output pixel index at kernel position
    /// `(ky, kx)`, for [`Plan::flat`] plans.
    fn shift(&self, ky: usize, kx: usize) -> isize {
        let pad = self.g.padding as isize;
        (ky as isize - pad) * self.w as isize + (kx as isize - pad)
    }
    /// Zero the entries of columns `[k, nb * p]` whose kernel position
    /// falls outside the image's width (they wrap to the next row in a
    /// [`Plan::flat`] plan's index arithmetic), so col2im adds whole rows.
    fn clear_wraps(&self, cols: &mut [f32], nb: usize) {
        let ncols = nb * self.p();
        let clear = |(r, row): (usize, &mut [f32])| {
            let kx = r % self.kw;
            let (ox0, ox1) = valid(self.ow, 1, self.g.padding, kx, self.w);
            if ox0 == 0 && ox1 == self.ow {
                return;
            }
            for line in row.chunks_exact_mut(self.ow.max(1)) {
                line[..ox0].fill(0.0);
                line[ox1..].fill(0.0);
            }
        };
        let rows = &mut cols[..self.k() * ncols];
        each_chunk(rows, ncols, self.split_inside(nb), clear);
    }
    /// Whether the work on a group of `nb` images is itself split over the
    /// threads: when there are fewer groups than threads (deep layers,
    /// where a batch is one GEMM wide), else the groups keep them busy.
    fn split_inside(&self, nb: usize) -> bool {
        nb > 1 && self.groups() < rayon::current_num_threads()
    }
    /// Threads inside each GEMM: all when groups run one after another or
    /// there is a single group, none when groups already share the threads.
    fn parallelism(
        &self,
        m: usize,
        n: usize,
        k: usize,
        groups_in_parallel: bool,
    ) -> gemm::Parallelism {
        if (groups_in_parallel && self.groups() > 1) || m * n * k < PARALLEL_GEMM {
            gemm::Parallelism::None
        } else {
            gemm::Parallelism::Rayon(0)
        }
    }

    /// `x`'s images `b0..b0 + nb` as columns `[k, nb * p]`, rows
    /// [`Plan::ld`] apart.
    ///
    /// The columns are appended in their row-major order, zeros where the
    /// kernel overlaps the padding: a zero-filled buffer written over
    /// afterwards cost a memset of every column (2% of a face-crop step).
    fn im2col(&self, x: &[f32], b0: usize, nb: usize) -> Vec<f32> {
        let s = self.g.stride;
        let (hw, ld) = (self.h * self.w, self.ld(nb));
        // One run per input channel: its kh * kw rows.
        let rows = self.kh * self.kw * ld;
        filled(self.cin * rows, rows, self.split_inside(nb), |ci, cols| {
            if self.phased() {
                let per = s * s * self.p();
                with_scratch(nb * per, |phases| {
                    for (bl, out) in phases.chunks_exact_mut(per).enumerate() {
                        self.split_phases(&x[((b0 + bl) * self.cin + ci) * hw..][..hw], out);
                    }
                    self.phase_columns(phases, nb, cols);
                });
                return;
            }
            for ky in 0..self.kh {
                let (oy0, oy1) = valid(self.oh, s, self.g.padding, ky, self.h);
                for kx in 0..self.kw {
                    let (ox0, ox1) = valid(self.ow, s, self.g.padding, kx, self.w);
                    for bl in 0..nb {
                        let plane = &x[((b0 + bl) * self.cin + ci) * hw..][..hw];
                        cols.zeros(oy0 * self.ow);
                        if self.flat() {
                            let len = (oy1 - oy0) * self.ow;
                            let first = self.shift(ky, kx) + (oy0 * self.ow) as isize;
                            cols.shifted(plane, first, len, self.ow, (ox0, ox1));
                            cols.zeros((self.oh - oy1) * self.ow);
                            continue;
                        }
                        for oy in oy0..oy1 {
                            let iy = oy * s + ky - self.g.padding;
                            let line = &plane[iy * self.w..][..self.w];
                            cols.zeros(ox0);
                            if ox1 > ox0 {
                                let ix0 = ox0 * s + kx - self.g.padding;
                                cols.strided(&line[ix0..], s, ox1 - ox0);
                            }
                            cols.zeros(self.ow - ox1);
                        }
                        cols.zeros((self.oh - oy1) * self.ow);
                    }
                    cols.zeros(ld - nb * self.p());
                }
            }
        })
    }

    /// Stride above 1, at least 4 kernel positions per phase, and outputs
    /// at least `ceil(h / stride)` by `ceil(w / stride)` (the 7x7 stem):
    /// split into its stride's phases ([`Plan::split_phases`]), an image
    /// gives each kernel position's pixels as one shifted run of a phase,
    /// as a [`Plan::flat`] plan's plane does, instead of one strided copy
    /// per row. The split is one more pass over the plane: the stem's
    /// im2col ran 1.4-1.7x (12 positions per phase), the 3x3 stride-2
    /// layers' 0.8-1.2x (2.25) and the 1x1 ones' 0.2x.
    fn phased(&self) -> bool {
        let s = self.g.stride;
        s > 1
            && self.kh * self.kw >= 4 * s * s
            && self.oh >= self.h.div_ceil(s)
            && self.ow >= self.w.div_ceil(s)
    }
    /// Plane `plane` (`[h, w]`) as its stride's `s²` phases into `out`,
    /// each `[oh, ow]`: row `r`, column `c` of phase `(py, px)` is pixel
    /// `(r s + py, c s + px)`, zero past the plane.
    fn split_phases(&self, plane: &[f32], out: &mut [f32]) {
        let s = self.g.stride;
        for (q, phase) in out.chunks_exact_mut(self.p()).enumerate() {
            let (py, px) = (q / s, q % s);
            for (r, row) in phase.chunks_exact_mut(self.ow).enumerate() {
                let iy = r * s + py;
                let mut taken = 0;
                if iy < self.h && px < self.w {
                    let line = &plane[iy * self.w + px..(iy + 1) * self.w];
                    for (d, run) in row.iter_mut().zip(line.chunks(s)) {
                        *d = run[0];
                        taken += 1;
                    }
                }
                row[taken..].fill(0.0);
            }
        }
    }
    /// [`Plan::im2col`]'s rows of one input channel, from its `nb` images'
    /// phases (`[nb][s²][oh, ow]`, [`Plan::split_phases`]).
    fn phase_columns(&self, phases: &[f32], nb: usize, cols: &mut Fill) {
        let (s, pad, p, ow) = (self.g.stride, self.g.padding as isize, self.p(), self.ow);
        // A kernel offset's phase and its shift in phase pixels.
        let phase_of = |k: usize| {
            let o = k as isize - pad;
            (o.rem_euclid(s as isize) as usize, o.div_euclid(s as isize))
        };
        for ky in 0..self.kh {
            let (oy0, oy1) = valid(self.oh, s, self.g.padding, ky, self.h);
            let (py, dy) = phase_of(ky);
            for kx in 0..self.kw {
                let (ox0, ox1) = valid(ow, s, self.g.padding, kx, self.w);
                let (px, dx) = phase_of(kx);
                for bl in 0..nb {
                    let phase = &phases[((bl * s + py) * s + px) * p..][..p];
                    let first = dy * ow as isize + dx + (oy0 * ow) as isize;
                    cols.zeros(oy0 * ow);
                    cols.shifted(phase, first, (oy1 - oy0) * ow, ow, (ox0, ox1));
                    cols.zeros((self.oh - oy1) * ow);
                }
                cols.zeros(self.ld(nb) - nb * p);
            }
        }
    }

    /// Add columns `[k, nb * p]` back into images `[nb, cin, h, w]`: the
    /// adjoint of [`Plan::im2col`].
    fn col2im(&self, cols: &[f32], dx: &mut [f32], nb: usize) {
        let (p, ncols, s) = (self.p(), nb * self.p(), self.g.stride);
        let hw = self.h * self.w;
        let add_image = |(bl, image): (usize, &mut [f32])| {
            for ci in 0..self.cin {
                let plane = &mut image[ci * hw..][..hw];
                for ky in 0..self.kh {
                    let (oy0, oy1) = valid(self.oh, s, self.g.padding, ky, self.h);
                    for kx in 0..self.kw {
                        let (ox0, ox1) = valid(self.ow, s, self.g.padding, kx, self.w);
                        if ox1 == ox0 {
                            continue;
                        }
                        let row = &cols[((ci * self.kh + ky) * self.kw + kx) * ncols..][..ncols];
                        let src = &row[bl * p..(bl + 1) * p];
                        if self.flat() {
                            // The columns outside ox0..ox1 were zeroed
                            // (`clear_wraps`): whole rows add in one run.
                            let src = &src[oy0 * self.ow..oy1 * self.ow];
                            let first = self.shift(ky, kx) + (oy0 * self.ow) as isize;
                            let (lo, hi) = overlap(first, src.len(), hw);
                            if hi > lo {
                                let at = first.saturating_add_unsigned(lo) as usize;
                                let dst = &mut plane[at..at + (hi - lo)];
                                for (d, v) in dst.iter_mut().zip(&src[lo..hi]) {
                                    *d += v;
                                }
                            }
                            continue;
                        }
                        for oy in oy0..oy1 {
                            let iy = oy * s + ky - self.g.padding;
                            let line = &mut plane[iy * self.w..][..self.w];
                            let src = &src[oy * self.ow + ox0..oy * self.ow + ox1];
                            let ix0 = ox0 * s + kx - self.g.padding;
                            strided_add(&mut line[ix0..], s, src);
                        }
                    }
                }
            }
        };
        let images = &mut dx[..nb * self.image()];
        each_chunk(images, self.image(), self.split_inside(nb), add_image);
    }

    /// Images `b0..b0 + nb` of `t` `[n, c, p]` as `[c, nb * p]`, rows
    /// [`Plan::ld`] apart: a single image in place when its rows already are.
    fn gather<'t>(&self, t: &'t [f32], c: usize, b0: usize, nb: usize) -> Cow<'t, [f32]> {
        let (p, ld) = (self.p(), self.ld(nb));
        if nb == 1 && ld == p {
            return Cow::Borrowed(&t[b0 * c * p..][..c * p]);
        }
        // Appended in order, not written over zeros (as in `im2col`).
        let mut out = Vec::with_capacity(c * ld);
        for ch in 0..c {
            for bl in 0..nb {
                let src = ((b0 + bl) * c + ch) * p;
                out.extend_from_slice(&t[src..src + p]);
            }
            out.resize(out.len() + ld - nb * p, 0.0);
        }
        Cow::Owned(out)
    }
}

/// `x` `[n, cin, h, w]` convolved with `w` `[cout, cin, kh, kw]`:
/// `[n, cout, oh, ow]` (no bias, groups or dilation), and, with `keep`,
/// what [`conv2d_input_grad`] can reuse of it for the same weights (see
/// [`Kept`]).
pub fn conv2d_forward(
    x: &[f32],
    x_dims: [usize; 4],
    w: &[f32],
    w_dims: [usize; 4],
    g: ConvGeometry,
    keep: bool,
) -> (Vec<f32>, Option<Kept>) {
    let plan = Plan::new(x_dims, w_dims, g);
    let (k, p, cout) = (plan.k(), plan.p(), plan.cout);
    if plan.empty() {
        return (vec![0f32; plan.n * cout * p], None);
    }
    if let Some(alg) = plan.winograd() {
        return winograd::forward(alg, x, x_dims, w, cout, keep);
    }
    let mut y = vec![0f32; plan.n * cout * p];
    y.par_chunks_mut(plan.per_group * cout * p)
        .enumerate()
        .for_each(|(gi, y_group)| {
            let (b0, nb) = (gi * plan.per_group, y_group.len() / (cout * p));
            let (cols, ld) = (plan.im2col(x, b0, nb), plan.ld(nb));
            let par = plan.parallelism(cout, nb * p, k, true);
            if nb == 1 {
                matmul(y_group, false, [cout, p, k], w, (1, k), &cols, (1, ld), par);
            } else {
                let n = nb * p;
                with_scratch(cout * n, |yt| {
                    matmul(yt, false, [cout, n, k], w, (1, k), &cols, (1, ld), par);
                    // [cout, nb * p] -> [nb, cout, p]
                    let copy_image = |(bl, image): (usize, &mut [f32])| {
                        for (c, plane) in image.chunks_exact_mut(p).enumerate() {
                            plane.copy_from_slice(&yt[c * n + bl * p..][..p]);
                        }
                    };
                    each_chunk(y_group, cout * p, plan.split_inside(nb), copy_image);
                });
            }
        });
    (y, None)
}

/// The gradient of a convolution's input `[n, cin, h, w]` from the
/// gradient of its output `dy` `[n, cout, oh, ow]` and its weights
/// `[cout, cin, kh, kw]`, with what the forward on those same weights kept
/// (`kept` from other weights of the same shape would give a wrong gradient).
pub fn conv2d_input_grad(
    w: &[f32],
    w_dims: [usize; 4],
    kept: Option<&Kept>,
    dy: &[f32],
    x_dims: [usize; 4],
    g: ConvGeometry,
) -> Vec<f32> {
    let plan = Plan::new(x_dims, w_dims, g);
    let (k, p, cout, image) = (plan.k(), plan.p(), plan.cout, plan.image());
    if plan.empty() {
        return vec![0f32; plan.n * image];
    }
    if let Some(alg) = plan.winograd() {
        return winograd::input_grad(alg, w, kept, dy, x_dims, cout);
    }
    let mut dx = vec![0f32; plan.n * image];
    dx.par_chunks_mut(plan.per_group * image)
        .enumerate()
        .for_each(|(gi, dx_group)| {
            let (b0, nb) = (gi * plan.per_group, dx_group.len() / image);
            let n = nb * p;
            let dyt = plan.gather(dy, cout, b0, nb);
            with_scratch(k * n, |dcols| {
                // dcols = W^T dY: W^T [k, cout] read from W [cout, k].
                let par = plan.parallelism(k, n, cout, true);
                let ld = plan.ld(nb);
                matmul(dcols, false, [k, n, cout], w, (k, 1), &dyt, (1, ld), par);
                if plan.flat() {
                    plan.clear_wraps(dcols, nb);
                }
                plan.col2im(dcols, dx_group, nb);
            });
        });
    dx
}

/// Partial sums of the weight gradient, added in a fixed order so that the
/// result does not depend on how many threads ran them.
const WEIGHT_GRAD_PARTS: usize = 4;

/// The gradient of a convolution's weights `[cout, cin, kh, kw]` from its
/// input `x` and the gradient of its output `dy`.
pub fn conv2d_weight_grad(
    x: &[f32],
    x_dims: [usize; 4],
    dy: &[f32],
    w_dims: [usize; 4],
    g: ConvGeometry,
) -> Vec<f32> {
    let plan = Plan::new(x_dims, w_dims, g);
    let (k, p, cout) = (plan.k(), plan.p(), plan.cout);
    if plan.empty() {
        return vec![0f32; cout * k];
    }
    // Winograd F(4x4) for the 3x3 stride-1 layers of 8 pixels and more: on
    // the face-crop network's (batch 16, 2 cores) 1.4-1.6x as fast as
    // im2col's GEMM. F(2x2) on the 4x4 ones was 0.9x, so they stay here.
    if let Some(alg @ winograd::Algorithm::F4) = plan.winograd() {
        return winograd::weight_grad(alg, x, x_dims, dy, cout);
    }
    let groups = plan.groups();
    // Parts that each get at least one group, so every part's first GEMM
    // overwrites its (reused) buffer.
    let per_part = groups.div_ceil(WEIGHT_GRAD_PARTS.min(groups));
    let parts = groups.div_ceil(per_part);
    // With few output channels the GEMM's rows are too few for its 64-row
    // kernel: the transposed product (k as rows) measured 1.6x faster in
    // the first stages (64 channels), slower from 256 channels on.
    let transposed = cout < 256;
    // Each part adds its groups one after another into its own sum.
    let partial = |part: usize| -> Vec<f32> {
        let mut dw = take_partial(cout * k);
        let first = part * per_part;
        for gi in first..(first + per_part).min(groups) {
            let b0 = gi * plan.per_group;
            let nb = plan.per_group.min(plan.n - b0);
            let (n, ld) = (nb * p, plan.ld(nb));
            let cols = plan.im2col(x, b0, nb);
            let dyt = plan.gather(dy, cout, b0, nb);
            let acc = gi > first;
            if transposed {
                // dW^T += cols dY^T, dY^T [n, cout] read from dY [cout, n].
                let par = plan.parallelism(k, cout, n, parts > 1);
                matmul(
                    &mut dw,
                    acc,
                    [k, cout, n],
                    &cols,
                    (1, ld),
                    &dyt,
                    (ld, 1),
                    par,
                );
            } else {
                // dW += dY cols^T, cols^T [n, k] read from cols [k, n].
                let par = plan.parallelism(cout, k, n, parts > 1);
                matmul(
                    &mut dw,
                    acc,
                    [cout, k, n],
                    &dyt,
                    (1, ld),
                    &cols,
                    (ld, 1),
                    par,
                );
            }
        }
        dw
    };
    let mut sums: Vec<Vec<f32>> = (0..parts).into_par_iter().map(partial).collect();
    let dwt = match sums.len() {
        1 => sums.pop().unwrap_or_default(),
        _ => add_parts(&sums),
    };
    if let Ok(mut pool) = PARTIALS.lock() {
        pool.extend(sums);
        pool.truncate(2 * WEIGHT_GRAD_PARTS);
    }
    if !transposed {
        return dwt;
    }
    // [k, cout] -> [cout, k]
    let mut dw = Vec::with_capacity(cout * k);
    for c in 0..cout {
        dw.extend(dwt[c..].iter().step_by(cout));
    }
    dw
}

/// The element-wise sum of equal-length `parts`, added in their order
/// (so the result does not depend on the threads), on all threads.
fn add_parts(parts: &[Vec<f32>]) -> Vec<f32> {
    const RUN: usize = 4096;
    let len = parts.first().map_or(0, Vec::len);
    filled(len, RUN, true, |i, out| {
        let at = i * RUN;
        let mut sum = [0f32; RUN];
        let sum = &mut sum[..RUN.min(len - at)];
        for part in parts {
            for (s, v) in sum.iter_mut().zip(&part[at..]) {
                *s += v;
            }
        }
        out.copy(sum);
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flex::largest_difference;
    use crate::matmul::matmul_rows;
    use burn::tensor::module::conv2d;
    use burn::tensor::{Device, Distribution};

    /// `matmul` (synthetic values) against a plain triple loop, on one
    /// thread and split over threads by rows, for plain and transposed
    /// reads of A, with and without adding into C, and with C's rows
    /// contiguous and further apart (`matmul_rows`).
    #[test]
    fn matmul_matches_a_plain_product_split_or_not() {
        let (m, n, k) = (201, 37, 29);
        let a: Vec<f32> = (0..m * k)
            .map(|i| ((i * 7) % 13) as f32 * 0.1 - 0.6)
            .collect();
        let b: Vec<f32> = (0..k * n)
            .map(|i| ((i * 5) % 11) as f32 * 0.1 - 0.5)
            .collect();
        let c0: Vec<f32> = (0..m * n).map(|i| (i % 3) as f32).collect();
        for (a_strides, accumulate) in [((1, k), false), ((m, 1), true)] {
            let (a_cs, a_rs) = a_strides;
            let mut want = vec![0f64; m * n];
            for i in 0..m {
                for j in 0..n {
                    let dot: f64 = (0..k)
                        .map(|l| a[i * a_rs + l * a_cs] as f64 * b[l * n + j] as f64)
                        .sum();
                    want[i * n + j] = dot
                        + if accumulate {
                            c0[i * n + j] as f64
                        } else {
                            0.0
                        };
                }
            }
            for par in [gemm::Parallelism::None, gemm::Parallelism::Rayon(0)] {
                let mut c = c0.clone();
                matmul(
                    &mut c,
                    accumulate,
                    [m, n, k],
                    &a,
                    a_strides,
                    &b,
                    (1, n),
                    par,
                );
                let worst = c
                    .iter()
                    .zip(&want)
                    .map(|(x, y)| (*x as f64 - y).abs())
                    .fold(0.0, f64::max);
                assert!(
                    worst < 1e-4,
                    "off by {worst} ({par:?}, A strides {a_strides:?})"
                );
                // C's rows `ld` apart: the gaps between them stay as they were.
                let ld = n + 5;
                let mut c: Vec<f32> = (0..m * ld)
                    .map(|i| {
                        if i % ld < n {
                            c0[i / ld * n + i % ld]
                        } else {
                            7.0
                        }
                    })
                    .collect();
                let shape = [m, n, k];
                matmul_rows(
                    (&mut c, ld),
                    accumulate,
                    shape,
                    &a,
                    a_strides,
                    &b,
                    (1, n),
                    par,
                );
                for (i, v) in c.iter().enumerate() {
                    let (r, j) = (i / ld, i % ld);
                    let want = if j < n { want[r * n + j] } else { 7.0 };
                    assert!(
                        (*v as f64 - want).abs() < 1e-4,
                        "rows {ld} apart: {v} at row {r}, column {j} ({par:?})"
                    );
                }
            }
        }
    }

    /// The strided copy and add (synthetic values) against plain indexing,
    /// for every stride the network uses and one it does not, and counts
    /// that end on the line's last element.
    #[test]
    fn strided_copy_and_add_match_indexing() {
        let line: Vec<f32> = (0..11).map(|i| i as f32 * 0.5 - 1.0).collect();
        for stride in 1..=3 {
            for count in 0..=(line.len() - 1) / stride + 1 {
                let want: Vec<f32> = (0..count).map(|i| line[i * stride]).collect();
                let got = filled(count + 1, count + 1, false, |_, fill| {
                    fill.zeros(1);
                    fill.strided(&line, stride, count);
                });
                assert_eq!(got[1..], want[..], "copy, stride {stride}, count {count}");
                let mut sum = line.clone();
                strided_add(&mut sum, stride, &want);
                for (i, v) in sum.iter().enumerate() {
                    let hit = i % stride == 0 && i / stride < count;
                    let expect = if hit { 2.0 * line[i] } else { line[i] };
                    assert_eq!(*v, expect, "add, stride {stride}, count {count}, at {i}");
                }
            }
        }
    }

    /// im2col's columns equal indexing into the images, exactly (synthetic
    /// values), over 300 random geometries: kernels of 1 to 7, strides 1
    /// to 3, padding up to the kernel less one, images of 1 to 20 pixels a
    /// side, so that each path runs (whole rows, phases, row by row), on
    /// images smaller than a kernel too. The cases run in sequence on the
    /// same threads, so the reused phase buffers hold stale values.
    #[test]
    fn im2col_matches_indexing() {
        let mut state = 0x2545_f491_u32;
        let mut next = move |m: usize| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state as usize % m
        };
        for case in 0..300 {
            let k = 1 + next(7);
            let g = ConvGeometry {
                stride: 1 + next(3),
                padding: next(k),
            };
            let (n, cin, h, w) = (1 + next(3), 1 + next(3), 1 + next(20), 1 + next(20));
            let x: Vec<f32> = (0..n * cin * h * w).map(|i| i as f32 + 1.0).collect();
            let plan = Plan::new([n, cin, h, w], [2, cin, k, k], g);
            if plan.empty() {
                continue;
            }
            let (oh, ow, p) = (plan.oh, plan.ow, plan.p());
            let b0 = next(n);
            let nb = 1 + next(n - b0);
            let (cols, ld) = (plan.im2col(&x, b0, nb), plan.ld(nb));
            assert_eq!(cols.len(), cin * k * k * ld, "case {case}");
            for (row, line) in cols.chunks_exact(ld).enumerate() {
                let (ci, ky, kx) = (row / (k * k), row / k % k, row % k);
                for (j, &v) in line.iter().enumerate() {
                    let want = if j >= nb * p {
                        0.0
                    } else {
                        let (bl, oy, ox) = (j / p, j % p / ow, j % ow);
                        let iy = (oy * g.stride + ky) as isize - g.padding as isize;
                        let ix = (ox * g.stride + kx) as isize - g.padding as isize;
                        let inside = (0..h as isize).contains(&iy) && (0..w as isize).contains(&ix);
                        let at = ((b0 + bl) * cin + ci) * h * w;
                        if inside {
                            x[at + iy as usize * w + ix as usize]
                        } else {
                            0.0
                        }
                    };
                    assert_eq!(
                        v, want,
                        "case {case}: {n}x{cin}x{h}x{w} k{k} {g:?}, images {b0}+{nb}, row {row}, column {j} ({oh}x{ow})"
                    );
                }
            }
        }
    }

    /// The training convolution gives burn's own output and gradients
    /// (synthetic tensors): output, input and weight gradients, for the ResNet's kernel shapes and
    /// strides, batches that make one and several image groups, and both
    /// weight-gradient products (fewer and more than 256 output channels).
    /// The shapes run one after another on the same threads, so the reused
    /// GEMM buffers (`with_scratch`) hold the previous shape's values.
    #[test]
    fn gradients_match_burns_convolution() {
        let device = Device::flex().autodiff();
        device.seed(3);
        for (n, cin, cout, hw, k, stride) in [
            (3, 4, 5, [9, 7], 3, 1),
            (16, 8, 6, [2, 5], 3, 1),
            // A 4x4 stage (Winograd F(2x2)): the input gradient reads the
            // forward's transformed kernels.
            (16, 24, 40, [4, 4], 3, 1),
            (4, 6, 8, [9, 12], 3, 2),
            (5, 3, 4, [8, 8], 1, 2),
            (2, 2, 3, [16, 40], 7, 2),
            (40, 3, 2, [1, 2], 3, 1),
            // 256 output channels and more: the weight gradient's other GEMM.
            (3, 2, 256, [16, 16], 3, 1),
            (20, 4, 260, [2, 3], 3, 2),
            // Larger images: column matrices of a megabyte and more, and
            // images of 32 pixels and more (Winograd F(4x4) for the 3x3 ones).
            (8, 64, 4, [32, 32], 3, 1),
            (3, 5, 6, [9, 33], 3, 1),
            (8, 3, 4, [64, 64], 7, 2),
            // Inputs smaller than the padding: kernel positions with no output.
            (2, 2, 3, [1, 1], 7, 2),
            (3, 2, 2, [2, 1], 7, 1),
        ] {
            let geometry = ConvGeometry {
                stride,
                padding: k / 2,
            };
            let x0 = Tensor::<4>::random(
                [n, cin, hw[0], hw[1]],
                Distribution::Uniform(-1.0, 1.0),
                &device,
            );
            let w0 =
                Tensor::<4>::random([cout, cin, k, k], Distribution::Uniform(-1.0, 1.0), &device);
            let run = |ours: bool| {
                let x = x0.clone().detach().require_grad();
                let w = w0.clone().detach().require_grad();
                let y = if ours {
                    conv2d_train(x.clone(), w.clone(), geometry)
                } else {
                    conv2d(x.clone(), w.clone(), None, geometry.options())
                };
                // A non-uniform output gradient: weight each output differently.
                let r = y.clone().detach().sin();
                let out: Vec<f32> = y.clone().into_data().try_into_vec::<f32>().unwrap();
                let grads = (y * r).sum().backward();
                let flat = |t: Tensor<4>| -> Vec<f32> {
                    t.grad(&grads)
                        .unwrap()
                        .into_data()
                        .try_into_vec::<f32>()
                        .unwrap()
                };
                (out, flat(x), flat(w))
            };
            let (y_ref, dx_ref, dw_ref) = run(false);
            let (y, dx, dw) = run(true);
            // Relative to the largest value (at least 1): a weight
            // gradient sums n * oh * ow products (8,192 in the largest
            // case), and another summation order alone moves it by 1e-4.
            let worst = |a: &[f32], b: &[f32]| {
                largest_difference(a, b) / b.iter().fold(1.0f32, |m, v| m.max(v.abs()))
            };
            assert!(
                dx_ref.iter().any(|v| v.abs() > 1e-3),
                "vacuous input gradient"
            );
            let case = format!("{n}x{cin}x{hw:?} -> {cout} k{k} s{stride}");
            // Winograd F(4x4) (3x3 stride-1 layers of 8 pixels and more)
            // loses a few more bits to its transform coefficients (up to 8
            // and 1/24), and so does the weight gradient, as the output
            // gradient is `sin(y)`; a wrong index or coefficient is off by
            // far more.
            let f4 = k == 3 && stride == 1 && hw[0].min(hw[1]) >= 8;
            let tolerance = if f4 { 5e-5 } else { 1e-5 };
            let e = worst(&y, &y_ref);
            assert!(
                e < tolerance,
                "output off by {e} of its largest value, {case}"
            );
            let e = worst(&dx, &dx_ref);
            assert!(
                e < tolerance,
                "input gradient off by {e} of its largest value, {case}"
            );
            let e = worst(&dw, &dw_ref);
            assert!(
                e < tolerance,
                "weight gradient off by {e} of its largest value, {case}"
            );
        }
    }
}
