//! The robot's motion switcher: its built-in locomotion controller ("sport mode") must be
//! released before anything else drives the motors through `rt/lowcmd`.
//!
//! With sport mode on, the robot still publishes `rt/lowstate` — nothing else tells that two
//! controllers now drive the same motors. So before a live run writes its first LowCmd
//! (before the `rt/lowcmd` writer even exists), [`ensure_released`] asks the service
//! `motion_switcher` (unitree_sdk2's RPC, [`crate::rpc`]):
//!
//! 1. **CheckMode** (api 1001) → JSON `{"form": "0", "name": "normal"}`; an empty `name`
//!    means no mode is active;
//! 2. while a mode is active: **ReleaseMode** (api 1003), wait `recheck_after_s`, CheckMode
//!    again — until none is active, or `release_timeout_s` has passed: then the run is
//!    refused with one line saying what is still active.
//!
//! A dry run only checks and reports. What was found and done goes to the report
//! (`report.json` → `go2.sport_mode`). The sequence follows the public SDK examples' order
//! (release before the first low-level command; check, release, re-check); the code is ours.
//!
//! [`Switcher`] is the robot's side of the same service, for the emulator (`doggy-rt
//! go2-sim --sport-mode`).

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::dds::{DdsError, Participant};
use crate::rpc::{Client, Request, RpcError, Server};

/// The service name (`rt/api/motion_switcher/...`).
pub const SERVICE: &str = "motion_switcher";
/// CheckMode: which mode is active.
pub const API_CHECK_MODE: i64 = 1001;
/// SelectMode: activate a mode by name.
pub const API_SELECT_MODE: i64 = 1002;
/// ReleaseMode: deactivate the active mode.
pub const API_RELEASE_MODE: i64 = 1003;
/// The code our emulator answers an unknown api with.
pub const CODE_UNKNOWN_API: i32 = 3203;

/// `[go2.sport_mode]`: how long to try releasing the robot's own controller.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SportModeConfig {
    /// Give up (refuse to go live) when a mode is still active after this long, s.
    pub release_timeout_s: f64,
    /// Wait this long after each ReleaseMode before checking again, s.
    pub recheck_after_s: f64,
    /// How long one call waits for its answer (discovery included), s.
    pub call_timeout_s: f64,
}

impl Default for SportModeConfig {
    fn default() -> Self {
        Self {
            release_timeout_s: 15.0,
            recheck_after_s: 1.0,
            call_timeout_s: 5.0,
        }
    }
}

impl SportModeConfig {
    /// Every time in (0, 120] s, `recheck_after_s` ≤ `release_timeout_s`.
    pub fn validate(&self) -> Result<(), String> {
        for (key, v) in [
            ("release_timeout_s", self.release_timeout_s),
            ("recheck_after_s", self.recheck_after_s),
            ("call_timeout_s", self.call_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 120.0) {
                return Err(format!(
                    "[go2.sport_mode] {key} must be a time in (0, 120] s, got {v}"
                ));
            }
        }
        if self.recheck_after_s > self.release_timeout_s {
            return Err(format!(
                "[go2.sport_mode] recheck_after_s ({}) must not exceed release_timeout_s ({})",
                self.recheck_after_s, self.release_timeout_s
            ));
        }
        Ok(())
    }
}

/// What [`ensure_released`] found and did (`report.json` → `go2.sport_mode`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SportModeReport {
    /// `not_active` (nothing to release), `released`, `checked` (dry run: looked, did not
    /// release) or `no_answer` (dry run: the service did not answer).
    pub outcome: String,
    /// The mode active at the first check (`normal`, `ai`, `advanced`, ...); `None` if none.
    pub found: Option<String>,
    /// ReleaseMode requests sent.
    pub release_requests: u32,
    /// CheckMode answers received.
    pub checks: u32,
    /// From the first CheckMode to the outcome, s.
    pub time_s: f64,
}

/// Why a live run was refused.
#[derive(Debug, Clone, thiserror::Error)]
pub enum SportModeError {
    /// DDS failed underneath.
    #[error(transparent)]
    Dds(#[from] DdsError),
    /// The motion switcher never answered.
    #[error("the robot's motion switcher (rt/api/motion_switcher) did not answer CheckMode: {0}; cannot tell whether its sport mode is off, so nothing is sent on rt/lowcmd")]
    NoAnswer(RpcError),
    /// An answer that is not a mode.
    #[error("the motion switcher answered CheckMode with code {code} and data `{data}`; cannot tell whether its sport mode is off, so nothing is sent on rt/lowcmd")]
    BadAnswer {
        /// Status code.
        code: i32,
        /// Its data.
        data: String,
    },
    /// Still active after the timeout.
    #[error("the robot's sport mode `{mode}` is still active after {requests} ReleaseMode request(s) over {waited_s:.1} s (last answer code {last_code}); refusing to go live: its own controller would fight doggy-rt for the motors. Release it (Unitree app, or the SDK's motion switcher) and retry; nothing was sent on rt/lowcmd")]
    StillActive {
        /// The active mode.
        mode: String,
        /// ReleaseMode requests sent.
        requests: u32,
        /// Time spent, s.
        waited_s: f64,
        /// Status code of the last ReleaseMode answer.
        last_code: i32,
    },
}

/// The active mode's name from a CheckMode answer's JSON (`""`: none).
pub fn parse_check_mode(data: &str) -> Option<String> {
    #[derive(Deserialize)]
    struct Answer {
        name: String,
    }
    serde_json::from_str::<Answer>(data).ok().map(|a| a.name)
}

fn check_mode(c: &mut Client, cfg: &SportModeConfig) -> Result<Option<String>, SportModeError> {
    let r = c
        .call(
            API_CHECK_MODE,
            "{}",
            Duration::from_secs_f64(cfg.call_timeout_s),
        )
        .map_err(SportModeError::NoAnswer)?;
    match (r.head.code, parse_check_mode(&r.data)) {
        (0, Some(name)) => Ok((!name.is_empty()).then_some(name)),
        (code, _) => Err(SportModeError::BadAnswer { code, data: r.data }),
    }
}

/// Check the robot's active mode and, on a live run, release it (see the module docs).
/// `Ok` means nothing but us will drive the motors (live) or says what a live run would
/// find (dry run).
pub fn ensure_released(
    participant: &Participant,
    cfg: &SportModeConfig,
    live: bool,
) -> Result<SportModeReport, SportModeError> {
    let mut client = Client::new(participant, SERVICE)?;
    let start = Instant::now();
    let mut report = SportModeReport::default();
    let first = match check_mode(&mut client, cfg) {
        Ok(m) => m,
        Err(e) if !live => {
            report.outcome = "no_answer".into();
            tracing::warn!("go2 dry run: {e}");
            report.time_s = start.elapsed().as_secs_f64();
            return Ok(report);
        }
        Err(e) => return Err(e),
    };
    report.checks = 1;
    report.found = first.clone();
    let Some(mut mode) = first else {
        report.outcome = "not_active".into();
        report.time_s = start.elapsed().as_secs_f64();
        return Ok(report);
    };
    if !live {
        report.outcome = "checked".into();
        report.time_s = start.elapsed().as_secs_f64();
        return Ok(report);
    }
    let timeout = Duration::from_secs_f64(cfg.release_timeout_s);
    let mut last_code = 0;
    loop {
        if start.elapsed() >= timeout {
            return Err(SportModeError::StillActive {
                mode,
                requests: report.release_requests,
                waited_s: start.elapsed().as_secs_f64(),
                last_code,
            });
        }
        tracing::warn!(
            "go2: sport mode `{mode}` is active: releasing it (ReleaseMode {})",
            report.release_requests + 1
        );
        let r = client
            .call(
                API_RELEASE_MODE,
                "{}",
                Duration::from_secs_f64(cfg.call_timeout_s),
            )
            .map_err(SportModeError::NoAnswer)?;
        report.release_requests += 1;
        last_code = r.head.code;
        let wait = Duration::from_secs_f64(cfg.recheck_after_s)
            .min(timeout.saturating_sub(start.elapsed()));
        std::thread::sleep(wait);
        let now = check_mode(&mut client, cfg)?;
        report.checks += 1;
        match now {
            None => {
                report.outcome = "released".into();
                report.time_s = start.elapsed().as_secs_f64();
                return Ok(report);
            }
            Some(m) => mode = m,
        }
    }
}

/// How the emulated robot answers ReleaseMode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReleaseBehaviour {
    /// The mode is off this many seconds after the request (the robot lies down first).
    After(f64),
    /// The request is answered (code 0) but the mode stays on.
    Refuse,
}

/// What the emulated motion switcher saw.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SwitcherStats {
    /// The mode at start (`None`: none).
    pub initial: Option<String>,
    /// CheckMode requests answered.
    pub checks: u64,
    /// ReleaseMode requests answered.
    pub releases: u64,
    /// When the mode went off, s of the emulator's clock; `None` if it never did.
    pub released_at_s: Option<f64>,
}

/// The robot's side of the motion switcher (for the emulator): answers CheckMode,
/// ReleaseMode and SelectMode from a mode state.
pub struct Switcher {
    server: Server,
    active: Option<String>,
    behaviour: ReleaseBehaviour,
    release_at: Option<f64>,
    stats: SwitcherStats,
}

impl Switcher {
    /// Serve `motion_switcher` on `participant`, starting with mode `active`.
    pub fn new(
        participant: &Participant,
        active: Option<&str>,
        behaviour: ReleaseBehaviour,
    ) -> Result<Switcher, DdsError> {
        Ok(Switcher {
            server: Server::new(participant, SERVICE)?,
            active: active.map(str::to_string),
            behaviour,
            release_at: None,
            stats: SwitcherStats {
                initial: active.map(str::to_string),
                ..SwitcherStats::default()
            },
        })
    }

    /// The active mode, if any: while one is, the robot's own controller drives the motors.
    pub fn active(&self) -> Option<&str> {
        self.active.as_deref()
    }

    /// What it saw.
    pub fn stats(&self) -> &SwitcherStats {
        &self.stats
    }

    /// Answer every waiting request; `now_s` is the emulator's clock.
    pub fn poll(&mut self, now_s: f64) -> Result<(), DdsError> {
        if self.release_at.is_some_and(|t| now_s >= t) {
            self.release_at = None;
            if self.active.take().is_some() {
                self.stats.released_at_s = Some(now_s);
            }
        }
        while let Some(r) = self.server.take()? {
            self.answer(&r, now_s)?;
        }
        Ok(())
    }

    fn answer(&mut self, r: &Request, now_s: f64) -> Result<(), DdsError> {
        match r.head.api_id {
            API_CHECK_MODE => {
                self.stats.checks += 1;
                let name = self.active.as_deref().unwrap_or("");
                let data = serde_json::json!({ "form": "0", "name": name }).to_string();
                self.server.reply(r, 0, &data)
            }
            API_RELEASE_MODE => {
                self.stats.releases += 1;
                if let ReleaseBehaviour::After(d) = self.behaviour {
                    if self.active.is_some() && self.release_at.is_none() {
                        self.release_at = Some(now_s + d);
                    }
                }
                self.server.reply(r, 0, "")
            }
            API_SELECT_MODE => {
                #[derive(Deserialize)]
                struct Select {
                    name: String,
                }
                match serde_json::from_str::<Select>(&r.parameter) {
                    Ok(s) if !s.name.is_empty() => {
                        self.active = Some(s.name);
                        self.release_at = None;
                        self.server.reply(r, 0, "")
                    }
                    _ => self.server.reply(r, CODE_UNKNOWN_API, ""),
                }
            }
            _ => self.server.reply(r, CODE_UNKNOWN_API, ""),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dds::DdsConfig;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    #[test]
    fn check_mode_answers_parse() {
        assert_eq!(
            parse_check_mode(r#"{"form":"0","name":"normal"}"#),
            Some("normal".into())
        );
        assert_eq!(
            parse_check_mode(r#"{"form":"0","name":""}"#),
            Some("".into())
        );
        assert_eq!(parse_check_mode(""), None);
        assert_eq!(parse_check_mode(r#"{"form":"0"}"#), None);
    }

    fn robot(
        domain: u32,
        active: Option<&'static str>,
        b: ReleaseBehaviour,
    ) -> (
        Participant,
        Arc<AtomicBool>,
        std::thread::JoinHandle<SwitcherStats>,
    ) {
        let p = Participant::new(&DdsConfig {
            domain,
            interface: "lo".into(),
        })
        .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let (flag, rp) = (stop.clone(), p.clone());
        let t = std::thread::spawn(move || {
            let mut s = Switcher::new(&rp, active, b).unwrap();
            let t0 = Instant::now();
            while !flag.load(Ordering::Relaxed) {
                s.poll(t0.elapsed().as_secs_f64()).unwrap();
                std::thread::sleep(Duration::from_millis(1));
            }
            s.stats().clone()
        });
        (p, stop, t)
    }

    fn fast() -> SportModeConfig {
        SportModeConfig {
            release_timeout_s: 3.0,
            recheck_after_s: 0.2,
            call_timeout_s: 20.0,
        }
    }

    #[test]
    fn an_active_mode_is_released_then_checked_off() {
        let (p, stop, t) = robot(48, Some("normal"), ReleaseBehaviour::After(0.3));
        let r = ensure_released(&p, &fast(), true).unwrap();
        stop.store(true, Ordering::Relaxed);
        let seen = t.join().unwrap();
        assert_eq!(r.outcome, "released");
        assert_eq!(r.found.as_deref(), Some("normal"));
        // Released 0.3 s after the first request; re-checked every 0.2 s.
        assert!((2..=3).contains(&r.release_requests), "{r:?}");
        assert_eq!(seen.releases, u64::from(r.release_requests));
        assert!(seen.released_at_s.is_some());
    }

    #[test]
    fn a_mode_that_stays_on_refuses_the_run_and_a_dry_run_only_looks() {
        let (p, stop, t) = robot(49, Some("ai"), ReleaseBehaviour::Refuse);
        let dry = ensure_released(&p, &fast(), false).unwrap();
        assert_eq!(
            (
                dry.outcome.as_str(),
                dry.found.as_deref(),
                dry.release_requests
            ),
            ("checked", Some("ai"), 0)
        );
        let e = ensure_released(&p, &fast(), true).unwrap_err().to_string();
        stop.store(true, Ordering::Relaxed);
        let seen = t.join().unwrap();
        assert!(
            e.contains("`ai` is still active") && e.contains("refusing"),
            "{e}"
        );
        assert!(
            seen.releases >= 2 && seen.released_at_s.is_none(),
            "{seen:?}"
        );
    }
}
