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
    fn out(&self, len: usize) -> usize {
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
fn per_task(plane: usize) -> usize {
    (16 * 1024 / plane.max(1)).max(1)
}

/// The max-pool of `x` `[n, c, h, w]` on slices: the outputs and, for each,
/// the position of its maximum in its plane (the first one on ties).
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
        .for_each(|(plane, (yp, ap))| {
            let xp = &x[plane * h * w..][..h * w];
            for oy in 0..oh {
                let (y0, y1) = g.window(oy, h);
                for ox in 0..ow {
                    let (x0, x1) = g.window(ox, w);
                    let (mut best, mut at) = (f32::NEG_INFINITY, y0 * w + x0);
                    for iy in y0..y1 {
                        for (ix, &v) in xp[iy * w + x0..iy * w + x1].iter().enumerate() {
                            if v > best {
                                best = v;
                                at = iy * w + x0 + ix;
                            }
                        }
                    }
                    yp[oy * ow + ox] = best;
                    ap[oy * ow + ox] = at as u32;
                }
            }
        });
    (y, argmax)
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
            for (&d, &at) in dyp.iter().zip(ap) {
                dxp[at as usize] += d;
            }
        });
    dx
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flex::largest_difference;
    use burn::tensor::module::max_pool2d;
    use burn::tensor::ops::MaxPoolOptions;
    use burn::tensor::{Device, Distribution};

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
