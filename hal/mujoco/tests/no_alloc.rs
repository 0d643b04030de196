//! The PD tick (read_state, apply, advance) and snapshot reads allocate nothing once running.
#![allow(clippy::needless_range_loop)] // index-parallel joint arrays read clearer
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use doggy_contract::{GroundTruth, JointTargets, LowState};
use doggy_hal::{Actuation, RobotHal};
use doggy_mujoco::{MujocoBackend, MujocoConfig, Snapshot, DEFAULT_STAND_POSE};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn pd_tick_does_not_allocate() {
    for scenario in ["hanging", "swing"] {
        let cfg = MujocoConfig {
            scenario: scenario.into(),
            ..MujocoConfig::default()
        };
        let mut sim = MujocoBackend::open(&cfg, 9).expect("open");
        let reader = sim.snapshots();
        let mut snap = Snapshot::default();
        reader.read_into(&mut snap);
        let mut t = JointTargets::default();
        for i in 0..12 {
            t.q[i] = DEFAULT_STAND_POSE[i] as f32;
            t.kp[i] = 35.0;
            t.kd[i] = 0.6;
        }
        let mut s = LowState::default();
        let mut gt = GroundTruth::default();
        let tau = [0.5f32; 12];
        sim.place_ball_at_mouth().expect("ball");
        ALLOCS.store(0, Ordering::SeqCst);
        COUNTING.store(true, Ordering::SeqCst);
        for k in 0..2000 {
            sim.read_state(&mut s).expect("read");
            if k % 2 == 0 {
                sim.apply(Actuation::PdSetpoints(&t)).expect("pd");
            } else {
                sim.apply(Actuation::Torque(&tau)).expect("torque");
            }
            sim.advance(2_000_000).expect("advance");
            sim.ground_truth(&mut gt);
            assert!(reader.read_into(&mut snap));
        }
        COUNTING.store(false, Ordering::SeqCst);
        assert_eq!(
            ALLOCS.load(Ordering::SeqCst),
            0,
            "{scenario}: allocations in the PD tick"
        );
        assert!(snap.seq > 2000 && (snap.time - sim.sim_time()).abs() < 1e-12);
    }
}
