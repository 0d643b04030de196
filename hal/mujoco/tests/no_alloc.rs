//! The PD tick (read_state, apply, advance) and snapshot reads allocate nothing once running.
#![allow(clippy::needless_range_loop)] // index-parallel joint arrays read clearer
use doggy_alloc_count::{counted, CountingAllocator};
use doggy_contract::{GroundTruth, JointTargets, LowState};
use doggy_hal::{Actuation, RobotHal};
use doggy_mujoco::{MujocoBackend, MujocoConfig, Snapshot, DEFAULT_STAND_POSE};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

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
        let ((), allocations) = counted(|| {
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
        });
        assert_eq!(allocations, 0, "{scenario}: allocations in the PD tick");
        assert!(snap.seq > 2000 && (snap.time - sim.sim_time()).abs() < 1e-12);
    }
}
