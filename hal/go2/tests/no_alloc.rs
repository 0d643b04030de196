//! The Go2 HAL's PD-tick calls (read_state, apply, advance) allocate nothing on the Rust
//! side once connected. (Cyclone's own C allocations inside dds_write/dds_take go to libc's
//! malloc and are not counted here.)
mod common;

use std::time::Duration;

use common::FakeRobot;
use doggy_alloc_count::{counted, CountingAllocator};
use doggy_contract::LowState as ContractState;
use doggy_go2::deploy::Phase;
use doggy_go2::wire::LowState;
use doggy_go2::Go2Hal;
use doggy_hal::{Actuation, RobotHal};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn pd_tick_does_not_allocate() {
    let domain = 44;
    let mut state = LowState::new();
    state.motor_state[0].q = 0.1;
    let robot = FakeRobot::start(domain, state);
    let cfg = FakeRobot::config(domain);
    let mut hal = Go2Hal::connect(&cfg, false, doggy_observe::Summaries::default()).unwrap();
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
    drop(robot);
}
