//! The classifier network of §4.2: a ResNet-18 (four stages of two
//! BasicBlocks, 64-128-256-512 channels, batch norm), Leaky ReLU (slope
//! 0.01) after every convolution and in the fully connected head, a sigmoid
//! at the end, Glorot-uniform (Xavier) initial weights.
//!
//! `width` scales every stage's channels (64 is ResNet-18; the tests use 8 so
//! that training in a test takes seconds). The blink network sees one eye
//! (1x16x40) and gives that eye's closure; [`BlinkPair`] runs it over the
//! subject's left eye and mirrored right eye of a frame and gives
//! `[blink_left, blink_right]`, which is what the exported ONNX model does.
//!
//! The network is generic over how a convolution runs ([`Convolution`]):
//! trained and checkpointed with burn's `Conv2d` ([`ResNet18`]), exported
//! with the forms of `train::inference`, which `ResNet::map_convs` builds
//! from the trained weights.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{AdaptiveAvgPool2d, AdaptiveAvgPool2dConfig, MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Initializer, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::{leaky_relu, relu, sigmoid};
use burn::tensor::{Device, Tensor};

use super::conv::{conv2d_train, ConvGeometry};
use super::norm::norm_train;
use super::norm_pool::norm_pool_train;
use super::pool::{max_pool_train, PoolGeometry};

/// The slope of the Leaky ReLUs (§4.2).
pub(crate) const LEAKY_SLOPE: f64 = 0.01;

pub(crate) fn glorot() -> Initializer {
    Initializer::XavierUniform { gain: 1.0 }
}

/// Leaky ReLU. burn-onnx 0.22 cannot lower burn's LeakyRelu operation, so
/// on any device other than the flex CPU one (the exporter's capture device)
/// the same function is built from Relu: `0.99 relu(x) + 0.01 x`.
pub(crate) fn act<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let d = x.device();
    if d.is_autodiff() || d == Device::flex() {
        leaky_relu(x, LEAKY_SLOPE)
    } else {
        relu(x.clone()).mul_scalar(1.0 - LEAKY_SLOPE) + x.mul_scalar(LEAKY_SLOPE)
    }
}

/// A convolution of the network. While training (on the flex autodiff
/// device) it runs as [`conv2d_train`], whose input gradient is batched;
/// elsewhere (evaluation, ONNX export) as burn's `Conv2d`. Both compute the
/// same function of the same weights.
fn conv_forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let batched = x.device() == Device::flex().autodiff()
        && conv.bias.is_none()
        && conv.groups == 1
        && conv.dilation == [1, 1]
        && conv.stride[0] == conv.stride[1]
        && conv.kernel_size[0] == conv.kernel_size[1];
    match conv.padding {
        PaddingConfig2d::Explicit(a, b, c, d) if batched && a == b && b == c && c == d => {
            conv2d_train(
                x,
                conv.weight.val(),
                ConvGeometry {
                    stride: conv.stride[0],
                    padding: a,
                },
            )
        }
        _ => conv.forward(x),
    }
}

/// How a layer of the network convolves: given `[n, c, h, w]`, the next
/// feature map.
pub trait Convolution {
    /// The layer's output for `x`.
    fn apply(&self, x: Tensor<4>) -> Tensor<4>;
}

impl Convolution for Conv2d {
    fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        conv_forward(self, x)
    }
}

/// `[h, w]` of what `conv` makes of an `input`-sized map (the network's
/// convolutions pad every side alike).
pub(crate) fn conv_output(conv: &Conv2d, input: [usize; 2]) -> [usize; 2] {
    let pad = match conv.padding {
        PaddingConfig2d::Explicit(p, ..) => p,
        _ => 0,
    };
    std::array::from_fn(|i| (input[i] + 2 * pad - conv.kernel_size[i]) / conv.stride[i] + 1)
}

/// Batch norm, then `residual` added, then Leaky ReLU where `activate`.
/// While training (on the flex autodiff device) the three run fused as
/// [`norm_train`], and the running statistics are updated as burn's
/// `BatchNorm` updates them; elsewhere as burn's modules and operations.
fn norm(bn: &BatchNorm, x: Tensor<4>, residual: Option<Tensor<4>>, activate: bool) -> Tensor<4> {
    let device = x.device();
    if device != Device::flex().autodiff() || !bn.training.is_enabled() {
        let z = bn.forward(x);
        let z = match residual {
            Some(r) => z + r,
            None => z,
        };
        return if activate { act(z) } else { z };
    }
    let slope = if activate { LEAKY_SLOPE } else { 1.0 };
    let out = norm_train(
        x,
        bn.gamma.val(),
        bn.beta.val(),
        residual,
        bn.epsilon,
        slope,
    );
    update_running(bn, out.mean, out.variance, &device);
    out.output
}

/// The batch's statistics blended into `bn`'s running ones, as burn's
/// `BatchNorm` blends them.
fn update_running(bn: &BatchNorm, mean: Tensor<1>, variance: Tensor<1>, device: &Device) {
    let m = bn.momentum;
    let blend = |running: Tensor<1>, batch: Tensor<1>| {
        running
            .to_device(device)
            .mul_scalar(1.0 - m)
            .add(batch.detach().mul_scalar(m))
            .detach()
    };
    // burn keeps one pending update per thread and averages them when a
    // thread that has one reads the value; a training step may run on any
    // of rayon's threads (`fit::step`), so each update is folded in on its
    // own thread at once: the statistics do not depend on the threads.
    for (running, batch) in [(&bn.running_mean, mean), (&bn.running_var, variance)] {
        running.update(blend(running.value_sync(), batch));
        running.value_sync();
    }
}

/// Batch norm, Leaky ReLU and the max-pool, the stem's end: while training
/// (on the flex autodiff device) fused as [`norm_pool_train`], elsewhere as
/// [`norm`] then [`pool_forward`].
fn norm_pool(bn: &BatchNorm, x: Tensor<4>, pool: &MaxPool2d) -> Tensor<4> {
    let device = x.device();
    match train_pool(pool, &x) {
        Some(g) if bn.training.is_enabled() => {
            let (gamma, beta) = (bn.gamma.val(), bn.beta.val());
            let out = norm_pool_train(x, gamma, beta, bn.epsilon, LEAKY_SLOPE, g);
            update_running(bn, out.mean, out.variance, &device);
            out.output
        }
        _ => pool_forward(pool, norm(bn, x, None, true)),
    }
}

/// The max-pool of the network: while training (on the flex autodiff
/// device) as [`max_pool_train`], elsewhere as burn's `MaxPool2d`.
fn pool_forward(pool: &MaxPool2d, x: Tensor<4>) -> Tensor<4> {
    match train_pool(pool, &x) {
        Some(g) => max_pool_train(x, g),
        None => pool.forward(x),
    }
}

/// The geometry of `pool` where the training kernels take it: on the
/// flex autodiff device, square, undilated, with equal padding on every
/// side smaller than the window.
fn train_pool(pool: &MaxPool2d, x: &Tensor<4>) -> Option<PoolGeometry> {
    let [k, stride] = [pool.kernel_size[0], pool.stride[0]];
    let fits = x.device() == Device::flex().autodiff()
        && pool.kernel_size == [k, k]
        && pool.stride == [stride, stride]
        && pool.dilation == [1, 1]
        && !pool.ceil_mode;
    match pool.padding {
        PaddingConfig2d::Explicit(a, b, c, d) if fits && a == b && b == c && c == d && a < k => {
            Some(PoolGeometry {
                kernel: k,
                stride,
                padding: a,
            })
        }
        _ => None,
    }
}

fn conv(cin: usize, cout: usize, k: usize, stride: usize, device: &Device) -> Conv2d {
    let p = k / 2;
    Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .with_bias(false)
        .with_initializer(glorot())
        .init(device)
}

/// The 1x1 convolution and batch norm that match a block's shortcut to its
/// output when the block changes size.
#[derive(Module, Debug)]
pub(crate) struct Downsample<C> {
    conv: C,
    bn: BatchNorm,
}

/// ResNet's basic block: two 3x3 convolutions with batch norm, and the
/// shortcut added before the last activation.
#[derive(Module, Debug)]
pub(crate) struct BasicBlock<C> {
    conv1: C,
    bn1: BatchNorm,
    conv2: C,
    bn2: BatchNorm,
    downsample: Option<Downsample<C>>,
}

impl BasicBlock<Conv2d> {
    fn new(cin: usize, cout: usize, stride: usize, device: &Device) -> Self {
        BasicBlock {
            conv1: conv(cin, cout, 3, stride, device),
            bn1: BatchNormConfig::new(cout).init(device),
            conv2: conv(cout, cout, 3, 1, device),
            bn2: BatchNormConfig::new(cout).init(device),
            downsample: (cin != cout || stride != 1).then(|| Downsample {
                conv: conv(cin, cout, 1, stride, device),
                bn: BatchNormConfig::new(cout).init(device),
            }),
        }
    }
}

impl<C: Convolution> BasicBlock<C> {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(d) => norm(&d.bn, d.conv.apply(x.clone()), None, false),
            None => x.clone(),
        };
        let out = norm(&self.bn1, self.conv1.apply(x), None, true);
        norm(&self.bn2, self.conv2.apply(out), Some(identity), true)
    }
}

/// What the network is built for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NetShape {
    /// Input channels (1 for an eye, 3 for a face).
    pub channels: usize,
    /// Outputs (2).
    pub outputs: usize,
    /// Channels of the first stage (64 = ResNet-18).
    pub width: usize,
}

/// ResNet-18 (paper §4.2) with a two-layer head, generic over how its
/// convolutions run (`Conv2d` as trained, `InferenceConv` for export).
#[derive(Module, Debug)]
pub struct ResNet<C> {
    conv1: C,
    bn1: BatchNorm,
    maxpool: MaxPool2d,
    blocks: Vec<BasicBlock<C>>,
    avgpool: AdaptiveAvgPool2d,
    fc1: Linear,
    fc2: Linear,
}

/// The network as trained and checkpointed.
pub type ResNet18 = ResNet<Conv2d>;

impl ResNet18 {
    /// A network of `shape` with fresh weights.
    pub fn new(shape: NetShape, device: &Device) -> ResNet18 {
        let w = shape.width.max(1);
        let stages = [w, 2 * w, 4 * w, 8 * w];
        let mut blocks = Vec::new();
        let mut cin = w;
        for (i, &c) in stages.iter().enumerate() {
            let stride = if i == 0 { 1 } else { 2 };
            blocks.push(BasicBlock::new(cin, c, stride, device));
            blocks.push(BasicBlock::new(c, c, 1, device));
            cin = c;
        }
        let hidden = (8 * w / 4).max(8);
        ResNet18 {
            conv1: conv(shape.channels, w, 7, 2, device),
            bn1: BatchNormConfig::new(w).init(device),
            maxpool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            blocks,
            avgpool: AdaptiveAvgPool2dConfig::new([1, 1]).init(),
            fc1: LinearConfig::new(8 * w, hidden)
                .with_initializer(glorot())
                .init(device),
            fc2: LinearConfig::new(hidden, shape.outputs)
                .with_initializer(glorot())
                .init(device),
        }
    }

    /// The same network, its other layers cloned, with every convolution
    /// made over by `f`, which is given the convolution and the `[h, w]` of
    /// its input when the network's input is `input`.
    pub(crate) fn map_convs<D>(
        &self,
        input: [usize; 2],
        mut f: impl FnMut(&Conv2d, [usize; 2]) -> D,
    ) -> ResNet<D> {
        let stem = conv_output(&self.conv1, input);
        let [k, s, p] = [
            self.maxpool.kernel_size[0],
            self.maxpool.stride[0],
            match self.maxpool.padding {
                PaddingConfig2d::Explicit(p, ..) => p,
                _ => 0,
            },
        ];
        let mut hw = stem.map(|d| (d + 2 * p - k) / s + 1);
        let mut blocks = Vec::with_capacity(self.blocks.len());
        for b in &self.blocks {
            let mid = conv_output(&b.conv1, hw);
            blocks.push(BasicBlock {
                conv1: f(&b.conv1, hw),
                bn1: b.bn1.clone(),
                conv2: f(&b.conv2, mid),
                bn2: b.bn2.clone(),
                downsample: b.downsample.as_ref().map(|d| Downsample {
                    conv: f(&d.conv, hw),
                    bn: d.bn.clone(),
                }),
            });
            hw = conv_output(&b.conv2, mid);
        }
        ResNet {
            conv1: f(&self.conv1, input),
            bn1: self.bn1.clone(),
            maxpool: self.maxpool.clone(),
            blocks,
            avgpool: self.avgpool.clone(),
            fc1: self.fc1.clone(),
            fc2: self.fc2.clone(),
        }
    }
}

impl<C> ResNet<C> {
    /// Every convolution, stem first, each block's in turn (its first,
    /// second, then the downsample).
    pub fn convs(&self) -> Vec<&C> {
        let mut all = vec![&self.conv1];
        for b in &self.blocks {
            all.extend([&b.conv1, &b.conv2]);
            all.extend(b.downsample.as_ref().map(|d| &d.conv));
        }
        all
    }
}

impl<C: Convolution> ResNet<C> {
    /// `[n, channels, h, w]` in [0, 1] -> `[n, outputs]` in (0, 1).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = norm_pool(&self.bn1, self.conv1.apply(x), &self.maxpool);
        for b in &self.blocks {
            x = b.forward(x);
        }
        let x = self.avgpool.forward(x).flatten::<2>(1, 3);
        sigmoid(self.fc2.forward(act(self.fc1.forward(x))))
    }
}

/// The exported blink model: `[n, 2, 16, 40]` (the subject's left eye, then
/// the right eye mirrored) -> `[n, 2]` (`blink_left`, `blink_right`). One
/// eye network serves both eyes, so the pair is folded into the batch.
#[derive(Module, Debug)]
pub struct BlinkPair<C = Conv2d> {
    /// The one-eye network.
    pub eye: ResNet<C>,
}

impl<C: Convolution> BlinkPair<C> {
    /// `[n, 2, 16, 40]` eye pairs in, `[n, 2]` (`blink_left`, `blink_right`) out.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let [n, _, h, w] = x.dims();
        // Two steps, so that ONNX export can tell every dimension's origin
        // (one reshape to [2n, 1, h, w] leaves two of them ambiguous).
        let eyes = x.reshape([n * 2, h, w]).unsqueeze_dim::<4>(1);
        self.eye.forward(eyes).reshape([n, 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fused training batch norm moves the running statistics as burn's
    /// BatchNorm does (synthetic tensors), and evaluation then reads them.
    #[test]
    fn fused_norm_updates_running_statistics_like_burn() {
        use burn::tensor::Distribution;
        let device = Device::flex().autodiff();
        device.seed(9);
        // Two modules, not a clone: clones share their running state.
        let ours = BatchNormConfig::new(3).init(&device);
        let theirs = BatchNormConfig::new(3).init(&device);
        for _ in 0..3 {
            let x = Tensor::<4>::random([4, 3, 5, 6], Distribution::Normal(2.0, 3.0), &device);
            norm(&ours, x.clone(), None, true);
            theirs.forward(x);
        }
        let flat = |t: Tensor<1>| -> Vec<f32> { t.into_data().try_into_vec().unwrap() };
        for (a, b) in [
            (
                ours.running_mean.value_sync(),
                theirs.running_mean.value_sync(),
            ),
            (
                ours.running_var.value_sync(),
                theirs.running_var.value_sync(),
            ),
        ] {
            let (a, b) = (flat(a), flat(b));
            assert!(
                a.iter().zip(&b).all(|(p, q)| (p - q).abs() < 1e-5),
                "{a:?} vs {b:?}"
            );
            assert!(
                a.iter().all(|v| (v - 1.0).abs() > 0.05 && v.abs() > 0.05),
                "not moved: {a:?}"
            );
        }
    }

    /// The running statistics do not depend on the threads that train
    /// (synthetic tensors): steps each on a thread of its own, as
    /// `fit::step` runs steps on any of rayon's threads, move them as
    /// steps on one thread do.
    #[test]
    fn running_statistics_do_not_depend_on_the_thread() {
        use burn::tensor::Distribution;
        let device = Device::flex().autodiff();
        device.seed(4);
        let xs: Vec<Tensor<4>> = (0..4)
            .map(|_| Tensor::random([4, 3, 5, 6], Distribution::Normal(1.0, 2.0), &device))
            .collect();
        let one = BatchNormConfig::new(3).init(&device);
        let spread = BatchNormConfig::new(3).init(&device);
        for x in &xs {
            norm(&one, x.clone(), None, true);
            std::thread::scope(|s| {
                s.spawn(|| norm(&spread, x.clone(), None, true));
            });
        }
        let flat = |t: Tensor<1>| -> Vec<f32> { t.into_data().try_into_vec().unwrap() };
        for (a, b) in [
            (one.running_mean.value(), spread.running_mean.value()),
            (one.running_var.value(), spread.running_var.value()),
        ] {
            assert_eq!(flat(a), flat(b));
        }
    }

    /// The fused stem end (batch norm, Leaky ReLU, max-pool) gives the
    /// separate training operations' output, input, gamma and beta
    /// gradients and running statistics to the bit, through burn's
    /// autodiff (synthetic tensors).
    #[test]
    fn fused_stem_end_matches_the_separate_operations() {
        use burn::tensor::Distribution;
        let device = Device::flex().autodiff();
        device.seed(12);
        let pool = MaxPool2dConfig::new([3, 3])
            .with_strides([2, 2])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init();
        let x0 = Tensor::<4>::random([3, 4, 11, 8], Distribution::Normal(0.3, 1.5), &device);
        let gamma0 = Tensor::<1>::random([4], Distribution::Uniform(-1.0, 1.5), &device);
        let beta0 = Tensor::<1>::random([4], Distribution::Uniform(-0.5, 0.5), &device);
        let flat = |t: Tensor<1>| -> Vec<f32> { t.into_data().try_into_vec().unwrap() };
        let run = |fused: bool| {
            let x = x0.clone().detach().require_grad();
            let mut bn = BatchNormConfig::new(4).init(&device);
            bn.gamma = bn.gamma.map(|_| gamma0.clone().detach().require_grad());
            bn.beta = bn.beta.map(|_| beta0.clone().detach().require_grad());
            let y = if fused {
                norm_pool(&bn, x.clone(), &pool)
            } else {
                pool_forward(&pool, norm(&bn, x.clone(), None, true))
            };
            let weights = y.clone().detach().cos();
            let out: Vec<f32> = y.clone().into_data().try_into_vec().unwrap();
            let grads = (y * weights).sum().backward();
            let dx: Vec<f32> = x.grad(&grads).unwrap().into_data().try_into_vec().unwrap();
            let dgamma = flat(bn.gamma.val().grad(&grads).unwrap());
            let dbeta = flat(bn.beta.val().grad(&grads).unwrap());
            let running = (
                flat(bn.running_mean.value_sync()),
                flat(bn.running_var.value_sync()),
            );
            (out, dx, dgamma, dbeta, running)
        };
        let (fused, apart) = (run(true), run(false));
        assert_eq!(fused.0.len(), 3 * 4 * 6 * 4);
        assert_eq!(fused, apart);
        assert!(fused.1.iter().any(|v| *v != 0.0) && fused.2.iter().all(|v| *v != 0.0));
    }

    #[test]
    fn shapes_for_both_kinds() {
        let device = Device::flex();
        let eye = ResNet18::new(
            NetShape {
                channels: 1,
                outputs: 1,
                width: 4,
            },
            &device,
        );
        let pair = BlinkPair { eye };
        let y = pair.forward(Tensor::zeros([3, 2, 16, 40], &device));
        assert_eq!(y.dims(), [3, 2]);
        let face = ResNet18::new(
            NetShape {
                channels: 3,
                outputs: 2,
                width: 4,
            },
            &device,
        );
        let y = face.forward(Tensor::ones([2, 3, 128, 128], &device));
        assert_eq!(y.dims(), [2, 2]);
        let v: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
        assert!(v.iter().all(|p| *p > 0.0 && *p < 1.0), "{v:?}");
    }
}
