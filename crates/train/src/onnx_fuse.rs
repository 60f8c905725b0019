//! One rewrite of an exported ONNX graph: Leaky ReLU back into one node.
//!
//! burn-onnx 0.22 cannot lower burn's Leaky ReLU, so the exported network
//! builds it from four nodes, `Mul(Relu(x), 1 - a) + Mul(x, a)` (see
//! `net::act`). ONNX Runtime runs those as four passes over memory, and they
//! keep it from fusing the activation into the convolution before them:
//! they took about a fifth of an eye model's evaluation time. The rewrite
//! puts `LeakyRelu(x, alpha = a)` in their place, which is the same function
//! (`x` for x > 0, `a x` otherwise) up to the rounding of `(1 - a) x + a x`.

use anyhow::{anyhow, Context, Result};
use onnx_ir::{AttributeProto, AttributeType, GraphProto, Message, ModelProto, NodeProto};
use std::collections::{HashMap, HashSet};

/// ONNX's `TensorProto.DataType.FLOAT`.
const FLOAT: i32 = 1;

/// `model` (serialized ONNX) with every four-node Leaky ReLU replaced by
/// one `LeakyRelu` node, and how many were replaced.
pub(crate) fn fuse_leaky_relu(model: &[u8]) -> Result<(Vec<u8>, usize)> {
    let mut proto =
        ModelProto::parse_from_bytes(model).context("the exported model is not valid ONNX")?;
    let graph = proto
        .graph
        .as_mut()
        .ok_or_else(|| anyhow!("the exported model has no graph"))?;
    let fused = fuse_graph(graph);
    let bytes = proto
        .write_to_bytes()
        .context("cannot serialize the rewritten model")?;
    Ok((bytes, fused))
}

/// The value of a one-element float initializer.
fn scalars(graph: &GraphProto) -> HashMap<String, f32> {
    graph
        .initializer
        .iter()
        .filter(|t| t.data_type == FLOAT && t.dims.iter().product::<i64>() == 1)
        .filter_map(|t| {
            let v = match (t.float_data.first(), t.raw_data.get(..4)) {
                (Some(&v), _) => v,
                (None, Some(b)) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                (None, None) => return None,
            };
            Some((t.name.clone(), v))
        })
        .collect()
}

/// One match: the indices of the `Relu` and the two `Mul`s, the input `x`
/// and the slope.
struct Leaky {
    removed: [usize; 3],
    x: String,
    alpha: f32,
}

fn fuse_graph(graph: &mut GraphProto) -> usize {
    let scalar = scalars(graph);
    let mut producer = HashMap::new();
    let mut uses: HashMap<&str, usize> = HashMap::new();
    for (i, n) in graph.node.iter().enumerate() {
        for o in &n.output {
            producer.insert(o.as_str(), i);
        }
        for input in &n.input {
            *uses.entry(input.as_str()).or_default() += 1;
        }
    }
    for o in &graph.output {
        *uses.entry(o.name.as_str()).or_default() += 1;
    }
    let node = |name: &str, op: &str| {
        let i = *producer.get(name)?;
        (graph.node[i].op_type == op && graph.node[i].input.len() == 2).then_some(i)
    };
    // `Mul(t, c)` or `Mul(c, t)` with c a scalar: (t, c).
    let scaled = |i: usize| -> Option<(&str, f32)> {
        let [a, b] = [&graph.node[i].input[0], &graph.node[i].input[1]];
        match (scalar.get(a), scalar.get(b)) {
            (None, Some(&c)) => Some((a, c)),
            (Some(&c), None) => Some((b, c)),
            _ => None,
        }
    };
    // Intermediate values read by nothing else, so that removing them loses nothing.
    let private = |name: &str| uses.get(name) == Some(&1);
    let mut found: HashMap<usize, Leaky> = HashMap::new();
    for (i, n) in graph.node.iter().enumerate() {
        if n.op_type != "Add" || n.input.len() != 2 || n.output.len() != 1 {
            continue;
        }
        for (p, q) in [(0, 1), (1, 0)] {
            let (Some(mr), Some(mx)) = (node(&n.input[p], "Mul"), node(&n.input[q], "Mul")) else {
                continue;
            };
            let (Some((r, keep)), Some((x, alpha))) = (scaled(mr), scaled(mx)) else {
                continue;
            };
            let Some(relu) = producer.get(r).copied() else {
                continue;
            };
            let relu_node = &graph.node[relu];
            let is_leaky = relu_node.op_type == "Relu"
                && relu_node.input.len() == 1
                && relu_node.input[0] == x
                && (keep + alpha - 1.0).abs() <= 1e-6
                && (0.0..1.0).contains(&alpha)
                && private(r)
                && private(&n.input[0])
                && private(&n.input[1]);
            if is_leaky {
                found.insert(
                    i,
                    Leaky {
                        removed: [relu, mr, mx],
                        x: x.to_string(),
                        alpha,
                    },
                );
                break;
            }
        }
    }
    let removed: HashSet<usize> = found.values().flat_map(|l| l.removed).collect();
    let nodes = std::mem::take(&mut graph.node);
    for (i, n) in nodes.into_iter().enumerate() {
        if removed.contains(&i) {
            continue;
        }
        graph.node.push(match found.get(&i) {
            Some(l) => leaky_relu(&l.x, n, l.alpha),
            None => n,
        });
    }
    // The slopes' scalars are left unread; drop them, keep everything else.
    let read: HashSet<&str> = graph
        .node
        .iter()
        .flat_map(|n| n.input.iter().map(String::as_str))
        .collect();
    let initializers = std::mem::take(&mut graph.initializer);
    graph.initializer = initializers
        .into_iter()
        .filter(|t| read.contains(t.name.as_str()) || !scalar.contains_key(&t.name))
        .collect();
    found.len()
}

/// A `LeakyRelu` of `x` writing what `add` wrote, under its name.
fn leaky_relu(x: &str, add: NodeProto, alpha: f32) -> NodeProto {
    let mut attr = AttributeProto::new();
    attr.name = "alpha".to_string();
    attr.type_ = AttributeType::FLOAT.into();
    attr.f = alpha;
    let mut n = NodeProto::new();
    n.op_type = "LeakyRelu".to_string();
    n.name = add.name;
    n.input = vec![x.to_string()];
    n.output = add.output;
    n.attribute = vec![attr];
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use onnx_ir::TensorProto;

    fn node(op: &str, inputs: &[&str], output: &str) -> NodeProto {
        let mut n = NodeProto::new();
        n.op_type = op.to_string();
        n.name = format!("{op}_{output}");
        n.input = inputs.iter().map(|s| s.to_string()).collect();
        n.output = vec![output.to_string()];
        n
    }

    fn scalar(name: &str, v: f32) -> TensorProto {
        let mut t = TensorProto::new();
        t.name = name.to_string();
        t.data_type = FLOAT;
        t.dims = vec![1];
        t.raw_data = v.to_le_bytes().to_vec().into();
        t
    }

    /// `Sigmoid(x)` -> the four-node Leaky ReLU -> `Sigmoid`, as burn-onnx
    /// writes it, with the Add's and the Muls' operands in the given order.
    fn graph(keep: f32, slope: f32, swapped: bool) -> GraphProto {
        let mut g = GraphProto::new();
        let (mr, mx, add) = if swapped {
            (
                node("Mul", &["keep", "r"], "a"),
                node("Mul", &["slope", "x"], "b"),
                node("Add", &["b", "a"], "y"),
            )
        } else {
            (
                node("Mul", &["r", "keep"], "a"),
                node("Mul", &["x", "slope"], "b"),
                node("Add", &["a", "b"], "y"),
            )
        };
        g.node = vec![
            node("Sigmoid", &["in"], "x"),
            node("Relu", &["x"], "r"),
            mr,
            mx,
            add,
            node("Sigmoid", &["y"], "out"),
        ];
        g.initializer = vec![scalar("keep", keep), scalar("slope", slope)];
        g
    }

    fn ops(g: &GraphProto) -> Vec<&str> {
        g.node.iter().map(|n| n.op_type.as_str()).collect()
    }

    #[test]
    fn four_nodes_become_one_leaky_relu() {
        for swapped in [false, true] {
            let mut g = graph(0.99, 0.01, swapped);
            assert_eq!(fuse_graph(&mut g), 1);
            assert_eq!(ops(&g), ["Sigmoid", "LeakyRelu", "Sigmoid"]);
            let leaky = &g.node[1];
            assert_eq!(leaky.input, ["x"]);
            assert_eq!(leaky.output, ["y"]);
            assert_eq!(leaky.attribute[0].name, "alpha");
            assert_eq!(leaky.attribute[0].f, 0.01);
            assert!(g.initializer.is_empty(), "the slopes' scalars stay");
        }
    }

    #[test]
    fn other_graphs_are_left_alone() {
        // Slopes that do not sum to one are not a Leaky ReLU.
        let mut g = graph(0.9, 0.01, false);
        assert_eq!(fuse_graph(&mut g), 0);
        assert_eq!(g.node.len(), 6);
        assert_eq!(g.initializer.len(), 2);
        // A Relu read elsewhere too must stay.
        let mut g = graph(0.99, 0.01, false);
        g.node.push(node("Sigmoid", &["r"], "other"));
        assert_eq!(fuse_graph(&mut g), 0);
        assert_eq!(g.node.len(), 7);
        // A Mul that is not of the Relu's own input.
        let mut g = graph(0.99, 0.01, false);
        g.node[3].input[0] = "in".to_string();
        assert_eq!(fuse_graph(&mut g), 0);
    }

    #[test]
    fn bytes_that_are_not_onnx_are_an_error() {
        let err = fuse_leaky_relu(b"\xff\xff\xff not a model").unwrap_err();
        assert!(err.to_string().contains("not valid ONNX"), "{err}");
    }
}
