#![warn(missing_docs)]
//! The Whole-Body UMI paper's motion metrics on plain time series, with no physics
//! dependency. Every function documents its formula, units and frame alignment (reference
//! frame k is compared with executed frame k); bad input is an error, never a NaN.
//! `metrics/README.md` tables every metric beside the paper's columns.

pub mod aggregate;
pub mod ee;
pub mod error;
pub mod foot;
pub mod frechet;
pub mod pose;
pub mod smooth;

pub use aggregate::{mean_over_frames, wilson_interval, SuccessRate, Summary};
pub use error::{MetricError, Result};
pub use frechet::{frechet_distance, frechet_from_stats, FeatureStats};
