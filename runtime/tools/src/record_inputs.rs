//! `doggy-rt record-inputs`: attach to a running runtime's services and record what its
//! policy is fed (newest `LowState`, `Target`, `Command` once per policy period) for
//! `doggy-rt check --inputs`. Runs beside the runtime, as its own process: nothing is added
//! to the real-time path.

use std::path::Path;

use anyhow::{bail, Context, Result};
use doggy_bus::Bus;
use doggy_contract::{Command, LowState, Target};
use doggy_policy::{InputLogWriter, InputRecord};
use doggy_sched::realtime::{monotonic_ns, sleep_until_ns};
use doggy_sched::StopFlag;

/// Record `duration_s` seconds at `rate_hz` from `instance` into `out`; returns the number of
/// records.
pub fn record_inputs(
    instance: &str,
    duration_s: f64,
    rate_hz: f64,
    out: &Path,
    stop: &StopFlag,
) -> Result<u64> {
    if !(duration_s.is_finite() && duration_s > 0.0) {
        bail!("--duration must be a positive number of seconds, got {duration_s}");
    }
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1000.0) {
        bail!("--rate must be in (0, 1000] Hz, got {rate_hz}");
    }
    let bus = Bus::open(instance).with_context(|| format!("instance `{instance}`"))?;
    let mut state_in = bus.subscriber::<LowState>()?;
    let mut target_in = bus.subscriber::<Target>()?;
    let mut command_in = bus.subscriber::<Command>()?;
    let mut log = InputLogWriter::create(out)?;
    let period_ns = (1e9 / rate_hz) as u64;
    let t0 = monotonic_ns();
    let end = t0 + (duration_s * 1e9) as u64;
    let mut record = InputRecord {
        now_ns: 0,
        state: LowState::default(),
        target: None,
        command: Command::default(),
    };
    let mut target = Target::default();
    let mut have_state = false;
    let mut next = t0;
    while !stop.is_raised() && next < end {
        sleep_until_ns(next);
        next += period_ns;
        have_state |= state_in.latest_into(&mut record.state)?;
        if target_in.latest_into(&mut target)? {
            record.target = Some(target);
        }
        command_in.latest_into(&mut record.command)?;
        if !have_state {
            if monotonic_ns() - t0 > crate::attach::ATTACH_TIMEOUT.as_nanos() as u64 {
                bail!("{}", crate::attach::not_running(instance));
            }
            continue;
        }
        record.now_ns = monotonic_ns();
        log.append(&record)?;
    }
    Ok(log.finish()?)
}
