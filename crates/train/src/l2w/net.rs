//! The landmarks-to-weights network (paper §3.4, Fig. 3) and its two
//! ablation variants (§4.3.4), built from a grouping table.
//!
//! Input `[n, 68, 2]` aligned landmarks in template pixels; the network
//! first maps them to their offsets from the template, `u = (p - t) / 4`
//! (see `l2w::NORMALISATION`).
//!
//! - **Full** (the paper's): per region, the region's points as a
//!   2-channel sequence (x, y) along the region's point order, two 1-D
//!   convolutions (kernel 3, padding 1) and a linear layer to the region's
//!   hidden vector; per group, the concatenated hidden vectors of its regions
//!   through a group MLP; per target, a two-layer head on its region's or
//!   group's vector, ending in a sigmoid.
//! - **Conv**: the same region convolutions, their vectors concatenated and
//!   one MLP for every target.
//! - **None**: one MLP over all the points the regions use.
//!
//! Leaky ReLU (slope 0.01) and Glorot-uniform weights as §4.2, zero
//! biases (see `glorot_conv` for the convolutions). The last
//! layer's bias starts at -3 (sigmoid 0.05): most weights of a sample are 0.
//!
//! Everything is built from operations burn-onnx 0.22 lowers: a region's
//! points are picked by a matrix product with a constant 0/1 selection
//! matrix (it has no Transpose, and slicing the batch axis would fix the
//! batch size), reshapes that split or merge a non-batch axis are avoided
//! (the exporter cannot tell which axis is the batch's), the heads of one
//! source are one linear layer, a per-unit weight and a constant block-sum
//! matrix, and the outputs are put into the character's order by a
//! constant permutation matrix.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{Initializer, Linear, LinearConfig, PaddingConfig1d};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::net::{act, glorot};
use facereel_face::align::Template;
use facereel_l2w::grouping::{Grouping, Source};
use facereel_l2w::{Variant, SCALE};

/// Layer sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// Channels of the region convolutions.
    pub conv: usize,
    /// A region's hidden vector.
    pub region: usize,
    /// A group's hidden vector.
    pub group: usize,
    /// Hidden units of each target's head.
    pub head: usize,
    /// Hidden units of the Conv and None variants' MLPs.
    pub mlp: usize,
}

impl Default for Dims {
    fn default() -> Self {
        Dims {
            conv: 8,
            region: 32,
            group: 48,
            head: 8,
            mlp: 128,
        }
    }
}

const LAST_BIAS: f64 = -3.0;

/// A constant (never trained) matrix.
fn constant(rows: usize, cols: usize, v: Vec<f32>, device: &Device) -> Param<Tensor<2>> {
    Param::from_tensor(Tensor::from_data(TensorData::new(v, [rows, cols]), device))
        .set_require_grad(false)
}

/// `[136, 2p]`: flat landmarks (x0, y0, x1, ...) to a region's x's, then its y's.
fn selection(points: &[usize], device: &Device) -> Param<Tensor<2>> {
    let p = points.len();
    let mut v = vec![0f32; 136 * 2 * p];
    for (j, &i) in points.iter().enumerate() {
        v[(2 * i) * 2 * p + j] = 1.0;
        v[(2 * i + 1) * 2 * p + p + j] = 1.0;
    }
    constant(136, 2 * p, v, device)
}

/// `[136, p]`: flat landmarks to one coordinate (`c`: 0 x, 1 y) of a region's points.
fn coordinate(points: &[usize], c: usize, device: &Device) -> Param<Tensor<2>> {
    let p = points.len();
    let mut v = vec![0f32; 136 * p];
    for (j, &i) in points.iter().enumerate() {
        v[(2 * i + c) * p + j] = 1.0;
    }
    constant(136, p, v, device)
}

fn linear(i: usize, o: usize, device: &Device) -> Linear {
    LinearConfig::new(i, o)
        .with_initializer(glorot())
        .init(device)
}

/// A linear layer whose bias starts at [`LAST_BIAS`].
fn last_linear(i: usize, o: usize, device: &Device) -> Linear {
    LinearConfig::new(i, o)
        .with_initializer(glorot())
        .with_bias(false)
        .init(device)
}

fn bias(n: usize, device: &Device) -> Param<Tensor<2>> {
    Initializer::Constant { value: LAST_BIAS }.init([1, n], device)
}

/// A convolution with Glorot-uniform weights and a zero bias. burn 0.22's
/// Conv1d asks its initializer for the bias with no fan-out, which Glorot
/// needs (it panics), so the layer is made without a bias and given one.
fn glorot_conv(config: Conv1dConfig, device: &Device) -> Conv1d {
    let cout = config.channels_out;
    let mut c = config
        .with_initializer(glorot())
        .with_bias(false)
        .init(device);
    c.bias = Some(Initializer::Zeros.init([cout], device));
    c
}

fn conv(cin: usize, cout: usize, device: &Device) -> Conv1d {
    glorot_conv(
        Conv1dConfig::new(cin, cout, 3).with_padding(PaddingConfig1d::Explicit(1, 1)),
        device,
    )
}

/// A region's encoder. The last layer is a linear layer over the whole
/// `[conv, points]` feature map, written as a convolution whose kernel
/// spans the region (burn-onnx cannot tell a flatten's batch axis apart).
#[derive(Module, Debug)]
pub(crate) struct RegionConv {
    select_x: Param<Tensor<2>>,
    select_y: Param<Tensor<2>>,
    conv1: Conv1d,
    conv2: Conv1d,
    fc: Conv1d,
}

impl RegionConv {
    fn new(points: &[usize], d: &Dims, device: &Device) -> RegionConv {
        RegionConv {
            select_x: coordinate(points, 0, device),
            select_y: coordinate(points, 1, device),
            conv1: conv(2, d.conv, device),
            conv2: conv(d.conv, d.conv, device),
            fc: glorot_conv(Conv1dConfig::new(d.conv, d.region, points.len()), device),
        }
    }

    /// `[n, 136]` normalised -> `[n, region]`.
    fn forward(&self, u: Tensor<2>) -> Tensor<2> {
        let xs = u.clone().matmul(self.select_x.val()).unsqueeze_dim::<3>(1);
        let ys = u.matmul(self.select_y.val()).unsqueeze_dim::<3>(1);
        let h = act(self.conv1.forward(Tensor::cat(vec![xs, ys], 1)));
        let h = act(self.conv2.forward(h));
        act(self.fc.forward(h).squeeze_dim::<2>(2))
    }
}

/// The heads of the targets that read one source: per target, a hidden
/// layer of `head` units and one output. The hidden layers are one linear
/// layer of `k * head` units (exactly `k` separate ones side by side); each
/// target's output is its own weighted sum of its own units.
#[derive(Module, Debug)]
pub(crate) struct Heads {
    fc: Linear,
    /// `[1, k * head]`: each unit's weight in its own target's output.
    out: Param<Tensor<2>>,
    /// `[k * head, k]`, constant: sums each target's own units.
    blocks: Param<Tensor<2>>,
    bias: Param<Tensor<2>>,
}

impl Heads {
    fn new(input: usize, k: usize, head: usize, device: &Device) -> Heads {
        let mut b = vec![0f32; k * head * k];
        for j in 0..k * head {
            b[j * k + j / head] = 1.0;
        }
        Heads {
            fc: linear(input, k * head, device),
            out: glorot().init_with([1, k * head], Some(head), Some(1), device),
            blocks: constant(k * head, k, b, device),
            bias: bias(k, device),
        }
    }

    /// `[n, input]` -> logits `[n, k]`.
    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let h = act(self.fc.forward(x));
        (h * self.out.val()).matmul(self.blocks.val()) + self.bias.val()
    }
}

/// Hidden layers and a last linear layer to logits.
#[derive(Module, Debug)]
pub(crate) struct Mlp {
    hidden: Vec<Linear>,
    out: Linear,
    bias: Param<Tensor<2>>,
}

impl Mlp {
    fn new(input: usize, hidden: usize, layers: usize, outputs: usize, device: &Device) -> Mlp {
        let mut h = Vec::new();
        let mut i = input;
        for _ in 0..layers {
            h.push(linear(i, hidden, device));
            i = hidden;
        }
        Mlp {
            hidden: h,
            out: last_linear(i, outputs, device),
            bias: bias(outputs, device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let mut x = x;
        for l in &self.hidden {
            x = act(l.forward(x));
        }
        self.out.forward(x) + self.bias.val()
    }
}

/// A group's layer: its regions' features, concatenated, through one
/// fully connected layer.
#[derive(Module, Debug)]
pub(crate) struct GroupMlp {
    fc: Linear,
    #[module(skip)]
    regions: Vec<usize>,
}

/// The landmarks-to-weights network of one variant (paper Fig. 3).
#[derive(Module, Debug)]
pub struct L2wNet {
    /// `[1, 136]`, constant: the template's points, flat.
    template: Param<Tensor<2>>,
    regions: Vec<RegionConv>,
    groups: Vec<GroupMlp>,
    /// Full: one per source that feeds a target, in [`L2wNet::sources`] order.
    heads: Vec<Heads>,
    /// Full: `[targets, targets]`, source order to the character's order.
    perm: Option<Param<Tensor<2>>>,
    /// Conv and None.
    mlp: Option<Mlp>,
    /// None: `[136, 2 * used points]`.
    select_all: Option<Param<Tensor<2>>>,
    #[module(skip)]
    sources: Vec<Source>,
    #[module(skip)]
    targets: usize,
}

impl L2wNet {
    /// The network for targets whose sources (in the character's order)
    /// `grouping` gave.
    pub fn new(
        variant: Variant,
        grouping: &Grouping,
        target_sources: &[Source],
        dims: &Dims,
        device: &Device,
    ) -> L2wNet {
        let t = target_sources.len();
        let region_convs = || {
            grouping
                .regions
                .iter()
                .map(|r| RegionConv::new(&r.points, dims, device))
                .collect::<Vec<_>>()
        };
        // The template ships inside the crate: it cannot be missing.
        let tpl: Vec<f32> = Template::default_template()
            .map(|t| t.points().iter().flat_map(|p| p.0).collect())
            .unwrap_or_else(|_| vec![64.0; 136]);
        let empty = L2wNet {
            template: constant(1, 136, tpl, device),
            regions: Vec::new(),
            groups: Vec::new(),
            heads: Vec::new(),
            perm: None,
            mlp: None,
            select_all: None,
            sources: Vec::new(),
            targets: t,
        };
        match variant {
            Variant::None => {
                let used = grouping.used_points();
                L2wNet {
                    mlp: Some(Mlp::new(2 * used.len(), dims.mlp, 2, t, device)),
                    select_all: Some(selection(&used, device)),
                    ..empty
                }
            }
            Variant::Conv => L2wNet {
                regions: region_convs(),
                mlp: Some(Mlp::new(
                    dims.region * grouping.regions.len(),
                    dims.mlp,
                    1,
                    t,
                    device,
                )),
                ..empty
            },
            Variant::Full => {
                let groups = grouping
                    .groups
                    .iter()
                    .map(|g| GroupMlp {
                        fc: linear(dims.region * g.regions.len(), dims.group, device),
                        regions: g.regions.clone(),
                    })
                    .collect();
                let mut sources: Vec<Source> = target_sources.to_vec();
                sources.sort_unstable();
                sources.dedup();
                let mut heads = Vec::new();
                let mut order = Vec::new();
                for s in &sources {
                    let mine: Vec<usize> = (0..t).filter(|&i| target_sources[i] == *s).collect();
                    let input = match s {
                        Source::Region(_) => dims.region,
                        Source::Group(_) => dims.group,
                    };
                    heads.push(Heads::new(input, mine.len(), dims.head, device));
                    order.extend(mine);
                }
                // Column j of the concatenated logits is target order[j].
                let mut p = vec![0f32; t * t];
                for (j, &target) in order.iter().enumerate() {
                    p[j * t + target] = 1.0;
                }
                L2wNet {
                    regions: region_convs(),
                    groups,
                    heads,
                    perm: Some(constant(t, t, p, device)),
                    sources,
                    ..empty
                }
            }
        }
    }

    /// How many weights it outputs.
    pub fn targets(&self) -> usize {
        self.targets
    }

    /// `[n, 68, 2]` template pixels -> `[n, targets]` weights in (0, 1).
    pub fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let n = x.dims()[0];
        let u = (x.reshape([n, 136]) - self.template.val()).div_scalar(SCALE);
        if let (Some(sel), Some(mlp)) = (&self.select_all, &self.mlp) {
            return sigmoid(mlp.forward(u.matmul(sel.val())));
        }
        let hidden: Vec<Tensor<2>> = self.regions.iter().map(|r| r.forward(u.clone())).collect();
        if let Some(mlp) = &self.mlp {
            return sigmoid(mlp.forward(Tensor::cat(hidden, 1)));
        }
        let groups: Vec<Tensor<2>> = self
            .groups
            .iter()
            .map(|g| {
                let parts = g.regions.iter().map(|&r| hidden[r].clone()).collect();
                act(g.fc.forward(Tensor::cat(parts, 1)))
            })
            .collect();
        let logits: Vec<Tensor<2>> = self
            .sources
            .iter()
            .zip(&self.heads)
            .map(|(s, h)| {
                h.forward(match s {
                    Source::Region(r) => hidden[*r].clone(),
                    Source::Group(g) => groups[*g].clone(),
                })
            })
            .collect();
        let perm = match &self.perm {
            Some(p) => p.val(),
            None => unreachable!("a Full network always has its permutation"),
        };
        sigmoid(Tensor::cat(logits, 1).matmul(perm))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use facereel_character::Character;

    #[test]
    fn convolutions_start_glorot_uniform_with_zero_bias() {
        let device = Device::flex();
        device.seed(3);
        let (cin, cout) = (32, 64);
        let c = conv(cin, cout, &device);
        let w: Vec<f32> = c.weight.val().into_data().try_to_vec::<f32>().unwrap();
        let bound = (6.0 / ((cin + cout) * 3) as f32).sqrt();
        let max = w.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(
            max <= bound && max > 0.9 * bound,
            "max {max}, bound {bound}"
        );
        // Uniform on [-b, b]: standard deviation b / sqrt(3).
        let sd = (w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32).sqrt();
        assert!((sd - bound / 3f32.sqrt()).abs() < 0.05 * bound, "sd {sd}");
        let b: Vec<f32> = c
            .bias
            .as_ref()
            .unwrap()
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(b, vec![0.0; cout]);
    }

    #[test]
    fn every_variant_gives_one_weight_per_target_in_the_characters_order() {
        let device = Device::flex();
        device.seed(1);
        let g = Grouping::default_grouping().unwrap();
        let c = Character::default_character().unwrap();
        let src = g.resolve(&c.names()).unwrap();
        let x = Tensor::<3>::from_data(
            TensorData::new(
                (0..3 * 136)
                    .map(|i| 30.0 + (i % 70) as f32)
                    .collect::<Vec<_>>(),
                [3, 68, 2],
            ),
            &device,
        );
        for v in Variant::ALL {
            let net = L2wNet::new(v, &g, &src, &Dims::default(), &device);
            let y = net.forward(x.clone());
            assert_eq!(y.dims(), [3, 66], "{v}");
            let w: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
            // A sigmoid's range; with random weights an output may round to
            // exactly 0 or 1 in f32.
            assert!(w.iter().all(|p| (0.0..=1.0).contains(p)), "{v}");
        }
        // The permutation puts each head's output at its target: a head's
        // bias moves only its own target's output.
        let mut net = L2wNet::new(Variant::Full, &g, &src, &Dims::default(), &device);
        let before: Vec<f32> = net.forward(x.clone()).into_data().try_to_vec().unwrap();
        let eye = g.regions.iter().position(|r| r.name == "eye_left").unwrap();
        let hi = net
            .sources
            .iter()
            .position(|s| *s == Source::Region(eye))
            .unwrap();
        let b = net.heads[hi].bias.val().add_scalar(5.0);
        net.heads[hi].bias = Param::from_tensor(b);
        let after: Vec<f32> = net.forward(x).into_data().try_to_vec().unwrap();
        for (i, name) in c.names().iter().enumerate() {
            let moved = (after[i] - before[i]).abs() > 1e-3;
            assert_eq!(
                moved,
                src[i] == Source::Region(eye),
                "{name}: {} -> {}",
                before[i],
                after[i]
            );
        }
    }
}
