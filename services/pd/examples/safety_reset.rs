//! Operator reset: clear a latched safety trip in a running doggy-rt.
//!
//! ```text
//! cargo run -p doggy-pd --example safety_reset -- <instance>
//! ```
//!
//! Publishes one `SafetyReset` on `<instance>/safety_reset` and waits up to 2 s for the PD
//! loop's `SafetyStatus`: the latch cleared, or a new trip if the fault is still there.

use std::time::{Duration, Instant};

use doggy_bus::Bus;
use doggy_contract::{SafetyReset, SafetyStatus};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let instance = std::env::args()
        .nth(1)
        .ok_or("usage: safety_reset <instance> (the --instance of the running doggy-rt)")?;
    let bus = Bus::open(&instance)?;
    let mut status = bus.subscriber::<SafetyStatus>()?;
    let mut reset_out = bus.publisher::<SafetyReset>()?;
    let mut reset = SafetyReset::default();
    // A seq the PD loop has not seen: this publisher is new, so take the wall clock.
    reset.seq = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)?
        .as_nanos() as u64;
    reset_out.publish(&reset)?;
    // The PD loop publishes its status only when it changes: a cleared latch, or a new trip
    // if the fault is still there.
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        // The newest status (a late joiner first gets the one before the reset).
        let mut newest = None;
        while let Some(s) = status.receive()? {
            newest = Some(*s.payload());
        }
        if let Some(s) = newest {
            if s.latched == 0 {
                println!(
                    "reset: latch cleared at PD tick {}; damping until new targets",
                    s.tick
                );
                return Ok(());
            }
            return Err(format!(
                "reset, but the fault is still there: tripped again on {} joint {} (value {}, limit {}) at PD tick {}",
                s.cause().as_str(),
                s.joint_name().unwrap_or("-"),
                s.value,
                s.limit,
                s.trip_tick
            )
            .into());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Err(
        format!("no answer in 2 s: nothing was latched, or no doggy-rt runs as `{instance}`")
            .into(),
    )
}
