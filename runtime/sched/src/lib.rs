//! doggy-sched (being written).
