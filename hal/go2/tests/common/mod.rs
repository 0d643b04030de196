//! A robot for the HAL tests: a thread that publishes sealed `rt/lowstate` samples every 2 ms
//! on `lo`, and the dry-run `--auto` config that talks to it.
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use doggy_go2::dds::{DdsConfig, Participant};
use doggy_go2::hal::TOPIC_LOWSTATE;
use doggy_go2::wire::LowState;
use doggy_go2::Go2Config;

/// The robot's side of DDS domain `domain`; stops (and joins) on drop.
pub struct FakeRobot {
    /// The robot's participant, for readers of what the HAL writes (not every test reads).
    #[allow(dead_code)]
    pub participant: Participant,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeRobot {
    /// Publish `state` (its tick advanced by 2 ms each time) until dropped.
    pub fn start(domain: u32, mut state: LowState) -> FakeRobot {
        let dds = DdsConfig {
            domain,
            interface: "lo".into(),
        };
        let participant = Participant::new(&dds).unwrap();
        let out = participant.writer::<LowState>(TOPIC_LOWSTATE).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            while !flag.load(Ordering::Relaxed) {
                state.tick += 2;
                state.seal();
                out.write(&state).unwrap();
                std::thread::sleep(Duration::from_millis(2));
            }
        });
        FakeRobot {
            participant,
            stop,
            thread: Some(thread),
        }
    }

    /// A dry-run, `--auto` HAL config for this robot (which has no motion switcher: the dry
    /// run's check gives up after 0.2 s and says so).
    pub fn config(domain: u32) -> Go2Config {
        Go2Config {
            network_interface: "lo".into(),
            domain,
            auto: true,
            connect_timeout_s: 10.0,
            exit_damping_s: 0.0,
            sport_mode: doggy_go2::motion_switcher::SportModeConfig {
                call_timeout_s: 0.2,
                ..Default::default()
            },
            ..Go2Config::default()
        }
    }
}

impl Drop for FakeRobot {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
