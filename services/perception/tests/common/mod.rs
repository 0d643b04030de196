//! Synthetic RGB-D frames: exact ray–sphere renders of a ball over a flat background.
#![allow(dead_code)]

use doggy_contract::CameraFrame;

pub const BALL_RADIUS: f64 = 0.02;
/// The paper's green as the sim renders it (rgba 0.1 0.9 0.1), BGR.
pub const GREEN: [u8; 3] = [25, 230, 25];
pub const GREY: [u8; 3] = [110, 110, 110];

/// A frame with the sim camera's geometry, filled with `bg` colour at `bg_depth_m`
/// (0: no depth).
pub fn blank(bg: [u8; 3], bg_depth_m: f64) -> Box<CameraFrame> {
    let mut f = doggy_mujoco_render::new_boxed_frame();
    f.header = doggy_contract::CameraHeader::pinhole(640, 480, 58.0);
    f.header.seq = 1;
    for px in f.bgr.chunks_exact_mut(3) {
        px.copy_from_slice(&bg);
    }
    f.depth.fill((bg_depth_m * 1000.0).round() as u16);
    f
}

/// Paints a sphere of `radius` at `centre` (camera optical frame, m) with colour `bgr`,
/// exact per-pixel depth. When `smear_px` > 0 the colour (not the depth) is also smeared
/// that many pixels to the right, as motion blur does. Returns the pixels painted.
pub fn paint_ball(
    f: &mut CameraFrame,
    centre: [f64; 3],
    radius: f64,
    bgr: [u8; 3],
    smear_px: usize,
) -> usize {
    let h = f.header;
    let (fx, fy, cx, cy) = (h.fx as f64, h.fy as f64, h.cx as f64, h.cy as f64);
    let (w, hh) = (h.width as usize, h.height as usize);
    let c2: f64 = centre.iter().map(|x| x * x).sum();
    let mut n = 0;
    for v in 0..hh {
        for u in 0..w {
            let d = [(u as f64 - cx) / fx, (v as f64 - cy) / fy, 1.0];
            let dd: f64 = d.iter().map(|x| x * x).sum();
            let dc: f64 = (0..3).map(|i| d[i] * centre[i]).sum();
            let disc = dc * dc - dd * (c2 - radius * radius);
            if disc < 0.0 {
                continue;
            }
            let t = (dc - disc.sqrt()) / dd;
            let i = v * w + u;
            f.depth[i] = (t * 1000.0).round() as u16;
            for s in 0..=smear_px.min(w - 1 - u) {
                f.bgr[(i + s) * 3..(i + s) * 3 + 3].copy_from_slice(&bgr);
            }
            n += 1;
        }
    }
    n
}

pub fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

/// The optical-frame point that the default camera→gripper transform maps to `g`.
pub fn optical(g: [f64; 3]) -> [f64; 3] {
    doggy_perception::PerceptionConfig::default()
        .camera_to_gripper
        .transform()
        .unwrap()
        .inverse()
        .apply(g)
}
