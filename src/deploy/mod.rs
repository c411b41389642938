//! The deployment stage, as the paper's "Integrated Deployment System": an EE planner (the
//! DP stand-in, 10 Hz) streams anchored EE targets; a whole-body generator is called at every
//! replanning boundary (every F = 32 frames, two primitives, the second as preview) with the
//! history (measured joints and base tilt mixed in when feedback is on) and the EE window;
//! its simulated latency decides which prefix is stale, and the rest is blended into the
//! active reference; the tracker follows that reference at 50 Hz with physics underneath.
//!
//! [`run_rollout`] runs one rollout of a scenario with a [`Variant`] and measures it;
//! [`episode`] runs a tracker against a given reference (a clip replay, standing), and
//! [`policy_run`] a learned policy under its own commands.

pub mod episode;
mod failure;
pub mod fall;
pub mod perturb;
mod pipeline;
mod planner;
pub mod policy_run;
mod rollout;
mod stream;

pub use failure::{CriterionFailure, RolloutFailure};
pub use pipeline::feedback_frame;
pub use planner::{Chunk, EePlanner};
pub use rollout::{run_rollout, RolloutMetrics, RolloutResult, RolloutSetup, RolloutTick};
pub use stream::{interpolate, ReferenceStream};

/// How a variant produces the whole-body reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReferenceSource {
    /// The whole-body IK reference generator with the scenario's support schedule
    /// (the paper's "IK (ref.)").
    Ik,
    /// No whole-body reference: arm IK on the current EE target at the control rate with the
    /// legs holding their posture — wbumi's stand-in for the paper's RL "Direct EE-WBC".
    DirectEe,
    /// The scenario's motion clip itself (only for scenarios that have one).
    Replay,
    /// The learned WB-UMI generator (the shipped checkpoint), with or without the EE
    /// look-ahead context.
    Wbumi {
        /// Whether the look-ahead samples are given.
        look_ahead: bool,
    },
}

/// A named method of the benchmark.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Variant {
    /// Name on the command line and in reports.
    pub name: String,
    /// Column label in the report tables.
    pub label: String,
    /// What produces the reference.
    pub source: ReferenceSource,
    /// Measured-state feedback into the generator history (joints and base tilt).
    pub feedback: bool,
    /// ... and the measured root position and yaw as well (with `feedback`): the paper's
    /// mask keeps the reference's, which the trackers here do not follow (they hold the
    /// soles where they are), so the reference's root drifts off the robot's and the hands
    /// inherit the drift. See [`super::pipeline::feedback_frame`].
    pub feedback_root: bool,
    /// Simulated generator latency (s); `None`: the measured wall time of each call (not
    /// deterministic).
    pub latency_s: Option<f64>,
    /// Frames over which a new generation is blended in.
    pub blend_frames: usize,
    /// The generator checkpoint of a learned source; `None`: the shipped one
    /// ([`crate::generator::wbumi::default_checkpoint_dir`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<std::path::PathBuf>,
}

/// The paper's WB-UMI replan latency on an RTX 4090 (s), the default simulated latency.
pub const PAPER_GENERATOR_LATENCY_S: f64 = 0.104;

/// Errors of the deployment stage.
#[derive(Debug, thiserror::Error)]
pub enum DeployError {
    /// No variant of that name.
    #[error("unknown variant \"{name}\" (available: {available})")]
    UnknownVariant {
        /// The name asked for.
        name: String,
        /// The names known.
        available: String,
    },
}

impl Variant {
    /// The variants this build provides.
    pub const AVAILABLE: &'static [&'static str] = &[
        "ik",
        "direct-ee",
        "replay",
        "wbumi",
        "wbumi-no-feedback",
        "wbumi-no-lookahead",
    ];

    /// The checkpoint folder a learned source loads.
    pub fn checkpoint_dir(&self) -> std::path::PathBuf {
        self.checkpoint
            .clone()
            .unwrap_or_else(crate::generator::wbumi::default_checkpoint_dir)
    }

    /// Looks a built-in variant up by name.
    pub fn named(name: &str) -> Result<Self, DeployError> {
        let v = match name {
            "ik" => Self {
                name: "ik".into(),
                label: "IK (ref.)".into(),
                source: ReferenceSource::Ik,
                feedback: false,
                feedback_root: false,
                latency_s: Some(PAPER_GENERATOR_LATENCY_S),
                blend_frames: 8,
                checkpoint: None,
            },
            "direct-ee" => Self {
                name: "direct-ee".into(),
                label: "Direct EE (arm IK stand-in)".into(),
                source: ReferenceSource::DirectEe,
                feedback: false,
                feedback_root: false,
                latency_s: Some(0.0),
                blend_frames: 1,
                checkpoint: None,
            },
            "wbumi" | "wbumi-no-feedback" | "wbumi-no-lookahead" => Self {
                name: name.into(),
                label: match name {
                    "wbumi" => "WB-UMI (full)",
                    "wbumi-no-feedback" => "WB-UMI w/o feedback",
                    _ => "WB-UMI w/o look-ahead",
                }
                .into(),
                source: ReferenceSource::Wbumi {
                    look_ahead: name != "wbumi-no-lookahead",
                },
                feedback: name != "wbumi-no-feedback",
                feedback_root: name != "wbumi-no-feedback",
                latency_s: Some(PAPER_GENERATOR_LATENCY_S),
                blend_frames: 8,
                checkpoint: None,
            },
            "replay" => Self {
                name: "replay".into(),
                label: "Replay (input motion)".into(),
                source: ReferenceSource::Replay,
                feedback: false,
                feedback_root: false,
                latency_s: Some(0.0),
                blend_frames: 1,
                checkpoint: None,
            },
            _ => {
                return Err(DeployError::UnknownVariant {
                    name: name.to_string(),
                    available: Self::AVAILABLE.join(", "),
                })
            }
        };
        Ok(v)
    }
}
