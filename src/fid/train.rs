//! Training the FID autoencoder (`wbumi train encoder`).

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{
    clip_windows, file_err, EncoderCheckpoint, FidError, FrameStandardizer, MotionAutoencoder,
    MotionEncoder, FID_STRIDE, FID_WINDOW, FRAME_DIM, LATENT,
};
use crate::generator::wbumi::train::{chunk_means, learning_rate, loss_curves_svg};
use crate::robot::Configuration;

/// Training settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EncoderTrainOptions {
    /// Optimizer steps.
    pub steps: usize,
    /// Windows per batch.
    pub batch: usize,
    /// Peak learning rate (linear warm-up over 5 % of the steps, cosine decay to 10 %).
    pub lr: f64,
    /// Seed (initialization, batches).
    pub seed: u64,
    /// Weight of the first-difference reconstruction term.
    pub velocity_weight: f64,
}

impl Default for EncoderTrainOptions {
    fn default() -> Self {
        Self {
            steps: 3000,
            batch: 64,
            lr: 1e-3,
            seed: 0,
            velocity_weight: 1.0,
        }
    }
}

/// One line of the loss log.
#[derive(Debug, Clone, Serialize)]
pub struct EncoderLossRow {
    /// Step.
    pub step: usize,
    /// Training loss.
    pub loss: f64,
    /// Held-out loss (at validation steps).
    pub val_loss: Option<f64>,
}

fn recon_loss(
    model: &MotionAutoencoder,
    x: &Tensor,
    velocity_weight: f64,
) -> candle_core::Result<Tensor> {
    let y = model.decode(&model.encode(x)?)?;
    let pos = (&y - x)?.sqr()?.mean_all()?;
    let t = x.dim(1)?;
    let d = |a: &Tensor| -> candle_core::Result<Tensor> {
        a.narrow(1, 1, t - 1)? - a.narrow(1, 0, t - 1)?
    };
    let vel = (d(&y)? - d(x)?)?.sqr()?.mean_all()?;
    pos + (vel * velocity_weight)?
}

/// Trains the autoencoder on the windows of `clips` (30 Hz frames; every 10th clip is held
/// out for the validation loss) and writes `out/{encoder.safetensors, config.json,
/// loss.csv, loss.svg}` atomically.
pub fn train_encoder(
    clips: &[Vec<Configuration>],
    opts: &EncoderTrainOptions,
    out: &Path,
    progress: &mut dyn FnMut(&EncoderLossRow),
) -> Result<MotionEncoder, FidError> {
    let mut train = Vec::new();
    let mut val = Vec::new();
    let mut train_clips = 0;
    for (i, c) in clips.iter().enumerate() {
        let w = clip_windows(c);
        if w.is_empty() {
            continue;
        }
        if i % 10 == 9 {
            val.extend(w);
        } else {
            train_clips += 1;
            train.extend(w);
        }
    }
    if train.is_empty() {
        return Err(FidError::Input(format!(
            "no training windows: every clip is shorter than {FID_WINDOW} frames at 30 Hz"
        )));
    }
    std::fs::create_dir_all(out).map_err(|e| file_err(out, e))?;
    let st = FrameStandardizer::fit(&train);
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let model = MotionAutoencoder::new(vb)?;
    crate::generator::wbumi::model::seeded_init(&varmap, opts.seed, &|_| false)?;
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: opts.lr,
            weight_decay: 0.01,
            ..Default::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x51d_f1d);
    let mut rows = Vec::new();
    let val_x = if val.is_empty() {
        None
    } else {
        let n = val.len().min(512);
        let refs: Vec<&Vec<[f64; FRAME_DIM]>> = (0..n).map(|i| &val[i * val.len() / n]).collect();
        Some(st.tensor(&refs, &dev)?)
    };
    let (mut last, mut last_val) = (f64::NAN, None);
    for step in 0..opts.steps {
        opt.set_learning_rate(learning_rate(opts.lr, step, opts.steps));
        let refs: Vec<&Vec<[f64; FRAME_DIM]>> = (0..opts.batch)
            .map(|_| &train[rng.random_range(0..train.len())])
            .collect();
        let x = st.tensor(&refs, &dev)?;
        let loss = recon_loss(&model, &x, opts.velocity_weight)?;
        opt.backward_step(&loss)?;
        let lv = f64::from(loss.to_scalar::<f32>()?);
        if !lv.is_finite() {
            return Err(FidError::Input(format!(
                "the loss became {lv} at step {step}"
            )));
        }
        let log = step % 50 == 0 || step + 1 == opts.steps;
        let val_loss = match (&val_x, log) {
            (Some(v), true) => Some(f64::from(
                recon_loss(&model, v, opts.velocity_weight)?.to_scalar::<f32>()?,
            )),
            _ => None,
        };
        let row = EncoderLossRow {
            step,
            loss: lv,
            val_loss,
        };
        last = lv;
        last_val = val_loss.or(last_val);
        if log {
            progress(&row);
        }
        rows.push(row);
    }
    let checkpoint = EncoderCheckpoint {
        window: FID_WINDOW,
        stride: FID_STRIDE,
        latent: LATENT,
        standardizer: st,
        options: opts.clone(),
        steps_done: opts.steps,
        final_loss: last,
        final_val_loss: last_val,
        train_windows: train.len(),
        train_clips,
    };
    let w = out.join("encoder.safetensors");
    let tmp = out.join("encoder.safetensors.tmp");
    varmap.save(&tmp)?;
    std::fs::rename(&tmp, &w).map_err(|e| file_err(&w, e))?;
    let json = serde_json::to_vec_pretty(&checkpoint).expect("checkpoint serializes");
    crate::motion::write_atomic(&out.join("config.json"), &json).map_err(|e| file_err(out, e))?;
    let mut csv = String::from("step,loss,val_loss\n");
    for r in &rows {
        csv.push_str(&format!(
            "{},{:.6},{}\n",
            r.step,
            r.loss,
            r.val_loss.map_or(String::new(), |v| format!("{v:.6}"))
        ));
    }
    crate::motion::write_atomic(&out.join("loss.csv"), csv.as_bytes())
        .map_err(|e| file_err(out, e))?;
    crate::motion::write_atomic(&out.join("loss.svg"), loss_svg(&rows).as_bytes())
        .map_err(|e| file_err(out, e))?;
    Ok(MotionEncoder::from_parts(model, checkpoint))
}

fn loss_svg(rows: &[EncoderLossRow]) -> String {
    use plotters::style::{BLUE, GREEN};
    let val: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|r| r.val_loss.map(|v| (r.step as f64, v)))
        .collect();
    loss_curves_svg(
        "FID autoencoder: reconstruction loss",
        vec![
            (
                chunk_means(rows, &|r| r.step, &|r| r.loss),
                BLUE,
                "train (50-step mean)",
            ),
            (val, GREEN, "held out"),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::synth::Synthesizer;
    use crate::robot::load_g1;

    #[test]
    fn training_is_deterministic_by_seed_and_reduces_the_loss() {
        let (model, table) = load_g1().unwrap();
        let mut synth = Synthesizer::new(&model, &table).unwrap();
        let clips: Vec<Vec<Configuration>> = (0..3)
            .map(|i| {
                let m = synth.clip(2, i).unwrap();
                (0..m.len()).map(|k| m.frame(k)).collect()
            })
            .collect();
        let opts = EncoderTrainOptions {
            steps: 40,
            batch: 8,
            lr: 3e-3,
            ..Default::default()
        };
        let run = |tag: &str| {
            let dir = std::env::temp_dir().join(format!("wbumi-fid-{tag}-{}", std::process::id()));
            let mut losses = Vec::new();
            let enc = train_encoder(&clips, &opts, &dir, &mut |r| losses.push(r.loss)).unwrap();
            let e = enc.clip_embedding(&clips[0]).unwrap();
            let reloaded = MotionEncoder::load(&dir)
                .unwrap()
                .clip_embedding(&clips[0])
                .unwrap();
            std::fs::remove_dir_all(&dir).ok();
            assert_eq!(e, reloaded, "the saved encoder embeds as the trained one");
            (losses, e)
        };
        let (a, ea) = run("a");
        let (b, eb) = run("b");
        assert_eq!(a, b, "same seed, same losses");
        assert_eq!(ea, eb);
        assert!(a.last().unwrap() < &(0.8 * a[0]), "loss {a:?}");
        let n: f64 = ea.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(
            (n - 1.0).abs() < 1e-9,
            "clip features are unit vectors ({n})"
        );
    }
}
