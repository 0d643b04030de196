//! Joining a running instance from another process (`command`, `teleop`, `reset`, `record`,
//! `record-inputs`): one timeout and one message for "nothing answers", so a typo in the
//! instance name is the same clear error from every tool.

use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use doggy_sched::StopFlag;

/// How long a tool waits for a running instance's first robot state.
pub const ATTACH_TIMEOUT: Duration = Duration::from_secs(3);

/// The error of a tool that heard nothing from `instance` within [`ATTACH_TIMEOUT`].
pub fn not_running(instance: &str) -> String {
    format!(
        "no LowState on instance `{instance}` within {} s: is `doggy-rt start --instance {instance}` running?",
        ATTACH_TIMEOUT.as_secs()
    )
}

/// Poll `ready` (every 2 ms) until it says the instance answered; fail with [`not_running`]
/// after [`ATTACH_TIMEOUT`], or when `stop` is raised first.
pub fn wait_for(
    instance: &str,
    stop: Option<&StopFlag>,
    mut ready: impl FnMut() -> Result<bool>,
) -> Result<()> {
    let t0 = Instant::now();
    loop {
        if ready()? {
            return Ok(());
        }
        if stop.is_some_and(StopFlag::is_raised) {
            bail!("stopped before instance `{instance}` answered");
        }
        if t0.elapsed() > ATTACH_TIMEOUT {
            bail!("{}", not_running(instance));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_instance_that_never_answers_is_one_clear_error_after_the_timeout() {
        let t0 = Instant::now();
        let e = wait_for("nobody-here", None, || Ok(false))
            .unwrap_err()
            .to_string();
        assert!(t0.elapsed() >= ATTACH_TIMEOUT);
        assert!(
            e.contains("instance `nobody-here` within 3 s") && e.contains("running?"),
            "{e}"
        );
        let stop = StopFlag::new();
        stop.raise();
        let e = wait_for("x", Some(&stop), || Ok(false))
            .unwrap_err()
            .to_string();
        assert!(e.contains("stopped"), "{e}");
        let mut polls = 0;
        wait_for("x", None, || {
            polls += 1;
            Ok(polls == 3)
        })
        .unwrap();
        assert_eq!(polls, 3);
    }
}
