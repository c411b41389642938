//! The benchmark stage: the closed-loop suite ([`suite`]), the generator's offline table
//! ([`offline`]) and measured figures (physics, IK and generator cost).

pub mod generator;
pub mod ik;
pub mod offline;
pub mod physics;
pub mod policies;
pub mod provenance;
pub mod suite;
