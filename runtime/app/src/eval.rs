//! `doggy-rt eval`: the paper's success-rate protocol on the full runtime.
//!
//! Each trial is one lockstep run of `start` — the same PD loop, safety supervisor, policy
//! task and perception as any other run — with the robot at a seeded random heading, the
//! ball hanging at the height under test (layout: [`doggy_eval::layout`]), Catch mode
//! commanded from the start, and the referee ([`doggy_eval::RefereeTask`]) in its slot,
//! which ends the run as soon as the trial is decided. Trials run on `jobs` threads, each
//! with its own instance; a trial's result depends only on its seed.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use doggy_eval::judge::Verdict;
use doggy_eval::summary::{height_key, TrialRecord};
use doggy_eval::{EvalReport, HeightSummary, TrialLayout, TrialResult};
use doggy_mujoco::{ScenarioConfig, ScenarioKind};
use doggy_sched::StopFlag;

use crate::config::RuntimeConfig;
use crate::run::{self, Backend, PerceptionMode, StartOptions};

/// Lowest and highest ball height `eval` accepts, m (the built-in model's mouth stands at
/// about 0.28 m; the paper's sim record is 1.05 m).
pub const HEIGHT_RANGE: (f64, f64) = (0.1, 1.5);

/// What `doggy-rt eval` was asked.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Policy spec; `None` runs the stand policy (a baseline that never leaves its spot).
    pub policy: Option<PathBuf>,
    /// Ball heights, m.
    pub heights: Vec<f64>,
    /// Trials per height.
    pub trials: usize,
    /// Run seed.
    pub seed: u64,
    /// Camera detector or ground truth.
    pub perception: PerceptionMode,
    /// Parallel trials.
    pub jobs: usize,
    /// The runtime configuration (with `--mjcf` applied).
    pub config: RuntimeConfig,
    /// Where it came from.
    pub config_source: String,
    /// Output directory.
    pub out: PathBuf,
    /// Show a progress bar.
    pub progress: bool,
}

/// Parse `0.5,0.7,0.9`.
pub fn parse_heights(s: &str) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    for part in s.split(',') {
        let h: f64 = part
            .trim()
            .parse()
            .with_context(|| format!("--heights: `{part}` is not a number"))?;
        if !(h.is_finite() && (HEIGHT_RANGE.0..=HEIGHT_RANGE.1).contains(&h)) {
            bail!(
                "--heights: {h} m is out of range: ball heights must be within {}–{} m",
                HEIGHT_RANGE.0,
                HEIGHT_RANGE.1
            );
        }
        if out.iter().any(|x: &f64| (x - h).abs() < 1e-9) {
            bail!("--heights: {h} m is given twice");
        }
        out.push(h);
    }
    if out.is_empty() {
        bail!("--heights: give at least one height");
    }
    Ok(out)
}

impl EvalOptions {
    fn validate(&self) -> Result<()> {
        if self.trials == 0 {
            bail!("--trials must be at least 1");
        }
        if self.trials > 100_000 {
            bail!("--trials {} is more than 100000 per height", self.trials);
        }
        if self.jobs == 0 {
            bail!("--jobs must be at least 1");
        }
        self.config
            .eval
            .rules
            .validate()
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("[eval.rules] in {}", self.config_source))?;
        self.config
            .eval
            .layout
            .validate()
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("[eval.layout] in {}", self.config_source))?;
        Ok(())
    }
}

/// The run configuration of one trial.
pub fn trial_config(base: &RuntimeConfig, layout: &TrialLayout) -> RuntimeConfig {
    let mut cfg = base.clone();
    let (x, y) = layout.ball_xy();
    cfg.mujoco.scenarios.insert(
        "eval".into(),
        ScenarioConfig {
            kind: ScenarioKind::Hanging,
            height_m: layout.height_m,
            distance_m: x,
            lateral_m: y,
            ..ScenarioConfig::default()
        },
    );
    cfg.mujoco.scenario = "eval".into();
    cfg.mujoco.initial_base_yaw_rad = layout.yaw_rad;
    if let Some(r) = cfg.schedule.get_mut("referee") {
        r.enabled = true;
    }
    // Nothing reads the monitor's summary in a trial: the referee judges.
    if let Some(m) = cfg.schedule.get_mut("monitor") {
        m.enabled = false;
    }
    cfg
}

/// What one trial cost: simulated seconds, wall seconds (set-up included) and the wall
/// seconds of those inside MuJoCo's step functions.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrialCost {
    /// Simulated time, s.
    pub sim_s: f64,
    /// Wall time of the whole trial, s.
    pub wall_s: f64,
    /// Wall time inside `mj_step1`/`mj_step2`, s.
    pub physics_s: f64,
}

/// A trial's verdict and its cost, or why it could not run.
type TrialOutcome = Result<(TrialResult, TrialCost)>;

/// Run one trial on this thread: a lockstep `start` that the referee stops.
pub fn run_trial(
    opts: &EvalOptions,
    layout: &TrialLayout,
    instance: &str,
) -> Result<(TrialResult, TrialCost)> {
    let started = Instant::now();
    let rules = opts.config.eval.rules.clone();
    let cfg = trial_config(&opts.config, layout);
    // The referee judges in its own slot (`[graph.tasks.referee] kind = "referee"`), a kind
    // of this trial's: it hands the verdict over and stops the run.
    let verdict: Verdict = Arc::new(Mutex::new(None));
    let stop = StopFlag::new();
    let mut kinds = crate::kinds::Registry::builtin();
    let (v, s, r) = (verdict.clone(), stop.clone(), rules.clone());
    kinds.register(
        "referee",
        doggy_eval::RefereeTask::PORTS,
        move |ports, _params| {
            let task = doggy_eval::RefereeTask::new(ports, &r, v.clone(), s.clone())?;
            Ok(Box::new(task))
        },
    );
    let start = StartOptions {
        backend: Backend::Mujoco,
        config: cfg,
        config_source: opts.config_source.clone(),
        duration_s: Some(rules.judge_from_s + rules.time_limit_s + rules.hold_s + 1.0),
        lockstep: true,
        seed: layout.seed,
        no_camera: opts.perception == PerceptionMode::Truth,
        instance: instance.to_string(),
        report_dir: None,
        record: None,
        record_video: None,
        foxglove: None,
        policy: opts.policy.clone(),
        perception: opts.perception,
        command: Some(doggy_operator::OperatorCommand {
            mode: doggy_contract::CommandMode::Catch,
            vx: 0.0,
            vy: 0.0,
            yaw_rate: 0.0,
        }),
        kinds,
    };
    let outcome = run::start(&start, &stop)?;
    let sim_s = outcome
        .stats
        .tasks
        .iter()
        .find(|t| t.name == "pd")
        .map_or(0.0, |t| t.ticks as f64 * 0.002);
    let result = verdict
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .take()
        .context(
            "the trial ended without a verdict (the run stopped before the referee decided)",
        )?;
    let cost = TrialCost {
        sim_s,
        wall_s: started.elapsed().as_secs_f64(),
        physics_s: outcome.physics_wall_ns.unwrap_or(0) as f64 * 1e-9,
    };
    Ok((result, cost))
}

/// Run every trial, write `eval.json` and `eval.html` into `opts.out`, return the report.
pub fn eval(opts: &EvalOptions) -> Result<EvalReport> {
    opts.validate()?;
    if let Some(p) = &opts.policy {
        doggy_policy::PolicySpec::load(p).with_context(|| format!("--policy {}", p.display()))?;
    }
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("cannot create {}", opts.out.display()))?;
    let layouts: Vec<TrialLayout> = opts
        .heights
        .iter()
        .enumerate()
        .flat_map(|(hi, &h)| (0..opts.trials).map(move |t| (hi, t, h)))
        .map(|(hi, t, h)| TrialLayout::draw(&opts.config.eval.layout, opts.seed, hi, t, h))
        .collect();
    let results: Vec<Mutex<Option<TrialOutcome>>> =
        layouts.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let bar = opts.progress.then(|| {
        let b = indicatif::ProgressBar::new(layouts.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} trials, {per_sec}, eta {eta} | {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let successes = AtomicUsize::new(0);
    let cpu_before = process_cpu_s();
    let started = Instant::now();
    let tag = format!("eval{}", std::process::id());
    std::thread::scope(|scope| {
        for job in 0..opts.jobs.min(layouts.len()) {
            let (layouts, results, next, bar, successes, tag) =
                (&layouts, &results, &next, &bar, &successes, &tag);
            scope.spawn(move || loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some(layout) = layouts.get(i) else { break };
                let instance = format!("{tag}-{job}");
                let r = run_trial(opts, layout, &instance);
                if let Ok((res, _)) = &r {
                    successes.fetch_add(usize::from(res.success), Ordering::SeqCst);
                }
                *results[i].lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
                if let Some(b) = bar {
                    b.inc(1);
                    b.set_message(format!("{} successes", successes.load(Ordering::SeqCst)));
                }
            });
        }
    });
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let wall_s = started.elapsed().as_secs_f64();
    let cpu_s = process_cpu_s() - cpu_before;
    let mut records = Vec::with_capacity(layouts.len());
    let mut total = TrialCost::default();
    for (layout, slot) in layouts.iter().zip(results) {
        let r = slot
            .into_inner()
            .unwrap_or_else(|p| p.into_inner())
            .context("a trial did not run")?
            .with_context(|| {
                format!(
                    "trial at {} m (seed {}) failed to run",
                    layout.height_m, layout.seed
                )
            })?;
        total.sim_s += r.1.sim_s;
        total.wall_s += r.1.wall_s;
        total.physics_s += r.1.physics_s;
        records.push(TrialRecord {
            layout: *layout,
            result: r.0,
        });
    }
    let mut heights = std::collections::BTreeMap::new();
    for &h in &opts.heights {
        let of: Vec<&TrialResult> = records
            .iter()
            .filter(|r| (r.layout.height_m - h).abs() < 1e-12)
            .map(|r| &r.result)
            .collect();
        heights.insert(height_key(h), HeightSummary::of(&of));
    }
    let report = EvalReport {
        policy: opts
            .policy
            .as_ref()
            .map_or("stand (built-in)".into(), |p| p.display().to_string()),
        perception: opts.perception.as_str().into(),
        physics: match opts.config.mujoco.timestep_s {
            Some(step) => format!(
                "{} ({} ms step)",
                opts.config.mujoco.physics.name(),
                step * 1e3
            ),
            None => opts.config.mujoco.physics.name().to_string(),
        },
        seed: opts.seed,
        jobs: opts.jobs,
        heights,
        episodes_per_s: records.len() as f64 / wall_s.max(1e-9),
        sim_speed: total.sim_s / wall_s.max(1e-9),
        wall_s,
        physics_share: total.physics_s / total.wall_s.max(1e-9),
        cpu_s,
        trials: records,
    };
    write(
        &opts.out.join("eval.json"),
        &serde_json::to_string_pretty(&report)?,
    )?;
    write(&opts.out.join("eval.html"), &report.html())?;
    Ok(report)
}

/// User + system CPU time of this process so far, s (0 if the kernel will not say).
fn process_cpu_s() -> f64 {
    // SAFETY: getrusage writes one `rusage` into the zeroed struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `usage` is a valid, writable rusage.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return 0.0;
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    secs(usage.ru_utime) + secs(usage.ru_stime)
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}
