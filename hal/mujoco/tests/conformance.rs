//! The HAL conformance suite (`doggy-hal-conformance`) against the MuJoCo backend: robot time
//! is simulated time, a frozen state stream is a paused simulator.

use doggy_hal::RobotHal;
use doggy_hal_conformance::{Motors, Rig, PERIOD_NS};
use doggy_mujoco::{MujocoBackend, MujocoConfig};

struct MujocoRig(MujocoBackend);

impl Rig for MujocoRig {
    fn hal(&mut self) -> &mut dyn RobotHal {
        &mut self.0
    }
    fn pass(&mut self, ns: u64) {
        for _ in 0..ns.div_ceil(PERIOD_NS) {
            self.0.advance(PERIOD_NS).expect("advance");
        }
    }
    fn freeze_state(&mut self) {
        self.0.set_paused(true);
    }
    fn motors(&mut self) -> Option<Motors> {
        let d = self.0.motor_drive();
        Some(Motors {
            tau: d.tau.map(|v| v as f32),
            kp: d.kp.map(|v| v as f32),
            kd: d.kd.map(|v| v as f32),
        })
    }
    fn drop_hal(&mut self) -> Result<Motors, &'static str> {
        Err("a simulator's motors end with its HAL: nothing is left to command")
    }
}

fn rig() -> Box<dyn Rig> {
    Box::new(MujocoRig(
        MujocoBackend::open(&MujocoConfig::default(), 3).expect("built-in model"),
    ))
}

doggy_hal_conformance::conformance_tests!(rig());
