//! The PD loop's safety supervisor wins over the Go2 deploy machine in every phase: while the
//! machine stands the robot up by itself (commands of its own, not the PD loop's), a latched
//! trip still puts the motors into damping at the next command, and it stays there.
mod common;

use std::time::Duration;

use common::FakeRobot;
use doggy_contract::{LowState as ContractState, SafetyCause};
use doggy_go2::deploy::Phase;
use doggy_go2::hal::TOPIC_LOWCMD_DRY_RUN;
use doggy_go2::joints::contract_to_sdk;
use doggy_go2::wire::{LowCmd, LowState};
use doggy_go2::Go2Hal;
use doggy_hal::{Actuation, RobotHal};

/// The newest LowCmd the HAL wrote (dry run topic), waiting up to 2 s for one.
fn newest(reader: &doggy_go2::dds::Reader<LowCmd>) -> LowCmd {
    let mut cmd = LowCmd::new();
    let mut got = false;
    for _ in 0..200 {
        while reader.take(&mut cmd).unwrap() {
            got = true;
        }
        if got {
            return cmd;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    panic!("no LowCmd on {TOPIC_LOWCMD_DRY_RUN}");
}

#[test]
fn a_latched_trip_damps_the_motors_during_stand_up_and_stays() {
    let domain = 45;
    let mut lying = LowState::new();
    lying.imu_state.quaternion = [1.0, 0.0, 0.0, 0.0];
    let robot = FakeRobot::start(domain, lying);
    let cmds = robot
        .participant
        .reader::<LowCmd>(TOPIC_LOWCMD_DRY_RUN, 64)
        .unwrap();
    let cfg = FakeRobot::config(domain);
    let mut hal = Go2Hal::connect(&cfg, false, doggy_observe::Summaries::default()).unwrap();
    let mut st = ContractState::default();
    let idle = [0.0f32; 12];
    let to_sdk = contract_to_sdk();
    let tick = |hal: &mut Go2Hal, st: &mut ContractState, cause: Option<SafetyCause>| {
        hal.read_state(st).unwrap();
        hal.safety_latched(cause);
        hal.apply(Actuation::Torque(&idle)).unwrap();
        hal.advance(2_000_000).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    };
    for _ in 0..50 {
        tick(&mut hal, &mut st, None);
    }
    assert_eq!(hal.phase(), Phase::StandUp, "--auto stands up by itself");
    let c = newest(&cmds);
    // As a torque (torque mode) or as position set-points (pd_setpoints, the default).
    assert!(
        to_sdk
            .iter()
            .any(|&k| c.motor_cmd[k].tau.abs() > 0.1 || c.motor_cmd[k].kp > 0.0),
        "standing up: the deploy machine's own ramp drives the motors: {:?}",
        c.motor_cmd[to_sdk[1]]
    );
    tick(&mut hal, &mut st, Some(SafetyCause::Tilt));
    assert_eq!(hal.phase(), Phase::Damping, "damping at the first command");
    let c = newest(&cmds);
    for &k in &to_sdk {
        let m = c.motor_cmd[k];
        assert_eq!(
            (m.kp, m.kd, m.tau),
            (0.0, cfg.deploy.damping_kd, 0.0),
            "motor {k}"
        );
    }
    // The PD loop's latch cleared (an operator reset): the robot stays damped until a restart.
    for _ in 0..50 {
        tick(&mut hal, &mut st, None);
    }
    assert_eq!(hal.phase(), Phase::Damping);
    let c = newest(&cmds);
    assert!(to_sdk.iter().all(|&k| c.motor_cmd[k].kp == 0.0));
    let stats = hal.stats();
    assert_eq!(
        stats.fault.as_deref(),
        Some("safety supervisor: tilt"),
        "{stats:?}"
    );
    drop(hal);
    drop(robot);
}
