//! Operator commands: what a person (or a script) tells the robot to do, on the contract's
//! `Command` topic — the one input of the policy besides the robot and the ball.
//!
//! - [`OperatorCommand`]: a mode (`stand`, `walk`, `catch`, `stop`) with a body-frame velocity,
//!   parsed from `walk:0.5,0,0.2` and validated (finite, within [`LIMITS`]);
//! - [`CommandSchedule`]: commands at times (`--command` holds one for the run; the config's
//!   `[[command]] at_s, mode, vx, vy, yaw_rate` scripts several);
//! - [`CommandTask`]: publishes each scheduled command once, at its time. Between two
//!   entries nothing is sent, so another process (`doggy-rt command`, `doggy-rt teleop`) can
//!   take over until the next entry;
//! - [`teleop`]: the keyboard and gamepad mapping of `doggy-rt teleop` (Go2-remote-like).
//!
//! ```
//! use doggy_operator::OperatorCommand;
//! let c: OperatorCommand = "walk:0.5,0,0.2".parse()?;
//! assert_eq!((c.vx, c.vy, c.yaw_rate), (0.5, 0.0, 0.2));
//! assert!("walk:9,0,0".parse::<OperatorCommand>().is_err()); // beyond the limits
//! assert!("jump".parse::<OperatorCommand>().is_err());
//! # Ok::<(), doggy_operator::CommandError>(())
//! ```
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use std::str::FromStr;

use doggy_bus::{PortDecl, Ports, Publisher, TaskPorts, Trace, Traced};
use doggy_contract::{topic, Command, CommandMode};
use doggy_sched::{Task, TaskError, TickContext};
use serde::Deserialize;

pub mod teleop;

/// The largest velocity command accepted: forward/backward and lateral speed (m/s), yaw
/// rate (rad/s). Beyond what a Go2 can do is a typo, not a command.
pub const LIMITS: (f32, f32, f32) = (2.0, 1.0, 3.0);

/// A command that cannot be used; the message says what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// Unknown mode name.
    #[error("unknown command mode `{0}`: expected stand, walk, catch or stop")]
    Mode(String),
    /// The velocity part is not three numbers.
    #[error("command `{0}`: expected MODE or MODE:VX,VY,YAW (e.g. walk:0.5,0,0)")]
    Syntax(String),
    /// A velocity is NaN, infinite or beyond [`LIMITS`].
    #[error("{what} {value} is not a usable command: it must be finite and within ±{limit}")]
    Range {
        /// Which value.
        what: &'static str,
        /// The value given.
        value: f32,
        /// The limit.
        limit: f32,
    },
    /// A schedule entry time is negative, not finite, or out of order.
    #[error("[[command]] entry {index}: at_s {at_s} must be finite, ≥ 0 and not before the previous entry")]
    Time {
        /// Entry number (from 0).
        index: usize,
        /// Its time.
        at_s: f64,
    },
}

/// Mode names as written on the command line and in the config.
pub fn mode_name(m: CommandMode) -> &'static str {
    match m {
        CommandMode::Stand => "stand",
        CommandMode::Walk => "walk",
        CommandMode::Catch => "catch",
        CommandMode::Stop => "stop",
    }
}

/// Parse a mode name.
pub fn parse_mode(s: &str) -> Result<CommandMode, CommandError> {
    Ok(match s.trim().to_ascii_lowercase().as_str() {
        "stand" => CommandMode::Stand,
        "walk" => CommandMode::Walk,
        "catch" => CommandMode::Catch,
        "stop" => CommandMode::Stop,
        _ => return Err(CommandError::Mode(s.to_string())),
    })
}

/// A mode with a body-frame velocity command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorCommand {
    /// The mode.
    pub mode: CommandMode,
    /// Forward speed, m/s.
    pub vx: f32,
    /// Lateral speed (+ left), m/s.
    pub vy: f32,
    /// Yaw rate (+ counter-clockwise), rad/s.
    pub yaw_rate: f32,
}

impl OperatorCommand {
    /// A checked command.
    pub fn new(mode: CommandMode, vx: f32, vy: f32, yaw_rate: f32) -> Result<Self, CommandError> {
        for (what, value, limit) in [
            ("vx", vx, LIMITS.0),
            ("vy", vy, LIMITS.1),
            ("yaw rate", yaw_rate, LIMITS.2),
        ] {
            if !(value.is_finite() && value.abs() <= limit) {
                return Err(CommandError::Range { what, value, limit });
            }
        }
        Ok(Self {
            mode,
            vx,
            vy,
            yaw_rate,
        })
    }

    /// Stand still.
    pub fn stand() -> Self {
        Self {
            mode: CommandMode::Stand,
            vx: 0.0,
            vy: 0.0,
            yaw_rate: 0.0,
        }
    }

    /// Stop: the PD loop damps and latches until `doggy-rt reset` (docs/safety.md).
    pub fn stop() -> Self {
        Self {
            mode: CommandMode::Stop,
            ..Self::stand()
        }
    }

    /// A Stop.
    pub fn is_stop(&self) -> bool {
        self.mode == CommandMode::Stop
    }

    /// Fill a contract message (sequence and stamp are the caller's).
    pub fn write(&self, c: &mut Command) {
        c.mode = self.mode as u8;
        c.vx = self.vx;
        c.vy = self.vy;
        c.yaw_rate = self.yaw_rate;
    }
}

impl std::fmt::Display for OperatorCommand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}:{},{},{}",
            mode_name(self.mode),
            self.vx,
            self.vy,
            self.yaw_rate
        )
    }
}

impl FromStr for OperatorCommand {
    type Err = CommandError;

    /// `MODE` or `MODE:VX,VY,YAW`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (mode, vel) = match s.split_once(':') {
            Some((m, v)) => (m, Some(v)),
            None => (s, None),
        };
        let mode = parse_mode(mode)?;
        let (vx, vy, yaw) = match vel {
            None => (0.0, 0.0, 0.0),
            Some(v) => {
                let parts: Vec<&str> = v.split(',').map(str::trim).collect();
                let nums: Result<Vec<f32>, _> = parts.iter().map(|p| p.parse::<f32>()).collect();
                match nums {
                    Ok(n) if n.len() == 3 => (n[0], n[1], n[2]),
                    _ => return Err(CommandError::Syntax(s.to_string())),
                }
            }
        };
        Self::new(mode, vx, vy, yaw)
    }
}

/// One `[[command]]` entry of the runtime config.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledCommand {
    /// When it is sent, s of executor time from the start.
    pub at_s: f64,
    /// `stand`, `walk`, `catch` or `stop`.
    pub mode: String,
    /// Forward speed, m/s.
    #[serde(default)]
    pub vx: f32,
    /// Lateral speed, m/s.
    #[serde(default)]
    pub vy: f32,
    /// Yaw rate, rad/s.
    #[serde(default)]
    pub yaw_rate: f32,
}

/// Commands at times, checked and in order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CommandSchedule {
    entries: Vec<(u64, OperatorCommand)>,
}

impl CommandSchedule {
    /// One command held from the start.
    pub fn hold(c: OperatorCommand) -> Self {
        Self {
            entries: vec![(0, c)],
        }
    }

    /// From the config's entries (times must not decrease).
    pub fn from_entries(entries: &[ScheduledCommand]) -> Result<Self, CommandError> {
        let mut out = Vec::with_capacity(entries.len());
        let mut last = 0.0;
        for (index, e) in entries.iter().enumerate() {
            if !(e.at_s.is_finite() && e.at_s >= last) {
                return Err(CommandError::Time {
                    index,
                    at_s: e.at_s,
                });
            }
            last = e.at_s;
            let c = OperatorCommand::new(parse_mode(&e.mode)?, e.vx, e.vy, e.yaw_rate)?;
            out.push(((e.at_s * 1e9).round() as u64, c));
        }
        Ok(Self { entries: out })
    }

    /// No entries.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The entries, (time ns, command).
    pub fn entries(&self) -> &[(u64, OperatorCommand)] {
        &self.entries
    }

    /// The command in force at `t_ns` (the last entry at or before it).
    pub fn at(&self, t_ns: u64) -> Option<OperatorCommand> {
        self.entries
            .iter()
            .take_while(|(t, _)| *t <= t_ns)
            .last()
            .map(|(_, c)| *c)
    }
}

/// Publishes each entry of a [`CommandSchedule`] once, at its time.
pub struct CommandTask {
    schedule: CommandSchedule,
    next: usize,
    out: Publisher<Command>,
    msg: Command,
}

impl CommandTask {
    /// What the task reads and writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[],
        outputs: &[PortDecl::of::<Command>(topic::COMMAND)],
    };

    /// Open the command publisher ([`CommandTask::PORTS`]).
    pub fn new(ports: &Ports, schedule: CommandSchedule) -> Result<Self, TaskError> {
        let out = ports.publisher(topic::COMMAND)?;
        Ok(Self {
            schedule,
            next: 0,
            out,
            msg: Command::default(),
        })
    }
}

impl Task for CommandTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        // Only the newest due entry matters (a slow tick may pass several).
        let mut due = None;
        while let Some((t, c)) = self.schedule.entries.get(self.next) {
            if *t > ctx.now_ns {
                break;
            }
            due = Some(*c);
            self.next += 1;
        }
        if let Some(c) = due {
            self.msg.seq += 1;
            self.msg.stamp_ns = ctx.now_ns;
            c.write(&mut self.msg);
            self.out.publish(&self.msg)?;
        }
        Ok(())
    }
}

impl Traced for CommandTask {
    fn traces(&self) -> Vec<(String, Trace)> {
        vec![(self.out.topic().to_string(), self.out.trace())]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_mode_with_and_without_velocity() {
        let c: OperatorCommand = "catch".parse().expect("catch");
        assert_eq!(c.mode, CommandMode::Catch);
        assert_eq!((c.vx, c.vy, c.yaw_rate), (0.0, 0.0, 0.0));
        let c: OperatorCommand = "Walk:-0.3, 0.1 ,1".parse().expect("walk");
        assert_eq!(
            (c.mode, c.vx, c.vy, c.yaw_rate),
            (CommandMode::Walk, -0.3, 0.1, 1.0)
        );
        assert_eq!(
            "stop".parse::<OperatorCommand>().expect("stop").mode,
            CommandMode::Stop
        );
        assert_eq!(
            c.to_string()
                .parse::<OperatorCommand>()
                .expect("round trip"),
            c
        );
    }

    #[test]
    fn bad_commands_get_one_clear_error() {
        let err = |s: &str| s.parse::<OperatorCommand>().expect_err(s).to_string();
        assert!(err("jump").contains("unknown command mode `jump`"));
        assert!(err("walk:0.5,0").contains("expected MODE or MODE:VX,VY,YAW"));
        assert!(err("walk:a,b,c").contains("expected MODE"));
        assert!(err("walk:NaN,0,0").contains("vx NaN"));
        assert!(err("walk:0,5,0").contains("vy 5"));
        assert!(err("walk:0,0,-10").contains("yaw rate -10"));
        assert!(err("walk:inf,0,0").contains("vx inf"));
    }

    #[test]
    fn schedules_are_ordered_and_answer_what_holds_when() {
        let text = r#"
            [[command]]
            at_s = 0.0
            mode = "stand"
            [[command]]
            at_s = 2.0
            mode = "walk"
            vx = 0.5
            [[command]]
            at_s = 6.5
            mode = "catch"
        "#;
        #[derive(Deserialize)]
        struct Cfg {
            command: Vec<ScheduledCommand>,
        }
        let cfg: Cfg = toml::from_str(text).expect("toml");
        let s = CommandSchedule::from_entries(&cfg.command).expect("valid");
        assert_eq!(
            s.at(1_000_000_000).map(|c| c.mode),
            Some(CommandMode::Stand)
        );
        assert_eq!(s.at(2_000_000_000).map(|c| c.vx), Some(0.5));
        assert_eq!(
            s.at(10_000_000_000).map(|c| c.mode),
            Some(CommandMode::Catch)
        );
        let mut bad = cfg.command.clone();
        bad[2].at_s = 1.0;
        assert!(matches!(
            CommandSchedule::from_entries(&bad),
            Err(CommandError::Time { index: 2, .. })
        ));
        bad[2].at_s = 7.0;
        bad[2].mode = "fly".into();
        assert!(matches!(
            CommandSchedule::from_entries(&bad),
            Err(CommandError::Mode(_))
        ));
    }
}
