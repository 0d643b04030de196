//! The policy task on the bus: stand ramp, hand-over, stamps of the inputs.

mod common;

use common::*;
use doggy_bus::{Bus, Traced};
use doggy_contract::{Command, CommandMode, JointTargets, LowState, Target};
use doggy_policy::{PolicySpec, PolicyTask};
use doggy_sched::{Mode, Task, TickContext};

#[test]
fn ramps_holds_hands_over_and_stamps_targets_with_their_inputs() {
    let instance = format!("policytest-{}", std::process::id());
    let text = std::fs::read_to_string(shipped("doggybot_gru.toml"))
        .unwrap()
        .replace("ramp_s = 2.0", "ramp_s = 0.1")
        .replace("hold_s = 1.0", "hold_s = 0.1");
    let mut spec = PolicySpec::parse(&text).unwrap();
    spec.base_dir = shipped("");
    let mut task = PolicyTask::new(&doggy_bus::Ports::open(&instance).unwrap(), &spec).unwrap();
    let bus = Bus::open(&instance).unwrap();
    let mut state_out = bus.publisher::<LowState>().unwrap();
    let mut target_out = bus.publisher::<Target>().unwrap();
    let mut targets_in = bus.subscriber::<JointTargets>().unwrap();
    let period = 20_000_000u64;
    // Executor time starts at 2 s so that stamps in the past stay positive.
    let t0 = 2_000_000_000u64;
    let ctx = |k: u64| TickContext {
        tick: k,
        release_ns: t0 + k * period,
        now_ns: t0 + k * period,
        period_ns: period,
        mode: Mode::Lockstep,
    };
    // No state yet: nothing published.
    task.tick(&ctx(0)).unwrap();
    let mut got = JointTargets::default();
    assert!(!targets_in.latest_into(&mut got).unwrap());

    let mut s = LowState::default();
    s.q = [
        0.0, 1.2, -2.5, 0.0, 1.2, -2.5, 0.0, 1.2, -2.5, 0.0, 1.2, -2.5,
    ];
    for k in 1..=20u64 {
        s.seq = k;
        s.stamp_ns = t0 + k * period - 1_000_000;
        state_out.publish(&s).unwrap();
        let mut t = Target::default();
        t.seq = k;
        t.capture_ns = t0 + k * period - 30_000_000;
        t.publish_ns = t0 + k * period - 10_000_000;
        t.detected = 1;
        t.position = [0.5, 0.0, 0.0];
        target_out.publish(&t).unwrap();
        task.tick(&ctx(k)).unwrap();
        assert!(targets_in.latest_into(&mut got).unwrap(), "tick {k}");
        assert_eq!(got.state_seq, k);
        assert_eq!(got.state_stamp_ns, s.stamp_ns);
        assert_eq!(got.stamp_ns, t0 + k * period);
        assert!(got.q.iter().all(|x| x.is_finite()));
        if k == 1 {
            assert_eq!(got.q, s.q, "the ramp starts at the measured pose");
            assert!(!task.is_learned());
        }
        if k >= 12 {
            // 0.2 s of stand at 50 Hz, then the learned policy.
            assert!(task.is_learned(), "tick {k}");
            assert_eq!(got.target_capture_ns, t.capture_ns);
            assert_eq!(got.target_publish_ns, t.publish_ns);
            assert_eq!(got.kp, [35.0; 12]);
        }
    }
    assert_eq!(task.policy().counters().resets, 1, "reset at hand-over");
    assert_eq!(task.policy().counters().faults, 0);

    // Operator stop: damping; resuming resets the policy.
    let mut command_out = bus.publisher::<Command>().unwrap();
    let mut c = Command::default();
    c.mode = CommandMode::Stop as u8;
    command_out.publish(&c).unwrap();
    task.tick(&ctx(21)).unwrap();
    assert!(targets_in.latest_into(&mut got).unwrap());
    assert_eq!(got.kp, [0.0; 12]);
    assert_eq!(got.kd, [8.0; 12]);
    assert_eq!(got.q, s.q);
    c.mode = CommandMode::Walk as u8;
    command_out.publish(&c).unwrap();
    task.tick(&ctx(22)).unwrap();
    assert!(targets_in.latest_into(&mut got).unwrap());
    assert_eq!(got.kp, [35.0; 12]);
    assert_eq!(task.policy().counters().resets, 2, "reset after the stop");

    let traces = task.traces();
    assert_eq!(traces[0].0, "joint_targets");
    assert_eq!(traces[0].1.sent, 22);
}

#[test]
fn refuses_a_schedule_other_than_the_spec_period() {
    let instance = format!("policytest-period-{}", std::process::id());
    let spec = PolicySpec::load(shipped("doggybot_mlp.toml")).unwrap();
    assert_eq!(spec.period_ns(), 20_000_000);
    let mut task = PolicyTask::new(&doggy_bus::Ports::open(&instance).unwrap(), &spec).unwrap();
    let ctx = TickContext {
        tick: 0,
        release_ns: 0,
        now_ns: 0,
        period_ns: 2_000_000,
        mode: Mode::Lockstep,
    };
    let e = task.tick(&ctx).expect_err("a 500 Hz schedule is refused");
    assert!(e.to_string().contains("20 ms"), "{e}");
}
