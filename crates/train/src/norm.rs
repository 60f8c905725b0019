//! The training batch norm, fused with what follows it in the ResNet: the
//! residual add and the Leaky ReLU.
//!
//! burn 0.22 builds a training batch norm from whole-tensor passes (a swap
//! of dimensions and a copy for each mean, a broadcast for each of the
//! subtraction, scale and shift, as many again backward), and Leaky ReLU
//! from a comparison and a `mask_where`, forward and backward. Measured on a
//! face-crop training step, `mask_where` alone took 12% and the batch norm
//! 8%. Here a batch norm is two passes forward (the statistics; normalise,
//! add and activate in one) and two backward (the per-channel sums; the
//! gradients), each over channels or blocks of a channel in parallel.
//!
//! Like [`super::conv`], it is a burn backend extension with its own
//! backward step, and it runs only while training; evaluation and ONNX
//! export use the `BatchNorm` module and the activation as they are.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, NodeGuard, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, AutodiffBackend, Backend, Dispatch, Flex};
use burn::tensor::Tensor;
use rayon::prelude::*;

use super::flex::{dims4, filled, filled_pair, tensor, with_f32, Fill};

// burn's extension macro takes no optional tensors, so the residual add is
// a second operation.
/// The training batch norm (fused with the residual add and the Leaky
/// ReLU), as a backend operation with its own backward pass.
#[backend_extension(Flex, Autodiff)]
pub(crate) trait TrainNorm: Backend {
    /// `act(gamma (x - mean) / sqrt(var + epsilon) + beta)` for `x`
    /// `[n, c, h, w]`, with the batch's per-channel mean and (biased)
    /// variance, `act` a Leaky ReLU of slope `slope` (1 leaves it linear).
    /// Returns the output, the mean and the variance.
    fn norm_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        slope: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// The same with `residual` added before the activation.
    fn norm_add_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        epsilon: f64,
        slope: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

impl TrainNorm for Flex {
    fn norm_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        slope: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        forward(&x, &gamma, &beta, None, epsilon, slope)
    }

    fn norm_add_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        epsilon: f64,
        slope: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        forward(&x, &gamma, &beta, Some(&residual), epsilon, slope)
    }
}

/// What the backward step keeps from the forward pass.
#[derive(Debug, Clone)]
struct NormState {
    x: NodeId,
    gamma: NodeId,
    /// The output: its sign is the activation's (`slope` > 0).
    y: FlexTensor,
    mean: FlexTensor,
    var: FlexTensor,
    epsilon: f64,
    slope: f64,
}

/// The backward step, with `N` parents: x, gamma, beta (and the residual).
#[derive(Debug)]
struct NormBackward<const N: usize>;

fn backward_step<const N: usize>(
    ops: Ops<NormState, N>,
    grads: &mut Gradients,
    checkpointer: &mut Checkpointer,
) {
    let dy = grads.consume::<Flex>(&ops.node);
    let s = ops.state;
    let x = checkpointer.retrieve_node_output::<FlexTensor>(s.x);
    let gamma = checkpointer.retrieve_node_output::<FlexTensor>(s.gamma);
    let parents = ops.parents;
    let want_residual = N == 4 && parents[N - 1].is_some();
    let g = gradients(&x, &gamma, &s, &dy, [parents[0].is_some(), want_residual]);
    let dims = dims4(&x);
    if let (Some(node), Some(dx)) = (&parents[0], g.dx) {
        grads.register::<Flex>(node.id, tensor(dx, dims));
    }
    let c = [dims[1]];
    if let Some(node) = &parents[1] {
        grads.register::<Flex>(node.id, tensor(g.dgamma, c));
    }
    if let Some(node) = &parents[2] {
        grads.register::<Flex>(node.id, tensor(g.dbeta, c));
    }
    if let (true, Some(node), Some(dr)) = (want_residual, &parents[N - 1], g.dresidual) {
        grads.register::<Flex>(node.id, tensor(dr, dims));
    }
}

impl Backward<Flex, 3> for NormBackward<3> {
    type State = NormState;
    fn backward(self, ops: Ops<NormState, 3>, grads: &mut Gradients, c: &mut Checkpointer) {
        backward_step(ops, grads, c);
    }
}

impl Backward<Flex, 4> for NormBackward<4> {
    type State = NormState;
    fn backward(self, ops: Ops<NormState, 4>, grads: &mut Gradients, c: &mut Checkpointer) {
        backward_step(ops, grads, c);
    }
}

impl<C: CheckpointStrategy> TrainNorm for Autodiff<Flex, C> {
    fn norm_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        slope: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        autodiff_norm::<C>(x, gamma, beta, None, epsilon, slope)
    }

    fn norm_add_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        epsilon: f64,
        slope: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        autodiff_norm::<C>(x, gamma, beta, Some(residual), epsilon, slope)
    }
}

type AdTensor<C> = FloatTensor<Autodiff<Flex, C>>;

fn autodiff_norm<C: CheckpointStrategy>(
    x: AdTensor<C>,
    gamma: AdTensor<C>,
    beta: AdTensor<C>,
    residual: Option<AdTensor<C>>,
    epsilon: f64,
    slope: f64,
) -> (AdTensor<C>, AdTensor<C>, AdTensor<C>) {
    let run = || {
        forward(
            x.primitive(),
            gamma.primitive(),
            beta.primitive(),
            residual.as_ref().map(|r| r.primitive()),
            epsilon,
            slope,
        )
    };
    // Two backward shapes: with and without the residual as a parent.
    let (y, mean, var) = match &residual {
        None => record::<C, 3>(
            NormBackward::<3>,
            [x.node(), gamma.node(), beta.node()],
            (&x, &gamma),
            (epsilon, slope),
            run,
        ),
        Some(r) => record::<C, 4>(
            NormBackward::<4>,
            [x.node(), gamma.node(), beta.node(), r.node()],
            (&x, &gamma),
            (epsilon, slope),
            run,
        ),
    };
    // The statistics are not differentiated through (as in burn's own
    // batch norm): they only update the running estimates.
    (
        y,
        Autodiff::<Flex, C>::from_inner(mean),
        Autodiff::<Flex, C>::from_inner(var),
    )
}

/// Run the forward pass `run` and record it on the autodiff graph with the
/// `N` parents `nodes`, keeping what [`NormBackward`] needs.
fn record<C: CheckpointStrategy, const N: usize>(
    step: NormBackward<N>,
    nodes: [NodeGuard; N],
    (x, gamma): (&AdTensor<C>, &AdTensor<C>),
    (epsilon, slope): (f64, f64),
    run: impl FnOnce() -> (FlexTensor, FlexTensor, FlexTensor),
) -> (AdTensor<C>, FlexTensor, FlexTensor)
where
    NormBackward<N>: Backward<Flex, N, State = NormState>,
{
    match step.prepare::<C>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(mut prep) => {
            let (xs, gs) = (prep.checkpoint(x), prep.checkpoint(gamma));
            let (y, mean, var) = run();
            let state = NormState {
                x: xs,
                gamma: gs,
                y: y.clone(),
                mean: mean.clone(),
                var: var.clone(),
                epsilon,
                slope,
            };
            (prep.finish(state, y), mean, var)
        }
        OpsKind::UnTracked(prep) => {
            let (y, mean, var) = run();
            (prep.finish(y), mean, var)
        }
    }
}

/// The output and batch statistics of the training batch norm, on burn
/// tensors (flex or flex autodiff device).
pub(crate) struct NormOutput {
    /// The normalised (and activated) batch.
    pub output: Tensor<4>,
    /// Per-channel batch mean.
    pub mean: Tensor<1>,
    /// Per-channel biased batch variance.
    pub variance: Tensor<1>,
}

impl NormOutput {
    /// The output and statistics a backend operation returned.
    pub(crate) fn of(
        y: FloatTensor<Dispatch>,
        mean: FloatTensor<Dispatch>,
        var: FloatTensor<Dispatch>,
    ) -> NormOutput {
        NormOutput {
            output: Tensor::from_dispatch(y),
            mean: Tensor::from_dispatch(mean),
            variance: Tensor::from_dispatch(var),
        }
    }
}

/// [`TrainNorm::norm_train`] (or, with a residual,
/// [`TrainNorm::norm_add_train`]) on burn tensors.
pub(crate) fn norm_train(
    x: Tensor<4>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    residual: Option<Tensor<4>>,
    epsilon: f64,
    slope: f64,
) -> NormOutput {
    let (x, gamma, beta) = (
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
    );
    let (y, mean, var) = match residual {
        None => <Dispatch as TrainNorm>::norm_train(x, gamma, beta, epsilon, slope),
        Some(r) => <Dispatch as TrainNorm>::norm_add_train(
            x,
            gamma,
            beta,
            r.into_dispatch(),
            epsilon,
            slope,
        ),
    };
    NormOutput::of(y, mean, var)
}

fn forward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    residual: Option<&FlexTensor>,
    epsilon: f64,
    slope: f64,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let dims = dims4(x);
    let l = Planes::of(dims);
    let out = with_f32(x, |xs| {
        with_f32(gamma, |gs| {
            with_f32(beta, |bs| match residual {
                Some(r) => with_f32(r, |rs| {
                    norm_forward(xs, l, gs, bs, Some(rs), epsilon as f32, slope as f32)
                }),
                None => norm_forward(xs, l, gs, bs, None, epsilon as f32, slope as f32),
            })
        })
    });
    (
        tensor(out.y, dims),
        tensor(out.mean, [l.c]),
        tensor(out.var, [l.c]),
    )
}

fn gradients(
    x: &FlexTensor,
    gamma: &FlexTensor,
    s: &NormState,
    dy: &FlexTensor,
    want: [bool; 2],
) -> Gradient {
    let l = Planes::of(dims4(x));
    with_f32(x, |xs| {
        with_f32(&s.y, |ys| {
            with_f32(dy, |dys| {
                with_f32(gamma, |gs| {
                    with_f32(&s.mean, |ms| {
                        with_f32(&s.var, |vs| {
                            norm_backward(
                                Saved {
                                    x: xs,
                                    y: ys,
                                    gamma: gs,
                                    mean: ms,
                                    var: vs,
                                    epsilon: s.epsilon as f32,
                                    slope: s.slope as f32,
                                },
                                l,
                                dys,
                                want,
                            )
                        })
                    })
                })
            })
        })
    })
}

/// A tensor `[n, c, h, w]` seen as `n * c` planes of `h * w` elements.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Planes {
    /// Images.
    pub n: usize,
    /// Channels.
    pub c: usize,
    /// Elements per plane.
    pub hw: usize,
}

impl Planes {
    /// The planes of a `[n, c, h, w]` shape.
    pub fn of([n, c, h, w]: [usize; 4]) -> Planes {
        Planes { n, c, hw: h * w }
    }
    /// The planes of channel `ch`, one per image.
    fn channel<'a>(&self, t: &'a [f32], ch: usize) -> impl Iterator<Item = &'a [f32]> + 'a {
        let Planes { c, hw, n } = *self;
        (0..n).map(move |b| &t[(b * c + ch) * hw..][..hw])
    }
    /// Planes handed to one task of an elementwise pass at least: small
    /// planes (1x2 pixels deep in the eye network) would make tasks too
    /// small to be worth scheduling.
    fn per_task(&self) -> usize {
        (16 * 1024 / self.hw.max(1)).max(1)
    }
    fn count(&self) -> f64 {
        (self.n * self.hw) as f64
    }
    /// Plane `i` (image `i / c`, channel `i % c`) of `t`.
    pub(crate) fn plane<'a>(&self, t: &'a [f32], i: usize) -> &'a [f32] {
        &t[i * self.hw..][..self.hw]
    }
    /// A new `[n, c, hw]` buffer, each plane written by `write(plane index,
    /// fill)` (`hw` elements), [`Planes::per_task`] planes to a task.
    pub(crate) fn each_plane(&self, write: impl Fn(usize, &mut Fill) + Sync) -> Vec<f32> {
        let (per_task, planes) = (self.per_task(), self.n * self.c);
        filled(planes * self.hw, per_task * self.hw, true, |t, out| {
            for plane in t * per_task..((t + 1) * per_task).min(planes) {
                write(plane, out);
            }
        })
    }
    /// Two new `[n, c, hw]` buffers, written plane by plane together, as
    /// [`Planes::each_plane`] writes one.
    fn each_plane_pair(
        &self,
        write: impl Fn(usize, &mut Fill, &mut Fill) + Sync,
    ) -> (Vec<f32>, Vec<f32>) {
        let (per_task, planes) = (self.per_task(), self.n * self.c);
        filled_pair(planes * self.hw, per_task * self.hw, true, |t, a, b| {
            for plane in t * per_task..((t + 1) * per_task).min(planes) {
                write(plane, a, b);
            }
        })
    }
}

/// Lanes of the per-plane sums: eight `f32` partial sums, which the
/// compiler keeps in vector registers, added up in `f64` per plane.
const LANES: usize = 8;

fn add_lanes(lanes: [f32; LANES], rest: f32) -> f64 {
    lanes.iter().map(|&v| f64::from(v)).sum::<f64>() + f64::from(rest)
}

/// The sum of a plane.
fn plane_sum(p: &[f32]) -> f64 {
    let (chunks, rest) = p.as_chunks::<LANES>();
    let mut lanes = [0f32; LANES];
    for c in chunks {
        for j in 0..LANES {
            lanes[j] += c[j];
        }
    }
    add_lanes(lanes, rest.iter().sum())
}

/// The sum of a plane's squared deviations from `m`.
fn plane_sq_dev(p: &[f32], m: f32) -> f64 {
    let (chunks, rest) = p.as_chunks::<LANES>();
    let mut lanes = [0f32; LANES];
    for c in chunks {
        for j in 0..LANES {
            lanes[j] += (c[j] - m) * (c[j] - m);
        }
    }
    add_lanes(lanes, rest.iter().map(|v| (v - m) * (v - m)).sum())
}

/// Leaky ReLU of slope `slope`.
#[inline(always)]
pub(crate) fn leaky(z: f32, slope: f32) -> f32 {
    // A select of factors, not a branch: the loops stay vectorised.
    z * if z < 0.0 { slope } else { 1.0 }
}

/// The gradient at the activation's input from the gradient `d` at its
/// output `y`: the output's sign is the input's, since the slope is positive.
#[inline(always)]
pub(crate) fn through_act(y: f32, d: f32, slope: f32) -> f32 {
    d * if y < 0.0 { slope } else { 1.0 }
}

/// Over a plane: the sums of `dz` and of `dz (x - m)`.
pub(crate) fn plane_grad_sums(x: &[f32], y: &[f32], d: &[f32], m: f32, slope: f32) -> (f64, f64) {
    let (xc, xr) = x.as_chunks::<LANES>();
    let (yc, yr) = y.as_chunks::<LANES>();
    let (dc, dr) = d.as_chunks::<LANES>();
    let (mut s, mut t) = ([0f32; LANES], [0f32; LANES]);
    for ((xa, ya), da) in xc.iter().zip(yc).zip(dc) {
        // One operation per loop, and the activation's factor from the
        // sign bit: written as one loop with a comparison, the compiler
        // branched on every lane (measured 9% of a face-crop step).
        let mut dz = [0f32; LANES];
        for j in 0..LANES {
            let negative = (ya[j].to_bits() >> 31) as f32;
            dz[j] = da[j] * (1.0 + negative * (slope - 1.0));
        }
        for j in 0..LANES {
            s[j] += dz[j];
        }
        for j in 0..LANES {
            t[j] += dz[j] * (xa[j] - m);
        }
    }
    let (mut s_rest, mut t_rest) = (0f32, 0f32);
    for ((&xv, &yv), &dv) in xr.iter().zip(yr).zip(dr) {
        let dz = through_act(yv, dv, slope);
        s_rest += dz;
        t_rest += dz * (xv - m);
    }
    (add_lanes(s, s_rest), add_lanes(t, t_rest))
}

/// The per-channel mean and biased variance of `x` `[n, c, hw]`.
pub(crate) fn statistics(x: &[f32], l: Planes) -> (Vec<f32>, Vec<f32>) {
    // Mean first, then the mean squared deviation from it (as burn does):
    // one pass of sums and squares would lose digits when |mean| >> std.
    (0..l.c)
        .into_par_iter()
        .map(|ch| {
            let mean = l.channel(x, ch).map(plane_sum).sum::<f64>() / l.count();
            let m = mean as f32;
            let var = l.channel(x, ch).map(|p| plane_sq_dev(p, m)).sum::<f64>() / l.count();
            (m, var as f32)
        })
        .unzip()
}

/// The per-channel factor and offset that normalise, scale and shift:
/// `gamma (x - mean) / sqrt(var + epsilon) + beta = x scale + shift`.
pub(crate) fn scale_and_shift(
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    var: &[f32],
    epsilon: f32,
) -> (Vec<f32>, Vec<f32>) {
    let scale: Vec<f32> = (0..gamma.len())
        .map(|ch| gamma[ch] / (var[ch] + epsilon).sqrt())
        .collect();
    let shift = (0..gamma.len())
        .map(|ch| beta[ch] - mean[ch] * scale[ch])
        .collect();
    (scale, shift)
}

/// The forward pass on slices.
pub(crate) struct Forward {
    /// The output.
    pub y: Vec<f32>,
    /// Per-channel mean.
    pub mean: Vec<f32>,
    /// Per-channel biased variance.
    pub var: Vec<f32>,
}

/// The forward pass on slices: `x` and `residual` `[n, c, hw]`, `gamma`
/// and `beta` `[c]`.
pub(crate) fn norm_forward(
    x: &[f32],
    l: Planes,
    gamma: &[f32],
    beta: &[f32],
    residual: Option<&[f32]>,
    epsilon: f32,
    slope: f32,
) -> Forward {
    assert!(x.len() == l.n * l.c * l.hw && gamma.len() == l.c && beta.len() == l.c);
    assert!(residual.is_none_or(|r| r.len() == x.len()));
    let (mean, var) = statistics(x, l);
    let (scale, shift) = scale_and_shift(gamma, beta, &mean, &var, epsilon);
    // Written once, not over zeros (a memset of every output was 0.7% of
    // a face-crop step).
    let y = l.each_plane(|plane, out| {
        let ch = plane % l.c;
        let (a, b) = (scale[ch], shift[ch]);
        let xs = l.plane(x, plane);
        match residual {
            Some(r) => out.map2(xs, l.plane(r, plane), |v, r| leaky(v * a + b + r, slope)),
            None => out.map(xs, |v| leaky(v * a + b, slope)),
        }
    });
    Forward { y, mean, var }
}

/// What the backward pass reads from the forward pass.
pub(crate) struct Saved<'a> {
    /// The input.
    pub x: &'a [f32],
    /// The output.
    pub y: &'a [f32],
    /// The scale.
    pub gamma: &'a [f32],
    /// The batch mean.
    pub mean: &'a [f32],
    /// The batch variance.
    pub var: &'a [f32],
    /// Added to the variance.
    pub epsilon: f32,
    /// The Leaky ReLU's slope (1: linear).
    pub slope: f32,
}

/// The gradients of the input, gamma, beta and the residual.
pub(crate) struct Gradient {
    /// Of the input, when wanted.
    pub dx: Option<Vec<f32>>,
    /// Of the scale.
    pub dgamma: Vec<f32>,
    /// Of the shift.
    pub dbeta: Vec<f32>,
    /// Of the residual, when there was one.
    pub dresidual: Option<Vec<f32>>,
}

/// `1 / sqrt(var + epsilon)` per channel.
pub(crate) fn inverse_std(var: &[f32], epsilon: f32) -> Vec<f32> {
    var.iter().map(|v| 1.0 / (v + epsilon).sqrt()).collect()
}

/// The backward pass's first pass: per channel, the sums of `dz` (beta's
/// gradient) and of `dz x_hat` (gamma's), from `plane_sums(plane)`, the
/// sums of `dz` and `dz (x - mean)` over one plane, added in image order.
pub(crate) fn gradient_sums(
    l: Planes,
    inv_std: &[f32],
    plane_sums: impl Fn(usize) -> (f64, f64) + Sync,
) -> (Vec<f32>, Vec<f32>) {
    (0..l.c)
        .into_par_iter()
        .map(|ch| {
            let (mut sum, mut sum_centred) = (0f64, 0f64);
            for b in 0..l.n {
                let (a, c) = plane_sums(b * l.c + ch);
                sum += a;
                sum_centred += c;
            }
            (sum as f32, (sum_centred * f64::from(inv_std[ch])) as f32)
        })
        .unzip()
}

/// Per channel, `[k, c, c0]` of the input gradient `dx = k dz + c x + c0`
/// (`gamma / std (dz - mean(dz) - x_hat mean(dz x_hat))`), from the sums of
/// [`gradient_sums`], `[dbeta, dgamma]`.
pub(crate) fn gradient_coefficients(
    l: Planes,
    gamma: &[f32],
    mean: &[f32],
    inv_std: &[f32],
    [dbeta, dgamma]: [&[f32]; 2],
) -> Vec<(f32, f32, f32)> {
    let count = l.count() as f32;
    (0..l.c)
        .map(|ch| {
            let (m, is) = (mean[ch], inv_std[ch]);
            let k = gamma[ch] * is;
            let (mean_dz, mean_hat) = (dbeta[ch] / count, dgamma[ch] / count);
            let c = -k * is * mean_hat;
            (k, c, -k * mean_dz - c * m)
        })
        .collect()
}

/// The backward pass on slices, from the output gradient `dy`; the input
/// and residual gradients only where `[input, residual]` asks for them.
pub(crate) fn norm_backward(
    s: Saved,
    l: Planes,
    dy: &[f32],
    [want_dx, want_dr]: [bool; 2],
) -> Gradient {
    let len = l.n * l.c * l.hw;
    assert!(s.x.len() == len && s.y.len() == len && dy.len() == len);
    assert!(s.gamma.len() == l.c && s.mean.len() == l.c && s.var.len() == l.c);
    let inv_std = inverse_std(s.var, s.epsilon);
    let slope = s.slope;
    let (dbeta, dgamma) = gradient_sums(l, &inv_std, |plane| {
        let (x, y, d) = (l.plane(s.x, plane), l.plane(s.y, plane), l.plane(dy, plane));
        plane_grad_sums(x, y, d, s.mean[plane % l.c], slope)
    });
    let coefficients = gradient_coefficients(l, s.gamma, s.mean, &inv_std, [&dbeta, &dgamma]);
    let (dx, dr) = match (want_dx, want_dr) {
        // Both from one pass over x, y and dy, as two passes would read
        // the inputs twice.
        (true, true) => l.each_plane_pair(|i, dx, dr| {
            let (k, c, c0) = coefficients[i % l.c];
            let planes = [l.plane(s.x, i), l.plane(s.y, i), l.plane(dy, i)];
            dx.map3_pair(dr, planes, |xv, yv, dv| {
                let r = through_act(yv, dv, slope);
                (k * r + c * xv + c0, r)
            });
        }),
        (true, false) => {
            let dx = l.each_plane(|i, out| {
                let (k, c, c0) = coefficients[i % l.c];
                let (xp, yp, dp) = (l.plane(s.x, i), l.plane(s.y, i), l.plane(dy, i));
                out.map3(xp, yp, dp, |xv, yv, dv| {
                    k * through_act(yv, dv, slope) + c * xv + c0
                });
            });
            (dx, Vec::new())
        }
        (false, true) => {
            let dr = l.each_plane(|i, out| {
                out.map2(l.plane(s.y, i), l.plane(dy, i), |yv, dv| {
                    through_act(yv, dv, slope)
                });
            });
            (Vec::new(), dr)
        }
        (false, false) => (Vec::new(), Vec::new()),
    };
    Gradient {
        dx: want_dx.then_some(dx),
        dgamma,
        dbeta,
        dresidual: want_dr.then_some(dr),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::BatchNormConfig;
    use burn::tensor::activation::leaky_relu;
    use burn::tensor::{Device, Distribution};

    /// The input and residual gradients (synthetic values) come out the
    /// same whether asked for alone or together: the write-once passes for
    /// one of them against the pass that writes both.
    #[test]
    fn each_gradient_alone_matches_both_together() {
        let l = Planes::of([3, 4, 5, 6]);
        let len = 3 * 4 * 5 * 6;
        let values = |m: usize, s: f32| -> Vec<f32> {
            (0..len).map(|i| ((i * m) % 23) as f32 * s - 1.0).collect()
        };
        let (x, r, dy) = (values(7, 0.1), values(5, 0.07), values(11, 0.09));
        let (gamma, beta) = (vec![0.9, 1.1, 1.3, 0.7], vec![0.1, -0.2, 0.3, 0.0]);
        let f = norm_forward(&x, l, &gamma, &beta, Some(&r), 1e-5, 0.01);
        let back = |want| {
            let saved = Saved {
                x: &x,
                y: &f.y,
                gamma: &gamma,
                mean: &f.mean,
                var: &f.var,
                epsilon: 1e-5,
                slope: 0.01,
            };
            norm_backward(saved, l, &dy, want)
        };
        let both = back([true, true]);
        let (dx, dr) = (back([true, false]), back([false, true]));
        assert!(dx.dresidual.is_none() && dr.dx.is_none());
        assert_eq!(dx.dx, both.dx);
        assert_eq!(dr.dresidual, both.dresidual);
        assert_eq!((dx.dgamma, dx.dbeta), (both.dgamma, both.dbeta));
        let dx = both.dx.unwrap_or_default();
        assert!(dx.len() == len && dx.iter().any(|v| v.abs() > 1e-3));
    }

    /// The fused batch norm gives what burn's BatchNorm, residual add and
    /// Leaky ReLU give (synthetic tensors): output, statistics, and the
    /// gradients of the input, gamma, beta and the residual, with and
    /// without each part; planes of one element up to 8x9.
    #[test]
    fn matches_burns_batch_norm_add_and_leaky_relu() {
        let device = Device::flex().autodiff();
        device.seed(5);
        for (n, c, h, w, with_residual, slope) in [
            (4, 3, 8, 9, false, 0.01),
            (3, 5, 4, 4, true, 0.01),
            (16, 6, 1, 1, true, 0.01),
            (2, 4, 3, 5, false, 1.0),
            (5, 2, 2, 3, true, 0.2),
        ] {
            let r = |dims: [usize; 4]| {
                Tensor::<4>::random(dims, Distribution::Normal(0.7, 2.0), &device)
            };
            let x0 = r([n, c, h, w]);
            let res0 = r([n, c, h, w]);
            let gamma0 = Tensor::<1>::random([c], Distribution::Uniform(0.5, 1.5), &device);
            let beta0 = Tensor::<1>::random([c], Distribution::Uniform(-0.5, 0.5), &device);
            let run = |ours: bool| {
                let x = x0.clone().detach().require_grad();
                let res = res0.clone().detach().require_grad();
                let mut bn = BatchNormConfig::new(c).init(&device);
                bn.gamma = bn.gamma.map(|_| gamma0.clone().detach().require_grad());
                bn.beta = bn.beta.map(|_| beta0.clone().detach().require_grad());
                let residual = with_residual.then(|| res.clone());
                let (y, stats) = if ours {
                    let out = norm_train(
                        x.clone(),
                        bn.gamma.val(),
                        bn.beta.val(),
                        residual,
                        bn.epsilon,
                        slope,
                    );
                    (out.output, Some((out.mean, out.variance)))
                } else {
                    let z = bn.forward(x.clone());
                    let z = match residual {
                        Some(r) => z + r,
                        None => z,
                    };
                    (leaky_relu(z, slope), None)
                };
                let weights = y.clone().detach().cos();
                let out: Vec<f32> = y.clone().into_data().try_into_vec().unwrap();
                let grads = (y * weights).sum().backward();
                let flat4 = |t: &Tensor<4>| -> Vec<f32> {
                    t.grad(&grads).unwrap().into_data().try_into_vec().unwrap()
                };
                let flat1 = |t: Tensor<1>| -> Vec<f32> {
                    t.grad(&grads).unwrap().into_data().try_into_vec().unwrap()
                };
                let dr = with_residual.then(|| flat4(&res));
                (
                    out,
                    flat4(&x),
                    flat1(bn.gamma.val()),
                    flat1(bn.beta.val()),
                    dr,
                    stats,
                )
            };
            let (y_ref, dx_ref, dg_ref, db_ref, dr_ref, _) = run(false);
            let (y, dx, dg, db, dr, stats) = run(true);
            let worst = |a: &[f32], b: &[f32]| {
                assert_eq!(a.len(), b.len());
                a.iter()
                    .zip(b)
                    .map(|(p, q)| (p - q).abs() / (1.0 + q.abs()))
                    .fold(0.0f32, f32::max)
            };
            let case = format!("{n}x{c}x{h}x{w} residual {with_residual} slope {slope}");
            assert!(
                dx_ref.iter().any(|v| v.abs() > 1e-3),
                "vacuous gradient: {case}"
            );
            for (what, ours, theirs) in [
                ("output", &y, &y_ref),
                ("input gradient", &dx, &dx_ref),
                ("gamma gradient", &dg, &dg_ref),
                ("beta gradient", &db, &db_ref),
            ] {
                let e = worst(ours, theirs);
                assert!(e < 1e-4, "{what} off by {e}: {case}");
            }
            if let (Some(a), Some(b)) = (dr, dr_ref) {
                let e = worst(&a, &b);
                assert!(e < 1e-5, "residual gradient off by {e}: {case}");
            }
            // The statistics are the batch's own, computed here in f64.
            let (mean, var) = stats.unwrap();
            let xs: Vec<f32> = x0.clone().into_data().try_into_vec().unwrap();
            let mean: Vec<f32> = mean.into_data().try_into_vec().unwrap();
            let var: Vec<f32> = var.into_data().try_into_vec().unwrap();
            for ch in 0..c {
                let v: Vec<f64> = (0..n)
                    .flat_map(|b| {
                        xs[(b * c + ch) * h * w..][..h * w]
                            .iter()
                            .map(|&v| f64::from(v))
                    })
                    .collect();
                let m = v.iter().sum::<f64>() / v.len() as f64;
                let s2 = v.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / v.len() as f64;
                assert!((f64::from(mean[ch]) - m).abs() < 1e-5, "mean: {case}");
                assert!(
                    (f64::from(var[ch]) - s2).abs() < 1e-4 * (1.0 + s2),
                    "variance: {case}"
                );
            }
        }
    }
}
