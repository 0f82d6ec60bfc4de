//! The exported ONNX graph, built from standard operators (opset 17).
//!
//! `obs [1, D] → (obs − mean) · inv_std → clip ±c → slice into the three blocks, the reference
//! block × the raw ref_active → encoders → tokens [3, T] + embedding → pre-norm transformer
//! layers → LayerNorm → flatten → ELU head → action [1, 29]`. The batch dimension is fixed to 1:
//! the runtime infers one observation per tick. The masking rule is the contract's
//! ([`g1_model::contract::apply_reference_mask`]): a reference block masked from τ on reaches
//! the encoders as exact zeros whatever the normaliser holds.

use onnx_protobuf::{
    AttributeProto, GraphProto, Message, ModelProto, NodeProto, OperatorSetIdProto,
    StringStringEntryProto, TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
    attribute_proto::AttributeType, tensor_proto::DataType, tensor_shape_proto, type_proto,
};

use crate::checkpoint::Checkpoint;
use crate::config::TOKEN_BLOCKS;
use crate::meta::PolicyMetadata;
use crate::{Error, INPUT_NAME, OUTPUT_NAME, Result};

/// Opset of the exported graph.
pub const OPSET: i64 = 17;
/// ONNX IR version written (IR 8 goes with opset 17).
pub const IR_VERSION: i64 = 8;

struct Graph<'c> {
    ckpt: &'c Checkpoint,
    g: GraphProto,
    n: usize,
}

fn attr_int(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        type_: AttributeType::INT.into(),
        i,
        ..Default::default()
    }
}
fn attr_float(name: &str, f: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        type_: AttributeType::FLOAT.into(),
        f,
        ..Default::default()
    }
}
fn attr_ints(name: &str, ints: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        type_: AttributeType::INTS.into(),
        ints: ints.to_vec(),
        ..Default::default()
    }
}

fn value_info(name: &str, dims: &[i64]) -> ValueInfoProto {
    let shape = TensorShapeProto {
        dim: dims
            .iter()
            .map(|&d| tensor_shape_proto::Dimension {
                value: Some(tensor_shape_proto::dimension::Value::DimValue(d)),
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    };
    let tensor = type_proto::Tensor {
        elem_type: DataType::FLOAT as i32,
        shape: Some(shape).into(),
        ..Default::default()
    };
    ValueInfoProto {
        name: name.into(),
        type_: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(tensor)),
            ..Default::default()
        })
        .into(),
        ..Default::default()
    }
}

impl Graph<'_> {
    fn fresh(&mut self, hint: &str) -> String {
        self.n += 1;
        format!("{hint}_{}", self.n)
    }

    fn init_f32(&mut self, name: &str, dims: &[usize], data: Vec<f32>) -> String {
        self.g.initializer.push(TensorProto {
            name: name.into(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: DataType::FLOAT as i32,
            raw_data: data.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ..Default::default()
        });
        name.into()
    }

    fn init_i64(&mut self, hint: &str, data: &[i64]) -> String {
        let name = self.fresh(hint);
        self.g.initializer.push(TensorProto {
            name: name.clone(),
            dims: vec![data.len() as i64],
            data_type: DataType::INT64 as i32,
            raw_data: data.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    fn node(&mut self, op: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> String {
        let out = self.fresh(&op.to_lowercase());
        self.g.node.push(NodeProto {
            op_type: op.into(),
            name: format!("{out}_node"),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            attribute: attrs,
            ..Default::default()
        });
        out
    }

    fn param(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        self.ckpt
            .param(name, shape)
            .map(|p| p.data.clone())
            .map_err(Error::Export)
    }

    /// `x · Wᵀ + b` for a 2-D `x` as one `Gemm` (`transB = 1`), from the checkpoint linear layer
    /// `name` (`weight` [out, in], `bias` [out]), optionally scaled by `scale` (folded into both).
    fn gemm_scaled(
        &mut self,
        x: &str,
        name: &str,
        inp: usize,
        out: usize,
        scale: f32,
    ) -> Result<String> {
        let w = self.param(&format!("{name}.weight"), &[out, inp])?;
        let b = self.param(&format!("{name}.bias"), &[out])?;
        self.gemm_raw(
            x,
            name,
            inp,
            w.iter().map(|v| v * scale).collect(),
            b.iter().map(|v| v * scale).collect(),
        )
    }

    fn gemm(&mut self, x: &str, name: &str, inp: usize, out: usize) -> Result<String> {
        self.gemm_scaled(x, name, inp, out, 1.0)
    }

    /// `Gemm` with given weights `w` [out, in] (row-major) and bias `b` [out].
    fn gemm_raw(
        &mut self,
        x: &str,
        name: &str,
        inp: usize,
        w: Vec<f32>,
        b: Vec<f32>,
    ) -> Result<String> {
        let out = b.len();
        if w.len() != out * inp {
            return Err(Error::Export(format!(
                "{name}: weight has {} values, expected {out}×{inp}",
                w.len()
            )));
        }
        let w = self.init_f32(&format!("{name}.weight"), &[out, inp], w);
        let b = self.init_f32(&format!("{name}.bias"), &[out], b);
        Ok(self.node("Gemm", &[x, &w, &b], vec![attr_int("transB", 1)]))
    }

    fn layer_norm(&mut self, x: &str, name: &str, dim: usize, eps: f32) -> Result<String> {
        let w = self.param(&format!("{name}.weight"), &[dim])?;
        let b = self.param(&format!("{name}.bias"), &[dim])?;
        let w = self.init_f32(&format!("{name}.weight"), &[dim], w);
        let b = self.init_f32(&format!("{name}.bias"), &[dim], b);
        Ok(self.node(
            "LayerNormalization",
            &[x, &w, &b],
            vec![attr_int("axis", -1), attr_float("epsilon", eps)],
        ))
    }

    fn elu(&mut self, x: &str) -> String {
        self.node("Elu", &[x], vec![attr_float("alpha", 1.0)])
    }

    fn reshape(&mut self, x: &str, shape: &[i64]) -> String {
        let s = self.init_i64("shape", shape);
        self.node("Reshape", &[x, &s], vec![])
    }
}

impl Graph<'_> {
    /// The network's input stage: the normaliser (`(obs − mean) · inv_std`, clipped), sliced
    /// into the three token blocks, the reference block multiplied by the raw `ref_active`.
    fn input_blocks(&mut self) -> Result<[String; 3]> {
        let c = &self.ckpt.config;
        let d = c.obs_dim();
        let (mean, inv_std) = self.ckpt.normaliser_f32();
        let mean = self.init_f32("obs_norm.mean", &[d], mean);
        let inv_std = self.init_f32("obs_norm.inv_std", &[d], inv_std);
        let centred = self.node("Sub", &[INPUT_NAME, &mean], vec![]);
        let scaled = self.node("Mul", &[&centred, &inv_std], vec![]);
        let lo = self.init_f32("obs_norm.clip_min", &[], vec![-(c.obs_clip as f32)]);
        let hi = self.init_f32("obs_norm.clip_max", &[], vec![c.obs_clip as f32]);
        let x = self.node("Clip", &[&scaled, &lo, &hi], vec![]);
        let axes = self.init_i64("axes", &[1]);
        let mut start = 0i64;
        let mut parts = Vec::with_capacity(3);
        for dim in c.block_dims() {
            let s = self.init_i64("start", &[start]);
            let e = self.init_i64("end", &[start + dim as i64]);
            parts.push(self.node("Slice", &[&x, &s, &e, &axes], vec![]));
            start += dim as i64;
        }
        let a = (c.proprio_dim + c.task_dim + g1_model::contract::REF_ACTIVE_IN_BLOCK) as i64;
        let s = self.init_i64("start", &[a]);
        let e = self.init_i64("end", &[a + 1]);
        let active = self.node("Slice", &[INPUT_NAME, &s, &e, &axes], vec![]);
        let masked = self.node("Mul", &[&parts[2], &active], vec![]);
        Ok([parts[0].clone(), parts[1].clone(), masked])
    }
}

/// A graph of the input stage alone: `obs [1, D] → network_input [1, D]`, what the encoders of
/// [`build`]'s graph receive (normalised, clipped, the reference block masked), built by the
/// same code. For diagnostics and the parity tests ([`crate::load::network_input`]).
pub fn build_input_stage(ckpt: &Checkpoint) -> Result<ModelProto> {
    let c = &ckpt.config;
    c.validate().map_err(Error::Export)?;
    let d = c.obs_dim();
    let mut g = Graph {
        ckpt,
        g: GraphProto {
            name: "tracc_policy_input".into(),
            ..Default::default()
        },
        n: 0,
    };
    let blocks = g.input_blocks()?;
    let refs: Vec<&str> = blocks.iter().map(String::as_str).collect();
    let out = g.node("Concat", &refs, vec![attr_int("axis", 1)]);
    if let Some(last) = g.g.node.last_mut() {
        for o in &mut last.output {
            if *o == out {
                *o = NETWORK_INPUT_NAME.into();
            }
        }
    }
    g.g.input.push(value_info(INPUT_NAME, &[1, d as i64]));
    g.g.output
        .push(value_info(NETWORK_INPUT_NAME, &[1, d as i64]));
    Ok(model(g.g, "tracc policy-export (input stage)", Vec::new()))
}

/// A model of opset [`OPSET`] around a graph.
fn model(
    graph: GraphProto,
    producer: &str,
    metadata_props: Vec<StringStringEntryProto>,
) -> ModelProto {
    ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
            ..Default::default()
        }],
        producer_name: producer.into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        graph: Some(graph).into(),
        metadata_props,
        ..Default::default()
    }
}

/// Output name of [`build_input_stage`]'s graph.
pub const NETWORK_INPUT_NAME: &str = "network_input";

/// Build the ONNX model of a checkpoint with the given metadata.
pub fn build(ckpt: &Checkpoint, meta: &PolicyMetadata) -> Result<ModelProto> {
    let c = &ckpt.config;
    c.validate().map_err(Error::Export)?;
    let d = c.obs_dim();
    if meta.obs_dim != d {
        return Err(Error::Export(format!(
            "metadata obs_dim {} != network obs_dim {d}",
            meta.obs_dim
        )));
    }
    let mut g = Graph {
        ckpt,
        g: GraphProto {
            name: "tracc_policy".into(),
            ..Default::default()
        },
        n: 0,
    };
    let t = c.token_dim;
    let eps = c.ln_eps as f32;

    // Normaliser and mask.
    let blocks = g.input_blocks()?;
    if c.arch == crate::config::Arch::Mlp {
        let refs: Vec<&str> = blocks.iter().map(String::as_str).collect();
        let mut y = g.node("Concat", &refs, vec![attr_int("axis", 1)]);
        let mut prev = d;
        for (k, &w) in c.head_hidden.iter().enumerate() {
            y = g.gemm(&y, &format!("actor.mlp.l{k}"), prev, w)?;
            y = g.elu(&y);
            prev = w;
        }
        let y = g.gemm(&y, "actor.mlp.out", prev, c.action_dim)?;
        return Ok(g.finish(&y, d, c.action_dim, meta));
    }
    let mut tokens = Vec::new();
    for ((block, dim), part) in TOKEN_BLOCKS.iter().zip(c.block_dims()).zip(&blocks) {
        let h = g.gemm(
            part,
            &format!("actor.enc_{block}.l0"),
            dim,
            c.encoder_hidden,
        )?;
        let h = g.elu(&h);
        tokens.push(g.gemm(&h, &format!("actor.enc_{block}.l1"), c.encoder_hidden, t)?);
    }
    let refs: Vec<&str> = tokens.iter().map(String::as_str).collect();
    let stacked = g.node("Concat", &refs, vec![attr_int("axis", 0)]);
    let embed = g.param("actor.token_embed", &[3, t])?;
    let embed = g.init_f32("actor.token_embed", &[3, t], embed);
    let mut x = g.node("Add", &[&stacked, &embed], vec![]);

    // Transformer encoder layers (pre-norm). Q, K and V are one Gemm with the attention scale
    // 1/√d_head folded into the Q rows; a Split separates them.
    let heads = c.heads as i64;
    let dh = (t / c.heads) as i64;
    let scale = 1.0 / (dh as f32).sqrt();
    let split = g.init_i64("split", &[1, 1, 1]);
    for i in 0..c.layers {
        let b = format!("actor.block{i}");
        let h = g.layer_norm(&x, &format!("{b}.ln1"), t, eps)?;
        let (mut w, mut bias) = (Vec::with_capacity(3 * t * t), Vec::with_capacity(3 * t));
        for (p, s) in [("attn_q", scale), ("attn_k", 1.0), ("attn_v", 1.0)] {
            w.extend(
                g.param(&format!("{b}.{p}.weight"), &[t, t])?
                    .iter()
                    .map(|v| v * s),
            );
            bias.extend(
                g.param(&format!("{b}.{p}.bias"), &[t])?
                    .iter()
                    .map(|v| v * s),
            );
        }
        let qkv = g.gemm_raw(&h, &format!("{b}.attn_qkv"), t, w, bias)?;
        let qkv = g.reshape(&qkv, &[3, 3, heads, dh]); // [token, q/k/v, head, d]
        let qkv = g.node("Transpose", &[&qkv], vec![attr_ints("perm", &[1, 2, 0, 3])]); // [q/k/v, head, token, d]
        let outs: Vec<String> = ["q", "k", "v"].iter().map(|n| g.fresh(n)).collect();
        g.g.node.push(NodeProto {
            op_type: "Split".into(),
            name: format!("{}_node", outs[0]),
            input: vec![qkv, split.clone()],
            output: outs.clone(),
            attribute: vec![attr_int("axis", 0)],
            ..Default::default()
        });
        let kt = g.node(
            "Transpose",
            &[&outs[1]],
            vec![attr_ints("perm", &[0, 1, 3, 2])],
        );
        let scores = g.node("MatMul", &[&outs[0], &kt], vec![]);
        let att = g.node("Softmax", &[&scores], vec![attr_int("axis", -1)]);
        let ctx = g.node("MatMul", &[&att, &outs[2]], vec![]); // [1, head, token, d]
        let ctx = g.node("Transpose", &[&ctx], vec![attr_ints("perm", &[0, 2, 1, 3])]);
        let ctx = g.reshape(&ctx, &[3, t as i64]);
        let o = g.gemm(&ctx, &format!("{b}.attn_o"), t, t)?;
        x = g.node("Add", &[&x, &o], vec![]);
        let h = g.layer_norm(&x, &format!("{b}.ln2"), t, eps)?;
        let f = g.gemm(&h, &format!("{b}.ff1"), t, c.ff_dim)?;
        let f = g.node("Relu", &[&f], vec![]);
        let f = g.gemm(&f, &format!("{b}.ff2"), c.ff_dim, t)?;
        x = g.node("Add", &[&x, &f], vec![]);
    }
    let x = g.layer_norm(&x, "actor.ln_f", t, eps)?;
    let mut y = g.reshape(&x, &[1, 3 * t as i64]);
    let mut prev = 3 * t;
    for (k, &w) in c.head_hidden.iter().enumerate() {
        y = g.gemm(&y, &format!("actor.head.l{k}"), prev, w)?;
        y = g.elu(&y);
        prev = w;
    }
    let y = g.gemm(&y, "actor.head.out", prev, c.action_dim)?;
    Ok(g.finish(&y, d, c.action_dim, meta))
}

impl Graph<'_> {
    /// Name the last node's output `y` the graph output, declare the input and output, and
    /// wrap the graph in a model with the metadata.
    fn finish(mut self, y: &str, d: usize, actions: usize, meta: &PolicyMetadata) -> ModelProto {
        if let Some(last) = self.g.node.last_mut() {
            for o in &mut last.output {
                if *o == y {
                    *o = OUTPUT_NAME.into();
                }
            }
        }
        self.g.input.push(value_info(INPUT_NAME, &[1, d as i64]));
        self.g
            .output
            .push(value_info(OUTPUT_NAME, &[1, actions as i64]));
        model(self.g, "tracc policy-export", meta.to_onnx_props())
    }
}

/// Serialise a model.
pub fn to_bytes(model: &ModelProto) -> Result<Vec<u8>> {
    model
        .write_to_bytes()
        .map_err(|e| Error::Export(format!("protobuf encoding: {e}")))
}

/// Export a checkpoint to ONNX bytes with this build's metadata for its task.
pub fn export(ckpt: &Checkpoint) -> Result<Vec<u8>> {
    let layout = ckpt.config.layout().map_err(Error::Export)?;
    let meta = PolicyMetadata::for_layout(layout, ckpt.ponr_window_s, ckpt.tau_star_s);
    to_bytes(&build(ckpt, &meta)?)
}

/// Export to a file, atomically (temporary file, then rename).
pub fn export_to_file(ckpt: &Checkpoint, path: &std::path::Path) -> Result<()> {
    crate::write_atomically(path, &export(ckpt)?)
}
