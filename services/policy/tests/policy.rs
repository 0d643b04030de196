//! Behaviour of the policy: spec validation, observation building, joint mapping, state, faults.

mod common;

use common::*;
use doggy_contract::{joint_index, Command, CommandMode, LowState, Target, JOINT_NAMES};
use doggy_policy::{check, projected_gravity, Inputs, PolicyError};

const COUNTING: &str = r#"
[[observation]]
term = "constant"
value = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0]
"#;

#[test]
fn shipped_backbones_load_check_and_give_finite_actions() {
    for name in ["doggybot_mlp", "doggybot_gru", "doggybot_transformer"] {
        let report = check(shipped(&format!("{name}.toml"))).unwrap();
        println!("{report}");
        assert_eq!(report.obs_len, 56, "{name}");
        assert!(report.all_finite, "{name}");
        assert_eq!(report.io[0].shape, vec![1, 56]);
        assert_eq!(report.io[1].shape, vec![1, 12]);
        assert!(report.step_p50_us > 0.0);
        // The synthetic run moves every joint target.
        for j in 0..12 {
            assert!(
                report.target_max[j] > report.target_min[j],
                "{name} joint {j}"
            );
        }
        let labels: Vec<&str> = report.terms.iter().map(|t| t.label.as_str()).collect();
        assert_eq!(labels[0], "base_lin_vel");
        assert_eq!(report.terms.last().unwrap().offset, 55);
    }
    let gru = check(shipped("doggybot_gru.toml")).unwrap();
    assert_eq!(gru.io[2].shape, vec![1, 1, 256], "GRU hidden 256");
}

#[test]
fn permuted_joint_order_gives_permuted_targets() {
    // The model passes the observation through: action j = j. Target of policy joint j must
    // land on the contract index of joint_order[j], with that joint's gains.
    let sdk = r#"["FR_hip", "FR_thigh", "FR_calf", "FL_hip", "FL_thigh", "FL_calf",
                  "RR_hip", "RR_thigh", "RR_calf", "RL_hip", "RL_thigh", "RL_calf"]"#;
    let gains = "kp = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0]\n";
    let text = spec_text("identity12.onnx", sdk, "", COUNTING).replace("kp = 20.0\n", gains);
    let mut p = policy(&text);
    let mut s = LowState::default();
    s.seq = 3;
    assert!(step(&mut p, &s).ok);
    let order: Vec<&str> = sdk.split('"').filter(|x| x.contains('_')).collect();
    assert_eq!(order.len(), 12);
    for (j, name) in order.iter().enumerate() {
        let c = joint_index(name).unwrap();
        assert_eq!(p.targets().q[c], j as f32, "{name}");
        assert_eq!(p.targets().kp[c], j as f32, "{name}");
    }
    // FR_hip is policy joint 0 but contract joint 3.
    assert_eq!(p.targets().q[3], 0.0);
    assert_eq!(p.targets().q[0], 3.0);

    // And the contract order is the identity.
    let mut p = policy(&spec_text(
        "identity12.onnx",
        &contract_order(),
        "",
        COUNTING,
    ));
    step(&mut p, &s);
    for c in 0..12 {
        assert_eq!(p.targets().q[c], c as f32);
    }
}

#[test]
fn joint_observations_follow_the_policy_order_by_name() {
    let reversed: Vec<String> = JOINT_NAMES
        .iter()
        .rev()
        .map(|n| format!("\"{n}\""))
        .collect();
    let order = format!("[{}]", reversed.join(", "));
    let text = spec_text(
        "identity12.onnx",
        &order,
        "",
        "[[observation]]\nterm = \"joint_pos_rel\"\n",
    )
    .replace(
        "default_joint_pos = 0.0",
        "default_joint_pos = { FL_hip = 0.1, FR_hip = -0.1, RL_hip = 0.1, RR_hip = -0.1, FL_thigh = 0.8, FR_thigh = 0.8, RL_thigh = 1.0, RR_thigh = 1.0, FL_calf = -1.5, FR_calf = -1.5, RL_calf = -1.5, RR_calf = -1.5 }",
    );
    let mut p = policy(&text);
    let mut s = LowState::default();
    for c in 0..12 {
        s.q[c] = c as f32;
    }
    step(&mut p, &s);
    let obs = p.observation();
    // Policy joint 0 is RR_calf (contract 11, default −1.5).
    assert!((obs[0] - (11.0 + 1.5)).abs() < 1e-6, "{obs:?}");
    // Policy joint 11 is FL_hip (contract 0, default 0.1).
    assert!((obs[11] - (0.0 - 0.1)).abs() < 1e-6, "{obs:?}");
    // Identity model, scale 1: target = default + obs = q, whatever the order.
    for c in 0..12 {
        assert!((p.targets().q[c] - s.q[c]).abs() < 1e-5);
    }
}

fn quat_axis(axis: [f32; 3], angle: f32) -> [f32; 4] {
    let (s, c) = (angle / 2.0).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

#[test]
fn projected_gravity_signs_on_a_tilted_base() {
    let close = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
    assert!(close(
        projected_gravity([1.0, 0.0, 0.0, 0.0]),
        [0.0, 0.0, -1.0]
    ));
    let t = 0.3f32;
    // Pitch nose down (+y rotation): gravity gains a forward (+x) component.
    let g = projected_gravity(quat_axis([0.0, 1.0, 0.0], t));
    assert!(close(g, [t.sin(), 0.0, -t.cos()]), "{g:?}");
    // Roll with the left side up (+x rotation): gravity points to the right (−y).
    let g = projected_gravity(quat_axis([1.0, 0.0, 0.0], t));
    assert!(close(g, [0.0, -t.sin(), -t.cos()]), "{g:?}");
    // Yaw does not change it.
    let g = projected_gravity(quat_axis([0.0, 0.0, 1.0], 1.2));
    assert!(close(g, [0.0, 0.0, -1.0]), "{g:?}");
    // Upside down.
    let g = projected_gravity(quat_axis([1.0, 0.0, 0.0], std::f32::consts::PI));
    assert!(close(g, [0.0, 0.0, 1.0]), "{g:?}");
    // An unnormalised quaternion is normalised first.
    let q = quat_axis([0.0, 1.0, 0.0], t).map(|x| 2.0 * x);
    assert!(close(projected_gravity(q), [t.sin(), 0.0, -t.cos()]));
}

#[test]
fn observation_terms_on_a_tilted_moving_base() {
    let body = r#"
[[observation]]
term = "projected_gravity"
[[observation]]
term = "base_lin_vel"
scale = 2.0
[[observation]]
term = "base_ang_vel"
scale = 0.25
[[observation]]
term = "velocity_command"
scale = [2.0, 2.0, 0.25]
"#;
    let mut p = policy(&spec_text("identity12.onnx", &contract_order(), "", body));
    let mut s = LowState::default();
    s.imu.quat = quat_axis([0.0, 1.0, 0.0], 0.2);
    s.imu.gyro = [0.4, -0.8, 1.2];
    s.base_lin_vel = [0.5, -0.2, 0.1];
    let mut command = Command::default();
    command.vx = 1.0;
    command.vy = -0.5;
    command.yaw_rate = 2.0;
    command.mode = CommandMode::Walk as u8;
    let mut run = |s: &LowState, c: &Command| {
        p.step(&Inputs {
            state: s,
            target: None,
            command: c,
            now_ns: 0,
        });
        p.observation().to_vec()
    };
    // No velocity estimate: zeros, whatever the field holds.
    let obs = run(&s, &command);
    assert!((obs[0] - 0.2f32.sin()).abs() < 1e-5 && obs[0] > 0.0);
    assert!((obs[2] + 0.2f32.cos()).abs() < 1e-5);
    assert_eq!(&obs[3..6], &[0.0, 0.0, 0.0]);
    assert_eq!(&obs[6..9], &[0.1, -0.2, 0.3]);
    assert_eq!(&obs[9..12], &[2.0, -1.0, 0.5]);
    // With an estimate: body-frame velocity, signs kept, scaled.
    s.base_lin_vel_valid = 1;
    let obs = run(&s, &command);
    assert_eq!(&obs[3..6], &[1.0, -0.4, 0.2]);
    // Stand mode ignores the velocity command.
    command.mode = CommandMode::Stand as u8;
    let obs = run(&s, &command);
    assert_eq!(&obs[9..12], &[0.0, 0.0, 0.0]);
}

#[test]
fn history_stacks_oldest_first_or_newest_first_and_refills_on_reset() {
    let body = |order: &str| {
        format!(
            "[[observation]]\nterm = \"base_ang_vel\"\nhistory = 4\nhistory_order = \"{order}\"\n"
        )
    };
    for order in ["oldest_first", "newest_first"] {
        let mut p = policy(&spec_text(
            "identity12.onnx",
            &contract_order(),
            "",
            &body(order),
        ));
        let mut s = LowState::default();
        let frames = |obs: &[f32]| -> Vec<f32> { obs.chunks(3).map(|c| c[0]).collect() };
        let mut seen = Vec::new();
        for k in 1..=6 {
            s.imu.gyro = [k as f32, -(k as f32), 0.5 * k as f32];
            step(&mut p, &s);
            let obs = p.observation();
            // Each frame is a whole (x, y, z) triple.
            for c in obs.chunks(3) {
                assert_eq!(c[1], -c[0]);
                assert_eq!(c[2], 0.5 * c[0]);
            }
            seen.push(frames(obs));
        }
        let mut expect: Vec<Vec<f32>> = vec![
            vec![1.0, 1.0, 1.0, 1.0], // first frame fills the history
            vec![1.0, 1.0, 1.0, 2.0],
            vec![1.0, 1.0, 2.0, 3.0],
            vec![1.0, 2.0, 3.0, 4.0],
            vec![2.0, 3.0, 4.0, 5.0],
            vec![3.0, 4.0, 5.0, 6.0],
        ];
        if order == "newest_first" {
            for e in &mut expect {
                e.reverse();
            }
        }
        assert_eq!(seen, expect, "{order}");
        p.reset();
        s.imu.gyro = [9.0, -9.0, 4.5];
        step(&mut p, &s);
        assert_eq!(frames(p.observation()), vec![9.0; 4], "{order} after reset");
    }
}

#[test]
fn recurrent_state_is_carried_and_reset_on_demand() {
    // Counter fixture: actions = obs + s, s' = s + 1.
    let text = spec_text(
        "counter.onnx",
        &contract_order(),
        "",
        &format!("state = [{{ input = \"s_in\", output = \"s_out\" }}]\n{COUNTING}"),
    );
    let mut p = policy(&text);
    let s = LowState::default();
    for k in 0..3 {
        step(&mut p, &s);
        assert_eq!(p.targets().q[0], k as f32, "step {k}");
        assert_eq!(p.model().state_value(0), Some(&[k as f32 + 1.0][..]));
    }
    p.reset();
    assert_eq!(p.model().state_value(0), Some(&[0.0][..]));
    step(&mut p, &s);
    assert_eq!(p.targets().q[0], 0.0, "reset state");
    assert_eq!(p.model().input_reallocations(), 0, "inputs reused in place");

    // The GRU: the same observation twice gives different actions (hidden state carried);
    // after a reset the first action comes back exactly.
    let mut gru = doggy_policy::Policy::load(shipped("doggybot_gru.toml")).unwrap();
    let mut s = LowState::default();
    s.q = [
        0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5,
    ];
    s.imu.gyro = [0.3, -0.2, 0.1];
    step(&mut gru, &s);
    let first = *gru.action();
    let h1 = gru.model().state_value(0).unwrap().to_vec();
    assert_eq!(h1.len(), 256);
    assert!(h1.iter().any(|x| *x != 0.0));
    step(&mut gru, &s);
    let second = *gru.action();
    assert_ne!(first, second, "hidden state must change the output");
    gru.reset();
    step(&mut gru, &s);
    assert_eq!(*gru.action(), first, "reset gives the fresh-state output");
    assert_eq!(gru.model().input_reallocations(), 0);
}

/// Loading a model the process has loaded before reuses its optimised plan (eval starts a
/// policy per trial); each policy still carries its own recurrent state.
#[test]
fn policies_loaded_from_one_file_share_the_plan_but_never_the_state() {
    let text = spec_text(
        "counter.onnx",
        &contract_order(),
        "",
        &format!("state = [{{ input = \"s_in\", output = \"s_out\" }}]\n{COUNTING}"),
    );
    let mut a = policy(&text);
    let s = LowState::default();
    for _ in 0..3 {
        step(&mut a, &s);
    }
    assert_eq!(a.model().state_value(0), Some(&[3.0][..]));
    let mut b = policy(&text);
    assert_eq!(b.model().state_value(0), Some(&[0.0][..]), "a fresh state");
    step(&mut b, &s);
    assert_eq!(b.targets().q[0], 0.0, "b counts from zero");
    assert_eq!(
        a.model().state_value(0),
        Some(&[3.0][..]),
        "a is untouched by b"
    );
    step(&mut a, &s);
    assert_eq!(a.targets().q[0], 3.0);
    assert_eq!(
        b.model().state_value(0),
        Some(&[1.0][..]),
        "b is untouched by a"
    );
    assert_eq!(
        a.model().input_reallocations() + b.model().input_reallocations(),
        0
    );
}

fn load_err(text: &str) -> String {
    match parse(text).and_then(|s| doggy_policy::Policy::new(&s).map(|_| ())) {
        Ok(()) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_specs_fail_at_load_with_the_field_named() {
    let base = spec_text("identity12.onnx", &contract_order(), "", COUNTING);

    // A missing ONNX input.
    let gru = std::fs::read_to_string(shipped("doggybot_gru.toml"))
        .unwrap()
        .replace("input = \"h_in\"", "input = \"hidden\"")
        .replace(
            "path = \"doggybot_gru.onnx\"",
            &format!("path = \"{}\"", shipped("doggybot_gru.onnx").display()),
        );
    let e = load_err(&gru);
    assert!(
        e.contains("model.state[0].input") && e.contains("`hidden`"),
        "{e}"
    );
    assert!(e.contains("h_in"), "lists the model's inputs: {e}");
    // A model input the spec does not bind.
    let unbound = gru.replace("state = [{ input = \"hidden\", output = \"h_out\" }]", "");
    let e = load_err(&unbound);
    assert!(e.contains("`h_in` is not bound"), "{e}");
    // A missing output.
    let e = load_err(&base.replace("[model]\n", "[model]\naction = \"act\"\n"));
    assert!(e.contains("model.action") && e.contains("`act`"), "{e}");

    // Wrong sizes: 56 observations into a 12-input model.
    let e = load_err(&format!(
        "{base}[[observation]]\nterm = \"projected_gravity\"\n"
    ));
    assert!(e.contains("[1, 12]") && e.contains("[1, 15]"), "{e}");
    // A state whose output changes shape, or wrong per-joint lengths.
    let e = load_err(&base.replace("kd = 0.5", "kd = [0.5, 0.5]"));
    assert!(
        e.contains("`kd`") && e.contains("expected 12 values"),
        "{e}"
    );
    let e = load_err(&base.replace("value = [0.0, 1.0", "scale = [1.0, 2.0]\nvalue = [0.0, 1.0"));
    assert!(e.contains("observation[0] (constant).scale"), "{e}");

    // Unknown term, unknown field, unknown joint, bad period.
    let e = load_err(&base.replace("term = \"constant\"", "term = \"base_height\""));
    assert!(
        e.contains("observation[0].term") && e.contains("`base_height`") && e.contains("joint_vel"),
        "{e}"
    );
    let e = load_err(&base.replace("kd = 0.5", "kd = 0.5\ngain = 3"));
    assert!(e.contains("unknown field `gain`"), "{e}");
    let e = load_err(&base.replace("\"FL_hip\"", "\"FL_abduction\""));
    assert!(
        e.contains("joint_order[0]") && e.contains("FL_abduction"),
        "{e}"
    );
    let e = load_err(&base.replace("period_s = 0.02", "period_s = 0.0"));
    assert!(e.contains("period_s"), "{e}");
    let e = load_err(&base.replace("term = \"constant\"", "term = \"constant\"\ndecay = 0.9"));
    assert!(
        e.contains("only `target_detected` terms take `decay`"),
        "{e}"
    );
    // A missing model file.
    let e = load_err(&base.replace("identity12.onnx", "nothere.onnx"));
    assert!(
        e.contains("model.path") && e.contains("nothere.onnx"),
        "{e}"
    );
    // A file that is not there at all.
    match doggy_policy::PolicySpec::load("/nonexistent/spec.toml") {
        Err(PolicyError::Io { .. }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn nan_output_holds_the_last_good_targets_then_damps_never_panics() {
    // actions = sqrt(q − q0): NaN as soon as a joint is below its default.
    let text = spec_text(
        "sqrt12.onnx",
        &contract_order(),
        "[fault]\nhold_steps = 2\ndamping_kd = 3.0\n",
        "[[observation]]\nterm = \"joint_pos_rel\"\n",
    );
    let mut p = policy(&text);
    let mut s = LowState::default();
    s.q = [0.04; 12];
    assert!(step(&mut p, &s).ok);
    let good = p.targets().q;
    assert!((good[0] - 0.2).abs() < 1e-6);
    s.q[5] = -1.0;
    for k in 1..=2 {
        let out = step(&mut p, &s);
        assert!(!out.ok && !out.damping, "step {k}");
        assert_eq!(p.targets().q, good, "held");
        assert_eq!(p.targets().kp, [20.0; 12]);
        assert_eq!(p.counters().faults, k);
    }
    let out = step(&mut p, &s);
    assert!(out.damping, "third bad step in a row latches damping");
    assert_eq!(p.targets().kp, [0.0; 12]);
    assert_eq!(p.targets().kd, [3.0; 12]);
    assert!(p.targets().q.iter().all(|x| x.is_finite()));
    // Latched even when the output recovers, until reset.
    s.q = [0.09; 12];
    assert!(step(&mut p, &s).damping);
    assert_eq!(p.counters().damping_latches, 1);
    p.reset();
    assert!(step(&mut p, &s).ok);
    assert!((p.targets().q[0] - 0.3).abs() < 1e-6);
    assert_eq!(p.targets().kp, [20.0; 12]);
    // NaN in the robot state is just another bad step.
    s.q[0] = f32::NAN;
    assert!(!step(&mut p, &s).ok);
}

#[test]
fn targets_are_clipped_scaled_and_limited() {
    let text = spec_text("identity12.onnx", &contract_order(), "", COUNTING)
        .replace(
            "action_scale = 1.0",
            "action_scale = 0.5\naction_clip = 8.0",
        )
        .replace("upper = 100.0", "upper = 3.0");
    let mut p = policy(&text);
    step(&mut p, &LowState::default());
    assert_eq!(p.action()[9], 8.0, "raw action clipped");
    assert_eq!(p.targets().q[4], 2.0, "scaled");
    assert_eq!(p.targets().q[7], 3.0, "limited");
    assert_eq!(p.targets().q[11], 3.0);
}

fn target(seq: u64, capture_ns: u64, detected: bool) -> Target {
    let mut t = Target::default();
    t.seq = seq;
    t.capture_ns = capture_ns;
    t.publish_ns = capture_ns + 5_000_000;
    t.position = [0.7, -0.2, 0.1];
    t.detected = detected as u8;
    t.confidence = 1.0;
    t
}

#[test]
fn stale_targets_count_as_not_detected_and_confidence_decays() {
    let body = r#"
[[observation]]
term = "target_position"
[[observation]]
term = "target_detected"
[[observation]]
term = "target_detected"
decay = 0.9
[[observation]]
term = "target_height_hint"
height_offset = 0.3
[[observation]]
term = "constant"
value = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
"#;
    let text = spec_text(
        "identity12.onnx",
        &contract_order(),
        "target_max_age_s = 0.1",
        body,
    );
    let mut p = policy(&text);
    let s = LowState::default();
    let c = Command::default();
    let ms = 1_000_000u64;
    let mut run = |t: &Target, now_ms: u64| {
        let out = p.step(&Inputs {
            state: &s,
            target: Some(t),
            command: &c,
            now_ns: now_ms * ms,
        });
        (p.observation()[..6].to_vec(), *p.targets(), out)
    };
    let (obs, targets, out) = run(&target(1, 950 * ms, true), 1000);
    assert_eq!(&obs[..3], &[0.7, -0.2, 0.1]);
    assert_eq!(obs[3], 1.0, "flag");
    assert_eq!(obs[4], 1.0, "confidence on a new detection");
    assert!((obs[5] - 0.4).abs() < 1e-6, "level base: hint = offset + z");
    assert!(out.target.detected);
    assert_eq!(targets.target_capture_ns, 950 * ms);
    assert_eq!(targets.target_publish_ns, 955 * ms);
    // Same target again: the flag stays, the confidence decays.
    let (obs, _, _) = run(&target(1, 950 * ms, true), 1020);
    assert_eq!(obs[3], 1.0);
    assert!((obs[4] - 0.9).abs() < 1e-6);
    let (obs, _, _) = run(&target(1, 950 * ms, true), 1040);
    assert!((obs[4] - 0.81).abs() < 1e-6);
    // Older than 0.1 s: not detected, not stamped, position held.
    let (obs, targets, out) = run(&target(1, 950 * ms, true), 1060);
    assert_eq!((obs[3], obs[4]), (0.0, 0.0));
    assert!(!out.target.detected);
    assert_eq!(targets.target_capture_ns, 0);
    assert_eq!(&obs[..3], &[0.7, -0.2, 0.1], "last detection held");
    // A fresh "not detected" report: flag 0.
    let (obs, targets, _) = run(&target(2, 1070 * ms, false), 1080);
    assert_eq!(obs[3], 0.0);
    assert_eq!(targets.target_capture_ns, 1070 * ms);
}
