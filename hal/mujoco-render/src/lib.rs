//! doggy-mujoco-render (being written).
