//! An int8 copy of an exported classifier, in ONNX's QDQ form, for ONNX
//! Runtime to run on its integer kernels.
//!
//! The two ResNet-18s are most of a retargeting frame's time when both
//! classifiers run (about 15 ms a face crop on one thread); ONNX Runtime's
//! u8 x s8 convolutions take about half of that. The copy is made from the
//! exported float graph:
//!
//! 1. Batch norms are folded into the convolutions before them (`W k`,
//!    `(b - mean) k + beta`, `k = gamma / sqrt(var + eps)`), so that each
//!    convolution is one integer kernel.
//! 2. Every convolution's weights become int8 per output channel,
//!    symmetric, in the reduced range -64..64: on CPUs with AVX2 and no
//!    VNNI, ONNX Runtime adds pairs of u8 x s8 products in saturating int16,
//!    and 2 x 255 x 64 fits where 2 x 255 x 127 does not (the iris model
//!    moved by up to 2 px with the full range). The bias becomes int32 at
//!    the input's scale times the weight's, as `QLinearConv` needs.
//! 3. The activations read and written by the convolutions, and by the
//!    Leaky ReLUs, residual additions and pools fed by them, become uint8,
//!    asymmetric, over the range they take on calibration crops (MinMax,
//!    widened to hold 0). A max pool keeps its input's scale, so that it
//!    runs on the uint8 values as they are.
//!
//! Each quantised tensor `t` is followed by `QuantizeLinear -> t.q` and
//! `DequantizeLinear -> t.dq`, and everything that read `t` reads `t.dq`;
//! ONNX Runtime fuses each `DequantizeLinear -> op -> QuantizeLinear` into
//! the op's integer kernel. The head (flatten, fully connected layers,
//! sigmoid) and the matrix products of the tiniest maps stay float.

use anyhow::{anyhow, bail, Context, Result};
use onnx_ir::{AttributeProto, AttributeType, GraphProto, Message, ModelProto, NodeProto};
use onnx_ir::{TensorProto, ValueInfoProto};
use std::collections::{HashMap, HashSet};

/// ONNX `TensorProto.DataType` values.
const FLOAT: i32 = 1;
const UINT8: i32 = 2;
const INT8: i32 = 3;
const INT32: i32 = 6;

/// The weights' symmetric int8 range (see the module notes).
const WEIGHT_MAX: f32 = 64.0;

/// Ops whose activations are quantised when a convolution feeds them.
const FOLLOWERS: [&str; 4] = ["LeakyRelu", "Add", "MaxPool", "GlobalAveragePool"];

/// A float model ready to calibrate and quantise: batch norms folded, and
/// the activations to quantise chosen.
pub(crate) struct Prepared {
    model: ModelProto,
    /// The activations to quantise, in graph order.
    tensors: Vec<String>,
    /// Max-pool outputs and the input whose scale they keep.
    same_scale: Vec<(String, String)>,
}

/// The float graph `bytes` with its batch norms folded and the tensors to
/// quantise chosen.
pub(crate) fn prepare(bytes: &[u8]) -> Result<Prepared> {
    let mut model =
        ModelProto::parse_from_bytes(bytes).context("the exported model is not valid ONNX")?;
    let graph = model
        .graph
        .as_mut()
        .ok_or_else(|| anyhow!("the exported model has no graph"))?;
    fold_batch_norms(graph)?;
    let (tensors, same_scale) = choose(graph);
    if tensors.is_empty() {
        bail!("the model has no convolution to quantise");
    }
    Ok(Prepared {
        model,
        tensors,
        same_scale,
    })
}

impl Prepared {
    /// The activations to calibrate, in the order [`Prepared::calibration_model`]
    /// appends them to the outputs.
    #[cfg(test)]
    pub(crate) fn tensors(&self) -> &[String] {
        &self.tensors
    }

    /// How many outputs the model had before the calibration outputs.
    pub(crate) fn outputs(&self) -> usize {
        self.model.graph.output.len()
    }

    /// The folded float model with every tensor to calibrate as an extra
    /// output, after the model's own.
    pub(crate) fn calibration_model(&self) -> Result<Vec<u8>> {
        let mut model = self.model.clone();
        let graph = model
            .graph
            .as_mut()
            .ok_or_else(|| anyhow!("the model has no graph"))?;
        let known: HashSet<String> = graph.output.iter().map(|o| o.name.clone()).collect();
        for t in &self.tensors {
            if known.contains(t) {
                bail!("tensor {t} is already an output of the model");
            }
            let mut v = ValueInfoProto::new();
            v.name = t.clone();
            v.type_.mut_or_insert_default().mut_tensor_type().elem_type = FLOAT;
            graph.output.push(v);
        }
        model
            .write_to_bytes()
            .context("cannot serialize the calibration model")
    }

    /// The QDQ model, given each tensor's `(min, max)` over the calibration
    /// crops, in the order of the calibration model's extra outputs.
    pub(crate) fn quantize(&self, ranges: &[(f32, f32)]) -> Result<Vec<u8>> {
        if ranges.len() != self.tensors.len() {
            bail!(
                "{} calibration ranges for {} tensors",
                ranges.len(),
                self.tensors.len()
            );
        }
        let mut params: HashMap<String, Affine> = HashMap::new();
        for (t, &(lo, hi)) in self.tensors.iter().zip(ranges) {
            if !(lo.is_finite() && hi.is_finite()) {
                bail!("tensor {t} took a non-finite value on the calibration crops");
            }
            params.insert(t.clone(), Affine::of_range(lo, hi));
        }
        for (out, input) in &self.same_scale {
            if let Some(&p) = params.get(input) {
                params.insert(out.clone(), p);
            }
        }
        let mut model = self.model.clone();
        let graph = model
            .graph
            .as_mut()
            .ok_or_else(|| anyhow!("the model has no graph"))?;
        rewrite(graph, &self.tensors, &params)?;
        model
            .write_to_bytes()
            .context("cannot serialize the quantised model")
    }
}

/// A uint8 quantisation: `x = (q - zero) * scale`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Affine {
    scale: f32,
    zero: u8,
}

impl Affine {
    /// The uint8 grid over `[lo, hi]` widened to hold 0, so that zero (the
    /// padding, a ReLU's floor) is exact.
    fn of_range(lo: f32, hi: f32) -> Affine {
        let (lo, hi) = (lo.min(0.0), hi.max(0.0));
        let span = hi - lo;
        if span <= f32::MIN_POSITIVE {
            return Affine {
                scale: 1.0,
                zero: 0,
            };
        }
        let scale = span / 255.0;
        let zero = (-lo / scale).round().clamp(0.0, 255.0) as u8;
        Affine { scale, zero }
    }
}

/// The float values of an initializer.
fn floats(t: &TensorProto) -> Option<Vec<f32>> {
    if t.data_type != FLOAT {
        return None;
    }
    if !t.float_data.is_empty() {
        return Some(t.float_data.clone());
    }
    if !t.raw_data.len().is_multiple_of(4) {
        return None;
    }
    Some(
        t.raw_data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
    )
}

fn tensor(name: &str, data_type: i32, dims: &[i64], raw: Vec<u8>) -> TensorProto {
    let mut t = TensorProto::new();
    t.name = name.to_string();
    t.data_type = data_type;
    t.dims = dims.to_vec();
    t.raw_data = raw.into();
    t
}

fn float_tensor(name: &str, dims: &[i64], v: &[f32]) -> TensorProto {
    tensor(
        name,
        FLOAT,
        dims,
        v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    )
}

fn node(op: &str, name: String, inputs: Vec<String>, output: String) -> NodeProto {
    let mut n = NodeProto::new();
    n.op_type = op.to_string();
    n.name = name;
    n.input = inputs;
    n.output = vec![output];
    n
}

fn with_axis(mut n: NodeProto, axis: i64) -> NodeProto {
    let mut a = AttributeProto::new();
    a.name = "axis".to_string();
    a.type_ = AttributeType::INT.into();
    a.i = axis;
    n.attribute.push(a);
    n
}

fn attr_f(n: &NodeProto, name: &str) -> Option<f32> {
    n.attribute.iter().find(|a| a.name == name).map(|a| a.f)
}

fn attr_i(n: &NodeProto, name: &str) -> Option<i64> {
    n.attribute.iter().find(|a| a.name == name).map(|a| a.i)
}

/// How many node inputs and graph outputs read each value.
fn readers(graph: &GraphProto) -> HashMap<String, usize> {
    let mut uses: HashMap<String, usize> = HashMap::new();
    for n in &graph.node {
        for i in &n.input {
            *uses.entry(i.clone()).or_default() += 1;
        }
    }
    for o in &graph.output {
        *uses.entry(o.name.clone()).or_default() += 1;
    }
    uses
}

/// Fold each `BatchNormalization` that reads a convolution's output (read
/// by nothing else, with weights no other node reads) into the convolution.
fn fold_batch_norms(graph: &mut GraphProto) -> Result<()> {
    let uses = readers(graph);
    let mut init: HashMap<String, usize> = HashMap::new();
    for (i, t) in graph.initializer.iter().enumerate() {
        init.insert(t.name.clone(), i);
    }
    let producer: HashMap<String, usize> = graph
        .node
        .iter()
        .enumerate()
        .flat_map(|(i, n)| n.output.iter().map(move |o| (o.clone(), i)))
        .collect();
    let mut removed = HashSet::new();
    for b in 0..graph.node.len() {
        let bn = &graph.node[b];
        if bn.op_type != "BatchNormalization"
            || bn.input.len() != 5
            || bn.output.len() != 1
            || attr_i(bn, "training_mode").unwrap_or(0) != 0
        {
            continue;
        }
        let Some(&c) = producer.get(&bn.input[0]) else {
            continue;
        };
        let conv = &graph.node[c];
        if conv.op_type != "Conv" || uses.get(&bn.input[0]) != Some(&1) || conv.input.len() < 2 {
            continue;
        }
        let eps = attr_f(bn, "epsilon").unwrap_or(1e-5);
        let get = |name: &str| init.get(name).and_then(|&i| floats(&graph.initializer[i]));
        let (Some(gamma), Some(beta), Some(mean), Some(var)) = (
            get(&bn.input[1]),
            get(&bn.input[2]),
            get(&bn.input[3]),
            get(&bn.input[4]),
        ) else {
            continue;
        };
        let w_name = conv.input[1].clone();
        let (Some(&wi), Some(w)) = (init.get(&w_name), get(&w_name)) else {
            continue;
        };
        let out_channels = gamma.len();
        if uses.get(&w_name) != Some(&1)
            || w.is_empty()
            || !w.len().is_multiple_of(out_channels)
            || [&beta, &mean, &var].iter().any(|v| v.len() != out_channels)
        {
            continue;
        }
        let bias = match conv.input.get(2).filter(|s| !s.is_empty()) {
            Some(name) => match get(name) {
                Some(v) if v.len() == out_channels => v,
                _ => continue,
            },
            None => vec![0.0; out_channels],
        };
        let per = w.len() / out_channels;
        let k: Vec<f32> = (0..out_channels)
            .map(|o| gamma[o] / (var[o] + eps).sqrt())
            .collect();
        let folded: Vec<f32> = w.iter().enumerate().map(|(i, &x)| x * k[i / per]).collect();
        let new_bias: Vec<f32> = (0..out_channels)
            .map(|o| (bias[o] - mean[o]) * k[o] + beta[o])
            .collect();
        let dims = graph.initializer[wi].dims.clone();
        graph.initializer[wi] = float_tensor(&w_name, &dims, &folded);
        let bias_name = format!("{}.bias", bn.output[0]);
        graph
            .initializer
            .push(float_tensor(&bias_name, &[out_channels as i64], &new_bias));
        let out = bn.output[0].clone();
        let conv = &mut graph.node[c];
        conv.input.truncate(2);
        conv.input.push(bias_name);
        conv.output = vec![out];
        removed.insert(b);
    }
    let nodes = std::mem::take(&mut graph.node);
    graph.node = nodes
        .into_iter()
        .enumerate()
        .filter(|(i, _)| !removed.contains(i))
        .map(|(_, n)| n)
        .collect();
    drop_unread_initializers(graph);
    Ok(())
}

fn drop_unread_initializers(graph: &mut GraphProto) {
    let read: HashSet<String> = graph
        .node
        .iter()
        .flat_map(|n| n.input.iter().cloned())
        .collect();
    graph.initializer.retain(|t| read.contains(&t.name));
}

/// Whether node `n` is a convolution with float weights stored in the model.
fn is_float_conv(n: &NodeProto, inits: &HashMap<&str, &TensorProto>) -> bool {
    n.op_type == "Conv"
        && n.input.len() >= 2
        && inits
            .get(n.input[1].as_str())
            .is_some_and(|t| t.data_type == FLOAT && t.dims.len() >= 3)
        && n.input
            .get(2)
            .is_none_or(|b| b.is_empty() || inits.contains_key(b.as_str()))
}

/// The activations to quantise (inputs and outputs of the quantised nodes,
/// in graph order) and the max pools' (output, input) pairs.
fn choose(graph: &GraphProto) -> (Vec<String>, Vec<(String, String)>) {
    let inits: HashMap<&str, &TensorProto> = graph
        .initializer
        .iter()
        .map(|t| (t.name.as_str(), t))
        .collect();
    // The caller reads the graph's outputs in float, as the float model gives them.
    let outputs: HashSet<&str> = graph.output.iter().map(|o| o.name.as_str()).collect();
    let mut quantised_values: HashSet<String> = HashSet::new();
    let mut order: Vec<String> = Vec::new();
    let mut same_scale = Vec::new();
    let take = |t: &str, order: &mut Vec<String>, q: &mut HashSet<String>| {
        if !outputs.contains(t) && q.insert(t.to_string()) {
            order.push(t.to_string());
        }
    };
    for n in &graph.node {
        let activations: Vec<&String> = n
            .input
            .iter()
            .filter(|i| !i.is_empty() && !inits.contains_key(i.as_str()))
            .collect();
        let quantise = if is_float_conv(n, &inits) {
            true
        } else if FOLLOWERS.contains(&n.op_type.as_str()) && n.output.len() == 1 {
            let all_activations = activations.len() == n.input.len();
            all_activations && activations.iter().any(|i| quantised_values.contains(*i))
        } else {
            false
        };
        if !quantise {
            continue;
        }
        let inputs: Vec<String> = if n.op_type == "Conv" {
            vec![n.input[0].clone()]
        } else {
            activations.iter().map(|s| s.to_string()).collect()
        };
        for i in &inputs {
            take(i, &mut order, &mut quantised_values);
        }
        take(&n.output[0], &mut order, &mut quantised_values);
        if n.op_type == "MaxPool" && quantised_values.contains(&n.output[0]) {
            same_scale.push((n.output[0].clone(), inputs[0].clone()));
        }
    }
    (order, same_scale)
}

/// Insert the Q/DQ pairs of `params` and the convolutions' int8 weights.
fn rewrite(
    graph: &mut GraphProto,
    order: &[String],
    params: &HashMap<String, Affine>,
) -> Result<()> {
    // Read from the float initializers while the new ones are made; both go
    // back into the graph at the end, and the float weights no node reads
    // any more are dropped there.
    let old = std::mem::take(&mut graph.initializer);
    let inits: HashMap<&str, &TensorProto> = old.iter().map(|t| (t.name.as_str(), t)).collect();
    let dq = |t: &str| format!("{t}.dq");
    let qdq = |t: &str, p: Affine, out: &mut Vec<NodeProto>, new_inits: &mut Vec<TensorProto>| {
        let scale = format!("{t}.scale");
        let zero = format!("{t}.zero");
        new_inits.push(float_tensor(&scale, &[], &[p.scale]));
        new_inits.push(tensor(&zero, UINT8, &[], vec![p.zero]));
        let q = format!("{t}.q");
        out.push(node(
            "QuantizeLinear",
            format!("{t}.quantize"),
            vec![t.to_string(), scale.clone(), zero.clone()],
            q.clone(),
        ));
        out.push(node(
            "DequantizeLinear",
            format!("{t}.dequantize"),
            vec![q, scale, zero],
            dq(t),
        ));
    };
    let graph_inputs: HashSet<String> = graph.input.iter().map(|v| v.name.clone()).collect();
    let mut new_inits: Vec<TensorProto> = Vec::new();
    let mut head: Vec<NodeProto> = Vec::new();
    for t in order {
        if graph_inputs.contains(t) {
            let p = params
                .get(t)
                .copied()
                .ok_or_else(|| anyhow!("no range for {t}"))?;
            qdq(t, p, &mut head, &mut new_inits);
        }
    }
    let mut body: Vec<NodeProto> = Vec::new();
    let mut weights_done: HashMap<String, Vec<f32>> = HashMap::new();
    let nodes = std::mem::take(&mut graph.node);
    for mut n in nodes {
        let conv = is_float_conv(&n, &inits) && params.contains_key(&n.input[0]);
        if conv {
            let x = params[&n.input[0]];
            let w_name = n.input[1].clone();
            let w_t = inits[w_name.as_str()];
            let w = floats(w_t).ok_or_else(|| anyhow!("weights {w_name} are not float"))?;
            let out_channels = usize::try_from(w_t.dims[0]).unwrap_or(0);
            if out_channels == 0 || !w.len().is_multiple_of(out_channels) {
                bail!("weights {w_name} have a bad shape {:?}", w_t.dims);
            }
            if !weights_done.contains_key(&w_name) {
                let (q, scales) = int8_per_channel(&w, out_channels);
                let qn = format!("{w_name}.q");
                let sn = format!("{w_name}.scale");
                let zn = format!("{w_name}.zero");
                new_inits.push(tensor(&qn, INT8, &w_t.dims, q));
                new_inits.push(float_tensor(&sn, &[out_channels as i64], &scales));
                new_inits.push(tensor(
                    &zn,
                    INT8,
                    &[out_channels as i64],
                    vec![0; out_channels],
                ));
                head.push(with_axis(
                    node(
                        "DequantizeLinear",
                        format!("{w_name}.dequantize"),
                        vec![qn, sn, zn],
                        dq(&w_name),
                    ),
                    0,
                ));
                weights_done.insert(w_name.clone(), scales);
            }
            let w_scales = &weights_done[&w_name];
            n.input[1] = dq(&w_name);
            if let Some(b_name) = n.input.get(2).filter(|b| !b.is_empty()).cloned() {
                let b = floats(inits[b_name.as_str()])
                    .ok_or_else(|| anyhow!("bias {b_name} is not float"))?;
                if b.len() != out_channels {
                    bail!(
                        "bias {b_name} has {} values for {out_channels} channels",
                        b.len()
                    );
                }
                let scales: Vec<f32> = w_scales.iter().map(|s| s * x.scale).collect();
                let q: Vec<u8> = b
                    .iter()
                    .zip(&scales)
                    .flat_map(|(v, s)| {
                        ((v / s).round().clamp(i32::MIN as f32, i32::MAX as f32) as i32)
                            .to_le_bytes()
                    })
                    .collect();
                // Named by the convolution: a bias's scale depends on its input.
                let base = format!("{}.bias", n.output[0]);
                let qn = format!("{base}.q");
                let sn = format!("{base}.scale");
                new_inits.push(tensor(&qn, INT32, &[out_channels as i64], q));
                new_inits.push(float_tensor(&sn, &[out_channels as i64], &scales));
                head.push(with_axis(
                    node(
                        "DequantizeLinear",
                        format!("{base}.dequantize"),
                        vec![qn, sn],
                        dq(&base),
                    ),
                    0,
                ));
                n.input[2] = dq(&base);
            }
        }
        for i in n.input.iter_mut() {
            if params.contains_key(i.as_str()) {
                *i = dq(i);
            }
        }
        let outs: Vec<String> = n.output.clone();
        body.push(n);
        for o in outs {
            if let Some(&p) = params.get(&o) {
                qdq(&o, p, &mut body, &mut new_inits);
            }
        }
    }
    head.extend(body);
    graph.node = head;
    graph.initializer = old;
    graph.initializer.extend(new_inits);
    drop_unread_initializers(graph);
    // Shapes inferred for the float graph name values that now differ.
    graph.value_info.clear();
    Ok(())
}

/// Symmetric int8 weights per output channel (the first axis) in
/// `-WEIGHT_MAX..=WEIGHT_MAX`, and each channel's scale.
fn int8_per_channel(w: &[f32], out_channels: usize) -> (Vec<u8>, Vec<f32>) {
    let per = w.len() / out_channels;
    let mut q = Vec::with_capacity(w.len());
    let mut scales = Vec::with_capacity(out_channels);
    for ch in w.chunks_exact(per) {
        let m = ch.iter().fold(0f32, |m, v| m.max(v.abs()));
        let s = if m > 0.0 { m / WEIGHT_MAX } else { 1.0 };
        scales.push(s);
        q.extend(
            ch.iter()
                .map(|v| ((v / s).round().clamp(-WEIGHT_MAX, WEIGHT_MAX) as i8) as u8),
        );
    }
    (q, scales)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_range_holds_zero_exactly() {
        let p = Affine::of_range(-1.0, 3.0);
        assert!((p.scale - 4.0 / 255.0).abs() < 1e-7);
        // q = zero is x = 0.
        assert_eq!(p.zero, 64);
        let p = Affine::of_range(0.5, 2.0);
        assert_eq!(p.zero, 0, "a positive range is widened down to 0");
        assert!((p.scale - 2.0 / 255.0).abs() < 1e-7);
        let p = Affine::of_range(-2.0, -1.0);
        assert_eq!(p.zero, 255);
        assert_eq!(
            Affine::of_range(0.0, 0.0),
            Affine {
                scale: 1.0,
                zero: 0
            }
        );
    }

    #[test]
    fn weights_are_symmetric_per_channel_in_the_reduced_range() {
        let w = [0.5, -1.0, 0.25, 2.0, 0.0, -0.5, 0.0, 0.0, 0.0];
        let (q, s) = int8_per_channel(&w, 3);
        let q: Vec<i8> = q.into_iter().map(|b| b as i8).collect();
        assert_eq!(q, [32, -64, 16, 64, 0, -16, 0, 0, 0]);
        assert_eq!(s, [1.0 / 64.0, 2.0 / 64.0, 1.0]);
        for (i, v) in w.iter().enumerate() {
            let back = f32::from(q[i]) * s[i / 3];
            assert!((back - v).abs() <= s[i / 3] / 2.0, "{i}: {back} vs {v}");
        }
    }

    fn input(name: &str) -> ValueInfoProto {
        let mut v = ValueInfoProto::new();
        v.name = name.to_string();
        v.type_.mut_or_insert_default().mut_tensor_type().elem_type = FLOAT;
        v
    }

    /// x -> Conv(w) -> BatchNormalization -> LeakyRelu -> MaxPool -> y
    fn conv_bn_graph() -> GraphProto {
        let mut g = GraphProto::new();
        g.input.push(input("x"));
        g.output.push(input("y"));
        g.initializer = vec![
            float_tensor("w", &[2, 1, 1, 1], &[2.0, -1.0]),
            float_tensor("gamma", &[2], &[1.0, 3.0]),
            float_tensor("beta", &[2], &[0.5, 0.0]),
            float_tensor("mean", &[2], &[1.0, -1.0]),
            float_tensor("var", &[2], &[3.0, 8.0]),
        ];
        let mut bn = node(
            "BatchNormalization",
            "bn".into(),
            ["c", "gamma", "beta", "mean", "var"]
                .map(String::from)
                .to_vec(),
            "b".into(),
        );
        let mut eps = AttributeProto::new();
        eps.name = "epsilon".into();
        eps.type_ = AttributeType::FLOAT.into();
        eps.f = 1.0;
        bn.attribute.push(eps);
        g.node = vec![
            node(
                "Conv",
                "conv".into(),
                vec!["x".into(), "w".into()],
                "c".into(),
            ),
            bn,
            node("LeakyRelu", "act".into(), vec!["b".into()], "a".into()),
            node("MaxPool", "pool".into(), vec!["a".into()], "y".into()),
        ];
        g
    }

    #[test]
    fn a_batch_norm_folds_into_the_convolution_before_it() {
        let mut g = conv_bn_graph();
        fold_batch_norms(&mut g).unwrap();
        let ops: Vec<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(ops, ["Conv", "LeakyRelu", "MaxPool"]);
        assert_eq!(g.node[0].output, ["b"]);
        let init = |n: &str| floats(g.initializer.iter().find(|t| t.name == n).unwrap()).unwrap();
        // k = gamma / sqrt(var + 1) = [0.5, 1.0]
        assert_eq!(init("w"), [1.0, -1.0]);
        // (0 - mean) k + beta
        assert_eq!(init(&g.node[0].input[2]), [0.0, 1.0]);
        assert_eq!(
            g.initializer.len(),
            2,
            "the batch norm's tensors are dropped"
        );
    }

    #[test]
    fn the_activations_around_convolutions_get_quantise_dequantise_pairs() {
        let mut float = ModelProto::new();
        float.graph = Some(conv_bn_graph()).into();
        let p = prepare(&float.write_to_bytes().unwrap()).unwrap();
        // y is the graph's output: it stays float.
        assert_eq!(p.tensors(), ["x", "b", "a"]);
        assert_eq!(p.outputs(), 1);
        let cal = ModelProto::parse_from_bytes(&p.calibration_model().unwrap()).unwrap();
        let names: Vec<&str> = cal.graph.output.iter().map(|o| o.name.as_str()).collect();
        assert_eq!(names, ["y", "x", "b", "a"]);
        let q = p.quantize(&[(0.0, 1.0), (-1.0, 2.0), (-0.1, 2.0)]).unwrap();
        let m = ModelProto::parse_from_bytes(&q).unwrap();
        let g = m.graph.as_ref().unwrap();
        let ops: Vec<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(
            ops,
            [
                "QuantizeLinear",
                "DequantizeLinear",
                "DequantizeLinear",
                "DequantizeLinear",
                "Conv",
                "QuantizeLinear",
                "DequantizeLinear",
                "LeakyRelu",
                "QuantizeLinear",
                "DequantizeLinear",
                "MaxPool",
            ]
        );
        assert_eq!(g.node[4].input, ["x.dq", "w.dq", "b.bias.dq"]);
        assert_eq!(g.node[7].input, ["b.dq"]);
        assert_eq!(g.node[10].input, ["a.dq"]);
        assert_eq!(g.node[10].output, ["y"]);
        let init = |n: &str| g.initializer.iter().find(|t| t.name == n).unwrap();
        // Folded weights [1, -1]: one per channel, each at its channel's full range.
        let w: Vec<i8> = init("w.q").raw_data.iter().map(|&b| b as i8).collect();
        assert_eq!(w, [64, -64]);
        assert_eq!(init("w.q").data_type, INT8);
        // Bias [0, 1] at x's scale (1/255) times the weight's (1/64).
        let b: Vec<i32> = init("b.bias.q")
            .raw_data
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        assert_eq!(b, [0, (255.0f32 * 64.0).round() as i32]);
        assert_eq!(init("x.zero").raw_data.as_ref(), [0u8]);
        assert_eq!(init("b.zero").raw_data.as_ref(), [85u8]);
        assert!(
            g.initializer
                .iter()
                .all(|t| t.name != "w" && t.name != "gamma"),
            "the float weights are gone"
        );
        // Too few ranges, or a non-finite one, is an error.
        assert!(p.quantize(&[(0.0, 1.0)]).is_err());
        assert!(p
            .quantize(&[(0.0, 1.0), (f32::NAN, 2.0), (0.0, 1.0)])
            .is_err());
    }
}

/// The quantiser on whole exported networks, through ONNX Runtime.
#[cfg(test)]
mod ort_tests {
    use super::*;
    use crate::net::{NetShape, ResNet18};
    use crate::onnx::{export, Exportable};
    use burn::module::Module;
    use burn::tensor::Device;
    use facereel_dataset::kind::ModelKind;
    use facereel_models::infer::{output_ranges, Classifier, KIND_KEY};

    /// Smooth synthetic faces: gradients and blobs that differ per crop.
    fn crops(n: usize, seed: usize) -> Vec<u8> {
        let mut v = Vec::with_capacity(n * 3 * 128 * 128);
        for k in 0..n {
            let (cx, cy) = ((37 * (k + seed)) % 128, (59 * (k + seed)) % 128);
            for c in 0..3 {
                for y in 0..128usize {
                    for x in 0..128usize {
                        let d = (x.abs_diff(cx).pow(2) + y.abs_diff(cy).pow(2)) as f32;
                        let blob = 200.0 * (-d / 800.0).exp();
                        let ramp = ((x + 2 * y + 40 * c) % 256) as f32 * 0.2;
                        v.push((blob + ramp).min(255.0) as u8);
                    }
                }
            }
        }
        v
    }

    fn op_count(bytes: &[u8], op: &str) -> usize {
        crate::onnx::tests::op_counts(bytes)
            .get(op)
            .copied()
            .unwrap_or(0)
    }

    /// A width-4 puff/sneer network with synthetic weights: its int8 copy
    /// has every one of its 20 convolutions on ONNX Runtime's integer kernel
    /// (`QLinearConv` in the graph ort optimises), and follows the float
    /// model on crops it was not calibrated on.
    #[test]
    fn an_int8_copy_runs_on_integer_kernels_and_follows_the_float_model() {
        let device = Device::flex();
        device.seed(11);
        let net = ResNet18::new(
            NetShape {
                channels: 3,
                outputs: 2,
                width: 4,
            },
            &device,
        )
        .valid();
        let props = [(KIND_KEY.to_string(), "special".to_string())];
        let float = export(Exportable::Special(&net), ModelKind::Special, &props).unwrap();
        let convs = op_count(&float, "Conv");
        assert_eq!(convs, 20);
        let p = prepare(&float).unwrap();
        let n = 24;
        let ranges = output_ranges(
            &p.calibration_model().unwrap(),
            ModelKind::Special,
            &crops(n, 0),
            n,
            8,
        )
        .unwrap();
        assert_eq!(ranges.len(), p.outputs() + p.tensors().len());
        let q = p.quantize(&ranges[p.outputs()..]).unwrap();
        assert_eq!(op_count(&q, "Conv"), 20);
        assert_eq!(op_count(&q, "BatchNormalization"), 0);
        let dir = tempfile::tempdir().unwrap();
        let (fp, qp) = (dir.path().join("f.onnx"), dir.path().join("q.onnx"));
        std::fs::write(&fp, &float).unwrap();
        std::fs::write(&qp, &q).unwrap();
        let optimised = dir.path().join("q.opt.onnx");
        let mut b = facereel_core::ort_env::session_builder_with_threads(1)
            .unwrap()
            .with_optimized_model_path(&optimised)
            .map_err(|e| e.to_string())
            .unwrap();
        b.commit_from_file(&qp).unwrap();
        let opt = std::fs::read(&optimised).unwrap();
        assert_eq!(
            op_count(&opt, "QLinearConv"),
            convs,
            "ort left float convolutions"
        );
        let test = crops(8, 1000);
        let f = Classifier::load(&fp, None, 1)
            .unwrap()
            .predict(&test, 8)
            .unwrap();
        let g = Classifier::load(&qp, None, 1)
            .unwrap()
            .predict(&test, 8)
            .unwrap();
        let spread = f.iter().fold(0f32, |m, p| m.max((p[0] - f[0][0]).abs()));
        assert!(spread > 1e-3, "the float outputs hardly differ: {f:?}");
        for (a, b) in f.iter().zip(&g) {
            for k in 0..2 {
                assert!((a[k] - b[k]).abs() < 0.02, "{f:?} vs {g:?}");
            }
        }
    }
}
