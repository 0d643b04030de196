//! Shared helpers: write specs next to the fixtures, build inputs.
#![allow(dead_code)]

use std::path::PathBuf;

use doggy_contract::{Command, LowState, JOINT_NAMES};
use doggy_policy::{Inputs, Policy, PolicyError, PolicySpec};

pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

pub fn shipped(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../policies")
        .join(name)
}

pub fn contract_order() -> String {
    let names: Vec<String> = JOINT_NAMES.iter().map(|n| format!("\"{n}\"")).collect();
    format!("[{}]", names.join(", "))
}

/// A spec around a fixture model, with `body` appended (observation terms, overrides).
pub fn spec_text(model: &str, joint_order: &str, head: &str, body: &str) -> String {
    format!(
        r#"
name = "test"
period_s = 0.02
joint_order = {joint_order}
default_joint_pos = 0.0
action_scale = 1.0
kp = 20.0
kd = 0.5
{head}
[joint_limits]
lower = -100.0
upper = 100.0

[model]
path = "{}"
{body}
"#,
        fixture(model).display()
    )
}

pub fn parse(text: &str) -> Result<PolicySpec, PolicyError> {
    PolicySpec::parse(text)
}

pub fn policy(text: &str) -> Policy {
    Policy::new(&parse(text).expect("spec parses")).expect("policy loads")
}

pub fn step(policy: &mut Policy, state: &LowState) -> doggy_policy::StepOutcome {
    let command = Command::default();
    policy.step(&Inputs {
        state,
        target: None,
        command: &command,
        now_ns: state.stamp_ns,
    })
}
