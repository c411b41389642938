//! A bring-your-own WB-UMI velocity field: an ONNX file of the interface
//! `wbumi-velocity-field/1`, run on tract through the same sampler and the same loop as the
//! native DiT.
//!
//! The interface (batch 1, f32, every input standardized with the statistics the file
//! carries):
//!
//! | tensor | shape | what |
//! | --- | --- | --- |
//! | input `z` | [1, 40, 73] | the window: H = 8 history frames, then F = 32 noisy frames |
//! | input `cond` | [1, 40, C] | the time-aligned condition of those frames |
//! | input `mask` | [1, 40, 1] | 1 on the history frames |
//! | input `context` | [1, 48, C] | the condition context (40 frames, 8 look-ahead samples) |
//! | input `tau` | [1] | the flow time in [0, 1) |
//! | output `velocity` | [1, 40, 73] | dz/dτ (the history rows are ignored) |
//!
//! C = 50 (EE condition only) or 63 (EE, the oracle root and feet features, their flags).
//! `metadata_props`: `wbumi.interface`, `wbumi.body_dim`, `wbumi.cond_dim`, `wbumi.history`,
//! `wbumi.future`, `wbumi.context_tokens`, `wbumi.fps`, `wbumi.oracle` (`true` / `false`),
//! `wbumi.standardizer` (JSON, as a checkpoint's `config.json` field `standardizer`),
//! `wbumi.sampling` (JSON: the [`SamplingSettings`]); `wbumi.source` is optional.
//! `models/generator/export_onnx.py` writes the shipped checkpoint in this form.

use std::path::{Path, PathBuf};

use super::data::{Standardizer, ALIGNED, COND_DIM_ORACLE, CONTEXT, ORACLE_DIM};
use super::repr::{BODY_DIM, EE_DIM};
use super::sampling::SamplingSettings;
use crate::generator::{FPS, HISTORY};
use crate::onnx::{OnnxError, OnnxGraph};

/// The interface name a file declares in `wbumi.interface`.
pub const INTERFACE: &str = "wbumi-velocity-field/1";

/// Errors of reading a velocity-field file; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum OnnxFieldError {
    /// The file cannot be read or run, or a tensor has another shape.
    #[error(transparent)]
    Onnx(#[from] OnnxError),
    /// A metadata entry is missing or does not match this build.
    #[error("{file}: metadata {key}: {message}")]
    Metadata {
        /// The file.
        file: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
}

/// A loaded velocity-field file.
#[derive(Debug)]
pub struct OnnxVelocityField {
    graph: OnnxGraph,
    /// The inputs' positions in the graph: z, cond, mask, context, tau.
    order: [usize; 5],
    /// The standardization the file expects.
    pub standardizer: Standardizer,
    /// Whether the condition carries the oracle features (C = 63).
    pub oracle: bool,
    /// How primitives are integrated.
    pub sampling: SamplingSettings,
    /// `wbumi.source`, when given.
    pub source: Option<String>,
}

const INPUTS: [&str; 5] = ["z", "cond", "mask", "context", "tau"];

impl OnnxVelocityField {
    /// Reads `path` and checks its tensors and metadata against the interface.
    pub fn load(path: &Path) -> Result<Self, OnnxFieldError> {
        let (graph, _) = OnnxGraph::load(path)?;
        let meta_err = |key: &str, message: String| OnnxFieldError::Metadata {
            file: path.to_path_buf(),
            key: key.to_string(),
            message,
        };
        let get = |key: &str| -> Result<&String, OnnxFieldError> {
            graph
                .metadata
                .get(key)
                .ok_or_else(|| meta_err(key, "missing".into()))
        };
        let interface = get("wbumi.interface")?;
        if interface != INTERFACE {
            return Err(meta_err(
                "wbumi.interface",
                format!("\"{interface}\", this build runs \"{INTERFACE}\""),
            ));
        }
        let oracle = match get("wbumi.oracle")?.as_str() {
            "true" => true,
            "false" => false,
            other => {
                return Err(meta_err(
                    "wbumi.oracle",
                    format!("\"{other}\" is not true or false"),
                ))
            }
        };
        let cond_dim = if oracle { COND_DIM_ORACLE } else { EE_DIM };
        for (key, want) in [
            ("wbumi.body_dim", BODY_DIM),
            ("wbumi.cond_dim", cond_dim),
            ("wbumi.history", HISTORY),
            ("wbumi.future", ALIGNED - HISTORY),
            ("wbumi.context_tokens", CONTEXT),
            ("wbumi.fps", FPS as usize),
        ] {
            let text = get(key)?;
            match text.trim().parse::<usize>() {
                Ok(v) if v == want => {}
                _ => {
                    return Err(meta_err(
                        key,
                        format!("\"{text}\", this build needs {want}"),
                    ))
                }
            }
        }
        let standardizer: Standardizer = serde_json::from_str(get("wbumi.standardizer")?)
            .map_err(|e| meta_err("wbumi.standardizer", format!("not a standardizer: {e}")))?;
        check_standardizer(&standardizer, oracle).map_err(|m| meta_err("wbumi.standardizer", m))?;
        let sampling: SamplingSettings = serde_json::from_str(get("wbumi.sampling")?)
            .map_err(|e| meta_err("wbumi.sampling", format!("not sampling settings: {e}")))?;
        sampling
            .check()
            .map_err(|(field, m)| meta_err("wbumi.sampling", format!("{field}: {m}")))?;
        let shapes: [&[usize]; 5] = [
            &[1, ALIGNED, BODY_DIM],
            &[1, ALIGNED, cond_dim],
            &[1, ALIGNED, 1],
            &[1, CONTEXT, cond_dim],
            &[1],
        ];
        let mut order = [0; 5];
        for (k, (name, shape)) in INPUTS.iter().zip(shapes).enumerate() {
            graph.expect_tensor(false, name, shape)?;
            order[k] = graph.input_index(name).expect("checked above");
        }
        if graph.inputs.len() != INPUTS.len() {
            let extra: Vec<&str> = graph
                .inputs
                .iter()
                .map(|s| s.name.as_str())
                .filter(|n| !INPUTS.contains(n))
                .collect();
            return Err(OnnxError::Shape {
                file: path.to_path_buf(),
                tensor: extra.join(", "),
                message: format!("inputs the interface does not have (it takes {INPUTS:?})"),
            }
            .into());
        }
        graph.expect_tensor(true, "velocity", &[1, ALIGNED, BODY_DIM])?;
        Ok(Self {
            order,
            standardizer,
            oracle,
            sampling,
            source: graph.metadata.get("wbumi.source").cloned(),
            graph,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.graph.path
    }

    /// Condition features per token.
    pub fn cond_dim(&self) -> usize {
        if self.oracle {
            COND_DIM_ORACLE
        } else {
            EE_DIM
        }
    }

    /// The velocity (40 × 73, flat) of the window `z` (40 × 73) at flow time `tau`, with the
    /// condition `cond` (40 × C), the history mask `mask` (40) and the context `ctx` (48 × C).
    pub fn velocity(
        &self,
        z: &[f32],
        cond: &[f32],
        mask: &[f32],
        ctx: &[f32],
        tau: f32,
    ) -> Result<Vec<f32>, OnnxError> {
        let tau = [tau];
        let given: [&[f32]; 5] = [z, cond, mask, ctx, &tau];
        let mut inputs: [&[f32]; 5] = [&[]; 5];
        for (k, &at) in self.order.iter().enumerate() {
            inputs[at] = given[k];
        }
        let at = self
            .graph
            .output_index("velocity")
            .expect("checked at load");
        Ok(self.graph.run(&inputs)?.swap_remove(at))
    }
}

/// The standardizer's vectors have this build's sizes, finite means and positive stds.
fn check_standardizer(st: &Standardizer, oracle: bool) -> Result<(), String> {
    // an EE-only field ignores the oracle statistics (empty, or kept from the data)
    let oracle_dim = if oracle || st.oracle_mean.len() == ORACLE_DIM {
        ORACLE_DIM
    } else {
        0
    };
    for (name, v, n) in [
        ("body_mean", &st.body_mean, BODY_DIM),
        ("body_std", &st.body_std, BODY_DIM),
        ("ee_mean", &st.ee_mean, EE_DIM),
        ("ee_std", &st.ee_std, EE_DIM),
        ("oracle_mean", &st.oracle_mean, oracle_dim),
        ("oracle_std", &st.oracle_std, oracle_dim),
    ] {
        if v.len() != n {
            return Err(format!("{name} has {} values, needs {n}", v.len()));
        }
        let std = name.ends_with("std");
        if let Some((i, x)) = v
            .iter()
            .enumerate()
            .find(|(_, x)| !x.is_finite() || (std && **x <= 0.0))
        {
            return Err(format!(
                "{name}[{i}] = {x} is not a finite {}",
                if std { "std > 0" } else { "mean" }
            ));
        }
    }
    Ok(())
}
