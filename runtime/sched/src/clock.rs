//! The executor's clock: the one time source of a run.
//!
//! Tasks get it in every [`TickContext`](crate::TickContext); everything else that stamps
//! time on a task's thread — the bus's send stamps and receive latencies, the PD loop's
//! end-to-end probes — reads [`now_ns`]. The lockstep executor keeps virtual time here while
//! a task ticks, observes or finishes; otherwise (the real-time executor, tools) it is
//! `CLOCK_MONOTONIC`. So a lockstep run measures its hops in virtual time without any glue
//! between the executor and the bus.

use std::cell::Cell;

thread_local! {
    static VIRTUAL_NOW: Cell<Option<u64>> = const { Cell::new(None) };
}

/// The executor clock on this thread, ns: the lockstep executor's virtual time while it runs
/// a task here, else `CLOCK_MONOTONIC`.
#[inline]
pub fn now_ns() -> u64 {
    VIRTUAL_NOW
        .with(|v| v.get())
        .unwrap_or_else(crate::realtime::monotonic_ns)
}

/// Set (or, with `None`, clear) this thread's virtual time. The lockstep executor does this
/// around every call into a task; tests of time-stamping code use it to drive time by hand.
pub fn set_virtual_now(now: Option<u64>) {
    VIRTUAL_NOW.with(|v| v.set(now));
}

/// Virtual time `now` on this thread until the guard drops.
pub(crate) struct VirtualNow;

impl VirtualNow {
    pub(crate) fn at(now: u64) -> Self {
        set_virtual_now(Some(now));
        Self
    }
}

impl Drop for VirtualNow {
    fn drop(&mut self) {
        set_virtual_now(None);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_time_holds_while_set_and_monotonic_time_returns_after() {
        {
            let _at = VirtualNow::at(42);
            assert_eq!(now_ns(), 42);
        }
        let a = now_ns();
        let b = now_ns();
        assert!(a > 42 && b >= a, "CLOCK_MONOTONIC again: {a}, {b}");
    }
}
