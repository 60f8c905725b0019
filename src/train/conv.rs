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
//! The operation is a burn backend extension with its own backward step, so
//! the rest of the network keeps burn's autodiff. It runs only while
//! training; evaluation and ONNX export use the `Conv2d` module itself.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::flex::FlexTensor;
use burn::backend::ops::ModuleOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Shape, Tensor, TensorData};
use rayon::prelude::*;

/// A square-kernel convolution without bias, as the ResNet uses them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeometry {
    pub stride: usize,
    pub padding: usize,
}

impl ConvGeometry {
    fn options(self) -> ConvOptions<2> {
        ConvOptions::new(
            [self.stride, self.stride],
            [self.padding, self.padding],
            [1, 1],
            1,
        )
    }
}

#[backend_extension(Flex, Autodiff)]
pub trait TrainConv: Backend {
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
        Flex::conv2d(x, weight, None, ConvGeometry { stride, padding }.options())
    }
}

#[derive(Debug)]
struct TrainConvBackward;

impl Backward<Flex, 2> for TrainConvBackward {
    type State = (NodeId, NodeId, ConvGeometry);

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_weight] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x_state, weight_state, geometry) = ops.state;
        let x = checkpointer.retrieve_node_output::<FlexTensor>(x_state);
        let weight = checkpointer.retrieve_node_output::<FlexTensor>(weight_state);
        if let Some(node) = node_x {
            let g = input_grad(&x, &weight, &grad, geometry);
            grads.register::<Flex>(node.id, g);
        }
        if let Some(node) = node_weight {
            let g = Flex::conv2d_weight_backward(x, weight, grad, geometry.options());
            grads.register::<Flex>(node.id, g);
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
                let out = Flex::conv2d(
                    x.into_primitive(),
                    weight.into_primitive(),
                    None,
                    geometry.options(),
                );
                prep.finish((x_state, weight_state, geometry), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::conv2d(
                x.into_primitive(),
                weight.into_primitive(),
                None,
                geometry.options(),
            )),
        }
    }
}

/// The training convolution on burn tensors (flex or flex autodiff device).
pub fn conv2d_train(x: Tensor<4>, weight: Tensor<4>, geometry: ConvGeometry) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as TrainConv>::conv2d_train(
        x.into_dispatch(),
        weight.into_dispatch(),
        geometry.stride,
        geometry.padding,
    ))
}

fn dims4(t: &FlexTensor) -> [usize; 4] {
    let s = t.layout().shape();
    [s[0], s[1], s[2], s[3]]
}

/// A flex tensor's elements in row-major order (copied only when it is a view).
fn f32_contiguous(t: &FlexTensor) -> Vec<f32> {
    t.clone()
        .into_data()
        .try_into_vec::<f32>()
        .unwrap_or_else(|e| panic!("the training convolution works on f32 only: {e:?}"))
}

fn input_grad(
    x: &FlexTensor,
    weight: &FlexTensor,
    grad: &FlexTensor,
    g: ConvGeometry,
) -> FlexTensor {
    let x_dims = dims4(x);
    let w_dims = dims4(weight);
    let dy_dims = dims4(grad);
    let dx = conv2d_input_grad(
        &f32_contiguous(weight),
        w_dims,
        &f32_contiguous(grad),
        dy_dims,
        x_dims,
        g,
    );
    FlexTensor::from_data(TensorData::new(dx, Shape::new(x_dims)))
}

/// Columns (images x output pixels) below which a GEMM is too thin to run
/// well; images are grouped until a group's columns reach it.
const MIN_COLUMNS: usize = 256;

/// The gradient of a convolution's input `[n, cin, h, w]` from the
/// gradient of its output `dy` `[n, cout, oh, ow]` and its weights
/// `[cout, cin, k, k]` (no groups, no dilation).
pub fn conv2d_input_grad(
    w: &[f32],
    w_dims: [usize; 4],
    dy: &[f32],
    dy_dims: [usize; 4],
    x_dims: [usize; 4],
    g: ConvGeometry,
) -> Vec<f32> {
    let [n, cin, h, wd] = x_dims;
    let [cout, _, kh, kw] = w_dims;
    let [_, _, oh, ow] = dy_dims;
    let k = cin * kh * kw;
    let p = oh * ow;
    let image = cin * h * wd;
    let mut dx = vec![0f32; n * image];
    if n == 0 || p == 0 || k == 0 || cout == 0 {
        return dx;
    }
    let per_group = MIN_COLUMNS.div_ceil(p).clamp(1, n);
    let groups = n.div_ceil(per_group);
    // One group: let the GEMM use the threads. Several: one group per thread.
    let inner = if groups == 1 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    dx.par_chunks_mut(per_group * image)
        .enumerate()
        .for_each(|(gi, dx_group)| {
            let b0 = gi * per_group;
            let nb = dx_group.len() / image;
            let cols = nb * p;
            // dY of these images as [cout, images x pixels].
            let mut dyt = vec![0f32; cout * cols];
            for bl in 0..nb {
                for c in 0..cout {
                    let src = ((b0 + bl) * cout + c) * p;
                    dyt[c * cols + bl * p..c * cols + (bl + 1) * p]
                        .copy_from_slice(&dy[src..src + p]);
                }
            }
            let mut dcols = vec![0f32; k * cols];
            // SAFETY: every pointer and stride describes a buffer allocated
            // above (or the caller's `w`) with exactly these dimensions:
            // dcols k x cols row-major, W^T read from w (cout x k row-major)
            // with row stride 1 and column stride k, dyt cout x cols row-major.
            unsafe {
                gemm::gemm(
                    k,
                    cols,
                    cout,
                    dcols.as_mut_ptr(),
                    1,
                    cols as isize,
                    false,
                    w.as_ptr(),
                    k as isize,
                    1,
                    dyt.as_ptr(),
                    1,
                    cols as isize,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    inner,
                );
            }
            col2im(&dcols, dx_group, nb, [cin, h, wd], [kh, kw], [oh, ow], g);
        });
    dx
}

/// Add columns `[cin * kh * kw, images * oh * ow]` back into images
/// `[images, cin, h, w]`: the adjoint of im2col.
fn col2im(
    cols: &[f32],
    dx: &mut [f32],
    images: usize,
    [cin, h, w]: [usize; 3],
    [kh, kw]: [usize; 2],
    [oh, ow]: [usize; 2],
    g: ConvGeometry,
) {
    let p = oh * ow;
    let ncols = images * p;
    let (s, pad) = (g.stride as isize, g.padding as isize);
    for ci in 0..cin {
        for ky in 0..kh {
            for kx in 0..kw {
                let row = &cols[((ci * kh + ky) * kw + kx) * ncols..][..ncols];
                for b in 0..images {
                    let plane = &mut dx[(b * cin + ci) * h * w..][..h * w];
                    let src = &row[b * p..(b + 1) * p];
                    for oy in 0..oh {
                        let iy = oy as isize * s - pad + ky as isize;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        let line = &mut plane[iy as usize * w..(iy as usize + 1) * w];
                        let src = &src[oy * ow..(oy + 1) * ow];
                        for (ox, v) in src.iter().enumerate() {
                            let ix = ox as isize * s - pad + kx as isize;
                            if ix >= 0 && ix < w as isize {
                                line[ix as usize] += v;
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::module::conv2d;
    use burn::tensor::{Device, Distribution};

    /// The custom backward step gives burn's own gradients (synthetic
    /// tensors): input and weights, for the ResNet's kernel shapes and
    /// strides, batches that make one and several image groups.
    #[test]
    fn gradients_match_burns_convolution() {
        let device = Device::flex().autodiff();
        device.seed(3);
        for (n, cin, cout, hw, k, stride) in [
            (3, 4, 5, [9, 7], 3, 1),
            (16, 8, 6, [2, 5], 3, 1),
            (4, 6, 8, [9, 12], 3, 2),
            (5, 3, 4, [8, 8], 1, 2),
            (2, 2, 3, [16, 40], 7, 2),
            (40, 3, 2, [1, 2], 3, 1),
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
                let grads = (y * r).sum().backward();
                let flat = |t: Tensor<4>| -> Vec<f32> {
                    t.grad(&grads)
                        .unwrap()
                        .into_data()
                        .try_into_vec::<f32>()
                        .unwrap()
                };
                (flat(x), flat(w))
            };
            let (dx_ref, dw_ref) = run(false);
            let (dx, dw) = run(true);
            let worst = |a: &[f32], b: &[f32]| {
                assert_eq!(a.len(), b.len());
                a.iter()
                    .zip(b)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0f32, f32::max)
            };
            assert!(
                dx_ref.iter().any(|v| v.abs() > 1e-3),
                "vacuous input gradient"
            );
            let e = worst(&dx, &dx_ref);
            assert!(
                e < 1e-4,
                "input gradient off by {e} for {n}x{cin}x{hw:?} k{k} s{stride}"
            );
            let e = worst(&dw, &dw_ref);
            assert!(e < 1e-4, "weight gradient off by {e}");
        }
    }
}
