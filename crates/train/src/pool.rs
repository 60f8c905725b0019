//! The training max-pool (the ResNet stem's 3x3, stride 2, padding 1).
//!
//! burn-flex 0.22 runs a 2D max-pool as a 3D one with a generic window
//! walk; measured, its forward and backward took 5% of a face-crop training
//! step. Here each output keeps the position of its maximum, and the
//! backward step adds each output's gradient at that position, plane by
//! plane in parallel.
//!
//! Like [`super::conv`], it is a burn backend extension with its own
//! backward step and runs only while training; evaluation and ONNX export
//! use the `MaxPool2d` module.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::Tensor;
use rayon::prelude::*;

use super::flex::{dims4, tensor, with_f32};

/// A square max-pool window: `kernel` x `kernel`, moved by `stride`, over
/// an input padded by `padding` on every side (padding never wins).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PoolGeometry {
    /// Window side.
    pub kernel: usize,
    /// Window step.
    pub stride: usize,
    /// Padding, every side.
    pub padding: usize,
}

impl PoolGeometry {
    /// Output positions along an input side of `len`.
    pub(crate) fn out(&self, len: usize) -> usize {
        (len + 2 * self.padding).saturating_sub(self.kernel) / self.stride + 1
    }
    /// The input positions `lo..hi` of the window at output position `o`.
    fn window(&self, o: usize, len: usize) -> (usize, usize) {
        let start = o * self.stride;
        let lo = start.saturating_sub(self.padding);
        let hi = (start + self.kernel).saturating_sub(self.padding).min(len);
        (lo, hi.max(lo))
    }
}

/// The training max-pool, as a backend operation with its own backward pass.
#[backend_extension(Flex, Autodiff)]
pub(crate) trait TrainPool: Backend {
    /// The max-pool of `x` `[n, c, h, w]`.
    fn max_pool_train(
        x: FloatTensor<Self>,
        kernel: usize,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self>;
}

impl TrainPool for Flex {
    fn max_pool_train(
        x: FloatTensor<Self>,
        kernel: usize,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        let g = PoolGeometry {
            kernel,
            stride,
            padding,
        };
        forward(&x, g).0
    }
}

/// What the backward step keeps: the input's shape and, for each output,
/// the position of its maximum in its plane.
#[derive(Debug, Clone)]
struct PoolState {
    x_dims: [usize; 4],
    argmax: Arc<Vec<u32>>,
}

#[derive(Debug)]
struct PoolBackward;

impl Backward<Flex, 1> for PoolBackward {
    type State = PoolState;

    fn backward(self, ops: Ops<PoolState, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        if let Some(node) = node {
            let s = ops.state;
            let dx = with_f32(&dy, |dy| max_pool_backward(dy, &s.argmax, s.x_dims));
            grads.register::<Flex>(node.id, tensor(dx, s.x_dims));
        }
    }
}

impl<C: CheckpointStrategy> TrainPool for Autodiff<Flex, C> {
    fn max_pool_train(
        x: FloatTensor<Self>,
        kernel: usize,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        let g = PoolGeometry {
            kernel,
            stride,
            padding,
        };
        match PoolBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let x_dims = dims4(x.primitive());
                let (y, argmax) = forward(x.primitive(), g);
                let state = PoolState {
                    x_dims,
                    argmax: Arc::new(argmax),
                };
                prep.finish(state, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(x.primitive(), g).0),
        }
    }
}

/// The training max-pool on burn tensors (flex or flex autodiff device).
pub(crate) fn max_pool_train(x: Tensor<4>, g: PoolGeometry) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as TrainPool>::max_pool_train(
        x.into_dispatch(),
        g.kernel,
        g.stride,
        g.padding,
    ))
}

fn forward(x: &FlexTensor, g: PoolGeometry) -> (FlexTensor, Vec<u32>) {
    let dims = dims4(x);
    let (y, argmax) = with_f32(x, |xs| max_pool_forward(xs, dims, g));
    let [n, c, h, w] = dims;
    (tensor(y, [n, c, g.out(h), g.out(w)]), argmax)
}

/// Planes (images x channels) one task takes at least.
pub(crate) fn per_task(plane: usize) -> usize {
    (16 * 1024 / plane.max(1)).max(1)
}

/// The max-pool of `x` `[n, c, h, w]` on slices: the outputs and, for each,
/// the position of its maximum in its plane (the first one on ties).
///
/// A window's candidates lie `stride` apart in the input row, so each
/// input row is first split into its `stride` phases ([`Phases`]): then
/// the `k`-th candidate of every window in an output row is one contiguous
/// run of a phase, and an output row's comparisons and selects go four at
/// a time ([`lanes`]). Walked window by window, they went one value at a
/// time (3% of a face-crop step).
pub(crate) fn max_pool_forward(
    x: &[f32],
    [n, c, h, w]: [usize; 4],
    g: PoolGeometry,
) -> (Vec<f32>, Vec<u32>) {
    assert!(x.len() == n * c * h * w && g.kernel > 0 && g.stride > 0 && g.padding < g.kernel);
    assert!(
        h * w <= u32::MAX as usize,
        "a plane too large for u32 positions"
    );
    let (oh, ow) = (g.out(h), g.out(w));
    let mut y = vec![0f32; n * c * oh * ow];
    let mut argmax = vec![0u32; y.len()];
    if oh * ow == 0 {
        return (y, argmax);
    }
    y.par_chunks_mut(oh * ow)
        .zip(argmax.par_chunks_mut(oh * ow))
        .with_min_len(per_task(h * w))
        .enumerate()
        .for_each_init(
            || Phases::new(g, [h, w], ow),
            |phases, (plane, (yp, ap))| {
                phases.pool_plane(&x[plane * h * w..][..h * w], [h, w], yp, ap);
            },
        );
    (y, argmax)
}

/// Where `run[i]` beats `best[i]`, it and its position `first + i step`
/// replace them.
fn select_larger(best: &mut [f32], at: &mut [u32], run: &[f32], first: u32, step: u32) {
    let n = best.len();
    let (at, run) = (&mut at[..n], &run[..n]);
    let done = lanes::select_larger(best, at, run, first, step);
    for i in done..n {
        if run[i] > best[i] {
            best[i] = run[i];
            at[i] = first.wrapping_add(i as u32 * step);
        }
    }
}

/// The max-pool's loops four values at a time in SSE registers (part of
/// every x86_64 CPU). The compiler kept them scalar: a comparison and a
/// conditional move per value, and one store per value for the split.
/// Each function returns how many leading values it did (none on other
/// CPUs); the callers do the rest one by one.
mod lanes {
    #[cfg(target_arch = "x86_64")]
    use std::arch::x86_64::*;

    /// [`super::select_larger`] on the leading whole fours.
    #[cfg(target_arch = "x86_64")]
    pub(super) fn select_larger(
        best: &mut [f32],
        at: &mut [u32],
        run: &[f32],
        first: u32,
        step: u32,
    ) -> usize {
        let (bc, _) = best.as_chunks_mut::<4>();
        let (ac, _) = at.as_chunks_mut::<4>();
        let (rc, _) = run.as_chunks::<4>();
        let steps = [0, step, 2 * step, 3 * step].map(|v| v as i32);
        // SAFETY: SSE2 is part of every x86_64 CPU; each load and store
        // moves one chunk of 4 of a slice.
        unsafe {
            let mut here = _mm_add_epi32(
                _mm_set1_epi32(first as i32),
                _mm_loadu_si128(steps.as_ptr().cast()),
            );
            let four = _mm_set1_epi32((4 * step) as i32);
            for ((b, a), r) in bc.iter_mut().zip(ac.iter_mut()).zip(rc) {
                let (v, old) = (_mm_loadu_ps(r.as_ptr()), _mm_loadu_ps(b.as_ptr()));
                let wins = _mm_castps_si128(_mm_cmpgt_ps(v, old));
                // `maxps` gives its second operand on ties and NaNs: `v`
                // only where `v > old`.
                _mm_storeu_ps(b.as_mut_ptr(), _mm_max_ps(v, old));
                let kept = _mm_loadu_si128(a.as_ptr().cast());
                let pos = _mm_or_si128(_mm_and_si128(wins, here), _mm_andnot_si128(wins, kept));
                _mm_storeu_si128(a.as_mut_ptr().cast(), pos);
                here = _mm_add_epi32(here, four);
            }
        }
        4 * bc.len().min(ac.len()).min(rc.len())
    }

    /// Row values `2 j` to `even[j]` and `2 j + 1` to `odd[j]`, for the
    /// leading whole eights of `row`; returns how many values it moved.
    #[cfg(target_arch = "x86_64")]
    pub(super) fn split_pairs(row: &[f32], even: &mut [f32], odd: &mut [f32]) -> usize {
        let (eights, _) = row.as_chunks::<8>();
        for (q, eight) in eights.iter().enumerate() {
            let (e, o) = (&mut even[4 * q..][..4], &mut odd[4 * q..][..4]);
            // SAFETY: SSE is part of every x86_64 CPU; the loads read one
            // chunk of 8, the stores write 4 each.
            unsafe {
                let (a, b) = (
                    _mm_loadu_ps(eight.as_ptr()),
                    _mm_loadu_ps(eight[4..].as_ptr()),
                );
                _mm_storeu_ps(e.as_mut_ptr(), _mm_shuffle_ps::<0b10_00_10_00>(a, b));
                _mm_storeu_ps(o.as_mut_ptr(), _mm_shuffle_ps::<0b11_01_11_01>(a, b));
            }
        }
        8 * eights.len()
    }

    #[cfg(not(target_arch = "x86_64"))]
    pub(super) fn select_larger(_: &mut [f32], _: &mut [u32], _: &[f32], _: u32, _: u32) -> usize {
        0
    }

    #[cfg(not(target_arch = "x86_64"))]
    pub(super) fn split_pairs(_: &[f32], _: &mut [f32], _: &mut [f32]) -> usize {
        0
    }
}

/// A plane's rows, each split into its `stride` phases (phase `p` holds
/// columns `p, p + stride, ...`) with -inf on both sides, so that every
/// window's candidate, padding included, is one entry of a phase.
pub(crate) struct Phases {
    g: PoolGeometry,
    /// Entries of -inf before a phase's first column.
    margin: usize,
    /// One phase's entries, margins included.
    len: usize,
    /// The output row's width.
    ow: usize,
    /// `[row][phase][len]`.
    values: Vec<f32>,
}

impl Phases {
    pub(crate) fn new(g: PoolGeometry, [h, w]: [usize; 2], ow: usize) -> Phases {
        let margin = g.padding.div_ceil(g.stride);
        let len = margin + ow + g.kernel.div_ceil(g.stride) + w.div_ceil(g.stride);
        Phases {
            g,
            margin,
            len,
            ow,
            values: vec![f32::NEG_INFINITY; h * g.stride * len],
        }
    }
    /// The max-pool of plane `x` (`[h, w]`): its outputs into `yp` and
    /// the positions of their maxima into `ap` (`[oh, ow]` each).
    pub(crate) fn pool_plane(
        &mut self,
        x: &[f32],
        [h, w]: [usize; 2],
        yp: &mut [f32],
        ap: &mut [u32],
    ) {
        let (g, ow) = (self.g, self.ow);
        self.split(x, w);
        for (oy, (best, at)) in yp
            .chunks_exact_mut(ow)
            .zip(ap.chunks_exact_mut(ow))
            .enumerate()
        {
            let (y0, y1) = g.window(oy, h);
            // Where no candidate beats -inf (all -inf or NaN), the
            // window's first pixel, as the window walk kept.
            best.fill(f32::NEG_INFINITY);
            for (ox, a) in at.iter_mut().enumerate() {
                *a = (y0 * w + g.window(ox, w).0) as u32;
            }
            for iy in y0..y1 {
                for kx in 0..g.kernel {
                    let (run, first) = self.candidates(iy, kx, iy * w);
                    select_larger(best, at, run, first, g.stride as u32);
                }
            }
        }
    }
    /// Splits plane `x` (`[h, w]`); the entries outside its columns keep
    /// their -inf.
    fn split(&mut self, x: &[f32], w: usize) {
        let (s, m, len) = (self.g.stride, self.margin, self.len);
        for (row, phases) in x.chunks_exact(w).zip(self.values.chunks_exact_mut(s * len)) {
            let done = if s == 2 {
                let (even, odd) = phases.split_at_mut(len);
                lanes::split_pairs(row, &mut even[m..], &mut odd[m..])
            } else {
                0
            };
            for (j, chunk) in row.chunks(s).enumerate().skip(done / s) {
                for (p, &v) in chunk.iter().enumerate() {
                    phases[p * len + m + j] = v;
                }
            }
        }
    }
    /// The `kx`-th candidate of each window over input row `iy`, and the
    /// plane position of window 0's (windows `ox` lie `ox * stride`
    /// further), where the row starts at `row_start`.
    fn candidates(&self, iy: usize, kx: usize, row_start: usize) -> (&[f32], u32) {
        let s = self.g.stride;
        // Column `ox s + kx - padding`, as phase and index in it.
        let shifted = self.margin * s + kx - self.g.padding;
        let (p, at) = (shifted % s, shifted / s);
        let run = &self.values[(iy * s + p) * self.len + at..][..self.ow];
        let first = (row_start + kx) as u32;
        (run, first.wrapping_sub(self.g.padding as u32))
    }
}

/// The input gradient `[n, c, h, w]` of the max-pool from its output
/// gradient and the positions [`max_pool_forward`] kept.
pub(crate) fn max_pool_backward(dy: &[f32], argmax: &[u32], [n, c, h, w]: [usize; 4]) -> Vec<f32> {
    assert_eq!(dy.len(), argmax.len());
    let mut dx = vec![0f32; n * c * h * w];
    let planes = n * c;
    if planes == 0 || h * w == 0 {
        return dx;
    }
    let out = dy.len() / planes;
    dx.par_chunks_mut(h * w)
        .with_min_len(per_task(h * w))
        .enumerate()
        .for_each(|(plane, dxp)| {
            let (dyp, ap) = (&dy[plane * out..][..out], &argmax[plane * out..][..out]);
            unpool_plane(dyp, ap, dxp);
        });
    dx
}

/// Adds each output gradient of a plane `dyp` at the position of its
/// maximum `ap` in the input gradient's plane `dxp`, in output order.
pub(crate) fn unpool_plane(dyp: &[f32], ap: &[u32], dxp: &mut [f32]) {
    for (&d, &at) in dyp.iter().zip(ap) {
        dxp[at as usize] += d;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flex::largest_difference;
    use burn::tensor::module::max_pool2d;
    use burn::tensor::ops::MaxPoolOptions;
    use burn::tensor::{Device, Distribution};

    /// The max-pool walked window by window, each window's pixels in
    /// order, the first of equal maxima kept.
    fn by_windows(x: &[f32], [n, c, h, w]: [usize; 4], g: PoolGeometry) -> (Vec<f32>, Vec<u32>) {
        let (oh, ow) = (g.out(h), g.out(w));
        let (mut y, mut at) = (Vec::new(), Vec::new());
        for plane in 0..n * c {
            let xp = &x[plane * h * w..][..h * w];
            for oy in 0..oh {
                let (y0, y1) = g.window(oy, h);
                for ox in 0..ow {
                    let (x0, x1) = g.window(ox, w);
                    let (mut best, mut pos) = (f32::NEG_INFINITY, y0 * w + x0);
                    for iy in y0..y1 {
                        for ix in x0..x1 {
                            if xp[iy * w + ix] > best {
                                (best, pos) = (xp[iy * w + ix], iy * w + ix);
                            }
                        }
                    }
                    y.push(best);
                    at.push(pos as u32);
                }
            }
        }
        (y, at)
    }

    /// The phase-split max-pool keeps the window walk's outputs and
    /// positions exactly (synthetic planes): values drawn from a few levels
    /// so that windows tie, with -inf and NaN among them, for windows of 1
    /// to 5 pixels, strides 1 to 3, padding up to the window less one, and
    /// planes narrower than a window.
    #[test]
    fn keeps_the_window_walks_positions() {
        let mut state = 0x9e37_79b9_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        for case in 0..400 {
            let kernel = 1 + (next() % 5) as usize;
            let stride = 1 + (next() % 3) as usize;
            let padding = (next() as usize) % kernel;
            let g = PoolGeometry {
                kernel,
                stride,
                padding,
            };
            let (h, w) = (1 + (next() % 13) as usize, 1 + (next() % 40) as usize);
            let dims = [1 + (next() % 2) as usize, 1 + (next() % 3) as usize, h, w];
            let x: Vec<f32> = (0..dims.iter().product())
                .map(|_| match next() % 16 {
                    0 => f32::NEG_INFINITY,
                    1 => f32::NAN,
                    v => (v % 4) as f32 - 1.5,
                })
                .collect();
            let (y, at) = max_pool_forward(&x, dims, g);
            let (want_y, want_at) = by_windows(&x, dims, g);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&y), bits(&want_y), "case {case}: {dims:?} {g:?}");
            assert_eq!(at, want_at, "case {case}: {dims:?} {g:?}");
        }
    }

    /// The training max-pool gives burn's output and input gradient
    /// (synthetic tensors), for the stem's window and others, planes that
    /// divide and do not divide by the stride.
    #[test]
    fn matches_burns_max_pool() {
        let device = Device::flex().autodiff();
        device.seed(11);
        for (n, c, h, w, g) in [
            (2, 3, 8, 8, (3, 2, 1)),
            (3, 2, 7, 9, (3, 2, 1)),
            (1, 4, 5, 6, (2, 2, 0)),
            (2, 2, 4, 4, (3, 1, 1)),
        ] {
            let g = PoolGeometry {
                kernel: g.0,
                stride: g.1,
                padding: g.2,
            };
            let x0 = Tensor::<4>::random([n, c, h, w], Distribution::Normal(0.0, 1.0), &device);
            let run = |ours: bool| {
                let x = x0.clone().detach().require_grad();
                let y = if ours {
                    max_pool_train(x.clone(), g)
                } else {
                    let options = MaxPoolOptions::new([g.kernel, g.kernel])
                        .with_stride([g.stride, g.stride])
                        .with_padding([g.padding, g.padding]);
                    max_pool2d(x.clone(), options)
                };
                let weights = y.clone().detach().sin() + 1.5;
                let out: Vec<f32> = y.clone().into_data().try_into_vec().unwrap();
                let grads = (y * weights).sum().backward();
                let dx: Vec<f32> = x.grad(&grads).unwrap().into_data().try_into_vec().unwrap();
                (out, dx)
            };
            let (y_ref, dx_ref) = run(false);
            let (y, dx) = run(true);
            assert_eq!(y, y_ref, "output {n}x{c}x{h}x{w} {g:?}");
            assert!(dx_ref.iter().any(|v| *v != 0.0));
            let worst = largest_difference(&dx, &dx_ref);
            assert!(
                worst < 1e-6,
                "input gradient off by {worst}: {n}x{c}x{h}x{w} {g:?}"
            );
        }
    }
}
