//! The bodies of doggy-rt's fuzz targets, shared by the cargo-fuzz binaries in
//! `fuzz_targets/` and by the corpus replay test (`runtime/cli/tests/fuzz_corpus.rs`, which
//! includes this file as a module). Each takes arbitrary bytes; a panic is a bug: parsers and
//! decoders must return errors.

use doggy_contract::{
    CameraHeader, JointTargets, LowState, CAMERA_PIXELS, MODE_DAMPING, NUM_JOINTS,
};
use doggy_safety::{Demand, Limits, SafetyConfig, Supervisor};

/// Go2-like capabilities (ranges, 30 N·m sim cap, velocity limits) for the supervisor checks.
pub fn go2_caps() -> doggy_hal::Capabilities {
    doggy_hal::Capabilities {
        backend: "fuzz",
        simulated: true,
        has_camera: false,
        accepts_pd_setpoints: false,
        torque_limit: std::array::from_fn(|i| if i % 3 == 2 { 30.0 } else { 23.7 }),
        joint_range: std::array::from_fn(|i| match i % 3 {
            0 => (-std::f32::consts::FRAC_PI_3, std::f32::consts::FRAC_PI_3),
            1 => (-std::f32::consts::FRAC_PI_2, 3.4907),
            _ => (-2.7227, -0.8378),
        }),
        velocity_limit: std::array::from_fn(|i| if i % 3 == 2 { 20.07 } else { 30.1 }),
    }
}

/// The runtime config parser and every validation `doggy-rt start` runs before it opens a
/// backend.
pub fn config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(cfg) = doggy_rt::config::RuntimeConfig::parse(text, "fuzz.toml") else {
        return;
    };
    let _ = cfg.stand.validate();
    let _ = cfg.stand.default_pose();
    let _ = cfg.camera.validate();
    let _ = cfg.perception.validate();
    let _ = cfg.mujoco.validate();
    let _ = cfg.mujoco.scenario(&cfg.mujoco.scenario);
    let _ = doggy_sched::Schedule::from_configs(cfg.schedule.iter().map(|(k, v)| (k.as_str(), v)));
    // A config that parsed has a valid [safety]: the limits always resolve.
    assert!(Limits::new(&go2_caps(), &cfg.safety).is_ok());
}

/// The policy spec parser (TOML text → validated, resolved spec).
pub fn policy_spec(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(spec) = doggy_policy::PolicySpec::parse(text) {
        let _ = spec.period_ns();
        let _ = spec.model_path();
        assert!(
            spec.resolve().is_ok(),
            "parse accepted a spec that does not resolve"
        );
    }
}

/// LowState decoding (bytemuck + plausibility), then the same bytes as raw state and targets
/// through the supervisor: the torque limit must hold for any bit pattern.
pub fn low_state(data: &[u8]) {
    if let Ok(s) = doggy_safety::wire::decode_low_state(data) {
        assert_eq!(bytemuck::bytes_of(&s), data, "decoding is not exact");
        assert!(doggy_safety::wire::check_low_state(&s).is_ok());
    }
    let n = std::mem::size_of::<LowState>();
    let m = std::mem::size_of::<JointTargets>();
    if data.len() < n + m {
        return;
    }
    let state: LowState = bytemuck::pod_read_unaligned(&data[..n]);
    let targets: JointTargets = bytemuck::pod_read_unaligned(&data[n..n + m]);
    let caps = go2_caps();
    let cfg = SafetyConfig::default();
    let mut sup = Supervisor::new(Limits::new(&caps, &cfg).expect("default limits"));
    let demand = match data.get(n + m) {
        Some(0) => Demand::Idle { kd: 1.0 },
        Some(1) => Demand::Hold(&targets),
        _ => Demand::Follow(&targets),
    };
    let mut tau = [0.0f32; NUM_JOINTS];
    for tick in 0..2 {
        let d = sup.step(&state, demand, tick, &mut tau);
        for (i, (t, limit)) in tau.iter().zip(caps.torque_limit).enumerate() {
            assert!(t.is_finite() && t.abs() <= limit, "joint {i}: {t}");
        }
        if sup.latched().is_some() {
            assert_eq!(d.mode, MODE_DAMPING);
        }
    }
}

/// Camera frame header decoding and validation.
pub fn camera_header(data: &[u8]) {
    if let Ok(h) = doggy_safety::wire::decode_camera_header(data) {
        assert_eq!(bytemuck::bytes_of(&h), data, "decoding is not exact");
        let (w, hh) = (h.width as usize, h.height as usize);
        assert!(w * hh <= CAMERA_PIXELS);
        assert!(h.fx.is_finite() && h.fx > 0.0 && h.fy.is_finite() && h.fy > 0.0);
        assert!(h.depth_scale.is_finite() && h.depth_scale > 0.0);
        assert!(h.ready_ns >= h.capture_ns);
    }
    let n = std::mem::size_of::<CameraHeader>();
    if data.len() >= n {
        let h: CameraHeader = bytemuck::pod_read_unaligned(&data[..n]);
        let _ = doggy_safety::wire::check_camera_header(&h);
    }
}
