//! `doggy-rt reset`: the operator's reset of a latched safety trip in a running runtime.
//!
//! The PD loop latches damping on a trip and leaves it only on a `SafetyReset`
//! (docs/safety.md). This attaches to the instance from another process, looks at what the
//! PD loop is doing (its `LowState.damping`, 500 Hz), sends one reset only when the robot is
//! damped, and reports the PD loop's answer: the latch cleared, or the trip that is still there.
//! Nothing is added to the real-time path.

use std::time::Duration;

use anyhow::{bail, Context, Result};
use doggy_bus::Bus;
use doggy_contract::{LowState, SafetyReset, SafetyStatus, MODE_DAMPING, MODE_HOLDING};
use doggy_sched::realtime::monotonic_ns;

/// What a reset did.
#[derive(Debug, Clone, PartialEq)]
pub enum ResetOutcome {
    /// The robot was not damped: no reset was sent (`mode` is `LowState::damping`).
    NothingLatched {
        /// `LowState::damping` as the PD loop published it.
        mode: u8,
    },
    /// The latch was cleared at this PD tick; the joints stay damped until new targets.
    Cleared {
        /// PD tick of the reset.
        tick: u64,
        /// The trip that had latched the damping.
        was: String,
    },
    /// Damped, but the PD loop did not answer: damping without a latch (before the first
    /// targets), so there was nothing to clear.
    NoAnswer,
}

impl std::fmt::Display for ResetOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ResetOutcome::NothingLatched { mode } => {
                let what = if *mode == MODE_HOLDING {
                    "holding its last targets"
                } else {
                    "following its targets"
                };
                write!(f, "nothing latched: the PD loop is {what}; no reset sent")
            }
            ResetOutcome::Cleared { tick, was } => write!(
                f,
                "latch cleared at PD tick {tick} (was: {was}); damping until new targets arrive"
            ),
            ResetOutcome::NoAnswer => write!(
                f,
                "the robot is damped but nothing was latched (no targets yet?); nothing to clear"
            ),
        }
    }
}

fn describe(s: &SafetyStatus) -> String {
    format!(
        "{} on {} (value {}, limit {}) at PD tick {}",
        s.cause().as_str(),
        s.joint_name().unwrap_or("the whole robot"),
        s.value,
        s.limit,
        s.trip_tick
    )
}

/// Reset the latched trip of the runtime `instance`; wait up to `answer_timeout` for the PD
/// loop's answer. An error when nothing runs on the instance or the fault is still there.
pub fn reset(instance: &str, answer_timeout: Duration) -> Result<ResetOutcome> {
    let bus = Bus::open(instance).with_context(|| format!("instance `{instance}`"))?;
    let mut state_in = bus.subscriber::<LowState>()?;
    let mut status_in = bus.subscriber::<SafetyStatus>()?;
    let mut state = LowState::default();
    // Two fresh states: the second one was published after this process attached.
    for _ in 0..2 {
        crate::attach::wait_for(instance, None, || Ok(state_in.latest_into(&mut state)?))?;
    }
    if state.damping != MODE_DAMPING {
        return Ok(ResetOutcome::NothingLatched {
            mode: state.damping,
        });
    }
    let mut reset_out = bus.publisher::<SafetyReset>()?;
    // The PD loop acts on a seq it has not seen; this publisher is new, so take the wall clock
    // (later than any reset sent before).
    let reset = SafetyReset {
        seq: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .context("the wall clock is before 1970")?
            .as_nanos() as u64,
        stamp_ns: monotonic_ns(),
    };
    reset_out.publish(&reset)?;
    // The PD loop publishes its status when it changes; a subscriber that joined late first
    // receives the one from before the reset (the trip), then the answer: the latch cleared,
    // or a new trip (the trip count went up) if the fault is still there.
    let deadline = monotonic_ns() + answer_timeout.as_nanos() as u64;
    let mut before: Option<SafetyStatus> = None;
    while monotonic_ns() < deadline {
        let mut answer = None;
        status_in.drain(|s| match before {
            // Only a change published after the state seen before the reset answers it: an
            // older sample (the history of a status that was unlatched then) is not a clear.
            _ if s.latched == 0 && s.tick > state.tick => answer = Some(*s),
            _ if s.latched == 0 => {}
            Some(b) if s.trips > b.trips => answer = Some(*s),
            None => before = Some(*s),
            Some(_) => {}
        })?;
        if let Some(s) = answer {
            if s.latched == 0 {
                return Ok(ResetOutcome::Cleared {
                    tick: s.tick,
                    was: before.map_or_else(|| "a latched trip".into(), |b| describe(&b)),
                });
            }
            bail!(
                "reset sent, but the fault is still there: tripped again: {}",
                describe(&s)
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(ResetOutcome::NoAnswer)
}
