//! The log stage: recordings of rollouts for people to look at. [`mcap`] writes MCAP files
//! (Foxglove frame transforms in protobuf plus JSON channels) that Foxglove and Rerun open;
//! with the `rerun` feature, `rerun_rrd` writes native Rerun recordings.

pub mod mcap;
/// Rerun `.rrd` recordings (cargo feature `rerun`).
#[cfg(feature = "rerun")]
pub mod rerun_rrd;

pub use self::mcap::{LogError, McapRecorder};
