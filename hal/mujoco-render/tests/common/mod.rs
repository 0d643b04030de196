//! A small test scene loaded straight through mujoco-sys: a box "robot" with a camera on its
//! back looking forward over a red "gripper", and a green ball on a free joint.
#![allow(dead_code)]

use std::ffi::CString;

use doggy_contract::CameraFrame;
use mujoco_sys as mj;

pub const SCENE: &str = r#"
<mujoco model="render_test">
  <visual><global offwidth="320" offheight="240"/></visual>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="5 5 0.1" rgba="0.5 0.5 0.5 1"/>
    <body name="base" pos="0 0 0.30">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.19 0.05 0.05" rgba="0.2 0.2 0.25 1"/>
      <geom name="gripper" type="box" pos="0.24 0 0.06" size="0.03 0.04 0.015" rgba="0.8 0.1 0.1 1"/>
      <camera name="depth_camera" pos="-0.05 0 0.15" xyaxes="0 -1 0 0.36 0 1" fovy="58"/>
    </body>
    <body name="ball" pos="1.0 0.2 0.10">
      <freejoint name="ball_root"/>
      <geom name="ball" type="sphere" size="0.04" rgba="0.1 0.85 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
"#;

/// An owned model, deleted on drop.
pub struct TestModel(pub *mut mj::mjModel);

impl TestModel {
    pub fn load(xml: &str) -> Self {
        let path = std::env::temp_dir().join(format!(
            "doggy_render_test_{}_{:?}.xml",
            std::process::id(),
            std::thread::current().id()
        ));
        std::fs::write(&path, xml).unwrap();
        let cpath = CString::new(path.to_str().unwrap()).unwrap();
        let mut err = [0i8; 1000];
        // SAFETY: valid NUL-terminated path, no VFS, err buffer of the given size.
        let m = unsafe {
            mj::mj_loadXML(
                cpath.as_ptr(),
                std::ptr::null(),
                err.as_mut_ptr(),
                err.len() as i32,
            )
        };
        let _ = std::fs::remove_file(&path);
        // SAFETY: mj_loadXML NUL-terminates its message within the 1000-byte buffer.
        let msg = unsafe { std::ffi::CStr::from_ptr(err.as_ptr()) };
        assert!(!m.is_null(), "mj_loadXML: {msg:?}");
        TestModel(m)
    }

    /// The model's initial qpos (qpos0).
    pub fn qpos0(&self) -> Vec<f64> {
        // SAFETY: valid model; qpos0 has nq values.
        unsafe { std::slice::from_raw_parts((*self.0).qpos0, (*self.0).nq as usize).to_vec() }
    }
}

impl Drop for TestModel {
    fn drop(&mut self) {
        // SAFETY: allocated by mj_loadXML, freed once.
        unsafe { mj::mj_deleteModel(self.0) }
    }
}

/// A heap-allocated zeroed frame (1.5 MB: never on the stack).
pub fn new_frame() -> Box<CameraFrame> {
    doggy_mujoco_render::new_boxed_frame()
}

/// Projects a world point through the camera pose (MuJoCo: camera looks along −z, y up) and
/// the header intrinsics. Returns pixel (u, v) and the optical-axis depth.
pub fn project(
    pos: [f64; 3],
    mat: [f64; 9],
    h: &doggy_contract::CameraHeader,
    p: [f64; 3],
) -> (f64, f64, f64) {
    let d = [p[0] - pos[0], p[1] - pos[1], p[2] - pos[2]];
    // Columns of the row-major mat are the camera axes in world coordinates: c = Rᵀ d.
    let c: Vec<f64> = (0..3)
        .map(|j| (0..3).map(|i| mat[3 * i + j] * d[i]).sum())
        .collect();
    let z = -c[2];
    let u = h.cx as f64 + h.fx as f64 * c[0] / z;
    let v = h.cy as f64 - h.fy as f64 * c[1] / z;
    (u, v, z)
}

pub fn is_green(bgr: &[u8]) -> bool {
    let (b, g, r) = (bgr[0] as i32, bgr[1] as i32, bgr[2] as i32);
    // Hue test, not brightness: the ball's underside is in shade.
    g >= 25 && 2 * g > 3 * r && 2 * g > 3 * b
}

/// Number of green pixels and their centroid (u, v), px.
pub fn green_centroid(frame: &CameraFrame) -> (usize, f64, f64) {
    let (mut n, mut su, mut sv) = (0usize, 0.0, 0.0);
    for y in 0..480 {
        for x in 0..640 {
            let i = (y * 640 + x) * 3;
            if is_green(&frame.bgr[i..i + 3]) {
                n += 1;
                su += x as f64;
                sv += y as f64;
            }
        }
    }
    (n, su / n.max(1) as f64, sv / n.max(1) as f64)
}

pub fn write_png(path: &std::path::Path, frame: &CameraFrame) {
    let (w, h) = (frame.header.width as usize, frame.header.height as usize);
    let mut rgb = Vec::with_capacity(w * h * 3);
    for px in frame.bgr[..w * h * 3].chunks_exact(3) {
        rgb.extend_from_slice(&[px[2], px[1], px[0]]);
    }
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(&rgb).unwrap();
}
