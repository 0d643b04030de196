//! The trainer end to end on tiny budgets: the export reproduces the trainer's actions in
//! tract (what the runtime loads), a resumed run continues exactly where it stopped, and a
//! short run learns something measurable.

use std::path::PathBuf;

use doggy_train::config::{Backbone, TrainConfig};
use doggy_train::env::{CatchEnv, EnvShared, EpisodeMode};
use doggy_train::export::export;
use doggy_train::ppo::Trainer;
use doggy_train::run::RunDir;

/// A training spec (`policies/train/specs/`): the deploy interfaces of the next exports.
fn spec(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("specs")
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
    c.env.catch_episode_s = 1.0;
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

/// Standing still under a zero command: the random start falls (σ = 1 makes the joints
/// jerk), a few thousand samples later the robot stays up longer. Measured on episode length,
/// the quantity the falls cut short.
fn learns_to_keep_the_robot_up(overlap_update: bool) {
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
    c.ppo.overlap_update = overlap_update;
    let mut t = Trainer::new(c).expect("trainer");
    // Falls per thousand environment steps, per iteration (not per ended episode: early on
    // only falls end episodes, which would make any average over ended episodes rise).
    let (mut rate, mut steps_before) = (Vec::new(), 0);
    for _ in 0..60 {
        let s = t.iterate().expect("iterate");
        rate.push(1000.0 * f64::from(s.falls) / (s.env_steps - steps_before) as f64);
        steps_before = s.env_steps;
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (early, late) = (mean(&rate[3..9]), mean(&rate[50..]));
    println!("overlap {overlap_update}: falls per 1000 steps: {early:.2} → {late:.2} ({rate:?})");
    assert!(early > 2.0, "the untrained policy falls: {early:.2}");
    assert!(
        late < 0.7 * early,
        "falls became rarer: {early:.2} → {late:.2} ({rate:?})"
    );
}

#[test]
fn a_short_run_learns_to_keep_the_robot_up() {
    learns_to_keep_the_robot_up(false);
}

#[test]
fn a_short_run_with_the_update_beside_the_rollout_learns_too() {
    // One iteration of policy lag: each update learns from the batch the previous
    // networks collected while it ran.
    learns_to_keep_the_robot_up(true);
}

#[test]
fn the_overlapped_update_learns_from_each_batch_once_and_counts_every_step() {
    let mut c = tiny(Backbone::Mlp);
    c.ppo.overlap_update = true;
    let per_rollout = (c.ppo.rollout_steps * c.env.num_envs) as u64;
    let steps_per_update = (c.ppo.epochs * c.ppo.minibatches) as u64;
    let mut t = Trainer::new(c).expect("trainer");
    let probe = t.sample_observations(1, 2).expect("obs").concat();
    let before = t.act_mean(&probe, &mut []).expect("act");
    // The first iteration collects a batch, then learns from it while collecting the next.
    let s = t.iterate().expect("iterate");
    assert_eq!(
        (t.iteration, t.env_steps, t.opt.t),
        (1, 2 * per_rollout, steps_per_update)
    );
    assert_eq!(s.env_steps, 2 * per_rollout);
    let after = t.act_mean(&probe, &mut []).expect("act");
    assert_ne!(after, before, "the update changed the trainer's networks");
    // Every later one learns from one batch and collects one.
    t.iterate().expect("iterate");
    assert_eq!(
        (t.iteration, t.env_steps, t.opt.t),
        (2, 3 * per_rollout, 2 * steps_per_update)
    );
    assert!(
        s.update_s > 0.0 && s.update_s <= s.iter_s,
        "the update ran inside the iteration: {} of {} s",
        s.update_s,
        s.iter_s
    );
}

fn shared_of(c: &TrainConfig) -> EnvShared {
    let spec = doggy_policy::PolicySpec::load(c.spec_path()).expect("spec");
    EnvShared::new(spec, c.env.clone(), c.rewards.clone(), c.curriculum.clone()).expect("shared")
}

#[test]
fn replay_draws_heights_up_to_the_highest_level_and_leaves_the_envs_own_level() {
    let mut c = tiny(Backbone::Mlp);
    c.env.walk_fraction = 0.0;
    c.curriculum.max_level = 10;
    c.curriculum.replay_prob = 1.0;
    let shared = shared_of(&c);
    let mut env = CatchEnv::new(&shared, 3, 0, 2).expect("env");
    let mut seen = [0u32; 11];
    for _ in 0..200 {
        env.reset_episode(&shared, 2, 6).expect("reset");
        assert!(env.is_replay());
        assert_eq!(env.level(), 2, "a replay does not move the env's own level");
        seen[env.episode_level() as usize] += 1;
        let h = env.ball_height();
        let nominal = shared.level_height(env.episode_level());
        assert!((h - nominal).abs() <= c.curriculum.height_jitter_m + 1e-9);
    }
    assert!(
        seen[..=6].iter().all(|&n| n > 10),
        "every level 0..=6 is replayed: {seen:?}"
    );
    assert_eq!(
        seen[7..].iter().sum::<u32>(),
        0,
        "none above the ceiling: {seen:?}"
    );

    // The outcome of a replayed episode leaves the level alone, even where the rule would
    // move it (a miss moves a level down).
    let mut steps = 0;
    let (ol, cl) = (shared.obs_len(), shared.critic_len());
    let (mut o, mut cr, mut term) = (vec![0.0; ol], vec![0.0; cl], vec![0.0; cl]);
    env.reset_episode(&shared, 2, 6).expect("reset");
    let info = loop {
        let out = env.step(
            &shared,
            &[0.0; 12],
            &mut o,
            &mut cr,
            &mut term,
            6,
            |_, l| l.saturating_sub(1),
        );
        steps += 1;
        if let Some(info) = out.info {
            break info;
        }
        assert!(steps < 10_000, "the episode ends");
    };
    assert!(info.replayed);
    assert_eq!(env.level(), 2);

    // Without replay the episode's height is the env's level.
    c.curriculum.replay_prob = 0.0;
    let shared = shared_of(&c);
    let mut env = CatchEnv::new(&shared, 3, 0, 4).expect("env");
    for _ in 0..50 {
        env.reset_episode(&shared, 4, 9).expect("reset");
        assert!(!env.is_replay());
        assert_eq!(env.episode_level(), 4);
    }
}

#[test]
fn catch_episodes_are_short_and_walk_episodes_long() {
    let mut c = tiny(Backbone::Mlp);
    c.env.episode_s = 3.0;
    c.env.catch_episode_s = 0.5;
    let shared = shared_of(&c);
    assert_eq!((shared.max_steps, shared.max_catch_steps), (150, 25));
    let mut env = CatchEnv::new(&shared, 1, 0, 0).expect("env");
    let (ol, cl) = (shared.obs_len(), shared.critic_len());
    let (mut o, mut cr, mut term) = (vec![0.0; ol], vec![0.0; cl], vec![0.0; cl]);
    for (mode, limit) in [(EpisodeMode::Catch, 25), (EpisodeMode::Walk, 150)] {
        env.reset_with(&shared, mode, 0).expect("reset");
        let mut n = 0;
        let info = loop {
            n += 1;
            let out = env.step(&shared, &[0.0; 12], &mut o, &mut cr, &mut term, 0, |_, l| l);
            if let Some(i) = out.info {
                break i;
            }
        };
        // Standing still with zero actions: only the time limit ends it.
        assert_eq!((info.mode, info.steps, n), (mode, limit, limit), "{info:?}");
        assert!(!info.fell, "{info:?}");
    }
}

#[test]
fn the_export_check_leaves_the_training_rollout_untouched() {
    // The export samples observations from environments of its own: the run goes on as if
    // it had not exported (it used to reset and step envs 0–3 outside the rollout).
    let mut a = Trainer::new(tiny(Backbone::Mlp)).expect("trainer");
    let mut b = Trainer::new(tiny(Backbone::Mlp)).expect("trainer");
    a.iterate().expect("iterate");
    b.iterate().expect("iterate");
    a.sample_observations(30, 4).expect("observations");
    let (sa, sb) = (a.iterate().expect("iterate"), b.iterate().expect("iterate"));
    assert_eq!(a.levels(), b.levels());
    assert_eq!(sa.episodes, sb.episodes);
    assert_eq!(sa.mean_return, sb.mean_return);
    assert_eq!(sa.policy_loss, sb.policy_loss);
}

#[test]
fn the_adaptive_learning_rate_stops_at_its_floor() {
    let mut c = tiny(Backbone::Mlp);
    c.ppo.learning_rate = 1e-3;
    c.ppo.min_learning_rate = 3e-4;
    c.ppo.desired_kl = 1e-9; // every minibatch overshoots: the rate only falls
    let mut t = Trainer::new(c).expect("trainer");
    let s = t.iterate().expect("iterate");
    assert_eq!(s.learning_rate, 3e-4, "stops at the configured floor");
    let mut bad = tiny(Backbone::Mlp);
    bad.ppo.min_learning_rate = 1e-2;
    assert!(bad.validate().unwrap_err().contains("min_learning_rate"));
}

#[test]
fn the_deterministic_evaluation_scores_fixed_tasks_the_same_way_every_time() {
    let mut c = tiny(Backbone::Mlp);
    c.eval.heights_m = vec![0.35, 0.6];
    c.eval.trials = 2;
    let mut t = Trainer::new(c).expect("trainer");
    let a = t.evaluate().expect("eval");
    // Training moves nothing the evaluation depends on but the network.
    let b = t.evaluate().expect("eval");
    assert_eq!(a, b, "same network, same tasks, same scores");
    assert_eq!(
        a.success_by_height.iter().map(|x| x.0).collect::<Vec<_>>(),
        [0.35, 0.6]
    );
    // An untrained policy commanded to walk at 0.5 m/s does not.
    assert!(a.walk_vx.abs() < 0.25, "{a:?}");
    t.iterate().expect("iterate");
    let c2 = t.evaluate().expect("eval");
    assert!(c2
        .success_by_height
        .iter()
        .all(|x| (0.0..=1.0).contains(&x.1)));
}

#[test]
fn a_fraction_of_the_environments_trains_on_the_accurate_contacts_and_stands_at_5_ms() {
    let mut c = tiny(Backbone::Mlp);
    c.env.num_envs = 4;
    c.env.accurate_fraction = 0.25;
    c.env.catch_episode_s = 2.0;
    let shared = shared_of(&c);
    assert!(shared.accurate_env(0) && !shared.accurate_env(1));
    let accurate = CatchEnv::new(&shared, 5, 0, 0).expect("env");
    let fast = CatchEnv::new(&shared, 5, 1, 0).expect("env");
    let (a, f) = (accurate.sim().model(), fast.sim().model());
    assert!(
        a.cone_is_elliptic() && a.impratio() > 10.0,
        "env 0: the model file's contacts"
    );
    assert!(
        !f.cone_is_elliptic() && f.impratio() < 2.0,
        "env 1: legged RL's"
    );
    assert_eq!(a.timestep(), 0.005, "both at the training step");
    // The accurate contacts are stable at the 5 ms training step: standing with zero
    // actions, the episode runs to its time limit.
    let mut env = accurate;
    env.reset_with(&shared, EpisodeMode::Catch, 0)
        .expect("reset");
    let (ol, cl) = (shared.obs_len(), shared.critic_len());
    let (mut o, mut cr, mut term) = (vec![0.0; ol], vec![0.0; cl], vec![0.0; cl]);
    let info = loop {
        let out = env.step(&shared, &[0.0; 12], &mut o, &mut cr, &mut term, 0, |_, l| l);
        if let Some(i) = out.info {
            break i;
        }
    };
    assert!(!info.fell, "{info:?}");
    assert_eq!(info.steps, shared.max_catch_steps, "{info:?}");
}

#[test]
fn the_bench_measures_the_floor_of_the_contact_mix_the_trainer_steps() {
    let mut c = tiny(Backbone::Mlp);
    c.env.accurate_fraction = 0.5;
    let r = doggy_train::bench::run(&c, 1, 0.3).expect("bench");
    // The accurate contacts cost more per step than the fast ones, and a run that steps
    // half of its environments on them is held to the floor of that mix.
    assert!(
        r.floor_accurate_policy_steps_per_s < r.floor_policy_steps_per_s,
        "{r}"
    );
    assert!(
        r.floor_mix_policy_steps_per_s > r.floor_accurate_policy_steps_per_s
            && r.floor_mix_policy_steps_per_s < r.floor_policy_steps_per_s,
        "{r}"
    );
    let ratio = r.trainer_env_steps_per_s / r.floor_mix_policy_steps_per_s;
    assert!((r.trainer_to_floor - ratio).abs() < 1e-9, "{r}");
    assert!(r.sequential_env_steps_per_s > 0.0 && r.overlapped_env_steps_per_s > 0.0);
    let json = serde_json::to_value(&r).expect("json");
    for key in [
        "floor_policy_steps_per_s",
        "floor_mix_policy_steps_per_s",
        "trainer_env_steps_per_s",
        "trainer_to_floor",
    ] {
        assert!(json[key].as_f64().is_some_and(|v| v > 0.0), "{key}: {json}");
    }
}
