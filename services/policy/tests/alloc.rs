//! Heap allocator calls (allocations and frees) per policy step after warm-up.
//!
//! The observation builder, the action mapping and the input tensors (reused in place)
//! allocate nothing. tract's `SimpleState::run` allocates each node's output tensor every
//! run; this test measures that count, requires it to be constant (no growth, no leak), and
//! prints it.

mod common;

use common::*;
use doggy_alloc_count::{counted, CountingAllocator};
use doggy_contract::{Command, LowState};
use doggy_policy::{Inputs, ObservationBuilder, Policy, PolicySpec};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn observation_building_allocates_nothing() {
    let spec = PolicySpec::load(shipped("doggybot_gru.toml")).unwrap();
    let resolved = spec.resolve().unwrap();
    let mut b = ObservationBuilder::new(&resolved, 100.0, 0.25);
    let mut obs = vec![0.0; b.len()];
    let s = LowState::default();
    let c = Command::default();
    let inputs = Inputs {
        state: &s,
        target: None,
        command: &c,
        now_ns: 0,
    };
    b.build(&inputs, &mut obs);
    let ((), n) = counted(|| {
        for _ in 0..1000 {
            b.build(&inputs, &mut obs);
        }
    });
    assert_eq!(n, 0, "1000 observations allocated {n} times");
}

fn per_step(name: &str) -> (u64, u64) {
    let mut p = Policy::load(shipped(&format!("{name}.toml"))).unwrap();
    let mut s = LowState::default();
    let c = Command::default();
    let mut run = |p: &mut Policy, k: usize| {
        s.imu.gyro[0] = (k as f32 * 0.1).sin();
        let out = p.step(&Inputs {
            state: &s,
            target: None,
            command: &c,
            now_ns: 0,
        });
        assert!(out.ok);
    };
    for k in 0..50 {
        run(&mut p, k);
    }
    let ((), a) = counted(|| {
        for k in 0..100 {
            run(&mut p, k);
        }
    });
    let ((), b) = counted(|| {
        for k in 0..100 {
            run(&mut p, k);
        }
    });
    assert_eq!(p.model().input_reallocations(), 0, "input tensors reused");
    (a, b)
}

#[test]
fn model_step_allocations_are_counted_and_constant() {
    for name in ["doggybot_mlp", "doggybot_gru", "doggybot_transformer"] {
        let (a, b) = per_step(name);
        println!(
            "{name}: {} allocator calls (allocations + frees) per policy step after warm-up (tract run)",
            a as f64 / 100.0
        );
        assert_eq!(a, b, "{name}: allocation count must not grow");
        assert_eq!(a % 100, 0, "{name}: the same count every step");
    }
}
