//! A small ONNX graph builder that tracks the shape of every value it creates.
//!
//! Shapes are tracked for a batch of one (a graph input's symbolic batch axis is 1 here;
//! reshapes keep it with ONNX's `0` = "copy this dimension"), which is all the exporter
//! needs to pick reshape targets and slice bounds and to count the FLOPs of one image:
//! 2 x the multiply-adds of every `Conv` and `MatMul`.

use std::collections::BTreeMap;

use crate::proto::{
    AttributeProto, Dimension, GraphProto, NodeProto, TensorProto, TensorShapeProto,
    TensorTypeProto, TypeProto, ValueInfoProto, attribute_type, data_type,
};

/// A value of the graph under construction: its name and its shape for one sample.
#[derive(Clone, Debug)]
pub(crate) struct Val {
    /// The value's name in the graph.
    pub name: String,
    /// Its shape with the batch axis (where it has one) at 1.
    pub shape: Vec<usize>,
}

/// A node attribute.
pub(crate) enum Attr {
    Int(i64),
    Ints(Vec<i64>),
    Float(f32),
    Str(&'static str),
}

/// The builder: nodes in topological order, initializers, and the counts of what was added.
#[derive(Default)]
pub(crate) struct Graph {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    next_id: usize,
    /// 2 x multiply-adds of the `Conv` and `MatMul` nodes, for one sample.
    pub flops: u64,
    /// Parameters stored as float initializers.
    pub parameters: u64,
    /// Nodes per operator type.
    pub op_counts: BTreeMap<String, usize>,
    /// Whether a node of ONNX Runtime's `com.microsoft` domain was added.
    pub uses_contrib: bool,
}

/// ONNX Runtime's contrib operator domain.
pub const CONTRIB_DOMAIN: &str = "com.microsoft";

/// The broadcast of two shapes (numpy rules).
fn broadcast(a: &[usize], b: &[usize]) -> Vec<usize> {
    let n = a.len().max(b.len());
    let at = |s: &[usize], i: usize| {
        let pad = n - s.len();
        if i < pad { 1 } else { s[i - pad] }
    };
    (0..n)
        .map(|i| {
            let (x, y) = (at(a, i), at(b, i));
            if x == 1 { y } else { x }
        })
        .collect()
}

fn attribute(name: &str, value: Attr) -> AttributeProto {
    let mut a = AttributeProto {
        name: Some(name.to_owned()),
        ..AttributeProto::default()
    };
    match value {
        Attr::Int(i) => {
            a.r#type = Some(attribute_type::INT);
            a.i = Some(i);
        }
        Attr::Ints(v) => {
            a.r#type = Some(attribute_type::INTS);
            a.ints = v;
        }
        Attr::Float(f) => {
            a.r#type = Some(attribute_type::FLOAT);
            a.f = Some(f);
        }
        Attr::Str(s) => {
            a.r#type = Some(attribute_type::STRING);
            a.s = Some(s.as_bytes().to_vec());
        }
    }
    a
}

/// A tensor proto of `f32` data.
pub(crate) fn f32_tensor(name: &str, dims: &[usize], data: &[f32]) -> TensorProto {
    let mut raw = Vec::with_capacity(4 * data.len());
    for v in data {
        raw.extend_from_slice(&v.to_le_bytes());
    }
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: Some(data_type::FLOAT),
        name: Some(name.to_owned()),
        raw_data: Some(raw),
        ..TensorProto::default()
    }
}

fn i64_tensor(name: &str, dims: &[usize], data: &[i64]) -> TensorProto {
    let mut raw = Vec::with_capacity(8 * data.len());
    for v in data {
        raw.extend_from_slice(&v.to_le_bytes());
    }
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: Some(data_type::INT64),
        name: Some(name.to_owned()),
        raw_data: Some(raw),
        ..TensorProto::default()
    }
}

fn bool_tensor(name: &str, dims: &[usize], data: &[bool]) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: Some(data_type::BOOL),
        name: Some(name.to_owned()),
        raw_data: Some(data.iter().map(|&b| u8::from(b)).collect()),
        ..TensorProto::default()
    }
}

/// A graph input or output: element type and dimensions, `None` for the symbolic batch.
pub(crate) fn value_info(
    name: &str,
    elem: i32,
    dims: &[Option<usize>],
    doc: &str,
) -> ValueInfoProto {
    ValueInfoProto {
        name: Some(name.to_owned()),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: Some(elem),
                shape: Some(TensorShapeProto {
                    dim: dims
                        .iter()
                        .map(|d| match d {
                            Some(v) => Dimension {
                                dim_value: Some(*v as i64),
                                dim_param: None,
                            },
                            None => Dimension {
                                dim_value: None,
                                dim_param: Some("batch".to_owned()),
                            },
                        })
                        .collect(),
                }),
            }),
        }),
        doc_string: Some(doc.to_owned()),
    }
}

impl Graph {
    fn fresh(&mut self, op: &str) -> String {
        self.next_id += 1;
        format!("{op}_{}", self.next_id)
    }

    /// Adds a node with one output of the given shape.
    pub fn node(
        &mut self,
        op: &str,
        inputs: &[&str],
        attrs: Vec<(&str, Attr)>,
        shape: Vec<usize>,
    ) -> Val {
        self.node_in(None, op, inputs, attrs, shape)
    }

    /// [`Graph::node`] in an operator domain (`None`: the default ONNX domain).
    fn node_in(
        &mut self,
        domain: Option<&str>,
        op: &str,
        inputs: &[&str],
        attrs: Vec<(&str, Attr)>,
        shape: Vec<usize>,
    ) -> Val {
        self.uses_contrib |= domain == Some(CONTRIB_DOMAIN);
        let name = self.fresh(op);
        *self.op_counts.entry(op.to_owned()).or_default() += 1;
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: vec![name.clone()],
            name: Some(name.clone()),
            op_type: Some(op.to_owned()),
            attribute: attrs.into_iter().map(|(n, v)| attribute(n, v)).collect(),
            domain: domain.map(str::to_owned),
        });
        Val { name, shape }
    }

    /// ONNX Runtime's fused `com.microsoft.MultiHeadAttention` on projected `q [B, Lq, D]`,
    /// `k`, `v [B, Lk, D]` with `heads` heads and the default scale 1 / sqrt(D / heads):
    /// softmax(q k^T / sqrt(d)) v per head, concatenated, `[B, Lq, D]`. Counted as the two
    /// matrix products it replaces.
    pub fn multi_head_attention(&mut self, q: &Val, k: &Val, v: &Val, heads: usize) -> Val {
        let (b, lq, d) = (q.shape[0], q.shape[1], q.shape[2]);
        let lk = k.shape[1];
        self.flops += 2 * 2 * (b * lq * lk * d) as u64;
        self.node_in(
            Some(CONTRIB_DOMAIN),
            "MultiHeadAttention",
            &[&q.name, &k.name, &v.name],
            vec![("num_heads", Attr::Int(heads as i64))],
            vec![b, lq, d],
        )
    }

    /// A float constant (a weight: counted in [`Graph::parameters`]).
    pub fn weight(&mut self, name: &str, shape: &[usize], data: Vec<f32>) -> Val {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        self.parameters += data.len() as u64;
        self.constant(name, shape, &data)
    }

    /// A float constant that is not a parameter (positions, masks, scalars).
    pub fn constant(&mut self, name: &str, shape: &[usize], data: &[f32]) -> Val {
        let name = format!("{name}#{}", self.initializers.len());
        self.initializers.push(f32_tensor(&name, shape, data));
        Val {
            name,
            shape: shape.to_vec(),
        }
    }

    /// A float scalar constant.
    pub fn scalar(&mut self, v: f32) -> Val {
        self.constant("scalar", &[], &[v])
    }

    /// An int64 constant (shapes, axes, slice bounds).
    pub fn ints(&mut self, data: &[i64]) -> Val {
        let name = format!("ints#{}", self.initializers.len());
        self.initializers
            .push(i64_tensor(&name, &[data.len()], data));
        Val {
            name,
            shape: vec![data.len()],
        }
    }

    /// A bool constant.
    pub fn bools(&mut self, shape: &[usize], data: &[bool]) -> Val {
        let name = format!("bools#{}", self.initializers.len());
        self.initializers.push(bool_tensor(&name, shape, data));
        Val {
            name,
            shape: shape.to_vec(),
        }
    }

    /// An elementwise binary operator with broadcasting (`Add`, `Sub`, `Mul`, `Div`,
    /// `Min`, `Max`, `Greater`).
    pub fn binary(&mut self, op: &str, a: &Val, b: &Val) -> Val {
        let shape = broadcast(&a.shape, &b.shape);
        self.node(op, &[&a.name, &b.name], vec![], shape)
    }

    /// An elementwise unary operator (`Relu`, `Sigmoid`, `Sin`, `Cos`, `Log`, `Not`).
    pub fn unary(&mut self, op: &str, x: &Val) -> Val {
        self.node(op, &[&x.name], vec![], x.shape.clone())
    }

    /// `Clip(x, min, max)`.
    pub fn clip(&mut self, x: &Val, min: f32, max: f32) -> Val {
        let (lo, hi) = (self.scalar(min), self.scalar(max));
        self.node(
            "Clip",
            &[&x.name, &lo.name, &hi.name],
            vec![],
            x.shape.clone(),
        )
    }

    /// `Where(cond, a, b)` with broadcasting.
    pub fn select(&mut self, cond: &Val, a: &Val, b: &Val) -> Val {
        let shape = broadcast(&broadcast(&cond.shape, &a.shape), &b.shape);
        self.node("Where", &[&cond.name, &a.name, &b.name], vec![], shape)
    }

    /// Batched matrix product `[..., m, k] x [..., k, n]`.
    pub fn matmul(&mut self, a: &Val, b: &Val) -> Val {
        let (ra, rb) = (a.shape.len(), b.shape.len());
        let (m, k, n) = (a.shape[ra - 2], a.shape[ra - 1], b.shape[rb - 1]);
        let mut shape = broadcast(&a.shape[..ra - 2], &b.shape[..rb - 2]);
        let batch: usize = shape.iter().product();
        self.flops += 2 * (batch * m * k * n) as u64;
        shape.extend([m, n]);
        self.node("MatMul", &[&a.name, &b.name], vec![], shape)
    }

    /// A 2-d convolution; `pads` are `[top, left, bottom, right]`.
    pub fn conv(
        &mut self,
        x: &Val,
        w: &Val,
        b: Option<&Val>,
        stride: [usize; 2],
        pads: [usize; 4],
        dilation: [usize; 2],
        groups: usize,
    ) -> Val {
        let [cout, cin_g, kh, kw] = [w.shape[0], w.shape[1], w.shape[2], w.shape[3]];
        let out = |i: usize, k: usize, s: usize, d: usize, p0: usize, p1: usize| {
            (i + p0 + p1 - d * (k - 1) - 1) / s + 1
        };
        let ho = out(x.shape[2], kh, stride[0], dilation[0], pads[0], pads[2]);
        let wo = out(x.shape[3], kw, stride[1], dilation[1], pads[1], pads[3]);
        self.flops += 2 * (x.shape[0] * cout * ho * wo * cin_g * kh * kw) as u64;
        let mut inputs = vec![x.name.as_str(), w.name.as_str()];
        if let Some(b) = b {
            inputs.push(&b.name);
        }
        let attrs = vec![
            ("kernel_shape", Attr::Ints(vec![kh as i64, kw as i64])),
            ("strides", Attr::Ints(stride.map(|v| v as i64).to_vec())),
            ("pads", Attr::Ints(pads.map(|v| v as i64).to_vec())),
            ("dilations", Attr::Ints(dilation.map(|v| v as i64).to_vec())),
            ("group", Attr::Int(groups as i64)),
        ];
        let inputs: Vec<String> = inputs.into_iter().map(str::to_owned).collect();
        let refs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        self.node("Conv", &refs, attrs, vec![x.shape[0], cout, ho, wo])
    }

    /// 2-d max pooling; `pads` are `[top, left, bottom, right]`.
    pub fn max_pool(
        &mut self,
        x: &Val,
        kernel: [usize; 2],
        stride: [usize; 2],
        pads: [usize; 4],
        dilation: [usize; 2],
        ceil_mode: bool,
    ) -> Val {
        let out = |i: usize, k: usize, s: usize, d: usize, p: usize| {
            let span = i + p - d * (k - 1) - 1;
            if ceil_mode {
                span.div_ceil(s) + 1
            } else {
                span / s + 1
            }
        };
        let ho = out(
            x.shape[2],
            kernel[0],
            stride[0],
            dilation[0],
            pads[0] + pads[2],
        );
        let wo = out(
            x.shape[3],
            kernel[1],
            stride[1],
            dilation[1],
            pads[1] + pads[3],
        );
        let attrs = vec![
            (
                "kernel_shape",
                Attr::Ints(kernel.map(|v| v as i64).to_vec()),
            ),
            ("strides", Attr::Ints(stride.map(|v| v as i64).to_vec())),
            ("pads", Attr::Ints(pads.map(|v| v as i64).to_vec())),
            ("dilations", Attr::Ints(dilation.map(|v| v as i64).to_vec())),
            ("ceil_mode", Attr::Int(i64::from(ceil_mode))),
        ];
        self.node(
            "MaxPool",
            &[&x.name],
            attrs,
            vec![x.shape[0], x.shape[1], ho, wo],
        )
    }

    /// `Reshape` to `target` (ONNX semantics: `0` copies the input's dimension, `-1` is
    /// inferred).
    pub fn reshape(&mut self, x: &Val, target: &[i64]) -> Val {
        let total: usize = x.shape.iter().product();
        let mut shape: Vec<usize> = target
            .iter()
            .enumerate()
            .map(|(i, &t)| match t {
                0 => x.shape[i],
                t if t > 0 => t as usize,
                _ => 1,
            })
            .collect();
        if let Some(i) = target.iter().position(|&t| t < 0) {
            let known: usize = shape.iter().product();
            shape[i] = total / known.max(1);
        }
        let t = self.ints(target);
        self.node("Reshape", &[&x.name, &t.name], vec![], shape)
    }

    /// `Transpose` by `perm`.
    pub fn transpose(&mut self, x: &Val, perm: &[usize]) -> Val {
        let shape = perm.iter().map(|&p| x.shape[p]).collect();
        let attrs = vec![("perm", Attr::Ints(perm.iter().map(|&p| p as i64).collect()))];
        self.node("Transpose", &[&x.name], attrs, shape)
    }

    /// `Unsqueeze` at `axis`.
    pub fn unsqueeze(&mut self, x: &Val, axis: usize) -> Val {
        let mut shape = x.shape.clone();
        shape.insert(axis, 1);
        let a = self.ints(&[axis as i64]);
        self.node("Unsqueeze", &[&x.name, &a.name], vec![], shape)
    }

    /// `Concat` along `axis`.
    pub fn concat(&mut self, xs: &[&Val], axis: usize) -> Val {
        let mut shape = xs[0].shape.clone();
        shape[axis] = xs.iter().map(|x| x.shape[axis]).sum();
        let names: Vec<&str> = xs.iter().map(|x| x.name.as_str()).collect();
        self.node(
            "Concat",
            &names,
            vec![("axis", Attr::Int(axis as i64))],
            shape,
        )
    }

    /// `x[start..end]` along `axis`.
    pub fn slice(&mut self, x: &Val, axis: usize, start: usize, end: usize) -> Val {
        let mut shape = x.shape.clone();
        shape[axis] = end - start;
        let (s, e, a) = (
            self.ints(&[start as i64]),
            self.ints(&[end as i64]),
            self.ints(&[axis as i64]),
        );
        self.node(
            "Slice",
            &[&x.name, &s.name, &e.name, &a.name],
            vec![],
            shape,
        )
    }

    /// `ReduceMean` over `axes`, dimensions kept (opset 17: axes as an attribute).
    pub fn reduce_mean(&mut self, x: &Val, axes: &[usize]) -> Val {
        let mut shape = x.shape.clone();
        for &a in axes {
            shape[a] = 1;
        }
        let attrs = vec![
            ("axes", Attr::Ints(axes.iter().map(|&a| a as i64).collect())),
            ("keepdims", Attr::Int(1)),
        ];
        self.node("ReduceMean", &[&x.name], attrs, shape)
    }

    /// The shape of `x` as an int64 tensor.
    pub fn shape_of(&mut self, x: &Val) -> Val {
        self.node("Shape", &[&x.name], vec![], vec![x.shape.len()])
    }

    /// `Expand(x, shape)` where `shape` is a runtime shape whose tracked value is `to`.
    pub fn expand(&mut self, x: &Val, shape: &Val, to: Vec<usize>) -> Val {
        self.node("Expand", &[&x.name, &shape.name], vec![], to)
    }

    /// `Softmax` along the last axis.
    pub fn softmax_last(&mut self, x: &Val) -> Val {
        self.node(
            "Softmax",
            &[&x.name],
            vec![("axis", Attr::Int(-1))],
            x.shape.clone(),
        )
    }

    /// `LayerNormalization` over the last axis.
    pub fn layer_norm(&mut self, x: &Val, gamma: &Val, beta: Option<&Val>, epsilon: f32) -> Val {
        let mut inputs = vec![x.name.clone(), gamma.name.clone()];
        if let Some(b) = beta {
            inputs.push(b.name.clone());
        }
        let refs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        let attrs = vec![("axis", Attr::Int(-1)), ("epsilon", Attr::Float(epsilon))];
        self.node("LayerNormalization", &refs, attrs, x.shape.clone())
    }

    /// Bilinear `Resize` (`align_corners = false`: half-pixel centres) to the runtime
    /// `sizes` (tracked value `to`).
    pub fn resize_bilinear(&mut self, x: &Val, sizes: &Val, to: Vec<usize>) -> Val {
        let attrs = vec![
            ("mode", Attr::Str("linear")),
            ("coordinate_transformation_mode", Attr::Str("half_pixel")),
        ];
        self.node("Resize", &[&x.name, "", "", &sizes.name], attrs, to)
    }

    /// The graph with `inputs` and the values `outputs` exposed under their names (each
    /// through an `Identity`).
    pub fn finish(
        mut self,
        name: &str,
        inputs: Vec<ValueInfoProto>,
        outputs: Vec<(Val, ValueInfoProto)>,
    ) -> (GraphProto, GraphStats) {
        let mut declared = Vec::with_capacity(outputs.len());
        for (v, info) in outputs {
            let out = info.name.clone().unwrap_or_default();
            *self.op_counts.entry("Identity".to_owned()).or_default() += 1;
            self.nodes.push(NodeProto {
                input: vec![v.name],
                output: vec![out.clone()],
                name: Some(format!("output_{out}")),
                op_type: Some("Identity".to_owned()),
                attribute: vec![],
                domain: None,
            });
            declared.push(info);
        }
        let stats = GraphStats {
            nodes: self.nodes.len(),
            initializers: self.initializers.len(),
            parameters: self.parameters,
            flops: self.flops,
            op_counts: self.op_counts,
            uses_contrib: self.uses_contrib,
        };
        let graph = GraphProto {
            node: self.nodes,
            name: Some(name.to_owned()),
            initializer: self.initializers,
            doc_string: None,
            input: inputs,
            output: declared,
        };
        (graph, stats)
    }
}

/// What a finished graph holds.
#[derive(Clone, Debug, PartialEq)]
pub struct GraphStats {
    /// Nodes (operator calls).
    pub nodes: usize,
    /// Initializers (weights and constants).
    pub initializers: usize,
    /// Float weights stored (after batch-norm folding).
    pub parameters: u64,
    /// FLOPs of one image: 2 x the multiply-adds of every `Conv` and `MatMul`.
    pub flops: u64,
    /// Nodes per operator type.
    pub op_counts: BTreeMap<String, usize>,
    /// Whether the graph holds ONNX Runtime contrib operators (`com.microsoft`), so that
    /// only ONNX Runtime can run it.
    pub uses_contrib: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_and_flops() {
        let mut g = Graph::default();
        let x = Val {
            name: "x".into(),
            shape: vec![1, 3, 9, 10],
        };
        let w = g.weight("w", &[4, 3, 3, 3], vec![0.0; 108]);
        let y = g.conv(&x, &w, None, [2, 2], [1, 1, 1, 1], [1, 1], 1);
        assert_eq!(y.shape, vec![1, 4, 5, 5]);
        assert_eq!(g.flops, 2 * 4 * 25 * 27);
        let d = g.conv(&x, &w, None, [1, 1], [2, 2, 2, 2], [2, 2], 1);
        assert_eq!(d.shape, vec![1, 4, 9, 10]);
        let p = g.max_pool(&x, [3, 3], [2, 2], [1, 1, 1, 1], [1, 1], false);
        assert_eq!(p.shape, vec![1, 3, 5, 5]);
        let r = g.reshape(&x, &[0, 3, -1]);
        assert_eq!(r.shape, vec![1, 3, 90]);
        let t = g.transpose(&r, &[0, 2, 1]);
        let m = g.matmul(&t, &r);
        assert_eq!(m.shape, vec![1, 90, 90]);
        assert_eq!(broadcast(&[1, 5, 1], &[3, 1, 4]), vec![3, 5, 4]);
        assert_eq!(g.parameters, 108);
    }
}
