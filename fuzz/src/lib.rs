//! The bodies of doggy-rt's fuzz targets, shared by the cargo-fuzz binaries in
//! `fuzz_targets/` and by the corpus replay test (`runtime/app/tests/fuzz_corpus.rs`, which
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
        pd_on_motors: false,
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
    let Ok(cfg) = doggy_app::config::RuntimeConfig::parse(text, "fuzz.toml") else {
        return;
    };
    let _ = cfg.stand.validate();
    let _ = cfg.stand.default_pose();
    let _ = cfg.camera.validate();
    let _ = cfg.perception.validate();
    let _ = cfg.mujoco.validate();
    let _ = cfg.mujoco.scenario(&cfg.mujoco.scenario);
    let _ = cfg.isolate.validate();
    let _ = cfg.go2.validate();
    let schedule =
        doggy_sched::Schedule::from_configs(cfg.schedule.iter().map(|(k, v)| (k.as_str(), v)));
    // A config that parsed has a valid [safety]: the limits always resolve.
    assert!(Limits::new(&go2_caps(), &cfg.safety).is_ok());
    // No conversion wraps: every accepted time is the exact product, in 128 bits, of what the
    // file says; a product that does not fit in 64 bits is refused, never wrapped.
    if let Ok(schedule) = &schedule {
        for spec in schedule.tasks() {
            let c = &cfg.schedule[&spec.name];
            assert_eq!(u128::from(spec.phase_ns), u128::from(c.phase_us) * 1000);
            if let Some(d) = c.deadline_us {
                assert_eq!(u128::from(spec.deadline_ns), u128::from(d) * 1000);
            }
            assert!(spec.phase_ns < spec.period_ns && spec.deadline_ns <= spec.period_ns);
        }
        let policy_ns = schedule.task("policy").map_or(20_000_000, |t| t.period_ns);
        let exact = |periods: u32| u128::from(periods) * u128::from(policy_ns);
        match cfg.safety.target_watchdog_ns(policy_ns) {
            Ok((hold, damp)) => {
                assert_eq!(u128::from(hold), exact(cfg.safety.hold_after_periods));
                assert_eq!(u128::from(damp), exact(cfg.safety.damp_after_periods));
            }
            Err(_) => assert!(exact(cfg.safety.damp_after_periods) > u128::from(u64::MAX)),
        }
    }
    assert_eq!(
        u128::from(cfg.safety.max_state_age_ns()),
        u128::from(cfg.safety.max_state_age_ms) * 1_000_000
    );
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

/// The Go2 SDK's DDS images (`rt/lowcmd`, `rt/lowstate`) from raw bytes, then what the Go2
/// backend does with a state: remote keys into the deploy state machine, its fault checks, the
/// command it produces, written into a `LowCmd` in both actuation modes.
///
/// Layout: byte 0 picks the message (bit 0: 0 LowCmd, 1 LowState) and the time between states
/// (bits 1–7, × 20 ms); bytes 1–3 say which byte of each sealed image to corrupt and how; the
/// rest is one or more images (the last one zero-padded). Returns the deploy phase after each
/// state (empty for commands), so a test can tell how deep a seed reaches.
pub fn go2_wire(data: &[u8]) -> Vec<&'static str> {
    use doggy_go2::wire::{LowCmd, LowState as SdkState};
    let [how, at_lo, at_hi, mask, rest @ ..] = data else {
        return Vec::new();
    };
    let corrupt = (usize::from(u16::from_le_bytes([*at_lo, *at_hi])), *mask);
    if how & 1 == 0 {
        for chunk in rest.chunks(std::mem::size_of::<LowCmd>()).take(4) {
            sdk_image(chunk, corrupt, LowCmd::decode, LowCmd::seal);
        }
        return Vec::new();
    }
    let states: Vec<SdkState> = rest
        .chunks(std::mem::size_of::<SdkState>())
        .take(8)
        .map(|chunk| sdk_image(chunk, corrupt, SdkState::decode, SdkState::seal))
        .collect();
    go2_deploy(&states, u64::from(how >> 1) * 20_000_000)
}

/// Decoding `chunk` refuses it or round-trips exactly; the chunk sealed (zero-padded to the
/// image size) decodes; the sealed image with one byte changed is refused unless that byte is
/// padding (which the SDK's CRC counts as zero). Returns the sealed image.
fn sdk_image<T: bytemuck::Pod, E>(
    chunk: &[u8],
    (at, mask): (usize, u8),
    decode: fn(&[u8]) -> Result<T, E>,
    seal: fn(&mut T),
) -> T {
    if let Ok(m) = decode(chunk) {
        assert_eq!(bytemuck::bytes_of(&m), chunk, "decoding is not exact");
    }
    let mut sealed = T::zeroed();
    bytemuck::bytes_of_mut(&mut sealed)[..chunk.len()].copy_from_slice(chunk);
    seal(&mut sealed);
    let Ok(back) = decode(bytemuck::bytes_of(&sealed)) else {
        panic!("a sealed image does not decode");
    };
    assert_eq!(bytemuck::bytes_of(&back), bytemuck::bytes_of(&sealed));
    let mut bytes = bytemuck::bytes_of(&sealed).to_vec();
    let at = at % bytes.len();
    bytes[at] ^= mask.max(1);
    if let Ok(mut m) = decode(&bytes) {
        seal(&mut m);
        assert_eq!(
            bytemuck::bytes_of(&m),
            bytemuck::bytes_of(&sealed),
            "byte {at} changed a field and passed the CRC"
        );
    }
    sealed
}

/// A sequence of valid (sealed) states through the Go2 deploy layer, as `Go2Hal` drives it:
/// whatever the states say, every motor command is finite, torques stay within the limits, and
/// damping / zero torque send no position gain.
/// The context of a failed motor-command assertion, formatted lazily.
struct Why<'a>(
    doggy_go2::deploy::Phase,
    bool,
    usize,
    &'a doggy_go2::wire::MotorCmd,
);

impl std::fmt::Display for Why<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Why(phase, torque_mode, joint, m) = self;
        write!(
            f,
            "{phase:?}, torque mode {torque_mode}, joint {joint}: {m:?}"
        )
    }
}

fn go2_deploy(states: &[doggy_go2::wire::LowState], dt_ns: u64) -> Vec<&'static str> {
    use doggy_go2::deploy::{Deploy, DeployConfig, JointCmd, Phase};
    use doggy_go2::hal::{fill_motor_cmds, MeasuredJoints};
    use doggy_go2::remote::Remote;
    use doggy_go2::wire::{LowCmd, POS_STOP_F, VEL_STOP_F};
    let to_sdk = doggy_go2::joints::contract_to_sdk();
    let caps = doggy_go2::hal::capabilities(doggy_go2::ActuationMode::Torque);
    let torque_limit = caps.torque_limit;
    let cfg = DeployConfig::default();
    let mut deploy = Deploy::new(cfg.clone()).with_joint_range(caps.joint_range);
    let mut phases = Vec::new();
    let feet_to_sdk = doggy_go2::joints::contract_feet_to_sdk();
    let mut supervisor =
        Supervisor::new(Limits::new(&caps, &SafetyConfig::default()).expect("default limits"));
    let mut state = LowState::default();
    let mut pd_torque = [0.0f32; NUM_JOINTS];
    for (tick, s) in states.iter().enumerate() {
        let motor = |j: usize| &s.motor_state[to_sdk[j]];
        doggy_go2::hal::to_contract_state(s, &to_sdk, &feet_to_sdk, &mut state);
        let (q, dq) = (state.q, state.dq);
        let remote = Remote::from_bytes(&s.wireless_remote);
        let v = remote.velocity(0.1, [1.0, 0.5, 2.0]);
        assert!(
            v.iter().zip([1.0, 0.5, 2.0]).all(|(v, m)| v.abs() <= m),
            "{v:?}"
        );
        deploy.on_keys(remote.keys, &q);
        if deploy.phase() == Phase::StandUp {
            // The ramp's first set-point is the measured pose clamped into the joint range.
            let start = deploy.command(&q, None).q;
            for (j, (s, (lo, hi))) in start.iter().zip(caps.joint_range).enumerate() {
                assert!(
                    s.is_finite()
                        && *s >= lo.min(cfg.stand_pose[j])
                        && *s <= hi.max(cfg.stand_pose[j]),
                    "ramp joint {j}: {s}"
                );
            }
        }
        // The PD tick's supervisor on the same state (the stand pose as targets); its latch
        // reaches the deploy machine as `Go2Hal::safety_latched` does.
        let stand = JointTargets {
            q: cfg.stand_pose,
            kp: [35.0; NUM_JOINTS],
            kd: [0.6; NUM_JOINTS],
            ..JointTargets::default()
        };
        supervisor.step(&state, Demand::Follow(&stand), tick as u64, &mut pd_torque);
        if let Some(t) = supervisor.latched() {
            deploy.on_fault(doggy_go2::deploy::Fault::Supervisor(t.cause));
            assert_eq!(deploy.phase(), Phase::Damping);
        }
        // The runtime's command: any bit pattern (the raw fields of the same motors).
        let policy = JointCmd {
            q: std::array::from_fn(|j| motor(j).q_raw),
            dq: std::array::from_fn(|j| motor(j).dq_raw),
            kp: std::array::from_fn(|j| motor(j).ddq),
            kd: std::array::from_fn(|j| motor(j).ddq_raw),
            tau: std::array::from_fn(|j| f32::from_bits(motor(j).reserve[0])),
        };
        deploy.check_command(&policy);
        let jc = deploy.command(&q, Some(&policy));
        let phase = deploy.phase();
        for torque_mode in [false, true] {
            let mut cmd = LowCmd::new();
            let now = MeasuredJoints {
                q: &q,
                dq: &dq,
                torque_limit: &torque_limit,
            };
            fill_motor_cmds(&mut cmd, &jc, torque_mode, &now, &to_sdk);
            for (j, &k) in to_sdk.iter().enumerate() {
                let m = &cmd.motor_cmd[k];
                // Formatted only when an assertion fails (this runs 192 times per input).
                let what = Why(phase, torque_mode, j, m);
                assert!(
                    [m.q, m.dq, m.kp, m.kd, m.tau].iter().all(|v| v.is_finite()),
                    "{what}"
                );
                assert!(m.tau.abs() <= torque_limit[j], "{what}");
                assert!(m.kp >= 0.0 && m.kd >= 0.0, "{what}");
                if matches!(phase, Phase::Damping | Phase::ZeroTorque) && !torque_mode {
                    assert_eq!((m.kp, m.q), (0.0, POS_STOP_F), "{what}");
                }
                if phase == Phase::Damping && !torque_mode {
                    assert_eq!((m.kd, m.dq), (cfg.damping_kd, 0.0), "{what}");
                }
                if m.kd == 0.0 && !torque_mode {
                    assert_eq!(m.dq, VEL_STOP_F, "{what}");
                }
            }
        }
        deploy.advance_ns(dt_ns);
        phases.push(deploy.phase().as_str());
    }
    phases
}
