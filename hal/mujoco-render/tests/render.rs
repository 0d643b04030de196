//! Rendering against a small hand-written scene (no dependency on the Go2 model).

mod common;

use common::*;
use doggy_mujoco_render::{CameraConfig, RenderError, Renderer};

fn renderer(m: &TestModel) -> Renderer {
    // SAFETY: m.0 is a live model for the duration of the call.
    unsafe { Renderer::from_raw_model(m.0, "depth_camera", &CameraConfig::default()) }.unwrap()
}

#[test]
fn ball_is_where_projection_says_and_depth_is_metric() {
    let m = TestModel::load(SCENE);
    let mut r = renderer(&m);
    let mut frame = new_frame();
    frame.header.seq = 7;
    r.render(&m.qpos0(), 0.0, &mut frame).unwrap();
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("doggy_test_scene.png");
    write_png(&out, &frame);
    println!("frame saved to {}", out.display());
    let h = frame.header;
    assert_eq!((h.width, h.height, h.seq), (640, 480, 7));
    assert_eq!(h.depth_scale, 0.001);

    let (pos, mat) = r.camera_pose();
    let ball = r.body_position("ball").unwrap();
    let (u, v, z) = project(pos, mat, &h, ball);
    println!("ball projects to ({u:.1}, {v:.1}) at z {z:.3} m");
    assert!(
        u > 20.0 && u < 620.0 && v > 20.0 && v < 460.0,
        "ball off screen"
    );

    // Centroid of green pixels.
    let (n, cu, cv) = green_centroid(&frame);
    assert!(n > 50, "only {n} green pixels");
    println!("green centroid ({cu:.1}, {cv:.1}) over {n} px");
    assert!(
        (cu - u).abs() < 2.0 && (cv - v).abs() < 2.0,
        "centroid off the projection"
    );
    // The blob's area matches the ball's projected radius (≈ f·r/z).
    let r_px = h.fy as f64 * 0.04 / z;
    let area = std::f64::consts::PI * r_px * r_px;
    assert!(
        (n as f64 / area - 1.0).abs() < 0.2,
        "area {n} vs predicted {area:.0}"
    );

    // Depth along the ray through the ball centre hits the sphere at |p| − r.
    let dist = {
        let d = [ball[0] - pos[0], ball[1] - pos[1], ball[2] - pos[2]];
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    };
    let expect = (dist - 0.04) * z / dist;
    let px = (v.round() as usize) * 640 + u.round() as usize;
    let got = frame.depth[px] as f64 * 0.001;
    println!(
        "depth at ball centre: {got:.4} m, expected {expect:.4} m, error {:.4} m",
        got - expect
    );
    assert!((got - expect).abs() < 0.01);

    // Depth across the ball: the sphere's front surface along each pixel's ray.
    let mut worst = 0.0f64;
    for dy in -3i32..=3 {
        for dx in -3i32..=3 {
            let (x, y) = (u.round() as i32 + dx, v.round() as i32 + dy);
            let ray = [
                (x as f64 - h.cx as f64) / h.fx as f64,
                (y as f64 - h.cy as f64) / h.fy as f64,
                1.0,
            ];
            // Ball centre in optical coordinates (x right, y down, z forward).
            let c = [
                (u - h.cx as f64) / h.fx as f64 * z,
                (v - h.cy as f64) / h.fy as f64 * z,
                z,
            ];
            // Solve |t·ray − c| = r for the smallest t; depth = t (ray has z = 1).
            let a: f64 = ray.iter().map(|x| x * x).sum();
            let b: f64 = -2.0 * ray.iter().zip(&c).map(|(x, y)| x * y).sum::<f64>();
            let cc: f64 = c.iter().map(|x| x * x).sum::<f64>() - 0.04 * 0.04;
            let disc = b * b - 4.0 * a * cc;
            assert!(disc > 0.0);
            let t = (-b - disc.sqrt()) / (2.0 * a);
            let got = frame.depth[y as usize * 640 + x as usize] as f64 * 0.001;
            worst = worst.max((got - t).abs());
        }
    }
    println!("worst depth error over the ball's 7x7 centre: {worst:.4} m");
    assert!(worst < 0.01);
}

#[test]
fn sky_has_no_depth_and_far_range_is_cut() {
    let m = TestModel::load(SCENE);
    let cfg = CameraConfig {
        max_depth_m: 1.0,
        ..CameraConfig::default()
    };
    // SAFETY: live model.
    let mut r = unsafe { Renderer::from_raw_model(m.0, "depth_camera", &cfg) }.unwrap();
    let mut frame = new_frame();
    r.render(&m.qpos0(), 0.0, &mut frame).unwrap();
    // Top row looks above the horizon: sky, no measurement.
    assert!(frame.depth[..640].iter().all(|d| *d == 0));
    // Everything reported is within the configured range, and something is reported.
    assert!(frame.depth.iter().all(|d| *d <= 1000));
    assert!(frame.depth.iter().any(|d| *d > 0));
}

#[test]
fn moving_the_ball_moves_it_in_the_image() {
    let m = TestModel::load(SCENE);
    let mut r = renderer(&m);
    let mut frame = new_frame();
    let mut q = m.qpos0();
    // Ball free joint: qpos[7..10] is its position (after the base's 7).
    q[7] = 1.2;
    q[8] = -0.25;
    r.render(&q, 1.5, &mut frame).unwrap();
    let (pos, mat) = r.camera_pose();
    let ball = r.body_position("ball").unwrap();
    assert_eq!(ball, [1.2, -0.25, 0.10]);
    let (u, v, _) = project(pos, mat, &frame.header, ball);
    let i = ((v.round() as usize) * 640 + u.round() as usize) * 3;
    assert!(
        is_green(&frame.bgr[i..i + 3]),
        "pixel at the projection is not green"
    );
    assert!(
        u > 320.0,
        "ball on the robot's right must be right of centre"
    );
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let m = TestModel::load(SCENE);
    // SAFETY: live model.
    let e = unsafe { Renderer::from_raw_model(m.0, "nope", &CameraConfig::default()) };
    assert!(matches!(e, Err(RenderError::UnknownCamera(_))));
    let cfg = CameraConfig {
        width: 800,
        ..CameraConfig::default()
    };
    // SAFETY: live model.
    let e = unsafe { Renderer::from_raw_model(m.0, "depth_camera", &cfg) };
    assert!(matches!(e, Err(RenderError::Config(_))));
    // SAFETY: null is rejected before any use.
    let e = unsafe { Renderer::from_raw_model(std::ptr::null(), "depth_camera", &cfg) };
    assert!(e.is_err());

    let mut r = renderer(&m);
    let mut frame = new_frame();
    assert!(matches!(
        r.render(&[0.0; 3], 0.0, &mut frame),
        Err(RenderError::BadState(_))
    ));
    let mut q = m.qpos0();
    q[0] = f64::NAN;
    assert!(matches!(
        r.render(&q, 0.0, &mut frame),
        Err(RenderError::BadState(_))
    ));
    // Still renders fine afterwards.
    r.render(&m.qpos0(), 0.0, &mut frame).unwrap();
}

#[test]
fn renderer_can_move_between_threads_after_rendering() {
    let m = TestModel::load(SCENE);
    let mut r = renderer(&m);
    let q = m.qpos0();
    let mut frame = new_frame();
    r.render(&q, 0.0, &mut frame).unwrap();
    let first = frame.bgr.to_vec();
    let (r, q) = std::thread::spawn(move || {
        let mut frame = new_frame();
        r.render(&q, 0.0, &mut frame).unwrap();
        assert!(frame.bgr[..] == first[..], "same state, same image");
        (r, q)
    })
    .join()
    .unwrap();
    let mut r = r;
    r.render(&q, 0.0, &mut frame).unwrap();
}

#[test]
fn renderer_can_move_to_another_thread_before_first_frame() {
    let m = TestModel::load(SCENE);
    let mut r = renderer(&m);
    drop(m); // the renderer owns its own copy of the model
    let q = {
        let m2 = TestModel::load(SCENE);
        m2.qpos0()
    };
    std::thread::spawn(move || {
        let mut frame = new_frame();
        r.render(&q, 0.0, &mut frame).unwrap();
        assert!(frame.bgr.iter().any(|b| *b != 0));
    })
    .join()
    .unwrap();
}

#[test]
fn floor_depth_matches_ray_plane_intersection() {
    let m = TestModel::load(SCENE);
    let mut r = renderer(&m);
    let mut frame = new_frame();
    r.render(&m.qpos0(), 0.0, &mut frame).unwrap();
    let h = frame.header;
    let (pos, mat) = r.camera_pose();
    let mut checked = 0;
    let mut worst = 0.0f64;
    for u in [20usize, 60, 600, 620] {
        for v in (250..480).step_by(10) {
            // Pixel ray in MuJoCo camera axes (x right, y up, looking along −z), optical z = 1.
            let c = [
                (u as f64 - h.cx as f64) / h.fx as f64,
                -(v as f64 - h.cy as f64) / h.fy as f64,
                -1.0,
            ];
            let dir: Vec<f64> = (0..3)
                .map(|i| (0..3).map(|j| mat[3 * i + j] * c[j]).sum())
                .collect();
            if dir[2] >= -1e-6 {
                continue;
            }
            let t = -pos[2] / dir[2]; // optical-axis depth where the ray meets z = 0
            if t > 4.0 {
                continue; // beyond the 5 m floor's edge at shallow angles
            }
            let got = frame.depth[v * 640 + u] as f64 * 0.001;
            worst = worst.max((got - t).abs());
            checked += 1;
        }
    }
    println!("floor: {checked} pixels, worst depth error {worst:.4} m");
    assert!(checked > 20);
    assert!(worst < 0.01, "worst floor depth error {worst}");
}

#[test]
fn warm_up_creates_the_context_and_renders_the_initial_pose() {
    let m = TestModel::load(SCENE);
    let mut r = renderer(&m);
    assert!(!r.is_warm(), "no GL before the first render");
    let mut warm = new_frame();
    r.warm_up(&mut warm).unwrap();
    assert!(r.is_warm());
    // What the warm-up drew is the model at rest: the same image a first render of qpos0
    // gives, so the first scheduled frame has nothing left to set up.
    let mut first = new_frame();
    r.render(&m.qpos0(), 0.0, &mut first).unwrap();
    assert!(
        green_centroid(&warm).0 > 50,
        "the ball is in the warm-up frame"
    );
    assert_eq!(warm.bgr[..], first.bgr[..]);
    assert_eq!(warm.depth[..], first.depth[..]);
}
