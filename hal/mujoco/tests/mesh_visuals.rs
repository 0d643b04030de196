//! `[mujoco] visual_meshes`: the robot's mesh visuals (Unitree's Go2 meshes in a real setup)
//! dress the built-in model without changing its physics — no mass, no collision — and a bad
//! mesh directory is one clear error.

mod common;

use std::path::Path;

use doggy_contract::LowState;
use doggy_hal::RobotHal;
use doggy_mujoco::{MujocoBackend, MujocoConfig, DRESSED_PRIMITIVE_GROUP, MESH_VISUAL_GROUP};

fn mesh_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("part.stl"), common::tetra_stl()).unwrap();
    std::fs::write(
        dir.path().join("visuals.toml"),
        r#"
[[visual]]
body = "base"
mesh = "part.stl"
xyz = [0.0, 0.0, 0.0]
rpy = [0.0, 0.0, 0.0]

[[visual]]
body = "FR_thigh"
mesh = "part.stl"
xyz = [0.0, 0.0, -0.1]
rpy = [3.1415, 0.0, 0.0]

[[visual]]
body = "RR_calf"
mesh = "part.stl"
xyz = [0.0, 0.0, -0.213]
rpy = [3.1415, 3.1415, 0.0]
"#,
    )
    .unwrap();
    dir
}

/// A geom's (contype, conaffinity, group).
type GeomFacts = (i32, i32, i32);

/// Masses and inertias of every body, and the geoms' collision masks and groups.
fn model_facts(sim: &MujocoBackend) -> (Vec<f64>, Vec<f64>, Vec<GeomFacts>) {
    let model = sim.model();
    // SAFETY: the model is a valid compiled mjModel; these arrays have the sizes MuJoCo gives.
    unsafe {
        let m = &*model.as_ptr();
        let nbody = m.nbody as usize;
        let ngeom = m.ngeom as usize;
        let mass = std::slice::from_raw_parts(m.body_mass, nbody).to_vec();
        let inertia = std::slice::from_raw_parts(m.body_inertia, 3 * nbody).to_vec();
        let geoms = (0..ngeom)
            .map(|g| {
                (
                    *m.geom_contype.add(g),
                    *m.geom_conaffinity.add(g),
                    *m.geom_group.add(g),
                )
            })
            .collect();
        (mass, inertia, geoms)
    }
}

fn run(cfg: &MujocoConfig) -> (MujocoBackend, LowState) {
    let mut sim = MujocoBackend::open(cfg, 7).unwrap();
    common::run_pd(&mut sim, &common::stand_targets(35.0, 0.6), 1500);
    let mut s = LowState::default();
    sim.read_state(&mut s).unwrap();
    (sim, s)
}

#[test]
fn mesh_visuals_change_how_the_robot_looks_and_nothing_of_how_it_moves() {
    let dir = mesh_dir();
    let plain = MujocoConfig::default();
    let dressed = MujocoConfig {
        visual_meshes: Some(dir.path().to_path_buf()),
        ..MujocoConfig::default()
    };
    let (a, sa) = run(&plain);
    let (b, sb) = run(&dressed);
    let (mass_a, inertia_a, geoms_a) = model_facts(&a);
    let (mass_b, inertia_b, geoms_b) = model_facts(&b);
    assert_eq!(mass_a, mass_b, "no body got heavier");
    assert_eq!(inertia_a, inertia_b);
    assert_eq!(geoms_b.len(), geoms_a.len() + 3, "one geom per visual");
    let added: Vec<_> = geoms_b
        .iter()
        .filter(|g| g.2 == MESH_VISUAL_GROUP as i32)
        .collect();
    assert_eq!(added.len(), 3, "{geoms_b:?}");
    assert!(
        added.iter().all(|g| g.0 == 0 && g.1 == 0),
        "they never collide"
    );
    // The dressed bodies' primitives move to a group the chase view hides under the meshes,
    // the gripper and the ball stay where every view draws them; collision masks untouched.
    let id = |sim: &MujocoBackend, name: &str| sim.model().geom_id(name).unwrap();
    assert_eq!(geoms_b[id(&b, "trunk")].2, DRESSED_PRIMITIVE_GROUP as i32);
    for name in ["mouth_back", "ball", "floor"] {
        assert_eq!(geoms_b[id(&b, name)].2, geoms_a[id(&a, name)].2, "{name}");
    }
    let masks = |geoms: &[GeomFacts]| {
        let mut m: Vec<(i32, i32)> = geoms
            .iter()
            .filter(|g| g.2 != MESH_VISUAL_GROUP as i32)
            .map(|g| (g.0, g.1))
            .collect();
        m.sort();
        m
    };
    assert_eq!(
        masks(&geoms_a),
        masks(&geoms_b),
        "collision masks unchanged"
    );
    // 3 s of standing under the PD: the same robot state to the bit.
    assert_eq!(sa, sb);
}

#[test]
fn a_mesh_directory_that_does_not_fit_is_one_clear_error() {
    let dir = mesh_dir();
    let open = |d: &Path| {
        let cfg = MujocoConfig {
            visual_meshes: Some(d.to_path_buf()),
            ..MujocoConfig::default()
        };
        MujocoBackend::open(&cfg, 1)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };
    std::fs::remove_file(dir.path().join("part.stl")).unwrap();
    assert!(
        open(dir.path()).contains("part.stl is missing"),
        "{}",
        open(dir.path())
    );
    let empty = tempfile::tempdir().unwrap();
    assert!(
        open(empty.path()).contains("visuals.toml"),
        "{}",
        open(empty.path())
    );
    let other = mesh_dir();
    let toml = std::fs::read_to_string(other.path().join("visuals.toml")).unwrap();
    std::fs::write(
        other.path().join("visuals.toml"),
        toml.replace("RR_calf", "tail"),
    )
    .unwrap();
    assert!(
        open(other.path()).contains("no body `tail`"),
        "{}",
        open(other.path())
    );
}
