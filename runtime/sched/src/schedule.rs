//! The schedule as data: what runs, how often, where, and how urgently.

use serde::Deserialize;

/// One task as written in the config (`[schedule.<name>]`). Validated into a [`TaskSpec`].
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// Release rate, Hz. The period is `1e9 / rate_hz` ns, rounded to the nearest ns.
    pub rate_hz: f64,
    /// Offset of the first release from the schedule's start, µs.
    #[serde(default)]
    pub phase_us: u64,
    /// CPU core the task's thread is pinned to.
    pub core: usize,
    /// `SCHED_FIFO` priority, 1–99 (higher preempts lower).
    pub priority: i32,
    /// Relative deadline, µs (default: the period).
    #[serde(default)]
    pub deadline_us: Option<u64>,
    /// Set false to leave the task out of the run.
    #[serde(default = "enabled_default")]
    pub enabled: bool,
}

fn enabled_default() -> bool {
    true
}

/// A validated task of a [`Schedule`].
#[derive(Debug, Clone, PartialEq)]
pub struct TaskSpec {
    /// Name, unique in the schedule.
    pub name: String,
    /// Period, ns (> 0).
    pub period_ns: u64,
    /// Phase of the first release, ns (< period).
    pub phase_ns: u64,
    /// Core to pin to.
    pub core: usize,
    /// FIFO priority, 1–99.
    pub priority: i32,
    /// Relative deadline, ns (0 < deadline ≤ period).
    pub deadline_ns: u64,
}

impl TaskSpec {
    /// A task at `rate_hz` on core 0, priority 50, phase 0, deadline = period.
    /// Non-positive or non-finite rates give a period of 0, which [`Schedule::new`] rejects.
    pub fn new(name: &str, rate_hz: f64) -> Self {
        let period_ns = period_from_rate(rate_hz).unwrap_or(0);
        Self {
            name: name.to_string(),
            period_ns,
            phase_ns: 0,
            core: 0,
            priority: 50,
            deadline_ns: period_ns,
        }
    }
    /// Pin to `core`.
    pub fn core(mut self, core: usize) -> Self {
        self.core = core;
        self
    }
    /// FIFO priority.
    pub fn priority(mut self, priority: i32) -> Self {
        self.priority = priority;
        self
    }
    /// Phase offset in µs (one too large for ns saturates, which [`Schedule::new`] refuses:
    /// a phase must be smaller than the period).
    pub fn phase_us(mut self, phase_us: u64) -> Self {
        self.phase_ns = phase_us.saturating_mul(1000);
        self
    }
    /// Relative deadline in µs (saturating like [`TaskSpec::phase_us`]; a deadline must not
    /// exceed the period).
    pub fn deadline_us(mut self, deadline_us: u64) -> Self {
        self.deadline_ns = deadline_us.saturating_mul(1000);
        self
    }
    /// Release rate implied by the period, Hz.
    pub fn rate_hz(&self) -> f64 {
        1e9 / self.period_ns as f64
    }
    /// Release time of tick `k`, ns after the schedule's start.
    pub fn release_ns(&self, k: u64) -> u64 {
        self.phase_ns + k * self.period_ns
    }

    fn from_config(name: &str, c: &TaskConfig) -> Result<Self, ScheduleError> {
        let period_ns = period_from_rate(c.rate_hz).ok_or_else(|| ScheduleError::BadRate {
            task: name.to_string(),
            rate_hz: c.rate_hz,
        })?;
        // µs → ns, checked: a value that does not fit is refused by name, never wrapped into
        // a small one that would pass the checks below.
        let period_us = period_ns / 1000;
        let phase_ns =
            c.phase_us
                .checked_mul(1000)
                .ok_or_else(|| ScheduleError::PhaseTooLarge {
                    task: name.to_string(),
                    phase_us: c.phase_us,
                    period_us,
                })?;
        let deadline_ns = match c.deadline_us {
            None => period_ns,
            Some(d) => d
                .checked_mul(1000)
                .ok_or_else(|| ScheduleError::BadDeadline {
                    task: name.to_string(),
                    deadline_us: d,
                    period_us,
                })?,
        };
        Ok(Self {
            name: name.to_string(),
            period_ns,
            phase_ns,
            core: c.core,
            priority: c.priority,
            deadline_ns,
        })
    }
}

/// Fastest task a schedule takes, Hz (the PD loop runs at 500). Faster is a typo, and it
/// would make the release-coincidence check below step through billions of releases (the
/// config fuzzer found `rate_hz = 55555400` taking 20 s to refuse).
pub const MAX_RATE_HZ: f64 = 10_000.0;

fn period_from_rate(rate_hz: f64) -> Option<u64> {
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= MAX_RATE_HZ) {
        return None;
    }
    let period = (1e9 / rate_hz).round();
    (period >= 1.0 && period < u64::MAX as f64).then_some(period as u64)
}

/// A schedule that failed validation. Every message names the task and the field.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ScheduleError {
    /// Rate missing, zero, negative or not a number.
    #[error("task `{task}`: rate_hz = {rate_hz} gives no usable period; give a rate in (0, 10000] Hz (e.g. 500 for the PD loop)")]
    BadRate {
        /// Task name.
        task: String,
        /// Offending rate.
        rate_hz: f64,
    },
    /// Period of zero.
    #[error("task `{task}`: period is 0 ns; give a rate > 0 Hz")]
    ZeroPeriod {
        /// Task name.
        task: String,
    },
    /// Phase not smaller than the period.
    #[error(
        "task `{task}`: phase_us = {phase_us} must be smaller than the period ({period_us} µs)"
    )]
    PhaseTooLarge {
        /// Task name.
        task: String,
        /// Phase, µs.
        phase_us: u64,
        /// Period, µs.
        period_us: u64,
    },
    /// Deadline zero or beyond the period.
    #[error("task `{task}`: deadline_us = {deadline_us} must be in 1..={period_us} (the period)")]
    BadDeadline {
        /// Task name.
        task: String,
        /// Deadline, µs.
        deadline_us: u64,
        /// Period, µs.
        period_us: u64,
    },
    /// Priority outside SCHED_FIFO's range.
    #[error("task `{task}`: priority {priority} is outside SCHED_FIFO's 1..=99")]
    BadPriority {
        /// Task name.
        task: String,
        /// Offending priority.
        priority: i32,
    },
    /// Core not present (or not allowed) on this machine.
    #[error(
        "task `{task}`: core {core} does not exist on this machine (usable cores: {available:?})"
    )]
    NoSuchCore {
        /// Task name.
        task: String,
        /// Requested core.
        core: usize,
        /// Cores this process may run on.
        available: Vec<usize>,
    },
    /// Two tasks with the same name.
    #[error("task `{task}` is defined twice")]
    Duplicate {
        /// Task name.
        task: String,
    },
    /// Two tasks on one core released at the same instant.
    #[error("tasks `{a}` and `{b}` share core {core} and are both released at t = {at_ns} ns; give one of them a different phase_us")]
    CoincidentRelease {
        /// First task.
        a: String,
        /// Second task.
        b: String,
        /// Shared core.
        core: usize,
        /// First coincident release, ns after start.
        at_ns: u64,
    },
    /// Nothing to run.
    #[error("the schedule has no enabled task")]
    Empty,
}

/// A validated schedule, tasks in their fixed release order for equal release times
/// (priority high to low, then the order given).
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    tasks: Vec<TaskSpec>,
}

/// How far ahead [`Schedule::new`] looks for coincident releases on a shared core.
const COINCIDENCE_HORIZON_NS: u64 = 10_000_000_000;

impl Schedule {
    /// Validate tasks (in the order given). Checks periods, phases, deadlines, priorities,
    /// unique names, and that tasks sharing a core are never released at the same instant
    /// within the first 10 s (the pattern of the default rates repeats every 100 ms).
    pub fn new(tasks: Vec<TaskSpec>) -> Result<Self, ScheduleError> {
        if tasks.is_empty() {
            return Err(ScheduleError::Empty);
        }
        for (i, t) in tasks.iter().enumerate() {
            if tasks[..i].iter().any(|o| o.name == t.name) {
                return Err(ScheduleError::Duplicate {
                    task: t.name.clone(),
                });
            }
            if t.period_ns == 0 {
                return Err(ScheduleError::ZeroPeriod {
                    task: t.name.clone(),
                });
            }
            if t.phase_ns >= t.period_ns {
                return Err(ScheduleError::PhaseTooLarge {
                    task: t.name.clone(),
                    phase_us: t.phase_ns / 1000,
                    period_us: t.period_ns / 1000,
                });
            }
            if t.deadline_ns == 0 || t.deadline_ns > t.period_ns {
                return Err(ScheduleError::BadDeadline {
                    task: t.name.clone(),
                    deadline_us: t.deadline_ns / 1000,
                    period_us: t.period_ns / 1000,
                });
            }
            if !(1..=99).contains(&t.priority) {
                return Err(ScheduleError::BadPriority {
                    task: t.name.clone(),
                    priority: t.priority,
                });
            }
        }
        let mut tasks = tasks;
        // Stable: equal priorities keep the order they were given in.
        tasks.sort_by_key(|t| std::cmp::Reverse(t.priority));
        let schedule = Self { tasks };
        schedule.check_coincidences()?;
        Ok(schedule)
    }

    /// Build from config tables (name → config), in the order given.
    /// Disabled tasks are left out.
    pub fn from_configs<'a>(
        configs: impl IntoIterator<Item = (&'a str, &'a TaskConfig)>,
    ) -> Result<Self, ScheduleError> {
        let mut specs = Vec::new();
        for (name, c) in configs {
            if c.enabled {
                specs.push(TaskSpec::from_config(name, c)?);
            }
        }
        Self::new(specs)
    }

    /// Check every task's core against the cores this process may use.
    pub fn check_cores(&self, available: &[usize]) -> Result<(), ScheduleError> {
        for t in &self.tasks {
            if !available.contains(&t.core) {
                return Err(ScheduleError::NoSuchCore {
                    task: t.name.clone(),
                    core: t.core,
                    available: available.to_vec(),
                });
            }
        }
        Ok(())
    }

    /// Tasks in release order for equal release times.
    pub fn tasks(&self) -> &[TaskSpec] {
        &self.tasks
    }

    /// A task by name.
    pub fn task(&self, name: &str) -> Option<&TaskSpec> {
        self.tasks.iter().find(|t| t.name == name)
    }

    /// Remove a task (for example the camera when rendering is off).
    pub fn without(&self, name: &str) -> Result<Self, ScheduleError> {
        Self::new(
            self.tasks
                .iter()
                .filter(|t| t.name != name)
                .cloned()
                .collect(),
        )
    }

    fn check_coincidences(&self) -> Result<(), ScheduleError> {
        for (i, a) in self.tasks.iter().enumerate() {
            for b in &self.tasks[i + 1..] {
                if a.core != b.core {
                    continue;
                }
                if let Some(at_ns) = first_coincidence(a, b, COINCIDENCE_HORIZON_NS) {
                    return Err(ScheduleError::CoincidentRelease {
                        a: a.name.clone(),
                        b: b.name.clone(),
                        core: a.core,
                        at_ns,
                    });
                }
            }
        }
        Ok(())
    }
}

/// First instant before `horizon_ns` at which both tasks are released, by merging their
/// release sequences (a few thousand steps for the default rates).
fn first_coincidence(a: &TaskSpec, b: &TaskSpec, horizon_ns: u64) -> Option<u64> {
    let (mut ka, mut kb) = (0u64, 0u64);
    loop {
        let (ta, tb) = (a.release_ns(ka), b.release_ns(kb));
        if ta >= horizon_ns || tb >= horizon_ns {
            return None;
        }
        match ta.cmp(&tb) {
            std::cmp::Ordering::Equal => return Some(ta),
            std::cmp::Ordering::Less => ka += 1,
            std::cmp::Ordering::Greater => kb += 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(name: &str, hz: f64, core: usize, prio: i32, phase_us: u64) -> TaskSpec {
        TaskSpec::new(name, hz)
            .core(core)
            .priority(prio)
            .phase_us(phase_us)
    }

    #[test]
    fn rates_become_exact_periods() {
        let t = TaskSpec::new("perception", 30.0);
        assert_eq!(t.period_ns, 33_333_333);
        assert!((t.rate_hz() - 30.0).abs() < 1e-6);
    }

    #[test]
    fn rates_beyond_10_khz_are_refused_at_once() {
        let cfg = |rate_hz| TaskConfig {
            rate_hz,
            phase_us: 0,
            core: 0,
            priority: 10,
            deadline_us: None,
            enabled: true,
        };
        // The config fuzzer's slow input: before the cap, refusing it took 20 s.
        let err = Schedule::from_configs([("policy", &cfg(55_555_400.0))]).unwrap_err();
        assert!(matches!(err, ScheduleError::BadRate { .. }), "{err}");
        assert!(err.to_string().contains("(0, 10000] Hz"), "{err}");
        let fastest = cfg(MAX_RATE_HZ);
        let s = Schedule::from_configs([("fast", &fastest)]).unwrap();
        assert_eq!(s.tasks()[0].period_ns, 100_000);
    }

    #[test]
    fn microseconds_that_overflow_nanoseconds_are_refused_not_wrapped() {
        // 2^64 / 1000 + 1 µs wraps to 384 ns in u64 ns: a tiny phase/deadline that used to pass.
        let wraps = u64::MAX / 1000 + 1;
        assert_eq!(wraps.wrapping_mul(1000), 384);
        let cfg = |phase_us, deadline_us| TaskConfig {
            rate_hz: 500.0,
            phase_us,
            core: 0,
            priority: 10,
            deadline_us,
            enabled: true,
        };
        let err = Schedule::from_configs([("pd", &cfg(wraps, None))]).unwrap_err();
        assert!(matches!(err, ScheduleError::PhaseTooLarge { .. }), "{err}");
        let err = Schedule::from_configs([("pd", &cfg(0, Some(wraps)))]).unwrap_err();
        assert!(matches!(err, ScheduleError::BadDeadline { .. }), "{err}");
        let err = Schedule::new(vec![TaskSpec::new("pd", 500.0).phase_us(wraps)]).unwrap_err();
        assert!(matches!(err, ScheduleError::PhaseTooLarge { .. }), "{err}");
    }

    #[test]
    fn zero_and_negative_rates_are_rejected_with_the_task_name() {
        let err = Schedule::new(vec![TaskSpec::new("pd", 0.0)]).unwrap_err();
        assert_eq!(err, ScheduleError::ZeroPeriod { task: "pd".into() });
        let cfg = TaskConfig {
            rate_hz: -5.0,
            phase_us: 0,
            core: 0,
            priority: 10,
            deadline_us: None,
            enabled: true,
        };
        let err = Schedule::from_configs([("policy", &cfg)]).unwrap_err();
        assert!(err.to_string().contains("policy"), "{err}");
    }

    #[test]
    fn coincident_releases_on_one_core_are_rejected_but_not_across_cores() {
        let err =
            Schedule::new(vec![spec("a", 500.0, 0, 80, 0), spec("b", 50.0, 0, 70, 0)]).unwrap_err();
        assert!(
            matches!(err, ScheduleError::CoincidentRelease { at_ns: 0, .. }),
            "{err}"
        );
        // 500 Hz with a 1 ms phase meets a 50 Hz task at phase 1 ms every 20 ms.
        let err = Schedule::new(vec![
            spec("a", 500.0, 0, 80, 1000),
            spec("b", 50.0, 0, 70, 1000),
        ])
        .unwrap_err();
        assert!(matches!(err, ScheduleError::CoincidentRelease { .. }));
        Schedule::new(vec![spec("a", 500.0, 1, 80, 0), spec("b", 50.0, 0, 70, 0)]).unwrap();
        Schedule::new(vec![
            spec("a", 50.0, 0, 80, 500),
            spec("b", 30.0, 0, 70, 1000),
        ])
        .unwrap();
    }

    #[test]
    fn equal_release_order_is_priority_then_given_order() {
        let s = Schedule::new(vec![
            spec("low", 10.0, 1, 10, 0),
            spec("high", 10.0, 0, 90, 0),
            spec("low2", 10.0, 2, 10, 0),
        ])
        .unwrap();
        let names: Vec<_> = s.tasks().iter().map(|t| t.name.as_str()).collect();
        assert_eq!(names, ["high", "low", "low2"]);
    }

    #[test]
    fn missing_cores_are_named() {
        let s = Schedule::new(vec![spec("pd", 500.0, 7, 80, 0)]).unwrap();
        let err = s.check_cores(&[0, 1]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "task `pd`: core 7 does not exist on this machine (usable cores: [0, 1])"
        );
    }

    #[test]
    fn config_rejects_unknown_keys() {
        let err = toml::from_str::<TaskConfig>("rate_hz = 5\ncore = 0\npriority = 3\nprio = 4\n")
            .unwrap_err();
        assert!(err.to_string().contains("prio"), "{err}");
    }

    #[test]
    fn phase_and_deadline_bounds() {
        let err = Schedule::new(vec![spec("p", 50.0, 0, 10, 20_000)]).unwrap_err();
        assert!(matches!(err, ScheduleError::PhaseTooLarge { .. }));
        let err = Schedule::new(vec![TaskSpec::new("p", 50.0).deadline_us(30_000)]).unwrap_err();
        assert!(matches!(err, ScheduleError::BadDeadline { .. }));
        let err = Schedule::new(vec![TaskSpec::new("p", 50.0).priority(0)]).unwrap_err();
        assert!(matches!(err, ScheduleError::BadPriority { .. }));
    }
}
