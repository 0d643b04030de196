//! The MuJoCo backend's camera: [`doggy_hal::CameraHal`] over a [`crate::Renderer`].

use std::sync::Arc;

use doggy_contract::{CameraFrame, CameraHeader};
use doggy_hal::{CameraHal, HalError};
use doggy_mujoco::{Model, MujocoBackend, Snapshot, SnapshotReader};

use doggy_sensor_model::InOrderLatency;

use crate::{CameraConfig, RenderError, Renderer};

/// The simulated RGB-D camera: renders the newest physics snapshot on each
/// [`CameraHal::capture`] and models the camera's transport latency.
///
/// Create it on any thread; the GL context is created on the thread of the first capture
/// (the camera task's).
pub struct SimCamera {
    renderer: Renderer,
    snapshots: SnapshotReader,
    /// The snapshot last rendered (valid when `current.seq > 0`).
    current: Snapshot,
    /// Where the next snapshot is read to (swapped with `current` on success).
    scratch: Snapshot,
    latency: InOrderLatency,
    _model: Arc<Model>,
}

impl std::fmt::Debug for SimCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimCamera")
            .field("header", &self.renderer.header())
            .field("last_seq", &self.current.seq)
            .finish()
    }
}

impl SimCamera {
    /// A camera for `camera` of `model`, reading state from `snapshots`. `seed` drives the
    /// latency model: one latency in `[latency_min_s, latency_max_s]` for the run, plus the
    /// configured in-order jitter per frame (same seed, same latencies).
    pub fn new(
        model: Arc<Model>,
        snapshots: SnapshotReader,
        camera: &str,
        config: &CameraConfig,
        seed: u64,
    ) -> Result<Self, RenderError> {
        config.validate()?;
        if model.camera_id(camera).is_none() {
            return Err(RenderError::UnknownCamera(camera.into()));
        }
        let renderer = Renderer::new(&model, camera, config)?;
        if snapshots.nq() != renderer.nq() {
            return Err(RenderError::BadState(format!(
                "snapshots carry {} qpos values, the model has {}",
                snapshots.nq(),
                renderer.nq()
            )));
        }
        Ok(Self {
            renderer,
            snapshots,
            current: Snapshot::default(),
            scratch: Snapshot::default(),
            latency: InOrderLatency::new(
                config.latency_min_s,
                config.latency_max_s,
                config.latency_jitter_s,
                seed,
            )
            .map_err(|e| RenderError::Config(e.to_string()))?,
            _model: model,
        })
    }

    /// The camera of a MuJoCo backend: its model, its snapshots, and its camera (or
    /// `config.camera` when set).
    pub fn for_backend(
        backend: &MujocoBackend,
        config: &CameraConfig,
        seed: u64,
    ) -> Result<Self, RenderError> {
        let name = config
            .camera
            .clone()
            .unwrap_or_else(|| backend.camera_name().to_string());
        Self::new(backend.model(), backend.snapshots(), &name, config, seed)
    }

    /// Simulated time (s) of the snapshot rendered by the last successful capture.
    pub fn last_snapshot_time(&self) -> Option<f64> {
        (self.current.seq > 0).then_some(self.current.time)
    }

    /// Sequence number of that snapshot (0: nothing rendered yet).
    pub fn last_snapshot_seq(&self) -> u64 {
        self.current.seq
    }

    /// This run's base camera latency, ns.
    pub fn latency_ns(&self) -> u64 {
        self.latency.base_latency_ns()
    }

    /// The renderer (camera pose, clip planes, body positions of the last frame).
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// Renders the newest snapshot into `frame`; if none could be read consistently this
    /// time, re-renders the previous one.
    pub fn render_latest(&mut self, frame: &mut CameraFrame) -> Result<(), RenderError> {
        if self.snapshots.read_into(&mut self.scratch) {
            std::mem::swap(&mut self.current, &mut self.scratch);
        } else if self.current.seq == 0 {
            return Err(RenderError::BadState(
                "no state snapshot published yet".into(),
            ));
        }
        self.renderer
            .render(&self.current.qpos, self.current.time, frame)
    }
}

impl CameraHal for SimCamera {
    fn header(&self) -> CameraHeader {
        self.renderer.header()
    }

    fn capture(&mut self, frame: &mut CameraFrame) -> Result<Option<u64>, HalError> {
        self.render_latest(frame)
            .map_err(|e| HalError::Camera(e.to_string()))?;
        // The caller stamps capture time on the executor clock.
        Ok(None)
    }

    fn modelled_ready_ns(&mut self, capture_ns: u64) -> u64 {
        self.latency.ready_ns(capture_ns)
    }

    fn warm_up(&mut self) -> Result<(), HalError> {
        let mut scratch = crate::new_boxed_frame();
        self.renderer
            .warm_up(&mut scratch)
            .map_err(|e| HalError::Camera(e.to_string()))
    }
}
