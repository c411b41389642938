//! The control stage: trackers that turn a whole-body reference and the measured state into
//! joint motor commands. A tracker reads only what a real G1 provides: joint positions and
//! velocities, and the base pose and velocity from its state estimator.

pub mod balance;
pub mod feasibility;
pub mod gains;
pub mod pd;
pub mod preview;
pub mod sole;
pub mod tsid;

pub use balance::{BalanceGains, BalanceTelemetry, BalanceTracker};
pub use gains::TsidGains;
pub use pd::{quasi_static_torques, GravityFeedForward, PdTracker};

use crate::interface::{JointCommand, MeasuredState, Reference, Tracker};
