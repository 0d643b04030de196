//! The declarative policy spec (`<name>.toml` beside `<name>.onnx`).
//!
//! Everything a legged_gym-family policy differs in is data here: the observation terms and
//! their order, scales, clips and histories; the policy's joint order by name; default angles;
//! action scale and clip; joint-target limits; gains; the model's input and output names. A spec
//! is validated on load, and every error names the field and says what was expected.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use doggy_contract::{joint_index, JOINT_NAMES, NUM_JOINTS};
use doggy_control::stand::StandConfig;
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::Deserialize;

use crate::PolicyError;

/// A per-joint value: one number for every joint, a list in the spec's `joint_order`, or a
/// table from joint name to number (every joint named).
#[derive(Debug, Clone, PartialEq)]
pub enum PerJoint {
    /// The same value for every joint.
    All(f32),
    /// One value per joint, in the spec's `joint_order`.
    List(Vec<f32>),
    /// By joint name.
    ByName(BTreeMap<String, f32>),
}

impl<'de> Deserialize<'de> for PerJoint {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = PerJoint;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(
                    f,
                    "a number, a list of {NUM_JOINTS} numbers in joint_order, or a table joint name = number"
                )
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<PerJoint, E> {
                Ok(PerJoint::All(v as f32))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<PerJoint, E> {
                Ok(PerJoint::All(v as f32))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<PerJoint, E> {
                Ok(PerJoint::All(v as f32))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<PerJoint, A::Error> {
                let mut v = Vec::new();
                while let Some(x) = seq.next_element::<f64>()? {
                    v.push(x as f32);
                }
                Ok(PerJoint::List(v))
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<PerJoint, A::Error> {
                let mut m = BTreeMap::new();
                while let Some((k, x)) = map.next_entry::<String, f64>()? {
                    m.insert(k, x as f32);
                }
                Ok(PerJoint::ByName(m))
            }
        }
        d.deserialize_any(V)
    }
}

impl PerJoint {
    /// Resolve to one value per joint in the policy order `order`.
    pub fn resolve(&self, field: &str, order: &[String]) -> Result<Vec<f32>, PolicyError> {
        let v = match self {
            PerJoint::All(x) => vec![*x; order.len()],
            PerJoint::List(v) => {
                if v.len() != order.len() {
                    return Err(PolicyError::spec(
                        field,
                        format!(
                            "expected {} values (one per joint, in joint_order), got {}",
                            order.len(),
                            v.len()
                        ),
                    ));
                }
                v.clone()
            }
            PerJoint::ByName(m) => {
                if let Some(bad) = m.keys().find(|k| !order.contains(k)) {
                    return Err(PolicyError::spec(
                        field,
                        format!("unknown joint `{bad}`; joints are {JOINT_NAMES:?}"),
                    ));
                }
                let mut v = Vec::with_capacity(order.len());
                for name in order {
                    match m.get(name) {
                        Some(x) => v.push(*x),
                        None => {
                            return Err(PolicyError::spec(
                                field,
                                format!(
                                "joint `{name}` is missing; name every joint or give one number"
                            ),
                            ))
                        }
                    }
                }
                v
            }
        };
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            return Err(PolicyError::spec(
                field,
                format!("expected finite numbers, got {x}"),
            ));
        }
        Ok(v)
    }
}

/// A scale: one number, or one per component of the term.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum Scale {
    /// Every component.
    All(f32),
    /// Per component (for a term with history: per component of one frame).
    List(Vec<f32>),
}

impl Default for Scale {
    fn default() -> Self {
        Scale::All(1.0)
    }
}

/// The kinds of observation term, each with its size (of one frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TermKind {
    /// Base linear velocity, body frame (from `LowState::base_lin_vel` when valid, else 0), 3.
    BaseLinVel,
    /// Base angular velocity, body frame (gyro), 3.
    BaseAngVel,
    /// Gravity (0, 0, −1) in the body frame, 3.
    ProjectedGravity,
    /// (vx, vy, yaw rate) of the newest command (0 in Stand mode), 3.
    VelocityCommand,
    /// 1 when the command mode is Catch, else 0 (DoggyBot's "grasp" command), 1.
    CatchMode,
    /// q − q_default in the policy's joint order, 12.
    JointPosRel,
    /// dq in the policy's joint order, 12.
    JointVel,
    /// The previous (clipped) action, policy order, 12.
    PreviousAction,
    /// Target position in the gripper frame (last detection held; 0 before any), 3.
    TargetPosition,
    /// Detected flag, or a confidence set to 1 on a detection and decayed each step, 1.
    TargetDetected,
    /// Estimated absolute height of the target (the paper's hint), 1.
    TargetHeightHint,
    /// Fixed values (padding, unused command slots).
    Constant,
}

impl TermKind {
    /// Every term name a spec may use.
    pub const NAMES: [&'static str; 12] = [
        "base_lin_vel",
        "base_ang_vel",
        "projected_gravity",
        "velocity_command",
        "catch_mode",
        "joint_pos_rel",
        "joint_vel",
        "previous_action",
        "target_position",
        "target_detected",
        "target_height_hint",
        "constant",
    ];

    /// Parse a term name.
    pub fn parse(name: &str) -> Option<Self> {
        use TermKind::*;
        Some(match name {
            "base_lin_vel" => BaseLinVel,
            "base_ang_vel" => BaseAngVel,
            "projected_gravity" => ProjectedGravity,
            "velocity_command" => VelocityCommand,
            "catch_mode" => CatchMode,
            "joint_pos_rel" => JointPosRel,
            "joint_vel" => JointVel,
            "previous_action" => PreviousAction,
            "target_position" => TargetPosition,
            "target_detected" => TargetDetected,
            "target_height_hint" => TargetHeightHint,
            "constant" => Constant,
            _ => return None,
        })
    }

    /// Values per frame (constants: the length of their `value`).
    pub fn size(self) -> Option<usize> {
        use TermKind::*;
        Some(match self {
            BaseLinVel | BaseAngVel | ProjectedGravity | VelocityCommand | TargetPosition => 3,
            CatchMode | TargetDetected | TargetHeightHint => 1,
            JointPosRel | JointVel | PreviousAction => NUM_JOINTS,
            Constant => return None,
        })
    }
}

/// Order of the frames of a term with history.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HistoryOrder {
    /// Oldest frame first, newest last (`torch.cat(buffer)` of a FIFO).
    #[default]
    OldestFirst,
    /// Newest frame first.
    NewestFirst,
}

/// One `[[observation]]` entry.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TermSpec {
    /// Term name, one of [`TermKind::NAMES`].
    pub term: String,
    /// Multiplier applied before clipping (default 1).
    #[serde(default)]
    pub scale: Scale,
    /// Symmetric clip of the scaled value (none by default; the global observation clip still
    /// applies).
    pub clip: Option<f32>,
    /// Frames stacked (default 1). After a reset every slot holds the first frame.
    #[serde(default = "one")]
    pub history: usize,
    /// Frame order for `history > 1`.
    #[serde(default)]
    pub history_order: HistoryOrder,
    /// `constant` only: the values.
    pub value: Option<Vec<f32>>,
    /// `target_detected` only: decay per policy step of a confidence set to 1 on each
    /// detection (DoggyBot: 0.9). Absent: a 0/1 flag.
    pub decay: Option<f32>,
    /// `target_height_hint` only: height of the gripper frame's origin above the ground when
    /// standing level, m (hint = offset + z of the target rotated into the world frame).
    pub height_offset: Option<f32>,
}

fn one() -> usize {
    1
}

/// A recurrent state tensor: fed from `output` of the previous step into `input`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateSpec {
    /// Model input that receives the state (zeros after a reset).
    pub input: String,
    /// Model output that produces the next state (same shape as `input`).
    pub output: String,
}

/// `[model]`: the ONNX file and how its inputs and outputs are bound.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// ONNX file, relative to the spec file.
    pub path: PathBuf,
    /// Input that receives the observation vector, shape [1, N].
    #[serde(default = "default_obs_name")]
    pub observation: String,
    /// Output holding the actions, 12 values (shape [1, 12]).
    #[serde(default = "default_action_name")]
    pub action: String,
    /// Recurrent state tensors.
    #[serde(default)]
    pub state: Vec<StateSpec>,
}

fn default_obs_name() -> String {
    "obs".into()
}
fn default_action_name() -> String {
    "actions".into()
}

/// `[joint_limits]`: hard limits on the published joint targets, rad.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    /// Lower bound per joint.
    pub lower: PerJoint,
    /// Upper bound per joint.
    pub upper: PerJoint,
}

/// `[stand]`: ramp to the stand pose and hold before handing over to the learned policy.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StandSpec {
    /// Hold after the ramp, s, before the policy takes over.
    #[serde(default = "default_hold")]
    pub hold_s: f32,
    /// The stand policy's settings (doggy-stand's `StandConfig`: ramp_s, kp, kd, pose …).
    #[serde(default)]
    pub config: StandConfig,
}

fn default_hold() -> f32 {
    1.0
}

/// What to do when the model's output is not finite.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    /// Consecutive bad steps during which the last good targets are held; after that the
    /// policy latches into damping (kp 0, kd `damping_kd`) until reset.
    #[serde(default = "default_hold_steps")]
    pub hold_steps: u32,
    /// Damping gain, N·m·s/rad.
    #[serde(default = "default_damping_kd")]
    pub damping_kd: f32,
}

fn default_hold_steps() -> u32 {
    5
}
fn default_damping_kd() -> f32 {
    8.0
}

impl Default for FaultSpec {
    fn default() -> Self {
        Self {
            hold_steps: default_hold_steps(),
            damping_kd: default_damping_kd(),
        }
    }
}

/// A policy spec, as written in TOML.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySpec {
    /// Name used in reports.
    pub name: String,
    /// Policy period, s (0.02: 50 Hz).
    pub period_s: f64,
    /// The policy's joint order, by contract joint name (all 12, each once).
    pub joint_order: Vec<String>,
    /// Default joint angles q0, rad (target = q0 + action × action_scale).
    pub default_joint_pos: PerJoint,
    /// Action scale.
    pub action_scale: PerJoint,
    /// Symmetric clip of the raw action before scaling.
    #[serde(default = "default_clip")]
    pub action_clip: f32,
    /// Symmetric clip of every observation value (after each term's scale and clip).
    #[serde(default = "default_clip")]
    pub observation_clip: f32,
    /// Position gain, N·m/rad.
    pub kp: PerJoint,
    /// Velocity gain, N·m·s/rad.
    pub kd: PerJoint,
    /// A target observation older than this (capture to now), s, counts as not detected.
    #[serde(default = "default_target_age")]
    pub target_max_age_s: f64,
    /// Hard joint-target limits (default: the Go2's joint ranges).
    pub joint_limits: Option<JointLimits>,
    /// The model and its bindings.
    pub model: ModelSpec,
    /// The ordered observation terms.
    pub observation: Vec<TermSpec>,
    /// Optional start-up stand ramp and hold.
    pub stand: Option<StandSpec>,
    /// Non-finite output handling.
    #[serde(default)]
    pub fault: FaultSpec,
    /// Directory of the spec file (model paths are relative to it). Not read from TOML.
    #[serde(skip)]
    pub base_dir: PathBuf,
}

fn default_clip() -> f32 {
    100.0
}
fn default_target_age() -> f64 {
    0.25
}

/// The Go2's joint ranges (facts §2), used when a spec gives no `[joint_limits]`.
pub fn go2_joint_range(name: &str) -> (f32, f32) {
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_3, FRAC_PI_6};
    let front = name.starts_with('F');
    match &name[3..] {
        "hip" => (-FRAC_PI_3, FRAC_PI_3),
        "thigh" if front => (-FRAC_PI_2, 3.4907),
        "thigh" => (-FRAC_PI_6, 4.5379),
        _ => (-2.7227, -0.8378),
    }
}

/// One observation term, resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct Term {
    /// What it measures.
    pub kind: TermKind,
    /// Name for reports (`term` or `term[i]`).
    pub label: String,
    /// Values per frame.
    pub size: usize,
    /// Per-component scale.
    pub scale: Vec<f32>,
    /// Symmetric clip (∞: none).
    pub clip: f32,
    /// Frames stacked.
    pub history: usize,
    /// Frame order.
    pub order: HistoryOrder,
    /// Constant values (constant terms).
    pub value: Vec<f32>,
    /// Decay (target_detected): `None` for a flag.
    pub decay: Option<f32>,
    /// Height offset (target_height_hint).
    pub height_offset: f32,
}

/// A validated spec with every per-joint value resolved, in the policy's joint order.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved {
    /// For policy joint j, its index in the contract order.
    pub to_contract: [usize; NUM_JOINTS],
    /// q0, policy order.
    pub default_pos: [f32; NUM_JOINTS],
    /// Action scale, policy order.
    pub action_scale: [f32; NUM_JOINTS],
    /// kp, policy order.
    pub kp: [f32; NUM_JOINTS],
    /// kd, policy order.
    pub kd: [f32; NUM_JOINTS],
    /// Target limits, policy order.
    pub lower: [f32; NUM_JOINTS],
    /// Target limits, policy order.
    pub upper: [f32; NUM_JOINTS],
    /// The observation terms.
    pub terms: Vec<Term>,
    /// Observation length (sum of size × history).
    pub obs_len: usize,
}

impl Resolved {
    /// The one action law of the runtime (and of the trainer, which must match it): clip the
    /// network's raw output to ±`clip` into `action` (policy order, what `previous_action`
    /// observes), then joint target = clamp(q0 + scale × action, limits) with the spec's
    /// gains, written into `targets` in the contract order. Other fields are left alone.
    pub fn apply_action(
        &self,
        raw: &[f32; NUM_JOINTS],
        clip: f32,
        action: &mut [f32; NUM_JOINTS],
        targets: &mut doggy_contract::JointTargets,
    ) {
        for (j, a) in raw.iter().enumerate() {
            let a = a.clamp(-clip, clip);
            action[j] = a;
            let c = self.to_contract[j];
            let q = self.default_pos[j] + self.action_scale[j] * a;
            targets.q[c] = q.clamp(self.lower[j], self.upper[j]);
            targets.kp[c] = self.kp[j];
            targets.kd[c] = self.kd[j];
        }
    }
}

fn arr(v: Vec<f32>) -> [f32; NUM_JOINTS] {
    let mut a = [0.0; NUM_JOINTS];
    a.copy_from_slice(&v);
    a
}

impl PolicySpec {
    /// Read, parse and validate a spec file.
    pub fn load(path: impl AsRef<Path>) -> Result<PolicySpec, PolicyError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| PolicyError::Io {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        let mut spec = Self::parse(&text).map_err(|e| match e {
            PolicyError::Parse { reason, .. } => PolicyError::Parse {
                path: path.to_path_buf(),
                reason,
            },
            other => other,
        })?;
        spec.base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Ok(spec)
    }

    /// Parse and validate spec text (model paths relative to the current directory until
    /// `base_dir` is set).
    pub fn parse(text: &str) -> Result<PolicySpec, PolicyError> {
        let spec: PolicySpec = toml::from_str(text).map_err(|e| PolicyError::Parse {
            path: PathBuf::from("<spec>"),
            reason: e.to_string(),
        })?;
        spec.resolve()?;
        Ok(spec)
    }

    /// The policy period, ns (what the task must be scheduled at).
    pub fn period_ns(&self) -> u64 {
        (self.period_s * 1e9).round() as u64
    }

    /// The ONNX file's path.
    pub fn model_path(&self) -> PathBuf {
        self.base_dir.join(&self.model.path)
    }

    /// Validate and resolve per-joint values and terms.
    pub fn resolve(&self) -> Result<Resolved, PolicyError> {
        fn e(field: &str, expected: impl Into<String>) -> PolicyError {
            PolicyError::spec(field, expected)
        }
        if self.name.is_empty() {
            return Err(e("name", "expected a non-empty name"));
        }
        if !(self.period_s.is_finite() && self.period_s > 0.0 && self.period_s <= 1.0) {
            return Err(e(
                "period_s",
                format!("expected a period in (0, 1] s, got {}", self.period_s),
            ));
        }
        if self.joint_order.len() != NUM_JOINTS {
            return Err(e(
                "joint_order",
                format!(
                    "expected all {NUM_JOINTS} joints by name, got {}",
                    self.joint_order.len()
                ),
            ));
        }
        let mut to_contract = [0usize; NUM_JOINTS];
        for (j, name) in self.joint_order.iter().enumerate() {
            let c = joint_index(name).ok_or_else(|| {
                e(
                    &format!("joint_order[{j}]"),
                    format!("unknown joint `{name}`; joints are {JOINT_NAMES:?}"),
                )
            })?;
            if to_contract[..j].contains(&c) {
                return Err(e(
                    &format!("joint_order[{j}]"),
                    format!("joint `{name}` appears twice"),
                ));
            }
            to_contract[j] = c;
        }
        let order = &self.joint_order;
        let default_pos = arr(self.default_joint_pos.resolve("default_joint_pos", order)?);
        let action_scale = arr(self.action_scale.resolve("action_scale", order)?);
        let kp = arr(self.kp.resolve("kp", order)?);
        let kd = arr(self.kd.resolve("kd", order)?);
        for (field, v) in [("kp", &kp), ("kd", &kd)] {
            if let Some(x) = v.iter().find(|x| **x < 0.0) {
                return Err(e(field, format!("expected gains ≥ 0, got {x}")));
            }
        }
        let (lower, upper) = match &self.joint_limits {
            Some(l) => (
                arr(l.lower.resolve("joint_limits.lower", order)?),
                arr(l.upper.resolve("joint_limits.upper", order)?),
            ),
            None => {
                let mut lo = [0.0; NUM_JOINTS];
                let mut hi = [0.0; NUM_JOINTS];
                for (j, name) in order.iter().enumerate() {
                    (lo[j], hi[j]) = go2_joint_range(name);
                }
                (lo, hi)
            }
        };
        for j in 0..NUM_JOINTS {
            if lower[j] > upper[j] {
                return Err(e(
                    "joint_limits",
                    format!("lower {} > upper {} for `{}`", lower[j], upper[j], order[j]),
                ));
            }
        }
        for (field, v) in [
            ("action_clip", self.action_clip),
            ("observation_clip", self.observation_clip),
        ] {
            if v.is_nan() || v <= 0.0 {
                return Err(e(field, format!("expected a clip > 0, got {v}")));
            }
        }
        if self.target_max_age_s.is_nan() || self.target_max_age_s < 0.0 {
            return Err(e(
                "target_max_age_s",
                format!("expected an age ≥ 0 s, got {}", self.target_max_age_s),
            ));
        }
        if self.fault.damping_kd < 0.0 || !self.fault.damping_kd.is_finite() {
            return Err(e("fault.damping_kd", "expected a finite gain ≥ 0"));
        }
        if let Some(stand) = &self.stand {
            if !(stand.hold_s >= 0.0 && stand.hold_s.is_finite()) {
                return Err(e("stand.hold_s", "expected a finite duration ≥ 0 s"));
            }
            stand
                .config
                .validate()
                .map_err(|err| e("stand.config", err.to_string()))?;
        }
        if self.model.observation.is_empty() || self.model.action.is_empty() {
            return Err(e(
                "model",
                "expected non-empty `observation` and `action` names",
            ));
        }
        if self.observation.is_empty() {
            return Err(e(
                "observation",
                "expected at least one [[observation]] term",
            ));
        }
        let mut terms = Vec::new();
        let mut obs_len = 0;
        for (i, t) in self.observation.iter().enumerate() {
            let field = |f: &str| format!("observation[{i}] ({}).{f}", t.term);
            let kind = TermKind::parse(&t.term).ok_or_else(|| {
                e(
                    &format!("observation[{i}].term"),
                    format!(
                        "unknown observation term `{}`; expected one of {:?}",
                        t.term,
                        TermKind::NAMES
                    ),
                )
            })?;
            let only = |present: bool, name: &str, owner: &str| {
                if present && t.term != owner {
                    Err(e(
                        &field(name),
                        format!("only `{owner}` terms take `{name}`"),
                    ))
                } else {
                    Ok(())
                }
            };
            only(t.value.is_some(), "value", "constant")?;
            only(t.decay.is_some(), "decay", "target_detected")?;
            only(
                t.height_offset.is_some(),
                "height_offset",
                "target_height_hint",
            )?;
            let size = match kind.size() {
                Some(n) => n,
                None => match &t.value {
                    Some(v) if !v.is_empty() => v.len(),
                    _ => {
                        return Err(e(
                            &field("value"),
                            "a constant needs `value = [..]` with at least one number",
                        ))
                    }
                },
            };
            let scale = match &t.scale {
                Scale::All(x) => vec![*x; size],
                Scale::List(v) if v.len() == size => v.clone(),
                Scale::List(v) => {
                    return Err(e(
                        &field("scale"),
                        format!(
                            "expected one number or {size} numbers (the term's size), got {}",
                            v.len()
                        ),
                    ))
                }
            };
            if scale.iter().any(|x| !x.is_finite()) {
                return Err(e(&field("scale"), "expected finite numbers"));
            }
            let clip = t.clip.unwrap_or(f32::INFINITY);
            if clip.is_nan() || clip <= 0.0 {
                return Err(e(
                    &field("clip"),
                    format!("expected a clip > 0, got {clip}"),
                ));
            }
            if t.history == 0 || t.history > 1000 {
                return Err(e(
                    &field("history"),
                    format!("expected 1 to 1000 frames, got {}", t.history),
                ));
            }
            if let Some(d) = t.decay {
                if !(0.0..=1.0).contains(&d) {
                    return Err(e(
                        &field("decay"),
                        format!("expected 0 ≤ decay ≤ 1, got {d}"),
                    ));
                }
            }
            let value = t.value.clone().unwrap_or_default();
            if value.iter().any(|x| !x.is_finite()) {
                return Err(e(&field("value"), "expected finite numbers"));
            }
            obs_len += size * t.history;
            terms.push(Term {
                kind,
                label: t.term.clone(),
                size,
                scale,
                clip,
                history: t.history,
                order: t.history_order,
                value,
                decay: t.decay,
                height_offset: t.height_offset.unwrap_or(0.0),
            });
        }
        Ok(Resolved {
            to_contract,
            default_pos,
            action_scale,
            kp,
            kd,
            lower,
            upper,
            terms,
            obs_len,
        })
    }
}
