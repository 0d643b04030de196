//! The Go2 HAL's PD-tick calls (read_state, apply, advance) allocate nothing on the Rust
//! side once connected. (Cyclone's own C allocations inside dds_write/dds_take go to libc's
//! malloc and are not counted here.)
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use doggy_alloc_count::{counted, CountingAllocator};
use doggy_contract::LowState as ContractState;
use doggy_go2::dds::{DdsConfig, Participant};
use doggy_go2::deploy::Phase;
use doggy_go2::hal::TOPIC_LOWSTATE;
use doggy_go2::wire::LowState;
use doggy_go2::{Go2Config, Go2Hal, StatsSink};
use doggy_hal::{Actuation, RobotHal};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn pd_tick_does_not_allocate() {
    let domain = 44;
    let dds = DdsConfig {
        domain,
        interface: "lo".into(),
    };
    let robot = Participant::new(&dds).unwrap();
    let out = robot.writer::<LowState>(TOPIC_LOWSTATE).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let robot_thread = std::thread::spawn(move || {
        let mut s = LowState::new();
        while !flag.load(Ordering::Relaxed) {
            s.tick += 2;
            s.motor_state[0].q = 0.1;
            s.seal();
            out.write(&s).unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
    });
    let cfg = Go2Config {
        network_interface: "lo".into(),
        domain,
        auto: true,
        connect_timeout_s: 10.0,
        state_timeout_ms: 5_000,
        exit_damping_s: 0.0,
        ..Go2Config::default()
    };
    let mut hal = Go2Hal::connect(&cfg, false, StatsSink::default()).unwrap();
    let mut st = ContractState::default();
    let tau = [0.5f32; 12];
    // Warm up: first samples, phase changes.
    for _ in 0..10 {
        hal.read_state(&mut st).unwrap();
        hal.apply(Actuation::Torque(&tau)).unwrap();
        hal.advance(2_000_000).unwrap();
    }
    let ((), allocations) = counted(|| {
        for _ in 0..1500 {
            hal.read_state(&mut st).unwrap();
            hal.apply(Actuation::Torque(&tau)).unwrap();
            hal.advance(2_000_000).unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
    });
    // Through stand-up (2 s) into hold, and into the policy after 1 s of hold.
    assert_eq!(hal.phase(), Phase::Policy);
    assert_eq!(allocations, 0);
    let stats = hal.stats();
    assert!(
        stats.lowstate_received > 100 && stats.lowcmd_sent >= 1510,
        "{stats:?}"
    );
    drop(hal);
    stop.store(true, Ordering::Relaxed);
    robot_thread.join().unwrap();
}
