//! The task over the bus: frames held until `ready_ns`, the newest ready one used, the
//! target stamped with the frame's capture time.

mod common;

use common::*;
use doggy_bus::Bus;
use doggy_contract::{CameraFrame, Target};
use doggy_perception::{PerceptionConfig, PerceptionTask};
use doggy_sched::{Mode, Task, TickContext};

fn ctx(tick: u64, now_ns: u64) -> TickContext {
    TickContext {
        tick,
        release_ns: now_ns,
        now_ns,
        period_ns: 33_333_333,
        mode: Mode::Lockstep,
    }
}

#[test]
fn frames_in_targets_out() {
    let instance = format!("perception-test-{}", std::process::id());
    let bus = Bus::open(&instance).unwrap();
    let mut frames = bus.publisher::<CameraFrame>().unwrap();
    let mut targets = bus.subscriber::<Target>().unwrap();
    let mut task = PerceptionTask::with_config(
        &doggy_bus::Ports::open(&instance).unwrap(),
        &PerceptionConfig::default(),
    )
    .unwrap();

    let send = |frames: &mut doggy_bus::Publisher<CameraFrame>,
                seq: u64,
                capture: u64,
                g: Option<[f64; 3]>| {
        let mut loan = frames.loan_zeroed().unwrap();
        let f = loan.payload_mut();
        let template = blank(GREY, 4.0);
        f.header = template.header;
        f.bgr.copy_from_slice(&template.bgr);
        f.depth.copy_from_slice(&template.depth);
        if let Some(g) = g {
            paint_ball(f, optical(g), BALL_RADIUS, GREEN, 0);
        }
        f.header.seq = seq;
        f.header.capture_ns = capture;
        f.header.ready_ns = capture + 50_000_000;
        frames.send(loan).unwrap();
    };

    let t0 = 1_000_000_000u64;
    send(&mut frames, 1, t0, Some([1.0, 0.0, 0.0]));
    // Not ready yet: nothing published.
    task.tick(&ctx(0, t0 + 10_000_000)).unwrap();
    assert!(targets.receive().unwrap().is_none());
    // Ready: detected, stamped with the frame.
    task.tick(&ctx(1, t0 + 60_000_000)).unwrap();
    let s = targets.receive().unwrap().expect("a target");
    let t = *s.payload();
    drop(s);
    assert_eq!(t.detected, 1);
    assert_eq!((t.frame_seq, t.capture_ns, t.seq), (1, t0, 1));
    assert_eq!(t.publish_ns, t0 + 60_000_000);
    let p = t.position.map(f64::from);
    assert!(dist(p, [1.0, 0.0, 0.0]) < 0.02, "{p:?}");
    assert_eq!(t.confidence, 1.0);

    // Two frames become ready in the same tick: the newer is used, the older dropped. The
    // ball has left (behind the robot), and a miss 1 s later is no prediction: not detected.
    send(&mut frames, 2, t0 + 1_000_000_000, None);
    send(&mut frames, 3, t0 + 1_033_333_333, None);
    task.tick(&ctx(2, t0 + 1_100_000_000)).unwrap();
    let s = targets.receive().unwrap().expect("a target");
    let t = *s.payload();
    drop(s);
    assert_eq!((t.frame_seq, t.detected, t.confidence), (3, 0, 0.0));
    assert_eq!(t.position, [0.0; 3]);
    assert!(targets.receive().unwrap().is_none());
    assert_eq!(task.frame_counts(), (2, 1));
    assert_eq!(task.stats().frames, 2);
}

#[test]
fn bad_config_is_rejected_at_construction() {
    let mut cfg = PerceptionConfig::default();
    cfg.hsv_ranges.clear();
    let err = PerceptionTask::with_config(
        &doggy_bus::Ports::open(&format!("perception-bad-{}", std::process::id())).unwrap(),
        &cfg,
    )
    .err()
    .expect("rejected");
    assert!(err.to_string().contains("hsv_ranges"), "{err}");
}
