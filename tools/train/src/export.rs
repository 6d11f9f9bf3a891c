//! Writes the trained networks as standalone ONNX graphs (opset 17, symbolic batch `N`):
//! `encoder.onnx` maps x [N, n_obs] in physical units to z [N, M] (phases first, radians);
//! `decoder.onnx` maps z [N, M] back to x [N, n_obs]. Normalisation lives inside the graphs,
//! and atan2 is composed from Div/Atan/Less/Equal/Where/Add so any ONNX runtime can run them.

use std::path::Path;

use anyhow::{Context, Result};
use prost::Message;
use tract_onnx::pb::{
    self, AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto, TypeProto,
    ValueInfoProto, tensor_shape_proto::Dimension, tensor_shape_proto::dimension::Value as Dim,
    type_proto::Value as TypeValue,
};

use crate::net::{Dense, NetSpec, PaNet, to_vec};

pub const OPSET: i64 = 17;
const IR_VERSION: i64 = 8;
const FLOAT: i32 = pb::tensor_proto::DataType::Float as i32;
const INT64: i32 = pb::tensor_proto::DataType::Int64 as i32;

/// Dense weights as plain numbers: w row-major [d_in, d_out].
struct Weights {
    d_in: usize,
    d_out: usize,
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Weights {
    fn of(layer: &Dense) -> Self {
        let w = to_vec(layer.w.val());
        let b = to_vec(layer.b.val());
        Self { d_in: w.len() / b.len(), d_out: b.len(), w, b }
    }

    /// The sub-layer made of the given output columns.
    fn columns(&self, cols: &[usize]) -> Self {
        let mut w = Vec::with_capacity(self.d_in * cols.len());
        for r in 0..self.d_in {
            w.extend(cols.iter().map(|&c| self.w[r * self.d_out + c]));
        }
        Self { d_in: self.d_in, d_out: cols.len(), w, b: cols.iter().map(|&c| self.b[c]).collect() }
    }
}

/// A small builder: named initializers and nodes with generated output names.
#[derive(Default)]
struct Builder {
    nodes: Vec<NodeProto>,
    inits: Vec<TensorProto>,
    next: usize,
}

impl Builder {
    fn fresh(&mut self, stem: &str) -> String {
        self.next += 1;
        format!("{stem}_{}", self.next)
    }

    fn floats(&mut self, stem: &str, dims: &[usize], data: &[f32]) -> String {
        let name = self.fresh(stem);
        self.inits.push(TensorProto {
            name: name.clone(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: FLOAT,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    fn scalar(&mut self, stem: &str, v: f32) -> String {
        self.floats(stem, &[], &[v])
    }

    fn ints(&mut self, stem: &str, data: &[i64]) -> String {
        let name = self.fresh(stem);
        self.inits.push(TensorProto {
            name: name.clone(),
            dims: vec![data.len() as i64],
            data_type: INT64,
            int64_data: data.to_vec(),
            ..Default::default()
        });
        name
    }

    fn op(&mut self, op: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> String {
        let out = self.fresh(&op.to_lowercase());
        self.nodes.push(NodeProto {
            op_type: op.into(),
            name: out.clone(),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            attribute: attrs,
            ..Default::default()
        });
        out
    }

    fn dense(&mut self, x: &str, l: &Weights) -> String {
        let w = self.floats("w", &[l.d_in, l.d_out], &l.w);
        let b = self.floats("b", &[l.d_out], &l.b);
        let y = self.op("MatMul", &[x, &w], vec![]);
        self.op("Add", &[&y, &b], vec![])
    }

    fn mlp(&mut self, mut x: String, layers: &[Weights]) -> String {
        for l in layers {
            let y = self.dense(&x, l);
            x = self.op("Relu", &[&y], vec![]);
        }
        x
    }

    /// atan2(y, x) in (−π, π] from standard operators.
    fn atan2(&mut self, y: &str, x: &str) -> String {
        let zero = self.scalar("zero", 0.0);
        let tiny = self.scalar("tiny", 1e-30);
        let pi = self.scalar("pi", std::f32::consts::PI);
        let minus_pi = self.scalar("minus_pi", -std::f32::consts::PI);
        let x_is_zero = self.op("Equal", &[x, &zero], vec![]);
        let safe_x = self.op("Where", &[&x_is_zero, &tiny, x], vec![]);
        let ratio = self.op("Div", &[y, &safe_x], vec![]);
        let base = self.op("Atan", &[&ratio], vec![]);
        let x_neg = self.op("Less", &[x, &zero], vec![]);
        let y_neg = self.op("Less", &[y, &zero], vec![]);
        let branch = self.op("Where", &[&y_neg, &minus_pi, &pi], vec![]);
        let shift = self.op("Where", &[&x_neg, &branch, &zero], vec![]);
        self.op("Add", &[&base, &shift], vec![])
    }

    fn finish(self, name: &str, input: (&str, usize), output: (&str, &str, usize)) -> Vec<u8> {
        let mut nodes = self.nodes;
        nodes.push(NodeProto {
            op_type: "Identity".into(),
            name: "output".into(),
            input: vec![output.1.to_string()],
            output: vec![output.0.to_string()],
            ..Default::default()
        });
        let graph = GraphProto {
            name: name.into(),
            node: nodes,
            initializer: self.inits,
            input: vec![value_info(input.0, input.1)],
            output: vec![value_info(output.0, output.2)],
            ..Default::default()
        };
        ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
            producer_name: "isochron-train".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            graph: Some(graph),
            ..Default::default()
        }
        .encode_to_vec()
    }
}

fn value_info(name: &str, cols: usize) -> ValueInfoProto {
    let dims = vec![
        Dimension { value: Some(Dim::DimParam("N".into())), ..Default::default() },
        Dimension { value: Some(Dim::DimValue(cols as i64)), ..Default::default() },
    ];
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(TypeValue::TensorType(pb::type_proto::Tensor {
                elem_type: FLOAT,
                shape: Some(pb::TensorShapeProto { dim: dims }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// The two graphs as ONNX protobuf bytes: (encoder, decoder).
pub fn onnx_bytes(net: &PaNet, spec: &NetSpec, mean: &[f64], std: &[f64]) -> (Vec<u8>, Vec<u8>) {
    let (s_enc, s_dec) = net.scales();
    let mean: Vec<f32> = mean.iter().map(|&v| v as f32).collect();
    let std: Vec<f32> = std.iter().map(|&v| v as f32).collect();
    let (n, p, m) = (spec.n_obs, spec.phases, spec.latent_dim);

    // Encoder.
    let layers: Vec<Weights> = net.encoder.layers.iter().map(Weights::of).collect();
    let (last, hidden) = layers.split_last().expect("an MLP has a last layer");
    let mut e = Builder::default();
    let mu = e.floats("mean", &[n], &mean);
    let sd = e.floats("std", &[n], &std);
    let centred = e.op("Sub", &["x", &mu], vec![]);
    let xn = e.op("Div", &[&centred, &sd], vec![]);
    let h = e.mlp(xn, hidden);
    let a = e.dense(&h, &last.columns(&(0..p).map(|i| 2 * i).collect::<Vec<_>>()));
    let b = e.dense(&h, &last.columns(&(0..p).map(|i| 2 * i + 1).collect::<Vec<_>>()));
    let angle = e.atan2(&b, &a);
    let s = e.scalar("phase_scale", s_enc as f32);
    let mut z = e.op("Mul", &[&angle, &s], vec![]);
    if m > p {
        let r = e.dense(&h, &last.columns(&(2 * p..m + p).collect::<Vec<_>>()));
        z = e.op("Concat", &[&z, &r], vec![attr_int("axis", 1)]);
    }
    let encoder = e.finish("isochron_encoder", ("x", n), ("z", &z, m));

    // Decoder.
    let layers: Vec<Weights> = net.decoder.layers.iter().map(Weights::of).collect();
    let (last, hidden) = layers.split_last().expect("an MLP has a last layer");
    let mut d = Builder::default();
    let axes = d.ints("axes", &[1]);
    let (p0, p1, p2) = (d.ints("start", &[0]), d.ints("end", &[p as i64]), d.ints("end", &[m as i64]));
    let phi = d.op("Slice", &["z", &p0, &p1, &axes], vec![]);
    let s = d.scalar("phase_scale", s_dec as f32);
    let phi = d.op("Mul", &[&phi, &s], vec![]);
    let cos = d.op("Cos", &[&phi], vec![]);
    let sin = d.op("Sin", &[&phi], vec![]);
    let mut feats = vec![cos, sin];
    if m > p {
        feats.push(d.op("Slice", &["z", &p1, &p2, &axes], vec![]));
    }
    let refs: Vec<&str> = feats.iter().map(String::as_str).collect();
    let f = d.op("Concat", &refs, vec![attr_int("axis", 1)]);
    let h = d.mlp(f, hidden);
    let y = d.dense(&h, last);
    let sd = d.floats("std", &[n], &std);
    let mu = d.floats("mean", &[n], &mean);
    let scaled = d.op("Mul", &[&y, &sd], vec![]);
    let x = d.op("Add", &[&scaled, &mu], vec![]);
    let decoder = d.finish("isochron_decoder", ("z", m), ("x", &x, n));
    (encoder, decoder)
}

fn attr_int(name: &str, v: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

/// Writes `encoder.onnx` and `decoder.onnx` into `dir`.
pub fn write(dir: &Path, net: &PaNet, spec: &NetSpec, mean: &[f64], std: &[f64]) -> Result<()> {
    let (enc, dec) = onnx_bytes(net, spec, mean, std);
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (name, bytes) in [("encoder.onnx", enc), ("decoder.onnx", dec)] {
        let p = dir.join(name);
        std::fs::write(&p, bytes).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}
