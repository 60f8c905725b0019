//! The network as exported for inference: the trained weights, with the
//! convolutions over the smallest feature maps written as matrix products
//! over the batch.
//!
//! ONNX Runtime runs a convolution one image at a time. In the eye network's
//! last two stages an image is 1x3 and 1x2 px: each image read all of a
//! layer's weights (up to 9 MB) to make 2 or 3 output pixels, and two thirds
//! of those layers' multiply-adds met only padding; they held most of the
//! evaluation time. On a map of fixed size a convolution is a linear map
//! from the `c·h·w` inputs of an image to its outputs, so each output pixel
//! is `[n, c·h·w] x [c·h·w, c']` over the whole batch: a product that reads
//! the weights once per batch and has no padding in it.

use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::tensor::{Tensor, TensorData};

use super::net::{conv_output, Convolution, ResNet, ResNet18};

/// A convolution of the exported network.
// A network holds twenty of these, built once per export: their size is of
// no account, and burn's Module derive does not see through a Box.
/// A convolution of the export network: as trained, or as one matrix
/// product where ONNX Runtime runs that faster.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub(crate) enum InferenceConv {
    /// As trained.
    Grid(Conv2d),
    /// As one matrix product.
    Dense(DenseConv),
}

impl Convolution for InferenceConv {
    fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            InferenceConv::Grid(c) => c.apply(x),
            InferenceConv::Dense(d) => d.apply(x),
        }
    }
}

/// A convolution over a map of one size, as the matrices of its linear map.
#[derive(Module, Debug)]
pub(crate) struct DenseConv {
    /// One `[cin·h·w, cout]` matrix per output pixel, row by row, its rows
    /// in the input's own (channel, row, column) order. burn-onnx cannot
    /// export a reshape that splits out two new dimensions at once, so each
    /// output pixel is its own product, put in place by `cat`.
    pixels: Vec<Param<Tensor<2>>>,
    height: usize,
    width: usize,
}

/// Largest output map, in pixels, that a convolution is made dense for: up
/// to that, ONNX Runtime's per-image product is too narrow to reuse the
/// weights it reads, and the products per pixel stay few.
const DENSE_MAX_OUTPUT_PIXELS: usize = 4;

/// How many times the taps that meet the input (not padding) the matrix may
/// hold: the zeros it adds are work too.
const DENSE_MAX_FILL: f64 = 1.5;

/// The same network for inference, built for `input`-sized images
/// (`[h, w]`): each convolution whose output map is at most
/// [`DENSE_MAX_OUTPUT_PIXELS`] and whose matrix would hold no more than
/// [`DENSE_MAX_FILL`] times its useful taps becomes a [`DenseConv`].
pub(crate) fn for_inference(net: &ResNet18, input: [usize; 2]) -> ResNet<InferenceConv> {
    net.map_convs(input, |conv, hw| match dense(conv, hw) {
        Some(d) => InferenceConv::Dense(d),
        None => InferenceConv::Grid(conv.clone()),
    })
}

/// `conv` on an `input`-sized map as a [`DenseConv`], when that pays.
fn dense(conv: &Conv2d, input: [usize; 2]) -> Option<DenseConv> {
    let geometry = Taps::of(conv, input)?;
    let [h, w] = input;
    let [ho, wo] = geometry.output;
    let pairs = (0..h * w).flat_map(|i| (0..ho * wo).map(move |o| (i, o)));
    let useful = pairs
        .filter(|&(i, o)| geometry.tap([i / w, i % w], [o / wo, o % wo]).is_some())
        .count();
    let pays = ho * wo <= DENSE_MAX_OUTPUT_PIXELS
        && useful > 0
        && (h * w * ho * wo) as f64 <= DENSE_MAX_FILL * useful as f64;
    if !pays {
        return None;
    }
    DenseConv::new(conv, input, &geometry)
}

/// Which kernel tap meets which input pixel, for one convolution on one map
/// size.
struct Taps {
    kernel: [usize; 2],
    stride: [usize; 2],
    pad: usize,
    output: [usize; 2],
}

impl Taps {
    /// None for what [`DenseConv`] does not cover (bias, groups, dilation,
    /// padding other than explicit).
    fn of(conv: &Conv2d, input: [usize; 2]) -> Option<Taps> {
        let pad = match conv.padding {
            PaddingConfig2d::Explicit(p, ..) => p,
            _ => return None,
        };
        let plain = conv.bias.is_none() && conv.groups == 1 && conv.dilation == [1, 1];
        plain.then(|| Taps {
            kernel: conv.kernel_size,
            stride: conv.stride,
            pad,
            output: conv_output(conv, input),
        })
    }

    /// The tap `[ty, tx]` that input pixel `[y, x]` meets for output pixel
    /// `[oy, ox]`, if any.
    fn tap(&self, [y, x]: [usize; 2], [oy, ox]: [usize; 2]) -> Option<[usize; 2]> {
        let ty = (y + self.pad)
            .checked_sub(oy * self.stride[0])
            .filter(|&t| t < self.kernel[0])?;
        let tx = (x + self.pad)
            .checked_sub(ox * self.stride[1])
            .filter(|&t| t < self.kernel[1])?;
        Some([ty, tx])
    }
}

impl DenseConv {
    /// `conv` on an `input`-sized map; None when its weights cannot be read.
    fn new(conv: &Conv2d, input: [usize; 2], geometry: &Taps) -> Option<DenseConv> {
        let [h, w] = input;
        let [ho, wo] = geometry.output;
        let [kh, kw] = geometry.kernel;
        let weight = conv.weight.val();
        let device = weight.device();
        let [cout, cin, _, _] = weight.dims();
        let kernel: Vec<f32> = weight.into_data().try_to_vec().ok()?;
        let k = cin * h * w;
        let mut pixels = Vec::with_capacity(ho * wo);
        for oy in 0..ho {
            for ox in 0..wo {
                let mut matrix = vec![0.0f32; k * cout];
                for c in 0..cin {
                    for y in 0..h {
                        for x in 0..w {
                            let Some([ty, tx]) = geometry.tap([y, x], [oy, ox]) else {
                                continue;
                            };
                            let row = &mut matrix[((c * h + y) * w + x) * cout..][..cout];
                            for (o, v) in row.iter_mut().enumerate() {
                                *v = kernel[((o * cin + c) * kh + ty) * kw + tx];
                            }
                        }
                    }
                }
                let data = TensorData::new(matrix, [k, cout]);
                pixels.push(Param::from_tensor(Tensor::from_data(data, &device)));
            }
        }
        Some(DenseConv {
            pixels,
            height: ho,
            width: wo,
        })
    }

    fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        let x = x.flatten::<2>(1, 3);
        let pixel = |m: &Param<Tensor<2>>| {
            x.clone()
                .matmul(m.val())
                .unsqueeze_dim::<3>(2)
                .unsqueeze_dim::<4>(3)
        };
        let rows: Vec<Tensor<4>> = self
            .pixels
            .chunks(self.width)
            .map(|row| Tensor::cat(row.iter().map(pixel).collect(), 3))
            .collect();
        Tensor::cat(rows, 2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::NetShape;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::{Device, Distribution};

    fn max_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
        assert_eq!(a.dims(), b.dims());
        let (a, b): (Vec<f32>, Vec<f32>) = (
            a.into_data().try_to_vec().unwrap(),
            b.into_data().try_to_vec().unwrap(),
        );
        a.iter()
            .zip(&b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f32::max)
    }

    /// The matrices compute the convolution itself on maps of every shape
    /// the network meets and some it does not (synthetic weights and
    /// inputs): 1-px-high rows, a 2-px-high input under stride 2, a 2x2
    /// output (two rows of products), a 1x1 kernel under stride 2, a 5x5
    /// kernel.
    #[test]
    fn dense_form_is_the_convolution() {
        let device = Device::flex();
        device.seed(11);
        for (cin, cout, k, stride, hw) in [
            (3, 5, 3, 1, [1, 3]),
            (3, 4, 3, 2, [1, 3]),
            (2, 3, 3, 2, [2, 5]),
            (2, 3, 3, 1, [2, 2]),
            (4, 2, 1, 2, [1, 3]),
            (2, 2, 5, 1, [3, 1]),
        ] {
            let p = k / 2;
            let conv = Conv2dConfig::new([cin, cout], [k, k])
                .with_stride([stride, stride])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .with_bias(false)
                .init(&device);
            let geometry = Taps::of(&conv, hw).unwrap();
            let dense = DenseConv::new(&conv, hw, &geometry).unwrap();
            let x = Tensor::<4>::random(
                [3, cin, hw[0], hw[1]],
                Distribution::Normal(0.0, 1.0),
                &device,
            );
            let d = max_diff(dense.apply(x.clone()), conv.forward(x));
            assert!(d < 1e-5, "k{k} s{stride} on {hw:?}: {d}");
        }
    }

    /// The inference form of the eye network computes what the trained one
    /// does (synthetic weights and input), with the seven 3x3 layers of its
    /// 1-px-high stages dense and the rest as trained; the face network's
    /// maps are all too large to change.
    #[test]
    fn inference_form_is_the_trained_network() {
        let device = Device::flex();
        device.seed(5);
        let shape = |channels, outputs| NetShape {
            channels,
            outputs,
            width: 4,
        };
        let eye = ResNet18::new(shape(1, 1), &device);
        let x = Tensor::<4>::random([6, 1, 16, 40], Distribution::Uniform(0.0, 1.0), &device);
        let fast = for_inference(&eye, [16, 40]);
        let dense = fast
            .convs()
            .iter()
            .filter(|c| matches!(c, InferenceConv::Dense(_)))
            .count();
        assert_eq!(dense, 7);
        let d = max_diff(fast.forward(x.clone()), eye.forward(x));
        assert!(d < 1e-5, "{d}");
        let face = for_inference(&ResNet18::new(shape(3, 2), &device), [128, 128]);
        assert!(face
            .convs()
            .iter()
            .all(|c| matches!(c, InferenceConv::Grid(_))));
    }
}
