//! The actor-critic networks in candle: MLP and GRU actors with a learned Gaussian action
//! noise, an MLP critic on the actor's observation plus privileged state, running observation
//! normalisation, and a checkpointable Adam.
//!
//! Layouts are the ONNX ones so the export is a copy: a linear layer's weight is
//! `[out, in]` (Gemm with transB = 1); the GRU's `W` is `[3H, I]`, `R` is `[3H, H]`, biases
//! `Wb`, `Rb` are `[3H]`, gates in the order z, r, h, with `linear_before_reset = 1`:
//! `z = σ(W_z x + Wb_z + R_z h + Rb_z)`, `r = σ(W_r x + Wb_r + R_r h + Rb_r)`,
//! `n = tanh(W_h x + Wb_h + r ⊙ (R_h h + Rb_h))`, `h' = (1 − z) ⊙ n + z ⊙ h`.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, Var, D};
use doggy_rng::SplitMix64;
use rayon::prelude::*;

use crate::config::{Backbone, NetworkConfig};

/// candle's result.
pub type CResult<T> = candle_core::Result<T>;

/// The device everything runs on.
pub const DEV: Device = Device::Cpu;

/// Standard normal draws (Box–Muller) from a seeded generator.
pub fn normal(rng: &mut SplitMix64) -> f64 {
    let u1 = rng.next_f64().max(1e-300);
    let u2 = rng.next_f64();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn var_from(data: Vec<f32>, shape: &[usize]) -> CResult<Var> {
    Var::from_tensor(&Tensor::from_vec(data, shape, &DEV)?)
}

/// A linear layer `y = x Wᵀ + b`.
pub struct Linear {
    /// `[out, in]`.
    pub w: Var,
    /// `[out]`.
    pub b: Var,
}

impl Linear {
    /// Orthogonal-like init: Gaussian scaled by `gain / sqrt(in)`, zero bias.
    fn new(inp: usize, out: usize, gain: f64, rng: &mut SplitMix64) -> CResult<Self> {
        let s = gain / (inp as f64).sqrt();
        let w: Vec<f32> = (0..inp * out).map(|_| (normal(rng) * s) as f32).collect();
        Ok(Self {
            w: var_from(w, &[out, inp])?,
            b: var_from(vec![0.0; out], &[out])?,
        })
    }

    /// Apply to a `[batch, in]` tensor.
    pub fn forward(&self, x: &Tensor) -> CResult<Tensor> {
        x.matmul(&self.w.as_tensor().t()?)?
            .broadcast_add(self.b.as_tensor())
    }

    fn vars(&self, prefix: &str, out: &mut Vec<(String, Var)>) {
        out.push((format!("{prefix}.w"), self.w.clone()));
        out.push((format!("{prefix}.b"), self.b.clone()));
    }
}

/// Linear layers with ELU between them and none after the last.
pub struct Mlp {
    /// The layers, input first.
    pub layers: Vec<Linear>,
}

impl Mlp {
    fn new(sizes: &[usize], out_gain: f64, rng: &mut SplitMix64) -> CResult<Self> {
        let n = sizes.len() - 1;
        let layers = (0..n)
            .map(|i| {
                let gain = if i + 1 == n { out_gain } else { 2f64.sqrt() };
                Linear::new(sizes[i], sizes[i + 1], gain, rng)
            })
            .collect::<CResult<_>>()?;
        Ok(Self { layers })
    }

    /// Apply to a `[batch, in]` tensor.
    pub fn forward(&self, x: &Tensor) -> CResult<Tensor> {
        let mut x = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(&x)?;
            if i + 1 < self.layers.len() {
                x = x.elu(1.0)?;
            }
        }
        Ok(x)
    }

    fn vars(&self, prefix: &str, out: &mut Vec<(String, Var)>) {
        for (i, l) in self.layers.iter().enumerate() {
            l.vars(&format!("{prefix}.{i}"), out);
        }
    }
}

/// One GRU layer in the ONNX layout (see the module docs).
pub struct Gru {
    /// `[3H, I]`.
    pub w: Var,
    /// `[3H, H]`.
    pub r: Var,
    /// `[3H]`.
    pub wb: Var,
    /// `[3H]`.
    pub rb: Var,
    /// Hidden size.
    pub hidden: usize,
}

impl Gru {
    fn new(inp: usize, hidden: usize, rng: &mut SplitMix64) -> CResult<Self> {
        let sw = 1.0 / (inp as f64).sqrt();
        let sr = 1.0 / (hidden as f64).sqrt();
        let w: Vec<f32> = (0..3 * hidden * inp)
            .map(|_| (normal(rng) * sw) as f32)
            .collect();
        let r: Vec<f32> = (0..3 * hidden * hidden)
            .map(|_| (normal(rng) * sr) as f32)
            .collect();
        Ok(Self {
            w: var_from(w, &[3 * hidden, inp])?,
            r: var_from(r, &[3 * hidden, hidden])?,
            wb: var_from(vec![0.0; 3 * hidden], &[3 * hidden])?,
            rb: var_from(vec![0.0; 3 * hidden], &[3 * hidden])?,
            hidden,
        })
    }

    /// One step: `x` `[B, I]`, `h` `[B, H]` → `h'` `[B, H]`.
    pub fn step(&self, x: &Tensor, h: &Tensor) -> CResult<Tensor> {
        let hs = self.hidden;
        let gx = x
            .matmul(&self.w.as_tensor().t()?)?
            .broadcast_add(self.wb.as_tensor())?;
        let gh = h
            .matmul(&self.r.as_tensor().t()?)?
            .broadcast_add(self.rb.as_tensor())?;
        let z = candle_nn::ops::sigmoid(&(gx.narrow(1, 0, hs)? + gh.narrow(1, 0, hs)?)?)?;
        let r = candle_nn::ops::sigmoid(&(gx.narrow(1, hs, hs)? + gh.narrow(1, hs, hs)?)?)?;
        let n = (gx.narrow(1, 2 * hs, hs)? + (r * gh.narrow(1, 2 * hs, hs)?)?)?.tanh()?;
        // h' = n + z ⊙ (h − n)
        &n + (z * (h - &n)?)?
    }

    fn vars(&self, prefix: &str, out: &mut Vec<(String, Var)>) {
        out.push((format!("{prefix}.w"), self.w.clone()));
        out.push((format!("{prefix}.r"), self.r.clone()));
        out.push((format!("{prefix}.wb"), self.wb.clone()));
        out.push((format!("{prefix}.rb"), self.rb.clone()));
    }
}

/// Running mean and variance of a stream of vectors (Chan et al.'s parallel update).
#[derive(Debug, Clone, PartialEq)]
pub struct RunningNorm {
    /// Mean per component.
    pub mean: Vec<f64>,
    /// Variance per component.
    pub var: Vec<f64>,
    /// Samples seen.
    pub count: f64,
}

/// Standard deviations below this are treated as this: a component that barely moved in
/// training (a constant slot, a target that was seldom seen) must not turn a small deviation
/// into a huge input.
pub const MIN_STD: f64 = 0.05;
/// Normalised inputs are clipped to ±this (as SB3's VecNormalize does): one outlier reading
/// cannot saturate the network.
pub const NORM_CLIP: f64 = 5.0;

impl RunningNorm {
    /// Identity statistics for `n` components.
    pub fn new(n: usize) -> Self {
        Self {
            mean: vec![0.0; n],
            var: vec![1.0; n],
            count: 0.0,
        }
    }

    /// Fold in a batch of rows of `n` values.
    pub fn update(&mut self, rows: &[f32]) {
        let n = self.mean.len();
        let m = (rows.len() / n) as f64;
        if m == 0.0 {
            return;
        }
        let mut bm = vec![0.0; n];
        for row in rows.chunks_exact(n) {
            for (a, &x) in bm.iter_mut().zip(row) {
                *a += f64::from(x);
            }
        }
        bm.iter_mut().for_each(|a| *a /= m);
        let mut bv = vec![0.0; n];
        for row in rows.chunks_exact(n) {
            for ((a, &x), mu) in bv.iter_mut().zip(row).zip(&bm) {
                let d = f64::from(x) - mu;
                *a += d * d;
            }
        }
        bv.iter_mut().for_each(|a| *a /= m);
        let total = self.count + m;
        for i in 0..n {
            let delta = bm[i] - self.mean[i];
            let m2 = self.var[i] * self.count + bv[i] * m + delta * delta * self.count * m / total;
            self.mean[i] += delta * m / total;
            self.var[i] = m2 / total;
        }
        self.count = total;
    }

    /// 1 / max(std, [`MIN_STD`]) per component.
    pub fn inv_std(&self) -> Vec<f64> {
        self.var
            .iter()
            .map(|v| 1.0 / v.sqrt().max(MIN_STD))
            .collect()
    }

    /// `(mean, 1/std)` as `[1, n]` tensors.
    pub fn tensors(&self) -> CResult<(Tensor, Tensor)> {
        let n = self.mean.len();
        let mean: Vec<f32> = self.mean.iter().map(|&v| v as f32).collect();
        let inv: Vec<f32> = self.inv_std().iter().map(|&v| v as f32).collect();
        Ok((
            Tensor::from_vec(mean, (1, n), &DEV)?,
            Tensor::from_vec(inv, (1, n), &DEV)?,
        ))
    }
}

/// The actor's backbone.
pub enum ActorNet {
    /// Observation → MLP → action mean.
    Mlp(Mlp),
    /// Observation → GRU → MLP head → action mean.
    Gru {
        /// The recurrent layer.
        gru: Gru,
        /// The head.
        head: Mlp,
    },
}

/// Actor, action noise and critic, with their input normalisers.
pub struct ActorCritic {
    /// The actor.
    pub actor: ActorNet,
    /// log σ of the action noise, `[12]`.
    pub log_std: Var,
    /// The critic.
    pub critic: Mlp,
    /// Actor input statistics.
    pub obs_norm: RunningNorm,
    /// Critic input statistics.
    pub critic_norm: RunningNorm,
    /// Floor of σ.
    pub min_std: f64,
    /// Ceiling of σ.
    pub max_std: f64,
    /// Number of actions.
    pub actions: usize,
}

impl ActorCritic {
    /// Fresh networks for `obs_len` actor inputs, `critic_len` critic inputs, 12 actions.
    pub fn new(
        cfg: &NetworkConfig,
        obs_len: usize,
        critic_len: usize,
        actions: usize,
        seed: u64,
    ) -> CResult<Self> {
        let mut rng = SplitMix64::new(seed ^ 0xA11C_E000);
        let actor = match cfg.backbone {
            Backbone::Mlp => {
                let mut sizes = vec![obs_len];
                sizes.extend(&cfg.actor_hidden);
                sizes.push(actions);
                ActorNet::Mlp(Mlp::new(&sizes, 0.01, &mut rng)?)
            }
            Backbone::Gru => {
                let gru = Gru::new(obs_len, cfg.gru_hidden, &mut rng)?;
                let mut sizes = vec![cfg.gru_hidden];
                sizes.extend(&cfg.actor_hidden);
                sizes.push(actions);
                ActorNet::Gru {
                    gru,
                    head: Mlp::new(&sizes, 0.01, &mut rng)?,
                }
            }
        };
        let mut sizes = vec![critic_len];
        sizes.extend(&cfg.critic_hidden);
        sizes.push(1);
        let critic = Mlp::new(&sizes, 1.0, &mut rng)?;
        Ok(Self {
            actor,
            log_std: var_from(vec![cfg.init_std.ln() as f32; actions], &[actions])?,
            critic,
            obs_norm: RunningNorm::new(obs_len),
            critic_norm: RunningNorm::new(critic_len),
            min_std: cfg.min_std,
            max_std: cfg.max_std,
            actions,
        })
    }

    /// GRU hidden size, or `None` for a feed-forward actor.
    pub fn hidden(&self) -> Option<usize> {
        match &self.actor {
            ActorNet::Mlp(_) => None,
            ActorNet::Gru { gru, .. } => Some(gru.hidden),
        }
    }

    /// Every trainable parameter with a stable name.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut v = Vec::new();
        match &self.actor {
            ActorNet::Mlp(m) => m.vars("actor", &mut v),
            ActorNet::Gru { gru, head } => {
                gru.vars("actor.gru", &mut v);
                head.vars("actor.head", &mut v);
            }
        }
        v.push(("log_std".into(), self.log_std.clone()));
        self.critic.vars("critic", &mut v);
        v
    }

    /// Normalise actor inputs `[B, n]` (then clip to ±[`NORM_CLIP`]).
    pub fn norm_obs(&self, x: &Tensor) -> CResult<Tensor> {
        let (m, s) = self.obs_norm.tensors()?;
        x.broadcast_sub(&m)?
            .broadcast_mul(&s)?
            .clamp(-NORM_CLIP, NORM_CLIP)
    }

    /// Normalise critic inputs `[B, n]` (then clip to ±[`NORM_CLIP`]).
    pub fn norm_critic(&self, x: &Tensor) -> CResult<Tensor> {
        let (m, s) = self.critic_norm.tensors()?;
        x.broadcast_sub(&m)?
            .broadcast_mul(&s)?
            .clamp(-NORM_CLIP, NORM_CLIP)
    }

    /// Action mean for normalised inputs `[B, n]` (feed-forward) or one step of the GRU
    /// with hidden `h` `[B, H]` (returns the new hidden state too).
    pub fn actor_step(&self, x: &Tensor, h: Option<&Tensor>) -> CResult<(Tensor, Option<Tensor>)> {
        match (&self.actor, h) {
            (ActorNet::Mlp(m), _) => Ok((m.forward(x)?, None)),
            (ActorNet::Gru { gru, head }, Some(h)) => {
                let h2 = gru.step(x, h)?;
                Ok((head.forward(&h2)?, Some(h2)))
            }
            (ActorNet::Gru { .. }, None) => Err(candle_core::Error::Msg(
                "GRU actor stepped without a hidden state".into(),
            )),
        }
    }

    /// σ of the action noise, `[12]`, within `[min_std, max_std]`.
    pub fn std(&self) -> CResult<Tensor> {
        self.log_std
            .as_tensor()
            .exp()?
            .maximum(self.min_std)?
            .minimum(self.max_std)
    }

    /// Pull log σ back into `[ln min_std, ln max_std]` after an optimiser step, so that a
    /// parameter pushed past a bound (where [`Self::std`] has no gradient) cannot sit there.
    pub fn clamp_log_std(&self) -> CResult<()> {
        let clamped = self
            .log_std
            .as_tensor()
            .clamp(self.min_std.ln(), self.max_std.ln())?;
        self.log_std.set(&clamped)
    }

    /// Critic values `[B]` for normalised inputs.
    pub fn value(&self, x: &Tensor) -> CResult<Tensor> {
        self.critic.forward(x)?.squeeze(1)
    }

    /// Everything that defines the networks (parameters and normaliser statistics) as named
    /// tensors, for checkpoints.
    pub fn state_tensors(&self) -> CResult<HashMap<String, Tensor>> {
        let mut m: HashMap<String, Tensor> = self
            .named_vars()
            .into_iter()
            .map(|(n, v)| (n, v.as_tensor().clone()))
            .collect();
        for (name, norm) in [
            ("obs_norm", &self.obs_norm),
            ("critic_norm", &self.critic_norm),
        ] {
            let f = |v: &[f64]| Tensor::from_vec(v.to_vec(), v.len(), &DEV);
            m.insert(format!("{name}.mean"), f(&norm.mean)?);
            m.insert(format!("{name}.var"), f(&norm.var)?);
            m.insert(format!("{name}.count"), Tensor::new(&[norm.count], &DEV)?);
        }
        Ok(m)
    }

    /// Make these networks (parameters and normaliser statistics) a copy of `other`'s, which
    /// has the same shape. Copies the values: training `other` afterwards leaves these alone.
    pub fn copy_from(&mut self, other: &ActorCritic) -> CResult<()> {
        let (mine, theirs) = (self.named_vars(), other.named_vars());
        if mine.len() != theirs.len() {
            return Err(candle_core::Error::Msg(format!(
                "copying {} parameters into {}",
                theirs.len(),
                mine.len()
            )));
        }
        for ((name, dst), (_, src)) in mine.iter().zip(&theirs) {
            if dst.dims() != src.dims() {
                return Err(candle_core::Error::Msg(format!(
                    "{name}: copying {:?} into {:?}",
                    src.dims(),
                    dst.dims()
                )));
            }
            dst.set(src.as_tensor())?;
        }
        self.obs_norm.clone_from(&other.obs_norm);
        self.critic_norm.clone_from(&other.critic_norm);
        Ok(())
    }

    /// Load what [`ActorCritic::state_tensors`] saved into networks of the same shape.
    pub fn load_state(&mut self, m: &HashMap<String, Tensor>) -> CResult<()> {
        for (name, var) in self.named_vars() {
            let t = m
                .get(&name)
                .ok_or_else(|| candle_core::Error::Msg(format!("checkpoint lacks {name}")))?;
            if t.dims() != var.dims() {
                return Err(candle_core::Error::Msg(format!(
                    "checkpoint {name} has shape {:?}, the network {:?}",
                    t.dims(),
                    var.dims()
                )));
            }
            var.set(&t.to_dtype(DType::F32)?)?;
        }
        for (name, norm) in [
            ("obs_norm", &mut self.obs_norm),
            ("critic_norm", &mut self.critic_norm),
        ] {
            let get = |k: &str| {
                m.get(&format!("{name}.{k}"))
                    .ok_or_else(|| candle_core::Error::Msg(format!("checkpoint lacks {name}.{k}")))
                    .and_then(|t| t.to_dtype(DType::F64)?.to_vec1::<f64>())
            };
            let mean = get("mean")?;
            if mean.len() != norm.mean.len() {
                return Err(candle_core::Error::Msg(format!(
                    "checkpoint {name} has {} inputs, the network {}",
                    mean.len(),
                    norm.mean.len()
                )));
            }
            norm.mean = mean;
            norm.var = get("var")?;
            norm.count = get("count")?.first().copied().unwrap_or(0.0);
        }
        Ok(())
    }
}

/// Adam (Kingma & Ba) whose moments can be saved and restored, so a resumed run continues
/// exactly where it stopped.
pub struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken.
    pub t: u64,
    /// Learning rate.
    pub lr: f64,
}

impl Adam {
    const B1: f64 = 0.9;
    const B2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    /// An optimizer over `vars`.
    pub fn new(vars: Vec<(String, Var)>, lr: f64) -> CResult<Self> {
        let m = vars
            .iter()
            .map(|(_, v)| v.as_tensor().zeros_like())
            .collect::<CResult<_>>()?;
        let v = vars
            .iter()
            .map(|(_, v)| v.as_tensor().zeros_like())
            .collect::<CResult<_>>()?;
        Ok(Self {
            vars,
            m,
            v,
            t: 0,
            lr,
        })
    }

    /// One step from `grads` (stores of disjoint parameter sets, e.g. actor and critic),
    /// after scaling them to a global norm of at most `max_norm`.
    /// Returns the norm before clipping.
    pub fn step(
        &mut self,
        grads: &[&candle_core::backprop::GradStore],
        max_norm: f64,
    ) -> CResult<f64> {
        let mut sq = 0.0f64;
        let gs: Vec<Option<Tensor>> = self
            .vars
            .iter()
            .map(|(_, v)| grads.iter().find_map(|g| g.get(v.as_tensor())).cloned())
            .collect();
        for g in gs.iter().flatten() {
            sq += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
        let norm = sq.sqrt();
        let scale = if norm > max_norm {
            max_norm / (norm + 1e-6)
        } else {
            1.0
        };
        self.t += 1;
        let t = self.t as i32;
        let c1 = 1.0 - Self::B1.powi(t);
        let c2 = 1.0 - Self::B2.powi(t);
        let lr = self.lr;
        // Each parameter's update is independent: spread them over the cores.
        self.m
            .par_iter_mut()
            .zip(self.v.par_iter_mut())
            .zip(self.vars.par_iter())
            .zip(gs.into_par_iter())
            .try_for_each(|(((m, v), (_, var)), g)| -> CResult<()> {
                let Some(g) = g else { return Ok(()) };
                let g = (g * scale)?;
                *m = ((&*m * Self::B1)? + (&g * (1.0 - Self::B1))?)?;
                *v = ((&*v * Self::B2)? + (g.sqr()? * (1.0 - Self::B2))?)?;
                let mhat = (&*m / c1)?;
                let vhat = (&*v / c2)?;
                let upd = (mhat / (vhat.sqrt()? + Self::EPS)?)?;
                var.set(&(var.as_tensor() - (upd * lr)?)?)
            })?;
        Ok(norm)
    }

    /// Moments and step count as named tensors, for checkpoints.
    pub fn state_tensors(&self) -> CResult<HashMap<String, Tensor>> {
        let mut out = HashMap::new();
        for (i, (name, _)) in self.vars.iter().enumerate() {
            out.insert(format!("adam.m.{name}"), self.m[i].clone());
            out.insert(format!("adam.v.{name}"), self.v[i].clone());
        }
        out.insert("adam.t".into(), Tensor::new(&[self.t as f64], &DEV)?);
        out.insert("adam.lr".into(), Tensor::new(&[self.lr], &DEV)?);
        Ok(out)
    }

    /// Restore what [`Adam::state_tensors`] saved.
    pub fn load_state(&mut self, m: &HashMap<String, Tensor>) -> CResult<()> {
        for (i, (name, _)) in self.vars.iter().enumerate() {
            if let (Some(a), Some(b)) = (
                m.get(&format!("adam.m.{name}")),
                m.get(&format!("adam.v.{name}")),
            ) {
                self.m[i] = a.clone();
                self.v[i] = b.clone();
            }
        }
        let scalar = |k: &str| {
            m.get(k)
                .map(|t| t.to_dtype(DType::F64)?.to_vec1::<f64>())
                .transpose()
                .map(|v| v.and_then(|v| v.first().copied()))
        };
        if let Some(t) = scalar("adam.t")? {
            self.t = t as u64;
        }
        if let Some(lr) = scalar("adam.lr")? {
            self.lr = lr;
        }
        Ok(())
    }
}

/// Sum over the last dimension.
pub fn sum_last(x: &Tensor) -> CResult<Tensor> {
    x.sum(D::Minus1)
}
