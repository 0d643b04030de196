//! An example of a user's own task: it reads the perception's `Target` on one port, smooths
//! the position with an exponential filter, and republishes it on another. It knows nothing
//! of the runtime, the robot or the other tasks; the graph decides where its ports go.
//!
//! Added to a run by configuration alone (`docs/examples/target-filter.toml`):
//!
//! ```toml
//! [schedule.target_filter]
//! rate_hz = 30
//! phase_us = 1200
//! core = 0
//! priority = 55
//! [graph.tasks.perception.outputs]
//! target = "target_raw"          # perception now writes here ...
//! [graph.tasks.target_filter]
//! kind = "target_filter"
//! inputs = { raw = "target_raw" } # ... the filter reads it, and writes `target`
//! params = { alpha = 0.5 }
//! ```
//!
//! ```
//! use doggy_target_filter::{FilterConfig, Smoother};
//! use doggy_contract::Target;
//! let mut s = Smoother::new(&FilterConfig { alpha: 0.5, reset_after_ns: 200_000_000 }).unwrap();
//! let mut t = Target::default();
//! t.detected = 1;
//! t.position = [1.0, 0.0, 0.0];
//! assert_eq!(s.apply(&t).position, [1.0, 0.0, 0.0]); // the first sample passes as it is
//! t.position = [2.0, 0.0, 0.0];
//! t.capture_ns = 33_000_000;
//! assert_eq!(s.apply(&t).position, [1.5, 0.0, 0.0]);
//! ```
#![forbid(unsafe_code)]

use doggy_bus::{PortDecl, Ports, Publisher, Subscriber, Trace, Traced};
use doggy_contract::{topic, Target};
use doggy_sched::{Task, TaskError, TickContext};
use serde::Deserialize;

/// The kind name to use in `[graph.tasks.X] kind`.
pub const KIND: &str = "target_filter";

/// `[graph.tasks.X.params]` of the filter.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterConfig {
    /// Weight of the newest sample, (0, 1]; 1 passes samples unchanged.
    pub alpha: f32,
    /// A gap in detections longer than this restarts the filter at the next sample, ns.
    pub reset_after_ns: u64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            alpha: 0.5,
            reset_after_ns: 200_000_000,
        }
    }
}

/// What is wrong with a [`FilterConfig`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// `alpha` outside (0, 1].
    #[error("target_filter: alpha must be in (0, 1], got {0}")]
    Alpha(f32),
    /// The params table does not parse.
    #[error("target_filter params: {0}")]
    Params(String),
}

impl FilterConfig {
    /// Parse `[graph.tasks.X.params]`.
    pub fn from_params(params: &toml::Table) -> Result<Self, FilterError> {
        let cfg: FilterConfig = params
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| FilterError::Params(e.message().to_string()))?;
        cfg.check()?;
        Ok(cfg)
    }

    fn check(&self) -> Result<(), FilterError> {
        if self.alpha > 0.0 && self.alpha <= 1.0 {
            Ok(())
        } else {
            Err(FilterError::Alpha(self.alpha))
        }
    }
}

/// The filter itself, without the bus.
#[derive(Debug, Clone)]
pub struct Smoother {
    cfg: FilterConfig,
    state: Option<([f32; 3], u64)>,
}

impl Smoother {
    /// A filter with `cfg` (checked).
    pub fn new(cfg: &FilterConfig) -> Result<Self, FilterError> {
        cfg.check()?;
        Ok(Self {
            cfg: *cfg,
            state: None,
        })
    }

    /// The filtered sample: undetected samples pass unchanged (and leave the state alone);
    /// a detection after a long gap restarts the filter.
    pub fn apply(&mut self, t: &Target) -> Target {
        let mut out = *t;
        if t.detected == 0 {
            return out;
        }
        let p = match self.state {
            Some((prev, at)) if t.capture_ns.saturating_sub(at) <= self.cfg.reset_after_ns => {
                let a = self.cfg.alpha;
                std::array::from_fn(|i| prev[i] + a * (t.position[i] - prev[i]))
            }
            _ => t.position,
        };
        self.state = Some((p, t.capture_ns));
        out.position = p;
        out
    }
}

/// The task: port `raw` in, port `target` out.
pub struct TargetFilterTask {
    raw_in: Subscriber<Target>,
    target_out: Publisher<Target>,
    smoother: Smoother,
}

impl TargetFilterTask {
    /// What the task reads and writes.
    pub const PORTS: doggy_bus::TaskPorts = doggy_bus::TaskPorts {
        inputs: &[PortDecl::of::<Target>("raw")],
        outputs: &[PortDecl::of::<Target>(topic::TARGET)],
    };

    /// Open [`TargetFilterTask::PORTS`]; `params` is the task's `[graph.tasks.X.params]`.
    pub fn new(ports: &Ports, params: &toml::Table) -> Result<Self, TaskError> {
        let cfg = FilterConfig::from_params(params)?;
        Ok(Self {
            raw_in: ports.subscriber("raw")?,
            target_out: ports.publisher(topic::TARGET)?,
            smoother: Smoother::new(&cfg)?,
        })
    }
}

impl Task for TargetFilterTask {
    fn tick(&mut self, _ctx: &TickContext) -> Result<(), TaskError> {
        let (smoother, out) = (&mut self.smoother, &mut self.target_out);
        let mut failed = None;
        self.raw_in.drain(|t| {
            if failed.is_none() {
                failed = out.publish(&smoother.apply(t)).err();
            }
        })?;
        match failed {
            Some(e) => Err(e.into()),
            None => Ok(()),
        }
    }
}

impl Traced for TargetFilterTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        vec![(self.target_out.topic().to_string(), self.target_out.trace())]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn detected(x: f32, at_ms: u64) -> Target {
        let mut t = Target::default();
        t.detected = 1;
        t.position = [x, 0.0, 0.0];
        t.capture_ns = at_ms * 1_000_000;
        t
    }

    #[test]
    fn smooths_detections_and_restarts_after_a_gap() {
        let mut s = Smoother::new(&FilterConfig {
            alpha: 0.25,
            reset_after_ns: 100_000_000,
        })
        .unwrap();
        assert_eq!(s.apply(&detected(1.0, 0)).position[0], 1.0);
        assert_eq!(s.apply(&detected(2.0, 33)).position[0], 1.25);
        let mut lost = Target::default();
        lost.position = [9.0; 3];
        assert_eq!(
            s.apply(&lost).position,
            [9.0; 3],
            "undetected passes as it is"
        );
        assert_eq!(s.apply(&detected(2.0, 66)).position[0], 1.4375);
        assert_eq!(
            s.apply(&detected(5.0, 300)).position[0],
            5.0,
            "a 234 ms gap restarts the filter"
        );
    }

    #[test]
    fn bad_params_are_refused_by_name() {
        let mut t = toml::Table::new();
        t.insert("alpha".into(), toml::Value::Float(1.5));
        assert_eq!(
            FilterConfig::from_params(&t).unwrap_err(),
            FilterError::Alpha(1.5)
        );
        let mut t = toml::Table::new();
        t.insert("alpah".into(), toml::Value::Float(0.5));
        let e = FilterConfig::from_params(&t).unwrap_err().to_string();
        assert!(e.contains("alpah"), "{e}");
    }
}
