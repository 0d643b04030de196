//! [`Go2Hal`]: the `RobotHal` of a Go2 over unitree_sdk2's DDS topics.
//!
//! At connect: wait for a valid `rt/lowstate`, then ask the robot's motion switcher whether
//! its own controller (sport mode) is active and, live, release it
//! ([`crate::motion_switcher`]); only then is the `rt/lowcmd` writer created.
//!
//! Every PD tick: `read_state` takes the newest `rt/lowstate` (bad CRC: dropped and
//! counted), maps it to the contract's joint order, reports its age (time since the newest
//! valid sample arrived: a robot that went quiet is never "fresh"), feeds the remote's keys
//! (from `rt/wirelesscontroller`, or from `LowState.wireless_remote` when that topic has been
//! quiet for `remote_timeout_ms`) to the [`Deploy`] state machine; `apply` turns the phase's
//! command into a sealed `LowCmd` (mode 0x01, motors 12–19 stopped) and writes it — on
//! `rt/lowcmd` when live, on the dry-run topic otherwise; `advance` only moves the state
//! machine's clock (the robot's time passes by itself). Dropping the HAL sends damping for
//! `exit_damping_s`.

use std::f32::consts::{FRAC_PI_2, FRAC_PI_3, FRAC_PI_6};
use std::sync::atomic::{AtomicU32, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use doggy_contract::{LowState as ContractState, NUM_JOINTS};
use doggy_control::{clamp_torque, pd_torque};
use doggy_hal::{Actuation, Capabilities, Freshness, HalError, RobotHal};
use serde::{Deserialize, Serialize};

use crate::dds::{DdsConfig, DdsError, Participant, Reader, Writer};
use crate::deploy::{Deploy, DeployConfig, Fault, JointCmd, Phase, Request};
use crate::joints::{contract_feet_to_sdk, contract_to_sdk};
use crate::motion_switcher::{SportModeConfig, SportModeError, SportModeReport};
use crate::remote::Remote;
use crate::wire::{LowCmd, LowState, MotorCmd, WirelessController, POS_STOP_F, VEL_STOP_F};

/// The robot's command topic.
pub const TOPIC_LOWCMD: &str = "rt/lowcmd";
/// The robot's state topic.
pub const TOPIC_LOWSTATE: &str = "rt/lowstate";
/// The remote controller topic.
pub const TOPIC_WIRELESS: &str = "rt/wirelesscontroller";
/// Where a dry run publishes its LowCmd instead of `rt/lowcmd`.
pub const TOPIC_LOWCMD_DRY_RUN: &str = "rt/doggy/lowcmd_dryrun";

/// How the PD service's output reaches the motors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ActuationMode {
    /// Pure torque: kp = kd = 0, `tau` = the PD service's torque. A host that dies or
    /// freezes leaves that torque on the motors for as long as the firmware keeps the last
    /// command (docs/go2.md): opt in only with a guard of your own.
    Torque,
    /// PD set-points (q, dq, kp, kd, tau): the motor drivers run the PD law the PD service
    /// checked (the default): a host that dies leaves a position hold at the last targets.
    PdSetpoints,
}

/// `[go2]` settings.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Go2Config {
    /// Publish on `rt/lowcmd` (the CLI's `--live`; never read from a file: a config
    /// cannot make a run live).
    #[serde(skip)]
    pub live: bool,
    /// Network interface wired to the robot (`--network-interface`).
    pub network_interface: String,
    /// DDS domain (`--domain`; robot 0, simulator 1).
    pub domain: u32,
    /// `torque` or `pd_setpoints`.
    pub actuation: ActuationMode,
    /// How long to wait for the first `rt/lowstate` at start, s.
    pub connect_timeout_s: f64,
    /// Damping commands sent when the HAL is dropped (exit, Ctrl-C, task error), s.
    pub exit_damping_s: f64,
    /// `rt/wirelesscontroller` silent for longer than this: take the remote's keys and
    /// sticks from `LowState.wireless_remote` again, ms.
    pub remote_timeout_ms: u32,
    /// Releasing the robot's own controller before a live run.
    pub sport_mode: SportModeConfig,
    /// Stand up as soon as the robot answers, and start the policy after
    /// `auto_policy_after_s` of hold (the CLI's `--auto`; otherwise the remote decides).
    pub auto: bool,
    /// Hold time before the automatic hand-over to the policy, s.
    pub auto_policy_after_s: f32,
    /// Stick dead band (fraction of full stick).
    pub stick_dead_band: f32,
    /// Velocity at full stick: vx m/s, vy m/s, yaw rad/s.
    pub stick_scale: [f32; 3],
    /// The state machine.
    pub deploy: DeployConfig,
}

impl Default for Go2Config {
    fn default() -> Self {
        Self {
            live: false,
            network_interface: "eth0".into(),
            domain: 0,
            actuation: ActuationMode::PdSetpoints,
            connect_timeout_s: 3.0,
            exit_damping_s: 1.0,
            remote_timeout_ms: 500,
            sport_mode: SportModeConfig::default(),
            auto: false,
            auto_policy_after_s: 1.0,
            stick_dead_band: 0.1,
            stick_scale: [1.0, 0.5, 1.0],
            deploy: DeployConfig::default(),
        }
    }
}

impl Go2Config {
    /// Every number in range, so that no conversion to a duration or a count can overflow:
    /// the error names the key.
    pub fn validate(&self) -> Result<(), Go2Error> {
        let time = |key: &str, v: f64, lo_open: bool, max: f64| {
            let lo_ok = if lo_open { v > 0.0 } else { v >= 0.0 };
            if v.is_finite() && lo_ok && v <= max {
                Ok(())
            } else {
                Err(Go2Error::Config(format!(
                    "{key} must be a time in {}0, {max}] s, got {v}",
                    if lo_open { "(" } else { "[" }
                )))
            }
        };
        time("connect_timeout_s", self.connect_timeout_s, true, 600.0)?;
        time("exit_damping_s", self.exit_damping_s, false, 10.0)?;
        time(
            "auto_policy_after_s",
            f64::from(self.auto_policy_after_s),
            false,
            3600.0,
        )?;
        if !(1..=60_000).contains(&self.remote_timeout_ms) {
            return Err(Go2Error::Config(format!(
                "remote_timeout_ms must be in 1..=60000, got {}",
                self.remote_timeout_ms
            )));
        }
        let d = &self.deploy;
        if !(d.damping_kd.is_finite()
            && d.damping_kd >= 0.0
            && d.stand_kp.is_finite()
            && d.stand_kp >= 0.0
            && d.stand_kd.is_finite()
            && d.stand_kd >= 0.0)
        {
            return Err(Go2Error::Config(
                "gains must be finite and not negative".into(),
            ));
        }
        time("deploy.ramp_s", f64::from(d.ramp_s), false, 60.0)?;
        if !(self.stick_dead_band.is_finite() && (0.0..1.0).contains(&self.stick_dead_band)) {
            return Err(Go2Error::Config(format!(
                "stick_dead_band must be in [0, 1), got {}",
                self.stick_dead_band
            )));
        }
        if !self
            .stick_scale
            .iter()
            .all(|v| v.is_finite() && v.abs() <= 10.0)
        {
            return Err(Go2Error::Config(format!(
                "stick_scale must be finite and within ±10, got {:?}",
                self.stick_scale
            )));
        }
        self.sport_mode.validate().map_err(Go2Error::Config)
    }
}

/// What went wrong bringing the Go2 up.
#[derive(Debug, thiserror::Error)]
pub enum Go2Error {
    /// DDS could not be set up (names the interface or the failing call).
    #[error(transparent)]
    Dds(#[from] DdsError),
    /// Nothing valid arrived on `rt/lowstate` in time.
    #[error("no valid rt/lowstate on interface `{interface}`, domain {domain} within {timeout_s} s ({writers} publisher(s) matched, {crc_drops} sample(s) with a bad CRC): {hint}")]
    NoState {
        /// Interface.
        interface: String,
        /// Domain.
        domain: u32,
        /// Timeout, s.
        timeout_s: f64,
        /// Writers matched on rt/lowstate.
        writers: i32,
        /// Samples dropped for bad CRC.
        crc_drops: u64,
        /// What to check.
        hint: &'static str,
    },
    /// A configuration value is out of range.
    #[error("[go2] {0}")]
    Config(String),
    /// The robot's own controller could not be released (or its state not learnt): the run
    /// is refused before anything is written on `rt/lowcmd`.
    #[error(transparent)]
    SportMode(#[from] SportModeError),
}

/// Run statistics, filled when the HAL is dropped.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Go2Stats {
    /// True when LowCmd went to `rt/lowcmd`.
    pub live: bool,
    /// Topic the commands went to.
    pub lowcmd_topic: String,
    /// LowCmd written (excluding exit damping).
    pub lowcmd_sent: u64,
    /// Achieved LowCmd rate, Hz: (sent − 1) / (last − first write).
    pub lowcmd_rate_hz: f64,
    /// LowCmd writes that failed.
    pub lowcmd_write_errors: u64,
    /// Damping commands sent at exit.
    pub exit_damping_sent: u64,
    /// Valid LowState samples taken.
    pub lowstate_received: u64,
    /// LowState samples dropped for a bad CRC.
    pub lowstate_crc_drops: u64,
    /// PD ticks that found no new LowState.
    pub stale_ticks: u64,
    /// The robot's motion switcher at connect: what was active and what was done.
    pub sport_mode: SportModeReport,
    /// `rt/wirelesscontroller` samples taken.
    pub remote_controller_samples: u64,
    /// Times the remote fell back to `LowState.wireless_remote` because
    /// `rt/wirelesscontroller` went quiet for `remote_timeout_ms`.
    pub remote_fallbacks: u64,
    /// Round trip LowCmd write → first LowState echoing it (needs an echoing peer such as
    /// `doggy-rt go2-sim`), µs: samples, p50, p99, max.
    pub round_trip_samples: u64,
    /// p50, µs.
    pub round_trip_p50_us: f64,
    /// p99, µs.
    pub round_trip_p99_us: f64,
    /// max, µs.
    pub round_trip_max_us: f64,
    /// Phase at the end.
    pub final_phase: String,
    /// Phases entered, in order.
    pub phases: Vec<String>,
    /// The fault that caused damping, if any.
    pub fault: Option<String>,
}

/// The name of the [`Go2Stats`] in the run's summaries.
pub const STATS_SUMMARY: &str = "go2";

/// The remote's operator command (sticks → vx, vy, yaw rate; phase → mode), shared
/// lock-free by [`Go2Hal`] with the task that publishes it as `doggy_contract::Command`.
#[derive(Debug, Default)]
pub struct RemoteCommand {
    seq: AtomicU64,
    v: [AtomicU32; 3],
    mode: AtomicU8,
}

impl RemoteCommand {
    fn store(&self, v: [f32; 3], mode: u8) {
        for (a, x) in self.v.iter().zip(v) {
            a.store(x.to_bits(), Ordering::Relaxed);
        }
        self.mode.store(mode, Ordering::Relaxed);
        self.seq.fetch_add(1, Ordering::Release);
    }

    /// (update count, [vx m/s, vy m/s, yaw rate rad/s], `CommandMode` as u8). The count is 0
    /// until a remote has been seen.
    pub fn load(&self) -> (u64, [f32; 3], u8) {
        let seq = self.seq.load(Ordering::Acquire);
        let v = [0, 1, 2].map(|i| f32::from_bits(self.v[i].load(Ordering::Relaxed)));
        (seq, v, self.mode.load(Ordering::Relaxed))
    }
}

const RING: usize = 256;
const MAX_LATENCY_SAMPLES: usize = 1 << 20;
const MAX_PHASES: usize = 64;

/// The Go2 `RobotHal`.
pub struct Go2Hal {
    cfg: Go2Config,
    caps: Capabilities,
    live: bool,
    participant: Participant,
    /// Created only once the robot's own controller is known to be off (or on a dry run).
    cmd_out: Option<Writer<LowCmd>>,
    state_in: Reader<LowState>,
    remote_in: Reader<WirelessController>,
    deploy: Deploy,
    cmd: LowCmd,
    rx: LowState,
    latest: LowState,
    controller: WirelessController,
    /// When the newest WirelessController sample arrived (None: never).
    controller_rx_ns: Option<u64>,
    /// The remote came from `rt/wirelesscontroller` in the last tick.
    use_controller: bool,
    remote_timeout_ns: u64,
    remote: Remote,
    policy: Option<JointCmd>,
    q: [f32; NUM_JOINTS],
    dq: [f32; NUM_JOINTS],
    to_sdk: [usize; NUM_JOINTS],
    feet_to_sdk: [usize; 4],
    epoch: Instant,
    last_rx_ns: u64,
    seq: u32,
    sent_at: [u64; RING],
    last_echo: u32,
    latencies_ns: Vec<u32>,
    first_tx_ns: Option<u64>,
    last_tx_ns: u64,
    auto_stood: bool,
    remote_seen: bool,
    connected: bool,
    remote_out: Arc<RemoteCommand>,
    phases: Vec<&'static str>,
    stats: Go2Stats,
    /// The run's summaries: the link statistics go there (`go2`) when the HAL is dropped,
    /// after its exit damping.
    summaries: doggy_observe::Summaries,
}

const HINT: &str = "is the robot (or `doggy-rt go2-sim`) running on this domain? Check the cable, that the interface has an address in the robot's subnet (Go2: 192.168.123.161; use e.g. 192.168.123.99/24), the domain id (robot: 0), that no firewall drops UDP 7400-7700, and that the robot's sport mode is released";

/// Go2 joint limits from the facts (hip, thigh, calf).
/// What the Go2 backend tells the runtime: the robot's joint ranges, torque and velocity
/// limits (from the facts), and whether it takes PD set-points (`mode`).
pub fn capabilities(mode: ActuationMode) -> Capabilities {
    let mut torque = [0.0; NUM_JOINTS];
    let mut range = [(0.0, 0.0); NUM_JOINTS];
    let mut vel = [0.0; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        let front = j < 6;
        let (t, r, v) = match j % 3 {
            0 => (23.7, (-FRAC_PI_3, FRAC_PI_3), 30.1),
            1 if front => (23.7, (-FRAC_PI_2, 3.4907), 30.1),
            1 => (23.7, (-FRAC_PI_6, 4.5379), 30.1),
            _ => (45.43, (-2.7227, -0.8378), 20.07),
        };
        torque[j] = t;
        range[j] = r;
        vel[j] = v;
    }
    Capabilities {
        backend: "go2",
        simulated: false,
        has_camera: false,
        accepts_pd_setpoints: mode == ActuationMode::PdSetpoints,
        pd_on_motors: mode == ActuationMode::PdSetpoints,
        torque_limit: torque,
        joint_range: range,
        velocity_limit: vel,
    }
}

impl Go2Hal {
    /// Open DDS on the configured interface and domain and wait for the first valid
    /// `rt/lowstate`. `live`: publish on `rt/lowcmd`; otherwise on [`TOPIC_LOWCMD_DRY_RUN`].
    pub fn connect(
        cfg: &Go2Config,
        live: bool,
        summaries: doggy_observe::Summaries,
    ) -> Result<Go2Hal, Go2Error> {
        cfg.validate()?;
        let dds = DdsConfig {
            domain: cfg.domain,
            interface: cfg.network_interface.clone(),
        };
        let participant = Participant::new(&dds)?;
        let topic = if live {
            TOPIC_LOWCMD
        } else {
            TOPIC_LOWCMD_DRY_RUN
        };
        let state_in = participant.reader::<LowState>(TOPIC_LOWSTATE, 8)?;
        let remote_in = participant.reader::<WirelessController>(TOPIC_WIRELESS, 4)?;
        let caps = capabilities(cfg.actuation);
        let mut hal = Go2Hal {
            live,
            participant,
            cmd_out: None,
            state_in,
            remote_in,
            deploy: Deploy::new(cfg.deploy.clone()).with_joint_range(caps.joint_range),
            caps,
            cmd: LowCmd::new(),
            rx: LowState::new(),
            latest: LowState::new(),
            controller: WirelessController::default(),
            controller_rx_ns: None,
            use_controller: false,
            remote_timeout_ns: u64::from(cfg.remote_timeout_ms) * 1_000_000,
            remote: Remote::default(),
            policy: None,
            q: [0.0; NUM_JOINTS],
            dq: [0.0; NUM_JOINTS],
            to_sdk: contract_to_sdk(),
            feet_to_sdk: contract_feet_to_sdk(),
            epoch: Instant::now(),
            last_rx_ns: 0,
            seq: 0,
            sent_at: [0; RING],
            last_echo: 0,
            latencies_ns: Vec::with_capacity(MAX_LATENCY_SAMPLES),
            first_tx_ns: None,
            last_tx_ns: 0,
            auto_stood: false,
            remote_seen: false,
            connected: false,
            remote_out: Arc::default(),
            phases: Vec::with_capacity(MAX_PHASES),
            stats: Go2Stats {
                live,
                lowcmd_topic: topic.to_string(),
                ..Go2Stats::default()
            },
            summaries,
            cfg: cfg.clone(),
        };
        hal.phases.push(Phase::ZeroTorque.as_str());
        let deadline = Instant::now() + Duration::from_secs_f64(cfg.connect_timeout_s);
        while !hal.drain_state() {
            if Instant::now() >= deadline {
                return Err(Go2Error::NoState {
                    interface: cfg.network_interface.clone(),
                    domain: cfg.domain,
                    timeout_s: cfg.connect_timeout_s,
                    writers: hal.state_in.matched(),
                    crc_drops: hal.stats.lowstate_crc_drops,
                    hint: HINT,
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        // Two controllers must never drive the motors: the robot's own goes first.
        hal.stats.sport_mode =
            crate::motion_switcher::ensure_released(&hal.participant, &cfg.sport_mode, live)?;
        hal.cmd_out = Some(hal.participant.writer::<LowCmd>(topic)?);
        hal.connected = true;
        Ok(hal)
    }

    /// True when publishing on `rt/lowcmd`.
    pub fn is_live(&self) -> bool {
        self.live
    }

    /// The current deployment phase.
    pub fn phase(&self) -> Phase {
        self.deploy.phase()
    }

    /// The newest valid LowState, as received.
    pub fn latest(&self) -> &LowState {
        &self.latest
    }

    /// The remote's velocity command (vx, vy, yaw rate) with dead band and scale.
    pub fn stick_velocity(&self) -> [f32; 3] {
        self.remote
            .velocity(self.cfg.stick_dead_band, self.cfg.stick_scale)
    }

    /// The remote's operator command, updated every PD tick once a remote is seen.
    pub fn remote_command(&self) -> Arc<RemoteCommand> {
        self.remote_out.clone()
    }

    /// Statistics so far.
    pub fn stats(&self) -> Go2Stats {
        let mut s = self.stats.clone();
        if let Some(first) = self.first_tx_ns {
            if s.lowcmd_sent > 1 && self.last_tx_ns > first {
                s.lowcmd_rate_hz =
                    (s.lowcmd_sent - 1) as f64 / ((self.last_tx_ns - first) as f64 * 1e-9);
            }
        }
        let mut l = self.latencies_ns.clone();
        l.sort_unstable();
        s.round_trip_samples = l.len() as u64;
        let pct = |p: f64| -> f64 {
            if l.is_empty() {
                0.0
            } else {
                let i = ((p * (l.len() - 1) as f64).round() as usize).min(l.len() - 1);
                f64::from(l[i]) / 1e3
            }
        };
        s.round_trip_p50_us = pct(0.5);
        s.round_trip_p99_us = pct(0.99);
        s.round_trip_max_us = l.last().map_or(0.0, |&v| f64::from(v) / 1e3);
        s.final_phase = self.deploy.phase().as_str().to_string();
        s.phases = self.phases.iter().map(|p| p.to_string()).collect();
        s.fault = self.deploy.fault().map(|f| f.to_string());
        s
    }

    fn now_ns(&self) -> u64 {
        self.epoch.elapsed().as_nanos() as u64
    }

    /// Take everything waiting on rt/lowstate; true when a valid sample arrived.
    fn drain_state(&mut self) -> bool {
        let mut fresh = false;
        // A DDS error here is transient (or fatal, in which case the timeout trips).
        while let Ok(true) = self.state_in.take(&mut self.rx) {
            if !self.rx.crc_ok() {
                self.stats.lowstate_crc_drops += 1;
                continue;
            }
            self.stats.lowstate_received += 1;
            self.latest = self.rx;
            fresh = true;
            let echo = self.rx.reserve;
            if echo != 0 && echo != self.last_echo {
                self.last_echo = echo;
                let age = self.seq.wrapping_sub(echo);
                if (age as usize) < RING && self.latencies_ns.len() < MAX_LATENCY_SAMPLES {
                    let sent = self.sent_at[echo as usize % RING];
                    let now = self.now_ns();
                    if sent > 0 && now >= sent {
                        self.latencies_ns
                            .push((now - sent).min(u64::from(u32::MAX)) as u32);
                    }
                }
            }
        }
        while let Ok(true) = self.remote_in.take(&mut self.controller) {
            self.stats.remote_controller_samples += 1;
            self.controller_rx_ns = Some(self.now_ns());
        }
        if fresh {
            self.last_rx_ns = self.now_ns();
        }
        fresh
    }

    fn note_phase(&mut self) {
        let p = self.deploy.phase().as_str();
        if self.phases.last() != Some(&p) && self.phases.len() < MAX_PHASES {
            self.phases.push(p);
        }
    }

    /// Fill `self.cmd` from a joint command (contract order) and seal it.
    fn build_cmd(&mut self, jc: &JointCmd, torque_mode: bool) {
        let now = MeasuredJoints {
            q: &self.q,
            dq: &self.dq,
            torque_limit: &self.caps.torque_limit,
        };
        fill_motor_cmds(&mut self.cmd, jc, torque_mode, &now, &self.to_sdk);
        self.seq = self.seq.wrapping_add(1).max(1);
        self.cmd.reserve = self.seq;
        self.cmd.seal();
    }

    fn send(&mut self) {
        let now = self.now_ns();
        self.sent_at[self.seq as usize % RING] = now;
        let Some(out) = &self.cmd_out else {
            self.stats.lowcmd_write_errors += 1;
            return;
        };
        match out.write(&self.cmd) {
            Ok(()) => {
                self.stats.lowcmd_sent += 1;
                self.first_tx_ns.get_or_insert(now);
                self.last_tx_ns = now;
            }
            Err(_) => self.stats.lowcmd_write_errors += 1,
        }
    }
}

/// The measured joint state and limits [`fill_motor_cmds`] needs in torque mode.
pub struct MeasuredJoints<'a> {
    /// Positions, rad, contract order.
    pub q: &'a [f32; NUM_JOINTS],
    /// Velocities, rad/s.
    pub dq: &'a [f32; NUM_JOINTS],
    /// Torque limits, N·m.
    pub torque_limit: &'a [f32; NUM_JOINTS],
}

/// Write a joint command (contract order) into `cmd.motor_cmd` (SDK order, `to_sdk[j]` =
/// SDK index of contract joint `j`); motors 12–19 and every field not set stay stopped.
/// `torque_mode`: evaluate `tau + kp (q* − q) + kd (dq* − dq)` here and send it as pure
/// torque (clamped, non-finite → 0); otherwise send the set-points, with PosStopF / VelStopF
/// where the gain is zero, a gain that is negative or not finite (or whose set-point is not
/// finite) sent as zero, and the feed-forward torque clamped like the torque mode's.
pub fn fill_motor_cmds(
    cmd: &mut LowCmd,
    jc: &JointCmd,
    torque_mode: bool,
    now: &MeasuredJoints<'_>,
    to_sdk: &[usize; NUM_JOINTS],
) {
    for m in cmd.motor_cmd.iter_mut().skip(NUM_JOINTS) {
        *m = MotorCmd::stopped();
    }
    for (j, &k) in to_sdk.iter().enumerate() {
        let m = &mut cmd.motor_cmd[k];
        *m = MotorCmd::stopped();
        if torque_mode {
            let t = pd_torque(
                jc.kp[j], jc.kd[j], jc.q[j], jc.dq[j], jc.tau[j], now.q[j], now.dq[j],
            );
            m.tau = clamp_torque(t, now.torque_limit[j]);
        } else {
            let gain = |g: f32, target: f32| {
                if g.is_finite() && g > 0.0 && target.is_finite() {
                    g
                } else {
                    0.0
                }
            };
            m.kp = gain(jc.kp[j], jc.q[j]);
            m.kd = gain(jc.kd[j], jc.dq[j]);
            m.q = if m.kp == 0.0 { POS_STOP_F } else { jc.q[j] };
            m.dq = if m.kd == 0.0 { VEL_STOP_F } else { jc.dq[j] };
            m.tau = clamp_torque(jc.tau[j], now.torque_limit[j]);
        }
    }
}

/// The proprioceptive fields of the contract's state from an SDK `LowState` (`to_sdk[j]` =
/// SDK motor of contract joint `j`, `feet_to_sdk[f]` = SDK foot of contract foot `f`). The
/// Go2 has no base velocity sensor: `base_lin_vel_valid` is 0.
pub fn to_contract_state(
    s: &LowState,
    to_sdk: &[usize; NUM_JOINTS],
    feet_to_sdk: &[usize; 4],
    state: &mut ContractState,
) {
    for (j, &k) in to_sdk.iter().enumerate() {
        let m = &s.motor_state[k];
        state.q[j] = m.q;
        state.dq[j] = m.dq;
        state.tau_est[j] = m.tau_est;
    }
    state.imu.quat = s.imu_state.quaternion;
    state.imu.gyro = s.imu_state.gyroscope;
    state.imu.accel = s.imu_state.accelerometer;
    for (f, &k) in feet_to_sdk.iter().enumerate() {
        state.foot_force[f] = f32::from(s.foot_force[k]);
    }
    state.base_lin_vel = [0.0; 3];
    state.base_lin_vel_valid = 0;
}

impl RobotHal for Go2Hal {
    fn capabilities(&self) -> &Capabilities {
        &self.caps
    }

    fn read_state(&mut self, state: &mut ContractState) -> Result<Freshness, HalError> {
        if !self.drain_state() {
            self.stats.stale_ticks += 1;
        }
        let now = self.now_ns();
        let s = &self.latest;
        to_contract_state(s, &self.to_sdk, &self.feet_to_sdk, state);
        self.q = state.q;
        self.dq = state.dq;
        // The remote's own topic while it talks; LowState's remote bytes once it went quiet
        // (its receiver may sit on either path).
        let controller = self
            .controller_rx_ns
            .is_some_and(|t| now.saturating_sub(t) <= self.remote_timeout_ns);
        if self.use_controller && !controller {
            self.stats.remote_fallbacks += 1;
        }
        self.use_controller = controller;
        self.remote = if controller {
            Remote::from_controller(&self.controller)
        } else {
            Remote::from_bytes(&s.wireless_remote)
        };
        let q = self.q;
        self.deploy.on_keys(self.remote.keys, &q);
        self.remote_seen |= controller || s.wireless_remote.iter().any(|&b| b != 0);
        if self.remote_seen {
            let mode = match self.deploy.phase() {
                Phase::Policy => doggy_contract::CommandMode::Walk,
                Phase::Damping => doggy_contract::CommandMode::Stop,
                _ => doggy_contract::CommandMode::Stand,
            };
            self.remote_out.store(self.stick_velocity(), mode as u8);
        }
        if self.cfg.auto {
            if !self.auto_stood {
                self.auto_stood = true;
                self.deploy.request(Request::Stand, &q);
            } else if self.deploy.phase() == Phase::Hold
                && self.deploy.time_in_phase_s() >= self.cfg.auto_policy_after_s
                && !self.phases.contains(&Phase::Policy.as_str())
            {
                self.deploy.request(Request::Policy, &q);
            }
        }
        self.note_phase();
        state.damping = u8::from(self.deploy.phase() == Phase::Damping);
        Ok(Freshness {
            measured_ns: self.last_rx_ns,
            age_ns: now.saturating_sub(self.last_rx_ns),
        })
    }

    fn apply(&mut self, actuation: Actuation<'_>) -> Result<(), HalError> {
        let policy = match actuation {
            Actuation::Torque(t) => JointCmd {
                tau: *t,
                ..JointCmd::default()
            },
            Actuation::PdSetpoints(jt) => {
                if !self.caps.accepts_pd_setpoints {
                    return Err(HalError::CommandRejected(
                        "PD set-points need [go2] actuation = \"pd_setpoints\"".into(),
                    ));
                }
                JointCmd {
                    q: jt.q,
                    dq: jt.dq,
                    kp: jt.kp,
                    kd: jt.kd,
                    tau: jt.tau_ff,
                }
            }
        };
        self.deploy.check_command(&policy);
        self.policy = Some(policy);
        let jc = self.deploy.command(&self.q, self.policy.as_ref());
        // Damping and zero torque always go to the drivers as gains (so the last command
        // the robot keeps after we stop is safe); the other phases follow the config.
        let torque_mode = self.cfg.actuation == ActuationMode::Torque
            && !matches!(self.deploy.phase(), Phase::Damping | Phase::ZeroTorque);
        self.build_cmd(&jc, torque_mode);
        self.send();
        self.note_phase();
        Ok(())
    }

    fn safety_latched(&mut self, cause: Option<doggy_contract::SafetyCause>) {
        // The deploy machine commands the motors itself while standing up and holding: the
        // supervisor's damping must win there too (and stays, like any deploy damping,
        // until a restart: a reset of the PD loop does not stand the robot up again).
        if let Some(c) = cause {
            self.deploy.on_fault(Fault::Supervisor(c));
        }
    }

    fn advance(&mut self, dt_ns: u64) -> Result<(), HalError> {
        // The robot's time passes by itself; only the state machine's clock moves.
        self.deploy.advance_ns(dt_ns);
        Ok(())
    }
}

impl Drop for Go2Hal {
    fn drop(&mut self) {
        if !self.connected {
            // Nobody answered: nothing was commanded, nothing to report.
            return;
        }
        self.deploy.request(Request::Damp, &[0.0; NUM_JOINTS]);
        self.note_phase();
        let jc = self.deploy.command(&self.q, None);
        let n = (self.cfg.exit_damping_s.max(0.0) * 500.0).round() as u64;
        let start = Instant::now();
        let sent_before = self.stats.lowcmd_sent;
        let (first, last) = (self.first_tx_ns, self.last_tx_ns);
        for k in 0..n.max(1) {
            self.drain_state();
            self.build_cmd(&jc, false);
            self.send();
            let next = start + Duration::from_micros(2000 * (k + 1));
            if let Some(d) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
        self.stats.exit_damping_sent = self.stats.lowcmd_sent - sent_before;
        self.stats.lowcmd_sent = sent_before;
        self.first_tx_ns = first;
        self.last_tx_ns = last;
        let stats = self.stats();
        self.summaries.put(STATS_SUMMARY, stats);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use doggy_contract::joint_index;

    #[test]
    fn commands_land_on_the_sdk_motor_of_the_same_name() {
        let to_sdk = contract_to_sdk();
        let mut jc = JointCmd::default();
        for j in 0..NUM_JOINTS {
            jc.tau[j] = j as f32 + 1.0;
        }
        let zero = [0.0; NUM_JOINTS];
        let now = MeasuredJoints {
            q: &zero,
            dq: &zero,
            torque_limit: &[30.0; NUM_JOINTS],
        };
        let mut cmd = LowCmd::new();
        fill_motor_cmds(&mut cmd, &jc, true, &now, &to_sdk);
        // SDK motor 0 is FR_hip, 3 is FL_hip, 11 is RL_calf.
        assert_eq!(
            cmd.motor_cmd[0].tau,
            joint_index("FR_hip").unwrap() as f32 + 1.0
        );
        assert_eq!(
            cmd.motor_cmd[3].tau,
            joint_index("FL_hip").unwrap() as f32 + 1.0
        );
        assert_eq!(
            cmd.motor_cmd[11].tau,
            joint_index("RL_calf").unwrap() as f32 + 1.0
        );
        for m in &cmd.motor_cmd[..12] {
            assert_eq!(
                (m.mode, m.q, m.dq, m.kp, m.kd),
                (1, POS_STOP_F, VEL_STOP_F, 0.0, 0.0)
            );
        }
        for m in &cmd.motor_cmd[12..] {
            assert_eq!(*m, MotorCmd::stopped());
        }
    }

    #[test]
    fn torque_mode_evaluates_the_law_and_clamps_setpoint_mode_passes_gains() {
        let to_sdk = contract_to_sdk();
        let mut jc = JointCmd::default();
        jc.q = [1.0; NUM_JOINTS];
        jc.kp = [10.0; NUM_JOINTS];
        jc.kd = [0.0; NUM_JOINTS];
        jc.kd[1] = 2.0;
        let q = [0.5; NUM_JOINTS];
        let mut dq = [0.0; NUM_JOINTS];
        dq[1] = 1.0;
        let mut lim = [30.0; NUM_JOINTS];
        lim[2] = 3.0;
        let now = MeasuredJoints {
            q: &q,
            dq: &dq,
            torque_limit: &lim,
        };
        let mut cmd = LowCmd::new();
        fill_motor_cmds(&mut cmd, &jc, true, &now, &to_sdk);
        assert_eq!(cmd.motor_cmd[to_sdk[0]].tau, 5.0);
        assert_eq!(cmd.motor_cmd[to_sdk[1]].tau, 5.0 - 2.0);
        assert_eq!(cmd.motor_cmd[to_sdk[2]].tau, 3.0, "clamped");
        fill_motor_cmds(&mut cmd, &jc, false, &now, &to_sdk);
        let m = cmd.motor_cmd[to_sdk[1]];
        assert_eq!((m.q, m.dq, m.kp, m.kd, m.tau), (1.0, 0.0, 10.0, 2.0, 0.0));
        assert_eq!(
            cmd.motor_cmd[to_sdk[0]].dq, VEL_STOP_F,
            "kd 0: no velocity target"
        );
        jc.tau[4] = f32::NAN;
        fill_motor_cmds(&mut cmd, &jc, true, &now, &to_sdk);
        assert_eq!(
            cmd.motor_cmd[to_sdk[4]].tau, 0.0,
            "NaN never reaches a motor"
        );
    }

    #[test]
    fn setpoint_mode_sends_no_bad_gain_no_nan_and_no_feed_forward_beyond_the_limit() {
        let to_sdk = contract_to_sdk();
        let mut jc = JointCmd {
            q: [1.0; NUM_JOINTS],
            kp: [10.0; NUM_JOINTS],
            kd: [1.0; NUM_JOINTS],
            ..JointCmd::default()
        };
        jc.kp[0] = -5.0;
        jc.q[1] = f32::NAN;
        jc.kd[2] = f32::INFINITY;
        jc.tau[3] = 1e30;
        jc.tau[4] = f32::NAN;
        let (q, dq, lim) = ([0.5; NUM_JOINTS], [0.0; NUM_JOINTS], [20.0; NUM_JOINTS]);
        let now = MeasuredJoints {
            q: &q,
            dq: &dq,
            torque_limit: &lim,
        };
        let mut cmd = LowCmd::new();
        fill_motor_cmds(&mut cmd, &jc, false, &now, &to_sdk);
        let m = |j: usize| cmd.motor_cmd[to_sdk[j]];
        assert_eq!((m(0).kp, m(0).q), (0.0, POS_STOP_F), "negative kp dropped");
        assert_eq!(
            (m(1).kp, m(1).q),
            (0.0, POS_STOP_F),
            "NaN target: no position loop"
        );
        assert_eq!((m(2).kd, m(2).dq), (0.0, VEL_STOP_F), "infinite kd dropped");
        assert_eq!(m(3).tau, 20.0, "feed-forward clamped to the limit");
        assert_eq!(m(4).tau, 0.0);
        assert_eq!(
            (m(5).q, m(5).kp, m(5).kd),
            (1.0, 10.0, 1.0),
            "good joints pass"
        );
    }
}
