//! doggy-stand (being written).
