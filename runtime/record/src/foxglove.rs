//! Foxglove's well-known message schemas (JSON encoding) that make a recording show the robot:
//! `foxglove.FrameTransforms` for the 3-D panel, `foxglove.CompressedImage` and
//! `foxglove.CameraCalibration` for the image panel.
//!
//! Frames: `world` → `base` (the robot's pose), `base` → `camera` (the RGB-D camera's optical
//! frame: x right, y down, z forward, as Foxglove and [`CameraHeader`] expect), `base` →
//! `mouth` (the gripper's opening), `world` → `ball`; with a [`RobotModel`], each link of the
//! legs from its joint angle (`base` → `FL_hip` → `FL_thigh` → …) and a
//! `foxglove.SceneUpdate` that draws the robot's meshes in those frames.

use base64::Engine as _;
use doggy_contract::{CameraHeader, GroundTruth, LowState};
use glam::{DMat3, DQuat, DVec3};
use serde_json::{json, Value};

/// Schema name of frame transforms.
pub const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
/// Schema name of compressed images.
pub const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";
/// Schema name of camera calibrations.
pub const CAMERA_CALIBRATION: &str = "foxglove.CameraCalibration";
/// Schema name of 3-D scene updates.
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
/// Media type of the robot's meshes.
pub const STL: &str = "model/stl";

fn time_schema() -> Value {
    json!({
        "type": "object",
        "properties": {
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        }
    })
}

fn xyz_schema(keys: &[&str]) -> Value {
    let props: serde_json::Map<String, Value> = keys
        .iter()
        .map(|k| (k.to_string(), json!({ "type": "number" })))
        .collect();
    json!({ "type": "object", "properties": props })
}

/// JSON Schema of `foxglove.FrameTransforms`.
pub fn frame_transforms_schema() -> Value {
    json!({
        "title": FRAME_TRANSFORMS,
        "type": "object",
        "properties": {
            "transforms": {
                "type": "array",
                "items": {
                    "title": "foxglove.FrameTransform",
                    "type": "object",
                    "properties": {
                        "timestamp": time_schema(),
                        "parent_frame_id": { "type": "string" },
                        "child_frame_id": { "type": "string" },
                        "translation": xyz_schema(&["x", "y", "z"]),
                        "rotation": xyz_schema(&["x", "y", "z", "w"])
                    }
                }
            }
        }
    })
}

/// JSON Schema of `foxglove.CompressedImage` (`data` is base64 text in JSON).
pub fn compressed_image_schema() -> Value {
    json!({
        "title": COMPRESSED_IMAGE,
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "frame_id": { "type": "string" },
            "data": { "type": "string", "contentEncoding": "base64" },
            "format": { "type": "string" }
        }
    })
}

/// JSON Schema of `foxglove.CameraCalibration`.
pub fn camera_calibration_schema() -> Value {
    let numbers =
        |n: usize| json!({ "type": "array", "items": { "type": "number" }, "maxItems": n });
    json!({
        "title": CAMERA_CALIBRATION,
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "frame_id": { "type": "string" },
            "width": { "type": "integer" },
            "height": { "type": "integer" },
            "distortion_model": { "type": "string" },
            "D": { "type": "array", "items": { "type": "number" } },
            "K": numbers(9),
            "R": numbers(9),
            "P": numbers(12)
        }
    })
}

/// A Foxglove time from ns.
pub fn time(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

/// Where the RGB-D camera sits on the base: its optical frame's origin and orientation in
/// the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraMount {
    /// Optical centre in the base frame, m.
    pub position: [f64; 3],
    /// Rotation base ← optical frame.
    pub rotation: DQuat,
}

impl CameraMount {
    /// From a MuJoCo camera's `pos` and `xyaxes` in its body (the base): MuJoCo cameras look
    /// along −z with +y up, the optical frame looks along +z with +y down.
    pub fn from_mujoco_xyaxes(pos: [f64; 3], xyaxes: [f64; 6]) -> Self {
        let x = DVec3::from_slice(&xyaxes[..3]).normalize();
        let y = DVec3::from_slice(&xyaxes[3..]).normalize();
        let z = x.cross(y);
        let optical = DMat3::from_cols(x, -y, -z);
        Self {
            position: pos,
            rotation: DQuat::from_mat3(&optical),
        }
    }

    /// The built-in model's `depth_camera` (`doggy_mujoco`'s Go2 + gripper MJCF): on a post
    /// on the back, 15° down.
    pub fn builtin() -> Self {
        Self::from_mujoco_xyaxes([-0.04, 0.0, 0.14], [0.0, -1.0, 0.0, 0.2588, 0.0, 0.9659])
    }
}

fn transform(ns: u64, parent: &str, child: &str, t: DVec3, r: DQuat) -> Value {
    json!({
        "timestamp": time(ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": { "x": t.x, "y": t.y, "z": t.z },
        "rotation": { "x": r.x, "y": r.y, "z": r.z, "w": r.w }
    })
}

fn quat_wxyz(q: [f32; 4]) -> DQuat {
    let q = DQuat::from_xyzw(q[1] as f64, q[2] as f64, q[3] as f64, q[0] as f64);
    if q.length_squared() > 0.0 {
        q.normalize()
    } else {
        DQuat::IDENTITY
    }
}

fn v3(a: [f32; 3]) -> DVec3 {
    DVec3::new(a[0] as f64, a[1] as f64, a[2] as f64)
}

/// Every frame from one ground-truth sample (simulation): base, camera, mouth, ball.
pub fn transforms_from_truth(ns: u64, g: &GroundTruth, mount: &CameraMount) -> Value {
    let base = v3(g.base_pos);
    let rot = quat_wxyz(g.base_quat);
    let mouth_in_base = rot.inverse() * (v3(g.mouth_pos) - base);
    json!({ "transforms": [
        transform(ns, "world", "base", base, rot),
        transform(ns, "base", "camera", DVec3::from_array(mount.position), mount.rotation),
        transform(ns, "base", "mouth", mouth_in_base, DQuat::IDENTITY),
        transform(ns, "world", "ball", v3(g.ball_pos), DQuat::IDENTITY),
    ]})
}

/// Frames from the robot's own state (a real robot: no ground truth): the base's orientation
/// from the IMU over the world origin, and the camera on it.
pub fn transforms_from_state(ns: u64, s: &LowState, mount: &CameraMount) -> Value {
    json!({ "transforms": [
        transform(ns, "world", "base", DVec3::ZERO, quat_wxyz(s.imu.quat)),
        transform(ns, "base", "camera", DVec3::from_array(mount.position), mount.rotation),
    ]})
}

/// The camera's intrinsics at `scale` (1 = the frame's own size).
pub fn camera_calibration(ns: u64, h: &CameraHeader, scale: u32) -> Value {
    let s = 1.0 / scale.max(1) as f64;
    let (fx, fy) = (h.fx as f64 * s, h.fy as f64 * s);
    // Pixel centres at integer coordinates: scaling by s maps centre c to (c + 0.5)·s − 0.5.
    let cx = (h.cx as f64 + 0.5) * s - 0.5;
    let cy = (h.cy as f64 + 0.5) * s - 0.5;
    json!({
        "timestamp": time(ns),
        "frame_id": "camera",
        "width": h.width / scale.max(1),
        "height": h.height / scale.max(1),
        "distortion_model": "plumb_bob",
        "D": [0.0, 0.0, 0.0, 0.0, 0.0],
        "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    })
}

/// The robot a 3-D panel draws: its legs' joints as frames and its meshes in them. Frame
/// names are the model's body names, the floating base's called `base`.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    /// Actuated joints, parents before children.
    pub joints: Vec<ModelJoint>,
    /// Meshes, each in a frame of `joints` (or `base`).
    pub meshes: Vec<ModelMesh>,
}

/// One joint: the transform parent → child at angle q is the child's offset, its rest
/// orientation, then the turn by q about `axis` through `anchor` (both in the child's frame).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelJoint {
    /// Index of its angle in `LowState::q`.
    pub joint: usize,
    /// Parent frame.
    pub parent: String,
    /// Child frame (the link it moves).
    pub child: String,
    /// Child origin in the parent at zero angle, m.
    pub offset: DVec3,
    /// Child orientation in the parent at zero angle.
    pub rest: DQuat,
    /// Hinge axis (unit).
    pub axis: DVec3,
    /// A point on the hinge axis.
    pub anchor: DVec3,
}

/// One mesh (binary STL) placed in a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMesh {
    /// The frame it is drawn in.
    pub frame: String,
    /// Origin in the frame.
    pub position: DVec3,
    /// Orientation in the frame.
    pub rotation: DQuat,
    /// The mesh, binary STL.
    pub stl: Vec<u8>,
}

impl ModelJoint {
    /// The transform parent → child at angle `q` (rad): (translation, rotation).
    pub fn at(&self, q: f64) -> (DVec3, DQuat) {
        let turn = DQuat::from_axis_angle(self.axis.normalize_or_zero(), q);
        // Turning about an axis through the anchor: x ↦ anchor + R(x − anchor).
        let shift = self.anchor - turn * self.anchor;
        (self.offset + self.rest * shift, self.rest * turn)
    }
}

/// The legs' frames at joint angles `q` (contract order).
pub fn joint_transforms(ns: u64, q: &[f32], robot: &RobotModel) -> Value {
    let transforms: Vec<Value> = robot
        .joints
        .iter()
        .map(|j| {
            let angle = q.get(j.joint).copied().unwrap_or(0.0) as f64;
            let (t, r) = j.at(angle);
            transform(ns, &j.parent, &j.child, t, r)
        })
        .collect();
    json!({ "transforms": transforms })
}

fn pose(p: DVec3, q: DQuat) -> Value {
    json!({
        "position": { "x": p.x, "y": p.y, "z": p.z },
        "orientation": { "x": q.x, "y": q.y, "z": q.z, "w": q.w }
    })
}

/// The robot's meshes as one `foxglove.SceneUpdate`: an entity per frame (`robot/<frame>`),
/// locked to it, lasting until replaced; the meshes grey, as in the chase view.
pub fn robot_scene(ns: u64, robot: &RobotModel) -> Value {
    let mut frames: Vec<&str> = Vec::new();
    for m in &robot.meshes {
        if !frames.contains(&m.frame.as_str()) {
            frames.push(&m.frame);
        }
    }
    let entities: Vec<Value> = frames
        .iter()
        .map(|frame| {
            let models: Vec<Value> = robot
                .meshes
                .iter()
                .filter(|m| m.frame == *frame)
                .map(|m| {
                    json!({
                        "pose": pose(m.position, m.rotation),
                        "scale": { "x": 1.0, "y": 1.0, "z": 1.0 },
                        "color": { "r": 0.22, "g": 0.22, "b": 0.24, "a": 1.0 },
                        "override_color": true,
                        "url": "",
                        "media_type": STL,
                        "data": base64::engine::general_purpose::STANDARD.encode(&m.stl),
                    })
                })
                .collect();
            json!({
                "timestamp": time(ns),
                "frame_id": frame,
                "id": format!("robot/{frame}"),
                "lifetime": { "sec": 0, "nsec": 0 },
                "frame_locked": true,
                "metadata": [],
                "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
                "lines": [], "triangles": [], "texts": [],
                "models": models,
            })
        })
        .collect();
    json!({ "deletions": [], "entities": entities })
}

/// JSON Schema of `foxglove.SceneUpdate` (the parts [`robot_scene`] fills; `data` is base64
/// text in JSON).
pub fn scene_update_schema() -> Value {
    let xyz = xyz_schema(&["x", "y", "z"]);
    let pose = json!({
        "type": "object",
        "properties": { "position": xyz, "orientation": xyz_schema(&["x", "y", "z", "w"]) }
    });
    let empty_list = json!({ "type": "array", "items": { "type": "object" } });
    let model = json!({
        "title": "foxglove.ModelPrimitive",
        "type": "object",
        "properties": {
            "pose": pose,
            "scale": xyz,
            "color": xyz_schema(&["r", "g", "b", "a"]),
            "override_color": { "type": "boolean" },
            "url": { "type": "string" },
            "media_type": { "type": "string" },
            "data": { "type": "string", "contentEncoding": "base64" }
        }
    });
    json!({
        "title": SCENE_UPDATE,
        "type": "object",
        "properties": {
            "deletions": empty_list,
            "entities": {
                "type": "array",
                "items": {
                    "title": "foxglove.SceneEntity",
                    "type": "object",
                    "properties": {
                        "timestamp": time_schema(),
                        "frame_id": { "type": "string" },
                        "id": { "type": "string" },
                        "lifetime": time_schema(),
                        "frame_locked": { "type": "boolean" },
                        "metadata": empty_list,
                        "arrows": empty_list,
                        "cubes": empty_list,
                        "spheres": empty_list,
                        "cylinders": empty_list,
                        "lines": empty_list,
                        "triangles": empty_list,
                        "texts": empty_list,
                        "models": { "type": "array", "items": model }
                    }
                }
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_builtin_camera_looks_forward_and_down() {
        let m = CameraMount::builtin();
        // Optical z (viewing direction) in the base frame: forward, 15° below horizontal.
        let z = m.rotation * DVec3::Z;
        assert!(z.x > 0.96 && z.z < -0.25 && z.z > -0.27, "{z}");
        // Optical x (image right) is the robot's right: −y of the base.
        let x = m.rotation * DVec3::X;
        assert!((x.y + 1.0).abs() < 1e-6, "{x}");
    }

    #[test]
    fn a_joint_turns_its_child_about_the_axis_through_its_anchor() {
        let j = ModelJoint {
            joint: 0,
            parent: "base".into(),
            child: "leg".into(),
            offset: DVec3::new(0.2, 0.0, 0.0),
            rest: DQuat::IDENTITY,
            axis: DVec3::Y,
            anchor: DVec3::new(0.0, 0.0, 0.1),
        };
        let (t, r) = j.at(std::f64::consts::FRAC_PI_2);
        // The anchor stays put: offset + anchor in the parent at any angle.
        let anchor_in_parent = t + r * j.anchor;
        assert!((anchor_in_parent - DVec3::new(0.2, 0.0, 0.1)).length() < 1e-12);
        // A quarter turn about y takes the child's x to the parent's −z.
        assert!((r * DVec3::X - DVec3::NEG_Z).length() < 1e-12);
    }

    #[test]
    fn the_mouth_is_expressed_in_the_base_frame() {
        let mut g = GroundTruth::default();
        g.base_pos = [1.0, 2.0, 0.3];
        // Yawed 90° left: body x is world y.
        let h = std::f32::consts::FRAC_PI_4;
        g.base_quat = [h.cos(), 0.0, 0.0, h.sin()];
        g.mouth_pos = [1.0, 2.36, 0.29];
        let v = transforms_from_truth(5, &g, &CameraMount::builtin());
        let mouth = &v["transforms"][2];
        assert_eq!(mouth["child_frame_id"], "mouth");
        assert!((mouth["translation"]["x"].as_f64().unwrap() - 0.36).abs() < 1e-5);
        assert!(mouth["translation"]["y"].as_f64().unwrap().abs() < 1e-5);
        assert_eq!(v["transforms"][0]["timestamp"]["nsec"], 5);
    }
}
