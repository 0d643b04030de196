//! The HAL conformance suite (`doggy-hal-conformance`) against the Go2 HAL, live, over DDS on
//! `lo`, with the emulator (`doggy-rt go2-sim`'s loop) playing the robot in this process.
//! What "reached the motors" is read from `rt/lowcmd` by a third participant, as the robot
//! receives it (SDK motor order, mapped back by name). A frozen state stream is the
//! emulator's `--freeze-after`. Rigs run one at a time (each is a 500 Hz robot plus a HAL).

use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use doggy_contract::LowState;
use doggy_go2::dds::{DdsConfig, Participant, Reader};
use doggy_go2::deploy::Phase;
use doggy_go2::joints::contract_to_sdk;
use doggy_go2::wire::LowCmd;
use doggy_go2::{Go2Config, Go2Hal};
use doggy_go2_sim::{run_sim_with, Go2SimOptions};
use doggy_hal::{Actuation, RobotHal};
use doggy_hal_conformance::{Motors, Rig, PERIOD_NS};
use doggy_sched::StopFlag;

fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// DDS domains 60–79 belong to this file.
fn domain() -> u32 {
    static NEXT: AtomicU32 = AtomicU32::new(60);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

struct Go2Rig {
    hal: Option<Go2Hal>,
    lowcmd: Reader<LowCmd>,
    newest: Option<LowCmd>,
    stop: StopFlag,
    freeze: StopFlag,
    sim: Option<JoinHandle<()>>,
    _monitor: Participant,
    _serial: MutexGuard<'static, ()>,
}

impl Go2Rig {
    fn new() -> Self {
        let serial = serial();
        let d = domain();
        let (stop, freeze) = (StopFlag::new(), StopFlag::new());
        let args = Go2SimOptions {
            domain: d,
            ..Go2SimOptions::default()
        };
        let (s, f) = (stop.clone(), freeze.clone());
        let sim = std::thread::spawn(move || {
            run_sim_with(&args, &doggy_mujoco::MujocoConfig::default(), &s, &f).expect("emulator");
        });
        let monitor = Participant::new(&DdsConfig {
            domain: d,
            interface: "lo".into(),
        })
        .unwrap();
        let lowcmd = monitor.reader::<LowCmd>("rt/lowcmd", 16).unwrap();
        let cfg = Go2Config {
            network_interface: "lo".into(),
            domain: d,
            auto: true,
            auto_policy_after_s: 0.2,
            connect_timeout_s: 30.0,
            exit_damping_s: 0.3,
            ..Go2Config::default()
        };
        let hal =
            Go2Hal::connect(&cfg, true, doggy_observe::Summaries::default()).expect("connect");
        Go2Rig {
            hal: Some(hal),
            lowcmd,
            newest: None,
            stop,
            freeze,
            sim: Some(sim),
            _monitor: monitor,
            _serial: serial,
        }
    }

    fn go2(&mut self) -> &mut Go2Hal {
        self.hal.as_mut().expect("the HAL was dropped")
    }

    /// The newest LowCmd the robot side of `rt/lowcmd` has seen, after `sent` were written.
    fn drain(&mut self) {
        let mut c = LowCmd::new();
        while self.lowcmd.take(&mut c).unwrap() {
            if c.crc_ok() {
                self.newest = Some(c);
            }
        }
    }
}

fn motors(c: &LowCmd) -> Motors {
    let to_sdk = contract_to_sdk();
    let mut m = Motors::default();
    for (j, &k) in to_sdk.iter().enumerate() {
        let mc = &c.motor_cmd[k];
        m.tau[j] = mc.tau;
        m.kp[j] = mc.kp;
        m.kd[j] = mc.kd;
    }
    m
}

impl Rig for Go2Rig {
    fn hal(&mut self) -> &mut dyn RobotHal {
        self.go2()
    }
    fn pass(&mut self, ns: u64) {
        // A robot's time passes by itself; the HAL's machine clock is moved like the PD does.
        let end = Instant::now() + Duration::from_nanos(ns);
        let mut k = 0;
        while Instant::now() < end || k == 0 {
            self.go2().advance(PERIOD_NS).unwrap();
            std::thread::sleep(Duration::from_nanos(PERIOD_NS));
            k += 1;
        }
    }
    fn freeze_state(&mut self) {
        self.freeze.raise();
        // Samples already on their way still arrive: let them, then the stream is silent.
        std::thread::sleep(Duration::from_millis(20));
    }
    fn activate(&mut self) {
        // Auto: stand up (2 s), hold (0.2 s), then the policy phase follows commands.
        let t0 = Instant::now();
        let mut s = LowState::default();
        while self.go2().phase() != Phase::Policy {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "never reached the policy phase"
            );
            self.go2().read_state(&mut s).unwrap();
            self.go2().apply(Actuation::Torque(&[0.0; 12])).unwrap();
            self.pass(PERIOD_NS);
        }
    }
    fn motors(&mut self) -> Option<Motors> {
        // The command written last must have arrived: wait for the newest sequence number.
        let want = self.go2().stats().lowcmd_sent;
        let t0 = Instant::now();
        loop {
            self.drain();
            let got = self.newest.map_or(0, |c| u64::from(c.reserve));
            if got >= want || t0.elapsed() > Duration::from_secs(2) {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        self.newest.as_ref().map(motors)
    }
    fn drop_hal(&mut self) -> Result<Motors, &'static str> {
        drop(self.hal.take());
        std::thread::sleep(Duration::from_millis(100));
        self.drain();
        self.newest.as_ref().map(motors).ok_or("no LowCmd arrived")
    }
}

impl Drop for Go2Rig {
    fn drop(&mut self) {
        drop(self.hal.take());
        self.stop.raise();
        if let Some(t) = self.sim.take() {
            let _ = t.join();
        }
    }
}

fn rig() -> Box<dyn Rig> {
    Box::new(Go2Rig::new())
}

doggy_hal_conformance::conformance_tests!(rig());
