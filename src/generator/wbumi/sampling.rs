//! How a primitive is integrated from noise: the Euler grid and the optional temporal
//! smoothing of the clean estimate, shared by every velocity field (the native DiT and an
//! ONNX file).
//!
//! At grid time `τ_k = k / N` the velocity `v` gives the clean estimate
//! `x̂ = z + (1 − τ_k) v`. With smoothing, `x̂` (the future frames, after the fixed history)
//! is replaced by its local-linear Gaussian fit over the whole window, and the step moves
//! toward it: `z ← z + (x̂ − z) / (N − k)`, which is the plain Euler step `z + v / N` when
//! nothing is smoothed. The last step lands on the smoothed estimate, so a primitive is as
//! smooth as the fit; local-linear (not a plain average) keeps a trend unbiased at the
//! window's end, where the next primitive's history is taken.

use candle_core::{Device, Result, Tensor};
use serde::{Deserialize, Serialize};

use crate::generator::HISTORY;

/// Euler steps per primitive (paper: 8).
pub const ODE_STEPS: usize = 8;

/// What an EE guidance step moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GuidanceBody {
    /// Each arm alone (7 joints per hand): the root, legs and waist stay the network's.
    #[default]
    Arms,
    /// The whole body, one whole-body IK iteration per frame ([`crate::ik`]) that holds the
    /// planted soles, the centre of mass and (softly) the pelvis orientation
    /// ([`super::guidance::guide_rows_whole_body`]): the crouch and lean a low reach needs.
    WholeBody,
}

/// The sampling settings a checkpoint carries (`config.json` field `sampling`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplingSettings {
    /// Uniform Euler steps per primitive.
    #[serde(default = "default_steps")]
    pub euler_steps: usize,
    /// Standard deviation (frames at 30 Hz) of the Gaussian weights of the clean estimate's
    /// local-linear fit; 0: none.
    #[serde(default)]
    pub smoothing_frames: f64,
    /// Gain (0..=1) of the EE guidance step on the clean estimate's arms at every Euler step
    /// ([`super::guidance`]); 0: none (the network alone).
    #[serde(default)]
    pub ee_guidance: f64,
    /// What the guidance step moves ([`GuidanceBody`]).
    #[serde(default)]
    pub guidance_body: GuidanceBody,
    /// Standard deviation (frames) of the local-linear Gaussian fit of the guidance's target
    /// positions over the window; 0: the targets as given.
    #[serde(default)]
    pub guidance_smoothing_frames: f64,
    /// Guidance steps per Euler step (1: one).
    #[serde(default = "one")]
    pub guidance_iterations: usize,
}

fn one() -> usize {
    1
}

fn default_steps() -> usize {
    ODE_STEPS
}

impl Default for SamplingSettings {
    fn default() -> Self {
        Self {
            euler_steps: ODE_STEPS,
            smoothing_frames: 0.0,
            ee_guidance: 0.0,
            guidance_body: GuidanceBody::Arms,
            guidance_smoothing_frames: 0.0,
            guidance_iterations: 1,
        }
    }
}

impl SamplingSettings {
    /// Checks the ranges; the error is (field, what is wrong).
    pub fn check(&self) -> std::result::Result<(), (&'static str, String)> {
        if !(1..=64).contains(&self.euler_steps) {
            return Err((
                "euler_steps",
                format!("must be in 1..=64, got {}", self.euler_steps),
            ));
        }
        if !(self.smoothing_frames.is_finite() && (0.0..=8.0).contains(&self.smoothing_frames)) {
            return Err((
                "smoothing_frames",
                format!("must be in 0..=8, got {}", self.smoothing_frames),
            ));
        }
        if !(self.ee_guidance.is_finite() && (0.0..=1.0).contains(&self.ee_guidance)) {
            return Err((
                "ee_guidance",
                format!("must be in 0..=1, got {}", self.ee_guidance),
            ));
        }
        if !(self.guidance_smoothing_frames.is_finite()
            && (0.0..=8.0).contains(&self.guidance_smoothing_frames))
        {
            return Err((
                "guidance_smoothing_frames",
                format!("must be in 0..=8, got {}", self.guidance_smoothing_frames),
            ));
        }
        if !(1..=16).contains(&self.guidance_iterations) {
            return Err((
                "guidance_iterations",
                format!("must be in 1..=16, got {}", self.guidance_iterations),
            ));
        }
        Ok(())
    }
}

/// A correction of the clean estimate (F, D) at grid step `k` (EE guidance).
pub type Guide<'a> = &'a mut dyn FnMut(Tensor, usize) -> Result<Tensor>;

/// The local-linear Gaussian fit as a matrix (F, N) over a window of `n` frames whose first
/// [`HISTORY`] are the history: row `i` gives future frame `H + i` as a weighted sum of all
/// `n` frames (weights `exp(−d² / 2σ²)`, a line fitted through them).
pub fn smoothing_matrix(n: usize, sigma: f64) -> Vec<f64> {
    let f = n - HISTORY;
    let mut m = vec![0.0; f * n];
    for i in 0..f {
        let t = (HISTORY + i) as f64;
        let w: Vec<f64> = (0..n)
            .map(|j| {
                let d = j as f64 - t;
                (-d * d / (2.0 * sigma * sigma)).exp()
            })
            .collect();
        // weighted least squares of x_j ≈ a + b (j − t): a = Σ_j c_j x_j
        let (mut s0, mut s1, mut s2) = (0.0, 0.0, 0.0);
        for (j, wj) in w.iter().enumerate() {
            let d = j as f64 - t;
            s0 += wj;
            s1 += wj * d;
            s2 += wj * d * d;
        }
        let det = s0 * s2 - s1 * s1;
        for (j, wj) in w.iter().enumerate() {
            let d = j as f64 - t;
            m[i * n + j] = if det.abs() > 1e-12 {
                wj * (s2 - s1 * d) / det
            } else {
                wj / s0
            };
        }
    }
    m
}

/// Integrates the future frames `z_f` (F, D) from noise over the grid of `settings`, the
/// history `hist` (H, D) fixed; `velocity(z, k)` is the field at the window `z` (H + F, D) and
/// grid step `k`; `guide`, when given, corrects each clean estimate after it is smoothed (guiding
/// first and smoothing after lags the hands: measured, EE velocity error 0.107 instead of 0.086
/// m/s).
pub fn integrate(
    settings: &SamplingSettings,
    hist: &Tensor,
    mut z_f: Tensor,
    velocity: &mut dyn FnMut(&Tensor, usize) -> Result<Tensor>,
    mut guide: Option<Guide<'_>>,
) -> Result<Tensor> {
    let steps = settings.euler_steps;
    let nf = z_f.dim(0)?;
    let smoother = if settings.smoothing_frames > 0.0 {
        let n = HISTORY + nf;
        let m: Vec<f32> = smoothing_matrix(n, settings.smoothing_frames)
            .into_iter()
            .map(|v| v as f32)
            .collect();
        Some(Tensor::from_vec(m, (nf, n), &Device::Cpu)?)
    } else {
        None
    };
    for k in 0..steps {
        let z = Tensor::cat(&[hist, &z_f], 0)?;
        let v_f = velocity(&z, k)?.narrow(0, HISTORY, nf)?;
        z_f = if smoother.is_none() && guide.is_none() {
            (z_f + (v_f / steps as f64)?)?
        } else {
            let one_minus_tau = (steps - k) as f64 / steps as f64;
            let mut x_hat = (&z_f + (v_f * one_minus_tau)?)?;
            if let Some(s) = &smoother {
                x_hat = s.matmul(&Tensor::cat(&[hist, &x_hat], 0)?)?;
            }
            if let Some(g) = guide.as_mut() {
                x_hat = g(x_hat, k)?;
            }
            (&z_f + ((x_hat - &z_f)? / (steps - k) as f64)?)?
        };
    }
    Ok(z_f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_keeps_lines_and_damps_alternation() {
        let n = HISTORY + 32;
        let m = smoothing_matrix(n, 2.0);
        let f = n - HISTORY;
        for i in 0..f {
            // a line is reproduced at every future frame, the last ones included
            let line: f64 = (0..n).map(|j| m[i * n + j] * (3.0 + 0.5 * j as f64)).sum();
            let want = 3.0 + 0.5 * (HISTORY + i) as f64;
            assert!((line - want).abs() < 1e-9, "frame {i}: {line} vs {want}");
        }
        // frame-to-frame alternation (jitter) is damped to under 1 % in the window's middle
        let mid = f / 2;
        let alt: f64 = (0..n)
            .map(|j| m[mid * n + j] * if j % 2 == 0 { 1.0 } else { -1.0 })
            .sum();
        assert!(alt.abs() < 0.01, "{alt}");
    }

    #[test]
    fn without_smoothing_the_step_is_plain_euler_and_with_it_the_result_is_smooth() {
        let dev = Device::Cpu;
        let hist = Tensor::zeros((HISTORY, 2), candle_core::DType::F32, &dev).unwrap();
        let noise: Vec<f32> = (0..64).map(|i| ((i * 7919) % 13) as f32 - 6.0).collect();
        let z0 = Tensor::from_vec(noise, (32, 2), &dev).unwrap();
        // a field pointing at a jittery target: x1 = ±1 alternating
        let target: Vec<f32> = (0..64)
            .map(|i| if (i / 2) % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let target = Tensor::from_vec(target, (32, 2), &dev).unwrap();
        let mut field = |z: &Tensor, k: usize| -> Result<Tensor> {
            let tau = k as f64 / 8.0;
            let zf = z.narrow(0, HISTORY, 32)?;
            let v = ((&target - &zf)? / (1.0 - tau))?;
            Tensor::cat(&[&z.narrow(0, 0, HISTORY)?, &v], 0)
        };
        let plain = integrate(
            &SamplingSettings::default(),
            &hist,
            z0.clone(),
            &mut field,
            None,
        )
        .unwrap();
        let err: f32 = (plain - &target)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(err < 1e-5, "plain Euler reaches the target: {err}");
        let smooth = SamplingSettings {
            smoothing_frames: 2.0,
            ..Default::default()
        };
        let s = integrate(&smooth, &hist, z0, &mut field, None).unwrap();
        // away from the history and the window's end the alternation is gone; at the end,
        // where the fit is one-sided, it is damped
        let amp = |t: &Tensor| -> f32 { t.abs().unwrap().max_all().unwrap().to_scalar().unwrap() };
        let inner = amp(&s.narrow(0, 4, 20).unwrap());
        assert!(inner < 0.05, "the alternation is smoothed away: {inner}");
        let end = amp(&s.narrow(0, 24, 8).unwrap());
        assert!(end < 0.5, "and damped at the end: {end}");
        assert!(SamplingSettings {
            euler_steps: 0,
            ..smooth
        }
        .check()
        .is_err());
        assert!(SamplingSettings {
            smoothing_frames: f64::NAN,
            ..smooth
        }
        .check()
        .is_err());
    }
}
