//! The trainer end to end on tiny budgets: the export reproduces the trainer's actions in
//! tract (what the runtime loads), a resumed run continues exactly where it stopped, and a
//! short run learns something measurable.

use std::path::PathBuf;

use doggy_train::config::{Backbone, TrainConfig};
use doggy_train::export::export;
use doggy_train::ppo::Trainer;
use doggy_train::run::RunDir;

fn spec(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../")
        .join(format!("{name}.toml"))
}

fn tiny(backbone: Backbone) -> TrainConfig {
    let mut c = TrainConfig::default();
    c.name = "tiny".into();
    c.spec = spec(match backbone {
        Backbone::Mlp => "doggybot_catch_mlp",
        Backbone::Gru => "doggybot_catch_gru",
    });
    c.env.num_envs = 8;
    c.env.episode_s = 1.0;
    c.network.backbone = backbone;
    c.network.gru_hidden = 32;
    c.network.actor_hidden = vec![32, 32];
    c.network.critic_hidden = vec![32, 32];
    c.ppo.rollout_steps = 8;
    c.ppo.minibatches = 2;
    c.ppo.epochs = 2;
    c
}

fn check_export(backbone: Backbone) {
    let mut t = Trainer::new(tiny(backbone)).expect("trainer");
    t.iterate().expect("one iteration");
    let obs = t.sample_observations(40, 3).expect("observations");
    let dir = tempfile::tempdir().expect("tmp");
    let r = export(&t, dir.path(), "tiny", &obs, "test export").expect("export");
    assert_eq!(r.compared, 120, "{backbone:?}");
    assert!(
        r.max_abs_error < 1e-4,
        "{backbone:?}: tract differs from the trainer by {}",
        r.max_abs_error
    );
    // The export is a policy the runtime can run: its spec loads and checks.
    let report = doggy_policy::check(&r.spec).expect("doggy-rt check passes");
    assert!(report.to_string().contains("tiny"), "{report}");
}

#[test]
fn the_mlp_export_matches_the_trainer_in_tract() {
    check_export(Backbone::Mlp);
}

#[test]
fn the_gru_export_matches_the_trainer_in_tract_over_sequences() {
    // Sequences of 40 steps from a reset state: the hidden state is carried by the runtime
    // (h_in → h_out) exactly as the trainer carries it.
    check_export(Backbone::Gru);
}

#[test]
fn a_resumed_run_continues_where_it_stopped() {
    let dir = tempfile::tempdir().expect("tmp");
    let run = RunDir::create(dir.path()).expect("run dir");
    let mut a = Trainer::new(tiny(Backbone::Mlp)).expect("trainer");
    for _ in 0..2 {
        let s = a.iterate().expect("iterate");
        run.append_metrics(&s).expect("metrics");
    }
    run.save(&a).expect("save");
    let saved_levels = a.levels();
    let probe = a.sample_observations(1, 2).expect("obs");
    let flat: Vec<f32> = probe.concat();
    let before = a.act_mean(&flat, &mut []).expect("act");

    let mut b = Trainer::new(tiny(Backbone::Mlp)).expect("fresh trainer");
    assert_ne!(
        b.act_mean(&flat, &mut []).expect("act"),
        before,
        "a fresh network differs from the trained one"
    );
    let meta = run.load(&mut b).expect("load");
    assert_eq!((meta.iteration, b.iteration), (2, 2));
    assert_eq!(b.env_steps, a.env_steps);
    assert_eq!(b.opt.t, a.opt.t, "Adam's step count is restored");
    assert_eq!(b.levels(), saved_levels, "curriculum levels are restored");
    assert_eq!(
        b.act_mean(&flat, &mut []).expect("act"),
        before,
        "same networks, same actions"
    );
    // Training goes on from there; the metrics keep one row per iteration.
    let s = b.iterate().expect("iterate after resume");
    assert_eq!(s.iteration, 3);
    run.truncate_metrics(2).expect("truncate");
    run.append_metrics(&s).expect("metrics");
    let csv = std::fs::read_to_string(run.metrics_path()).expect("csv");
    let iters: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap_or(""))
        .collect();
    assert_eq!(iters, ["1", "2", "3"]);
}

#[test]
fn a_short_run_learns_to_keep_the_robot_up() {
    // Standing still under a zero command: the random start falls (σ = 1 makes the joints
    // jerk), a few thousand samples later the robot stays up longer. Measured on episode
    // length, the quantity the falls cut short.
    let mut c = tiny(Backbone::Mlp);
    c.seed = 5;
    c.env.num_envs = 32;
    c.env.episode_s = 2.0;
    c.env.walk_fraction = 1.0;
    c.env.zero_command_prob = 1.0;
    c.network.init_std = 1.0;
    c.network.max_std = 1.0;
    c.network.actor_hidden = vec![64, 64];
    c.network.critic_hidden = vec![64, 64];
    c.ppo.rollout_steps = 16;
    c.ppo.minibatches = 4;
    c.ppo.epochs = 5;
    let mut t = Trainer::new(c).expect("trainer");
    // Falls per thousand environment steps, per iteration (not per ended episode: early on
    // only falls end episodes, which would make any average over ended episodes rise).
    let mut rate = Vec::new();
    for _ in 0..60 {
        let s = t.iterate().expect("iterate");
        rate.push(1000.0 * f64::from(s.falls) / (32.0 * 16.0));
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (early, late) = (mean(&rate[3..9]), mean(&rate[50..]));
    println!("falls per 1000 steps: {early:.2} → {late:.2} ({rate:?})");
    assert!(early > 2.0, "the untrained policy falls: {early:.2}");
    assert!(
        late < 0.7 * early,
        "falls became rarer: {early:.2} → {late:.2} ({rate:?})"
    );
}
