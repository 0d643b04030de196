//! The Go2 pieces of the application: the connection of `start --backend go2` (the Go2 HAL
//! from `[go2]`) and the `remote` task that turns the robot's remote into `Command`s.

use std::sync::Arc;

use anyhow::{Context, Result};
use doggy_bus::{PortDecl, Ports, Publisher, TaskPorts, Traced};
use doggy_contract::{topic, Command};
use doggy_go2::hal::TOPIC_LOWCMD;
use doggy_hal::RobotHal;
use doggy_sched::{Task, TaskError, TickContext};

use crate::config::RuntimeConfig;

/// What `start --backend go2` gets from [`connect`].
pub struct Go2Parts {
    /// The HAL, for the PD task.
    pub hal: Box<dyn RobotHal>,
    /// The remote's operator command, for [`RemoteCommandTask`].
    pub remote: Arc<doggy_go2::RemoteCommand>,
}

/// The schedule entry of [`RemoteCommandTask`] (`remote`), added for the go2 backend
/// unless the config has one: 50 Hz on core 0 at +2 ms, priority 20.
pub fn remote_task_config() -> doggy_sched::TaskConfig {
    doggy_sched::TaskConfig {
        rate_hz: 50.0,
        phase_us: 2000,
        core: 0,
        priority: 20,
        deadline_us: None,
        enabled: true,
    }
}

/// Publishes the remote's sticks as `doggy_contract::Command` (vx = ly, vy = −lx,
/// yaw = −rx, dead band and scale from `[go2]`) once a remote has been seen, and then only
/// when the command changes: a remote held still says nothing, so an operator's command from
/// another process (`doggy-rt command`, teleop) is not drowned by 50 Hz repeats. (An operator
/// Stop could not be overridden anyway: the PD loop latches it.)
pub struct RemoteCommandTask {
    share: Arc<doggy_go2::RemoteCommand>,
    out: Publisher<Command>,
    cmd: Command,
    last: u64,
    published: Option<([u32; 3], u8)>,
}

impl RemoteCommandTask {
    /// What the task writes.
    pub const PORTS: TaskPorts = TaskPorts {
        inputs: &[],
        outputs: &[PortDecl::of::<Command>(topic::COMMAND)],
    };

    /// Open the Command publisher ([`RemoteCommandTask::PORTS`]).
    pub fn new(ports: &Ports, share: Arc<doggy_go2::RemoteCommand>) -> Result<Self, TaskError> {
        Ok(Self {
            out: ports.publisher(topic::COMMAND)?,
            share,
            cmd: Command::default(),
            last: 0,
            published: None,
        })
    }
}

impl Task for RemoteCommandTask {
    fn tick(&mut self, ctx: &TickContext) -> Result<(), TaskError> {
        let (seq, v, mode) = self.share.load();
        // Compared bit for bit: a NaN from a broken remote is a change, never "the same".
        let now = (v.map(f32::to_bits), mode);
        if seq != self.last && self.published != Some(now) {
            self.last = seq;
            self.published = Some(now);
            self.cmd.seq += 1;
            self.cmd.stamp_ns = ctx.now_ns;
            self.cmd.vx = v[0];
            self.cmd.vy = v[1];
            self.cmd.yaw_rate = v[2];
            self.cmd.mode = mode;
            self.out.publish(&self.cmd)?;
        }
        Ok(())
    }
}

impl Traced for RemoteCommandTask {
    fn traces(&self) -> Vec<(String, doggy_bus::Trace)> {
        vec![(self.out.topic().to_string(), self.out.trace())]
    }
}

/// Bring up the Go2 HAL for `start --backend go2`: says which mode (live or dry run) is
/// active, waits for the robot, returns the HAL, where its statistics will land and its
/// remote command.
pub fn connect(config: &RuntimeConfig, summaries: doggy_observe::Summaries) -> Result<Go2Parts> {
    let g = &config.go2;
    if g.live {
        eprintln!(
            "doggy-rt: go2 LIVE: LowCmd goes to {TOPIC_LOWCMD} on `{}`, domain {} — the robot will move",
            g.network_interface, g.domain
        );
    } else {
        eprintln!(
            "doggy-rt: go2 DRY RUN: nothing is published on {TOPIC_LOWCMD}; LowCmd goes to {} on `{}`, domain {} (add --live to drive the robot)",
            doggy_go2::hal::TOPIC_LOWCMD_DRY_RUN,
            g.network_interface,
            g.domain
        );
    }
    eprintln!(
        "doggy-rt: go2 {}: Start = stand up, A = policy, B = hold, Select = damping",
        if g.auto {
            "auto (stand up now, policy after the hold)"
        } else {
            "waiting for the remote"
        }
    );
    let hal = doggy_go2::Go2Hal::connect(g, g.live, summaries).context("go2 backend")?;
    let sm = hal.stats().sport_mode;
    let found = sm.found.as_deref().unwrap_or("");
    eprintln!(
        "doggy-rt: go2 sport mode: {}",
        match sm.outcome.as_str() {
            "released" => format!(
                "`{found}` was active, released ({} ReleaseMode, {:.1} s)",
                sm.release_requests, sm.time_s
            ),
            "checked" =>
                format!("`{found}` is active; a --live run releases it before its first LowCmd"),
            "no_answer" =>
                "the motion switcher did not answer; a --live run would refuse to start".into(),
            _ => "none active".into(),
        }
    );
    Ok(Go2Parts {
        remote: hal.remote_command(),
        hal: Box::new(hal),
    })
}
