//! The benchmark stage: measured figures (physics cost per configuration).

pub mod ik;
pub mod physics;
