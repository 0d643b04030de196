//! The robot as a 3-D viewer draws it from the joint angles a run publishes: each joint a
//! frame transform (parent body → child body: the child's fixed offset, then the turn about
//! the joint's axis), and each mesh a model in its body's frame. Read from the compiled
//! model, so the viewer's robot is the simulated one, link for link; a real Go2 is the same
//! tree (the built-in model is Unitree's geometry).
//!
//! ```no_run
//! let cfg = doggy_mujoco::MujocoConfig {
//!     visual_meshes: Some("/var/cache/doggy-rt/go2-meshes".into()),
//!     ..Default::default()
//! };
//! let robot = doggy_mujoco::viewer::viewer_robot(&cfg)?;
//! assert_eq!(robot.joints.len(), 12);
//! # Ok::<(), doggy_mujoco::MujocoError>(())
//! ```

use doggy_contract::JOINT_NAMES;

use crate::ffi::{Model, ObjType};
use crate::mjcf::{placed_meshes, PlacedMesh};
use crate::{MujocoConfig, MujocoError};

/// One actuated joint as a frame transform.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewerJoint {
    /// Its index in the contract's joint order (`LowState::motor[joint]`).
    pub joint: usize,
    /// The parent body's name.
    pub parent: String,
    /// The body the joint moves.
    pub child: String,
    /// The child's frame origin in the parent's, at zero angle.
    pub offset: [f64; 3],
    /// The child's orientation in the parent's at zero angle (w, x, y, z).
    pub rest: [f64; 4],
    /// The hinge axis in the child's frame (unit).
    pub axis: [f64; 3],
    /// A point on the hinge axis in the child's frame.
    pub anchor: [f64; 3],
}

/// The robot's moving frames and meshes.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewerRobot {
    /// The name of the floating base body (a viewer calls its frame what it calls the base).
    pub base: String,
    /// The twelve actuated joints, parents before children.
    pub joints: Vec<ViewerJoint>,
    /// Meshes in body frames (empty without `[mujoco] visual_meshes`).
    pub meshes: Vec<PlacedMesh>,
}

/// The tree and meshes of the model `cfg` opens (the built-in Go2 or a user MJCF; meshes
/// only from `visual_meshes`, which dresses the built-in model).
pub fn viewer_robot(cfg: &MujocoConfig) -> Result<ViewerRobot, MujocoError> {
    let model = match &cfg.mjcf {
        None => Model::from_xml_string(crate::GO2_DOGGYBOT_XML, None)?,
        Some(path) => Model::from_xml_file(path)?,
    };
    let base_name = &cfg.names.base_body;
    let base = model
        .body_id(base_name)
        .ok_or_else(|| MujocoError::Config(format!("the model has no base body `{base_name}`")))?;
    let mut joints = Vec::with_capacity(JOINT_NAMES.len());
    for (i, c) in JOINT_NAMES.iter().enumerate() {
        let name = cfg.names.joint(c);
        let j = model
            .joint_id(&name)
            .ok_or_else(|| MujocoError::Config(format!("the model has no joint `{name}`")))?;
        let body = model.jnt_bodyid()[j] as usize;
        let parent = model.body_parentid()[body] as usize;
        let body_name = |b: usize| {
            model
                .name_of(ObjType::Body, b)
                .ok_or_else(|| MujocoError::Config(format!("body {b} (of `{name}`) has no name")))
        };
        let three = |a: &[f64], k: usize| [a[3 * k], a[3 * k + 1], a[3 * k + 2]];
        joints.push(ViewerJoint {
            joint: i,
            parent: body_name(parent)?,
            child: body_name(body)?,
            offset: three(model.body_pos(), body),
            rest: {
                let q = &model.body_quat()[4 * body..4 * body + 4];
                [q[0], q[1], q[2], q[3]]
            },
            axis: three(model.jnt_axis(), j),
            anchor: three(model.jnt_pos(), j),
        });
        // The transforms chain from the base: a joint whose body hangs from a body that no
        // earlier joint moves (nor the base) would leave that body's frame unpublished.
        if parent != base
            && !joints
                .iter()
                .any(|v| model.body_id(&v.child) == Some(parent))
        {
            return Err(MujocoError::Config(format!(
                "joint `{name}` moves a body whose parent is neither the base nor moved by an \
                 earlier joint: the viewer's tree needs each leg's joints in order"
            )));
        }
    }
    let meshes = match &cfg.visual_meshes {
        Some(dir) => placed_meshes(dir)?,
        None => Vec::new(),
    };
    let known = |b: &str| b == base_name || joints.iter().any(|j| j.child == b);
    if let Some(m) = meshes.iter().find(|m| !known(&m.body)) {
        return Err(MujocoError::Config(format!(
            "mesh {} is drawn in `{}`, which is neither the base nor moved by a joint",
            m.file.display(),
            m.body
        )));
    }
    Ok(ViewerRobot {
        base: base_name.clone(),
        joints,
        meshes,
    })
}
