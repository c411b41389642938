//! Motion FID (paper equation `eq:motion-fid`): a frozen temporal convolutional autoencoder,
//! trained on real motion only, embeds heading-aligned windows; window features are
//! L2-normalized, averaged within each clip and normalized again; the Fréchet distance of the
//! clip features of two motion sets is the FID ([`crate::metrics::frechet`]).
//!
//! - Frame features (67): the whole-body state of [`crate::generator::wbumi::repr`] anchored at
//!   each window's first frame (so heading-aligned and translation-free), without the planar
//!   pose and the contact labels: sine–cosine of roll and pitch, yaw increment, root
//!   translation increment (heading frame), root height, 29 joint positions, 29 joint
//!   increments; standardized with the training windows' statistics.
//! - Windows: [`FID_WINDOW`] = 64 frames at 30 Hz (2.1 s), every [`FID_STRIDE`] = 16 frames.
//! - Encoder: conv(67→128, k5), conv(128→128, k5), conv(128→128, k3), conv(128→128, k3), each
//!   followed by GELU and average-pooling by 2, then conv(128→8, k3): a latent of 8 channels
//!   at 4 time steps (one per 0.53 s); the window feature is the latent flattened in time
//!   order (32-D), so it keeps the order of events (a time-reversed window embeds
//!   differently; a first version that averaged a 16-step latent over time could not tell).
//!   Decoder: the mirror image with nearest upsampling. Zero padding keeps lengths; the
//!   convolutions are [`TimeConv`] (shifted copies + one linear map), pooling and upsampling
//!   reshapes.
//! - Objective: reconstruction MSE of the standardized features plus the MSE of their first
//!   frame differences (so the latent has to carry the motion's dynamics, not only its
//!   poses); AdamW, cosine schedule, seeded initialization and batches.

mod train;

pub use train::{train_encoder, EncoderLossRow, EncoderTrainOptions};

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Linear, VarBuilder, VarMap};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::generator::wbumi::repr::{encode_body, Anchor, JOINTS_AT, NJ};
use crate::robot::Configuration;

/// Frames per encoder window (30 Hz).
pub const FID_WINDOW: usize = 64;
/// Frames between window starts.
pub const FID_STRIDE: usize = 16;
/// Features per frame.
pub const FRAME_DIM: usize = 9 + 2 * NJ;
/// Latent channels.
pub const LATENT_CHANNELS: usize = 8;
/// Latent time steps of a window (64 frames / 16).
pub const LATENT_STEPS: usize = FID_WINDOW / 16;
/// The window feature's size: the latent, flattened in time order.
pub const LATENT: usize = LATENT_CHANNELS * LATENT_STEPS;
/// Hidden channels.
pub const HIDDEN: usize = 128;

/// Errors of the FID encoder and distance.
#[derive(Debug, thiserror::Error)]
pub enum FidError {
    /// The tensor library failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// A file could not be read or written.
    #[error("{file}: {message}")]
    File {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The input cannot be embedded or compared.
    #[error("{0}")]
    Input(String),
}

fn file_err(file: &Path, e: impl std::fmt::Display) -> FidError {
    FidError::File {
        file: file.to_path_buf(),
        message: e.to_string(),
    }
}

/// The frame features of a window of consecutive 30 Hz frames, anchored at its first frame.
pub fn window_features(frames: &[Configuration]) -> Vec<[f64; FRAME_DIM]> {
    let Some(first) = frames.first() else {
        return Vec::new();
    };
    let anchor = Anchor::of(&first.base);
    encode_body(frames, &[], None, &anchor)
        .iter()
        .map(|s| {
            let mut f = [0.0; FRAME_DIM];
            f[..9].copy_from_slice(&s[..9]);
            f[9..].copy_from_slice(&s[JOINTS_AT..JOINTS_AT + 2 * NJ]);
            f
        })
        .collect()
}

/// The windows of a clip (30 Hz frames): every [`FID_STRIDE`] frames, [`FID_WINDOW`] long.
pub fn clip_windows(frames: &[Configuration]) -> Vec<Vec<[f64; FRAME_DIM]>> {
    if frames.len() < FID_WINDOW {
        return Vec::new();
    }
    (0..=frames.len() - FID_WINDOW)
        .step_by(FID_STRIDE)
        .map(|s| window_features(&frames[s..s + FID_WINDOW]))
        .collect()
}

/// Per-feature standardization of the frame features.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameStandardizer {
    /// Means.
    pub mean: Vec<f64>,
    /// Standard deviations (floored at 1e-3).
    pub std: Vec<f64>,
}

impl FrameStandardizer {
    /// Statistics over all frames of `windows`.
    pub fn fit(windows: &[Vec<[f64; FRAME_DIM]>]) -> Self {
        let (mean, std) = crate::generator::wbumi::data::stats(windows.iter().flatten().copied());
        Self { mean, std }
    }

    /// A batch tensor (B, T, 67) of standardized windows.
    pub fn tensor(
        &self,
        windows: &[&Vec<[f64; FRAME_DIM]>],
        dev: &Device,
    ) -> Result<Tensor, FidError> {
        let b = windows.len();
        let t = windows.first().map_or(0, |w| w.len());
        let mut v = Vec::with_capacity(b * t * FRAME_DIM);
        for w in windows {
            if w.len() != t {
                return Err(FidError::Input(format!(
                    "windows of different lengths ({t} and {})",
                    w.len()
                )));
            }
            for f in w.iter() {
                v.extend((0..FRAME_DIM).map(|i| ((f[i] - self.mean[i]) / self.std[i]) as f32));
            }
        }
        Ok(Tensor::from_vec(v, (b, t, FRAME_DIM), dev)?)
    }
}

/// A 1-D convolution over time on time-major tensors (B, T, C_in) → (B, T, C_out), "same"
/// zero padding: the k shifted copies are concatenated along channels and mapped by one
/// linear layer (one large matrix product, much faster on the CPU than candle's direct
/// convolution and its gradient).
pub struct TimeConv {
    linear: Linear,
    k: usize,
}

impl TimeConv {
    fn new(cin: usize, cout: usize, k: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(Self {
            linear: candle_nn::linear(cin * k, cout, vb)?,
            k,
        })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, t, c) = x.dims3()?;
        let half = self.k / 2;
        let pad = Tensor::zeros((b, half, c), x.dtype(), x.device())?;
        let xp = Tensor::cat(&[&pad, x, &pad], 1)?;
        let shifted: Vec<Tensor> = (0..self.k)
            .map(|j| xp.narrow(1, j, t))
            .collect::<candle_core::Result<_>>()?;
        self.linear.forward(&Tensor::cat(&shifted, 2)?)
    }
}

/// The convolutional autoencoder (time-major tensors (B, T, C)).
pub struct MotionAutoencoder {
    enc: Vec<TimeConv>,
    dec: Vec<TimeConv>,
}

/// Average-pools time by 2: (B, T, C) → (B, T / 2, C).
fn pool2(x: &Tensor) -> candle_core::Result<Tensor> {
    let (b, t, c) = x.dims3()?;
    x.reshape((b, t / 2, 2, c))?.mean(2)
}

/// Nearest-neighbour upsampling of time by 2: (B, T, C) → (B, 2T, C).
fn up2(x: &Tensor) -> candle_core::Result<Tensor> {
    let (b, t, c) = x.dims3()?;
    x.unsqueeze(2)?
        .broadcast_as((b, t, 2, c))?
        .contiguous()?
        .reshape((b, 2 * t, c))
}

impl MotionAutoencoder {
    /// Builds the variables under `vb`.
    pub fn new(vb: VarBuilder) -> candle_core::Result<Self> {
        let (h, l) = (HIDDEN, LATENT_CHANNELS);
        let layer = |i: usize, o: usize, k: usize, name: &str| TimeConv::new(i, o, k, vb.pp(name));
        Ok(Self {
            enc: vec![
                layer(FRAME_DIM, h, 5, "enc0")?,
                layer(h, h, 5, "enc1")?,
                layer(h, h, 3, "enc2")?,
                layer(h, h, 3, "enc3")?,
                layer(h, l, 3, "enc4")?,
            ],
            dec: vec![
                layer(l, h, 3, "dec0")?,
                layer(h, h, 3, "dec1")?,
                layer(h, h, 3, "dec2")?,
                layer(h, h, 5, "dec3")?,
                layer(h, FRAME_DIM, 5, "dec4")?,
            ],
        })
    }

    /// The latent (B, T / 16, 8) of standardized windows (B, T, 67), T a multiple of 16:
    /// four convolution + GELU + average-pool stages, then a convolution to 8 channels.
    pub fn encode(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        for c in &self.enc[..4] {
            h = pool2(&c.forward(&h)?.gelu()?)?;
        }
        self.enc[4].forward(&h)
    }

    /// The reconstruction (B, T, 67) of a latent: the mirror image, upsampling by 2 after
    /// each of the first four convolutions.
    pub fn decode(&self, z: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = z.clone();
        for c in &self.dec[..4] {
            h = up2(&c.forward(&h)?.gelu()?)?;
        }
        self.dec[4].forward(&h)
    }
}

/// What is saved beside the weights (`config.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EncoderCheckpoint {
    /// Frames per window.
    pub window: usize,
    /// Window stride.
    pub stride: usize,
    /// Latent channels.
    pub latent: usize,
    /// Frame standardization.
    pub standardizer: FrameStandardizer,
    /// Training settings.
    pub options: EncoderTrainOptions,
    /// Steps trained.
    pub steps_done: usize,
    /// Final reconstruction loss (train) and on the held-out windows.
    pub final_loss: f64,
    /// Final held-out loss.
    pub final_val_loss: Option<f64>,
    /// Training windows and clips.
    pub train_windows: usize,
    /// Clips trained on.
    pub train_clips: usize,
}

/// The frozen encoder: embeds clips as L2-normalized features.
pub struct MotionEncoder {
    model: MotionAutoencoder,
    /// Its checkpoint.
    pub checkpoint: EncoderCheckpoint,
}

/// The folder of the shipped encoder (`models/fid`).
pub fn default_encoder_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/fid")
}

fn l2_normalize(v: &mut [f64]) {
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if n > 1e-12 {
        for x in v.iter_mut() {
            *x /= n;
        }
    }
}

impl MotionEncoder {
    /// Loads `dir/{encoder.safetensors, config.json}`.
    pub fn load(dir: &Path) -> Result<Self, FidError> {
        let cfg = dir.join("config.json");
        let text = crate::files::read_text(&cfg).map_err(|e| file_err(&cfg, e))?;
        let checkpoint: EncoderCheckpoint =
            serde_json::from_str(&text).map_err(|e| file_err(&cfg, e))?;
        if checkpoint.window != FID_WINDOW || checkpoint.latent != LATENT {
            return Err(file_err(
                &cfg,
                format!(
                    "window {} / latent {} (this build: {FID_WINDOW} / {LATENT})",
                    checkpoint.window, checkpoint.latent
                ),
            ));
        }
        let mut varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let model = MotionAutoencoder::new(vb)?;
        let w = dir.join("encoder.safetensors");
        varmap.load(&w).map_err(|e| {
            file_err(
                &w,
                format!("does not hold the encoder {} describes: {e}", cfg.display()),
            )
        })?;
        if let Some(name) = crate::generator::wbumi::train::first_non_finite(&varmap)
            .map_err(|e| file_err(&w, e))?
        {
            return Err(file_err(
                &w,
                format!("tensor {name}: holds a non-finite weight (NaN or infinite)"),
            ));
        }
        Ok(Self { model, checkpoint })
    }

    /// Builds from a trained model (used by training).
    pub fn from_parts(model: MotionAutoencoder, checkpoint: EncoderCheckpoint) -> Self {
        Self { model, checkpoint }
    }

    /// The L2-normalized features (32-D) of windows.
    pub fn window_embeddings(
        &self,
        windows: &[Vec<[f64; FRAME_DIM]>],
    ) -> Result<Vec<Vec<f64>>, FidError> {
        let mut out = Vec::with_capacity(windows.len());
        for chunk in windows.chunks(256) {
            let refs: Vec<&Vec<[f64; FRAME_DIM]>> = chunk.iter().collect();
            let x = self.checkpoint.standardizer.tensor(&refs, &Device::Cpu)?;
            let z = self.model.encode(&x)?.flatten_from(1)?;
            for mut v in z
                .to_vec2::<f32>()?
                .into_iter()
                .map(|r| r.into_iter().map(f64::from).collect::<Vec<f64>>())
            {
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(FidError::Input(
                        "the encoder produced a non-finite feature".into(),
                    ));
                }
                l2_normalize(&mut v);
                out.push(v);
            }
        }
        Ok(out)
    }

    /// The clip feature of a clip of 30 Hz frames: the mean of its windows' normalized
    /// features, normalized again. A clip shorter than one window is an error.
    pub fn clip_embedding(&self, frames: &[Configuration]) -> Result<Vec<f64>, FidError> {
        let w = clip_windows(frames);
        if w.is_empty() {
            return Err(FidError::Input(format!(
                "a clip of {} frames is shorter than one FID window ({FID_WINDOW} frames at 30 Hz)",
                frames.len()
            )));
        }
        let e = self.window_embeddings(&w)?;
        let mut m = vec![0.0; LATENT];
        for v in &e {
            for (a, b) in m.iter_mut().zip(v) {
                *a += b;
            }
        }
        l2_normalize(&mut m);
        Ok(m)
    }

    /// Clip features of a set of clips (clips too short are left out and counted in the
    /// second value).
    pub fn set_embeddings(
        &self,
        clips: &[Vec<Configuration>],
    ) -> Result<(Vec<Vec<f64>>, usize), FidError> {
        let mut out = Vec::new();
        let mut short = 0;
        for c in clips {
            if c.len() < FID_WINDOW {
                short += 1;
                continue;
            }
            out.push(self.clip_embedding(c)?);
        }
        Ok((out, short))
    }
}

/// FID between two sets of features (one vector each, at least 2 per set).
pub fn fid(a: &[Vec<f64>], b: &[Vec<f64>]) -> Result<f64, FidError> {
    let m = |s: &[Vec<f64>], what: &str| -> Result<DMatrix<f64>, FidError> {
        if s.len() < 2 {
            return Err(FidError::Input(format!(
                "FID needs at least 2 clips in set {what}, got {}",
                s.len()
            )));
        }
        let d = s[0].len();
        Ok(DMatrix::from_fn(s.len(), d, |i, j| s[i][j]))
    };
    crate::metrics::frechet::frechet_distance(&m(a, "A")?, &m(b, "B")?)
        .map_err(|e| FidError::Input(e.to_string()))
}

/// An FID with its bootstrap 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FidInterval {
    /// FID of the two sets as given.
    pub fid: f64,
    /// Lower end of the bias-corrected 95 % interval.
    pub ci95_low: f64,
    /// Upper end of the bias-corrected 95 % interval.
    pub ci95_high: f64,
    /// How much the resampled FIDs exceed the FID on average (removed from the interval):
    /// a resampled set's mean is noisier, which adds to ‖μ_a − μ_b‖².
    pub bootstrap_bias: f64,
    /// Resamples that gave an FID.
    pub resamples: usize,
}

/// [`fid`] with a bootstrap 95 % interval. The sets are resampled with replacement
/// `resamples` times (seeded, so the interval is reproducible); sets of equal size are taken
/// to be paired (segment `i` of one against segment `i` of the other) and resampled by the
/// same indices. The resampled FIDs run high (a resampled mean is noisier), so the interval
/// is their 2.5th to 97.5th percentile shifted down by that excess (bias-corrected), and
/// clamped at 0. Two FIDs whose intervals overlap are not told apart by these clips.
pub fn fid_bootstrap(
    a: &[Vec<f64>],
    b: &[Vec<f64>],
    resamples: usize,
    seed: u64,
) -> Result<FidInterval, FidError> {
    use rand::{Rng, SeedableRng};
    let point = fid(a, b)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut draws = Vec::with_capacity(resamples);
    let paired = a.len() == b.len();
    for _ in 0..resamples {
        let ia: Vec<usize> = (0..a.len()).map(|_| rng.random_range(0..a.len())).collect();
        let ib: Vec<usize> = if paired {
            ia.clone()
        } else {
            (0..b.len()).map(|_| rng.random_range(0..b.len())).collect()
        };
        let ra: Vec<Vec<f64>> = ia.iter().map(|&i| a[i].clone()).collect();
        let rb: Vec<Vec<f64>> = ib.iter().map(|&i| b[i].clone()).collect();
        if let Ok(f) = fid(&ra, &rb) {
            draws.push(f);
        }
    }
    if draws.is_empty() {
        return Err(FidError::Input(format!(
            "no bootstrap resample of {} and {} clips gave an FID",
            a.len(),
            b.len()
        )));
    }
    draws.sort_by(f64::total_cmp);
    let bias = draws.iter().sum::<f64>() / draws.len() as f64 - point;
    let at = |q: f64| draws[((draws.len() - 1) as f64 * q).round() as usize];
    Ok(FidInterval {
        fid: point,
        ci95_low: (at(0.025) - bias).max(0.0),
        ci95_high: (at(0.975) - bias).max(0.0),
        bootstrap_bias: bias,
        resamples: draws.len(),
    })
}

/// FID between two sets of clips (30 Hz frames) under `encoder`.
pub fn fid_of_clips(
    encoder: &MotionEncoder,
    a: &[Vec<Configuration>],
    b: &[Vec<Configuration>],
) -> Result<f64, FidError> {
    let (ea, _) = encoder.set_embeddings(a)?;
    let (eb, _) = encoder.set_embeddings(b)?;
    fid(&ea, &eb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bootstrap_interval_is_seeded_and_separates_distinct_sets() {
        // 40 features in 4-D with a fixed spread; `far` is the same cloud, reordered, 1.0 away
        // per axis
        let point = |i: usize, shift: f64| -> Vec<f64> {
            (0..4)
                .map(|j| ((i * 7 + j * 3) % 11) as f64 / 11.0 + shift)
                .collect()
        };
        let a: Vec<Vec<f64>> = (0..40).map(|i| point(i, 0.0)).collect();
        let far: Vec<Vec<f64>> = (0..40).map(|i| point((i * 3) % 40, 1.0)).collect();
        let same = fid_bootstrap(&a, &a.clone(), 200, 1).unwrap();
        assert!(same.fid.abs() < 1e-6 && same.ci95_high < 1e-6, "{same:?}");
        let apart = fid_bootstrap(&a, &far, 200, 1).unwrap();
        assert!((apart.fid - 4.0).abs() < 1e-6, "{apart:?}");
        assert!(apart.ci95_low > same.ci95_high, "{same:?} vs {apart:?}");
        assert!(
            apart.ci95_low <= apart.fid && apart.fid <= apart.ci95_high,
            "the bias-corrected interval holds the FID: {apart:?}"
        );
        assert!(apart.bootstrap_bias > 0.0, "{apart:?}");
        assert_eq!(apart.resamples, 200);
        assert_eq!(fid_bootstrap(&a, &far, 200, 1).unwrap(), apart);
        // unequal sets are resampled independently
        assert!(fid_bootstrap(&a, &far[..30], 50, 1).is_ok());
        assert!(fid_bootstrap(&a[..1], &far, 10, 1).is_err());
    }
}
