//! The benchmark stage: measured figures (physics cost per configuration).

pub mod physics;
