//! Physics throughput of the MuJoCo backend: PD ticks (one 2 ms mj_step each, with the catch
//! physics and the scenario) per wall-clock second and the real-time factor.
//!
//! `cargo run --release -p doggy-mujoco --example physics_bench [-- SECONDS_OF_SIM] [swing]`
#![allow(clippy::needless_range_loop)] // index-parallel joint arrays read clearer
use std::time::Instant;

use doggy_contract::{JointTargets, LowState};
use doggy_hal::{Actuation, RobotHal};
use doggy_mujoco::{MujocoBackend, MujocoConfig, DEFAULT_STAND_POSE};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let sim_s: f64 = match args.next() {
        Some(a) => a.parse().map_err(|e| format!("SECONDS_OF_SIM: {e}"))?,
        None => 20.0,
    };
    let scenario = args.next().unwrap_or_else(|| "hanging".into());
    let cfg = MujocoConfig {
        scenario,
        ..MujocoConfig::default()
    };
    let mut sim = MujocoBackend::open(&cfg, 1)?;
    let mut t = JointTargets::default();
    for i in 0..12 {
        t.q[i] = DEFAULT_STAND_POSE[i] as f32;
        t.kp[i] = 35.0;
        t.kd[i] = 0.6;
    }
    let ticks = (sim_s / 0.002).round() as u64;
    let mut s = LowState::default();
    let start = Instant::now();
    for _ in 0..ticks {
        sim.read_state(&mut s)?;
        sim.apply(Actuation::PdSetpoints(&t))?;
        sim.advance(2_000_000)?;
    }
    let wall = start.elapsed().as_secs_f64();
    let (p, _) = sim.base_pose();
    println!(
        "scenario {}: {ticks} steps ({:.1} s sim) in {wall:.3} s wall: {:.0} mj_step/s, real-time factor {:.1}x, base z {:.3} m",
        cfg.scenario,
        sim.sim_time(),
        ticks as f64 / wall,
        sim.sim_time() / wall,
        p[2]
    );
    Ok(())
}
