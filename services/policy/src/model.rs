//! The ONNX model, run with tract: inputs and outputs bound by name, shapes checked against
//! the spec, recurrent state carried between steps.

use std::path::Path;
use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::Factoid;

use crate::spec::PolicySpec;
use crate::PolicyError;

/// Shape of one bound tensor, as reported by [`OnnxPolicy::io`].
#[derive(Debug, Clone, PartialEq)]
pub struct TensorInfo {
    /// ONNX name.
    pub name: String,
    /// Role: "observation", "action", "state in", "state out".
    pub role: &'static str,
    /// Concrete shape (batch 1).
    pub shape: Vec<usize>,
}

struct State {
    /// Current value, fed to the model input.
    value: Arc<Tensor>,
    /// Output slot of the model that produces the next value.
    output: usize,
    len: usize,
}

/// What loading a model produces before any run state: shared by every policy of the
/// process that loads the same file with the same bindings.
#[derive(Clone)]
struct Compiled {
    plan: Arc<TypedRunnableModel>,
    io: Vec<TensorInfo>,
    /// (model output that produces it, shape) of each recurrent state.
    states: Vec<(usize, Vec<usize>)>,
}

/// Optimised plans by file and bindings (start-up only: never touched by a step).
static COMPILED: std::sync::Mutex<Vec<(String, Compiled)>> = std::sync::Mutex::new(Vec::new());
/// Plans kept at most (oldest dropped first).
const COMPILED_MAX: usize = 8;

/// A loaded, optimised model with its spawned run state.
pub struct OnnxPolicy {
    plan: Arc<TypedRunnableModel>,
    run: TypedSimpleState,
    obs: Arc<Tensor>,
    obs_len: usize,
    states: Vec<State>,
    io: Vec<TensorInfo>,
    /// Steps whose input tensors were still shared after a run and had to be reallocated.
    input_reallocations: u64,
}

fn model_err(path: &Path, what: impl std::fmt::Display) -> PolicyError {
    PolicyError::Model {
        path: path.to_path_buf(),
        reason: what.to_string(),
    }
}

fn dims_of(fact: &InferenceFact) -> Option<Vec<Option<usize>>> {
    let typed = TypedFact::try_from(fact).ok();
    match typed {
        Some(t) => Some(
            t.shape
                .dims()
                .iter()
                .map(|d| d.as_i64().map(|x| x as usize))
                .collect(),
        ),
        None => {
            // Partially known: rank known, some dims symbolic.
            let dims: Vec<Option<usize>> = fact
                .shape
                .dims()
                .map(|d| d.concretize().and_then(|d| d.as_i64()).map(|x| x as usize))
                .collect();
            if fact.shape.is_open() {
                None
            } else {
                Some(dims)
            }
        }
    }
}

fn fmt_dims(d: &[Option<usize>]) -> String {
    let v: Vec<String> = d
        .iter()
        .map(|x| x.map(|x| x.to_string()).unwrap_or_else(|| "?".into()))
        .collect();
    format!("[{}]", v.join(", "))
}

impl OnnxPolicy {
    /// Load the spec's model, bind its inputs and outputs by name, check their shapes against
    /// the spec (observation [1, obs_len], action 12 values, each state output shaped like
    /// its input), optimise it and spawn its run state.
    ///
    /// The optimised plan is kept for the life of the process, keyed by the file (path,
    /// size, modification time) and the bindings: `doggy-rt eval` starts a policy per trial,
    /// and optimising the same model again was 2 % of a trial's wall time. Each policy gets
    /// its own run state and tensors; only the immutable plan is shared.
    pub fn load(spec: &PolicySpec, obs_len: usize) -> Result<Self, PolicyError> {
        let path = spec.model_path();
        if !path.is_file() {
            return Err(PolicyError::spec(
                "model.path",
                format!("expected an ONNX file, `{}` does not exist", path.display()),
            ));
        }
        let key = std::fs::metadata(&path).ok().map(|m| {
            format!(
                "{}|{}|{:?}|{obs_len}|{}|{}|{:?}",
                path.display(),
                m.len(),
                m.modified().ok(),
                spec.model.observation,
                spec.model.action,
                spec.model
                    .state
                    .iter()
                    .map(|s| (&s.input, &s.output))
                    .collect::<Vec<_>>()
            )
        });
        let cached = key.as_ref().and_then(|k| {
            let cache = COMPILED.lock().unwrap_or_else(|p| p.into_inner());
            cache.iter().find(|(ck, _)| ck == k).map(|(_, c)| c.clone())
        });
        let compiled = match cached {
            Some(c) => c,
            None => {
                let c = Self::compile(spec, obs_len, &path)?;
                if let Some(k) = key {
                    let mut cache = COMPILED.lock().unwrap_or_else(|p| p.into_inner());
                    if cache.len() >= COMPILED_MAX {
                        cache.remove(0);
                    }
                    cache.push((k, c.clone()));
                }
                c
            }
        };
        let err = |w: String| model_err(&path, w);
        let mut states = Vec::with_capacity(compiled.states.len());
        for (output, shape) in &compiled.states {
            states.push(State {
                value: Arc::new(Tensor::zero::<f32>(shape).map_err(|e| err(e.to_string()))?),
                output: *output,
                len: shape.iter().product(),
            });
        }
        let run = compiled.plan.spawn().map_err(|e| err(format!("{e:#}")))?;
        let obs = Arc::new(Tensor::zero::<f32>(&[1, obs_len]).map_err(|e| err(e.to_string()))?);
        Ok(Self {
            plan: compiled.plan,
            run,
            obs,
            obs_len,
            states,
            io: compiled.io,
            input_reallocations: 0,
        })
    }

    /// Read, bind, check and optimise the model (what [`OnnxPolicy::load`] caches).
    fn compile(spec: &PolicySpec, obs_len: usize, path: &Path) -> Result<Compiled, PolicyError> {
        let path = path.to_path_buf();
        let err = |w: String| model_err(&path, w);
        let mut model = tract_onnx::onnx()
            .model_for_path(&path)
            .map_err(|e| err(format!("could not read the ONNX model: {e:#}")))?;

        // Inputs, by name.
        let input_names: Vec<String> = model
            .input_outlets()
            .map_err(|e| err(e.to_string()))?
            .iter()
            .map(|o| model.node(o.node).name.clone())
            .collect();
        let output_names: Vec<String> = model
            .output_outlets()
            .map_err(|e| err(e.to_string()))?
            .iter()
            .map(|o| {
                model
                    .outlet_label(*o)
                    .map(str::to_string)
                    .unwrap_or_else(|| model.node(o.node).name.clone())
            })
            .collect();
        let mut bound_inputs = vec![spec.model.observation.clone()];
        bound_inputs.extend(spec.model.state.iter().map(|s| s.input.clone()));
        let mut bound_outputs = vec![spec.model.action.clone()];
        bound_outputs.extend(spec.model.state.iter().map(|s| s.output.clone()));
        let fields_in = std::iter::once("model.observation".to_string())
            .chain((0..spec.model.state.len()).map(|i| format!("model.state[{i}].input")));
        for (name, field) in bound_inputs.iter().zip(fields_in) {
            if !input_names.contains(name) {
                return Err(PolicyError::spec(
                    &field,
                    format!(
                        "the model has no input `{name}`; its inputs are {input_names:?} ({})",
                        path.display()
                    ),
                ));
            }
        }
        let fields_out = std::iter::once("model.action".to_string())
            .chain((0..spec.model.state.len()).map(|i| format!("model.state[{i}].output")));
        for (name, field) in bound_outputs.iter().zip(fields_out) {
            if !output_names.contains(name) {
                return Err(PolicyError::spec(
                    &field,
                    format!(
                        "the model has no output `{name}`; its outputs are {output_names:?} ({})",
                        path.display()
                    ),
                ));
            }
        }
        for name in &input_names {
            if !bound_inputs.contains(name) {
                return Err(PolicyError::spec(
                    "model",
                    format!(
                        "model input `{name}` is not bound: name it in `observation` or a [[model.state]] `input`"
                    ),
                ));
            }
        }
        let mut uniq = bound_inputs.clone();
        uniq.sort();
        uniq.dedup();
        if uniq.len() != bound_inputs.len() {
            return Err(PolicyError::spec("model", "an input is bound twice"));
        }

        // Declared shapes, checked before anything runs.
        let declared = |model: &InferenceModel,
                        name: &str|
         -> Result<Option<Vec<Option<usize>>>, PolicyError> {
            let id = model
                .node_id_by_name(name)
                .map_err(|e| err(e.to_string()))?;
            let fact = model
                .outlet_fact(OutletId::new(id, 0))
                .map_err(|e| err(e.to_string()))?;
            if let Some(dt) = fact.datum_type.concretize() {
                if dt != f32::datum_type() {
                    return Err(err(format!(
                        "input `{name}` is {dt:?}; the runtime feeds f32"
                    )));
                }
            }
            Ok(dims_of(fact))
        };
        let obs_dims = declared(&model, &spec.model.observation)?;
        if let Some(d) = &obs_dims {
            let ok =
                d.len() == 2 && d[0].is_none_or(|b| b == 1) && d[1].is_none_or(|n| n == obs_len);
            if !ok {
                return Err(PolicyError::Shape(format!(
                    "model input `{}` is {} but the spec's observation is [1, {obs_len}] ({} terms; sizes × history add up to {obs_len})",
                    spec.model.observation,
                    fmt_dims(d),
                    spec.observation.len()
                )));
            }
        }
        let mut state_shapes = Vec::new();
        for (i, s) in spec.model.state.iter().enumerate() {
            let d = declared(&model, &s.input)?.ok_or_else(|| {
                PolicyError::Shape(format!(
                    "model.state[{i}]: input `{}` has no declared rank; the runtime needs its shape",
                    s.input
                ))
            })?;
            // Symbolic dims are the batch: 1.
            let shape: Vec<usize> = d.iter().map(|x| x.unwrap_or(1)).collect();
            state_shapes.push(shape);
        }

        // Fix the input facts (batch 1) and the output order, then optimise.
        let mut ordered = vec![spec.model.observation.clone()];
        ordered.extend(spec.model.state.iter().map(|s| s.input.clone()));
        model
            .set_input_names(&ordered)
            .map_err(|e| err(format!("{e:#}")))?;
        model
            .set_input_fact(
                0,
                InferenceFact::dt_shape(f32::datum_type(), tvec![1, obs_len]),
            )
            .map_err(|e| err(format!("{e:#}")))?;
        for (i, shape) in state_shapes.iter().enumerate() {
            model
                .set_input_fact(
                    i + 1,
                    InferenceFact::dt_shape(f32::datum_type(), shape.clone()),
                )
                .map_err(|e| err(format!("{e:#}")))?;
        }
        model
            .select_outputs_by_name(&bound_outputs)
            .map_err(|e| err(format!("{e:#}")))?;
        let typed = model
            .into_optimized()
            .map_err(|e| err(format!("could not type and optimise the model: {e:#}")))?;

        let mut io = vec![TensorInfo {
            name: spec.model.observation.clone(),
            role: "observation",
            shape: vec![1, obs_len],
        }];
        let out_shape = |ix: usize| -> Result<Vec<usize>, PolicyError> {
            let f = typed.output_fact(ix).map_err(|e| err(e.to_string()))?;
            if f.datum_type != f32::datum_type() {
                return Err(PolicyError::Shape(format!(
                    "model output `{}` is {:?}, expected f32",
                    bound_outputs[ix], f.datum_type
                )));
            }
            f.shape.as_concrete().map(|s| s.to_vec()).ok_or_else(|| {
                PolicyError::Shape(format!(
                    "model output `{}` has a symbolic shape {:?} with batch 1",
                    bound_outputs[ix], f.shape
                ))
            })
        };
        let action_shape = out_shape(0)?;
        let n: usize = action_shape.iter().product();
        let leading_ones = action_shape.iter().rev().skip(1).all(|d| *d == 1);
        if n != doggy_contract::NUM_JOINTS || !leading_ones {
            return Err(PolicyError::Shape(format!(
                "model output `{}` is {:?}; expected {} actions ([1, {}])",
                spec.model.action,
                action_shape,
                doggy_contract::NUM_JOINTS,
                doggy_contract::NUM_JOINTS
            )));
        }
        io.push(TensorInfo {
            name: spec.model.action.clone(),
            role: "action",
            shape: action_shape,
        });
        let mut states = Vec::new();
        for (i, (s, shape)) in spec.model.state.iter().zip(&state_shapes).enumerate() {
            let out = out_shape(i + 1)?;
            if &out != shape {
                return Err(PolicyError::Shape(format!(
                    "model.state[{i}]: output `{}` is {out:?} but input `{}` is {shape:?}; a state must keep its shape",
                    s.output, s.input
                )));
            }
            io.push(TensorInfo {
                name: s.input.clone(),
                role: "state in",
                shape: shape.clone(),
            });
            io.push(TensorInfo {
                name: s.output.clone(),
                role: "state out",
                shape: out,
            });
            states.push((i + 1, shape.clone()));
        }
        let plan = typed
            .into_runnable()
            .map_err(|e| err(format!("could not plan the model: {e:#}")))?;
        Ok(Compiled { plan, io, states })
    }

    /// The bound tensors and their shapes.
    pub fn io(&self) -> &[TensorInfo] {
        &self.io
    }

    /// Observation length.
    pub fn obs_len(&self) -> usize {
        self.obs_len
    }

    /// Zero every recurrent state.
    pub fn reset(&mut self) {
        for s in &mut self.states {
            write_f32(&mut s.value, None, &mut self.input_reallocations);
        }
    }

    /// Times an input tensor had to be reallocated because tract still held it.
    pub fn input_reallocations(&self) -> u64 {
        self.input_reallocations
    }

    /// The current value of state `i` (for tests and reports).
    pub fn state_value(&self, i: usize) -> Option<&[f32]> {
        let s = self.states.get(i)?;
        s.value.try_as_plain_ram().ok()?.as_slice::<f32>().ok()
    }

    /// One step: `obs` in, 12 actions out. The recurrent states advance only if every output
    /// value is finite; otherwise `Ok(false)` is returned and nothing changes (the caller falls
    /// back).
    pub fn step(&mut self, obs: &[f32], actions: &mut [f32; 12]) -> Result<bool, PolicyError> {
        write_f32(&mut self.obs, Some(obs), &mut self.input_reallocations);
        let mut inputs: TVec<TValue> = tvec![TValue::from_const(self.obs.clone())];
        for s in &self.states {
            inputs.push(TValue::from_const(s.value.clone()));
        }
        let outputs = self
            .run
            .run(inputs)
            .map_err(|e| PolicyError::Run(format!("{e:#}")))?;
        let slice = |ix: usize| -> Result<&[f32], PolicyError> {
            outputs[ix]
                .try_as_plain_ram()
                .and_then(|v| v.as_slice::<f32>())
                .map_err(|e| PolicyError::Run(format!("{e:#}")))
        };
        let a = slice(0)?;
        if a.len() != actions.len() {
            return Err(PolicyError::Run(format!("{} actions out", a.len())));
        }
        let mut finite = a.iter().all(|x| x.is_finite());
        for s in &self.states {
            let v = slice(s.output)?;
            finite &= v.len() == s.len && v.iter().all(|x| x.is_finite());
        }
        if !finite {
            return Ok(false);
        }
        actions.copy_from_slice(a);
        for s in &mut self.states {
            let v = outputs[s.output]
                .try_as_plain_ram()
                .and_then(|v| v.as_slice::<f32>())
                .map_err(|e| PolicyError::Run(format!("{e:#}")))?;
            write_f32(&mut s.value, Some(v), &mut self.input_reallocations);
        }
        Ok(true)
    }

    /// The optimised plan (for reports).
    pub fn node_count(&self) -> usize {
        self.plan.model().nodes().len()
    }
}

/// Overwrite an input tensor in place (`None`: zeros), reallocating only if tract still holds
/// a reference to it.
fn write_f32(t: &mut Arc<Tensor>, src: Option<&[f32]>, reallocations: &mut u64) {
    if Arc::get_mut(t).is_none() {
        *reallocations += 1;
        *t = Arc::new((**t).clone());
    }
    let tensor = Arc::get_mut(t).expect("unique after clone");
    let view = tensor.try_as_plain_ram_mut();
    if let Ok(mut view) = view {
        if let Ok(dst) = view.as_slice_mut::<f32>() {
            match src {
                Some(src) => dst.copy_from_slice(src),
                None => dst.fill(0.0),
            }
        }
    }
}
