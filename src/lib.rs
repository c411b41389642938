#![warn(missing_docs)]
//! wbumi: a simulation and evaluation harness for end-effector-conditioned humanoid
//! whole-body motion generation (Whole-Body UMI) on the Unitree G1.
//!
//! Modules follow the data flow: [`robot`] → [`motion`] → [`scenario`] → [`generator`] → [`deploy`] →
//! [`control`] → [`sim`] → [`bench`](mod@bench) → [`log`].
//! The paper's metrics live in the `wbumi-metrics` crate (`metrics/`); the learned motion
//! FID encoder in [`fid`].

pub mod bench;
pub mod control;
pub mod deploy;
pub mod fid;
pub mod files;
pub mod generator;
pub mod ik;
pub mod interface;
pub mod log;
pub mod motion;
pub mod onnx;
pub mod policy;
pub mod robot;
pub mod scenario;
pub mod sim;
pub mod trackers;

pub use wbumi_metrics as metrics;
