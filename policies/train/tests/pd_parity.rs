//! Train/deploy parity of the PD loop: the torques the trainer's environment sent, tick by
//! tick, are bit for bit the torques the runtime's PD task (`doggy_pd::PdTask`, with its
//! targets over the bus) sends when it reads the same robot states and receives the same
//! targets at the same ticks.

use std::sync::{Arc, Mutex};

use doggy_bus::Bus;
use doggy_contract::{JointTargets, LowState, MODE_DAMPING, MODE_FOLLOWING, NUM_JOINTS};
use doggy_hal::{Actuation, Capabilities, Freshness, HalError, RobotHal};
use doggy_rng::SplitMix64;
use doggy_sched::{Mode, Task, TickContext};
use doggy_train::config::TrainConfig;
use doggy_train::env::{CatchEnv, EnvShared, EpisodeMode, PdTickLog};

/// A robot that reports a recorded state sequence, one per tick, and keeps what it was told.
struct Replay {
    caps: Capabilities,
    states: Vec<LowState>,
    next: usize,
    torques: Arc<Mutex<Vec<[f32; NUM_JOINTS]>>>,
}

impl RobotHal for Replay {
    fn capabilities(&self) -> &Capabilities {
        &self.caps
    }
    fn read_state(&mut self, state: &mut LowState) -> Result<Freshness, HalError> {
        *state = self.states[self.next];
        Ok(Freshness {
            measured_ns: 0,
            age_ns: 0,
        })
    }
    fn apply(&mut self, a: Actuation<'_>) -> Result<(), HalError> {
        match a {
            Actuation::Torque(t) => self.torques.lock().unwrap().push(*t),
            Actuation::PdSetpoints(_) => panic!("the simulator takes torques"),
        }
        Ok(())
    }
    fn advance(&mut self, _dt_ns: u64) -> Result<(), HalError> {
        self.next += 1;
        Ok(())
    }
}

/// One Walk episode of `steps` policy steps with random actions, every PD tick logged.
fn trainer_ticks(shared: &EnvShared, steps: usize, scale: f32) -> (Vec<PdTickLog>, Capabilities) {
    let mut env = CatchEnv::new(shared, 11, 0, 0).expect("env");
    env.log_pd_ticks(true);
    env.reset_with(shared, EpisodeMode::Walk, 0).expect("reset");
    let (ol, cl) = (shared.obs_len(), shared.critic_len());
    let (mut o, mut cr, mut term) = (vec![0.0; ol], vec![0.0; cl], vec![0.0; cl]);
    let mut rng = SplitMix64::new(5);
    for _ in 0..steps {
        let action: [f32; NUM_JOINTS] =
            std::array::from_fn(|_| scale * rng.range(-1.0, 1.0) as f32);
        let out = env.step(shared, &action, &mut o, &mut cr, &mut term, 0, |_, l| l);
        if out.done {
            break;
        }
    }
    let mut log = env.take_pd_log();
    // The ticks of the episode that started after this one ended belong to another run.
    if let Some(restart) = log.iter().skip(1).position(|t| t.tick == 0) {
        log.truncate(restart + 1);
    }
    (log, env.sim().capabilities().clone())
}

/// The runtime's PD task over the same states and targets; its torques.
fn runtime_torques(
    log: &[PdTickLog],
    caps: Capabilities,
    policy_period_ns: u64,
    pd_period_ns: u64,
    tag: &str,
) -> Vec<[f32; NUM_JOINTS]> {
    let instance = format!("pd-parity-{tag}-{}", std::process::id());
    let torques = Arc::new(Mutex::new(Vec::new()));
    let hal = Replay {
        caps,
        states: log.iter().map(|t| t.state).collect(),
        next: 0,
        torques: Arc::clone(&torques),
    };
    let mut pd = doggy_pd::PdTask::with_safety(
        &doggy_bus::Ports::open(&instance).unwrap(),
        Box::new(hal),
        &doggy_pd::PdConfig::default(),
        &doggy_safety::SafetyConfig::default(),
        policy_period_ns,
    )
    .unwrap();
    let bus = Bus::open(&instance).unwrap();
    let mut targets_out = bus.publisher::<JointTargets>().unwrap();
    for t in log {
        if let Some(fresh) = &t.fresh {
            targets_out.publish(fresh).unwrap();
        }
        let ctx = TickContext {
            tick: t.tick,
            release_ns: t.now_ns,
            now_ns: t.now_ns,
            period_ns: pd_period_ns,
            mode: Mode::Lockstep,
        };
        pd.tick(&ctx).unwrap();
    }
    let out = torques.lock().unwrap().clone();
    out
}

fn check(scale: f32, min_ticks: usize, tag: &str) -> Vec<PdTickLog> {
    let cfg = TrainConfig::default();
    let spec = doggy_policy::PolicySpec::load(cfg.spec_path()).expect("spec");
    let shared = EnvShared::new(
        spec,
        cfg.env.clone(),
        cfg.rewards.clone(),
        cfg.curriculum.clone(),
    )
    .expect("shared");
    let (log, caps) = trainer_ticks(&shared, 60, scale);
    assert!(log.len() >= min_ticks, "ticks logged: {}", log.len());
    let runtime = runtime_torques(
        &log,
        caps,
        shared.timeline.policy_period_ns,
        shared.pd_period_ns,
        tag,
    );
    assert_eq!(runtime.len(), log.len());
    for (k, (t, r)) in log.iter().zip(&runtime).enumerate() {
        let same = t
            .torque
            .iter()
            .zip(r)
            .all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(
            same,
            "tick {k} (mode {}): trainer {:?}, runtime {:?}",
            t.mode, t.torque, r
        );
    }
    log
}

#[test]
fn the_trainer_sends_the_runtimes_torques_while_following() {
    let log = check(0.3, 200, "follow");
    assert!(log.iter().all(|t| t.mode == MODE_FOLLOWING));
    let moving: f32 = log.iter().map(|t| t.torque[2].abs()).sum::<f32>() / log.len() as f32;
    assert!(
        moving > 1.0,
        "the calves carry the robot: mean |τ| {moving}"
    );
}

#[test]
fn the_trainer_trips_where_the_runtime_trips() {
    // Actions far outside the clip drive the targets to the joint limits and the robot over:
    // the supervisor trips, and from that tick both damp.
    let log = check(40.0, 2, "trip");
    let first_damp = log.iter().position(|t| t.mode == MODE_DAMPING);
    assert!(first_damp.is_some(), "a trip within the episode");
}
