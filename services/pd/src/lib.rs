//! doggy-pd (being written).
