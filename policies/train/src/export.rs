//! Export to what the runtime loads: an ONNX graph (written with tract-onnx's own protobuf
//! types, opset 17) and a copy of the deploy spec beside it, then a check that tract, loading
//! the file as `doggy-rt` does, gives the trainer's actions.
//!
//! The graph takes the spec's raw observation and normalises it itself as the trainer does
//! (`Sub` mean, `Mul` 1/σ, `Clip` ±5):
//! - MLP: `obs [1, N]` → normalise → Gemm/Elu … → `actions [1, 12]`;
//! - GRU: `obs [1, N]`, `h_in [1, 1, H]` → normalise → Unsqueeze → GRU
//!   (`linear_before_reset = 1`) → `h_out [1, 1, H]` → Reshape `[1, H]` → Gemm/Elu … →
//!   `actions [1, 12]`, the layout of `policies/doggybot_gru.onnx`.

use std::path::{Path, PathBuf};

use candle_core::Tensor;
use prost::Message;
use tract_onnx::pb;

use crate::net::{ActorNet, Mlp, NORM_CLIP};
use crate::ppo::Trainer;
use crate::TrainError;

const OPSET: i64 = 17;

fn f32s(t: &Tensor) -> Result<Vec<f32>, TrainError> {
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

struct Graph {
    nodes: Vec<pb::NodeProto>,
    inits: Vec<pb::TensorProto>,
    n: usize,
}

fn attr_int(name: &str, v: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

fn attr_float(name: &str, v: f32) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Float as i32,
        f: v,
        ..Default::default()
    }
}

fn value_info(name: &str, shape: &[i64]) -> pb::ValueInfoProto {
    let dim = shape
        .iter()
        .map(|&d| pb::tensor_shape_proto::Dimension {
            value: Some(pb::tensor_shape_proto::dimension::Value::DimValue(d)),
            ..Default::default()
        })
        .collect();
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: Some(pb::TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

impl Graph {
    fn new() -> Self {
        Self {
            nodes: Vec::new(),
            inits: Vec::new(),
            n: 0,
        }
    }

    fn name(&mut self, stem: &str) -> String {
        self.n += 1;
        format!("{stem}_{}", self.n)
    }

    fn f32_const(&mut self, stem: &str, data: Vec<f32>, dims: &[i64]) -> String {
        let name = self.name(stem);
        self.inits.push(pb::TensorProto {
            dims: dims.to_vec(),
            data_type: pb::tensor_proto::DataType::Float as i32,
            float_data: data,
            name: name.clone(),
            ..Default::default()
        });
        name
    }

    fn i64_const(&mut self, stem: &str, data: Vec<i64>) -> String {
        let name = self.name(stem);
        self.inits.push(pb::TensorProto {
            dims: vec![data.len() as i64],
            data_type: pb::tensor_proto::DataType::Int64 as i32,
            int64_data: data,
            name: name.clone(),
            ..Default::default()
        });
        name
    }

    fn op(
        &mut self,
        op: &str,
        inputs: &[&str],
        outputs: Option<&[&str]>,
        attribute: Vec<pb::AttributeProto>,
    ) -> String {
        let outs: Vec<String> = match outputs {
            Some(o) => o.iter().map(|s| s.to_string()).collect(),
            None => vec![self.name(&op.to_lowercase())],
        };
        let first = outs[0].clone();
        let name = self.name(&format!("{op}_node"));
        self.nodes.push(pb::NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: outs,
            name,
            op_type: op.into(),
            attribute,
            ..Default::default()
        });
        first
    }

    fn gemm(&mut self, x: &str, w: Vec<f32>, b: Vec<f32>, out: usize, inp: usize) -> String {
        let wn = self.f32_const("w", w, &[out as i64, inp as i64]);
        let bn = self.f32_const("b", b, &[out as i64]);
        self.op("Gemm", &[x, &wn, &bn], None, vec![attr_int("transB", 1)])
    }

    /// ELU between layers, none after the last.
    fn mlp(&mut self, x: &str, mlp: &Mlp, out_name: &str) -> Result<(), TrainError> {
        let mut cur = x.to_string();
        let n = mlp.layers.len();
        for (i, l) in mlp.layers.iter().enumerate() {
            let (o, inp) = (l.w.dims()[0], l.w.dims()[1]);
            let (w, b) = (f32s(l.w.as_tensor())?, f32s(l.b.as_tensor())?);
            cur = self.gemm(&cur, w, b, o, inp);
            if i + 1 < n {
                cur = self.op("Elu", &[&cur], None, vec![attr_float("alpha", 1.0)]);
            }
        }
        self.op("Identity", &[&cur], Some(&[out_name]), vec![]);
        Ok(())
    }
}

/// `Sub` mean, `Mul` 1/σ, `Clip` ±[`NORM_CLIP`] on `obs`: the trainer's normalisation.
fn normalise(g: &mut Graph, trainer: &Trainer) -> String {
    let n = &trainer.ac.obs_norm;
    let len = n.mean.len() as i64;
    let mean = g.f32_const(
        "obs_mean",
        n.mean.iter().map(|&v| v as f32).collect(),
        &[1, len],
    );
    let inv = g.f32_const(
        "obs_inv_std",
        n.inv_std().iter().map(|&v| v as f32).collect(),
        &[1, len],
    );
    let lo = g.f32_const("clip_lo", vec![-NORM_CLIP as f32], &[]);
    let hi = g.f32_const("clip_hi", vec![NORM_CLIP as f32], &[]);
    let centred = g.op("Sub", &["obs", &mean], None, vec![]);
    let scaled = g.op("Mul", &[&centred, &inv], None, vec![]);
    g.op("Clip", &[&scaled, &lo, &hi], None, vec![])
}

/// The actor as an ONNX model (bytes).
pub fn onnx_bytes(trainer: &Trainer, name: &str) -> Result<Vec<u8>, TrainError> {
    let obs_len = trainer.shared.obs_len() as i64;
    let mut g = Graph::new();
    let (inputs, outputs) = match &trainer.ac.actor {
        ActorNet::Mlp(mlp) => {
            let x = normalise(&mut g, trainer);
            g.mlp(&x, mlp, "actions")?;
            (
                vec![value_info("obs", &[1, obs_len])],
                vec![value_info("actions", &[1, 12])],
            )
        }
        ActorNet::Gru { gru, head } => {
            let hs = gru.hidden as i64;
            let norm = normalise(&mut g, trainer);
            let axes = g.i64_const("axes", vec![0]);
            let x = g.op("Unsqueeze", &[&norm, &axes], None, vec![]);
            let wn = g.f32_const("gru_w", f32s(gru.w.as_tensor())?, &[1, 3 * hs, obs_len]);
            let rn = g.f32_const("gru_r", f32s(gru.r.as_tensor())?, &[1, 3 * hs, hs]);
            let mut bias = f32s(gru.wb.as_tensor())?;
            bias.extend(f32s(gru.rb.as_tensor())?);
            let bn = g.f32_const("gru_b", bias, &[1, 6 * hs]);
            g.op(
                "GRU",
                &[&x, &wn, &rn, &bn, "", "h_in"],
                Some(&["gru_y", "h_out"]),
                vec![
                    attr_int("hidden_size", hs),
                    attr_int("linear_before_reset", 1),
                ],
            );
            let shape = g.i64_const("shape", vec![1, hs]);
            let feat = g.op("Reshape", &["h_out", &shape], None, vec![]);
            g.mlp(&feat, head, "actions")?;
            (
                vec![
                    value_info("obs", &[1, obs_len]),
                    value_info("h_in", &[1, 1, hs]),
                ],
                vec![
                    value_info("actions", &[1, 12]),
                    value_info("h_out", &[1, 1, hs]),
                ],
            )
        }
    };
    let model = pb::ModelProto {
        ir_version: 8,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "doggy-train".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        graph: Some(pb::GraphProto {
            node: g.nodes,
            name: name.into(),
            initializer: g.inits,
            input: inputs,
            output: outputs,
            ..Default::default()
        }),
        ..Default::default()
    };
    Ok(model.encode_to_vec())
}

/// What an export wrote and how well tract reproduces the trainer.
#[derive(Debug, Clone)]
pub struct ExportReport {
    /// The ONNX file.
    pub onnx: PathBuf,
    /// The spec beside it.
    pub spec: PathBuf,
    /// Largest |action(tract) − action(trainer)| over the checked observations.
    pub max_abs_error: f32,
    /// Observations compared.
    pub compared: usize,
}

/// Write `<dir>/<name>.onnx` and `<dir>/<name>.toml` (the training spec with its name and
/// model path set), then load them with doggy-policy (tract) and compare its actions with the
/// trainer's on `observations` (sequences per environment, run from a reset state).
pub fn export(
    trainer: &Trainer,
    dir: &Path,
    name: &str,
    observations: &[Vec<f32>],
    header: &str,
) -> Result<ExportReport, TrainError> {
    std::fs::create_dir_all(dir).map_err(|e| TrainError::Io {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    })?;
    let onnx = dir.join(format!("{name}.onnx"));
    let spec_path = dir.join(format!("{name}.toml"));
    let bytes = onnx_bytes(trainer, name)?;
    write(&onnx, &bytes)?;
    let spec_text = spec_toml(trainer, name, header)?;
    write(&spec_path, spec_text.as_bytes())?;
    let (max_abs_error, compared) = compare(trainer, &spec_path, observations)?;
    Ok(ExportReport {
        onnx,
        spec: spec_path,
        max_abs_error,
        compared,
    })
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    // Write then rename: a reader (a running eval) never sees half a file.
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| TrainError::Io {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
}

/// The training spec's text with `name` and `[model] path` rewritten, `header` comment lines
/// on top. Only those two keys change: the observation, action law and gains stay exactly
/// what the policy was trained with.
fn spec_toml(trainer: &Trainer, name: &str, header: &str) -> Result<String, TrainError> {
    let src = trainer.cfg.spec_path();
    let text = std::fs::read_to_string(&src).map_err(|e| TrainError::Io {
        path: src.clone(),
        reason: e.to_string(),
    })?;
    let mut doc: toml::Table =
        toml::from_str(&text).map_err(|e| TrainError::Spec(e.to_string()))?;
    doc.insert("name".into(), toml::Value::String(name.into()));
    let model = doc
        .entry("model")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(m) = model {
        m.insert("path".into(), toml::Value::String(format!("{name}.onnx")));
    }
    let body = toml::to_string(&doc).map_err(|e| TrainError::Spec(e.to_string()))?;
    let mut out = String::new();
    for line in header.lines() {
        out.push_str("# ");
        out.push_str(line);
        out.push('\n');
    }
    out.push_str(&body);
    Ok(out)
}

/// Run the exported spec through doggy-policy's own model loader (tract, as the runtime) on
/// the observation sequences and compare with the trainer's mean actions.
pub fn compare(
    trainer: &Trainer,
    spec_path: &Path,
    observations: &[Vec<f32>],
) -> Result<(f32, usize), TrainError> {
    let spec =
        doggy_policy::PolicySpec::load(spec_path).map_err(|e| TrainError::Spec(e.to_string()))?;
    let ol = trainer.shared.obs_len();
    let mut model =
        doggy_policy::OnnxPolicy::load(&spec, ol).map_err(|e| TrainError::Spec(e.to_string()))?;
    let hs = trainer.ac.hidden().unwrap_or(0);
    let mut max_err = 0.0f32;
    let mut compared = 0;
    for seq in observations {
        model.reset();
        let mut hidden = vec![0.0f32; hs];
        for obs in seq.chunks_exact(ol) {
            let mine = trainer.act_mean(obs, &mut hidden)?;
            let mut theirs = [0.0f32; 12];
            let ok = model
                .step(obs, &mut theirs)
                .map_err(|e| TrainError::Spec(e.to_string()))?;
            if !ok {
                return Err(TrainError::Spec(
                    "the exported model gave a non-finite action".into(),
                ));
            }
            for (a, b) in mine.iter().zip(theirs) {
                max_err = max_err.max((a - b).abs());
            }
            compared += 1;
        }
    }
    Ok((max_err, compared))
}
