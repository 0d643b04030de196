//! PPO (Schulman et al. 2017, in rsl_rl's form): rollouts of every environment in parallel,
//! GAE with time-outs bootstrapped, clipped surrogate and value losses, an adaptive
//! learning rate that keeps the KL per update near a target, global gradient clipping.

use candle_core::{Tensor, D};
use rayon::prelude::*;

use doggy_contract::NUM_JOINTS;
use doggy_rng::SplitMix64;

use crate::config::{Backbone, TrainConfig};
use crate::env::{CatchEnv, EnvShared, EpisodeInfo, EpisodeMode};
use crate::net::{normal, ActorCritic, Adam, CResult, DEV};
use crate::TrainError;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Log-density of a diagonal Gaussian for standardised deviations `z = (a − μ)/σ` (`[B, A]`)
/// and `log σ` (`[A]`): `−½Σz² − Σ log σ − ½A ln 2π`, per row. The `Σ log σ` term stays in
/// the graph: it is the only part of the surrogate that pulls σ down (cut off, every update
/// pushed σ up and the policy came to rely on its noise).
fn log_prob(z: &Tensor, log_std: &Tensor) -> CResult<Tensor> {
    let actions = log_std.dims1()?;
    let norm = (log_std.sum_all()? + 0.5 * actions as f64 * LN_2PI)?;
    (z.sqr()?.sum(D::Minus1)? * -0.5)?.broadcast_sub(&norm)
}

/// The actor's part of the PPO loss for a minibatch whose action means are `mu`: the
/// clipped surrogate, the entropy and the KL(old ‖ new) to the rollout's policy.
fn actor_losses(
    ac: &ActorCritic,
    p: &crate::config::PpoConfig,
    mu: &Tensor,
    mb: &Minibatch,
    sigma_old: &Tensor,
) -> CResult<(Tensor, Tensor, Tensor)> {
    let std = ac.std()?;
    let log_std = std.log()?;
    let z = mb.actions.broadcast_sub(mu)?.broadcast_div(&std)?;
    let logp = log_prob(&z, &log_std)?;
    let ratio = (logp - &mb.logp)?.exp()?;
    let s1 = (&ratio * &mb.adv)?;
    let s2 = (ratio.clamp(1.0 - p.clip, 1.0 + p.clip)? * &mb.adv)?;
    let policy_loss = (s1.minimum(&s2)?.mean_all()? * -1.0)?;
    let entropy = (log_std.sum_all()? + 0.5 * NUM_JOINTS as f64 * (1.0 + LN_2PI))?;
    // KL(old ‖ new) per sample, summed over actions; a measurement, outside the graph.
    let kl = {
        let (mu, std) = (mu.detach(), std.detach());
        let so = sigma_old;
        let log_ratio = std.log()?.broadcast_sub(&so.log()?)?;
        let spread = (&mb.mu - mu)?
            .sqr()?
            .broadcast_add(&so.sqr()?)?
            .broadcast_div(&(std.sqr()? * 2.0)?)?;
        let term = spread.broadcast_add(&log_ratio)?;
        (term - 0.5)?.sum(D::Minus1)?.mean_all()?
    };
    Ok((policy_loss, entropy, kl))
}

/// The critic's clipped value loss for a minibatch.
fn value_loss(ac: &ActorCritic, p: &crate::config::PpoConfig, mb: &Minibatch) -> CResult<Tensor> {
    let v = ac.value(&ac.norm_critic(&mb.critic)?)?;
    let v_clip = (&mb.values + (&v - &mb.values)?.clamp(-p.value_clip, p.value_clip)?)?;
    let l1 = (&v - &mb.returns)?.sqr()?;
    let l2 = (v_clip - &mb.returns)?.sqr()?;
    l1.maximum(&l2)?.mean_all()
}

/// Action means of a GRU minibatch: its sequences replayed from their stored hidden states,
/// the memory cleared where an episode ended.
fn gru_means(ac: &ActorCritic, mb: &Minibatch) -> CResult<Tensor> {
    let seq = mb
        .seq
        .as_ref()
        .ok_or_else(|| candle_core::Error::Msg("GRU minibatch without sequences".into()))?;
    let t_len = seq.obs.dims()[0];
    let mut h = seq.h0.clone();
    let mut mus = Vec::with_capacity(t_len);
    for t in 0..t_len {
        if t > 0 {
            // The environment reset after step t − 1: its memory starts empty.
            let keep = (1.0 - seq.dones.get(t - 1)?)?.unsqueeze(1)?;
            h = h.broadcast_mul(&keep)?;
        }
        let x = ac.norm_obs(&seq.obs.get(t)?)?;
        let (mu, h2) = ac.actor_step(&x, Some(&h))?;
        h = h2.ok_or_else(|| candle_core::Error::Msg("GRU returned no state".into()))?;
        mus.push(mu);
    }
    Tensor::cat(&mus, 0)
}

/// What one iteration measured.
#[derive(Debug, Clone, Default)]
pub struct IterStats {
    /// Iteration number (1-based).
    pub iteration: u64,
    /// Environment steps (policy steps × environments) so far.
    pub env_steps: u64,
    /// Training wall time so far, s (across resumed sessions).
    pub wall_s: f64,
    /// Environment steps per second in this iteration (rollout and update).
    pub steps_per_s: f64,
    /// Share of the iteration spent collecting the rollout.
    pub rollout_share: f64,
    /// Wall time of the iteration, s.
    pub iter_s: f64,
    /// Time inside MuJoCo's step functions, summed over the worker threads, s.
    pub physics_cpu_s: f64,
    /// Wall time of the rollout's network forward passes (actor and critic), s.
    pub forward_s: f64,
    /// Wall time of the PPO update, s.
    pub update_s: f64,
    /// CPU time of the whole process during the rollout, s (all threads; ÷ its wall time
    /// = the cores it kept busy).
    pub rollout_cpu_s: f64,
    /// CPU time of the whole process during the update, s.
    pub update_cpu_s: f64,
    /// Episodes that ended in this iteration.
    pub episodes: u32,
    /// … of which by a fall or a safety trip.
    pub falls: u32,
    /// Mean episode return of episodes that ended.
    pub mean_return: f64,
    /// Mean episode length, s.
    pub mean_episode_s: f64,
    /// Catch episodes that ended.
    pub catch_episodes: u32,
    /// … of which caught the ball.
    pub caught_rate: f64,
    /// … of which caught and did not fall.
    pub success_rate: f64,
    /// Episodes (any skill) that ended by a fall or safety trip, share.
    pub fall_rate: f64,
    /// Walk episodes that ended.
    pub walk_episodes: u32,
    /// RMS forward-speed error of Walk episodes, m/s.
    pub walk_vx_rmse: f64,
    /// Mean curriculum level of the environments.
    pub mean_level: f64,
    /// Highest level any environment reached.
    pub max_level: u32,
    /// Success rate of catch episodes by ball height bucket (0.1 m wide, at 0.3 … 1.0 m).
    pub success_by_height: Vec<(f64, u32, u32)>,
    /// Mean action σ.
    pub action_std: f64,
    /// Learning rate at the end.
    pub learning_rate: f64,
    /// Mean KL of the last epoch.
    pub kl: f64,
    /// Mean surrogate loss.
    pub policy_loss: f64,
    /// Mean value loss.
    pub value_loss: f64,
    /// Episodes that ended, by cause (label, count), most frequent first.
    pub end_causes: Vec<(String, u32)>,
}

/// What the deterministic policy did on `[eval]`'s fixed tasks ([`Trainer::evaluate`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeterministicEval {
    /// (ball height m, success rate) per configured height.
    pub success_by_height: Vec<(f64, f64)>,
    /// Mean forward speed of the Walk trials (body frame, whole episode), m/s.
    pub walk_vx: f64,
    /// Share of Walk trials that fell or tripped the safety supervisor.
    pub walk_fall_rate: f64,
}

/// The trainer: environments, networks, optimizer, counters.
pub struct Trainer {
    /// The configuration.
    pub cfg: TrainConfig,
    /// The environments' shared pieces.
    pub shared: EnvShared,
    envs: Vec<CatchEnv>,
    /// The networks.
    pub ac: ActorCritic,
    /// The optimizer.
    pub opt: Adam,
    rng: SplitMix64,
    /// Iterations done.
    pub iteration: u64,
    /// Environment steps done.
    pub env_steps: u64,
    /// Wall time of earlier sessions, s.
    pub wall_before_s: f64,
    obs: Vec<f32>,
    critic_obs: Vec<f32>,
    hidden: Vec<f32>,
    /// Highest curriculum level any environment reached.
    pub max_level_reached: u32,
    forward_s: f64,
    /// `ppo.overlap_update`: the rollout collected beside the last update, to be learnt
    /// from by the next one (lost on a save: a resumed session collects afresh).
    pending: Option<Batch>,
    /// The networks the overlapped rollout acts with (a copy, reused between iterations).
    behaviour: Option<ActorCritic>,
}

/// Where an iteration's time went (wall and CPU seconds).
struct PhaseTimes {
    rollout_s: f64,
    physics_cpu_s: f64,
    update_s: f64,
    rollout_cpu_s: f64,
    update_cpu_s: f64,
}

struct Batch {
    obs: Vec<f32>,
    critic: Vec<f32>,
    actions: Vec<f32>,
    logp: Vec<f32>,
    values: Vec<f32>,
    mu: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<f32>,
    hidden0: Vec<f32>,
    sigma: Vec<f32>,
}

fn next_level(cfg: &crate::config::CurriculumConfig, e: &EpisodeInfo, level: u32) -> u32 {
    if e.mode != EpisodeMode::Catch {
        return level;
    }
    if e.success() {
        (level + 1).min(cfg.max_level)
    } else if !e.caught && e.closest_m > cfg.demote_beyond_m {
        level.saturating_sub(1)
    } else {
        level
    }
}

impl Trainer {
    /// Build the environments and fresh networks.
    pub fn new(cfg: TrainConfig) -> Result<Self, TrainError> {
        let shared = EnvShared::from_config(&cfg)?;
        let mut rng = SplitMix64::new(cfg.seed ^ 0x7EA1_0000);
        let levels: Vec<u32> = (0..cfg.env.num_envs)
            .map(|_| rng.up_to(u64::from(cfg.curriculum.start_max_level)) as u32)
            .collect();
        let envs = (0..cfg.env.num_envs)
            .into_par_iter()
            .map(|i| CatchEnv::new(&shared, cfg.seed, i, levels[i]))
            .collect::<Result<Vec<_>, _>>()?;
        let ac = ActorCritic::new(
            &cfg.network,
            shared.obs_len(),
            shared.critic_len(),
            NUM_JOINTS,
            cfg.seed,
        )
        .map_err(TrainError::from)?;
        let opt = Adam::new(ac.named_vars(), cfg.ppo.learning_rate).map_err(TrainError::from)?;
        let n = cfg.env.num_envs;
        let mut t = Self {
            obs: vec![0.0; n * shared.obs_len()],
            critic_obs: vec![0.0; n * shared.critic_len()],
            hidden: vec![0.0; n * ac.hidden().unwrap_or(0)],
            max_level_reached: cfg.curriculum.start_max_level,
            shared,
            envs,
            ac,
            opt,
            rng,
            iteration: 0,
            env_steps: 0,
            wall_before_s: 0.0,
            forward_s: 0.0,
            pending: None,
            behaviour: None,
            cfg,
        };
        t.observe_all();
        Ok(t)
    }

    fn observe_all(&mut self) {
        let (ol, cl) = (self.shared.obs_len(), self.shared.critic_len());
        self.envs
            .par_iter_mut()
            .zip(self.obs.par_chunks_mut(ol))
            .zip(self.critic_obs.par_chunks_mut(cl))
            .for_each(|((e, o), c)| {
                e.observe(o);
                c[..ol].copy_from_slice(o);
                e.privileged(&mut c[ol..]);
            });
    }

    /// Per-environment curriculum levels (for checkpoints).
    pub fn levels(&self) -> Vec<u32> {
        self.envs.iter().map(|e| e.level()).collect()
    }

    /// Restore curriculum levels (resume): every environment starts a fresh episode at its
    /// saved level.
    pub fn set_levels(&mut self, levels: &[u32]) -> Result<(), TrainError> {
        let shared = &self.shared;
        let ceiling = self.max_level_reached;
        self.envs
            .par_iter_mut()
            .zip(levels.par_iter())
            .try_for_each(|(e, &l)| e.reset_episode(shared, l, ceiling))?;
        self.hidden.fill(0.0);
        self.observe_all();
        Ok(())
    }

    /// Reseed the action sampler (resume: a fresh stream per session, derived from the seed
    /// and the iteration, so a resumed run is reproducible from its checkpoint).
    pub fn reseed(&mut self, salt: u64) {
        self.rng = SplitMix64::new(self.cfg.seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    }

    fn t2(&self, data: &[f32], cols: usize) -> CResult<Tensor> {
        Tensor::from_slice(data, (data.len() / cols, cols), &DEV)
    }

    /// The deterministic action (mean) for a batch of raw observations, GRU hidden states
    /// carried in `hidden` (`[B, H]`, updated). For the export check and tools.
    pub fn act_mean(&self, obs: &[f32], hidden: &mut [f32]) -> CResult<Vec<f32>> {
        let ol = self.shared.obs_len();
        let x = self.ac.norm_obs(&self.t2(obs, ol)?)?;
        let h = match self.ac.hidden() {
            Some(hs) => Some(self.t2(hidden, hs)?),
            None => None,
        };
        let (mu, h2) = self.ac.actor_step(&x, h.as_ref())?;
        if let Some(h2) = h2 {
            hidden.copy_from_slice(&h2.flatten_all()?.to_vec1::<f32>()?);
        }
        mu.flatten_all()?.to_vec1::<f32>()
    }

    /// One PPO iteration: collect a rollout, update, return what it measured. With
    /// `ppo.overlap_update` the update learns from the rollout collected during the previous
    /// iteration while the next one is collected beside it ([`Self::iterate_overlapped`]).
    pub fn iterate(&mut self) -> Result<IterStats, TrainError> {
        if self.cfg.ppo.overlap_update {
            return self.iterate_overlapped();
        }
        let started = std::time::Instant::now();
        let cpu_start = process_cpu_ns();
        let physics_before = self.physics_ns();
        self.forward_s = 0.0;
        let (batch, infos) = self.rollout()?;
        let rollout_s = started.elapsed().as_secs_f64();
        let cpu_rollout_end = process_cpu_ns();
        let physics_cpu_s = (self.physics_ns() - physics_before) as f64 * 1e-9;
        let (policy_loss, value_loss, kl) = self.update(&batch)?;
        let update_s = started.elapsed().as_secs_f64() - rollout_s;
        let cpu_update_end = process_cpu_ns();
        let steps = (self.cfg.ppo.rollout_steps * self.cfg.env.num_envs) as u64;
        let times = PhaseTimes {
            rollout_s,
            physics_cpu_s,
            update_s,
            rollout_cpu_s: cpu_rollout_end.saturating_sub(cpu_start) as f64 * 1e-9,
            update_cpu_s: cpu_update_end.saturating_sub(cpu_rollout_end) as f64 * 1e-9,
        };
        Ok(self.finish_iteration(
            started,
            &batch,
            &infos,
            steps,
            (policy_loss, value_loss, kl),
            times,
        ))
    }

    /// After an update from `batch`: move the normalisers (after, so rollout and update saw
    /// the same statistics), count the iteration and its `steps`, and say what it measured.
    fn finish_iteration(
        &mut self,
        started: std::time::Instant,
        batch: &Batch,
        infos: &[EpisodeInfo],
        steps: u64,
        (policy_loss, value_loss, kl): (f64, f64, f64),
        times: PhaseTimes,
    ) -> IterStats {
        self.ac.obs_norm.update(&batch.obs);
        self.ac.critic_norm.update(&batch.critic);
        self.iteration += 1;
        self.env_steps += steps;
        let iter_s = started.elapsed().as_secs_f64();
        self.wall_before_s += iter_s;
        let mut s = self.stats(
            infos,
            steps,
            iter_s,
            times.rollout_s,
            policy_loss,
            value_loss,
            kl,
        );
        s.physics_cpu_s = times.physics_cpu_s;
        s.forward_s = self.forward_s;
        s.update_s = times.update_s;
        s.rollout_cpu_s = times.rollout_cpu_s;
        s.update_cpu_s = times.update_cpu_s;
        s
    }

    /// One iteration with the update beside the rollout. On two cores neither keeps both
    /// busy alone: the rollout idles a core in its serial parts (forward passes, sampling,
    /// bookkeeping between physics steps), the update in its small matrix products. The
    /// update of θ_k learns from the batch collected by θ_(k−1) — one iteration of policy lag,
    /// which PPO's ratio to the stored behaviour log-probabilities (and its clip) accounts
    /// for — while a copy of θ_k collects the next batch. The first iteration of a session
    /// collects one batch first. Returns the statistics of the batch collected beside the
    /// update; `update_s` is the update's own wall time (it ran inside `iter_s`).
    pub fn iterate_overlapped(&mut self) -> Result<IterStats, TrainError> {
        let started = std::time::Instant::now();
        let per_rollout = (self.cfg.ppo.rollout_steps * self.cfg.env.num_envs) as u64;
        let mut steps = 0;
        let mut infos = Vec::new();
        let batch = match self.pending.take() {
            Some(b) => b,
            None => {
                steps += per_rollout;
                let (b, first) = self.rollout()?;
                infos = first;
                b
            }
        };
        let mut behaviour = match self.behaviour.take() {
            Some(b) => b,
            None => ActorCritic::new(
                &self.cfg.network,
                self.shared.obs_len(),
                self.shared.critic_len(),
                NUM_JOINTS,
                self.cfg.seed,
            )?,
        };
        behaviour.copy_from(&self.ac)?;
        let mut learner = std::mem::replace(&mut self.ac, behaviour);
        let mut opt = std::mem::replace(&mut self.opt, Adam::new(Vec::new(), 0.0)?);
        let cfg = self.cfg.clone();
        let mut rng = update_rng(cfg.seed, self.iteration);
        let rollout_started = std::time::Instant::now();
        let cpu_start = process_cpu_ns();
        let physics_before = self.physics_ns();
        self.forward_s = 0.0;
        let (updated, collected) = std::thread::scope(|s| {
            let update = s.spawn(|| {
                let t0 = std::time::Instant::now();
                // The update's matrix products and its actor/critic split run in a pool of
                // their own: in the shared pool the rollout's forward passes queued behind
                // them (forward 10 % → 31 % of the iteration, measured).
                let r = update_pool()
                    .install(|| ppo_update(&mut learner, &mut opt, &cfg, &batch, &mut rng));
                (r, t0.elapsed().as_secs_f64())
            });
            let collected = self.rollout();
            (update.join(), collected)
        });
        let both_s = rollout_started.elapsed().as_secs_f64();
        let cpu_s = process_cpu_ns().saturating_sub(cpu_start) as f64 * 1e-9;
        let physics_cpu_s = (self.physics_ns() - physics_before) as f64 * 1e-9;
        // The learner comes back whatever happened, so an error leaves the trainer whole.
        self.behaviour = Some(std::mem::replace(&mut self.ac, learner));
        self.opt = opt;
        let (updated, update_s) =
            updated.map_err(|_| TrainError::Sim("the PPO update panicked".into()))?;
        let (policy_loss, value_loss, kl) = updated?;
        let (next, collected_infos) = collected?;
        infos.extend(collected_infos);
        steps += per_rollout;
        let times = PhaseTimes {
            rollout_s: both_s,
            physics_cpu_s,
            update_s,
            // The two ran at once: their CPU time is one figure.
            rollout_cpu_s: cpu_s,
            update_cpu_s: 0.0,
        };
        let s = self.finish_iteration(
            started,
            &batch,
            &infos,
            steps,
            (policy_loss, value_loss, kl),
            times,
        );
        self.pending = Some(next);
        Ok(s)
    }

    /// Wall time all environments have spent inside MuJoCo's step functions, ns.
    fn physics_ns(&self) -> u64 {
        self.envs
            .iter()
            .map(|e| {
                e.sim()
                    .physics_wall_ns()
                    .load(std::sync::atomic::Ordering::Relaxed)
            })
            .sum()
    }

    #[allow(clippy::too_many_arguments)]
    fn stats(
        &mut self,
        infos: &[EpisodeInfo],
        steps: u64,
        iter_s: f64,
        rollout_s: f64,
        policy_loss: f64,
        value_loss: f64,
        kl: f64,
    ) -> IterStats {
        let n = infos.len().max(1) as f64;
        let catch: Vec<&EpisodeInfo> = infos
            .iter()
            .filter(|e| e.mode == EpisodeMode::Catch)
            .collect();
        let walk: Vec<&EpisodeInfo> = infos
            .iter()
            .filter(|e| e.mode == EpisodeMode::Walk)
            .collect();
        let cn = catch.len().max(1) as f64;
        let levels = self.levels();
        let mut by_h: Vec<(f64, u32, u32)> = (3..=10).map(|k| (k as f64 / 10.0, 0, 0)).collect();
        for e in &catch {
            let k = ((e.ball_height_m * 10.0).round() as i64 - 3).clamp(0, 7) as usize;
            by_h[k].1 += 1;
            by_h[k].2 += u32::from(e.success());
        }
        let std = self
            .ac
            .std()
            .and_then(|s| s.mean_all()?.to_scalar::<f32>())
            .unwrap_or(f32::NAN);
        IterStats {
            iteration: self.iteration,
            env_steps: self.env_steps,
            wall_s: self.wall_before_s,
            steps_per_s: steps as f64 / iter_s.max(1e-9),
            rollout_share: rollout_s / iter_s.max(1e-9),
            iter_s,
            physics_cpu_s: 0.0,
            forward_s: 0.0,
            update_s: 0.0,
            rollout_cpu_s: 0.0,
            update_cpu_s: 0.0,
            episodes: infos.len() as u32,
            falls: infos.iter().filter(|e| e.fell).count() as u32,
            mean_return: infos.iter().map(|e| e.ret).sum::<f64>() / n,
            mean_episode_s: infos.iter().map(|e| e.steps as f64).sum::<f64>() / n
                * self.shared.spec.period_s,
            catch_episodes: catch.len() as u32,
            caught_rate: catch.iter().filter(|e| e.caught).count() as f64 / cn,
            success_rate: catch.iter().filter(|e| e.success()).count() as f64 / cn,
            fall_rate: infos.iter().filter(|e| e.fell).count() as f64 / n,
            walk_episodes: walk.len() as u32,
            walk_vx_rmse: walk.iter().map(|e| e.vx_rmse).sum::<f64>() / walk.len().max(1) as f64,
            mean_level: levels.iter().map(|&l| f64::from(l)).sum::<f64>()
                / levels.len().max(1) as f64,
            max_level: self.max_level_reached,
            success_by_height: by_h,
            action_std: f64::from(std),
            learning_rate: self.opt.lr,
            kl,
            policy_loss,
            value_loss,
            end_causes: {
                let mut m: std::collections::BTreeMap<String, u32> = Default::default();
                for e in infos {
                    let label = match e.end {
                        crate::env::EndCause::TimeOut => "time-out".to_string(),
                        crate::env::EndCause::Trip(c) => format!("trip:{c:?}"),
                        crate::env::EndCause::Low => "low".into(),
                        crate::env::EndCause::TrunkContact => "trunk".into(),
                        crate::env::EndCause::SimError => "sim-error".into(),
                    };
                    *m.entry(label).or_default() += 1;
                }
                let mut v: Vec<(String, u32)> = m.into_iter().collect();
                v.sort_by_key(|e| std::cmp::Reverse(e.1));
                v
            },
        }
    }

    fn rollout(&mut self) -> Result<(Batch, Vec<EpisodeInfo>), TrainError> {
        let n = self.cfg.env.num_envs;
        let t_len = self.cfg.ppo.rollout_steps;
        let (ol, cl) = (self.shared.obs_len(), self.shared.critic_len());
        let hs = self.ac.hidden().unwrap_or(0);
        let gamma = self.cfg.ppo.gamma as f32;
        let sigma: Vec<f32> = self.ac.std()?.to_vec1::<f32>()?;
        let log_sigma_sum: f64 = sigma.iter().map(|s| f64::from(*s).ln()).sum();
        let mut b = Batch {
            obs: Vec::with_capacity(t_len * n * ol),
            critic: Vec::with_capacity(t_len * n * cl),
            actions: Vec::with_capacity(t_len * n * NUM_JOINTS),
            logp: Vec::with_capacity(t_len * n),
            values: Vec::with_capacity((t_len + 1) * n),
            mu: Vec::with_capacity(t_len * n * NUM_JOINTS),
            rewards: vec![0.0; t_len * n],
            dones: vec![0.0; t_len * n],
            hidden0: self.hidden.clone(),
            sigma: sigma.clone(),
        };
        let mut infos = Vec::new();
        let mut terminal = vec![0.0f32; n * cl];
        let mut outcomes = vec![None; n];
        for t in 0..t_len {
            b.obs.extend_from_slice(&self.obs);
            b.critic.extend_from_slice(&self.critic_obs);
            let forward = std::time::Instant::now();
            let mut hidden = std::mem::take(&mut self.hidden);
            let mu = self.act_mean(&self.obs, &mut hidden)?;
            self.hidden = hidden;
            let values = self
                .ac
                .value(&self.ac.norm_critic(&self.t2(&self.critic_obs, cl)?)?)?
                .to_vec1::<f32>()?;
            self.forward_s += forward.elapsed().as_secs_f64();
            b.values.extend_from_slice(&values);
            let mut actions = vec![0.0f32; n * NUM_JOINTS];
            for i in 0..n {
                let mut sq = 0.0f64;
                for j in 0..NUM_JOINTS {
                    let eps = normal(&mut self.rng);
                    sq += eps * eps;
                    actions[i * NUM_JOINTS + j] = mu[i * NUM_JOINTS + j] + sigma[j] * eps as f32;
                }
                b.logp
                    .push((-0.5 * sq - log_sigma_sum - 0.5 * NUM_JOINTS as f64 * LN_2PI) as f32);
            }
            b.mu.extend_from_slice(&mu);
            b.actions.extend_from_slice(&actions);
            let shared = &self.shared;
            let cur = &self.cfg.curriculum;
            let ceiling = self.max_level_reached;
            self.envs
                .par_iter_mut()
                .zip(actions.par_chunks(NUM_JOINTS))
                .zip(self.obs.par_chunks_mut(ol))
                .zip(self.critic_obs.par_chunks_mut(cl))
                .zip(terminal.par_chunks_mut(cl))
                .zip(outcomes.par_iter_mut())
                .for_each(|(((((e, a), o), c), term), out)| {
                    let mut raw = [0.0f32; NUM_JOINTS];
                    raw.copy_from_slice(a);
                    *out = Some(e.step(shared, &raw, o, c, term, ceiling, |info, l| {
                        next_level(cur, info, l)
                    }));
                });
            let mut truncated = Vec::new();
            for (i, out) in outcomes.iter_mut().enumerate() {
                let Some(o) = out.take() else { continue };
                b.rewards[t * n + i] = o.reward;
                if o.done {
                    b.dones[t * n + i] = 1.0;
                    if hs > 0 {
                        self.hidden[i * hs..(i + 1) * hs].fill(0.0);
                    }
                    if o.truncated {
                        truncated.push(i);
                    }
                }
                if let Some(info) = o.info {
                    infos.push(info);
                }
            }
            if !truncated.is_empty() {
                let rows: Vec<f32> = truncated
                    .iter()
                    .flat_map(|&i| terminal[i * cl..(i + 1) * cl].iter().copied())
                    .collect();
                let v = self
                    .ac
                    .value(&self.ac.norm_critic(&self.t2(&rows, cl)?)?)?
                    .to_vec1::<f32>()?;
                for (k, &i) in truncated.iter().enumerate() {
                    b.rewards[t * n + i] += gamma * v[k];
                }
            }
        }
        let last = self
            .ac
            .value(&self.ac.norm_critic(&self.t2(&self.critic_obs, cl)?)?)?
            .to_vec1::<f32>()?;
        b.values.extend_from_slice(&last);
        self.max_level_reached = self
            .max_level_reached
            .max(self.envs.iter().map(|e| e.level()).max().unwrap_or(0));
        Ok((b, infos))
    }

    fn update(&mut self, b: &Batch) -> Result<(f64, f64, f64), TrainError> {
        let mut rng = update_rng(self.cfg.seed, self.iteration);
        ppo_update(&mut self.ac, &mut self.opt, &self.cfg, b, &mut rng)
    }

    /// Collect observations from the running environments (for the export check): `steps`
    /// policy steps of the deterministic policy, the observations of the first `envs`.
    pub fn sample_observations(&mut self, steps: usize, envs: usize) -> CResult<Vec<Vec<f32>>> {
        let ol = self.shared.obs_len();
        let cl = self.shared.critic_len();
        let mut out = vec![Vec::new(); envs];
        let mut hidden = vec![0.0f32; envs * self.ac.hidden().unwrap_or(0)];
        let mut obs = vec![0.0f32; envs * ol];
        let mut critic = vec![0.0f32; cl];
        let mut term = vec![0.0f32; cl];
        // Environments of their own: the training environments (their episodes, levels and
        // random streams) are left exactly as the rollout left them.
        let mut probes = (0..envs)
            .map(|i| CatchEnv::new(&self.shared, self.cfg.seed ^ 0xE4_9047, i, 0))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|x| candle_core::Error::Msg(x.to_string()))?;
        for (i, e) in probes.iter_mut().enumerate() {
            e.observe(&mut obs[i * ol..(i + 1) * ol]);
        }
        for _ in 0..steps {
            let mu = self.act_mean(&obs, &mut hidden)?;
            for (i, e) in probes.iter_mut().enumerate() {
                out[i].extend_from_slice(&obs[i * ol..(i + 1) * ol]);
                let mut raw = [0.0f32; NUM_JOINTS];
                raw.copy_from_slice(&mu[i * NUM_JOINTS..(i + 1) * NUM_JOINTS]);
                e.step(
                    &self.shared,
                    &raw,
                    &mut obs[i * ol..(i + 1) * ol],
                    &mut critic,
                    &mut term,
                    0,
                    |_, l| l,
                );
            }
        }
        Ok(out)
    }

    /// Score the deterministic policy (mean action) on `[eval]`'s fixed tasks, in
    /// environments of its own (seeded the same every time, so evaluations compare): for
    /// each height `trials` Catch episodes, and `trials` Walk episodes commanded straight
    /// ahead at `walk_vx`. Each runs until its first episode ends.
    pub fn evaluate(&self) -> Result<DeterministicEval, TrainError> {
        let ev = &self.cfg.eval;
        let shared = &self.shared;
        let (ol, cl) = (shared.obs_len(), shared.critic_len());
        let walk_cmd = [ev.walk_vx as f32, 0.0, 0.0];
        let tasks: Vec<Option<f64>> = ev
            .heights_m
            .iter()
            .flat_map(|&h| std::iter::repeat_n(Some(h), ev.trials))
            .chain(std::iter::repeat_n(None, ev.trials))
            .collect();
        let seed = self.cfg.seed ^ 0xE7A1_0000;
        let mut envs = tasks
            .par_iter()
            .enumerate()
            .map(|(i, task)| {
                let mut e = CatchEnv::new(shared, seed, i, 0)?;
                match task {
                    Some(h) => e.reset_layout(shared, EpisodeMode::Catch, *h, None)?,
                    None => e.reset_layout(shared, EpisodeMode::Walk, 0.3, Some(walk_cmd))?,
                }
                Ok(e)
            })
            .collect::<Result<Vec<_>, TrainError>>()?;
        let n = envs.len();
        let hs = self.ac.hidden().unwrap_or(0);
        let mut obs = vec![0.0f32; n * ol];
        let mut hidden = vec![0.0f32; n * hs];
        for (e, o) in envs.iter_mut().zip(obs.chunks_mut(ol)) {
            e.observe(o);
        }
        let mut ended: Vec<Option<EpisodeInfo>> = vec![None; n];
        // The critic's rows each step writes (unused here), one pair per environment.
        let mut scratch = vec![(vec![0.0f32; cl], vec![0.0f32; cl]); n];
        let longest = shared.max_steps.max(shared.max_catch_steps);
        for _ in 0..longest {
            if ended.iter().all(Option::is_some) {
                break;
            }
            let mu = self.act_mean(&obs, &mut hidden)?;
            envs.par_iter_mut()
                .zip(obs.par_chunks_mut(ol))
                .zip(mu.par_chunks(NUM_JOINTS))
                .zip(ended.par_iter_mut())
                .zip(scratch.par_iter_mut())
                .for_each(|((((e, o), a), end), (c, t))| {
                    if end.is_some() {
                        return;
                    }
                    let mut raw = [0.0f32; NUM_JOINTS];
                    raw.copy_from_slice(a);
                    let out = e.step(shared, &raw, o, c, t, 0, |_, l| l);
                    *end = out.info;
                });
        }
        let mut r = DeterministicEval::default();
        for (k, &h) in ev.heights_m.iter().enumerate() {
            let trials = &ended[k * ev.trials..(k + 1) * ev.trials];
            let ok = trials.iter().flatten().filter(|e| e.success()).count();
            r.success_by_height.push((h, ok as f64 / ev.trials as f64));
        }
        let walks: Vec<&EpisodeInfo> = ended[ev.heights_m.len() * ev.trials..]
            .iter()
            .flatten()
            .collect();
        let w = walks.len().max(1) as f64;
        r.walk_vx = walks.iter().map(|e| e.mean_vx).sum::<f64>() / w;
        r.walk_fall_rate = walks.iter().filter(|e| e.fell).count() as f64 / w;
        Ok(r)
    }

    /// The network backbone.
    pub fn backbone(&self) -> Backbone {
        self.cfg.network.backbone
    }
}

struct FullBatch {
    obs: Tensor,
    critic: Tensor,
    actions: Tensor,
    mu: Tensor,
    logp: Tensor,
    values: Tensor,
    adv: Tensor,
    returns: Tensor,
    dones: Tensor,
}

struct Sequences {
    obs: Tensor,
    dones: Tensor,
    h0: Tensor,
}

struct Minibatch {
    obs: Tensor,
    critic: Tensor,
    actions: Tensor,
    mu: Tensor,
    logp: Tensor,
    values: Tensor,
    adv: Tensor,
    returns: Tensor,
    seq: Option<Sequences>,
}

/// The one-thread pool the overlapped update runs in (built on first use, kept for the run).
fn update_pool() -> &'static rayon::ThreadPool {
    static POOL: std::sync::OnceLock<rayon::ThreadPool> = std::sync::OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(|_| "ppo-update".into())
            .build()
            .unwrap_or_else(|e| panic!("cannot start the update's thread: {e}"))
    })
}

/// The random stream of update `iteration`'s minibatches: derived from the seed and the
/// iteration, so it needs no state of its own in a checkpoint and the update can run on a
/// thread of its own.
fn update_rng(seed: u64, iteration: u64) -> SplitMix64 {
    SplitMix64::new(seed ^ 0x0B5A_7C4E ^ (iteration + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// GAE advantages (normalised over the batch) and returns.
fn advantages(cfg: &TrainConfig, b: &Batch) -> (Vec<f32>, Vec<f32>) {
    let n = cfg.env.num_envs;
    let t_len = cfg.ppo.rollout_steps;
    let (g, l) = (cfg.ppo.gamma as f32, cfg.ppo.lambda as f32);
    let mut adv = vec![0.0f32; t_len * n];
    let mut ret = vec![0.0f32; t_len * n];
    for i in 0..n {
        let mut next_adv = 0.0;
        for t in (0..t_len).rev() {
            let k = t * n + i;
            let not_done = 1.0 - b.dones[k];
            let next_v = b.values[(t + 1) * n + i];
            let delta = b.rewards[k] + g * next_v * not_done - b.values[k];
            next_adv = delta + g * l * not_done * next_adv;
            adv[k] = next_adv;
            ret[k] = next_adv + b.values[k];
        }
    }
    let mean = adv.iter().map(|&a| f64::from(a)).sum::<f64>() / adv.len() as f64;
    let var = adv
        .iter()
        .map(|&a| (f64::from(a) - mean).powi(2))
        .sum::<f64>()
        / adv.len() as f64;
    let sd = var.sqrt().max(1e-8);
    for a in &mut adv {
        *a = ((f64::from(*a) - mean) / sd) as f32;
    }
    (adv, ret)
}

/// The PPO update of `ac` (and `opt`) on one batch: `ppo.epochs` passes over
/// `ppo.minibatches` minibatches drawn with `rng`. Returns (mean surrogate loss, mean value
/// loss, mean KL of the last pass).
fn ppo_update(
    ac: &mut ActorCritic,
    opt: &mut Adam,
    cfg: &TrainConfig,
    b: &Batch,
    rng: &mut SplitMix64,
) -> Result<(f64, f64, f64), TrainError> {
    let (adv, ret) = advantages(cfg, b);
    let n = cfg.env.num_envs;
    let t_len = cfg.ppo.rollout_steps;
    // One actor and one critic row per sample.
    let (ol, cl) = (b.obs.len() / b.logp.len(), b.critic.len() / b.logp.len());
    let p = cfg.ppo.clone();
    let total = n * t_len;
    let values: Vec<f32> = b.values[..total].to_vec();
    let full = FullBatch {
        obs: Tensor::from_slice(&b.obs, (t_len, n, ol), &DEV)?,
        critic: Tensor::from_slice(&b.critic, (t_len, n, cl), &DEV)?,
        actions: Tensor::from_slice(&b.actions, (t_len, n, NUM_JOINTS), &DEV)?,
        mu: Tensor::from_slice(&b.mu, (t_len, n, NUM_JOINTS), &DEV)?,
        logp: Tensor::from_slice(&b.logp, (t_len, n), &DEV)?,
        values: Tensor::from_slice(&values, (t_len, n), &DEV)?,
        adv: Tensor::from_slice(&adv, (t_len, n), &DEV)?,
        returns: Tensor::from_slice(&ret, (t_len, n), &DEV)?,
        dones: Tensor::from_slice(&b.dones, (t_len, n), &DEV)?,
    };
    let sigma_old = Tensor::from_slice(&b.sigma, NUM_JOINTS, &DEV)?;
    let hs = ac.hidden();
    let (mut pl_sum, mut vl_sum, mut kl_last, mut count) = (0.0, 0.0, 0.0, 0usize);
    for epoch in 0..p.epochs {
        let mut kl_epoch = 0.0;
        let mut kl_n = 0;
        for mb in minibatches(cfg, rng, &full, b, hs)? {
            // Actor and critic share no parameter: their losses and gradients are
            // computed at once on the two cores (the gradients are those of the summed
            // loss), then one optimiser step takes both.
            let ac = &*ac;
            let (actor, critic) = rayon::join(
                || -> CResult<_> {
                    let mu = match hs {
                        None => ac.actor_step(&ac.norm_obs(&mb.obs)?, None)?.0,
                        Some(_) => gru_means(ac, &mb)?,
                    };
                    let (pl, ent, kl) = actor_losses(ac, &p, &mu, &mb, &sigma_old)?;
                    let grads = (&pl - (&ent * p.entropy_coef)?)?.backward()?;
                    Ok((pl, kl, grads))
                },
                || -> CResult<_> {
                    let vl = value_loss(ac, &p, &mb)?;
                    let grads = (&vl * p.value_coef)?.backward()?;
                    Ok((vl, grads))
                },
            );
            let ((pl, kl, actor_grads), (vl, critic_grads)) = (actor?, critic?);
            let kl_v = f64::from(kl.to_scalar::<f32>()?);
            if std::env::var_os("DOGGY_TRAIN_DEBUG").is_some() {
                eprintln!(
                    "epoch {epoch} kl {kl_v:.5} lr {:.2e} pl {:.4} vl {:.4}",
                    opt.lr,
                    pl.to_scalar::<f32>()?,
                    vl.to_scalar::<f32>()?
                );
            }
            if p.desired_kl > 0.0 {
                if kl_v > 2.0 * p.desired_kl {
                    opt.lr = (opt.lr / 1.5).max(p.min_learning_rate);
                } else if kl_v < 0.5 * p.desired_kl && kl_v > 0.0 {
                    opt.lr = (opt.lr * 1.5).min(p.max_learning_rate);
                }
            }
            opt.step(&[&actor_grads, &critic_grads], p.max_grad_norm)?;
            ac.clamp_log_std()?;
            pl_sum += f64::from(pl.to_scalar::<f32>()?);
            vl_sum += f64::from(vl.to_scalar::<f32>()?);
            count += 1;
            kl_epoch += kl_v;
            kl_n += 1;
        }
        if epoch + 1 == p.epochs {
            kl_last = kl_epoch / kl_n.max(1) as f64;
        }
    }
    let c = count.max(1) as f64;
    Ok((pl_sum / c, vl_sum / c, kl_last))
}

/// The batch cut into `ppo.minibatches` random minibatches.
fn minibatches(
    cfg: &TrainConfig,
    rng: &mut SplitMix64,
    full: &FullBatch,
    b: &Batch,
    hidden: Option<usize>,
) -> CResult<Vec<Minibatch>> {
    let n = cfg.env.num_envs;
    let t_len = cfg.ppo.rollout_steps;
    let m = cfg.ppo.minibatches;
    let mut out = Vec::with_capacity(m);
    match hidden {
        None => {
            // Samples shuffled across time and environments.
            let total = n * t_len;
            let perm = permutation(rng, total);
            let flat = |t: &Tensor| -> CResult<Tensor> {
                let dims = t.dims();
                let rest: usize = dims[2..].iter().product();
                if dims.len() > 2 {
                    t.reshape((total, rest))
                } else {
                    t.reshape(total)
                }
            };
            let (obs, critic, actions, mu) = (
                flat(&full.obs)?,
                flat(&full.critic)?,
                flat(&full.actions)?,
                flat(&full.mu)?,
            );
            let (logp, values, adv, returns) = (
                flat(&full.logp)?,
                flat(&full.values)?,
                flat(&full.adv)?,
                flat(&full.returns)?,
            );
            let size = total / m;
            for k in 0..m {
                let idx: Vec<u32> = perm[k * size..(k + 1) * size].to_vec();
                let idx = Tensor::from_vec(idx, size, &DEV)?;
                let sel = |t: &Tensor| t.index_select(&idx, 0);
                out.push(Minibatch {
                    obs: sel(&obs)?,
                    critic: sel(&critic)?,
                    actions: sel(&actions)?,
                    mu: sel(&mu)?,
                    logp: sel(&logp)?,
                    values: sel(&values)?,
                    adv: sel(&adv)?,
                    returns: sel(&returns)?,
                    seq: None,
                });
            }
        }
        Some(hs) => {
            // Whole sequences of a subset of environments, time-major.
            let perm = permutation(rng, n);
            let size = n / m;
            for k in 0..m {
                let envs: Vec<u32> = perm[k * size..(k + 1) * size].to_vec();
                let h0: Vec<f32> = envs
                    .iter()
                    .flat_map(|&e| {
                        b.hidden0[e as usize * hs..(e as usize + 1) * hs]
                            .iter()
                            .copied()
                    })
                    .collect();
                let idx = Tensor::from_vec(envs, size, &DEV)?;
                let rows = t_len * size;
                let sel = |t: &Tensor| t.index_select(&idx, 1);
                let flat2 = |t: Tensor| -> CResult<Tensor> {
                    let d = t.dims().to_vec();
                    if d.len() == 3 {
                        t.reshape((rows, d[2]))
                    } else {
                        t.reshape(rows)
                    }
                };
                let obs_seq = sel(&full.obs)?;
                out.push(Minibatch {
                    obs: flat2(obs_seq.clone())?,
                    critic: flat2(sel(&full.critic)?)?,
                    actions: flat2(sel(&full.actions)?)?,
                    mu: flat2(sel(&full.mu)?)?,
                    logp: flat2(sel(&full.logp)?)?,
                    values: flat2(sel(&full.values)?)?,
                    adv: flat2(sel(&full.adv)?)?,
                    returns: flat2(sel(&full.returns)?)?,
                    seq: Some(Sequences {
                        obs: obs_seq,
                        dones: sel(&full.dones)?,
                        h0: Tensor::from_vec(h0, (size, hs), &DEV)?,
                    }),
                });
            }
        }
    }
    Ok(out)
}

/// A uniformly random permutation of 0..n (Fisher–Yates).
fn permutation(rng: &mut SplitMix64, n: usize) -> Vec<u32> {
    let mut p: Vec<u32> = (0..n as u32).collect();
    for i in (1..n).rev() {
        let j = rng.up_to(i as u64) as usize;
        p.swap(i, j);
    }
    p
}

/// On-CPU time of every thread of this process so far, ns (the first field of each
/// `/proc/self/task/*/schedstat`; threads that ended are not counted, and the rayon pool's
/// live for the whole run). 0 where the kernel does not expose it.
pub fn process_cpu_ns() -> u64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    tasks
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn catch_episode(caught: bool, fell: bool, closest_m: f64) -> EpisodeInfo {
        EpisodeInfo {
            mode: EpisodeMode::Catch,
            level: 4,
            replayed: false,
            ball_height_m: 0.5,
            caught,
            fell,
            ret: 0.0,
            steps: 100,
            catch_time_s: caught.then_some(1.0),
            closest_m,
            vx_rmse: 0.0,
            mean_cmd_vx: 0.0,
            mean_vx: 0.0,
            end: crate::env::EndCause::TimeOut,
        }
    }

    #[test]
    fn a_near_miss_keeps_its_level_and_only_a_clear_miss_moves_down() {
        let cfg = crate::config::CurriculumConfig {
            demote_beyond_m: 0.05,
            ..Default::default()
        };
        assert_eq!(next_level(&cfg, &catch_episode(true, false, 0.0), 4), 5);
        // Within 5 cm of the ball without holding it: the height is being learned, stay.
        assert_eq!(next_level(&cfg, &catch_episode(false, false, 0.03), 4), 4);
        assert_eq!(next_level(&cfg, &catch_episode(false, false, 0.30), 4), 3);
        // Caught but fell: not a success, not a miss.
        assert_eq!(next_level(&cfg, &catch_episode(true, true, 0.0), 4), 4);
        // The default keeps the old rule: every miss moves down.
        let old = crate::config::CurriculumConfig::default();
        assert_eq!(next_level(&old, &catch_episode(false, false, 0.03), 4), 3);
    }

    #[test]
    fn the_log_density_pulls_sigma_down_through_its_normaliser() {
        // At a = μ the only σ-dependence of log p is −Σ log σ: ∂(mean log p)/∂ log σ_j = −1.
        // With the term turned into a constant (the old code) this gradient was 0, the
        // surrogate pushed σ only upwards and σ drifted up every update.
        let log_std = Var::from_vec(vec![0.5f32.ln(); NUM_JOINTS], NUM_JOINTS, &DEV).unwrap();
        let mu = Tensor::zeros((4, NUM_JOINTS), candle_core::DType::F32, &DEV).unwrap();
        let a = mu.clone();
        let std = log_std.as_tensor().exp().unwrap();
        let z = a.broadcast_sub(&mu).unwrap().broadcast_div(&std).unwrap();
        let logp = log_prob(&z, log_std.as_tensor()).unwrap();
        let expected = -(NUM_JOINTS as f64) * (0.5f64.ln() + 0.5 * LN_2PI);
        for v in logp.to_vec1::<f32>().unwrap() {
            assert!((f64::from(v) - expected).abs() < 1e-4, "{v} vs {expected}");
        }
        let g = logp.mean_all().unwrap().backward().unwrap();
        let d = g.get(log_std.as_tensor()).expect("σ has a gradient");
        for v in d.to_vec1::<f32>().unwrap() {
            assert!(
                (v + 1.0).abs() < 1e-5,
                "∂ log p / ∂ log σ = {v}, expected −1"
            );
        }
        // One unit out: z = 1 on every action adds +z² = +1 (the σ-widening pull), net 0.
        let a1 = (&mu + 0.5).unwrap();
        let z1 = a1.broadcast_sub(&mu).unwrap().broadcast_div(&std).unwrap();
        let g1 = log_prob(&z1, log_std.as_tensor())
            .unwrap()
            .mean_all()
            .unwrap()
            .backward()
            .unwrap();
        for v in g1
            .get(log_std.as_tensor())
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
        {
            assert!(v.abs() < 1e-5, "{v}");
        }
    }
}
