//! The log stage: recordings of rollouts for people to look at. [`mcap`] writes MCAP files
//! (Foxglove frame transforms in protobuf plus JSON channels) that Foxglove and Rerun open.

pub mod mcap;

pub use self::mcap::{LogError, McapRecorder};
