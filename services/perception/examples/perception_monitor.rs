//! Watches a running doggy-rt instance and scores every `Target` against the simulator's
//! ground truth at the target's capture time (the same [`Scorer`] the runtime's report uses).
//!
//! ```text
//! cargo run --release -p doggy-perception --example perception_monitor -- INSTANCE SECONDS &
//! doggy-rt start --backend mujoco --scenario swing --instance INSTANCE --duration SECONDS
//! ```

use std::time::{Duration, Instant};

use doggy_bus::Bus;
use doggy_contract::{CameraFrame, GroundTruth, Target};
use doggy_perception::evaluate::Scorer;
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
    let mut frames_in = bus.subscriber::<CameraFrame>().expect("frame subscriber");
    let mut scorer = Scorer::new(&PerceptionConfig::default()).expect("default transform");
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        if let Some(frame) = frames_in.latest_sample().expect("receive frames") {
            scorer.set_camera(&frame.payload().header);
        }
        truth_in
            .drain(|t| scorer.add_truth(t))
            .expect("receive ground truth");
        target_in
            .drain(|t| scorer.add_target(t))
            .expect("receive targets");
        scorer.score();
        std::thread::sleep(Duration::from_micros(500));
    }
    scorer.score();
    println!(
        "{}",
        serde_json::to_string_pretty(&scorer.summary()).expect("summary serialises")
    );
}
