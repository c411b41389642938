//! The benchmark stage: the closed-loop suite ([`suite`]) and measured figures (physics and
//! IK cost).

pub mod ik;
pub mod physics;
pub mod suite;
