//! Property test: a million random states and targets (sane values, boundary values, huge
//! values, NaN, ±∞), random demands and random operator resets. Against an oracle written
//! independently of the supervisor (f64, iterator style, from the raw config), every tick:
//! - every torque is finite and within the torque limit;
//! - a tick that breaks a rule while not latched trips and damps in that same tick;
//! - a latched supervisor damps (kp 0, kd `damping_kd`) and keeps its first trip until reset;
//! - a clean, unlatched tick follows the PD law (clamped), holds, or idles as demanded.

// Per-joint arrays side by side: joint-indexed loops read like the equations.
#![allow(clippy::needless_range_loop)]

use doggy_contract::{
    JointTargets, LowState, SafetyCause, MODE_DAMPING, MODE_FOLLOWING, MODE_HOLDING, NUM_JOINTS,
};
use std::f32::consts::{FRAC_PI_2, FRAC_PI_3};

use doggy_hal::Capabilities;
use doggy_rng::SplitMix64;
use doggy_safety::{Demand, Limits, SafetyConfig, Supervisor};

/// The project's seeded PRNG with the draws this test needs.
struct Rng(SplitMix64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0.next_u64()
    }
    fn unit(&mut self) -> f32 {
        self.0.next_f32()
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }
    fn chance(&mut self, p: f32) -> bool {
        self.unit() < p
    }
    /// Mostly `lo..hi`; rarely something nasty.
    fn value(&mut self, lo: f32, hi: f32, nasty: f32) -> f32 {
        if !self.chance(nasty) {
            return self.range(lo, hi);
        }
        match self.next() % 7 {
            0 => f32::NAN,
            1 => f32::INFINITY,
            2 => f32::NEG_INFINITY,
            3 => self.range(-1e30, 1e30),
            4 => f32::MAX,
            5 => -0.0,
            _ => self.range(lo - (hi - lo), hi + (hi - lo)),
        }
    }
}

fn caps() -> Capabilities {
    // Go2-like: hips ±1.05, thighs −1.57…3.49, calves −2.72…−0.84; 30 N·m cap; 30.1/20.07 rad/s.
    let mut joint_range = [(0.0, 0.0); NUM_JOINTS];
    let mut velocity_limit = [0.0; NUM_JOINTS];
    for i in 0..NUM_JOINTS {
        joint_range[i] = match i % 3 {
            0 => (-FRAC_PI_3, FRAC_PI_3),
            1 => (-FRAC_PI_2, 3.4907),
            _ => (-2.7227, -0.8378),
        };
        velocity_limit[i] = if i % 3 == 2 { 20.07 } else { 30.1 };
    }
    Capabilities {
        backend: "property",
        simulated: true,
        has_camera: false,
        accepts_pd_setpoints: false,
        pd_on_motors: false,
        torque_limit: std::array::from_fn(|i| if i % 3 == 2 { 30.0 } else { 23.7 }),
        joint_range,
        velocity_limit,
    }
}

/// What the oracle says about one tick.
#[derive(PartialEq, Debug)]
enum Verdict {
    Clean,
    Broken,
    /// Within float rounding of a tilt/norm boundary: either answer is right.
    Borderline,
}

fn oracle(c: &Capabilities, cfg: &SafetyConfig, s: &LowState, t: Option<&JointTargets>) -> Verdict {
    let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    if !(finite(&s.q) && finite(&s.dq) && finite(&s.tau_est) && finite(&s.imu.quat)) {
        return Verdict::Broken;
    }
    let broken_joint = (0..NUM_JOINTS).any(|i| {
        let (lo, hi) = c.joint_range[i];
        let q = s.q[i] as f64;
        let dq_lim = (c.velocity_limit[i] + cfg.velocity_margin_rad_s)
            .min(cfg.max_joint_velocity_rad_s) as f64;
        let tau_lim = (c.torque_limit[i] + cfg.tau_est_margin_nm).min(cfg.max_tau_est_nm) as f64;
        q < (lo - cfg.joint_margin_rad) as f64
            || q > (hi + cfg.joint_margin_rad) as f64
            || (s.dq[i] as f64).abs() > dq_lim
            || (s.tau_est[i] as f64).abs() > tau_lim
    });
    if broken_joint {
        return Verdict::Broken;
    }
    let [w, x, y, z] = s.imu.quat.map(|v| v as f64);
    let n = (w * w + x * x + y * y + z * z).sqrt();
    if (n - 1.0).abs() > 0.1 + 1e-5 {
        return Verdict::Broken;
    }
    let mut border = (n - 1.0).abs() > 0.1 - 1e-5;
    // Body z in the world: third column of R(q) normalised; its z component.
    let up_z = (1.0 - 2.0 * (x * x + y * y) / (n * n)).clamp(-1.0, 1.0);
    let min_cos = (cfg.max_tilt_deg as f64).to_radians().cos();
    if up_z < min_cos - 1e-5 {
        return Verdict::Broken;
    }
    border |= up_z < min_cos + 1e-5;
    if let Some(t) = t {
        let all = [t.q, t.dq, t.kp, t.kd, t.tau_ff];
        if !all.iter().all(|a| finite(a)) {
            return Verdict::Broken;
        }
        let bad = (0..NUM_JOINTS).any(|i| {
            let (lo, hi) = c.joint_range[i];
            t.kp[i] < 0.0
                || t.kp[i] > cfg.max_kp
                || t.kd[i] < 0.0
                || t.kd[i] > cfg.max_kd
                || t.q[i] < lo - cfg.target_margin_rad
                || t.q[i] > hi + cfg.target_margin_rad
        });
        if bad {
            return Verdict::Broken;
        }
        let over = (0..NUM_JOINTS).any(|i| {
            let tau = pd(t, s, i);
            tau.is_nan() || tau.abs() > c.torque_limit[i] * cfg.command_torque_factor
        });
        if over {
            return Verdict::Broken;
        }
    }
    if border {
        Verdict::Borderline
    } else {
        Verdict::Clean
    }
}

/// The PD law, as the contract defines it (f32, the supervisor's arithmetic).
fn pd(t: &JointTargets, s: &LowState, i: usize) -> f32 {
    t.kp[i] * (t.q[i] - s.q[i]) + t.kd[i] * (t.dq[i] - s.dq[i]) + t.tau_ff[i]
}

fn clamp(v: f32, lim: f32) -> f32 {
    if v.is_nan() || v.is_infinite() {
        0.0
    } else {
        v.max(-lim).min(lim)
    }
}

fn random_state(r: &mut Rng, c: &Capabilities, nasty: f32) -> LowState {
    let mut s = LowState::default();
    for i in 0..NUM_JOINTS {
        let (lo, hi) = c.joint_range[i];
        s.q[i] = r.value(lo - 0.15, hi + 0.15, nasty);
        s.dq[i] = r.value(-42.0, 42.0, nasty);
        s.tau_est[i] = r.value(-42.0, 42.0, nasty);
    }
    // Random orientation around upright; sometimes far off, sometimes not unit length.
    let ax = [r.range(-1.0, 1.0), r.range(-1.0, 1.0), r.range(-1.0, 1.0)];
    let an = (ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2])
        .sqrt()
        .max(1e-6);
    let angle = if r.chance(0.9) {
        r.range(0.0, 1.2)
    } else {
        r.range(0.0, 3.2)
    };
    let (sn, cs) = (angle / 2.0).sin_cos();
    let scale = if r.chance(0.03) {
        r.range(0.0, 2.0)
    } else {
        1.0
    };
    s.imu.quat = [
        cs * scale,
        sn * ax[0] / an * scale,
        sn * ax[1] / an * scale,
        sn * ax[2] / an * scale,
    ];
    for k in 0..4 {
        if r.chance(nasty) {
            s.imu.quat[k] = r.value(0.0, 0.0, 1.0);
        }
    }
    s
}

fn random_targets(r: &mut Rng, c: &Capabilities, nasty: f32) -> JointTargets {
    let mut t = JointTargets::default();
    for i in 0..NUM_JOINTS {
        let (lo, hi) = c.joint_range[i];
        t.q[i] = r.value(lo - 0.15, hi + 0.15, nasty);
        t.dq[i] = r.value(-1.0, 1.0, nasty);
        t.kp[i] = r.value(-0.5, 205.0, nasty);
        t.kd[i] = r.value(-0.05, 21.0, nasty);
        t.tau_ff[i] = r.value(-40.0, 40.0, nasty);
    }
    t
}

#[test]
fn a_million_random_ticks_keep_the_torque_limit_and_the_damping_rules() {
    const TICKS: u64 = 1_000_000;
    let c = caps();
    let cfg = SafetyConfig::default();
    let mut sup = Supervisor::new(Limits::new(&c, &cfg).unwrap());
    let mut r = Rng(SplitMix64::new(0x5AFE_D066));
    let mut trips_by_cause = [0u64; 16];
    let (mut follows, mut holds, mut damped, mut resets) = (0u64, 0u64, 0u64, 0u64);
    let mut tau = [0.0f32; NUM_JOINTS];
    let mut targets = random_targets(&mut r, &c, 0.0);
    let mut state = random_state(&mut r, &c, 0.0);
    for tick in 0..TICKS {
        // Mostly small perturbations of a clean tick, so long clean stretches happen and a
        // reset can be followed by following again; sometimes fresh random inputs.
        let nasty = if r.chance(0.5) { 0.0 } else { 0.003 };
        if r.chance(0.3) {
            state = random_state(&mut r, &c, nasty);
        }
        if r.chance(0.3) {
            targets = random_targets(&mut r, &c, nasty);
        }
        if r.chance(0.7) {
            // A sane tick: within every limit.
            state.q = std::array::from_fn(|i| 0.5 * (c.joint_range[i].0 + c.joint_range[i].1));
            state.dq = std::array::from_fn(|_| r.range(-5.0, 5.0));
            state.tau_est = std::array::from_fn(|_| r.range(-20.0, 20.0));
            state.imu.quat = [1.0, 0.0, 0.0, 0.0];
            targets.q = state.q;
            targets.dq = [0.0; NUM_JOINTS];
            targets.kp = [35.0; NUM_JOINTS];
            targets.kd = [0.6; NUM_JOINTS];
            targets.tau_ff = std::array::from_fn(|_| r.range(-5.0, 5.0));
        }
        if r.chance(0.1) {
            sup.reset();
            resets += 1;
        }
        let demand = match r.next() % 10 {
            0 => Demand::Idle { kd: 1.0 },
            1 | 2 => Demand::Hold(&targets),
            _ => Demand::Follow(&targets),
        };
        let latched_before = sup.latched().copied();
        let verdict = oracle(
            &c,
            &cfg,
            &state,
            match demand {
                Demand::Idle { .. } => None,
                Demand::Follow(t) | Demand::Hold(t) => Some(t),
            },
        );
        let d = sup.step(&state, demand, tick, &mut tau);

        // 1. Torque limit, always.
        for i in 0..NUM_JOINTS {
            assert!(
                tau[i].is_finite() && tau[i].abs() <= c.torque_limit[i],
                "tick {tick}: joint {i} torque {} beyond {}",
                tau[i],
                c.torque_limit[i]
            );
        }
        let damping = |tau: &[f32; NUM_JOINTS], kd: f32| {
            (0..NUM_JOINTS).all(|i| tau[i] == clamp(-kd * state.dq[i], c.torque_limit[i]))
        };
        match latched_before {
            // 2. Latched: damping, no new trip, the first trip kept.
            Some(first) => {
                assert_eq!(d.mode, MODE_DAMPING, "tick {tick}");
                assert!(!d.tripped);
                let now = sup.latched().copied().unwrap();
                let key = |t: doggy_safety::Trip| {
                    (
                        t.cause,
                        t.joint,
                        t.tick,
                        t.value.to_bits(),
                        t.limit.to_bits(),
                    )
                };
                assert_eq!(key(now), key(first), "tick {tick}");
                assert!(damping(&tau, cfg.damping_kd), "tick {tick}: {tau:?}");
            }
            None => match verdict {
                // 3. A broken rule trips in the same tick.
                Verdict::Broken => {
                    assert!(
                        d.tripped,
                        "tick {tick}: missed a broken rule: {state:?} {demand:?}"
                    );
                    assert_eq!(d.mode, MODE_DAMPING);
                    let trip = sup.latched().unwrap();
                    assert_eq!(trip.tick, tick);
                    assert_ne!(trip.cause, SafetyCause::None);
                    trips_by_cause[trip.cause as usize] += 1;
                    assert!(damping(&tau, cfg.damping_kd), "tick {tick}");
                }
                // 4. Clean: the demanded behaviour, exactly.
                Verdict::Clean => {
                    assert!(!d.tripped, "tick {tick}: false trip {:?}", sup.latched());
                    match demand {
                        Demand::Idle { kd } => {
                            assert_eq!(d.mode, MODE_DAMPING);
                            assert!(damping(&tau, kd));
                        }
                        Demand::Follow(t) | Demand::Hold(t) => {
                            let want = if matches!(demand, Demand::Follow(_)) {
                                MODE_FOLLOWING
                            } else {
                                MODE_HOLDING
                            };
                            assert_eq!(d.mode, want);
                            for i in 0..NUM_JOINTS {
                                assert_eq!(tau[i], clamp(pd(t, &state, i), c.torque_limit[i]));
                            }
                        }
                    }
                }
                Verdict::Borderline => {}
            },
        }
        match d.mode {
            MODE_FOLLOWING => follows += 1,
            MODE_HOLDING => holds += 1,
            _ => damped += 1,
        }
    }
    println!(
        "{TICKS} ticks: {follows} following, {holds} holding, {damped} damping, {resets} resets, {} trips; by cause {:?}",
        sup.trips(),
        trips_by_cause
    );
    // The test explored every rule, and all three modes.
    for cause in 1..=10u8 {
        assert!(
            trips_by_cause[cause as usize] > 0,
            "no trip of {:?} in {TICKS} ticks",
            SafetyCause::from_u8(cause)
        );
    }
    assert!(follows > TICKS / 5 && holds > TICKS / 20 && damped > TICKS / 5);
}
