//! The built-in model and the text edits that complete a user's MJCF.

use crate::MujocoError;

/// The built-in Go2 + mouth gripper + camera + ball model (MJCF).
pub const GO2_DOGGYBOT_XML: &str = include_str!("../models/go2_doggybot.xml");

/// What a user model lacks and the backend adds.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Additions {
    /// Add a floor plane.
    pub floor: bool,
    /// Add the ball body.
    pub ball: bool,
    /// Add the gripper geoms and the mouth site to the base.
    pub mouth: bool,
    /// Add the camera (and its post) to the base.
    pub camera: bool,
    /// Add the IMU site to the base.
    pub imu_site: bool,
    /// Add the framequat sensor.
    pub imu_quat: bool,
    /// Add the gyro sensor.
    pub imu_gyro: bool,
    /// Add the accelerometer sensor.
    pub imu_accel: bool,
    /// Keyframes whose `qpos`/`qvel` were extended by the added ball's free joint (a keyframe
    /// of the user's robot no longer fits the model once the ball is in it).
    pub keyframes_extended: u32,
}

impl Additions {
    /// True if nothing has to be added.
    pub fn is_empty(&self) -> bool {
        *self == Additions::default()
    }

    /// Human-readable list of what is added.
    pub fn describe(&self) -> String {
        let mut v = Vec::new();
        for (b, n) in [
            (self.floor, "floor"),
            (self.ball, "ball"),
            (self.mouth, "mouth gripper + site"),
            (self.camera, "camera"),
            (self.imu_site, "IMU site"),
            (self.imu_quat, "IMU framequat"),
            (self.imu_gyro, "IMU gyro"),
            (self.imu_accel, "IMU accelerometer"),
        ] {
            if b {
                v.push(n.to_string());
            }
        }
        if self.keyframes_extended > 0 {
            v.push(format!(
                "the ball's free joint to {} keyframe(s)",
                self.keyframes_extended
            ));
        }
        v.join(", ")
    }
}

/// Names used when adding things.
pub struct AddNames<'a> {
    /// Base body to attach the gripper/camera/IMU site to.
    pub base_body: &'a str,
    /// IMU site name.
    pub imu_site: &'a str,
    /// framequat sensor name.
    pub imu_quat: &'a str,
    /// gyro sensor name.
    pub imu_gyro: &'a str,
    /// accelerometer sensor name.
    pub imu_accel: &'a str,
    /// Mouth site name.
    pub mouth_site: &'a str,
    /// Camera name.
    pub camera: &'a str,
    /// Ball body name.
    pub ball_body: &'a str,
    /// Floor geom name.
    pub floor: &'a str,
}

fn xml_attr_ok(s: &str) -> bool {
    !s.is_empty() && !s.contains(['"', '<', '>', '&', '\''])
}

/// Find the byte offset just after the start tag of `<body ... name="NAME" ...>`.
fn body_start_tag_end(xml: &str, name: &str) -> Option<usize> {
    let mut from = 0;
    while let Some(rel) = xml[from..].find("<body") {
        let start = from + rel;
        let after = start + 5;
        // Must be `<body` followed by whitespace (not `<bodyx`).
        let next = xml[after..].chars().next()?;
        let end = start + xml[start..].find('>')?;
        if next.is_whitespace() {
            let tag = &xml[start..end];
            let self_closing = tag.ends_with('/');
            if !self_closing && tag_has_name(tag, name) {
                return Some(end + 1);
            }
        }
        from = end + 1;
    }
    None
}

fn tag_has_name(tag: &str, name: &str) -> bool {
    for q in ['"', '\''] {
        let mut from = 0;
        let pat = format!("name={q}{name}{q}");
        while let Some(rel) = tag[from..].find(&pat) {
            let at = from + rel;
            // Preceded by whitespace (so `childname="..."`-like attributes don't match).
            if tag[..at].ends_with(char::is_whitespace) {
                return true;
            }
            from = at + pat.len();
        }
    }
    // Also allow spaces around '='.
    false
}

/// The ball's free joint in a keyframe: at its start position, at rest.
const BALL_KEY_QPOS: &str = "0.8 0 0.5 1 0 0 0";
const BALL_KEY_QVEL: &str = "0 0 0 0 0 0";

/// Append `extra` to the value of attribute `attr` inside one start tag; false if absent.
fn append_to_attr(tag: &mut String, attr: &str, extra: &str) -> bool {
    for q in ['"', '\''] {
        let pat = format!("{attr}={q}");
        let mut from = 0;
        while let Some(rel) = tag[from..].find(&pat) {
            let at = from + rel;
            if tag[..at].ends_with(char::is_whitespace) {
                let start = at + pat.len();
                if let Some(len) = tag[start..].find(q) {
                    tag.insert_str(start + len, &format!(" {extra}"));
                    return true;
                }
            }
            from = at + pat.len();
        }
    }
    false
}

/// Extend every `<key>` that sets `qpos` (or `qvel`) by the ball's free joint, which the
/// backend appends as the last body of the world. Returns how many keys were changed.
fn extend_keyframes(xml: &mut String) -> u32 {
    let mut changed = 0;
    let mut from = 0;
    while let Some(rel) = xml[from..].find("<key") {
        let start = from + rel;
        let after = start + 4;
        let Some(next) = xml[after..].chars().next() else {
            break;
        };
        let Some(len) = xml[start..].find('>') else {
            break;
        };
        let end = start + len;
        if !(next.is_whitespace() || next == '/' || next == '>') {
            from = end;
            continue;
        }
        let mut tag = xml[start..end].to_string();
        let a = append_to_attr(&mut tag, "qpos", BALL_KEY_QPOS);
        let b = append_to_attr(&mut tag, "qvel", BALL_KEY_QVEL);
        if a || b {
            changed += 1;
        }
        let new_end = start + tag.len();
        xml.replace_range(start..end, &tag);
        from = new_end;
    }
    changed
}

/// Insert what `add` asks for into `xml` (a user MJCF text); when the ball is added, the
/// user's keyframes are extended to fit (counted in `add.keyframes_extended`). Errors if the
/// base body's start tag or the `</worldbody>` / `</mujoco>` closing tags cannot be found.
pub fn complete_user_mjcf(
    xml: &str,
    add: &mut Additions,
    n: &AddNames<'_>,
) -> Result<String, MujocoError> {
    for s in [
        n.base_body,
        n.imu_site,
        n.imu_quat,
        n.imu_gyro,
        n.imu_accel,
        n.mouth_site,
        n.camera,
        n.ball_body,
        n.floor,
    ] {
        if !xml_attr_ok(s) {
            return Err(MujocoError::Config(format!(
                "name '{s}' cannot be used in MJCF"
            )));
        }
    }
    let mut base_insert = String::new();
    // Explicit contype/conaffinity/group/mass so the user's default classes do not change them.
    let solid = r#"contype="1" conaffinity="1" condim="3" group="0" mass="0""#;
    if add.imu_site {
        base_insert.push_str(&format!(
            "\n<site name=\"{}\" pos=\"-0.0256 0 0.0423\" size=\"0.01\" group=\"5\"/>",
            n.imu_site
        ));
    }
    if add.mouth {
        base_insert.push_str(&format!(
            r#"
<geom name="doggy_mouth_back" type="box" size="0.002 0.028 0.028" pos="0.338 0 -0.01" rgba="0.9 0.5 0.1 1" {solid}/>
<geom name="doggy_mouth_top" type="box" size="0.02 0.028 0.002" pos="0.36 0 0.016" rgba="0.9 0.5 0.1 1" {solid}/>
<geom name="doggy_mouth_bottom" type="box" size="0.02 0.028 0.002" pos="0.36 0 -0.036" rgba="0.9 0.5 0.1 1" {solid}/>
<geom name="doggy_mouth_left" type="box" size="0.02 0.002 0.024" pos="0.36 0.026 -0.01" rgba="0.9 0.5 0.1 1" {solid}/>
<geom name="doggy_mouth_right" type="box" size="0.02 0.002 0.024" pos="0.36 -0.026 -0.01" rgba="0.9 0.5 0.1 1" {solid}/>
<site name="{}" pos="0.36 0 -0.01" size="0.005" group="5"/>"#,
            n.mouth_site
        ));
    }
    if add.camera {
        base_insert.push_str(&format!(
            r#"
<geom name="doggy_camera_post" type="box" size="0.015 0.045 0.04" pos="-0.04 0 0.095" rgba="0.1 0.1 0.1 1" contype="0" conaffinity="0" group="1" mass="0"/>
<camera name="{}" pos="-0.04 0 0.14" xyaxes="0 -1 0 0.2588 0 0.9659" fovy="58"/>"#,
            n.camera
        ));
    }
    let mut world_insert = String::new();
    if add.floor {
        world_insert.push_str(&format!(
            "\n<geom name=\"{}\" type=\"plane\" size=\"0 0 0.05\" rgba=\"0.4 0.4 0.43 1\" contype=\"1\" conaffinity=\"1\" condim=\"3\" friction=\"0.8 0.02 0.01\"/>",
            n.floor
        ));
    }
    if add.ball {
        world_insert.push_str(&format!(
            r#"
<body name="{}" pos="0.8 0 0.5">
  <freejoint/>
  <geom type="sphere" size="0.02" mass="0.04" rgba="0.1 0.9 0.1 1" contype="1" conaffinity="1" condim="3" group="0" friction="0.6 0.01 0.001"/>
</body>"#,
            n.ball_body
        ));
    }
    let mut sensor_insert = String::new();
    if add.imu_quat {
        sensor_insert.push_str(&format!(
            "\n<framequat name=\"{}\" objtype=\"site\" objname=\"{}\"/>",
            n.imu_quat, n.imu_site
        ));
    }
    if add.imu_gyro {
        sensor_insert.push_str(&format!(
            "\n<gyro name=\"{}\" site=\"{}\"/>",
            n.imu_gyro, n.imu_site
        ));
    }
    if add.imu_accel {
        sensor_insert.push_str(&format!(
            "\n<accelerometer name=\"{}\" site=\"{}\"/>",
            n.imu_accel, n.imu_site
        ));
    }

    let mut out = xml.to_string();
    if add.ball {
        add.keyframes_extended = extend_keyframes(&mut out);
    }
    // Insert from the back of the text to the front so earlier offsets stay valid.
    if !sensor_insert.is_empty() {
        let at = out
            .rfind("</mujoco>")
            .ok_or_else(|| MujocoError::Config("user MJCF has no </mujoco> closing tag".into()))?;
        out.insert_str(at, &format!("<sensor>{sensor_insert}\n</sensor>\n"));
    }
    if !world_insert.is_empty() {
        let at = out.rfind("</worldbody>").ok_or_else(|| {
            MujocoError::Config("user MJCF has no </worldbody> closing tag".into())
        })?;
        out.insert_str(at, &format!("{world_insert}\n"));
    }
    if !base_insert.is_empty() {
        let at = body_start_tag_end(&out, n.base_body).ok_or_else(|| {
            MujocoError::Config(format!(
                "could not find the start tag <body name=\"{}\"> in the user MJCF text (point `mjcf` \
                 at the file that defines the robot's base body, not at a scene that includes it)",
                n.base_body
            ))
        })?;
        out.insert_str(at, &format!("{base_insert}\n"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_body_start_tags_by_exact_name() {
        let xml = r#"<worldbody><body name="base_link"><body  pos="0 0 1" name='base'><geom/></body></body></worldbody>"#;
        let at = body_start_tag_end(xml, "base").expect("found");
        assert!(xml[..at].ends_with("name='base'>"));
        assert!(body_start_tag_end(xml, "nope").is_none());
    }

    #[test]
    fn keyframes_grow_by_the_balls_free_joint() {
        let mut xml = String::from(
            "<keyframe>\n  <key name=\"home\" qpos=\"0 0 0.27 1 0 0 0\" ctrl=\"1 2\"/>\n               <key name='v' qvel='0 0 0 0 0 0'/>\n  <key name=\"t\" time=\"1\"/>\n</keyframe>\n<keyx qpos=\"1\"/>",
        );
        assert_eq!(extend_keyframes(&mut xml), 2);
        assert!(
            xml.contains("qpos=\"0 0 0.27 1 0 0 0 0.8 0 0.5 1 0 0 0\""),
            "{xml}"
        );
        assert!(xml.contains("qvel='0 0 0 0 0 0 0 0 0 0 0 0'"), "{xml}");
        assert!(xml.contains("ctrl=\"1 2\""), "ctrl is untouched: {xml}");
        assert!(xml.contains("<keyx qpos=\"1\"/>"), "only <key> tags: {xml}");
    }
}

/// The geom group the robot's mesh visuals are drawn in: hidden by MuJoCo's default visual
/// options (groups 0–2 are shown), so the robot's own camera sees what it always saw; the chase
/// view turns it on.
pub const MESH_VISUAL_GROUP: usize = 3;

/// The name prefix of the mesh assets [`with_mesh_visuals`] adds (`doggy_visual_0`, …): how a
/// renderer tells a dressed model from one whose own meshes use group 3.
pub const MESH_VISUAL_PREFIX: &str = "doggy_visual_";

/// The group the primitives a mesh dresses move to (shown by default, so the robot's camera
/// still draws them; the chase view hides it when it draws the meshes, which would otherwise
/// show the boxes through them).
pub const DRESSED_PRIMITIVE_GROUP: usize = 2;

/// Geoms of the dressed bodies that no Go2 mesh depicts: DoggyBot's gripper and camera post.
pub const UNDRESSED_GEOMS: [&str; 6] = [
    "mouth_back",
    "mouth_top",
    "mouth_bottom",
    "mouth_left",
    "mouth_right",
    "camera_post",
];

/// `visuals.toml` of a mesh directory (`scripts/go2_meshes.py`).
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct MeshVisuals {
    visual: Vec<MeshVisual>,
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct MeshVisual {
    body: String,
    mesh: String,
    /// A simplified copy for viewers that get the mesh in a message (absent in directories
    /// written before it existed: the full mesh is used).
    #[serde(default)]
    viewer_mesh: Option<String>,
    xyz: [f64; 3],
    rpy: [f64; 3],
}

/// One mesh of a mesh directory placed on the robot, for a viewer.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedMesh {
    /// The body it is drawn in.
    pub body: String,
    /// Its binary STL file (the simplified copy where there is one).
    pub file: std::path::PathBuf,
    /// Origin in the body.
    pub position: [f64; 3],
    /// Orientation in the body (w, x, y, z).
    pub quat: [f64; 4],
}

/// The meshes of `dir` (its `visuals.toml`, [`with_mesh_visuals`]'s input) as a viewer
/// places them: the simplified copies, each file checked to exist.
pub fn placed_meshes(dir: &std::path::Path) -> Result<Vec<PlacedMesh>, MujocoError> {
    let bad = |what: String| mesh_error(dir, what);
    let visuals = read_visuals(dir)?;
    visuals
        .visual
        .into_iter()
        .map(|v| {
            if !v.xyz.iter().chain(&v.rpy).all(|x| x.is_finite()) {
                return Err(bad(format!("{}: a non-finite origin", v.body)));
            }
            let name = v.viewer_mesh.as_deref().unwrap_or(&v.mesh);
            if name.contains('/') {
                return Err(bad(format!("`{name}` is not a file beside visuals.toml")));
            }
            let file = dir.join(name);
            if !file.is_file() {
                return Err(bad(format!("{} is missing", file.display())));
            }
            Ok(PlacedMesh {
                quat: rpy_quat(v.rpy),
                body: v.body,
                file,
                position: v.xyz,
            })
        })
        .collect()
}

fn mesh_error(dir: &std::path::Path, what: String) -> MujocoError {
    MujocoError::Config(format!("mesh visuals in {}: {what}", dir.display()))
}

/// `dir`'s `visuals.toml`, parsed.
fn read_visuals(dir: &std::path::Path) -> Result<MeshVisuals, MujocoError> {
    let list = dir.join("visuals.toml");
    let text = std::fs::read_to_string(&list)
        .map_err(|e| mesh_error(dir, format!("{}: {e}", list.display())))?;
    toml::from_str(&text).map_err(|e| mesh_error(dir, e.to_string()))
}

/// The quaternion (w, x, y, z) of URDF roll-pitch-yaw (about the fixed x, then y, then z).
fn rpy_quat([r, p, y]: [f64; 3]) -> [f64; 4] {
    let (cr, sr) = ((r / 2.0).cos(), (r / 2.0).sin());
    let (cp, sp) = ((p / 2.0).cos(), (p / 2.0).sin());
    let (cy, sy) = ((y / 2.0).cos(), (y / 2.0).sin());
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// `xml` with the mesh visuals of `dir` (its `visuals.toml`): each mesh an asset, each visual
/// a mesh geom in its body that neither collides (contype/conaffinity 0) nor weighs anything
/// (mass 0; the built-in bodies carry explicit inertials), in [`MESH_VISUAL_GROUP`]. Returns
/// the edited text and the bodies dressed.
pub fn with_mesh_visuals(
    xml: &str,
    dir: &std::path::Path,
) -> Result<(String, Vec<String>), MujocoError> {
    let bad = |what: String| mesh_error(dir, what);
    let visuals = read_visuals(dir)?;
    let mut assets = String::from("\n  <asset>\n");
    let mut meshes: Vec<&str> = Vec::new();
    for v in &visuals.visual {
        if v.mesh.contains(['"', '<', '>', '&', '/']) || v.body.contains(['"', '<', '>', '&']) {
            return Err(bad(format!(
                "`{}` / `{}` is not a plain name",
                v.body, v.mesh
            )));
        }
        if !v.xyz.iter().chain(&v.rpy).all(|x| x.is_finite()) {
            return Err(bad(format!("{}: a non-finite origin", v.body)));
        }
        if !meshes.contains(&v.mesh.as_str()) {
            let file = dir.join(&v.mesh);
            if !file.is_file() {
                return Err(bad(format!("{} is missing", file.display())));
            }
            let path = file.canonicalize().map_err(|e| bad(e.to_string()))?;
            let path = path
                .to_str()
                .ok_or_else(|| bad("a path that is not UTF-8".into()))?;
            if path.contains(['"', '<', '>', '&']) {
                return Err(bad(format!("{path}: a path MJCF cannot quote")));
            }
            assets.push_str(&format!(
                "    <mesh name=\"{MESH_VISUAL_PREFIX}{}\" file=\"{path}\"/>\n",
                meshes.len()
            ));
            meshes.push(&v.mesh);
        }
    }
    assets.push_str("  </asset>\n");
    // Plain text edits: the input is the built-in model, whose bodies are written
    // `<body name="X" …>` once each, never self-closing, never in a comment.
    let mut out = xml.to_string();
    for v in &visuals.visual {
        let open = format!("<body name=\"{}\"", v.body);
        let at = out
            .find(&open)
            .ok_or_else(|| bad(format!("the model has no body `{}`", v.body)))?;
        let end = at
            + out[at..]
                .find('>')
                .ok_or_else(|| bad("an unclosed body tag".into()))?
            + 1;
        let index = meshes.iter().position(|m| *m == v.mesh).unwrap_or(0);
        let q = rpy_quat(v.rpy);
        let geom = format!(
            "\n<geom type=\"mesh\" mesh=\"{MESH_VISUAL_PREFIX}{index}\" pos=\"{} {} {}\" quat=\"{} {} {} {}\" contype=\"0\" conaffinity=\"0\" mass=\"0\" group=\"{MESH_VISUAL_GROUP}\" rgba=\"0.22 0.22 0.24 1\"/>",
            v.xyz[0], v.xyz[1], v.xyz[2], q[0], q[1], q[2], q[3]
        );
        out.insert_str(end, &geom);
    }
    let world = out
        .find("<worldbody>")
        .ok_or_else(|| bad("the model has no <worldbody>".into()))?;
    out.insert_str(world, &assets);
    let mut bodies: Vec<String> = visuals.visual.into_iter().map(|v| v.body).collect();
    bodies.dedup();
    Ok((out, bodies))
}

#[cfg(test)]
mod rpy_tests {
    use super::rpy_quat;

    fn close(a: [f64; 4], b: [f64; 4]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    #[test]
    fn urdf_roll_pitch_yaw_become_mujocos_w_x_y_z_quaternion() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let q = std::f64::consts::FRAC_PI_2;
        assert!(close(rpy_quat([q, 0.0, 0.0]), [h, h, 0.0, 0.0]));
        assert!(close(rpy_quat([0.0, q, 0.0]), [h, 0.0, h, 0.0]));
        assert!(close(rpy_quat([0.0, 0.0, q]), [h, 0.0, 0.0, h]));
        // Roll then pitch about the fixed axes: Ry(π/2)·Rx(π/2) = q_y ⊗ q_x.
        assert!(close(rpy_quat([q, q, 0.0]), [0.5, 0.5, 0.5, -0.5]));
    }
}
