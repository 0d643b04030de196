//! doggy-bus (being written).
