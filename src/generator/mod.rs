//! The generator stage: everything that turns EE conditions into whole-body references.
//! [`Generator`] is the interface every generator implements (the IK reference here, the
//! learned WB-UMI generator and replay/oracle generators later).

pub mod ik_reference;
pub mod support;
pub mod synth;
pub mod wbumi;

use nalgebra::Isometry3;

use crate::robot::Configuration;
pub use support::{Foot, Footstep, SupportSchedule};

/// Motion frame rate (Hz).
pub const FPS: f64 = 30.0;
/// History frames given to a generator (H).
pub const HISTORY: usize = 8;
/// Frames per primitive (F).
pub const PRIMITIVE: usize = 32;
/// Primitives produced per replan.
pub const PRIMITIVES_PER_REPLAN: usize = 2;
/// EE look-ahead window (K frames) ...
pub const LOOK_AHEAD: usize = 32;
/// ... sampled every d frames.
pub const LOOK_AHEAD_STRIDE: usize = 4;

/// Target poses of both hand EE frames at one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EeFrame {
    /// Left hand EE frame pose (world).
    pub left: Isometry3<f64>,
    /// Right hand EE frame pose (world).
    pub right: Isometry3<f64>,
}

/// What a generator is given at a replanning boundary.
///
/// Frame indices: `history[H-1]` is the current frame (time `time_s`); `ee_targets[i]` is the
/// EE target of frame `i - (H-1)` relative to it, so `ee_targets[..H+F]` are the frames
/// aligned with the history and the first primitive, and `ee_targets[H+F..H+F+K]` the
/// look-ahead window at the full rate (a learned generator samples it every d frames).
#[derive(Debug, Clone, Copy)]
pub struct GeneratorInput<'a> {
    /// The last H whole-body frames, oldest first (measured or reference, see deploy).
    pub history: &'a [Configuration],
    /// EE targets, `H + F + K` frames from the first history frame on.
    pub ee_targets: &'a [EeFrame],
    /// The support schedule (times in the same clock as `time_s`), if any.
    pub support: Option<&'a SupportSchedule>,
    /// Time of the current (last history) frame (s).
    pub time_s: f64,
    /// Seed for stochastic generators (flow-matching noise); deterministic ones ignore it.
    pub seed: u64,
}

/// What a generator returns: the next `PRIMITIVES_PER_REPLAN` primitives of `F` frames each,
/// starting with the frame after the current one.
#[derive(Debug, Clone)]
pub struct GeneratorOutput {
    /// `primitives[p][k]`: frame `1 + p F + k` after the current one.
    pub primitives: Vec<Vec<Configuration>>,
    /// Wall time of the call (s).
    pub wall_s: f64,
}

/// Errors of a generator call.
#[derive(Debug, thiserror::Error)]
pub enum GeneratorError {
    /// The input does not have the lengths the interface requires.
    #[error("generator input: {0}")]
    Input(String),
    /// The IK failed.
    #[error(transparent)]
    Ik(#[from] crate::ik::IkError),
    /// The model produced a non-finite value.
    #[error("generator {name} produced a non-finite value at frame {frame}")]
    NonFinite {
        /// The generator.
        name: String,
        /// The output frame.
        frame: usize,
    },
}

impl GeneratorInput<'_> {
    /// Checks the lengths required by the interface.
    pub fn validate(&self) -> Result<(), GeneratorError> {
        if self.history.len() != HISTORY {
            return Err(GeneratorError::Input(format!(
                "history has {} frames, expected H = {HISTORY}",
                self.history.len()
            )));
        }
        let need = HISTORY + PRIMITIVE + LOOK_AHEAD;
        if self.ee_targets.len() < need {
            return Err(GeneratorError::Input(format!(
                "ee_targets has {} frames, expected H + F + K = {need}",
                self.ee_targets.len()
            )));
        }
        Ok(())
    }
}

/// A whole-body motion generator: given the history and EE conditions, the next primitives.
pub trait Generator {
    /// A short name for reports (`ik`, `wbumi`, `replay`).
    fn name(&self) -> &str;
    /// Generates the next primitives.
    fn generate(&mut self, input: &GeneratorInput<'_>) -> Result<GeneratorOutput, GeneratorError>;
}
