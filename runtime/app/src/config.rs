//! The runtime configuration: one TOML document, a default embedded in the binary.

use std::collections::BTreeMap;
use std::path::Path;

use doggy_sched::TaskConfig;
use serde::Deserialize;

/// The embedded default configuration.
pub const DEFAULT_CONFIG: &str = include_str!("../default.toml");

pub use doggy_monitor::RobotWatch;

/// The whole configuration.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Tasks by name.
    #[serde(default)]
    pub schedule: BTreeMap<String, TaskConfig>,
    /// PD service.
    #[serde(default)]
    pub pd: doggy_pd::PdConfig,
    /// Stand policy.
    #[serde(default)]
    pub stand: doggy_control::stand::StandConfig,
    /// Fall detection.
    #[serde(default)]
    pub robot: RobotWatch,
    /// MuJoCo backend.
    #[serde(default)]
    pub mujoco: doggy_mujoco::MujocoConfig,
    /// Simulated camera.
    #[serde(default)]
    pub camera: doggy_mujoco_render::CameraConfig,
    /// The RealSense of `doggy-rt camera --source realsense` (size, rate, fixed exposure).
    #[serde(default)]
    pub realsense: doggy_camera_drivers::realsense::RealSenseConfig,
    /// The UVC camera of `doggy-rt camera --source v4l2:DEVICE` (size, rate, format,
    /// exposure, intrinsics, depth node).
    #[serde(default)]
    pub v4l2: doggy_camera_drivers::v4l2::V4l2Config,
    /// Ball detector and camera→gripper transform.
    #[serde(default)]
    pub perception: doggy_perception::PerceptionConfig,
    /// Restart policy of `--isolate`.
    #[serde(default)]
    pub isolate: IsolateConfig,
    /// Go2 backend (DDS domain and interface, actuation, deployment state machine).
    #[serde(default)]
    pub go2: doggy_go2::Go2Config,
    /// Safety supervisor margins, damping and watchdog periods (see docs/safety.md).
    #[serde(default)]
    pub safety: doggy_safety::SafetyConfig,
    /// Scripted operator commands (`[[command]] at_s, mode, vx, vy, yaw_rate`), published
    /// by the command task; `start --command` replaces them.
    #[serde(default)]
    pub command: Vec<doggy_operator::ScheduledCommand>,
    /// The ground-truth perception of `--perception truth` (field of view, latency, noise,
    /// dropouts).
    #[serde(default)]
    pub truth_perception: doggy_sensor_model::TruthPerceptionConfig,
    /// `doggy-rt eval`: the trial rules and layout ranges (docs/eval.md).
    #[serde(default)]
    pub eval: EvalConfig,
    /// MCAP recording (`--record`, `doggy-rt record`): image rate, transform rate, queue.
    #[serde(default)]
    pub record: doggy_record::RecordConfig,
    /// The video of `--record-video`: which view, overlay.
    #[serde(default)]
    pub video: crate::video::VideoConfig,
    /// The task graph: a task's ports rewired to other topics, tasks of the user's own
    /// kinds, edge sizing (`doggy-rt graph` prints the result; docs/architecture.md).
    #[serde(default)]
    pub graph: doggy_graph::GraphConfig,
}

/// `[eval]`: `[eval.rules]` and `[eval.layout]`.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// What a trial is and when it succeeds.
    pub rules: doggy_eval::TrialRules,
    /// Where the robot and the ball start.
    pub layout: doggy_eval::LayoutConfig,
}

/// A configuration that could not be used. The message names the file and, from the TOML
/// parser, the key and line.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// File.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
    /// Syntax, unknown key or wrong type.
    #[error("config file {path}: {message}")]
    Parse {
        /// File (or "<built-in default>").
        path: String,
        /// The TOML parser's message, with line, column and key.
        message: String,
    },
    /// A schedule entry whose slot names no task kind.
    #[error("config file {path}: [schedule.{task}] is not a task of doggy-rt (tasks: {known}); a task of your own needs [graph.tasks.{task}] kind = \"...\"")]
    UnknownTask {
        /// File.
        path: String,
        /// Offending name.
        task: String,
        /// Known names.
        known: String,
    },
    /// A `[safety]` value out of its range.
    #[error("config file {path}: {error}")]
    Safety {
        /// File.
        path: String,
        /// Which key, what is allowed (in the message itself, not a second line of the
        /// error chain).
        error: doggy_safety::SafetyError,
    },
}

/// How the embedded default names itself in errors and reports.
const DEFAULT_SOURCE: &str = "<built-in default>";

/// `over`'s keys into `base`: tables key by key (recursively), anything else replaced.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

impl RuntimeConfig {
    /// The embedded default.
    pub fn default_config() -> Self {
        Self::parse(DEFAULT_CONFIG, DEFAULT_SOURCE).expect("the embedded default config is valid")
    }

    /// Parse a document over the built-in default, one key at a time: every key the document
    /// sets replaces the default's (tables merge key by key, so `[schedule.pd] phase_us = 100`
    /// alone keeps the PD slot's rate, core and priority; arrays and values replace whole),
    /// every key it leaves out keeps the default. Unknown keys are still refused.
    pub fn parse(text: &str, path: &str) -> Result<Self, ConfigError> {
        let parse_err = |message: String| ConfigError::Parse {
            path: path.to_string(),
            message,
        };
        let config: RuntimeConfig = if path == DEFAULT_SOURCE {
            toml::from_str(text).map_err(|e| parse_err(e.to_string()))?
        } else {
            // Syntax errors point into the user's file; field errors name the key.
            let user: toml::Table = toml::from_str(text).map_err(|e| parse_err(e.to_string()))?;
            let mut merged: toml::Table =
                toml::from_str(DEFAULT_CONFIG).expect("the embedded default config is TOML");
            merge(&mut merged, user);
            toml::Value::Table(merged)
                .try_into()
                .map_err(|e: toml::de::Error| {
                    // The merged document has no lines. Read the user's alone for the same
                    // mistake with its line: an unknown key or a wrong type is met where it
                    // stands, before the "missing field" a partial table also gives.
                    match toml::from_str::<RuntimeConfig>(text) {
                        Err(located) if !located.message().starts_with("missing field") => {
                            parse_err(located.to_string())
                        }
                        _ => parse_err(e.to_string()),
                    }
                })?
        };
        // Every slot runs a kind: the default names one for each of its slots, a slot of
        // the user's own must name its own.
        if let Some(task) = config.schedule.keys().find(|k| {
            config
                .graph
                .tasks
                .get(k.as_str())
                .is_none_or(|w| w.kind.is_none())
        }) {
            let known = config.schedule.keys().filter(|k| *k != task);
            return Err(ConfigError::UnknownTask {
                path: path.to_string(),
                task: task.clone(),
                known: known.cloned().collect::<Vec<_>>().join(", "),
            });
        }
        config.record.validate().map_err(|e| ConfigError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        config
            .video
            .validate()
            .map_err(|message| ConfigError::Parse {
                path: path.to_string(),
                message,
            })?;
        config
            .safety
            .validate()
            .map_err(|error| ConfigError::Safety {
                path: path.to_string(),
                error,
            })?;
        config
            .within_safety_limits()
            .map_err(|message| ConfigError::Parse {
                path: path.to_string(),
                message,
            })?;
        Ok(config)
    }

    /// Gains and poses that reach the motors without the supervisor's per-tick check (the
    /// Go2's own stand-up and damping phases) or that it would only trip on at run time (the
    /// stand policy's) stay within `[safety]`'s maxima and the Go2's joint ranges: a config
    /// cannot send `stand_kp = 5000` or a NaN pose to the drivers.
    fn within_safety_limits(&self) -> Result<(), String> {
        self.go2.validate().map_err(|e| e.to_string())?;
        let s = &self.safety;
        let d = &self.go2.deploy;
        for (key, v, max_key, max) in [
            ("[go2.deploy] stand_kp", d.stand_kp, "max_kp", s.max_kp),
            ("[go2.deploy] stand_kd", d.stand_kd, "max_kd", s.max_kd),
            ("[go2.deploy] damping_kd", d.damping_kd, "max_kd", s.max_kd),
            ("[stand] kp", self.stand.kp, "max_kp", s.max_kp),
            ("[stand] kd", self.stand.kd, "max_kd", s.max_kd),
        ] {
            if !(v.is_finite() && (0.0..=max).contains(&v)) {
                return Err(format!(
                    "{key} = {v} must be in [0, {max}] ([safety] {max_key})"
                ));
            }
        }
        let range = doggy_go2::hal::capabilities(self.go2.actuation).joint_range;
        for (j, (&q, (lo, hi))) in d.stand_pose.iter().zip(range).enumerate() {
            if !(q.is_finite() && (lo..=hi).contains(&q)) {
                return Err(format!(
                    "[go2.deploy] stand_pose[{j}] ({}) = {q} must be a finite angle in the Go2's range [{lo:.3}, {hi:.3}] rad",
                    doggy_contract::JOINT_NAMES[j]
                ));
            }
        }
        Ok(())
    }

    /// Read and parse a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: shown.clone(),
            source,
        })?;
        Self::parse(&text, &shown)
    }
}

/// `[isolate]`: restart policy of `--isolate`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct IsolateConfig {
    /// Delay before restarting a child that exited, ms.
    pub restart_backoff_ms: u64,
    /// Largest delay after repeated quick exits, ms.
    pub restart_backoff_max_ms: u64,
    /// A child that publishes no `TaskTiming` for this long (or five of its periods, if
    /// longer) while its process lives is frozen: killed and restarted, ms (20 … 10000).
    pub frozen_after_ms: u64,
}

impl IsolateConfig {
    /// `0 < restart_backoff_ms ≤ restart_backoff_max_ms ≤ 600000` (ten minutes: the doubling
    /// of the backoff then never overflows).
    pub fn validate(&self) -> anyhow::Result<()> {
        if self.restart_backoff_ms == 0
            || self.restart_backoff_max_ms < self.restart_backoff_ms
            || self.restart_backoff_max_ms > 600_000
        {
            anyhow::bail!(
                "[isolate] restart_backoff_ms must be > 0 and ≤ restart_backoff_max_ms ≤ 600000 (got {} and {})",
                self.restart_backoff_ms,
                self.restart_backoff_max_ms
            );
        }
        if !(20..=10_000).contains(&self.frozen_after_ms) {
            anyhow::bail!(
                "[isolate] frozen_after_ms must be in 20..=10000, got {}",
                self.frozen_after_ms
            );
        }
        Ok(())
    }
}

impl Default for IsolateConfig {
    fn default() -> Self {
        Self {
            restart_backoff_ms: 100,
            restart_backoff_max_ms: 2000,
            frozen_after_ms: 200,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_that_would_bypass_the_safety_limits_are_one_line_errors() {
        let nan_pose = format!(
            "[go2.deploy]\nstand_pose = [{}]\n",
            ["nan"; NUM_JOINTS_FOR_TEST].join(", ")
        );
        for (text, expected) in [
            (
                "[go2.deploy]\nstand_kp = 5000\n",
                &["stand_kp = 5000", "[0, 200]", "max_kp"][..],
            ),
            (
                "[go2.deploy]\ndamping_kd = 1e6\n",
                &["damping_kd = 1000000", "max_kd"],
            ),
            (
                nan_pose.as_str(),
                &["stand_pose[0] (FL_hip) = NaN", "range"],
            ),
            ("[stand]\nkp = 900\n", &["[stand] kp = 900", "max_kp"]),
            (
                "[safety]\noverrun_misses = 1000000000\n",
                &["overrun_misses", "500]"],
            ),
            (
                "[safety]\nmax_tilt_deg = 180\n",
                &["max_tilt_deg", "(0, 120]"],
            ),
            ("[safety]\nmax_kp = 1e9\n", &["max_kp", "500]"]),
        ] {
            let e = RuntimeConfig::parse(text, "my.toml")
                .expect_err(text)
                .to_string();
            assert!(!e.contains('\n'), "one line: {e}");
            assert!(e.contains("my.toml"), "names the file: {e}");
            for x in expected {
                assert!(e.contains(x), "{text}: `{x}` not in: {e}");
            }
        }
        // The maxima are [safety]'s: raising max_kp lets a stiffer stand through.
        RuntimeConfig::parse(
            "[safety]\nmax_kp = 300\n[go2.deploy]\nstand_kp = 250\n",
            "ok.toml",
        )
        .unwrap();
    }

    const NUM_JOINTS_FOR_TEST: usize = doggy_contract::NUM_JOINTS;

    #[test]
    fn default_schedules_the_papers_rates() {
        let c = RuntimeConfig::default_config();
        assert_eq!(c.schedule["pd"].rate_hz, 500.0);
        assert_eq!(c.schedule["policy"].rate_hz, 50.0);
        assert_eq!(c.schedule["perception"].rate_hz, 30.0);
        assert_eq!(c.stand.kp, 35.0);
        assert_eq!(c.stand.kd, 0.6);
        assert_eq!(c.mujoco.torque_cap_nm, 30.0);
    }

    #[test]
    fn a_partial_file_keeps_the_other_tasks() {
        let c = RuntimeConfig::parse(
            "[schedule.pd]\nrate_hz = 1000\ncore = 0\npriority = 90\nphase_us = 250\n",
            "x.toml",
        )
        .unwrap();
        assert_eq!(c.schedule["pd"].rate_hz, 1000.0);
        assert_eq!(c.schedule["policy"].rate_hz, 50.0);
    }

    #[test]
    fn every_key_overrides_on_its_own_and_unknown_keys_are_still_refused() {
        let d = RuntimeConfig::default_config();
        let c = RuntimeConfig::parse("[schedule.pd]\nphase_us = 100\n", "x.toml").unwrap();
        let (pd, dpd) = (&c.schedule["pd"], &d.schedule["pd"]);
        assert_eq!(pd.phase_us, 100);
        assert_eq!(
            (pd.rate_hz, pd.core, pd.priority),
            (dpd.rate_hz, dpd.core, dpd.priority),
            "the slot's other keys keep the default"
        );
        // One key deep in a nested table.
        let c = RuntimeConfig::parse("[mujoco]\ntorque_cap_nm = 20\n", "x.toml").unwrap();
        assert_eq!(c.mujoco.torque_cap_nm, 20.0);
        assert_eq!(c.mujoco.scenario, d.mujoco.scenario);
        assert_eq!(c.stand, d.stand);
        for bad in [
            "[schedule.pd]\nphase_uss = 100\n",
            "[mujoco]\ntorque_cap = 20\n",
        ] {
            let err = RuntimeConfig::parse(bad, "x.toml").unwrap_err().to_string();
            assert!(
                err.contains("x.toml") && err.contains("unknown field"),
                "{err}"
            );
        }
        let err = RuntimeConfig::parse("[schedule.pd\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("x.toml") && err.contains("line 1"),
            "syntax error located: {err}"
        );
    }

    #[test]
    fn safety_section_is_parsed_and_validated() {
        let c = RuntimeConfig::default_config();
        assert_eq!(c.safety, doggy_safety::SafetyConfig::default());
        let c = RuntimeConfig::parse("[safety]\nmax_tilt_deg = 45\n", "my.toml").unwrap();
        assert_eq!(c.safety.max_tilt_deg, 45.0);
        assert_eq!(c.safety.damping_kd, 0.5);
        let err = RuntimeConfig::parse("[safety]\ndamping_kd = -2\n", "my.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("my.toml") && err.contains("[safety] damping_kd") && err.contains("-2"),
            "{err}"
        );
        let err = RuntimeConfig::parse(
            "[safety]\nhold_after_periods = 5\ndamp_after_periods = 4\n",
            "my.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("damp_after_periods"), "{err}");
        let err = RuntimeConfig::parse("[safety]\nmax_tilt = 45\n", "my.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("max_tilt") && err.contains("line 2"), "{err}");
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_file_key_and_line() {
        let err = RuntimeConfig::parse("[stand]\nkp = 35.0\nkpp = 3\n", "my.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("my.toml") && err.contains("kpp") && err.contains("line 3"),
            "{err}"
        );
        let err = RuntimeConfig::parse(
            "[schedule.pd]\nrate_hz = \"fast\"\ncore = 1\npriority = 80\n",
            "my.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("my.toml") && err.contains("line 2") && err.contains("rate_hz"),
            "{err}"
        );
        let err = RuntimeConfig::parse(
            "[schedule.planner]\nrate_hz = 5\ncore = 1\npriority = 8\n",
            "my.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("planner")
                && err.contains("pd, perception, policy")
                && err.contains("[graph.tasks.planner] kind"),
            "{err}"
        );
    }
}
