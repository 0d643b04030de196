//! The conformance check: load a spec and its model, run it on synthetic or recorded inputs
//! (see [`crate::InputRecord`]) and report shapes, per-term ranges, action ranges and step
//! time, before a robot ever moves.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use doggy_contract::{Command, CommandMode, LowState, Target, NUM_JOINTS};

use crate::{Inputs, Policy, PolicyError, PolicySpec, TensorInfo};

/// Range of one observation term over the check.
#[derive(Debug, Clone, PartialEq)]
pub struct TermRange {
    /// Term name.
    pub label: String,
    /// First index in the observation vector.
    pub offset: usize,
    /// Values (size × history).
    pub len: usize,
    /// Smallest value seen.
    pub min: f32,
    /// Largest value seen.
    pub max: f32,
}

/// What [`check`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    /// Spec name.
    pub name: String,
    /// The ONNX file.
    pub model_path: PathBuf,
    /// Bound tensors and shapes.
    pub io: Vec<TensorInfo>,
    /// Observation length.
    pub obs_len: usize,
    /// Nodes of the optimised plan.
    pub plan_nodes: usize,
    /// Load + optimise + plan time, ms.
    pub load_ms: f64,
    /// Per-term ranges.
    pub terms: Vec<TermRange>,
    /// Policy joint order.
    pub joints: Vec<String>,
    /// Raw (clipped) action range per policy joint.
    pub action_min: [f32; NUM_JOINTS],
    /// See `action_min`.
    pub action_max: [f32; NUM_JOINTS],
    /// Joint-target range per policy joint, rad.
    pub target_min: [f32; NUM_JOINTS],
    /// See `target_min`.
    pub target_max: [f32; NUM_JOINTS],
    /// What the policy was fed: `synthetic` or `recorded <file> (<n> periods)`.
    pub inputs: String,
    /// Steps timed.
    pub steps: usize,
    /// Step time (observation + model + actions), µs.
    pub step_p50_us: f64,
    /// 99th percentile, µs.
    pub step_p99_us: f64,
    /// Worst, µs.
    pub step_max_us: f64,
    /// Steps with a non-finite output.
    pub faults: u64,
    /// Did every step give finite actions?
    pub all_finite: bool,
    /// The step time fits the policy period with a 10× margin.
    pub fits_period: bool,
}

/// Load `spec_path` and its model and run `steps` = 1000 steps on synthetic observations.
pub fn check(spec_path: impl AsRef<Path>) -> Result<CheckReport, PolicyError> {
    let spec = PolicySpec::load(spec_path)?;
    check_spec(&spec, 1000)
}

/// Deterministic pseudo-random numbers in [−1, 1].
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

/// Synthetic inputs for step `k`: a gently rolling and pitching base walking forward, joints
/// swinging around the default pose, a command, a target that comes and goes.
fn synthetic(
    k: usize,
    rng: &mut Lcg,
    default_q: &[f32; NUM_JOINTS],
) -> (LowState, Target, Command) {
    let t = k as f32 * 0.02;
    let mut s = LowState::default();
    s.seq = k as u64 + 1;
    s.stamp_ns = k as u64 * 20_000_000;
    for (c, q0) in default_q.iter().enumerate() {
        s.q[c] = q0 + 0.3 * (t * 6.0 + c as f32).sin() + 0.02 * rng.next();
        s.dq[c] = 1.8 * (t * 6.0 + c as f32).cos() + 0.5 * rng.next();
    }
    let (roll, pitch) = (0.15 * (t * 1.3).sin(), 0.2 * (t * 0.7).sin());
    let (cr, sr, cp, sp) = (
        (roll / 2.0).cos(),
        (roll / 2.0).sin(),
        (pitch / 2.0).cos(),
        (pitch / 2.0).sin(),
    );
    s.imu.quat = [cr * cp, sr * cp, cr * sp, -sr * sp];
    s.imu.gyro = [0.5 * rng.next(), 0.5 * rng.next(), 0.8 * rng.next()];
    s.imu.accel = [0.0, 0.0, 9.81];
    s.base_lin_vel = [0.6 + 0.2 * rng.next(), 0.1 * rng.next(), 0.05 * rng.next()];
    s.base_lin_vel_valid = 1;
    let mut target = Target::default();
    target.seq = (k / 2) as u64 + 1;
    target.capture_ns = s.stamp_ns.saturating_sub(40_000_000);
    target.publish_ns = s.stamp_ns.saturating_sub(10_000_000);
    target.detected = ((k / 50) % 3 != 2) as u8;
    target.confidence = target.detected as f32;
    target.position = [0.8 + 0.5 * (t * 0.5).sin(), 0.3 * (t * 0.9).sin(), -0.1];
    let mut command = Command::default();
    command.mode = if (k / 200).is_multiple_of(2) {
        CommandMode::Walk
    } else {
        CommandMode::Catch
    } as u8;
    command.vx = 0.8 * (t * 0.3).sin();
    command.vy = 0.2 * (t * 0.2).cos();
    command.yaw_rate = 0.5 * (t * 0.4).sin();
    (s, target, command)
}

/// Run a loaded spec for `steps` steps on synthetic inputs (after 50 warm-up steps) and
/// report.
pub fn check_spec(spec: &PolicySpec, steps: usize) -> Result<CheckReport, PolicyError> {
    let mut rng = Lcg(7);
    let mut default_q = None;
    run_check(spec, steps, 50, "synthetic".into(), |k, policy| {
        let q0 = *default_q.get_or_insert_with(|| {
            let r = policy.resolved();
            let mut q = [0.0; NUM_JOINTS];
            for j in 0..NUM_JOINTS {
                q[r.to_contract[j]] = r.default_pos[j];
            }
            q
        });
        let (s, target, command) = synthetic(k, &mut rng, &q0);
        let now = s.stamp_ns;
        (s, Some(target), command, now)
    })
}

/// Replay recorded inputs (every record once, in order; the first 10 % warm the model up
/// and are not timed or ranged) and report.
pub fn check_recorded(
    spec: &PolicySpec,
    records: &[crate::InputRecord],
    source: &str,
) -> Result<CheckReport, PolicyError> {
    if records.len() < 10 {
        return Err(PolicyError::Run(format!(
            "{source} holds {} recorded periods; the check needs at least 10",
            records.len()
        )));
    }
    let warm_up = records.len() / 10;
    let label = format!("recorded {source} ({} periods)", records.len());
    run_check(spec, records.len() - warm_up, warm_up, label, |k, _| {
        let r = &records[k];
        (r.state, r.target, r.command, r.now_ns)
    })
}

/// One period's inputs: state, target, command, executor time (ns).
type Fed = (LowState, Option<Target>, Command, u64);

fn run_check(
    spec: &PolicySpec,
    steps: usize,
    warm_up: usize,
    inputs_label: String,
    mut feed: impl FnMut(usize, &Policy) -> Fed,
) -> Result<CheckReport, PolicyError> {
    let t0 = Instant::now();
    let mut policy = Policy::new(spec)?;
    let load_ms = t0.elapsed().as_secs_f64() * 1e3;
    let r = policy.resolved().clone();
    let layout = policy.layout();
    let mut terms: Vec<TermRange> = layout
        .iter()
        .map(|(label, offset, len)| TermRange {
            label: label.clone(),
            offset: *offset,
            len: *len,
            min: f32::INFINITY,
            max: f32::NEG_INFINITY,
        })
        .collect();
    let mut action_min = [f32::INFINITY; NUM_JOINTS];
    let mut action_max = [f32::NEG_INFINITY; NUM_JOINTS];
    let mut target_min = [f32::INFINITY; NUM_JOINTS];
    let mut target_max = [f32::NEG_INFINITY; NUM_JOINTS];
    let mut times = Vec::with_capacity(steps);
    let mut all_finite = true;
    for k in 0..warm_up + steps {
        let (s, target, command, now_ns) = feed(k, &policy);
        let inputs = Inputs {
            state: &s,
            target: target.as_ref(),
            command: &command,
            now_ns,
        };
        let t = Instant::now();
        let outcome = policy.step(&inputs);
        let dt = t.elapsed();
        all_finite &= outcome.ok;
        if k < warm_up {
            continue;
        }
        times.push(dt.as_secs_f64() * 1e6);
        let obs = policy.observation();
        for tr in &mut terms {
            for v in &obs[tr.offset..tr.offset + tr.len] {
                tr.min = tr.min.min(*v);
                tr.max = tr.max.max(*v);
            }
        }
        let a = policy.action();
        let q = policy.targets().q;
        for j in 0..NUM_JOINTS {
            action_min[j] = action_min[j].min(a[j]);
            action_max[j] = action_max[j].max(a[j]);
            let c = r.to_contract[j];
            target_min[j] = target_min[j].min(q[c]);
            target_max[j] = target_max[j].max(q[c]);
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let pct = |p: f64| {
        if times.is_empty() {
            0.0
        } else {
            times[((times.len() - 1) as f64 * p).round() as usize]
        }
    };
    let step_p99_us = pct(0.99);
    Ok(CheckReport {
        name: spec.name.clone(),
        model_path: spec.model_path(),
        io: policy.model().io().to_vec(),
        obs_len: r.obs_len,
        plan_nodes: policy.model().node_count(),
        load_ms,
        terms,
        joints: spec.joint_order.clone(),
        inputs: inputs_label,
        action_min,
        action_max,
        target_min,
        target_max,
        steps,
        step_p50_us: pct(0.5),
        step_p99_us,
        step_max_us: pct(1.0),
        faults: policy.counters().faults,
        all_finite,
        fits_period: step_p99_us * 10.0 < spec.period_s * 1e6,
    })
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "policy `{}` ({})", self.name, self.model_path.display())?;
        writeln!(
            f,
            "  model: {} plan nodes, loaded and optimised in {:.1} ms",
            self.plan_nodes, self.load_ms
        )?;
        for t in &self.io {
            writeln!(f, "  {:<12} {:<10} {:?}", t.role, t.name, t.shape)?;
        }
        writeln!(f, "  inputs: {}", self.inputs)?;
        writeln!(f, "  observation: {} values", self.obs_len)?;
        for t in &self.terms {
            writeln!(
                f,
                "    [{:>3}..{:>3}) {:<20} {:>9.3} … {:<9.3}",
                t.offset,
                t.offset + t.len,
                t.label,
                t.min,
                t.max
            )?;
        }
        writeln!(f, "  actions (raw, clipped) and joint targets (rad):")?;
        for j in 0..self.joints.len() {
            writeln!(
                f,
                "    {:<9} action {:>8.3} … {:<8.3} target {:>7.3} … {:<7.3}",
                self.joints[j],
                self.action_min[j],
                self.action_max[j],
                self.target_min[j],
                self.target_max[j]
            )?;
        }
        writeln!(
            f,
            "  step time over {} steps: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs{}",
            self.steps,
            self.step_p50_us,
            self.step_p99_us,
            self.step_max_us,
            if self.fits_period {
                ""
            } else {
                " (p99 × 10 exceeds the policy period!)"
            }
        )?;
        write!(
            f,
            "  outputs finite: {} ({} faults)",
            if self.all_finite { "yes" } else { "NO" },
            self.faults
        )
    }
}
