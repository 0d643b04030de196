//! `doggy-rt command` and `doggy-rt teleop`: operator commands from another process.
//!
//! Both attach to a running instance over shared memory, wait until its PD loop is seen
//! publishing `LowState` (so a typo in the instance name is one clear error, not silence),
//! and publish on its `Command` topic — the topic the policy reads. Nothing is added to the
//! real-time path. Teleop sends `stand` when it quits, so a robot is never left walking by a
//! closed terminal.

use std::io::{IsTerminal, Read, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use doggy_bus::{Bus, Publisher};
use doggy_contract::{Command, LowState, SafetyCause, SafetyStatus, MODE_DAMPING};
use doggy_operator::teleop::{Effect, Key, Teleop, HELP};
use doggy_operator::OperatorCommand;

/// Re-send period of a held command: a policy process restarted by `--isolate` picks it up.
/// How long a one-shot `doggy-rt command` stays to hand its command over.
const HANDOVER: Duration = Duration::from_millis(500);
const RESEND: Duration = Duration::from_millis(100);

/// A command publisher attached to a running instance.
struct Operator {
    bus: Bus,
    out: Publisher<Command>,
    state_in: doggy_bus::Subscriber<LowState>,
    state: LowState,
    msg: Command,
}

impl Operator {
    fn attach(instance: &str) -> Result<Self> {
        let bus = Bus::open(instance).with_context(|| format!("instance `{instance}`"))?;
        let mut state_in = bus.subscriber::<LowState>()?;
        let mut state = LowState::default();
        crate::attach::wait_for(instance, None, || Ok(state_in.latest_into(&mut state)?))?;
        let out = bus.publisher::<Command>()?;
        // Later than any seq sent before by another publisher of this topic.
        let seq = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.as_micros() as u64);
        let mut msg = Command::default();
        msg.seq = seq;
        Ok(Self {
            bus,
            out,
            state_in,
            state,
            msg,
        })
    }

    fn send(&mut self, c: &OperatorCommand) -> Result<()> {
        self.msg.seq += 1;
        self.msg.stamp_ns = doggy_sched::realtime::monotonic_ns();
        c.write(&mut self.msg);
        self.out.publish(&self.msg)?;
        Ok(())
    }

    /// Stay, re-sending the last command, until every reader has copied it: an iceoryx2
    /// sample lives in its publisher's shared memory and goes with this process (the policy
    /// reads at 50 Hz). Called before every exit, so neither a one-shot `command` nor
    /// teleop's closing `stand` is lost.
    fn hand_over(&mut self) -> Result<()> {
        let t0 = Instant::now();
        while t0.elapsed() < HANDOVER {
            std::thread::sleep(RESEND);
            self.msg.seq += 1;
            self.msg.stamp_ns = doggy_sched::realtime::monotonic_ns();
            self.out.publish(&self.msg)?;
        }
        Ok(())
    }

    /// Newest body-frame speed, when the backend measures it.
    fn speed(&mut self) -> Option<[f32; 3]> {
        let _ = self.state_in.latest_into(&mut self.state);
        (self.state.base_lin_vel_valid != 0).then_some(self.state.base_lin_vel)
    }
}

/// `doggy-rt command`.
pub fn send(
    instance: &str,
    mode: &str,
    vel: [Option<f32>; 3],
    duration: Option<f64>,
) -> Result<()> {
    let text = match vel {
        [None, None, None] => mode.to_string(),
        [Some(vx), vy, yaw] => format!("{mode}:{vx},{},{}", vy.unwrap_or(0.0), yaw.unwrap_or(0.0)),
        _ => bail!("give the velocity as VX [VY [YAW]]"),
    };
    let cmd: OperatorCommand = text.parse()?;
    if let Some(d) = duration {
        if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
            bail!("--duration must be in (0, 86400] seconds, got {d}");
        }
    }
    let mut op = Operator::attach(instance)?;
    if cmd.is_stop() {
        return stop(&mut op, instance);
    }
    op.send(&cmd)?;
    match duration {
        None => {
            op.hand_over()?;
            println!("sent {cmd} to instance `{instance}`");
        }
        Some(d) => {
            let t0 = Instant::now();
            while t0.elapsed().as_secs_f64() < d {
                std::thread::sleep(RESEND);
                op.send(&cmd)?;
            }
            op.send(&OperatorCommand::stand())?;
            op.hand_over()?;
            println!("held {cmd} on instance `{instance}` for {d} s, then sent stand");
        }
    }
    Ok(())
}

/// How long `doggy-rt command stop` waits for the PD loop to report damping.
const STOP_CONFIRM: Duration = Duration::from_secs(1);

/// `doggy-rt command stop`: send Stop, then return only once the PD loop reports that it
/// damps with a latch (its `SafetyStatus`), or fail saying plainly that it did not.
fn stop(op: &mut Operator, instance: &str) -> Result<()> {
    let mut status_in = op.bus.subscriber::<SafetyStatus>()?;
    op.send(&OperatorCommand::stop())?;
    let t0 = Instant::now();
    let mut resent = Instant::now();
    while t0.elapsed() < STOP_CONFIRM {
        let mut latched = None;
        status_in.drain(|s| {
            if s.latched != 0 && s.mode == MODE_DAMPING {
                latched = Some(*s);
            }
        })?;
        if let Some(s) = latched {
            // Stay a little, so that the policy (which reads commands at 50 Hz) has it too.
            op.hand_over()?;
            let cause = s.cause();
            if cause == SafetyCause::OperatorStop {
                println!(
                    "stopped: instance `{instance}` damps (operator_stop latched at PD tick {}); `doggy-rt reset --instance {instance}` to resume",
                    s.trip_tick
                );
            } else {
                println!(
                    "stopped: instance `{instance}` was already damping ({} latched at PD tick {}); `doggy-rt reset --instance {instance}` to resume",
                    cause.as_str(),
                    s.trip_tick
                );
            }
            return Ok(());
        }
        if resent.elapsed() >= RESEND {
            op.send(&OperatorCommand::stop())?;
            resent = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    bail!(
        "sent stop to instance `{instance}`, but its PD loop did not report damping within {} s: the robot may still be moving — use the remote's damping key or power it off",
        STOP_CONFIRM.as_secs_f64()
    )
}

fn find_gamepad() -> Option<PathBuf> {
    let mut pads: Vec<PathBuf> = std::fs::read_dir("/dev/input")
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("js"))
        })
        .collect();
    pads.sort();
    pads.into_iter().next()
}

fn open_gamepad(path: &std::path::Path) -> Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .with_context(|| format!("cannot open gamepad {}", path.display()))
}

/// Where key presses come from.
enum Keys {
    /// A terminal in raw mode.
    Terminal,
    /// Piped standard input: each byte is a key (`\x1b` or end of input quits).
    Pipe(std::sync::mpsc::Receiver<Option<u8>>),
}

fn key_of_byte(b: u8) -> Key {
    if b == 0x1b || b == 0x03 {
        Key::Esc
    } else {
        Key::Char(b as char)
    }
}

/// `doggy-rt teleop`.
pub fn teleop(instance: &str, gamepad: Option<PathBuf>, no_gamepad: bool) -> Result<()> {
    let mut op = Operator::attach(instance)?;
    let mut pad = if no_gamepad {
        None
    } else {
        match gamepad.or_else(find_gamepad) {
            Some(p) => Some((open_gamepad(&p)?, p)),
            None => None,
        }
    };
    let keys = if std::io::stdin().is_terminal() {
        crossterm::terminal::enable_raw_mode().context("cannot put the terminal in raw mode")?;
        Keys::Terminal
    } else {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut stdin = std::io::stdin();
            let mut b = [0u8; 1];
            loop {
                match stdin.read(&mut b) {
                    Ok(1) => {
                        if tx.send(Some(b[0])).is_err() {
                            return;
                        }
                    }
                    _ => {
                        let _ = tx.send(None);
                        return;
                    }
                }
            }
        });
        Keys::Pipe(rx)
    };
    let result = teleop_loop(&mut op, &keys, &mut pad, instance);
    if matches!(keys, Keys::Terminal) {
        let _ = crossterm::terminal::disable_raw_mode();
        println!();
    }
    // Whatever happened, leave the robot standing.
    op.send(&OperatorCommand::stand())?;
    op.hand_over()?;
    println!("teleop: sent stand to instance `{instance}`");
    result
}

fn teleop_loop(
    op: &mut Operator,
    keys: &Keys,
    pad: &mut Option<(std::fs::File, PathBuf)>,
    instance: &str,
) -> Result<()> {
    let mut t = Teleop::default();
    let mut out = std::io::stdout();
    let nl = if matches!(keys, Keys::Terminal) {
        "\r\n"
    } else {
        "\n"
    };
    write!(
        out,
        "teleop on instance `{instance}`{}{nl}{}{nl}",
        pad.as_ref()
            .map_or(String::new(), |(_, p)| format!(", gamepad {}", p.display())),
        HELP.replace('\n', nl)
    )?;
    out.flush()?;
    let mut last_sent = Instant::now() - RESEND;
    let mut last_shown = Instant::now() - Duration::from_secs(1);
    loop {
        let mut effects = Vec::new();
        match keys {
            Keys::Terminal => {
                use crossterm::event::{self, Event, KeyCode, KeyEvent, KeyModifiers};
                if event::poll(Duration::from_millis(20))? {
                    if let Event::Key(KeyEvent {
                        code, modifiers, ..
                    }) = event::read()?
                    {
                        let k = match code {
                            KeyCode::Esc => Some(Key::Esc),
                            KeyCode::Char('c') if modifiers.contains(KeyModifiers::CONTROL) => {
                                Some(Key::Esc)
                            }
                            KeyCode::Char(ch) => Some(Key::Char(ch)),
                            _ => None,
                        };
                        if let Some(k) = k {
                            effects.push(t.key(k));
                        }
                    }
                }
            }
            Keys::Pipe(rx) => match rx.recv_timeout(Duration::from_millis(20)) {
                Ok(Some(b)) if b == b'\n' || b == b'\r' => {}
                Ok(Some(b)) => effects.push(t.key(key_of_byte(b))),
                Ok(None) => effects.push(Effect::Quit),
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => effects.push(Effect::Quit),
            },
        }
        if let Some((file, _)) = pad {
            let mut ev = [0u8; 8];
            loop {
                match file.read(&mut ev) {
                    Ok(8) => effects.push(t.joystick_event(&ev)),
                    Ok(_) => break,
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) => {
                        write!(out, "gamepad lost: {e}{nl}")?;
                        *pad = None;
                        break;
                    }
                }
            }
        }
        if effects.contains(&Effect::Quit) {
            return Ok(());
        }
        let changed = effects.contains(&Effect::Publish);
        if changed || last_sent.elapsed() >= RESEND {
            op.send(&t.command())?;
            last_sent = Instant::now();
        }
        if changed || last_shown.elapsed() >= Duration::from_millis(500) {
            let v = op.speed().map_or("-".to_string(), |v| {
                format!("{:+.2} {:+.2} m/s", v[0], v[1])
            });
            write!(
                out,
                "command {:<28} measured {v}{nl}",
                t.command().to_string()
            )?;
            out.flush()?;
            last_shown = Instant::now();
        }
    }
}
