//! Watches a running doggy-rt instance: every `Target` against the simulator's ground truth
//! at the target's capture time. Prints frames, detection rate while the ball is in view,
//! false-positive rate while it is not, and the position error (gripper frame).
//!
//! ```text
//! cargo run --release -p doggy-perception --example perception_monitor -- INSTANCE SECONDS &
//! doggy-rt start --backend mujoco --scenario swing --instance INSTANCE --duration SECONDS
//! ```
//!
//! "In view" is judged with the default camera geometry (640×480, 58° vertical field of view,
//! the default camera→gripper transform), 8 px inside the image, ball not caught.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use doggy_bus::Bus;
use doggy_contract::{GroundTruth, Target};
use doggy_perception::geometry::Intrinsics;
use doggy_perception::PerceptionConfig;

fn main() {
    let mut args = std::env::args().skip(1);
    let instance = args.next().unwrap_or_else(|| "doggy".into());
    let seconds: f64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let bus = Bus::open(&instance).expect("bus");
    let mut truth_in = bus
        .subscriber::<GroundTruth>()
        .expect("ground truth subscriber");
    let mut target_in = bus.subscriber::<Target>().expect("target subscriber");
    let to_cam = PerceptionConfig::default()
        .camera_to_gripper
        .transform()
        .expect("transform")
        .inverse();
    let fy = 240.0 / (29.0f64).to_radians().tan();
    let k = Intrinsics {
        fx: fy,
        fy,
        cx: 319.5,
        cy: 239.5,
    };
    let in_view = |t: &GroundTruth| {
        let g = t.ball_in_gripper.map(f64::from);
        let c = to_cam.apply(g);
        t.caught == 0
            && c[2] > 0.15
            && k.project(c)
                .is_some_and(|[u, v]| (8.0..632.0).contains(&u) && (8.0..472.0).contains(&v))
    };

    let mut truths: VecDeque<GroundTruth> = VecDeque::with_capacity(4096);
    let mut targets: Vec<Target> = Vec::new();
    let mut score = Score::default();
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        truth_in
            .drain(|t| {
                if truths.len() == 4096 {
                    truths.pop_front();
                }
                truths.push_back(*t);
            })
            .expect("receive ground truth");
        // Pair each target with the truth nearest its capture time, while it is still held.
        target_in
            .drain(|t| targets.push(*t))
            .expect("receive targets");
        std::thread::sleep(Duration::from_micros(500));
        score.add(&truths, &mut targets, &in_view);
    }
    score.add(&truths, &mut targets, &in_view);
    let s = score;
    let rate = |a: usize, b: usize| {
        if b == 0 {
            f64::NAN
        } else {
            a as f64 / b as f64
        }
    };
    let mut errors = s.errors.clone();
    errors.sort_by(f64::total_cmp);
    let pct = |p: f64| {
        if errors.is_empty() {
            f64::NAN
        } else {
            errors[((errors.len() - 1) as f64 * p).round() as usize]
        }
    };
    println!(
        "perception: frames {}, in view {}, detection_rate {:.3}, false_positive_rate {:.3}, \
         position_error_m p50 {:.4} p90 {:.4} max {:.4} (unmatched {})",
        s.frames,
        s.in_view,
        rate(s.detected_in_view, s.in_view),
        rate(s.detected_out_of_view, s.frames - s.in_view),
        pct(0.5),
        pct(0.9),
        errors.last().copied().unwrap_or(f64::NAN),
        s.unmatched
    );
}

#[derive(Debug, Clone, Default)]
struct Score {
    frames: usize,
    in_view: usize,
    detected_in_view: usize,
    detected_out_of_view: usize,
    unmatched: usize,
    errors: Vec<f64>,
}

impl Score {
    /// Scores the targets whose ground truth has arrived; keeps the others for later.
    fn add(
        &mut self,
        truths: &VecDeque<GroundTruth>,
        targets: &mut Vec<Target>,
        in_view: &impl Fn(&GroundTruth) -> bool,
    ) {
        let newest = truths.back().map_or(0, |t| t.stamp_ns);
        targets.retain(|t| {
            if t.capture_ns > newest {
                return true; // its truth has not arrived yet
            }
            let best = truths
                .iter()
                .min_by_key(|g| g.stamp_ns.abs_diff(t.capture_ns))
                .filter(|g| g.stamp_ns.abs_diff(t.capture_ns) <= 3_000_000);
            let Some(g) = best else {
                self.unmatched += 1;
                return false;
            };
            self.frames += 1;
            let seen = in_view(g);
            self.in_view += usize::from(seen);
            if t.detected == 1 {
                if seen {
                    self.detected_in_view += 1;
                    let e = (0..3)
                        .map(|i| {
                            (f64::from(t.position[i]) - f64::from(g.ball_in_gripper[i])).powi(2)
                        })
                        .sum::<f64>()
                        .sqrt();
                    self.errors.push(e);
                } else {
                    self.detected_out_of_view += 1;
                }
            }
            false
        });
    }
}
