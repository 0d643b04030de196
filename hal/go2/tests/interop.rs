//! Interoperability with an independent DDS implementation: Cyclone's Python binding from
//! PyPI (its wheel bundles its own libddsc, a different Cyclone version from Debian's), with
//! the IDL types and the CRC written in Python from the facts (`python/sdk_peer.py`).
//! The peer plays the robot; [`Go2Hal`] talks to it over `lo`.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use doggy_contract::LowState as ContractState;
use doggy_go2::deploy::Phase;
use doggy_go2::remote::{Key, Remote};
use doggy_go2::{ActuationMode, Go2Config, Go2Hal, Go2Stats, STATS_SUMMARY};
use doggy_hal::{Actuation, RobotHal};
use doggy_observe::Summaries;

fn python() -> PathBuf {
    let p = std::env::var_os("DOGGY_GO2_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/var/cache/doggy-rt/venv-go2/bin/python"));
    assert!(
        p.exists(),
        "{} not found: run scripts/setup.sh (it makes the venv with PyPI's cyclonedds)",
        p.display()
    );
    p
}

#[test]
fn lowcmd_and_lowstate_interoperate_with_cyclone_python() {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python/sdk_peer.py");
    let domain = 41;
    let mut child = Command::new(python())
        .arg(&script)
        .args([
            "--domain",
            &domain.to_string(),
            "--count",
            "200",
            "--timeout",
            "40",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start the Python peer");

    let cfg = Go2Config {
        network_interface: "lo".into(),
        domain,
        actuation: ActuationMode::PdSetpoints,
        connect_timeout_s: 30.0,
        exit_damping_s: 0.0,
        sport_mode: doggy_go2::motion_switcher::SportModeConfig {
            recheck_after_s: 0.2,
            call_timeout_s: 30.0,
            ..Default::default()
        },
        ..Go2Config::default()
    };
    let sink = Summaries::default();
    let mut hal = match Go2Hal::connect(&cfg, true, sink.clone()) {
        Ok(h) => h,
        Err(e) => {
            let _ = child.kill();
            panic!("{e}");
        }
    };

    // The peer's LowState, decoded and mapped to the contract order by name.
    let mut st = ContractState::default();
    hal.read_state(&mut st).unwrap();
    let sdk_of = [3usize, 4, 5, 0, 1, 2, 9, 10, 11, 6, 7, 8];
    for (j, &k) in sdk_of.iter().enumerate() {
        let v = (k + 1) as f32;
        assert!((st.q[j] - 0.01 * v).abs() < 1e-6, "q[{j}] = {}", st.q[j]);
        assert!((st.dq[j] + 0.1 * v).abs() < 1e-6, "dq[{j}] = {}", st.dq[j]);
        assert!((st.tau_est[j] - 0.5 * v).abs() < 1e-6);
    }
    assert_eq!(st.foot_force, [11.0, 1.0, 31.0, 21.0], "FL, FR, RL, RR");
    assert_eq!(st.imu.gyro, [0.1, 0.2, 0.3]);
    assert_eq!(st.imu.accel[2], 9.81);
    let remote = Remote::from_bytes(&hal.latest().wireless_remote);
    assert!(remote.held(Key::Start) && remote.held(Key::B));
    assert!(hal.latest().crc_ok());
    assert_eq!(
        hal.phase(),
        Phase::StandUp,
        "the peer's Start key started the stand-up"
    );

    // Our LowCmd at 500 Hz until the peer has checked enough of them.
    let t0 = Instant::now();
    let status = loop {
        hal.read_state(&mut st).unwrap();
        hal.apply(Actuation::Torque(&[0.0; 12])).unwrap();
        hal.advance(2_000_000).unwrap();
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "peer never finished"
        );
        std::thread::sleep(Duration::from_millis(2));
    };
    drop(hal);
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert!(status.success(), "peer failed: {out}");
    let seen: serde_json::Value = serde_json::from_str(out.trim()).expect(&out);
    let n = seen["lowcmd_received"].as_u64().unwrap();
    assert!(n >= 200, "{seen}");
    assert_eq!(
        seen["crc_ok"].as_u64(),
        Some(n),
        "Python's CRC disagrees: {seen}"
    );
    assert_eq!(seen["crc_bad"].as_u64(), Some(0));
    assert_eq!(seen["head_ok"].as_u64(), Some(n));
    assert_eq!(seen["mode_servo_ok"].as_u64(), Some(n));
    assert_eq!(seen["stopped_12_19_ok"].as_u64(), Some(n));
    assert_eq!(seen["reserve_increasing"], true);
    // The motion switcher: the peer's sport mode was checked, released and checked off before
    // the first LowCmd; our Request_/Response_ types match the Python binding's.
    assert!(seen["ms_release_mode"].as_u64().unwrap() >= 1, "{seen}");
    assert!(seen["ms_check_mode"].as_u64().unwrap() >= 2, "{seen}");
    assert_eq!(seen["ms_other"].as_u64(), Some(0), "{seen}");
    assert_eq!(seen["lowcmd_while_sport_mode"].as_u64(), Some(0), "{seen}");
    let first = &seen["first"];
    assert_eq!(first["image_len"], 812);
    for j in 0..12 {
        assert_eq!(first["kp"][j].as_f64(), Some(40.0), "stand-up kp: {first}");
        assert_eq!(first["kd"][j].as_f64(), Some(1.0));
    }
    let stats = sink.take::<Go2Stats>(STATS_SUMMARY).unwrap();
    assert_eq!(stats.sport_mode.outcome, "released");
    assert_eq!(stats.sport_mode.found.as_deref(), Some("normal"));
    assert_eq!(stats.lowstate_crc_drops, 0);
    assert!(stats.lowstate_received > 0);
}
