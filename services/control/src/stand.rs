//! The stand pose: legged_gym's Go2 default pose (`[stand]`), and the linear ramp to it from
//! wherever the joints are. The stand task ramps to it and holds; a learned policy with a
//! `[stand]` phase does the same before it takes over; a HAL's fake and the trainer reset to
//! it. One definition here, below all of them.
//!
//! ```
//! use doggy_control::stand::{StandConfig, stand_targets};
//! let config = StandConfig::default();
//! let start = [0.0f32; 12];
//! let halfway = stand_targets(&config, &start, 1.0);
//! assert!((halfway[1] - config.default_pose()[1] / 2.0).abs() < 1e-6);
//! assert_eq!(stand_targets(&config, &start, 5.0), config.default_pose());
//! ```

use std::collections::BTreeMap;

use doggy_contract::{JOINT_NAMES, NUM_JOINTS};
use serde::Deserialize;

/// Stand policy settings (`[stand]` in the runtime config).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct StandConfig {
    /// Ramp duration, s.
    pub ramp_s: f32,
    /// Position gain, N·m/rad (the paper's 35).
    pub kp: f32,
    /// Velocity gain, N·m·s/rad (the paper's 0.6).
    pub kd: f32,
    /// Hip (abduction) angle of the left legs, rad; right legs get the negative.
    pub hip: f32,
    /// Thigh angle of the front legs, rad.
    pub front_thigh: f32,
    /// Thigh angle of the rear legs, rad.
    pub rear_thigh: f32,
    /// Calf angle, rad.
    pub calf: f32,
    /// Per-joint overrides by contract joint name, rad.
    pub pose: BTreeMap<String, f32>,
}

impl Default for StandConfig {
    fn default() -> Self {
        // legged_gym's Go2 default pose.
        Self {
            ramp_s: 2.0,
            kp: 35.0,
            kd: 0.6,
            hip: 0.1,
            front_thigh: 0.8,
            rear_thigh: 1.0,
            calf: -1.5,
            pose: BTreeMap::new(),
        }
    }
}

/// A stand config that makes no sense.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StandError {
    /// A pose override names a joint the contract does not have.
    #[error("[stand.pose]: unknown joint `{0}`; joints are {JOINT_NAMES:?}")]
    UnknownJoint(String),
    /// A negative or non-finite number.
    #[error("[stand] {0} must be a finite number ≥ 0, got {1}")]
    Bad(&'static str, f32),
}

impl StandConfig {
    /// Check the values.
    pub fn validate(&self) -> Result<(), StandError> {
        for (name, v) in [("ramp_s", self.ramp_s), ("kp", self.kp), ("kd", self.kd)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(StandError::Bad(name, v));
            }
        }
        if let Some(bad) = self
            .pose
            .keys()
            .find(|k| !JOINT_NAMES.contains(&k.as_str()))
        {
            return Err(StandError::UnknownJoint(bad.clone()));
        }
        Ok(())
    }

    /// The default pose in contract order.
    pub fn default_pose(&self) -> [f32; NUM_JOINTS] {
        let mut pose = [0.0; NUM_JOINTS];
        for (i, name) in JOINT_NAMES.iter().enumerate() {
            pose[i] = match (name.as_bytes()[0], name.as_bytes()[1], &name[3..]) {
                (_, b'L', "hip") => self.hip,
                (_, _, "hip") => -self.hip,
                (b'F', _, "thigh") => self.front_thigh,
                (_, _, "thigh") => self.rear_thigh,
                _ => self.calf,
            };
            if let Some(v) = self.pose.get(*name) {
                pose[i] = *v;
            }
        }
        pose
    }
}

/// Joint targets `elapsed_s` after the ramp started from `start`.
pub fn stand_targets(
    config: &StandConfig,
    start: &[f32; NUM_JOINTS],
    elapsed_s: f32,
) -> [f32; NUM_JOINTS] {
    crate::ramp(start, &config.default_pose(), elapsed_s, config.ramp_s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use doggy_contract::joint_index;

    #[test]
    fn default_pose_is_legged_gyms_with_mirrored_hips() {
        let p = StandConfig::default().default_pose();
        assert_eq!(p[joint_index("FL_hip").unwrap()], 0.1);
        assert_eq!(p[joint_index("FR_hip").unwrap()], -0.1);
        assert_eq!(p[joint_index("RL_thigh").unwrap()], 1.0);
        assert_eq!(p[joint_index("FR_thigh").unwrap()], 0.8);
        assert_eq!(p[joint_index("RR_calf").unwrap()], -1.5);
    }

    #[test]
    fn ramp_is_linear_then_holds() {
        let c = StandConfig::default();
        let start = [0.5; NUM_JOINTS];
        let goal = c.default_pose();
        let q = stand_targets(&c, &start, 0.5);
        for i in 0..NUM_JOINTS {
            assert!((q[i] - (0.5 + 0.25 * (goal[i] - 0.5))).abs() < 1e-6);
        }
        assert_eq!(stand_targets(&c, &start, 0.0), start);
        assert_eq!(stand_targets(&c, &start, 100.0), goal);
    }

    #[test]
    fn overrides_and_bad_values() {
        let c: StandConfig = toml::from_str("kp = 40.0\n[pose]\nFL_calf = -1.6\n").unwrap();
        assert_eq!(c.default_pose()[joint_index("FL_calf").unwrap()], -1.6);
        assert_eq!(c.kp, 40.0);
        let c: StandConfig = toml::from_str("[pose]\nFL_knee = -1.6\n").unwrap();
        assert_eq!(
            c.validate(),
            Err(StandError::UnknownJoint("FL_knee".into()))
        );
        let c: StandConfig = toml::from_str("kd = -1.0").unwrap();
        assert!(c.validate().is_err());
    }
}
