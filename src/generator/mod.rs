//! The generator stage: everything that turns EE conditions into whole-body references.
//! [`Generator`] is the interface every generator implements (the IK reference here, the
//! learned WB-UMI generator and replay/oracle generators later).

pub mod ik;
