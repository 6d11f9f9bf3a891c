//! Writes the trained networks as standalone ONNX graphs (opset 17, symbolic batch `N`):
//! `encoder.onnx` maps x [N, n_obs] in physical units to z [N, M] (phases first, radians);
//! `decoder.onnx` maps z [N, M] back to x [N, n_obs]. Normalisation lives inside the graphs,
//! and atan2 is composed from Sign/Abs/Div/Atan and arithmetic so any ONNX runtime can run them.

use std::path::Path;

use anyhow::{Context, Result};
use prost::Message;
use tract_onnx::pb::{
    self, AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto, TypeProto,
    ValueInfoProto, tensor_shape_proto::Dimension, tensor_shape_proto::dimension::Value as Dim,
    type_proto::Value as TypeValue,
};

use crate::net::{Dense, NetSpec, PaNet};

pub const OPSET: i64 = 17;
const IR_VERSION: i64 = 8;
const FLOAT: i32 = pb::tensor_proto::DataType::Float as i32;
const INT64: i32 = pb::tensor_proto::DataType::Int64 as i32;

impl Dense {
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

    fn dense(&mut self, x: &str, l: &Dense) -> String {
        let w = self.floats("w", &[l.d_in, l.d_out], &l.w);
        let b = self.floats("b", &[l.d_out], &l.b);
        let y = self.op("MatMul", &[x, &w], vec![]);
        self.op("Add", &[&y, &b], vec![])
    }

    fn mlp(&mut self, mut x: String, layers: &[Dense]) -> String {
        for l in layers {
            let y = self.dense(&x, l);
            x = self.op("Relu", &[&y], vec![]);
        }
        x
    }

    /// atan2(y, x) in (−π, π] from standard operators, elementwise arithmetic only: the same
    /// values as the usual Equal/Less/Where form, about 2 µs cheaper per encode in tract, whose
    /// boolean ops cost 3–4× its arithmetic ones on a single row (docs/DESIGN.md, "Export").
    /// With s = Sign(x) (0 at ±0):
    ///   base  = atan(y / (x + tiny·(1 − |s|)))   (x = 0: y / tiny, ±π/2, or 0 at the origin)
    ///   shift = π/2 · (1 − Sign(s + ½)) · Sign(Sign(y) + ½)   (π·sign(y) where x < 0, y = 0 → +π)
    fn atan2(&mut self, y: &str, x: &str) -> String {
        let one = self.scalar("one", 1.0);
        let half = self.scalar("half", 0.5);
        let tiny = self.scalar("tiny", f32::MIN_POSITIVE);
        let half_pi = self.scalar("half_pi", std::f32::consts::FRAC_PI_2);
        let sx = self.op("Sign", &[x], vec![]);
        let x_nonzero = self.op("Abs", &[&sx], vec![]);
        let x_zero = self.op("Sub", &[&one, &x_nonzero], vec![]);
        let nudge = self.op("Mul", &[&x_zero, &tiny], vec![]);
        let safe_x = self.op("Add", &[x, &nudge], vec![]);
        let ratio = self.op("Div", &[y, &safe_x], vec![]);
        let base = self.op("Atan", &[&ratio], vec![]);
        let sx_up = self.op("Add", &[&sx, &half], vec![]);
        let x_nonneg = self.op("Sign", &[&sx_up], vec![]);
        let x_neg_twice = self.op("Sub", &[&one, &x_nonneg], vec![]);
        let sy = self.op("Sign", &[y], vec![]);
        let sy_up = self.op("Add", &[&sy, &half], vec![]);
        let y_side = self.op("Sign", &[&sy_up], vec![]);
        let turns = self.op("Mul", &[&x_neg_twice, &y_side], vec![]);
        let shift = self.op("Mul", &[&turns, &half_pi], vec![]);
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
    let (last, hidden) = net.encoder.layers.split_last().expect("an MLP has a last layer");
    let mut e = Builder::default();
    let mu = e.floats("mean", &[n], &mean);
    let sd = e.floats("std", &[n], &std);
    let centred = e.op("Sub", &["x", &mu], vec![]);
    let xn = e.op("Div", &[&centred, &sd], vec![]);
    let h = e.mlp(xn, hidden);
    // The head in one product, its columns ordered [a | b | r] (the net interleaves a and b),
    // then sliced: one weight matrix in the file (tract splits the product again by slice).
    let order: Vec<usize> = (0..p).map(|i| 2 * i).chain((0..p).map(|i| 2 * i + 1)).chain(2 * p..m + p).collect();
    let head = e.dense(&h, &last.columns(&order));
    let axes = e.ints("axes", &[1]);
    let bounds: Vec<String> = [0, p, 2 * p, m + p].iter().map(|&c| e.ints("at", &[c as i64])).collect();
    let a = e.op("Slice", &[&head, &bounds[0], &bounds[1], &axes], vec![]);
    let b = e.op("Slice", &[&head, &bounds[1], &bounds[2], &axes], vec![]);
    let angle = e.atan2(&b, &a);
    let s = e.scalar("phase_scale", s_enc as f32);
    let mut z = e.op("Mul", &[&angle, &s], vec![]);
    if m > p {
        let r = e.op("Slice", &[&head, &bounds[2], &bounds[3], &axes], vec![]);
        z = e.op("Concat", &[&z, &r], vec![attr_int("axis", 1)]);
    }
    let encoder = e.finish("isochron_encoder", ("x", n), ("z", &z, m));

    // Decoder.
    let (last, hidden) = net.decoder.layers.split_last().expect("an MLP has a last layer");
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

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::prelude::*;

    #[test]
    fn the_atan2_graph_is_atan2_on_the_axes_at_zero_and_between() {
        // A graph [y, x] → atan2(y, x), run by tract as the controller runs the encoder.
        let mut g = Builder::default();
        let axes = g.ints("axes", &[1]);
        let (c0, c1, c2) = (g.ints("at", &[0]), g.ints("at", &[1]), g.ints("at", &[2]));
        let y = g.op("Slice", &["yx", &c0, &c1, &axes], vec![]);
        let x = g.op("Slice", &["yx", &c1, &c2, &axes], vec![]);
        let angle = g.atan2(&y, &x);
        let bytes = g.finish("atan2", ("yx", 2), ("angle", &angle, 1));
        let plan = tract_onnx::onnx()
            .model_for_read(&mut bytes.as_slice())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .expect("the graph loads");

        let values = [0.0f32, -0.0, 1e-30, -1e-30, 1e-7, -1e-7, 0.3, -0.3, 1.0, -1.0, 2.5, -2.5, 1e8, -1e8];
        let pairs: Vec<(f32, f32)> = values.iter().flat_map(|&y| values.iter().map(move |&x| (y, x))).collect();
        let input: Vec<f32> = pairs.iter().flat_map(|&(y, x)| [y, x]).collect();
        let t = Tensor::from_shape(&[pairs.len(), 2], &input).unwrap();
        let out = plan.run(tvec!(t.into_tvalue())).expect("the graph runs");
        let got = out[0].to_plain_array_view::<f32>().unwrap();
        for (&(y, x), &a) in pairs.iter().zip(got.iter()) {
            if y == 0.0 && x == 0.0 {
                assert_eq!(a, 0.0, "the origin has no angle: the graph gives 0");
                continue;
            }
            let want = y.atan2(x);
            // On the negative x axis ±π are one angle (a phase): compare on the circle.
            let d = (a - want).rem_euclid(std::f32::consts::TAU);
            let off = d.min(std::f32::consts::TAU - d);
            assert!(a.is_finite() && off <= 1e-6, "atan2({y:e}, {x:e}) = {a} from the graph, {want} expected");
            assert!(a > -std::f32::consts::PI - 1e-6 && a <= std::f32::consts::PI + 1e-6, "{a} outside (−π, π]");
        }
    }
}
