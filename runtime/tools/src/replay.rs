//! `doggy-rt replay PATH.mcap --policy SPEC`: run a policy on the inputs a recording holds and
//! compare its actions with the recorded ones.
//!
//! Every recorded `JointTargets` names its inputs: the `LowState` by `state_seq`, the
//! `Target` by its capture and publish stamps, the tick by `stamp_ns`; the newest `Command`
//! stamped before the tick is the command. The policy is stepped in the recorded order, as
//! the policy task did (stand ramp first when the spec has one, a fresh start after an
//! operator stop), so a recurrent policy sees the same history. It needs a recording from the
//! run's start (`start --record`): a recording joined half-way has lost the early history.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use anyhow::{bail, Context, Result};
use doggy_contract::{topic, Command, CommandMode, JointTargets, LowState, Target, NUM_JOINTS};
use doggy_policy::{Inputs, Policy, PolicySpec};
use doggy_record::{channel_topic, read::Recording};

/// What a replay found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayReport {
    /// How much of the file was read (a killed run's recording ends mid-record).
    pub read: String,
    /// Recorded policy outputs.
    pub recorded: usize,
    /// Steps where the model ran and its action was compared.
    pub compared: usize,
    /// Of those, steps whose joint targets were bit-identical.
    pub identical: usize,
    /// Outputs of the stand ramp or an operator stop (not the model's; not compared).
    pub not_model: usize,
    /// Outputs whose `LowState` or `Target` is not in the recording (not compared).
    pub missing_inputs: usize,
    /// Largest |q* replayed − q* recorded| over every joint and step, rad.
    pub max_abs_diff: f64,
    /// Mean of the per-step largest difference, rad.
    pub mean_abs_diff: f64,
    /// Step (index among the recorded outputs) of the largest difference.
    pub worst_step: Option<usize>,
}

impl fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "recording: {}", self.read)?;
        writeln!(
            f,
            "replayed {} recorded policy outputs: {} compared, {} bit-identical, {} stand/stop (not the model), {} with inputs missing",
            self.recorded, self.compared, self.identical, self.not_model, self.missing_inputs
        )?;
        write!(
            f,
            "joint targets: max |Δq*| {:.3e} rad{}, mean {:.3e} rad",
            self.max_abs_diff,
            self.worst_step
                .map_or(String::new(), |s| format!(" (output {s})")),
            self.mean_abs_diff
        )
    }
}

/// Replay `path` through the policy of `spec_path`.
pub fn replay(path: &Path, spec_path: &Path) -> Result<ReplayReport> {
    let spec =
        PolicySpec::load(spec_path).with_context(|| format!("--policy {}", spec_path.display()))?;
    let rec = Recording::open(path)?;
    let read = rec.end()?.to_string();
    let states: Vec<LowState> = rec.messages(&channel_topic(topic::LOW_STATE))?;
    let targets: Vec<Target> = rec.messages(&channel_topic(topic::TARGET))?;
    let commands: Vec<Command> = rec.messages(&channel_topic(topic::COMMAND))?;
    let actions: Vec<JointTargets> = rec.messages(&channel_topic(topic::JOINT_TARGETS))?;
    if actions.is_empty() {
        bail!(
            "{} holds no joint targets (/joint_targets): nothing to compare",
            path.display()
        );
    }
    let by_seq: HashMap<u64, &LowState> = states.iter().map(|s| (s.seq, s)).collect();
    let by_stamp: HashMap<(u64, u64), &Target> = targets
        .iter()
        .map(|t| ((t.capture_ns, t.publish_ns), t))
        .collect();
    let mut policy = Policy::new(&spec)?;
    let stand_s = spec
        .stand
        .as_ref()
        .map_or(0.0, |s| (s.config.ramp_s + s.hold_s) as f64);
    let start_ns = actions[0].stamp_ns;
    let mut in_stand = stand_s > 0.0;
    let mut stopped = false;
    let mut report = ReplayReport {
        read,
        recorded: actions.len(),
        ..ReplayReport::default()
    };
    let mut sum = 0.0;
    let mut command_at = 0usize;
    let mut command = Command::default();
    for (k, jt) in actions.iter().enumerate() {
        while command_at < commands.len() && commands[command_at].stamp_ns <= jt.stamp_ns {
            command = commands[command_at];
            command_at += 1;
        }
        if command.mode == CommandMode::Stop as u8 {
            stopped = true;
            report.not_model += 1;
            continue;
        }
        if stopped {
            stopped = false;
            policy.reset();
        }
        if in_stand {
            if (jt.stamp_ns.saturating_sub(start_ns) as f64) * 1e-9 < stand_s {
                report.not_model += 1;
                continue;
            }
            in_stand = false;
            policy.reset();
        }
        let Some(state) = by_seq.get(&jt.state_seq) else {
            report.missing_inputs += 1;
            continue;
        };
        let target = match jt.target_capture_ns {
            0 => None,
            _ => match by_stamp.get(&(jt.target_capture_ns, jt.target_publish_ns)) {
                Some(t) => Some(*t),
                None => {
                    report.missing_inputs += 1;
                    continue;
                }
            },
        };
        let _ = policy.step(&Inputs {
            state,
            target,
            command: &command,
            now_ns: jt.stamp_ns,
        });
        let got = policy.targets();
        let mut worst = 0.0f64;
        let mut same = true;
        for j in 0..NUM_JOINTS {
            let d = (got.q[j] as f64 - jt.q[j] as f64).abs();
            worst = if d.is_nan() {
                f64::INFINITY
            } else {
                worst.max(d)
            };
            same &= got.q[j].to_bits() == jt.q[j].to_bits()
                && got.kp[j].to_bits() == jt.kp[j].to_bits()
                && got.kd[j].to_bits() == jt.kd[j].to_bits();
        }
        report.compared += 1;
        report.identical += same as usize;
        sum += worst;
        if report.worst_step.is_none() || worst > report.max_abs_diff {
            report.max_abs_diff = worst;
            report.worst_step = Some(k);
        }
    }
    if report.compared > 0 {
        report.mean_abs_diff = sum / report.compared as f64;
    }
    Ok(report)
}
