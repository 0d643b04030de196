//! The detector and pipeline on synthetic frames with exactly known geometry.

mod common;

use common::*;
use doggy_perception::detector::Detector;
use doggy_perception::{DepthStatistic, PerceptionConfig, Pipeline};

const T0: u64 = 1_000_000_000;
const DT: u64 = 33_333_333;

fn pipeline(cfg: &PerceptionConfig) -> Pipeline {
    Pipeline::new(cfg).unwrap()
}

#[test]
fn known_point_comes_back_in_the_gripper_frame() {
    for g in [
        [1.0, 0.0, 0.0],
        [0.8, 0.25, 0.1],
        [2.5, -0.4, -0.1],
        [0.3, 0.0, -0.05],
    ] {
        let mut f = blank(GREY, 4.0);
        let c = optical(g);
        assert!(paint_ball(&mut f, c, BALL_RADIUS, GREEN, 0) > 10);
        f.header.capture_ns = T0;
        let mut p = pipeline(&PerceptionConfig::default());
        let out = p.process(&f, T0 + 50_000_000);
        assert!(out.detected(), "{g:?}: {out:?}");
        let err = dist(out.position, g);
        println!("ball at {g:?} → {:?}, error {:.4} m", out.position, err);
        // Depth quantisation (1 mm) and the pixel grid are the only errors left.
        assert!(err < 0.006 + 0.004 * g[0], "{g:?}: error {err}");
        assert!(out.confidence > 0.9);
    }
}

#[test]
fn median_depth_with_background_leaking_into_the_contour() {
    // Motion blur: the green smear is 3× the ball's width, the depth shows the ball only
    // where it is; the rest of the contour sees the wall 1.5 m behind.
    let g = [1.0, 0.0, 0.0];
    let c = optical(g);
    let mut near = PerceptionConfig::default();
    near.depth_statistic = DepthStatistic::NearHalfMedian;
    let mut plain = near.clone();
    plain.depth_statistic = DepthStatistic::Median;

    let mut f = blank(GREY, c[2] + 1.5);
    let ball_px = paint_ball(&mut f, c, BALL_RADIUS, GREEN, 16);
    let mut det = Detector::new(&near).unwrap();
    let blob = det.detect(&f, None).unwrap().unwrap();
    let leak = 1.0 - ball_px as f64 / blob.valid_depth_px as f64;
    println!(
        "{} px of ball depth, {} valid px in the contour ({:.0} % background)",
        ball_px,
        blob.valid_depth_px,
        leak * 100.0
    );
    assert!(leak > 0.5 && leak < 0.75, "leak {leak}");
    let surface = blob.surface_depth_m.unwrap();
    assert!(
        (surface - (c[2] - 0.8 * BALL_RADIUS)).abs() < 0.01,
        "near-half median {surface} vs ball front {}",
        c[2] - BALL_RADIUS
    );
    let mut det = Detector::new(&plain).unwrap();
    let blob = det.detect(&f, None).unwrap().unwrap();
    assert!(
        blob.surface_depth_m.unwrap() > c[2] + 1.0,
        "the plain median is on the wall here"
    );

    // End to end, the near-half median keeps the target on the ball.
    f.header.capture_ns = T0;
    let out = pipeline(&near).process(&f, T0);
    assert!(out.detected());
    // The smear moves the centroid right (−y in the gripper frame), not the depth.
    assert!((out.position[0] - g[0]).abs() < 0.02, "{:?}", out.position);
}

#[test]
fn hue_wraps_around_for_red() {
    let c = optical([1.0, 0.0, 0.0]);
    let mut red = PerceptionConfig::default();
    red.hsv_ranges = vec![[[170, 120, 80], [8, 255, 255]]];
    let mut red_low_only = red.clone();
    red_low_only.hsv_ranges = vec![[[0, 120, 80], [8, 255, 255]]];
    let mut red_two_ranges = red.clone();
    red_two_ranges.hsv_ranges = vec![
        [[0, 120, 80], [8, 255, 255]],
        [[170, 120, 80], [180, 255, 255]],
    ];

    // Hue 2 (4°, orange-red) and hue 175 (350°, crimson), BGR.
    let low_red = [10, 25, 230];
    let high_red = [70, 15, 230];
    for (name, colour, wrap, low_only) in [
        ("low", low_red, true, true),
        ("high", high_red, true, false),
    ] {
        let mut f = blank(GREY, 4.0);
        paint_ball(&mut f, c, BALL_RADIUS, colour, 0);
        let found = |cfg: &PerceptionConfig| {
            Detector::new(cfg)
                .unwrap()
                .detect(&f, None)
                .unwrap()
                .is_some()
        };
        assert_eq!(found(&red), wrap, "{name} red, wrapping range");
        assert_eq!(found(&red_two_ranges), wrap, "{name} red, two ranges");
        assert_eq!(found(&red_low_only), low_only, "{name} red, low range only");
        assert!(
            !found(&PerceptionConfig::default()),
            "{name} red is not green"
        );
    }
    // And green is not red.
    let mut f = blank(GREY, 4.0);
    paint_ball(&mut f, c, BALL_RADIUS, GREEN, 0);
    assert!(Detector::new(&red)
        .unwrap()
        .detect(&f, None)
        .unwrap()
        .is_none());
}

#[test]
fn degenerate_frames_are_not_detected_and_do_not_crash() {
    let mut p = pipeline(&PerceptionConfig::default());
    let mut frames = Vec::new();
    frames.push(("all black", blank([0, 0, 0], 0.0)));
    frames.push(("all saturated", blank([255, 255, 255], 65.535)));
    frames.push(("all green, everywhere", blank(GREEN, 1.0)));
    let mut f = blank(GREY, 0.0);
    paint_ball(&mut f, optical([1.0, 0.0, 0.0]), BALL_RADIUS, GREEN, 0);
    f.depth.fill(0);
    frames.push(("ball without depth", f));
    let mut f = blank(GREY, 2.0);
    paint_ball(&mut f, optical([1.0, 0.0, 0.0]), BALL_RADIUS, GREEN, 0);
    f.depth.fill(u16::MAX);
    frames.push(("ball with saturated depth", f));
    // Salt-and-pepper green: thousands of tiny contours.
    let mut f = blank(GREY, 2.0);
    let mut x: u32 = 12345;
    for px in f.bgr.chunks_exact_mut(3) {
        x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        if x >> 28 == 0 {
            px.copy_from_slice(&GREEN);
        }
    }
    frames.push(("green noise", f));
    let mut bad = Vec::new();
    for (what, change) in [
        ("zero width", 0usize),
        ("too wide", 1),
        ("NaN focal length", 2),
        ("zero depth scale", 3),
        ("negative focal length", 4),
    ] {
        let mut f = blank(GREY, 2.0);
        paint_ball(&mut f, optical([1.0, 0.0, 0.0]), BALL_RADIUS, GREEN, 0);
        match change {
            0 => f.header.width = 0,
            1 => f.header.width = 10_000,
            2 => f.header.fx = f32::NAN,
            3 => f.header.depth_scale = 0.0,
            _ => f.header.fy = -400.0,
        }
        bad.push((what, f));
    }
    frames.extend(bad);
    for (k, (what, f)) in frames.iter_mut().enumerate() {
        f.header.capture_ns = T0 + k as u64 * DT;
        let t = std::time::Instant::now();
        let out = p.process(f, f.header.capture_ns);
        println!("{what}: {:?} in {:?}", out.estimate, t.elapsed());
        assert!(!out.detected(), "{what}: {out:?}");
        assert_eq!(out.position, [0.0; 3]);
        assert_eq!(out.confidence, 0.0);
    }
    assert_eq!(p.stats().errors, 0);
    assert_eq!(p.stats().bad_frames, 5);
}

#[test]
fn a_smaller_frame_is_read_with_its_own_stride() {
    // 320×240 valid pixels in the 640×480 buffer, rows packed at 320.
    let mut f = blank(GREY, 3.0);
    f.header = doggy_contract::CameraHeader::pinhole(320, 240, 58.0);
    f.bgr
        .chunks_exact_mut(3)
        .for_each(|p| p.copy_from_slice(&GREY));
    let g = [1.0, 0.0, 0.0];
    paint_ball(&mut f, optical(g), BALL_RADIUS, GREEN, 0);
    f.header.capture_ns = T0;
    let out = pipeline(&PerceptionConfig::default()).process(&f, T0);
    assert!(out.detected());
    assert!(dist(out.position, g) < 0.02, "{:?}", out.position);
}

#[test]
fn window_search_tracks_a_fast_ball_and_drops_it_when_gone() {
    // 3 m/s towards the robot and sideways; a wall 1 m behind the ball.
    let mut p = pipeline(&PerceptionConfig::default());
    let mut full = pipeline(&PerceptionConfig {
        search_window_px: 0,
        ..PerceptionConfig::default()
    });
    for k in 0..12u64 {
        let t = k as f64 * DT as f64 * 1e-9;
        let g = [2.2 - 2.6 * t, -0.3 + 1.5 * t, 0.05];
        let mut f = blank(GREY, 4.0);
        paint_ball(&mut f, optical(g), BALL_RADIUS, GREEN, 0);
        f.header.seq = k + 1;
        f.header.capture_ns = T0 + k * DT;
        let out = p.process(&f, T0 + k * DT);
        let reference = full.process(&f, T0 + k * DT);
        assert!(out.detected(), "frame {k}");
        assert_eq!(
            out.position, reference.position,
            "frame {k}: window ≠ full frame"
        );
        assert!(
            dist(out.position, g) < 0.03,
            "frame {k}: {:?} vs {g:?}",
            out.position
        );
    }
    let s = p.stats();
    assert_eq!(s.windowed, 11, "{s:?}");
    assert_eq!(s.full_frame_retries, 0, "{s:?}");
    // Gone: one predicted frame at most, then not detected — no phantom.
    let mut reported = 0;
    for k in 12..20u64 {
        let mut f = blank(GREY, 4.0);
        f.header.capture_ns = T0 + k * DT;
        reported += u32::from(p.process(&f, T0 + k * DT).detected());
    }
    assert!(
        reported <= 2,
        "{reported} frames reported after the ball left"
    );
}

#[test]
fn a_stale_frame_is_not_used() {
    let mut f = blank(GREY, 4.0);
    paint_ball(&mut f, optical([1.0, 0.0, 0.0]), BALL_RADIUS, GREEN, 0);
    f.header.capture_ns = T0;
    let mut p = pipeline(&PerceptionConfig::default());
    assert!(!p.process(&f, T0 + 400_000_000).detected());
    assert_eq!(p.stats().stale_frames, 1);
}

#[test]
fn a_ball_outside_the_predicted_window_is_searched_again_on_the_whole_frame() {
    // The ball jumps sideways against the track's prediction every frame (0.2 m ≈ 60 px):
    // the window around the prediction misses it or cuts it, and the full-frame retry must
    // give exactly the full-frame answer.
    let mut p = pipeline(&PerceptionConfig::default());
    let mut full = pipeline(&PerceptionConfig {
        search_window_px: 0,
        ..PerceptionConfig::default()
    });
    for k in 0..6u64 {
        let g = [1.0, if k % 2 == 0 { -0.1 } else { 0.1 }, 0.0];
        let mut f = blank(GREY, 4.0);
        paint_ball(&mut f, optical(g), BALL_RADIUS, GREEN, 0);
        f.header.capture_ns = T0 + k * DT;
        let out = p.process(&f, T0 + k * DT);
        assert_eq!(out.position, full.process(&f, T0 + k * DT).position);
        assert!(dist(out.position, g) < 0.02, "frame {k}");
    }
    let s = p.stats();
    assert!(s.windowed == 5 && s.full_frame_retries >= 4, "{s:?}");
}
