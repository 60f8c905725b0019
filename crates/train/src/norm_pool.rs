//! The ResNet stem's batch norm, Leaky ReLU and max-pool as one training
//! operation.
//!
//! Apart, the three move the stem's whole activation through memory
//! several times: the batch norm writes its output (16 MB for a batch of
//! 16 face crops), the max-pool reads it back, its backward step writes a
//! gradient of that size, mostly zeros, and the batch norm's two backward
//! passes read that gradient, the input and the output again. Here each
//! plane is normalised and activated into a small buffer that stays in
//! cache and pooled from there; backward, each plane's pooled gradient is
//! spread and its activation recomputed into such buffers, and only the
//! input is read from memory. The values are those of
//! [`super::norm::norm_forward`] then [`super::pool::max_pool_forward`],
//! and of their backward steps, to the bit (a unit test compares them).
//!
//! Like [`super::norm`], it is a burn backend extension with its own
//! backward step, and it runs only while training; evaluation and ONNX
//! export use the `BatchNorm` and `MaxPool2d` modules and the activation.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, AutodiffBackend, Backend, Dispatch, Flex};
use burn::tensor::Tensor;
use rayon::prelude::*;

use super::flex::{dims4, tensor, with_f32};
use super::matmul::with_scratch;
use super::norm::{
    gradient_coefficients, gradient_sums, inverse_std, leaky, plane_grad_sums, scale_and_shift,
    statistics, through_act, Gradient, NormOutput, Planes,
};
use super::pool::{per_task, unpool_plane, Phases, PoolGeometry};

/// The training batch norm, Leaky ReLU and max-pool, as a backend
/// operation with its own backward pass.
#[backend_extension(Flex, Autodiff)]
pub(crate) trait TrainNormPool: Backend {
    /// The max-pool (`kernel`, `stride`, `padding`) of `act(gamma (x -
    /// mean) / sqrt(var + epsilon) + beta)` for `x` `[n, c, h, w]`, with the
    /// batch's per-channel mean and (biased) variance, `act` a Leaky ReLU
    /// of slope `slope`. Returns the output, the mean and the variance.
    #[allow(clippy::too_many_arguments)]
    fn norm_pool_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        slope: f64,
        kernel: usize,
        stride: usize,
        padding: usize,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

impl TrainNormPool for Flex {
    fn norm_pool_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        slope: f64,
        kernel: usize,
        stride: usize,
        padding: usize,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let g = PoolGeometry {
            kernel,
            stride,
            padding,
        };
        let (y, f) = forward(&x, &gamma, &beta, [epsilon, slope], g);
        let c = [f.scale.len()];
        (y, tensor(f.mean, c), tensor(f.var, c))
    }
}

/// What the backward step keeps from the forward pass.
#[derive(Debug, Clone)]
struct NormPoolState {
    x: NodeId,
    gamma: NodeId,
    kept: Arc<Forward>,
    epsilon: f32,
    slope: f32,
}

#[derive(Debug)]
struct NormPoolBackward;

impl Backward<Flex, 3> for NormPoolBackward {
    type State = NormPoolState;

    fn backward(self, ops: Ops<NormPoolState, 3>, grads: &mut Gradients, c: &mut Checkpointer) {
        let dy = grads.consume::<Flex>(&ops.node);
        let s = ops.state;
        let x = c.retrieve_node_output::<FlexTensor>(s.x);
        let gamma = c.retrieve_node_output::<FlexTensor>(s.gamma);
        let dims = dims4(&x);
        let [dx_node, gamma_node, beta_node] = ops.parents;
        let g = with_f32(&x, |xs| {
            with_f32(&gamma, |gs| {
                with_f32(&dy, |dys| {
                    let saved = Saved {
                        x: xs,
                        gamma: gs,
                        kept: &s.kept,
                        epsilon: s.epsilon,
                        slope: s.slope,
                    };
                    norm_pool_backward(saved, dims, dys, dx_node.is_some())
                })
            })
        });
        if let (Some(node), Some(dx)) = (dx_node, g.dx) {
            grads.register::<Flex>(node.id, tensor(dx, dims));
        }
        let c = [dims[1]];
        if let Some(node) = gamma_node {
            grads.register::<Flex>(node.id, tensor(g.dgamma, c));
        }
        if let Some(node) = beta_node {
            grads.register::<Flex>(node.id, tensor(g.dbeta, c));
        }
    }
}

impl<C: CheckpointStrategy> TrainNormPool for Autodiff<Flex, C> {
    fn norm_pool_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        slope: f64,
        kernel: usize,
        stride: usize,
        padding: usize,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let g = PoolGeometry {
            kernel,
            stride,
            padding,
        };
        let run = || {
            forward(
                x.primitive(),
                gamma.primitive(),
                beta.primitive(),
                [epsilon, slope],
                g,
            )
        };
        let nodes = [x.node(), gamma.node(), beta.node()];
        let (y, f) = match NormPoolBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let (xs, gs) = (prep.checkpoint(&x), prep.checkpoint(&gamma));
                let (y, f) = run();
                let f = Arc::new(f);
                let state = NormPoolState {
                    x: xs,
                    gamma: gs,
                    kept: Arc::clone(&f),
                    epsilon: epsilon as f32,
                    slope: slope as f32,
                };
                (prep.finish(state, y), f)
            }
            OpsKind::UnTracked(prep) => {
                let (y, f) = run();
                (prep.finish(y), Arc::new(f))
            }
        };
        // The statistics are not differentiated through (as in burn's own
        // batch norm): they only update the running estimates.
        let c = [f.scale.len()];
        (
            y,
            Autodiff::<Flex, C>::from_inner(tensor(f.mean.clone(), c)),
            Autodiff::<Flex, C>::from_inner(tensor(f.var.clone(), c)),
        )
    }
}

/// [`TrainNormPool::norm_pool_train`] on burn tensors (flex or flex
/// autodiff device).
pub(crate) fn norm_pool_train(
    x: Tensor<4>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    epsilon: f64,
    slope: f64,
    g: PoolGeometry,
) -> NormOutput {
    let (y, mean, var) = <Dispatch as TrainNormPool>::norm_pool_train(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        epsilon,
        slope,
        g.kernel,
        g.stride,
        g.padding,
    );
    NormOutput::of(y, mean, var)
}

fn forward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    [epsilon, slope]: [f64; 2],
    g: PoolGeometry,
) -> (FlexTensor, Forward) {
    let [n, c, h, w] = dims4(x);
    let (y, f) = with_f32(x, |xs| {
        with_f32(gamma, |gs| {
            with_f32(beta, |bs| {
                norm_pool_forward(xs, [n, c, h, w], gs, bs, [epsilon as f32, slope as f32], g)
            })
        })
    });
    (tensor(y, [n, c, g.out(h), g.out(w)]), f)
}

/// What the forward pass keeps for the backward pass.
#[derive(Debug)]
pub(crate) struct Forward {
    /// For each output, the position of its maximum in its input plane.
    pub argmax: Vec<u32>,
    /// Per-channel mean.
    pub mean: Vec<f32>,
    /// Per-channel biased variance.
    pub var: Vec<f32>,
    /// Per channel, the normalisation's factor: it is `x scale + shift`.
    pub scale: Vec<f32>,
    /// Per channel, the normalisation's offset.
    pub shift: Vec<f32>,
    /// The pool.
    pub g: PoolGeometry,
}

/// `x` `[n, c, h, w]` normalised, activated and pooled (`[n, c, oh, ow]`),
/// and what the backward pass reads; `gamma` and `beta` `[c]`.
pub(crate) fn norm_pool_forward(
    x: &[f32],
    [n, c, h, w]: [usize; 4],
    gamma: &[f32],
    beta: &[f32],
    [epsilon, slope]: [f32; 2],
    g: PoolGeometry,
) -> (Vec<f32>, Forward) {
    assert!(x.len() == n * c * h * w && gamma.len() == c && beta.len() == c);
    assert!(g.kernel > 0 && g.stride > 0 && g.padding < g.kernel);
    assert!(
        h * w <= u32::MAX as usize,
        "a plane too large for u32 positions"
    );
    let (l, hw) = (Planes::of([n, c, h, w]), h * w);
    let (mean, var) = statistics(x, l);
    let (scale, shift) = scale_and_shift(gamma, beta, &mean, &var, epsilon);
    let (oh, ow) = (g.out(h), g.out(w));
    let mut y = vec![0f32; n * c * oh * ow];
    let mut argmax = vec![0u32; y.len()];
    if oh * ow > 0 {
        y.par_chunks_mut(oh * ow)
            .zip(argmax.par_chunks_mut(oh * ow))
            .with_min_len(per_task(hw))
            .enumerate()
            .for_each_init(
                || Phases::new(g, [h, w], ow),
                |phases, (plane, (yp, ap))| {
                    let ch = plane % c;
                    with_scratch(hw, |z| {
                        activate(&x[plane * hw..][..hw], [scale[ch], shift[ch], slope], z);
                        phases.pool_plane(z, [h, w], yp, ap);
                    })
                },
            );
    }
    let kept = Forward {
        argmax,
        mean,
        var,
        scale,
        shift,
        g,
    };
    (y, kept)
}

/// `out = act(x scale + shift)`, as the batch norm's forward writes it.
fn activate(x: &[f32], [scale, shift, slope]: [f32; 3], out: &mut [f32]) {
    for (o, &v) in out.iter_mut().zip(x) {
        *o = leaky(v * scale + shift, slope);
    }
}

/// What the backward pass reads.
pub(crate) struct Saved<'a> {
    /// The input.
    pub x: &'a [f32],
    /// The scale.
    pub gamma: &'a [f32],
    /// What the forward pass kept.
    pub kept: &'a Forward,
    /// Added to the variance.
    pub epsilon: f32,
    /// The Leaky ReLU's slope.
    pub slope: f32,
}

/// The backward pass on slices, from the output gradient `dy` `[n, c, oh,
/// ow]`: the gradients of the input (where `want_dx`), gamma and beta.
/// Each plane's gradient at the activation's output is the pooled gradient
/// spread to the maxima, and its activation is recomputed, into two planes
/// of scratch memory, once for the sums and once for the input gradient.
pub(crate) fn norm_pool_backward(
    s: Saved,
    [n, c, h, w]: [usize; 4],
    dy: &[f32],
    want_dx: bool,
) -> Gradient {
    let (l, hw, f) = (Planes::of([n, c, h, w]), h * w, s.kept);
    let out = f.g.out(h) * f.g.out(w);
    assert!(s.x.len() == n * c * hw && dy.len() == n * c * out && f.argmax.len() == dy.len());
    let slope = s.slope;
    // Plane `plane`'s gradient at the activation's output, and the
    // activation, into `scratch` (`2 hw`).
    let planes = |plane: usize, scratch: &mut [f32]| {
        let (d, y) = scratch.split_at_mut(hw);
        d.fill(0.0);
        let (dyp, ap) = (&dy[plane * out..][..out], &f.argmax[plane * out..][..out]);
        unpool_plane(dyp, ap, d);
        let ch = plane % c;
        activate(l.plane(s.x, plane), [f.scale[ch], f.shift[ch], slope], y);
    };
    let inv_std = inverse_std(&f.var, s.epsilon);
    let (dbeta, dgamma) = gradient_sums(l, &inv_std, |plane| {
        with_scratch(2 * hw, |scratch| {
            planes(plane, scratch);
            let (d, y) = scratch.split_at(hw);
            plane_grad_sums(l.plane(s.x, plane), y, d, f.mean[plane % c], slope)
        })
    });
    let dx = want_dx.then(|| {
        let co = gradient_coefficients(l, s.gamma, &f.mean, &inv_std, [&dbeta, &dgamma]);
        l.each_plane(|plane, fill| {
            with_scratch(2 * hw, |scratch| {
                planes(plane, scratch);
                let (d, y) = scratch.split_at(hw);
                let (k, c, c0) = co[plane % l.c];
                fill.map3(l.plane(s.x, plane), y, d, |xv, yv, dv| {
                    k * through_act(yv, dv, slope) + c * xv + c0
                });
            })
        })
    });
    Gradient {
        dx,
        dgamma,
        dbeta,
        dresidual: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::norm::{norm_backward, norm_forward, Saved as NormSaved};
    use crate::pool::{max_pool_backward, max_pool_forward};

    /// Values from a few levels, so that pooling windows tie, with `gamma`
    /// negative in some channels: a small generator for the synthetic
    /// tensors.
    fn values(len: usize, seed: u64, levels: u64) -> Vec<f32> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..len)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 33) % levels) as f32 / (levels as f32 / 2.0) - 1.0
            })
            .collect()
    }

    /// The fused operation gives, to the bit, the batch norm's forward then
    /// the max-pool's, and the max-pool's backward then the batch norm's
    /// (synthetic values, odd sizes, tied windows, negative scales).
    #[test]
    fn matches_the_norm_then_the_pool() {
        let shapes = [
            [2usize, 3, 9, 7],
            [3, 2, 16, 16],
            [1, 4, 5, 12],
            [2, 1, 1, 3],
            [4, 2, 13, 2],
        ];
        let geometries = [(3, 2, 1), (2, 2, 0), (3, 1, 1), (3, 3, 2)];
        for (case, &[n, c, h, w]) in shapes.iter().enumerate() {
            for (gi, &(kernel, stride, padding)) in geometries.iter().enumerate() {
                let g = PoolGeometry {
                    kernel,
                    stride,
                    padding,
                };
                let seed = (case * 10 + gi) as u64;
                let levels = if gi % 2 == 0 { 5 } else { 1000 };
                let x = values(n * c * h * w, seed, levels);
                let gamma: Vec<f32> = values(c, seed + 100, 7).iter().map(|v| v + 0.1).collect();
                let beta = values(c, seed + 200, 9);
                let (epsilon, slope) = (1e-5, 0.01);
                let (fused_y, fused) =
                    norm_pool_forward(&x, [n, c, h, w], &gamma, &beta, [epsilon, slope], g);
                let l = Planes::of([n, c, h, w]);
                let norm = norm_forward(&x, l, &gamma, &beta, None, epsilon, slope);
                let (pooled, argmax) = max_pool_forward(&norm.y, [n, c, h, w], g);
                let label = format!("[{n}, {c}, {h}, {w}], {g:?}");
                assert!(
                    fused_y
                        .iter()
                        .zip(&pooled)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{label}: output"
                );
                assert_eq!(fused.argmax, argmax, "{label}: maxima");
                assert_eq!(
                    (&fused.mean, &fused.var),
                    (&norm.mean, &norm.var),
                    "{label}: statistics"
                );

                let dy = values(pooled.len(), seed + 300, 1000);
                let fused_grad = norm_pool_backward(
                    Saved {
                        x: &x,
                        gamma: &gamma,
                        kept: &fused,
                        epsilon,
                        slope,
                    },
                    [n, c, h, w],
                    &dy,
                    true,
                );
                let spread = max_pool_backward(&dy, &argmax, [n, c, h, w]);
                let saved = NormSaved {
                    x: &x,
                    y: &norm.y,
                    gamma: &gamma,
                    mean: &norm.mean,
                    var: &norm.var,
                    epsilon,
                    slope,
                };
                let grad = norm_backward(saved, l, &spread, [true, false]);
                assert_eq!(fused_grad.dx, grad.dx, "{label}: input gradient");
                assert_eq!(fused_grad.dgamma, grad.dgamma, "{label}: gamma's gradient");
                assert_eq!(fused_grad.dbeta, grad.dbeta, "{label}: beta's gradient");
                let without = norm_pool_backward(
                    Saved {
                        x: &x,
                        gamma: &gamma,
                        kept: &fused,
                        epsilon,
                        slope,
                    },
                    [n, c, h, w],
                    &dy,
                    false,
                );
                assert!(without.dx.is_none() && without.dgamma == grad.dgamma);
            }
        }
    }
}
