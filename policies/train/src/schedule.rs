//! The runtime's release timeline as the trainer replays it, read from the same place the
//! runtime reads it: the `[schedule]` of `runtime/app/default.toml`, compiled in. A change of
//! the runtime's policy or perception phase or rate changes training with it instead of
//! drifting from a copy.

use std::collections::BTreeMap;

use doggy_sched::{Schedule, TaskConfig};
use serde::Deserialize;

/// The runtime's default configuration (only its `[schedule]` is read here).
const RUNTIME_DEFAULTS: &str = include_str!("../../../runtime/app/default.toml");

/// When the policy and perception run relative to the PD tick whose state they see.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timeline {
    /// Policy period, ns.
    pub policy_period_ns: u64,
    /// Policy release after the PD release of the same instant, ns.
    pub policy_phase_ns: u64,
    /// Perception period, ns.
    pub perception_period_ns: u64,
    /// First perception release after the first PD release, ns.
    pub perception_phase_ns: u64,
}

#[derive(Deserialize)]
struct Defaults {
    schedule: BTreeMap<String, TaskConfig>,
}

impl Timeline {
    /// The timeline of the runtime's default schedule.
    pub fn runtime_default() -> Result<Self, String> {
        let defaults: Defaults = toml::from_str(RUNTIME_DEFAULTS)
            .map_err(|e| format!("runtime/app/default.toml: {e}"))?;
        Self::of(&defaults.schedule)
    }

    /// The timeline of a schedule given as its config tables.
    pub fn of(tables: &BTreeMap<String, TaskConfig>) -> Result<Self, String> {
        let schedule = Schedule::from_configs(tables.iter().map(|(k, v)| (k.as_str(), v)))
            .map_err(|e| e.to_string())?;
        let task = |name: &str| {
            schedule
                .task(name)
                .ok_or_else(|| format!("the runtime's schedule has no enabled `{name}` task"))
        };
        let (pd, policy, perception) = (task("pd")?, task("policy")?, task("perception")?);
        let after_pd = |phase_ns: u64, name: &str| {
            phase_ns.checked_sub(pd.phase_ns).ok_or_else(|| {
                format!("the runtime's `{name}` is released before the PD loop's phase")
            })
        };
        Ok(Self {
            policy_period_ns: policy.period_ns,
            policy_phase_ns: after_pd(policy.phase_ns, "policy")?,
            perception_period_ns: perception.period_ns,
            perception_phase_ns: after_pd(perception.phase_ns, "perception")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_timeline_is_the_runtimes() {
        let t = Timeline::runtime_default().unwrap();
        // docs/timing.md: PD at 0, policy at +0.5 ms every 20 ms, perception at +1 ms at 30 Hz.
        assert_eq!(t.policy_period_ns, 20_000_000);
        assert_eq!(t.policy_phase_ns, 500_000);
        assert_eq!(t.perception_period_ns, 33_333_333);
        assert_eq!(t.perception_phase_ns, 1_000_000);
    }

    #[test]
    fn phases_are_relative_to_the_pd_loop_and_must_follow_it() {
        let mut tables: BTreeMap<String, TaskConfig> = toml::from_str::<Defaults>(RUNTIME_DEFAULTS)
            .unwrap()
            .schedule;
        tables.get_mut("pd").unwrap().phase_us = 200;
        let t = Timeline::of(&tables).unwrap();
        assert_eq!(t.policy_phase_ns, 300_000);
        tables.get_mut("pd").unwrap().phase_us = 800;
        let e = Timeline::of(&tables).unwrap_err();
        assert!(e.contains("`policy` is released before"), "{e}");
        tables.get_mut("perception").unwrap().enabled = false;
        assert!(Timeline::of(&tables)
            .unwrap_err()
            .contains("no enabled `perception`"));
    }
}
