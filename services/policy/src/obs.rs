//! Building the observation vector from the newest messages.

use doggy_contract::{Command, CommandMode, LowState, Target, NUM_JOINTS};
use doggy_control::{projected_gravity, quat_rotate};

use crate::spec::{HistoryOrder, Resolved, Term, TermKind};

/// The newest messages a policy step sees.
#[derive(Debug, Clone, Copy)]
pub struct Inputs<'a> {
    /// Newest robot state.
    pub state: &'a LowState,
    /// Newest target observation, if any arrived yet.
    pub target: Option<&'a Target>,
    /// Newest operator command (default: Stand, zero velocity).
    pub command: &'a Command,
    /// Tick time, executor clock, ns.
    pub now_ns: u64,
}

struct TermState {
    term: Term,
    /// `history` frames of `size` values, scaled and clipped.
    ring: Vec<f32>,
    /// Slot of the newest frame.
    head: usize,
}

/// What one observation used from the target stream.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TargetUse {
    /// `Target::capture_ns` of the target used (0: none, or stale).
    pub capture_ns: u64,
    /// `Target::publish_ns` of it.
    pub publish_ns: u64,
    /// Was it counted as detected?
    pub detected: bool,
}

/// Turns [`Inputs`] into the observation vector, term by term, keeping term histories,
/// the previous action and the target's held position and decaying confidence.
/// Allocates only in [`ObservationBuilder::new`].
pub struct ObservationBuilder {
    terms: Vec<TermState>,
    to_contract: [usize; NUM_JOINTS],
    default_pos: [f32; NUM_JOINTS],
    obs_clip: f32,
    max_target_age_ns: u64,
    len: usize,
    fresh: bool,
    previous_action: [f32; NUM_JOINTS],
    target_pos: [f32; 3],
    confidence: f32,
    last_target_seq: u64,
}

impl ObservationBuilder {
    /// A builder for a resolved spec.
    pub fn new(resolved: &Resolved, obs_clip: f32, max_target_age_s: f64) -> Self {
        Self {
            terms: resolved
                .terms
                .iter()
                .map(|t| TermState {
                    term: t.clone(),
                    ring: vec![0.0; t.size * t.history],
                    head: 0,
                })
                .collect(),
            to_contract: resolved.to_contract,
            default_pos: resolved.default_pos,
            obs_clip,
            max_target_age_ns: (max_target_age_s * 1e9) as u64,
            len: resolved.obs_len,
            fresh: true,
            previous_action: [0.0; NUM_JOINTS],
            target_pos: [0.0; 3],
            confidence: 0.0,
            last_target_seq: 0,
        }
    }

    /// Observation length.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Never empty (a spec has at least one term).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Forget histories, the previous action and the target: the next observation fills every
    /// history slot with its frame.
    pub fn reset(&mut self) {
        self.fresh = true;
        self.previous_action = [0.0; NUM_JOINTS];
        self.target_pos = [0.0; 3];
        self.confidence = 0.0;
        self.last_target_seq = 0;
    }

    /// Record the action the policy took (policy order, clipped), for `previous_action`.
    pub fn set_previous_action(&mut self, action: &[f32; NUM_JOINTS]) {
        self.previous_action = *action;
    }

    /// Write the observation for `inputs` into `out` (length [`Self::len`]).
    pub fn build(&mut self, inputs: &Inputs, out: &mut [f32]) -> TargetUse {
        assert_eq!(out.len(), self.len, "observation buffer length");
        let used = self.update_target(inputs);
        let s = inputs.state;
        let gravity = projected_gravity(s.imu.quat);
        let command = match CommandMode::from_u8(inputs.command.mode) {
            Some(CommandMode::Walk | CommandMode::Catch) => [
                inputs.command.vx,
                inputs.command.vy,
                inputs.command.yaw_rate,
            ],
            _ => [0.0; 3],
        };
        let catch = (inputs.command.mode == CommandMode::Catch as u8) as u8 as f32;
        let lin_vel = if s.base_lin_vel_valid != 0 {
            s.base_lin_vel
        } else {
            [0.0; 3]
        };
        let flag = used.detected as u8 as f32;
        let hint = {
            let world = quat_rotate(s.imu.quat, self.target_pos);
            world[2]
        };
        let fresh = self.fresh;
        self.fresh = false;
        let mut offset = 0;
        for ts in &mut self.terms {
            let t = &ts.term;
            let n = t.size;
            let h = t.history;
            let slot = if fresh { 0 } else { (ts.head + 1) % h };
            ts.head = slot;
            let frame = &mut ts.ring[slot * n..(slot + 1) * n];
            let mut raw = [0.0f32; NUM_JOINTS];
            let raw: &[f32] = match t.kind {
                TermKind::BaseLinVel => &lin_vel,
                TermKind::BaseAngVel => &s.imu.gyro,
                TermKind::ProjectedGravity => &gravity,
                TermKind::VelocityCommand => &command,
                TermKind::CatchMode => std::slice::from_ref(&catch),
                TermKind::JointPosRel => {
                    for (j, r) in raw.iter_mut().enumerate() {
                        *r = s.q[self.to_contract[j]] - self.default_pos[j];
                    }
                    &raw
                }
                TermKind::JointVel => {
                    for (j, r) in raw.iter_mut().enumerate() {
                        *r = s.dq[self.to_contract[j]];
                    }
                    &raw
                }
                TermKind::PreviousAction => &self.previous_action,
                TermKind::TargetPosition => &self.target_pos,
                TermKind::TargetDetected => {
                    if t.decay.is_some() {
                        std::slice::from_ref(&self.confidence)
                    } else {
                        std::slice::from_ref(&flag)
                    }
                }
                TermKind::TargetHeightHint => {
                    raw[0] = hint + t.height_offset;
                    &raw[..1]
                }
                TermKind::Constant => &t.value,
            };
            for i in 0..n {
                let v = (raw[i] * t.scale[i]).clamp(-t.clip, t.clip);
                frame[i] = v.clamp(-self.obs_clip, self.obs_clip);
            }
            if fresh {
                let (first, rest) = ts.ring.split_at_mut(n);
                for chunk in rest.chunks_exact_mut(n) {
                    chunk.copy_from_slice(first);
                }
            }
            for k in 0..h {
                let age = match t.order {
                    HistoryOrder::OldestFirst => h - 1 - k,
                    HistoryOrder::NewestFirst => k,
                };
                let s = (ts.head + h - age) % h;
                out[offset..offset + n].copy_from_slice(&ts.ring[s * n..(s + 1) * n]);
                offset += n;
            }
        }
        used
    }

    fn update_target(&mut self, inputs: &Inputs) -> TargetUse {
        let decay = self.terms.iter().find_map(|t| t.term.decay).unwrap_or(0.0);
        let Some(t) = inputs.target else {
            self.confidence = 0.0;
            return TargetUse::default();
        };
        let age = inputs.now_ns.saturating_sub(t.capture_ns);
        let fresh = age <= self.max_target_age_ns;
        if !fresh {
            self.confidence = 0.0;
            return TargetUse::default();
        }
        let detected = t.detected != 0 && t.position.iter().all(|x| x.is_finite());
        if detected {
            self.target_pos = t.position;
        }
        if detected && t.seq != self.last_target_seq {
            self.confidence = 1.0;
            self.last_target_seq = t.seq;
        } else {
            self.confidence *= decay;
        }
        TargetUse {
            capture_ns: t.capture_ns,
            publish_ns: t.publish_ns,
            detected,
        }
    }
}
