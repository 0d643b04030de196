//! `[safety]` in the runtime configuration: margins, damping, tilt and watchdog periods.

use serde::Deserialize;

/// Safety settings (`[safety]` in the runtime config). The per-joint limits themselves come
/// from the HAL's `Capabilities`; these are the margins around them and the watchdog periods.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// A joint further than this outside its range trips, rad.
    pub joint_margin_rad: f32,
    /// A joint target further than this outside the joint range trips, rad.
    pub target_margin_rad: f32,
    /// |q̇| above the HAL's velocity limit plus this trips, rad/s …
    pub velocity_margin_rad_s: f32,
    /// … and never above this ceiling (the DoggyBot deployment's 40 rad/s), rad/s.
    pub max_joint_velocity_rad_s: f32,
    /// |τ_est| above the HAL's torque limit plus this trips, N·m …
    pub tau_est_margin_nm: f32,
    /// … and never above this ceiling (the DoggyBot deployment's 55 N·m), N·m.
    pub max_tau_est_nm: f32,
    /// The PD law asking for more than the torque limit × this trips (saturating up to it is
    /// normal and clamped; far beyond it the targets are broken). ≥ 1.
    pub command_torque_factor: f32,
    /// Largest position gain a target may carry, N·m/rad.
    pub max_kp: f32,
    /// Largest velocity gain a target may carry, N·m·s/rad.
    pub max_kd: f32,
    /// Base tilt (angle between the body's z axis and the world's) beyond this trips, degrees.
    pub max_tilt_deg: f32,
    /// Velocity gain while damping (kp is 0), N·m·s/rad.
    pub damping_kd: f32,
    /// No new joint targets for this many policy periods: hold the last targets.
    pub hold_after_periods: u32,
    /// No new joint targets for this many policy periods: damp (latched).
    pub damp_after_periods: u32,
    /// This many failed robot-state reads in a row: damp (latched). A state older than
    /// `max_state_age_ms` counts as a failed read.
    pub state_stale_reads: u32,
    /// A robot state older than this (robot time since it was measured, as the HAL reports
    /// it) is not used: the tick damps, and after `state_stale_reads` such ticks the damping
    /// latches, ms.
    pub max_state_age_ms: u32,
    /// This many PD ticks in a row ending after their deadline: damp (latched). One long
    /// stall that skips releases counts as one late tick.
    pub overrun_misses: u32,
    /// After an operator reset, the first new targets are reached over this long, s: the
    /// position targets move linearly from the pose the robot sank into (0: at once).
    pub resume_ramp_s: f32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            joint_margin_rad: 0.1,
            target_margin_rad: 0.1,
            velocity_margin_rad_s: 10.0,
            max_joint_velocity_rad_s: 40.0,
            tau_est_margin_nm: 10.0,
            max_tau_est_nm: 55.0,
            command_torque_factor: 3.0,
            max_kp: 200.0,
            max_kd: 20.0,
            max_tilt_deg: 60.0,
            damping_kd: 0.5,
            hold_after_periods: 3,
            damp_after_periods: 15,
            state_stale_reads: 1,
            max_state_age_ms: 100,
            overrun_misses: 10,
            resume_ramp_s: 1.0,
        }
    }
}

/// A `[safety]` section or a backend's limits that make no sense. Messages name the key.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SafetyError {
    /// A number out of its allowed range.
    #[error("[safety] {key} must be {expected}, got {got}")]
    Bad {
        /// Key in `[safety]`.
        key: &'static str,
        /// What is allowed.
        expected: String,
        /// What was given.
        got: String,
    },
    /// The backend reported limits the supervisor cannot enforce.
    #[error("backend capabilities: {0}")]
    Capabilities(String),
}

impl SafetyConfig {
    /// Check every value against its allowed range ([`SafetyConfig::BOUNDS`]): every limit is
    /// bounded above too, so that no watchdog can be configured off by a large number. The
    /// error names the key and the range.
    pub fn validate(&self) -> Result<(), SafetyError> {
        for &(key, lo, lo_open, hi) in Self::BOUNDS {
            let v = self.value(key);
            let lo_ok = if lo_open { v > lo } else { v >= lo };
            if !(v.is_finite() && lo_ok && v <= hi) {
                return Err(SafetyError::Bad {
                    key,
                    expected: format!("in {}{lo}, {hi}]", if lo_open { "(" } else { "[" }),
                    got: v.to_string(),
                });
            }
        }
        if self.damp_after_periods <= self.hold_after_periods {
            return Err(SafetyError::Bad {
                key: "damp_after_periods",
                expected: "larger than hold_after_periods (hold first, then damp)".into(),
                got: self.damp_after_periods.to_string(),
            });
        }
        Ok(())
    }

    /// Every key with its range: (key, low, low excluded, high). The ceilings sit well
    /// above anything a Go2 needs (its motors: 30 rad/s, 45 N·m) and below what would switch
    /// a check off: a 10 s watchdog is still a watchdog, a 1e9 one is not.
    pub const BOUNDS: &'static [(&'static str, f64, bool, f64)] = &[
        ("joint_margin_rad", 0.0, false, 0.5),
        ("target_margin_rad", 0.0, false, 0.5),
        ("velocity_margin_rad_s", 0.0, false, 20.0),
        ("max_joint_velocity_rad_s", 0.0, true, 60.0),
        ("tau_est_margin_nm", 0.0, false, 30.0),
        ("max_tau_est_nm", 0.0, true, 100.0),
        ("command_torque_factor", 1.0, false, 10.0),
        ("max_kp", 0.0, true, 500.0),
        ("max_kd", 0.0, true, 50.0),
        ("max_tilt_deg", 0.0, true, 120.0),
        ("damping_kd", 0.0, true, 10.0),
        ("hold_after_periods", 1.0, false, 250.0),
        ("damp_after_periods", 2.0, false, 500.0),
        ("state_stale_reads", 1.0, false, 50.0),
        ("max_state_age_ms", 1.0, false, MAX_STATE_AGE_MS as f64),
        ("overrun_misses", 1.0, false, 500.0),
        ("resume_ramp_s", 0.0, false, 10.0),
    ];

    fn value(&self, key: &str) -> f64 {
        match key {
            "joint_margin_rad" => f64::from(self.joint_margin_rad),
            "target_margin_rad" => f64::from(self.target_margin_rad),
            "velocity_margin_rad_s" => f64::from(self.velocity_margin_rad_s),
            "max_joint_velocity_rad_s" => f64::from(self.max_joint_velocity_rad_s),
            "tau_est_margin_nm" => f64::from(self.tau_est_margin_nm),
            "max_tau_est_nm" => f64::from(self.max_tau_est_nm),
            "command_torque_factor" => f64::from(self.command_torque_factor),
            "max_kp" => f64::from(self.max_kp),
            "max_kd" => f64::from(self.max_kd),
            "max_tilt_deg" => f64::from(self.max_tilt_deg),
            "damping_kd" => f64::from(self.damping_kd),
            "hold_after_periods" => f64::from(self.hold_after_periods),
            "damp_after_periods" => f64::from(self.damp_after_periods),
            "state_stale_reads" => f64::from(self.state_stale_reads),
            "max_state_age_ms" => f64::from(self.max_state_age_ms),
            "overrun_misses" => f64::from(self.overrun_misses),
            "resume_ramp_s" => f64::from(self.resume_ramp_s),
            _ => f64::NAN,
        }
    }

    /// The target watchdog's hold and damp thresholds for a policy period, ns: checked
    /// (a period that makes them overflow is an error, never a wrapped, tiny threshold).
    pub fn target_watchdog_ns(&self, policy_period_ns: u64) -> Result<(u64, u64), SafetyError> {
        let times = |key: &'static str, periods: u32| {
            u64::from(periods)
                .checked_mul(policy_period_ns)
                .ok_or_else(|| SafetyError::Bad {
                    key,
                    expected: "a number of policy periods that fits in 2^64 ns".into(),
                    got: format!("{periods} × {policy_period_ns} ns"),
                })
        };
        Ok((
            times("hold_after_periods", self.hold_after_periods)?,
            times("damp_after_periods", self.damp_after_periods)?,
        ))
    }

    /// `max_state_age_ms` in ns (never overflows: the key is at most 10 s).
    pub fn max_state_age_ns(&self) -> u64 {
        u64::from(self.max_state_age_ms) * 1_000_000
    }

    /// `resume_ramp_s` in ns (validated to [0, 10] s).
    pub fn resume_ramp_ns(&self) -> u64 {
        (f64::from(self.resume_ramp_s.clamp(0.0, 10.0)) * 1e9).round() as u64
    }
}

/// Largest `max_state_age_ms`: a second of a robot nobody hears from is long past unsafe.
pub const MAX_STATE_AGE_MS: u32 = 1_000;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_parses_from_an_empty_section() {
        SafetyConfig::default().validate().unwrap();
        let c: SafetyConfig = toml::from_str("").unwrap();
        assert_eq!(c, SafetyConfig::default());
    }

    #[test]
    fn bad_values_name_the_key() {
        let mut c = SafetyConfig {
            damping_kd: -1.0,
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("damping_kd") && e.contains("(0, 10]"), "{e}");
        c.damping_kd = 0.5;
        c.max_tilt_deg = f32::NAN;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("max_tilt_deg"));
        c.max_tilt_deg = 60.0;
        c.damp_after_periods = 2;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("damp_after_periods") && e.contains("hold"),
            "{e}"
        );
        c.damp_after_periods = 15;
        c.command_torque_factor = 0.5;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("command_torque_factor"));
        c.command_torque_factor = 3.0;
        c.overrun_misses = 0;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("overrun_misses"));
        c.overrun_misses = 10;
        for bad in [-0.5, 11.0, f32::INFINITY] {
            c.resume_ramp_s = bad;
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("resume_ramp_s") && e.contains("[0, 10]"), "{e}");
        }
        c.resume_ramp_s = 0.0;
        c.validate().unwrap();
        for bad in [0, 1_001] {
            c.max_state_age_ms = bad;
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("max_state_age_ms"), "{e}");
        }
        c.max_state_age_ms = 100;
        c.validate().unwrap();
    }

    #[test]
    fn no_watchdog_or_limit_can_be_configured_off_by_a_large_number() {
        for &(key, _, _, hi) in SafetyConfig::BOUNDS {
            let mut text = format!("{key} = {}\n", hi * 10.0 + 1.0);
            if key == "hold_after_periods" {
                text.push_str("damp_after_periods = 500\n");
            }
            let c: SafetyConfig = match toml::from_str(&text) {
                Ok(c) => c,
                // An integer key given a float: refused by the parser already.
                Err(_) => toml::from_str(&format!("{key} = {}\n", (hi * 10.0) as u64 + 1))
                    .unwrap_or_else(|e| panic!("{key}: {e}")),
            };
            let e = c.validate().expect_err(key).to_string();
            assert!(e.contains(key) && e.contains(&format!("{hi}]")), "{e}");
        }
        // One range per field of the section (a misspelt key reads NaN and fails
        // `default_is_valid_and_parses_from_an_empty_section`).
        assert_eq!(SafetyConfig::BOUNDS.len(), 17);
    }

    #[test]
    fn watchdog_thresholds_never_wrap() {
        let c = SafetyConfig::default();
        assert_eq!(
            c.target_watchdog_ns(20_000_000).unwrap(),
            (60_000_000, 300_000_000)
        );
        assert_eq!(c.max_state_age_ns(), 100_000_000);
        let huge = SafetyConfig {
            damp_after_periods: u32::MAX,
            ..c
        };
        let e = huge
            .target_watchdog_ns(1_000_000_000_000)
            .unwrap_err()
            .to_string();
        assert!(e.contains("damp_after_periods"), "{e}");
    }
}
