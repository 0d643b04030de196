//! doggy-perception (being written).
