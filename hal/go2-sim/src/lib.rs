//! A Go2 emulator: the robot's side of unitree_sdk2's DDS topics, backed by the MuJoCo
//! backend (`doggy-rt go2-sim`), beside the Go2 HAL (`doggy-go2`) it mirrors, so the HAL,
//! its deployment state machine and the whole runtime can be tested over real DDS without a
//! robot.
//!
//! The emulator does what Unitree's MuJoCo bridge does: it applies the newest valid
//! `rt/lowcmd` as the motor drivers would (`tau + kp (q* − q) + kd (dq* − dq)`, PosStopF /
//! VelStopF switching the position / velocity loop off, mode 0 limp) at every physics step,
//! and publishes `rt/lowstate` after each step with `tick` = simulated time in ms, the CRC
//! set, remote keys from `--press`, and `reserve` echoing the newest LowCmd's `reserve`
//! (doggy-rt's sequence number, for round-trip measurement). The loop runs at the model's
//! timestep (2 ms with the built-in model, where MuJoCo evaluates the PD each step) in real
//! time.
//!
//! It also serves the robot's motion switcher (`rt/api/motion_switcher/*`). With
//! `--sport-mode` the robot starts under its own controller (sport mode `normal`): it stands
//! by itself and **ignores every LowCmd** (counted) until a ReleaseMode has taken effect
//! (`--release-after` s later; never with `--sport-mode-refuse`), as the real robot's own
//! controller would fight them. `--freeze-after S` stops `rt/lowstate` at simulated time S
//! (the robot keeps applying its last command); `--wireless-until S` publishes the remote on
//! `rt/wirelesscontroller` too, until S (afterwards only `LowState.wireless_remote` carries it).
//!
//! A LowCmd becomes the set-points the MuJoCo backend applies at each step, motor by motor in
//! the SDK's order; a motor in mode 0 is limp whatever its gains say:
//!
//! ```
//! use doggy_go2::{joints::contract_to_sdk, wire::LowCmd};
//! let to_sdk = contract_to_sdk();
//! let mut cmd = LowCmd::new();
//! let fr_calf = to_sdk[doggy_contract::joint_index("FR_calf").unwrap()];
//! cmd.motor_cmd[fr_calf].mode = 1;
//! cmd.motor_cmd[fr_calf].q = -1.5;
//! cmd.motor_cmd[fr_calf].kp = 40.0;
//! let mut targets = doggy_contract::JointTargets::default();
//! doggy_go2_sim::cmd_to_setpoints(&cmd, &to_sdk, &mut targets);
//! let j = doggy_contract::joint_index("FR_calf").unwrap();
//! assert_eq!((targets.q[j], targets.kp[j]), (-1.5, 40.0));
//! assert_eq!(targets.kp[0], 0.0, "FL_hip was left in mode 0");
//! ```

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use doggy_contract::{JointTargets, LowState as ContractState, NUM_JOINTS};
use doggy_go2::dds::{DdsConfig, Participant};
use doggy_go2::hal::{TOPIC_LOWCMD, TOPIC_LOWSTATE, TOPIC_WIRELESS};
use doggy_go2::joints::{contract_feet_to_sdk, contract_to_sdk};
use doggy_go2::motion_switcher::{ReleaseBehaviour, Switcher, SwitcherStats};
use doggy_go2::remote::{Key, Remote};
use doggy_go2::wire::{LowCmd, LowState, WirelessController, MODE_OFF, POS_STOP_F, VEL_STOP_F};
use doggy_hal::{Actuation, RobotHal};
use doggy_sched::StopFlag;
use serde::Serialize;

use doggy_mujoco::MujocoConfig;

/// How the emulator runs (`doggy-rt go2-sim`'s flags; [`Default`] is a plain robot on `lo`,
/// domain 1, forever).
#[derive(Debug, Clone)]
pub struct Go2SimOptions {
    /// Network interface to serve on.
    pub network_interface: String,
    /// DDS domain (simulator convention: 1).
    pub domain: u32,
    /// Seconds of simulated time to run; `None`: until stopped.
    pub duration: Option<f64>,
    /// Seed of the MuJoCo backend.
    pub seed: u64,
    /// Remote key presses of 0.2 s at simulated times: `KEY@SECONDS` (`start@1`, `a@5`).
    pub press: Vec<String>,
    /// The remote's sticks held at `[LX, LY, RX, RY]` (each −1 … 1) for the whole run; empty:
    /// centred.
    pub sticks: Vec<f32>,
    /// Corrupt the CRC of every Nth LowState (0: never).
    pub corrupt_every: u64,
    /// Start under the robot's own controller (sport mode `normal`): it stands by itself and
    /// ignores LowCmd until its motion switcher has released it.
    pub sport_mode: bool,
    /// With `sport_mode`: ReleaseMode takes effect this many seconds after the request.
    pub release_after: f64,
    /// With `sport_mode`: answer ReleaseMode but never release.
    pub sport_mode_refuse: bool,
    /// Stop publishing rt/lowstate at this simulated time, s (it keeps applying its last
    /// command).
    pub freeze_after: Option<f64>,
    /// Also publish the remote on rt/wirelesscontroller until this simulated time, s.
    pub wireless_until: Option<f64>,
    /// Model a firmware that damps (kp 0, kd 8, no torque) once no LowCmd has arrived for
    /// this long, ms. `None` keeps applying the last LowCmd forever — the worst case, and
    /// what we assume of the real Go2 until measured (docs/go2.md).
    pub silent_host_damp_ms: Option<u64>,
    /// Write DIR/go2_sim.json.
    pub report: Option<PathBuf>,
}

impl Default for Go2SimOptions {
    fn default() -> Self {
        Self {
            network_interface: "lo".into(),
            domain: 1,
            duration: None,
            seed: 0,
            press: Vec::new(),
            sticks: Vec::new(),
            corrupt_every: 0,
            sport_mode: false,
            release_after: 0.5,
            sport_mode_refuse: false,
            freeze_after: None,
            wireless_until: None,
            silent_host_damp_ms: None,
            report: None,
        }
    }
}

/// What the motors were doing at the end of the run, from the command in force.
pub fn classify_command(cmd: Option<&LowCmd>, to_sdk: &[usize; NUM_JOINTS]) -> &'static str {
    let Some(c) = cmd else { return "none" };
    let motors = || to_sdk.iter().map(|&m| &c.motor_cmd[m]);
    if motors().any(|m| m.tau.abs() > 0.01) {
        "torque"
    } else if motors().any(|m| m.kp > 0.0) {
        "hold"
    } else if motors().any(|m| m.kd > 0.0) {
        "damping"
    } else {
        "zero"
    }
}

/// What the emulator saw, written to `go2_sim.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SimReport {
    /// Simulated time covered, s.
    pub sim_time_s: f64,
    /// LowState written.
    pub lowstate_sent: u64,
    /// LowState written with a deliberately broken CRC.
    pub lowstate_corrupted: u64,
    /// Valid LowCmd received.
    pub lowcmd_received: u64,
    /// LowCmd dropped for a bad CRC.
    pub lowcmd_crc_drops: u64,
    /// LowCmd arrival rate, Hz (first to last arrival, wall clock).
    pub lowcmd_rate_hz: f64,
    /// Highest base height after the first LowCmd, m.
    pub base_height_max_m: f64,
    /// Base height at the end, m.
    pub base_height_final_m: f64,
    /// Base height when the first damping LowCmd arrived (the robot as the runtime left
    /// it), m; 0 if none arrived.
    pub base_height_at_damping_m: f64,
    /// Simulated seconds with the base above 0.2 m after the first LowCmd.
    pub standing_s: f64,
    /// LowCmds asking for damping (all 12 motors kp 0, kd > 0, no torque).
    pub damping_cmds: u64,
    /// The last LowCmd's motor 0: mode, kp, kd.
    pub last_cmd_mode: u8,
    /// kp of motor 0 in the last LowCmd.
    pub last_cmd_kp: f32,
    /// kd of motor 0 in the last LowCmd.
    pub last_cmd_kd: f32,
    /// Loop steps that started more than one step late.
    pub late_steps: u64,
    /// The motion switcher: mode at start, requests, when it released.
    pub sport_mode: SwitcherStats,
    /// Valid LowCmds that arrived while sport mode was active (ignored, never applied).
    pub lowcmd_ignored_sport_mode: u64,
    /// Simulated time rt/lowstate stopped (`--freeze-after`), s.
    pub lowstate_frozen_at_s: Option<f64>,
    /// WirelessController samples published.
    pub wireless_sent: u64,
    /// `reserve` (doggy-rt's sequence number) of the first damping LowCmd, and of the
    /// LowCmd received just before it (0: none).
    pub first_damping_seq: u32,
    /// See `first_damping_seq`.
    pub seq_before_damping: u32,
    /// Simulated time the first damping LowCmd arrived, s (0: none).
    pub first_damping_at_s: f64,
    /// What the motors were commanded at the end: `torque` (a host torque, kept however
    /// stale), `hold` (position set-points, no torque), `damping`, `zero` or `none`
    /// (nothing ever arrived); with `--silent-host-damp-ms`, `damping` once the firmware
    /// took over.
    pub end_command: String,
    /// Simulated seconds from the last LowCmd to the end of the run.
    pub host_silent_s: f64,
    /// With `--silent-host-damp-ms`: when the modelled firmware started damping, s.
    pub firmware_damped_at_s: Option<f64>,
}

struct Press {
    key: Key,
    at_s: f64,
}

fn parse_presses(args: &[String]) -> Result<Vec<Press>> {
    args.iter()
        .map(|a| {
            let (k, t) = a
                .split_once('@')
                .with_context(|| format!("--press {a}: expected KEY@SECONDS"))?;
            let key = Key::parse(k).with_context(|| {
                format!("--press {a}: unknown key `{k}` (start, select, a, b, x, y, l1, l2, r1, r2, f1, f2, up, down, left, right)")
            })?;
            let at_s: f64 = t
                .parse()
                .with_context(|| format!("--press {a}: `{t}` is not a number of seconds"))?;
            if !(at_s.is_finite() && at_s >= 0.0) {
                bail!("--press {a}: time must be >= 0");
            }
            Ok(Press { key, at_s })
        })
        .collect()
}

/// Convert a LowCmd (SDK order) into the PD set-points the MuJoCo backend applies per step.
pub fn cmd_to_setpoints(cmd: &LowCmd, to_sdk: &[usize; NUM_JOINTS], jt: &mut JointTargets) {
    for (j, &k) in to_sdk.iter().enumerate() {
        let m = &cmd.motor_cmd[k];
        let ok = [m.q, m.dq, m.kp, m.kd, m.tau].iter().all(|v| v.is_finite());
        if m.mode == MODE_OFF || !ok {
            jt.q[j] = 0.0;
            jt.dq[j] = 0.0;
            jt.kp[j] = 0.0;
            jt.kd[j] = 0.0;
            jt.tau_ff[j] = 0.0;
            continue;
        }
        let pos_on = m.q.abs() < 0.5 * POS_STOP_F;
        let vel_on = m.dq.abs() < 0.5 * VEL_STOP_F;
        jt.q[j] = if pos_on { m.q } else { 0.0 };
        jt.kp[j] = if pos_on { m.kp.max(0.0) } else { 0.0 };
        jt.dq[j] = if vel_on { m.dq } else { 0.0 };
        jt.kd[j] = m.kd.max(0.0);
        jt.tau_ff[j] = m.tau;
    }
}

fn rpy(q: [f32; 4]) -> [f32; 3] {
    let [w, x, y, z] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// Fill a LowState (SDK order) from the contract state.
pub fn state_to_sdk(
    s: &ContractState,
    to_sdk: &[usize; NUM_JOINTS],
    feet_to_sdk: &[usize; 4],
    out: &mut LowState,
) {
    for (j, &k) in to_sdk.iter().enumerate() {
        let m = &mut out.motor_state[k];
        m.mode = 0x01;
        m.q = s.q[j];
        m.dq = s.dq[j];
        m.tau_est = s.tau_est[j];
        m.q_raw = s.q[j];
        m.dq_raw = s.dq[j];
    }
    out.imu_state.quaternion = s.imu.quat;
    out.imu_state.gyroscope = s.imu.gyro;
    out.imu_state.accelerometer = s.imu.accel;
    out.imu_state.rpy = rpy(s.imu.quat);
    for (f, &k) in feet_to_sdk.iter().enumerate() {
        out.foot_force[k] = s.foot_force[f].clamp(-32768.0, 32767.0) as i16;
    }
}

/// Run the emulator until the duration ends or `stop` is raised.
pub fn run_sim(args: &Go2SimOptions, mujoco: &MujocoConfig, stop: &StopFlag) -> Result<SimReport> {
    run_sim_with(args, mujoco, stop, &StopFlag::new())
}

/// [`run_sim`], also stopping `rt/lowstate` while `freeze` is raised (for tests that freeze
/// the robot's state stream at a moment of their choosing).
pub fn run_sim_with(
    args: &Go2SimOptions,
    mujoco: &MujocoConfig,
    stop: &StopFlag,
    freeze: &StopFlag,
) -> Result<SimReport> {
    let presses = parse_presses(&args.press)?;
    let sticks: [f32; 4] = match args.sticks.as_slice() {
        [] => [0.0; 4],
        &[a, b, c, d] if [a, b, c, d].iter().all(|v| (-1.0..=1.0).contains(v)) => [a, b, c, d],
        other => bail!("--sticks needs four values in -1 … 1, got {other:?}"),
    };
    let time_arg = |name: &str, v: Option<f64>| -> Result<()> {
        match v {
            Some(d) if !(d.is_finite() && (0.0..=1e6).contains(&d)) => {
                bail!("--{name} must be a number of seconds in [0, 10^6], got {d}")
            }
            _ => Ok(()),
        }
    };
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration must be a positive number of seconds, got {d}");
        }
    }
    time_arg("release-after", Some(args.release_after))?;
    time_arg("freeze-after", args.freeze_after)?;
    time_arg("wireless-until", args.wireless_until)?;
    if args
        .silent_host_damp_ms
        .is_some_and(|ms| !(1..=60_000).contains(&ms))
    {
        bail!("--silent-host-damp-ms must be in 1..=60000");
    }
    if args.sport_mode_refuse && !args.sport_mode {
        bail!("--sport-mode-refuse is an option of --sport-mode");
    }
    let mut sim = doggy_mujoco::MujocoBackend::open(mujoco, args.seed).context("MuJoCo backend")?;
    let dt_s = sim.model().timestep();
    let dt_ns = (dt_s * 1e9).round() as u64;
    let participant = Participant::new(&DdsConfig {
        domain: args.domain,
        interface: args.network_interface.clone(),
    })?;
    let cmd_in = participant.reader::<LowCmd>(TOPIC_LOWCMD, 8)?;
    let state_out = participant.writer::<LowState>(TOPIC_LOWSTATE)?;
    let wireless_out = match args.wireless_until {
        Some(_) => Some(participant.writer::<WirelessController>(TOPIC_WIRELESS)?),
        None => None,
    };
    let behaviour = if args.sport_mode_refuse {
        ReleaseBehaviour::Refuse
    } else {
        ReleaseBehaviour::After(args.release_after)
    };
    let mut switcher = Switcher::new(&participant, args.sport_mode.then_some("normal"), behaviour)?;
    eprintln!(
        "doggy-rt go2-sim: serving {TOPIC_LOWSTATE} / {TOPIC_LOWCMD} on `{}`, domain {}, physics step {:.1} ms{}{}",
        args.network_interface,
        args.domain,
        dt_s * 1e3,
        args.duration.map_or(" until Ctrl-C".into(), |d| format!(", {d} s")),
        if args.sport_mode { ", sport mode on" } else { "" }
    );

    let to_sdk = contract_to_sdk();
    let feet = contract_feet_to_sdk();
    // The robot's own controller while sport mode is on: stand at the deploy pose.
    let mut sport = JointTargets::default();
    sport.q = doggy_go2::deploy::DEFAULT_POSE;
    sport.kp = [40.0; NUM_JOINTS];
    sport.kd = [1.0; NUM_JOINTS];
    let mut rep = SimReport::default();
    let mut rx = LowCmd::new();
    let mut cmd: Option<LowCmd> = None;
    let mut jt = JointTargets::default();
    let mut cs = ContractState::default();
    let mut ls = LowState::new();
    let mut last_seq = 0u32;
    let mut last_cmd_s: Option<f64> = None;
    let mut firmware_damping = JointTargets::default();
    firmware_damping.kd = [8.0; NUM_JOINTS];
    let (mut first_rx, mut last_rx): (Option<Instant>, Instant) = (None, Instant::now());
    let start = Instant::now();
    let mut next = start;
    let mut step: u64 = 0;
    while !stop.is_raised() {
        let t = step as f64 * dt_s;
        if args.duration.is_some_and(|d| t >= d) {
            break;
        }
        switcher.poll(t)?;
        let sport_on = switcher.active().is_some();
        while cmd_in.take(&mut rx)? {
            if !rx.crc_ok() {
                rep.lowcmd_crc_drops += 1;
                continue;
            }
            if sport_on {
                rep.lowcmd_ignored_sport_mode += 1;
                continue;
            }
            rep.lowcmd_received += 1;
            let now = Instant::now();
            first_rx.get_or_insert(now);
            last_rx = now;
            let damping = (0..NUM_JOINTS).all(|j| {
                let m = &rx.motor_cmd[to_sdk[j]];
                m.kp == 0.0 && m.kd > 0.0 && m.tau == 0.0
            });
            if damping && rep.damping_cmds == 0 {
                rep.base_height_at_damping_m = sim.base_pose().0[2];
                rep.first_damping_seq = rx.reserve;
                rep.seq_before_damping = last_seq;
                rep.first_damping_at_s = t;
            }
            rep.damping_cmds += u64::from(damping);
            last_seq = rx.reserve;
            cmd = Some(rx);
            last_cmd_s = Some(t);
            rep.firmware_damped_at_s = None;
        }
        let silent_too_long = match (args.silent_host_damp_ms, last_cmd_s) {
            (Some(ms), Some(at)) => t - at > ms as f64 * 1e-3,
            _ => false,
        };
        if silent_too_long {
            rep.firmware_damped_at_s.get_or_insert(t);
        }
        match (&cmd, sport_on) {
            (_, true) => jt = sport,
            (Some(_), false) if silent_too_long => jt = firmware_damping,
            (Some(c), false) => cmd_to_setpoints(c, &to_sdk, &mut jt),
            (None, false) => jt = JointTargets::default(),
        }
        sim.apply(Actuation::PdSetpoints(&jt))?;
        sim.advance(dt_ns)?;
        sim.read_state(&mut cs)?;
        step += 1;
        let t = step as f64 * dt_s;

        state_to_sdk(&cs, &to_sdk, &feet, &mut ls);
        ls.tick = (t * 1e3).round() as u32;
        let keys = presses
            .iter()
            .filter(|p| t >= p.at_s && t < p.at_s + 0.2)
            .fold(0u16, |k, p| k | p.key.bit());
        let remote = Remote {
            keys,
            lx: sticks[0],
            ly: sticks[1],
            rx: sticks[2],
            ry: sticks[3],
            l2: 0.0,
        };
        ls.wireless_remote = remote.to_bytes();
        ls.reserve = cmd.as_ref().map_or(0, |c| c.reserve);
        ls.seal();
        if args.corrupt_every > 0 && (rep.lowstate_sent + 1) % args.corrupt_every == 0 {
            ls.crc ^= 0x0000_0100;
            rep.lowstate_corrupted += 1;
        }
        let frozen = freeze.is_raised() || args.freeze_after.is_some_and(|f| t >= f);
        if frozen {
            rep.lowstate_frozen_at_s.get_or_insert(t);
        } else {
            state_out.write(&ls)?;
            rep.lowstate_sent += 1;
        }
        if let (Some(out), Some(until)) = (&wireless_out, args.wireless_until) {
            if t < until {
                let mut w = WirelessController::default();
                (w.lx, w.ly, w.rx, w.ry, w.keys) =
                    (remote.lx, remote.ly, remote.rx, remote.ry, remote.keys);
                out.write(&w)?;
                rep.wireless_sent += 1;
            }
        }

        let z = sim.base_pose().0[2];
        if cmd.is_some() {
            rep.base_height_max_m = rep.base_height_max_m.max(z);
            if z > 0.2 {
                rep.standing_s += dt_s;
            }
        }
        rep.base_height_final_m = z;

        next += Duration::from_nanos(dt_ns);
        let now = Instant::now();
        match next.checked_duration_since(now) {
            Some(d) => std::thread::sleep(d),
            None => {
                if now - next > Duration::from_nanos(dt_ns) {
                    rep.late_steps += 1;
                    // Far behind (the machine stalled): resynchronise rather than burst.
                    if now - next > Duration::from_millis(50) {
                        next = now;
                    }
                }
            }
        }
    }
    rep.sim_time_s = step as f64 * dt_s;
    rep.sport_mode = switcher.stats().clone();
    rep.host_silent_s = last_cmd_s.map_or(0.0, |at| rep.sim_time_s - at);
    rep.end_command = if rep.firmware_damped_at_s.is_some() {
        "damping".into()
    } else {
        classify_command(cmd.as_ref(), &to_sdk).into()
    };
    if let (Some(first), Some(c)) = (first_rx, &cmd) {
        let span = (last_rx - first).as_secs_f64();
        if rep.lowcmd_received > 1 && span > 0.0 {
            rep.lowcmd_rate_hz = (rep.lowcmd_received - 1) as f64 / span;
        }
        let m = &c.motor_cmd[0];
        rep.last_cmd_mode = m.mode;
        rep.last_cmd_kp = m.kp;
        rep.last_cmd_kd = m.kd;
    }
    Ok(rep)
}

/// `doggy-rt go2-sim`: serve until `stop` (or `--duration`), print what happened, write
/// `--report DIR/go2_sim.json`.
pub fn serve(args: &Go2SimOptions, mujoco: &MujocoConfig, stop: &StopFlag) -> Result<()> {
    let rep = run_sim(args, mujoco, stop)?;
    if rep.sport_mode.initial.is_some() {
        println!(
            "go2-sim: sport mode {}: {} CheckMode, {} ReleaseMode, {} LowCmd ignored while it was on",
            rep.sport_mode
                .released_at_s
                .map_or("never released".to_string(), |t| format!("released at {t:.2} s")),
            rep.sport_mode.checks,
            rep.sport_mode.releases,
            rep.lowcmd_ignored_sport_mode
        );
    }
    println!(
        "go2-sim: {:.1} s simulated, LowCmd {} received at {:.1} Hz ({} bad CRC, {} damping), LowState {} sent ({} corrupted on purpose), base height max {:.3} m final {:.3} m, standing {:.1} s, {} late steps",
        rep.sim_time_s,
        rep.lowcmd_received,
        rep.lowcmd_rate_hz,
        rep.lowcmd_crc_drops,
        rep.damping_cmds,
        rep.lowstate_sent,
        rep.lowstate_corrupted,
        rep.base_height_max_m,
        rep.base_height_final_m,
        rep.standing_s,
        rep.late_steps
    );
    if let Some(dir) = &args.report {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join("go2_sim.json");
        std::fs::write(&path, serde_json::to_string_pretty(&rep)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("report: {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stop_constants_switch_the_loops_off_and_mode_zero_is_limp() {
        let to_sdk = contract_to_sdk();
        let mut c = LowCmd::new();
        let fr_calf = to_sdk[doggy_contract::joint_index("FR_calf").unwrap()];
        c.motor_cmd[fr_calf].q = -1.5;
        c.motor_cmd[fr_calf].kp = 40.0;
        c.motor_cmd[fr_calf].kd = 1.0;
        c.motor_cmd[fr_calf].dq = 0.0;
        let fl_hip = to_sdk[0];
        c.motor_cmd[fl_hip].kd = 8.0; // q = PosStopF, dq = VelStopF: damping only
        let rr_hip = to_sdk[9];
        c.motor_cmd[rr_hip].mode = MODE_OFF;
        c.motor_cmd[rr_hip].kp = 10.0;
        let mut jt = JointTargets::default();
        cmd_to_setpoints(&c, &to_sdk, &mut jt);
        let j = doggy_contract::joint_index("FR_calf").unwrap();
        assert_eq!((jt.q[j], jt.kp[j], jt.kd[j]), (-1.5, 40.0, 1.0));
        assert_eq!(
            (jt.q[0], jt.kp[0], jt.dq[0], jt.kd[0]),
            (0.0, 0.0, 0.0, 8.0)
        );
        assert_eq!(jt.kp[9], 0.0);
    }

    #[test]
    fn the_end_command_says_whether_a_dead_host_left_a_torque() {
        let to_sdk = contract_to_sdk();
        assert_eq!(classify_command(None, &to_sdk), "none");
        let mut c = LowCmd::new();
        c.motor_cmd[to_sdk[4]].tau = 3.0;
        assert_eq!(classify_command(Some(&c), &to_sdk), "torque");
        c.motor_cmd[to_sdk[4]].tau = 0.0;
        c.motor_cmd[to_sdk[4]].kp = 35.0;
        assert_eq!(classify_command(Some(&c), &to_sdk), "hold");
        c.motor_cmd[to_sdk[4]].kp = 0.0;
        c.motor_cmd[to_sdk[4]].kd = 8.0;
        assert_eq!(classify_command(Some(&c), &to_sdk), "damping");
    }

    #[test]
    fn presses_parse_and_bad_ones_say_why() {
        let p = parse_presses(&["start@1".into(), "A@2.5".into()]).unwrap();
        assert_eq!(
            (p[0].key, p[0].at_s, p[1].key, p[1].at_s),
            (Key::Start, 1.0, Key::A, 2.5)
        );
        let e = parse_presses(&["jump@1".into()]).err().unwrap().to_string();
        assert!(e.contains("jump"), "{e}");
        assert!(parse_presses(&["start".into()]).is_err());
        assert!(parse_presses(&["start@x".into()]).is_err());
    }

    #[test]
    fn rpy_of_a_pitched_quaternion() {
        let a: f32 = 0.3;
        let r = rpy([(a / 2.0).cos(), 0.0, (a / 2.0).sin(), 0.0]);
        assert!((r[1] - a).abs() < 1e-5 && r[0].abs() < 1e-6 && r[2].abs() < 1e-6);
    }
}
