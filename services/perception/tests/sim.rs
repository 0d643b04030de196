//! End to end on the MuJoCo model: the ball is placed at known points in the gripper frame,
//! the back camera renders the frame, and the pipeline's target is compared with the
//! simulator's ground truth (`GroundTruth::ball_in_gripper`).

mod common;

use common::dist;
use doggy_contract::GroundTruth;
use doggy_hal::{CameraHal, RobotHal};
use doggy_mujoco::{MujocoBackend, MujocoConfig};
use doggy_mujoco_render::{CameraConfig, SimCamera};
use doggy_perception::{PerceptionConfig, Pipeline};

/// Rotates `v` by the unit quaternion `q` (w, x, y, z).
fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let u = [x, y, z];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    [0, 1, 2].map(|i| v[i] + w * t[i] + ut[i])
}

struct Rig {
    sim: MujocoBackend,
    cam: SimCamera,
    frame: Box<doggy_contract::CameraFrame>,
    truth: GroundTruth,
}

impl Rig {
    fn new() -> Self {
        let sim = MujocoBackend::open(&MujocoConfig::default(), 7).unwrap();
        let cam = SimCamera::for_backend(&sim, &CameraConfig::default(), 1).unwrap();
        Self {
            sim,
            cam,
            frame: doggy_mujoco_render::new_boxed_frame(),
            truth: GroundTruth::default(),
        }
    }

    /// Puts the ball at `g` (gripper frame), renders, and returns the true position.
    fn shoot(&mut self, g: [f64; 3], capture_ns: u64, seq: u64) -> [f64; 3] {
        let (_, quat) = self.sim.base_pose();
        let mouth = self.sim.mouth_pos();
        let off = rotate(quat, g);
        let world = [0, 1, 2].map(|i| mouth[i] + off[i]);
        self.sim.set_ball_state(world, [0.0; 3]).unwrap();
        assert!(self.sim.ground_truth(&mut self.truth));
        self.cam.capture(&mut self.frame).unwrap();
        self.frame.header.seq = seq;
        self.frame.header.capture_ns = capture_ns;
        self.frame.header.ready_ns = capture_ns;
        self.truth.ball_in_gripper.map(f64::from)
    }
}

#[test]
fn rendered_ball_is_found_within_2_cm_at_1_m_and_5_cm_at_2_5_m() {
    let mut rig = Rig::new();
    let cases: [([f64; 3], f64); 8] = [
        ([1.0, 0.0, 0.0], 0.02),
        ([1.0, 0.2, 0.1], 0.02),
        ([0.9, -0.15, -0.05], 0.02),
        ([1.1, 0.0, 0.25], 0.02),
        ([0.5, 0.05, 0.0], 0.02),
        ([2.5, 0.0, 0.0], 0.05),
        ([2.5, 0.5, 0.2], 0.05),
        ([2.4, -0.4, -0.1], 0.05),
    ];
    let mut worst = [0.0f64; 2];
    for (k, (g, tol)) in cases.into_iter().enumerate() {
        // A fresh pipeline per placement: each is a first sighting (no track, full frame).
        let mut p = Pipeline::new(&PerceptionConfig::default()).unwrap();
        let t = 1_000_000_000 + k as u64 * 1_000_000_000;
        let truth = rig.shoot(g, t, k as u64 + 1);
        let out = p.process(&rig.frame, t);
        if !out.detected() {
            let mut loose = PerceptionConfig::default();
            loose.min_contour_points = 3;
            loose.min_contour_area_px = 0.0;
            let blob = doggy_perception::detector::Detector::new(&loose)
                .unwrap()
                .detect(&rig.frame, None);
            panic!("ball at {g:?} not found: {out:?}; with no size limit: {blob:?}");
        }
        let err = dist(out.position, truth);
        let b = out.blob.unwrap();
        println!(
            "truth {:?} → {:?}: error {:.1} mm ({} contour points, {} px, {} with depth)",
            truth.map(|x| (x * 1000.0).round() / 1000.0),
            out.position.map(|x| (x * 1000.0).round() / 1000.0),
            err * 1000.0,
            b.contour_points,
            b.filled_px,
            b.valid_depth_px
        );
        let w = &mut worst[usize::from(tol > 0.02)];
        *w = w.max(err);
        assert!(err <= tol, "ball at {g:?}: error {err:.4} m > {tol}");
    }
    println!(
        "worst error: {:.1} mm near 1 m, {:.1} mm near 2.5 m",
        worst[0] * 1000.0,
        worst[1] * 1000.0
    );
}

#[test]
fn ball_out_of_view_gives_no_target() {
    let mut rig = Rig::new();
    let mut p = Pipeline::new(&PerceptionConfig::default()).unwrap();
    // Behind the robot, far to the side, and straight above: not in the camera's view.
    for (k, g) in [[-1.0, 0.0, 0.0], [0.5, 2.0, 0.0], [0.0, 0.0, 1.5]]
        .into_iter()
        .enumerate()
    {
        let t = 1_000_000_000 + k as u64 * 500_000_000;
        rig.shoot(g, t, k as u64 + 1);
        let out = p.process(&rig.frame, t);
        assert!(
            !out.detected(),
            "phantom target with the ball at {g:?}: {out:?}"
        );
    }
    assert_eq!(p.stats().blobs, 0);
}

#[test]
fn a_swinging_ball_is_tracked_frame_by_frame() {
    // 30 Hz frames of a ball swinging across the view at up to ~3 m/s, 1–1.6 m away.
    let mut rig = Rig::new();
    let mut p = Pipeline::new(&PerceptionConfig::default()).unwrap();
    let dt = 1.0 / 30.0;
    let mut errors = Vec::new();
    for k in 0..45u64 {
        let t = k as f64 * dt;
        let phase = std::f64::consts::TAU * 0.8 * t;
        let g = [1.3 + 0.3 * phase.cos(), 0.55 * phase.sin(), 0.1];
        let t_ns = 1_000_000_000 + (t * 1e9) as u64;
        let truth = rig.shoot(g, t_ns, k + 1);
        let out = p.process(&rig.frame, t_ns);
        assert!(out.detected(), "frame {k}");
        errors.push(dist(out.position, truth));
    }
    errors.sort_by(f64::total_cmp);
    let (p50, max) = (errors[errors.len() / 2], errors[errors.len() - 1]);
    println!(
        "swing: error p50 {:.1} mm, max {:.1} mm; {:?}; {:?}",
        p50 * 1000.0,
        max * 1000.0,
        p.stats(),
        p.track_stats()
    );
    assert!(p50 < 0.02 && max < 0.04);
    assert!(p.stats().windowed >= 40, "{:?}", p.stats());
}

#[test]
fn default_camera_to_gripper_transform_is_the_models() {
    // The camera's pose as the renderer placed it, expressed in the mouth frame, must be
    // the default `[perception.camera_to_gripper]`.
    let mut rig = Rig::new();
    rig.shoot([1.0, 0.0, 0.0], 1, 1);
    let (pos, mat) = rig.cam.renderer().camera_pose();
    let q = rig.truth.base_quat.map(f64::from);
    let inv = [q[0], -q[1], -q[2], -q[3]];
    let mouth = rig.sim.mouth_pos();
    let t = rotate(inv, [0, 1, 2].map(|i| pos[i] - mouth[i]));
    // MuJoCo camera axes (columns): x right, y up, z back. Optical: x right, y down, z fwd.
    let col = |j: usize, sign: f64| rotate(inv, [0, 1, 2].map(|i| sign * mat[3 * i + j]));
    let optical = [col(0, 1.0), col(1, -1.0), col(2, -1.0)];
    let want = PerceptionConfig::default()
        .camera_to_gripper
        .transform()
        .unwrap();
    println!("camera in the gripper frame: {t:?}, optical axes {optical:?}");
    assert!(dist(t, want.translation) < 1e-4, "{t:?}");
    for (j, axis) in optical.iter().enumerate() {
        let w = [0, 1, 2].map(|i| want.rotation.0[i][j]);
        assert!(dist(*axis, w) < 1e-4, "optical axis {j}: {axis:?} vs {w:?}");
    }
}

#[test]
fn calibration_on_rendered_frames_recovers_a_perturbed_camera_pose() {
    // The configured pose is off by 3 cm and a few degrees; the ball is placed at known
    // mouth-frame points, the detector (with the wrong pose) finds it in each rendered frame,
    // its camera-frame position is read back through the configured pose, as
    // `doggy-rt calibrate-camera` does, and the solve must land on the model's true pose.
    use doggy_perception::calibrate::{solve, Correspondence};
    let truth = PerceptionConfig::default()
        .camera_to_gripper
        .transform()
        .unwrap();
    let mut wrong = PerceptionConfig::default();
    wrong.camera_to_gripper.translation_m = [-0.37, 0.015, 0.13];
    wrong.camera_to_gripper.rpy_deg = [2.0, 11.0, -3.0];
    let configured = wrong.camera_to_gripper.transform().unwrap();
    let mut rig = Rig::new();
    let mut points = Vec::new();
    for (k, x) in [0.5, 0.8, 1.1].into_iter().enumerate() {
        for (l, (y, z)) in [(0.0, 0.0), (0.2, 0.05), (-0.2, 0.05), (0.0, 0.2)]
            .into_iter()
            .enumerate()
        {
            let mouth = [x, y * x, z];
            let n = (k * 4 + l) as u64;
            let t = 1_000_000_000 * (n + 1);
            rig.shoot(mouth, t, n + 1);
            let mut p = Pipeline::new(&wrong).unwrap();
            let out = p.process(&rig.frame, t);
            assert!(out.detected(), "ball at {mouth:?} not found");
            points.push(Correspondence {
                camera_m: configured.inverse().apply(out.position),
                mouth_m: mouth,
            });
        }
    }
    let fit = solve(&points).unwrap();
    let dt = dist(fit.transform.translation, truth.translation);
    let da = fit.rotation_error_deg(&truth.rotation);
    let before =
        doggy_perception::calibrate::angle_between_deg(&configured.rotation, &truth.rotation);
    println!(
        "{} points: RMS {:.1} mm; translation error {:.1} mm, rotation error {:.3}° (configured: {:.1} mm, {:.2}°)",
        points.len(),
        fit.rms_m * 1e3,
        dt * 1e3,
        da,
        dist(configured.translation, truth.translation) * 1e3,
        before
    );
    assert!(dt < 0.005, "translation off by {:.1} mm", dt * 1e3);
    assert!(da < 0.5, "rotation off by {da:.2}°");
}
