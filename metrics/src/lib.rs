#![warn(missing_docs)]
//! The paper's motion metrics on plain time series (see metrics/README.md).
