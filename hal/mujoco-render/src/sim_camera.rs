//! The MuJoCo backend's camera: [`doggy_hal::CameraHal`] over a [`crate::Renderer`].
