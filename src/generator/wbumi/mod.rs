//! The WB-UMI generator (paper section "WB-UMI: Real-Time EE-Conditioned Generation"): the
//! representations ([`repr`]), training windows and standardization ([`data`]), the
//! conditional DiT ([`model`]) and its sampling form ([`sampler`]), the Euler integration ([`sampling`]), differentiable FK for the losses ([`fk`]), masked flow-matching training ([`train`]) and streaming
//! inference as a [`crate::generator::Generator`] ([`infer`]).

pub mod data;
pub mod fk;
pub mod guidance;
pub mod infer;
mod loss;
pub mod model;
pub mod onnx;
pub mod repr;
pub mod sampler;
pub mod sampling;
pub mod train;

pub use infer::{default_checkpoint_dir, WbumiGenerator};
