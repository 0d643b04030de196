//! Frames per second of RGB + depth 640×480 rendering of the Go2 camera (llvmpipe when there
//! is no GPU), including the conversion to BGR8 / u16 mm into a CameraFrame.
//!
//! `cargo run --release -p doggy-mujoco-render --example render_bench [-- FRAMES]`

use std::time::Instant;

use doggy_hal::{Actuation, CameraHal, RobotHal};
use doggy_mujoco::{MujocoBackend, MujocoConfig};
use doggy_mujoco_render::{CameraConfig, SimCamera};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(300);
    let mut sim = MujocoBackend::open(&MujocoConfig::default(), 1)?;
    let mut cam = SimCamera::for_backend(&sim, &CameraConfig::default(), 1)?;
    let mut frame = doggy_mujoco_render::new_boxed_frame();
    let t = Instant::now();
    cam.capture(&mut frame)?; // warm-up: creates the GL context
    println!(
        "first frame (EGL + MuJoCo GL context creation): {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
    let mut render_s = 0.0;
    let mut parts = [0u64; 4];
    let t0 = Instant::now();
    for _ in 0..frames {
        sim.apply(Actuation::Torque(&[0.0; 12]))?;
        sim.advance(2_000_000)?;
        let t = Instant::now();
        cam.capture(&mut frame)?;
        render_s += t.elapsed().as_secs_f64();
        let tm = cam.renderer().last_timings();
        for (p, v) in
            parts
                .iter_mut()
                .zip([tm.scene_ns, tm.render_ns, tm.readout_ns, tm.convert_ns])
        {
            *p += v;
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    println!(
        "{frames} frames 640x480 RGB+depth: {:.1} frames/s ({:.2} ms/frame render+readout+convert; \
         {:.1} s wall incl. physics)",
        frames as f64 / render_s,
        1e3 * render_s / frames as f64,
        wall
    );
    let ms = |v: u64| v as f64 / frames as f64 / 1e6;
    println!(
        "per frame: scene {:.2} ms, mjr_render {:.2} ms, readout {:.2} ms, convert {:.2} ms",
        ms(parts[0]),
        ms(parts[1]),
        ms(parts[2]),
        ms(parts[3])
    );
    Ok(())
}
