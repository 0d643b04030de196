//! Heap allocations per policy step after warm-up, counted by a global allocator.
//!
//! The observation builder, the action mapping and the input tensors (reused in place)
//! allocate nothing. tract's `SimpleState::run` allocates each node's output tensor every
//! run; this test measures that count, requires it to be constant (no growth, no leak), and
//! prints it.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::*;
use doggy_contract::{Command, LowState};
use doggy_policy::{Inputs, ObservationBuilder, Policy, PolicySpec};

struct Counting;

thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    let _ = ON.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards to the system allocator; the bookkeeping touches only const-initialised
// thread-locals, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations (alloc, alloc_zeroed, realloc; frees not counted) made by `f`.
fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    COUNT.with(|c| c.set(0));
    ON.with(|on| on.set(true));
    let r = f();
    ON.with(|on| on.set(false));
    (r, COUNT.with(|c| c.get()))
}

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = counted(|| vec![1u8; 64]);
    assert_eq!(v.len(), 64);
    assert!(n >= 1);
}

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
            "{name}: {} heap allocations per policy step after warm-up (tract run)",
            a as f64 / 100.0
        );
        assert_eq!(a, b, "{name}: allocation count must not grow");
        assert_eq!(a % 100, 0, "{name}: the same count every step");
    }
}
