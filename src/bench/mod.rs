//! The benchmark stage: the closed-loop suite ([`suite`]) and measured figures (physics, IK and
//! generator cost).

pub mod generator;
pub mod ik;
pub mod physics;
pub mod provenance;
pub mod suite;
