//! The robot as the 3-D panel of the live view and of a recording draws it: the legs' frames
//! and Unitree's meshes, read from the MuJoCo model the run would simulate (a real Go2 is the
//! same geometry) and the meshes `./scripts/setup.sh` converted.

use std::path::PathBuf;
use std::sync::Arc;

use doggy_record::foxglove::{ModelJoint, ModelMesh, RobotModel};
use glam::{DQuat, DVec3};

use crate::config::RuntimeConfig;

/// Where `./scripts/setup.sh` puts Unitree's Go2 meshes (`DOGGY_GO2_MESHES` to move it).
pub(crate) fn go2_meshes_dir() -> PathBuf {
    std::env::var_os("DOGGY_GO2_MESHES").map_or_else(
        || PathBuf::from("/var/cache/doggy-rt/go2-meshes"),
        PathBuf::from,
    )
}

/// The robot to draw, or `None` (said on stderr) when it cannot be: the meshes are the
/// configured `[mujoco] visual_meshes`, else the installed Go2 meshes; a user MJCF brings
/// meshes of its own that a viewer cannot read, so only its frames are drawn.
pub(crate) fn robot_model(cfg: &RuntimeConfig) -> Option<Arc<RobotModel>> {
    let mut mujoco = cfg.mujoco.clone();
    if mujoco.mjcf.is_none() && mujoco.visual_meshes.is_none() {
        let dir = go2_meshes_dir();
        if dir.join("visuals.toml").is_file() {
            mujoco.visual_meshes = Some(dir);
        }
    }
    let model = doggy_mujoco::viewer::viewer_robot(&mujoco).and_then(|robot| {
        let rename = |body: &str| {
            if body == robot.base {
                "base".to_string()
            } else {
                body.to_string()
            }
        };
        let v3 = |a: [f64; 3]| DVec3::from_array(a);
        let q4 = |q: [f64; 4]| DQuat::from_xyzw(q[1], q[2], q[3], q[0]).normalize();
        let joints = robot
            .joints
            .iter()
            .map(|j| ModelJoint {
                joint: j.joint,
                parent: rename(&j.parent),
                child: rename(&j.child),
                offset: v3(j.offset),
                rest: q4(j.rest),
                axis: v3(j.axis),
                anchor: v3(j.anchor),
            })
            .collect();
        let meshes = robot
            .meshes
            .iter()
            .map(|m| {
                let stl = std::fs::read(&m.file).map_err(|e| {
                    doggy_mujoco::MujocoError::Config(format!("{}: {e}", m.file.display()))
                })?;
                Ok(ModelMesh {
                    frame: rename(&m.body),
                    position: v3(m.position),
                    rotation: q4(m.quat),
                    stl,
                })
            })
            .collect::<Result<Vec<_>, doggy_mujoco::MujocoError>>()?;
        Ok(RobotModel { joints, meshes })
    });
    match model {
        Ok(m) => {
            if m.meshes.is_empty() {
                eprintln!(
                    "note: the 3-D view draws the robot's frames without meshes: no Go2 meshes in {} (./scripts/setup.sh converts Unitree's)",
                    go2_meshes_dir().display()
                );
            }
            Some(Arc::new(m))
        }
        Err(e) => {
            eprintln!("note: the 3-D view draws no robot: {e}");
            None
        }
    }
}
