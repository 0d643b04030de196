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

/// Hamilton product of (w, x, y, z) quaternions.
fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

fn qrot(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let r = qmul(
        qmul(q, [0.0, v[0], v[1], v[2]]),
        [q[0], -q[1], -q[2], -q[3]],
    );
    [r[1], r[2], r[3]]
}

#[test]
fn the_viewers_joint_frames_put_every_link_where_the_simulator_has_it() {
    use doggy_mujoco::viewer::viewer_robot;
    let dir = mesh_dir();
    let cfg = MujocoConfig {
        visual_meshes: Some(dir.path().to_path_buf()),
        initial_joint_noise_rad: 0.4,
        ..MujocoConfig::default()
    };
    let robot = viewer_robot(&cfg).expect("viewer tree");
    assert_eq!(robot.joints.len(), 12);
    assert_eq!(robot.meshes.len(), 3, "the directory's three visuals");
    assert_eq!(robot.meshes[1].body, "FR_thigh");
    let (sim, s) = run(&cfg);
    let model = sim.model();
    // Body frames of the published state (a step leaves them one integration behind qpos).
    let mut data = doggy_mujoco::Data::new(&model).expect("data");
    data.qpos_mut().copy_from_slice(sim.data().qpos());
    data.forward();
    // Compose the viewer's transforms from the base's pose and the published joint angles,
    // as Foxglove does, and compare with MuJoCo's own body frames.
    let body = |name: &str| model.body_id(name).expect("body");
    let pose_of = |b: usize| {
        let p = &data.xpos()[3 * b..3 * b + 3];
        let q = &data.xquat()[4 * b..4 * b + 4];
        ([p[0], p[1], p[2]], [q[0], q[1], q[2], q[3]])
    };
    let mut poses = std::collections::HashMap::new();
    poses.insert(robot.base.clone(), pose_of(body(&robot.base)));
    let mut worst = 0.0f64;
    for j in &robot.joints {
        let (pp, pq) = poses[&j.parent];
        let angle = f64::from(s.q[j.joint]);
        let (h, c) = ((angle / 2.0).sin(), (angle / 2.0).cos());
        let turn = [c, h * j.axis[0], h * j.axis[1], h * j.axis[2]];
        // Turning about an axis through `anchor`: x ↦ anchor + R(x − anchor).
        let ra = qrot(turn, j.anchor);
        let local: [f64; 3] = std::array::from_fn(|k| j.anchor[k] - ra[k]);
        let shift = qrot(j.rest, local);
        let offset: [f64; 3] = std::array::from_fn(|k| j.offset[k] + shift[k]);
        let w = qrot(pq, offset);
        let pos: [f64; 3] = std::array::from_fn(|k| pp[k] + w[k]);
        let quat = qmul(pq, qmul(j.rest, turn));
        let (tp, tq) = pose_of(body(&j.child));
        let dp = (0..3).map(|k| (pos[k] - tp[k]).abs()).fold(0.0, f64::max);
        let dot = (0..4).map(|k| quat[k] * tq[k]).sum::<f64>().abs();
        worst = worst.max(dp);
        assert!(dp < 1e-5, "{}: {pos:?} vs {tp:?}", j.child);
        assert!(dot > 1.0 - 1e-9, "{}: {quat:?} vs {tq:?}", j.child);
        poses.insert(j.child.clone(), (pos, quat));
    }
    assert!(worst < 1e-5, "worst link position error {worst} m");
    // The legs moved (the check compares bent joints, not the zero pose).
    assert!(s.q.iter().any(|q| q.abs() > 0.3), "{:?}", s.q);
}

#[test]
fn a_viewer_mesh_on_a_body_no_joint_moves_is_refused_by_name() {
    let dir = mesh_dir();
    std::fs::write(
        dir.path().join("visuals.toml"),
        "[[visual]]\nbody = \"ball\"\nmesh = \"part.stl\"\nxyz = [0.0, 0.0, 0.0]\nrpy = [0.0, 0.0, 0.0]\n",
    )
    .unwrap();
    let cfg = MujocoConfig {
        visual_meshes: Some(dir.path().to_path_buf()),
        ..MujocoConfig::default()
    };
    let e = doggy_mujoco::viewer::viewer_robot(&cfg).expect_err("refused");
    assert!(e.to_string().contains("`ball`"), "{e}");
}
