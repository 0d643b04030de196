//! doggy-mujoco (being written).
